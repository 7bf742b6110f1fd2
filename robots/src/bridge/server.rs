//! The robot server: one zenoh queryable answering the protocol's requests in order, a
//! publisher of observations and one of state, a watchdog and an e-stop.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use serde::Serialize;
use serde_json::{Value, json};
use zenoh::Wait;
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;

use super::protocol::{
    ErrorKind, Frame, ImageEncoding, PoseMsg, Request, command_of, error_frame, error_reply, observation_frame,
};
use crate::traits::{MobileManipulator, Robot};
use crate::{Error, Result};

/// What a robot server serves: a robot, and optionally requests of its own.
pub trait BridgeBackend: Send {
    /// The robot, or an error if there is none yet (a simulator before its first episode).
    fn robot(&mut self) -> Result<&mut dyn Robot>;
    /// The robot as a mobile manipulator (a start pose to home to, a base that drives), for
    /// missions; a backend without a base keeps this default, which refuses.
    fn mobile(&mut self) -> Result<&mut dyn MobileManipulator> {
        Err(Error::Backend("this robot server serves no mobile manipulator (no base, no start pose)".into()))
    }
    /// A request the protocol does not define (`ext`), by name.
    fn extension(&mut self, name: &str, _body: &Value) -> Result<Value> {
        Err(Error::Backend(format!("this robot server has no request {name:?}")))
    }
    /// Whether the `ext` request `name` puts a fresh robot in place (a simulator's episode
    /// reset): a hold or a motion in progress then no longer applies.
    fn replaces_robot(&self, _name: &str) -> bool {
        false
    }
    /// Whether the robot is simulated. A backend that is not says so, and clients refuse to
    /// move it unless their user opted in to motion on real hardware.
    fn simulated(&self) -> bool {
        false
    }
}

/// How a server runs.
#[derive(Debug, Clone)]
pub struct ServerConfig {
    /// Endpoints to listen on (`tcp/127.0.0.1:7447`).
    pub listen: Vec<String>,
    /// Key prefix (default [`super::DEFAULT_PREFIX`]).
    pub prefix: String,
    /// Hold the robot when a motion command is this old and no other has come (default 1 s).
    pub watchdog: Duration,
    /// How published observations carry their images.
    pub images: ImageEncoding,
    /// Publish an observation at this rate while no request is being answered (0: only the
    /// observations requests produce).
    pub stream_hz: f64,
    /// A zenoh configuration file (TLS, authentication) under the settings above.
    pub zenoh_config: Option<PathBuf>,
}

impl ServerConfig {
    /// Serving on `listen` with the defaults.
    pub fn new(listen: &str) -> Self {
        Self {
            listen: vec![listen.to_string()],
            prefix: super::DEFAULT_PREFIX.to_string(),
            watchdog: Duration::from_secs(1),
            images: ImageEncoding::Png,
            stream_hz: 0.0,
            zenoh_config: None,
        }
    }
}

/// What a server did, for its log and its tests.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct ServerStats {
    /// Requests answered, malformed ones included.
    pub requests: u64,
    /// Requests that could not be read, rejected with `malformed`.
    pub malformed: u64,
    /// Requests the robot or backend refused or failed.
    pub errors: u64,
    /// Times the robot was held because its client went away.
    pub holds_client_lost: u64,
    /// Times the robot was held because commands stopped mid-motion.
    pub holds_watchdog: u64,
    /// Milliseconds from the last motion command to the last hold.
    pub last_hold_after_ms: Option<f64>,
    /// Observations published.
    pub observations_published: u64,
    /// Clients seen to go away.
    pub clients_lost: u64,
}

/// The server's mutable state between requests.
struct Served<'a> {
    backend: &'a mut dyn BridgeBackend,
    stats: ServerStats,
    estop: bool,
    /// Held after the client vanished or went quiet mid-motion: motion waits for `home`.
    held: Option<String>,
    /// When the last motion command came, while the robot may still be moving.
    moving_since: Option<Instant>,
    /// The client that sent it, if it said (the `client` field of a request).
    moving_client: Option<String>,
    seq: u64,
    /// The last reply if it was an observation: published as produced.
    to_publish: Option<Vec<u8>>,
}

