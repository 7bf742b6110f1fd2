//! The client: a robot on the other side of the bridge, driven through the same traits as one in
//! process. Every request has a timeout; a server that does not answer is [`Error::Link`].

use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use nalgebra::Isometry3;

use serde_json::Value;
use zenoh::Wait;
use zenoh::handlers::FifoChannelHandler;
use zenoh::liveliness::LivelinessToken;
use zenoh::sample::Sample;

use super::protocol::{Frame, ImageEncoding, PoseMsg, Request, error_from_reply, observation_from_frame};
use crate::command::EndEffectorCommand;
use crate::observation::Observation;
use crate::traits::{EndEffector, Gripper, Home, MobileBase, Observe, StartPose, Stop};
use crate::{Error, Result};

/// How a client connects.
#[derive(Debug, Clone)]
pub struct ClientConfig {
    /// The server's endpoint (`tcp/127.0.0.1:7447`).
    pub endpoint: String,
    /// Key prefix (default [`super::DEFAULT_PREFIX`]).
    pub prefix: String,
    /// Longest wait for one answer (default 10 s: an episode reset builds a scene).
    pub timeout: Duration,
    /// How observations should carry their images.
    pub images: ImageEncoding,
    /// A zenoh configuration file (TLS, authentication) under the settings above.
    pub zenoh_config: Option<PathBuf>,
    /// Connect to a server that drives real hardware (default false: only simulators).
    pub allow_hardware: bool,
}

impl ClientConfig {
    /// Connecting to `endpoint` with the defaults.
    pub fn new(endpoint: &str) -> Self {
        Self {
            endpoint: endpoint.to_string(),
            prefix: super::DEFAULT_PREFIX.to_string(),
            timeout: Duration::from_secs(10),
            images: ImageEncoding::Png,
            zenoh_config: None,
            allow_hardware: false,
        }
    }
}

/// A robot served by a robot server.
pub struct RemoteRobot {
    session: zenoh::Session,
    config: ClientConfig,
    rpc_key: String,
    next_id: AtomicU64,
    /// The start pose the server last reported, for [`StartPose::start_pose`] when the link fails.
    last_start_pose: Mutex<Isometry3<f64>>,
    /// Tells the server this client is alive; dropped (with the process), it tells it the
    /// client is gone, and the server holds the robot.
    _alive: LivelinessToken,
}

impl std::fmt::Debug for RemoteRobot {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RemoteRobot")
            .field("endpoint", &self.config.endpoint)
            .field("prefix", &self.config.prefix)
            .finish()
    }
}

/// Observations as the server publishes them.
pub struct ObservationStream {
    subscriber: zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>,
}

impl std::fmt::Debug for ObservationStream {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("ObservationStream")
    }
}

/// A published observation.
#[derive(Debug)]
pub struct Published {
    /// Its number in the server's stream (0 for those requests produced).
    pub seq: u64,
    /// Seconds from its publication to its arrival, when the server stamped it (same-machine
    /// clocks).
    pub latency_s: Option<f64>,
    /// The observation.
    pub observation: Observation,
}

impl ObservationStream {
    /// The next published observation, or `None` after `timeout`.
    pub fn next(&self, timeout: Duration) -> Result<Option<Published>> {
        match self.subscriber.recv_timeout(timeout) {
            Ok(Some(sample)) => {
                let frame = Frame::decode(&sample.payload().to_bytes())?;
                let seq = frame.header["seq"].as_u64().unwrap_or(0);
                let latency_s = frame.header["published_unix_ns"]
                    .as_u64()
                    .map(|t| super::server::unix_ns().saturating_sub(t) as f64 / 1e9);
                Ok(Some(Published { seq, latency_s, observation: observation_from_frame(&frame)? }))
            }
            Ok(None) => Ok(None),
            Err(e) => Err(Error::Link(format!("the observation stream closed: {e}"))),
        }
    }
}

