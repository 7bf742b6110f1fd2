//! `capstan robot-server`, the `--robot` option of the evaluation commands, and
//! `capstan bridge bench`: serving a robot over zenoh and using one served elsewhere.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use capstan_harness::episode_world::{ArmChoice, SimBackend};
use capstan_harness::eval::{EvalRobot, RemoteHost};
use capstan_harness::mission_world::MissionRobot;
use capstan_robots::bridge::protocol::ImageEncoding;
use capstan_robots::bridge::{BridgeBackend, ClientConfig, RemoteRobot, ServerConfig, serve};
use capstan_robots::{EndEffector, EndEffectorCommand, Gripper, Home, Observation, Observe, Robot, Stop};
use clap::{Args, ValueEnum};
use serde_json::json;

/// How images cross the bridge, on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub(crate) enum ImagesArg {
    /// Colour as lossless PNG, depth and segmentation raw: results identical to in process.
    Png,
    /// Everything raw (largest, cheapest to encode).
    Raw,
    /// Colour as PNG, depth as 16-bit millimetre PNG (smallest; depth rounded to 1 mm).
    PngDepthMm,
}

impl From<ImagesArg> for ImageEncoding {
    fn from(a: ImagesArg) -> Self {
        match a {
            ImagesArg::Png => ImageEncoding::Png,
            ImagesArg::Raw => ImageEncoding::Raw,
            ImagesArg::PngDepthMm => ImageEncoding::PngDepthMm,
        }
    }
}

/// What a robot server serves.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub(crate) enum BackendArg {
    /// The built-in simulator, episode by episode, as clients reset it.
    Sim,
}

/// `capstan robot-server`.
#[derive(Debug, Args)]
pub(crate) struct RobotServerArgs {
    /// What to serve. A real robot's driver implements the same protocol (docs/BRIDGE.md).
    #[arg(long, value_enum, default_value = "sim")]
    backend: BackendArg,
    /// Zenoh endpoint to listen on.
    #[arg(long, default_value = "tcp/127.0.0.1:7447")]
    listen: String,
    /// Key prefix the robot is served under.
    #[arg(long, default_value = capstan_robots::bridge::DEFAULT_PREFIX)]
    prefix: String,
    /// Hold the robot when no command follows a motion command for this long, ms.
    #[arg(long, default_value_t = 1000)]
    watchdog_ms: u64,
    /// How published observations carry their images.
    #[arg(long, value_enum, default_value = "png")]
    images: ImagesArg,
    /// Publish observations at this rate between requests (0: only those requests produce).
    #[arg(long, default_value_t = 0.0)]
    stream_hz: f64,
    /// A zenoh configuration file (TLS, user/password authentication) to start from.
    #[arg(long)]
    zenoh_config: Option<PathBuf>,
}

/// `--robot` and its connection options on `run`, `mission`, `eval`, `demo` and `bench`.
#[derive(Debug, Clone, Args)]
pub(crate) struct RobotArgs {
    /// Where it runs: `sim` (the built-in simulator: the Stretch for `run` and `mission`, the CAP
    /// gripper floating for `eval`), `fr3`, `xarm6` or `ur3e` (`eval`, `demo` and `bench` only: the
    /// simulator with the gripper on that arm, every command through its IK), or `zenoh:ENDPOINT`
    /// (a `capstan robot-server` at, e.g., zenoh:tcp/127.0.0.1:7447).
    #[arg(long, default_value = "sim")]
    robot: String,
    /// Remote robot: longest wait for one answer, s.
    #[arg(long, default_value_t = 10.0)]
    robot_timeout_s: f64,
    /// Remote robot: the server's key prefix.
    #[arg(long, default_value = capstan_robots::bridge::DEFAULT_PREFIX)]
    robot_prefix: String,
    /// Remote robot: a zenoh configuration file (TLS, authentication).
    #[arg(long)]
    robot_zenoh_config: Option<PathBuf>,
    /// Allow motion on a server that drives real hardware (refused otherwise).
    #[arg(long)]
    allow_hardware_motion: bool,
    /// Arms: move without the embodiment's speed caps (150 mm/s, 45 deg/s). With them, a faster
    /// step is carried out at the capped speed in sub-steps, as the authors' xArm controller does.
    #[arg(long)]
    no_speed_caps: bool,
}