impl Served<'_> {
    fn state(&mut self) -> Value {
        let aperture = self.backend.robot().ok().and_then(|r| r.gripper_aperture().ok());
        json!({"simulated": self.backend.simulated(), "estop": self.estop, "held": self.held, "moving": self.moving_since.is_some(),
               "gripper_aperture": aperture, "stats": self.stats})
    }

    fn hold(&mut self, why: &str) {
        let after_ms = self.moving_since.map(|t| t.elapsed().as_secs_f64() * 1e3);
        if let Ok(r) = self.backend.robot() {
            let _ = r.stop();
        }
        self.moving_since = None;
        self.held = Some(why.to_string());
        self.stats.last_hold_after_ms = after_ms;
    }

    fn answer(&mut self, id: u64, request: Request) -> Result<Frame> {
        if self.estop && request.moves() {
            return Err(Error::Stopped);
        }
        if let Some(why) = &self.held
            && request.moves_on()
        {
            return Err(Error::InvalidCommand { reason: format!("the robot is held ({why}); home it first") });
        }
        let ok = |result: Value| Frame::new(json!({"id": id, "ok": true, "result": result}));
        match request {
            Request::Observe { images } => {
                let o = self.backend.robot()?.observe()?;
                Ok(observation_frame(id, &o, images))
            }
            Request::Command { camera_from_target_camera, gripper } => {
                let command = command_of(&camera_from_target_camera, gripper)?;
                self.moving_since = Some(Instant::now());
                self.backend.robot()?.command_end_effector(&command)?;
                Ok(ok(Value::Null))
            }
            Request::Gripper { aperture } => {
                self.moving_since = Some(Instant::now());
                self.backend.robot()?.command_gripper(aperture)?;
                Ok(ok(Value::Null))
            }
            Request::Home => {
                self.backend.robot()?.home()?;
                (self.moving_since, self.held) = (None, None);
                Ok(ok(Value::Null))
            }
            Request::Stop => {
                self.backend.robot()?.stop()?;
                self.moving_since = None;
                Ok(ok(Value::Null))
            }
            Request::SetStartPose { world_from_camera } => {
                let mobile = self.backend.mobile()?;
                mobile.set_start_pose(&world_from_camera.to_isometry()?)?;
                Ok(ok(json!(PoseMsg::from_isometry(&mobile.start_pose()))))
            }
            Request::StartPose => Ok(ok(json!(PoseMsg::from_isometry(&self.backend.mobile()?.start_pose())))),
            Request::Base { forward_m, turn_rad } => {
                self.moving_since = Some(Instant::now());
                self.backend.mobile()?.step_base(forward_m, turn_rad)?;
                Ok(ok(Value::Null))
            }
            Request::BasePose => Ok(ok(json!(PoseMsg::from_isometry(&self.backend.mobile()?.world_from_base()?)))),
            Request::Rest => {
                self.moving_since = None;
                Ok(ok(Value::Null))
            }
            Request::State => Ok(ok(self.state())),
            Request::Estop => {
                self.estop = true;
                self.hold("e-stop");
                Ok(ok(Value::Null))
            }
            Request::Release => {
                self.estop = false;
                Ok(ok(Value::Null))
            }
            Request::Ext { name, body } => {
                let result = self.backend.extension(&name, &body)?;
                if self.backend.replaces_robot(&name) {
                    (self.moving_since, self.held) = (None, None);
                }
                Ok(ok(result))
            }
        }
    }

    /// The reply to one request's bytes: never a panic, whatever they hold.
    fn reply(&mut self, bytes: &[u8]) -> Vec<u8> {
        self.stats.requests += 1;
        let frame = Frame::decode(bytes);
        let client = frame.as_ref().ok().and_then(|f| f.header["client"].as_str().map(str::to_string));
        let parsed = frame.and_then(|f| Request::from_frame(&f));
        if let Ok((_, request)) = &parsed
            && request.moves()
        {
            self.moving_client = client;
        }
        let frame = match parsed {
            Err(e) => {
                self.stats.malformed += 1;
                error_frame(0, ErrorKind::Malformed, &e.to_string())
            }
            Ok((id, request)) => match self.answer(id, request) {
                Ok(f) => f,
                Err(e) => {
                    self.stats.errors += 1;
                    error_reply(id, &e)
                }
            },
        };
        let bytes = frame.encode();
        if frame.header["kind"] == "observation" {
            self.to_publish = Some(bytes.clone());
        }
        bytes
    }
}

/// Nanoseconds since the Unix epoch (for latency across processes on one machine).
pub(crate) fn unix_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