impl RemoteRobot {
    /// Connects; fails with [`Error::Link`] if no server answers at the endpoint.
    pub fn connect(config: ClientConfig) -> Result<Self> {
        let session =
            super::session::open("client", std::slice::from_ref(&config.endpoint), config.zenoh_config.as_deref())?;
        let prefix = config.prefix.trim_end_matches('/').to_string();
        let alive = session
            .liveliness()
            .declare_token(format!("{prefix}/clients/{}", session.zid()))
            .wait()
            .map_err(|e| Error::Link(format!("cannot announce this client: {e}")))?;
        let mut robot = Self {
            rpc_key: format!("{prefix}/rpc"),
            session,
            config,
            next_id: AtomicU64::new(1),
            last_start_pose: Mutex::new(Isometry3::identity()),
            _alive: alive,
        };
        // Fail now, not at the first skill step, if nothing serves this prefix.
        let state = robot.server_state()?;
        if state["simulated"] != true && !robot.config.allow_hardware {
            return Err(Error::Link(format!(
                "the robot server at {} drives real hardware; moving it needs the explicit opt-in \
                 (--allow-hardware-motion)",
                robot.config.endpoint
            )));
        }
        Ok(robot)
    }

    /// Sends `request`; the reply frame if it succeeded, its error otherwise.
    fn call(&self, request: &Request) -> Result<Frame> {
        let id = self.next_id.fetch_add(1, Ordering::Relaxed);
        let started = Instant::now();
        let replies = self
            .session
            .get(&self.rpc_key)
            .payload({
                let mut frame = request.to_frame(id);
                frame.header["client"] = self.session.zid().to_string().into();
                frame.encode()
            })
            .timeout(self.config.timeout)
            .wait()
            .map_err(|e| Error::Link(format!("cannot send to the robot server at {}: {e}", self.config.endpoint)))?;
        let no_answer = || {
            let waited_s = started.elapsed().as_secs_f64();
            if waited_s < self.config.timeout.as_secs_f64() / 2.0 {
                // zenoh gave up at once: nothing serves the key any more.
                format!(
                    "the robot server at {} is gone (no route to it after {waited_s:.2} s): is it running?",
                    self.config.endpoint
                )
            } else {
                format!(
                    "no answer from the robot server at {} after {waited_s:.1} s (the timeout is {:.1} s): is it running?",
                    self.config.endpoint,
                    self.config.timeout.as_secs_f64()
                )
            }
        };
        let reply = replies.recv().map_err(|_| Error::Link(no_answer()))?;
        let sample = reply.result().map_err(|e| {
            // zenoh answers for a server that is gone with an error reply ("Timeout").
            let why = String::from_utf8_lossy(&e.payload().to_bytes()).into_owned();
            Error::Link(format!("{} ({why})", no_answer()))
        })?;
        let frame = Frame::decode(&sample.payload().to_bytes())?;
        if frame.header["ok"] != true {
            return Err(error_from_reply(&frame.header));
        }
        if frame.header["id"].as_u64() != Some(id) {
            return Err(Error::Protocol(format!("reply to request {} came for {id}", frame.header["id"])));
        }
        Ok(frame)
    }

    /// A backend request of the server (`ext`), and its result.
    pub fn extension(&mut self, name: &str, body: Value) -> Result<Value> {
        Ok(self.call(&Request::Ext { name: name.to_string(), body })?.header["result"].clone())
    }

    /// Tells the server the robot is at rest until the next motion request: call it before
    /// anything slow (a model call), so that the watchdog does not hold a robot that is only
    /// waiting.
    pub fn rest(&mut self) -> Result<()> {
        self.call(&Request::Rest).map(|_| ())
    }

    /// The server's state: e-stop, hold, counters.
    pub fn server_state(&mut self) -> Result<Value> {
        Ok(self.call(&Request::State)?.header["result"].clone())
    }