impl RobotArgs {
    /// Where the episodes run; a remote robot is connected to now.
    pub(crate) fn eval_robot(&self) -> Result<EvalRobot> {
        if self.robot == "sim" {
            return Ok(EvalRobot::Sim);
        }
        if ["fr3", "xarm6", "ur3e"].contains(&self.robot.as_str()) {
            let arm = ArmChoice { name: self.robot.clone(), speed_caps: !self.no_speed_caps };
            return Ok(EvalRobot::Arm(arm));
        }
        let Some(endpoint) = self.robot.strip_prefix("zenoh:") else {
            bail!(
                "--robot takes sim, fr3, xarm6, ur3e or zenoh:ENDPOINT (such as zenoh:tcp/127.0.0.1:7447), not {:?}",
                self.robot
            );
        };
        Ok(EvalRobot::Remote(self.remote_host(endpoint)?))
    }

    /// Where a mission's Stretch is; a remote robot is connected to now.
    pub(crate) fn mission_robot(&self) -> Result<MissionRobot> {
        match self.robot.as_str() {
            "sim" => Ok(MissionRobot::Sim),
            "fr3" | "xarm6" | "ur3e" => bail!(
                "--robot {}: missions need a mobile manipulator, and the simulator's is the Stretch \
                 (--robot sim, or zenoh:ENDPOINT for one behind a robot server); the arms run `eval`, `demo` and `bench`",
                self.robot
            ),
            other => match other.strip_prefix("zenoh:") {
                Some(endpoint) => Ok(MissionRobot::Remote(self.remote_host(endpoint)?)),
                None => {
                    bail!("--robot takes sim or zenoh:ENDPOINT (such as zenoh:tcp/127.0.0.1:7447) here, not {other:?}")
                }
            },
        }
    }

    /// What `--robot` says, for a recording's metadata.
    pub(crate) fn label(&self) -> &str {
        &self.robot
    }

    /// The robot server at `endpoint`, connected to now so that a wrong endpoint fails first.
    fn remote_host(&self, endpoint: &str) -> Result<Arc<RemoteHost>> {
        if !(self.robot_timeout_s.is_finite() && self.robot_timeout_s > 0.0 && self.robot_timeout_s <= 3600.0) {
            bail!("--robot-timeout-s must be a positive number of seconds, at most 3600");
        }
        let config = ClientConfig {
            prefix: self.robot_prefix.clone(),
            timeout: Duration::from_secs_f64(self.robot_timeout_s),
            zenoh_config: self.robot_zenoh_config.clone(),
            allow_hardware: self.allow_hardware_motion,
            ..ClientConfig::new(endpoint)
        };
        Ok(Arc::new(RemoteHost::connect(config)?))
    }
}

/// `capstan robot-server`.
pub(crate) fn robot_server(args: &RobotServerArgs) -> Result<ExitCode> {
    if !(args.stream_hz.is_finite() && args.stream_hz >= 0.0) {
        bail!("--stream-hz must be 0 or a positive rate");
    }
    let config = ServerConfig {
        listen: vec![args.listen.clone()],
        prefix: args.prefix.clone(),
        watchdog: Duration::from_millis(args.watchdog_ms.max(1)),
        images: args.images.into(),
        stream_hz: args.stream_hz,
        zenoh_config: args.zenoh_config.clone(),
    };
    let shutdown = Arc::new(AtomicBool::new(false));
    let flag = shutdown.clone();
    ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst)).context("cannot install the Ctrl-C handler")?;
    let mut backend = match args.backend {
        BackendArg::Sim => SimBackend::new(capstan_sim::SimParams::default()),
    };
    let stats = serve(&mut backend, &config, &shutdown, &mut |event| eprintln!("robot-server: {event}"))?;
    eprintln!("robot-server: stopped; {}", serde_json::to_string(&stats)?);
    Ok(ExitCode::SUCCESS)
}