/// Serves `backend` until `shutdown` is set (or the session fails), calling `on_event` with a
/// line for each thing worth logging. Returns what it did.
pub fn serve(
    backend: &mut dyn BridgeBackend,
    config: &ServerConfig,
    shutdown: &AtomicBool,
    on_event: &mut dyn FnMut(&str),
) -> Result<ServerStats> {
    let link = |what: &str, e: zenoh::Error| Error::Link(format!("{what}: {e}"));
    let session = super::session::open("router", &config.listen, config.zenoh_config.as_deref())?;
    let prefix = config.prefix.trim_end_matches('/');
    let rpc = session.declare_queryable(format!("{prefix}/rpc")).wait().map_err(|e| link("rpc queryable", e))?;
    let observations = session
        .declare_publisher(format!("{prefix}/observation"))
        .congestion_control(CongestionControl::Block)
        .wait()
        .map_err(|e| link("observation publisher", e))?;
    let states = session.declare_publisher(format!("{prefix}/state")).wait().map_err(|e| link("state publisher", e))?;
    let clients = session
        .liveliness()
        .declare_subscriber(format!("{prefix}/clients/**"))
        .wait()
        .map_err(|e| link("client liveliness", e))?;
    on_event(&format!("serving on {} under {prefix}/", config.listen.join(", ")));
    let mut served = Served {
        backend,
        stats: ServerStats::default(),
        estop: false,
        held: None,
        moving_since: None,
        moving_client: None,
        seq: 0,
        to_publish: None,
    };
    let stream_period = (config.stream_hz > 0.0).then(|| Duration::from_secs_f64(1.0 / config.stream_hz));
    let mut next_frame = Instant::now();
    while !shutdown.load(Ordering::SeqCst) {
        // Clients that went away: hold what they were moving.
        while let Ok(Some(sample)) = clients.try_recv() {
            if sample.kind() == SampleKind::Delete {
                served.stats.clients_lost += 1;
                let gone = sample.key_expr().as_str().rsplit('/').next().unwrap_or("").to_string();
                on_event(&format!("client gone: {gone}"));
                // Only the client that was moving the robot matters; one that never said who it
                // was counts as that client.
                let was_moving = served.moving_client.as_ref().is_none_or(|c| *c == gone);
                if served.moving_since.is_some() && was_moving {
                    served.stats.holds_client_lost += 1;
                    served.hold("its client went away mid-motion");
                    on_event(&format!(
                        "robot held {:.0} ms after the last command",
                        served.stats.last_hold_after_ms.unwrap_or(0.0)
                    ));
                }
            }
        }
        let wait = stream_period.map_or(Duration::from_millis(5), |_| {
            next_frame.saturating_duration_since(Instant::now()).min(Duration::from_millis(5))
        });
        match rpc.recv_timeout(wait) {
            Ok(Some(query)) => {
                let bytes = query.payload().map(|p| p.to_bytes().to_vec()).unwrap_or_default();
                let answer = served.reply(&bytes);
                if query.reply(query.key_expr().clone(), answer).wait().is_err() {
                    on_event("a reply could not be sent (the client left)");
                }
                if let Some(bytes) = served.to_publish.take()
                    && observations.put(bytes).wait().is_ok()
                {
                    served.stats.observations_published += 1;
                }
                let _ = states.put(served.state().to_string()).wait();
            }
            Ok(None) => {}
            Err(e) => {
                on_event(&format!("the rpc channel closed: {e}"));
                break;
            }
        }
        if served.moving_since.is_some_and(|t| t.elapsed() > config.watchdog) {
            served.stats.holds_watchdog += 1;
            served.hold("no command for the watchdog's period mid-motion");
            on_event("robot held: commands stopped mid-motion");
            let _ = states.put(served.state().to_string()).wait();
        }
        if let Some(period) = stream_period
            && Instant::now() >= next_frame
        {
            next_frame += period;
            // Late by more than a period (a slow request): start again from now, not in a burst.
            if next_frame < Instant::now() {
                next_frame = Instant::now() + period;
            }
            let observed = served.backend.robot().and_then(|r| r.observe());
            if let Ok(o) = observed {
                served.seq += 1;
                let mut frame = observation_frame(0, &o, config.images);
                frame.header["seq"] = served.seq.into();
                frame.header["published_unix_ns"] = unix_ns().into();
                if observations.put(frame.encode()).wait().is_ok() {
                    served.stats.observations_published += 1;
                }
            }
        }
    }
    let stats = served.stats.clone();
    let _ = session.close().wait();
    Ok(stats)
}