    /// Presses the server's e-stop.
    pub fn estop(&mut self) -> Result<()> {
        self.call(&Request::Estop).map(|_| ())
    }

    /// Releases it.
    pub fn release(&mut self) -> Result<()> {
        self.call(&Request::Release).map(|_| ())
    }

    /// Subscribes to the observations the server publishes.
    pub fn observations(&self) -> Result<ObservationStream> {
        let key = format!("{}/observation", self.config.prefix.trim_end_matches('/'));
        let subscriber = self
            .session
            .declare_subscriber(key)
            .wait()
            .map_err(|e| Error::Link(format!("cannot subscribe to observations: {e}")))?;
        Ok(ObservationStream { subscriber })
    }
}

impl Observe for RemoteRobot {
    fn observe(&mut self) -> Result<Observation> {
        let images = self.config.images;
        observation_from_frame(&self.call(&Request::Observe { images })?)
    }
}

impl EndEffector for RemoteRobot {
    fn command_end_effector(&mut self, command: &EndEffectorCommand) -> Result<()> {
        command.validate()?;
        let pose = PoseMsg::from_isometry(&command.camera_from_target_camera);
        self.call(&Request::Command { camera_from_target_camera: pose, gripper: command.gripper }).map(|_| ())
    }
}

impl Gripper for RemoteRobot {
    fn gripper_aperture(&mut self) -> Result<f64> {
        self.server_state()?["gripper_aperture"]
            .as_f64()
            .ok_or_else(|| Error::Protocol("the server's state has no gripper aperture".into()))
    }

    fn command_gripper(&mut self, gripper: f64) -> Result<()> {
        self.call(&Request::Gripper { aperture: gripper }).map(|_| ())
    }
}

impl Home for RemoteRobot {
    fn home(&mut self) -> Result<()> {
        self.call(&Request::Home).map(|_| ())
    }
}

impl Stop for RemoteRobot {
    fn stop(&mut self) -> Result<()> {
        self.call(&Request::Stop).map(|_| ())
    }
}

/// A pose in a reply's result.
fn result_pose(frame: &Frame) -> Result<Isometry3<f64>> {
    let pose: PoseMsg = serde_json::from_value(frame.header["result"].clone())
        .map_err(|e| Error::Protocol(format!("the server sent no pose ({e}): {}", frame.header["result"])))?;
    pose.to_isometry()
}

impl StartPose for RemoteRobot {
    fn set_start_pose(&mut self, world_from_camera: &Isometry3<f64>) -> Result<()> {
        let pose = PoseMsg::from_isometry(world_from_camera);
        let start = result_pose(&self.call(&Request::SetStartPose { world_from_camera: pose })?)?;
        if let Ok(mut last) = self.last_start_pose.lock() {
            *last = start;
        }
        Ok(())
    }

    /// The server's start pose; if the link fails, the last one it reported (the failure then
    /// shows at the next motion request).
    fn start_pose(&self) -> Isometry3<f64> {
        let last = || self.last_start_pose.lock().map_or_else(|_| Isometry3::identity(), |p| *p);
        match self.call(&Request::StartPose).and_then(|f| result_pose(&f)) {
            Ok(pose) => {
                if let Ok(mut l) = self.last_start_pose.lock() {
                    *l = pose;
                }
                pose
            }
            Err(_) => last(),
        }
    }
}

impl MobileBase for RemoteRobot {
    fn world_from_base(&mut self) -> Result<Isometry3<f64>> {
        result_pose(&self.call(&Request::BasePose)?)
    }

    fn step_base(&mut self, forward_m: f64, turn_rad: f64) -> Result<()> {
        if !(forward_m.is_finite() && turn_rad.is_finite()) {
            return Err(Error::InvalidCommand { reason: "non-finite base motion".into() });
        }
        self.call(&Request::Base { forward_m, turn_rad }).map(|_| ())
    }
}