/// A robot that answers at once with one fixed frame: the bridge's cost alone.
struct FixedFrame(Observation);

impl Observe for FixedFrame {
    fn observe(&mut self) -> capstan_robots::Result<Observation> {
        Ok(self.0.clone())
    }
}

impl EndEffector for FixedFrame {
    fn command_end_effector(&mut self, _: &EndEffectorCommand) -> capstan_robots::Result<()> {
        Ok(())
    }
}

impl Gripper for FixedFrame {
    fn gripper_aperture(&mut self) -> capstan_robots::Result<f64> {
        Ok(self.0.gripper_aperture)
    }
    fn command_gripper(&mut self, _: f64) -> capstan_robots::Result<()> {
        Ok(())
    }
}

impl Home for FixedFrame {
    fn home(&mut self) -> capstan_robots::Result<()> {
        Ok(())
    }
}

impl Stop for FixedFrame {
    fn stop(&mut self) -> capstan_robots::Result<()> {
        Ok(())
    }
}

impl BridgeBackend for FixedFrame {
    fn robot(&mut self) -> capstan_robots::Result<&mut dyn Robot> {
        Ok(self)
    }
    fn simulated(&self) -> bool {
        true
    }
}

/// `capstan bridge bench`.
#[derive(Debug, Args)]
pub(crate) struct BridgeBenchArgs {
    /// Round trips per measurement.
    #[arg(long, default_value = "1000", value_parser = crate::cli::parse_positive)]
    calls: usize,
    /// Length of the streaming test, s.
    #[arg(long, default_value_t = 60.0)]
    stream_s: f64,
    /// Rate of the streaming test, Hz.
    #[arg(long, default_value_t = 30.0)]
    stream_hz: f64,
    /// Also write the figures as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
}

fn quantiles_ms(times: &[f64]) -> (f64, f64) {
    let q = |p| capstan_agent::percentile(times, p).unwrap_or(f64::NAN) * 1e3;
    (q(0.5), q(0.99))
}

/// `capstan bridge bench`: a server with a fixed 224x224 RGB-D frame on loopback, in this
/// process, and a client: request round trips, then a published stream.
pub(crate) fn bench(args: &BridgeBenchArgs) -> Result<ExitCode> {
    if !(args.stream_s > 0.0 && args.stream_hz > 0.0) {
        bail!("--stream-s and --stream-hz must be positive");
    }
    let (_, mut sim) = capstan_sim::pick_task(0, &capstan_sim::PickSceneConfig::default(), Default::default())?;
    let frame = sim.observe()?;
    let (w, h) = (frame.rgb.width(), frame.rgb.height());
    let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let shutdown = Arc::new(AtomicBool::new(false));
    let mut config = ServerConfig::new(&endpoint);
    config.stream_hz = 0.0;
    let (ready_tx, ready) = std::sync::mpsc::channel();
    let (flag, served) = (shutdown.clone(), config.clone());
    let mut backend = FixedFrame(frame.clone());
    let server = std::thread::spawn(move || {
        serve(&mut backend, &served, &flag, &mut |e| {
            if e.starts_with("serving") {
                let _ = ready_tx.send(());
            }
        })
    });
    ready.recv_timeout(Duration::from_secs(20)).context("the bench's server did not start")?;
    let mut robot = RemoteRobot::connect(ClientConfig::new(&endpoint))?;
    let mut rows = Vec::new();
    let command = EndEffectorCommand { camera_from_target_camera: nalgebra::Isometry3::identity(), gripper: 1.0 };
    for images in [ImageEncoding::Png, ImageEncoding::Raw] {
        let mut client = RemoteRobot::connect(ClientConfig { images, ..ClientConfig::new(&endpoint) })?;
        let mut times = Vec::with_capacity(args.calls);
        for _ in 0..args.calls {
            let t = Instant::now();
            client.observe()?;
            times.push(t.elapsed().as_secs_f64());
        }
        rows.push((format!("observe, {w}x{h} RGB-D, {images:?}"), quantiles_ms(&times)));
    }
    let mut times = Vec::with_capacity(args.calls);
    for _ in 0..args.calls {
        let t = Instant::now();
        robot.command_end_effector(&command)?;
        times.push(t.elapsed().as_secs_f64());
    }
    rows.push(("command round trip".to_string(), quantiles_ms(&times)));
    shutdown.store(true, Ordering::SeqCst);
    let _ = server.join();

    // The stream: a server publishing at the rate, a subscriber counting what arrives.
    let shutdown = Arc::new(AtomicBool::new(false));
    config.stream_hz = args.stream_hz;
    let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
    config.listen = vec![format!("tcp/127.0.0.1:{port}")];
    let (ready_tx, ready) = std::sync::mpsc::channel();
    let (flag, served) = (shutdown.clone(), config.clone());
    let mut backend = FixedFrame(frame);
    let server = std::thread::spawn(move || {
        serve(&mut backend, &served, &flag, &mut |e| {
            if e.starts_with("serving") {
                let _ = ready_tx.send(());
            }
        })
    });
    ready.recv_timeout(Duration::from_secs(20)).context("the bench's server did not start")?;
    let client = RemoteRobot::connect(ClientConfig::new(&config.listen[0]))?;
    let stream = client.observations()?;
    let bar = crate::cli::progress_bar((args.stream_s * args.stream_hz).round() as usize, "stream", "frames");
    let (mut first, mut last, mut received, mut gaps) = (None, 0u64, 0u64, 0u64);
    let mut latencies = Vec::new();
    let started = Instant::now();
    while started.elapsed().as_secs_f64() < args.stream_s {
        let Some(p) = stream.next(Duration::from_secs(1))? else { continue };
        first.get_or_insert(p.seq);
        if last != 0 && p.seq != last + 1 {
            gaps += p.seq.saturating_sub(last + 1);
        }
        last = p.seq;
        received += 1;
        latencies.extend(p.latency_s);
        bar.inc(1);
    }
    bar.finish_and_clear();
    shutdown.store(true, Ordering::SeqCst);
    let stats = server.join().map_err(|_| anyhow::anyhow!("the bench's server panicked"))??;
    let span = last.saturating_sub(first.unwrap_or(0)) + 1;
    let rate = received as f64 / started.elapsed().as_secs_f64();
    let (l50, l99) = quantiles_ms(&latencies);
    println!("zenoh bridge on loopback, {w}x{h} RGB-D frames, {} calls each:", args.calls);
    for (what, (p50, p99)) in &rows {
        println!("  {what:36} median {p50:7.3} ms  p99 {p99:7.3} ms");
    }
    println!("  {:36} median {l50:7.3} ms  p99 {l99:7.3} ms", "observation publish -> client");
    println!(
        "  stream {:.0} s at {} Hz: {received} frames received ({rate:.2} Hz), {gaps} dropped of {span} in sequence; server published {}",
        args.stream_s, args.stream_hz, stats.observations_published
    );
    if let Some(path) = &args.json {
        let out = json!({
            "calls": args.calls, "frame": [w, h],
            "round_trips": rows.iter().map(|(what, (p50, p99))| json!({"what": what, "p50_ms": p50, "p99_ms": p99})).collect::<Vec<_>>(),
            "publish_to_client_ms": {"p50": l50, "p99": l99},
            "stream": {"seconds": args.stream_s, "hz": args.stream_hz, "received": received, "dropped": gaps,
                       "published": stats.observations_published},
        });
        crate::cli::write_json(path, &out)?;
    }
    Ok(ExitCode::SUCCESS)
}
