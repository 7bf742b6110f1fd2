//! The zenoh bridge on loopback: a robot served by one thread and driven by clients in another,
//! as if in process; malformed messages rejected and counted; the e-stop; a client that goes away
//! mid-motion gets its robot held; a server that goes away fails the client's requests clearly.
#![cfg(feature = "zenoh")]
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use capstan_robots::bridge::protocol::{Frame, Request};
use capstan_robots::bridge::{BridgeBackend, ClientConfig, RemoteRobot, ServerConfig, ServerStats, serve};
use capstan_robots::{DummyRobot, EndEffector, EndEffectorCommand, Error, Home, MobileBase, Observe, Robot, StartPose};
use nalgebra::Isometry3;
use zenoh::Wait;

struct Dummy(DummyRobot);

impl BridgeBackend for Dummy {
    fn robot(&mut self) -> capstan_robots::Result<&mut dyn Robot> {
        Ok(&mut self.0)
    }
    fn mobile(&mut self) -> capstan_robots::Result<&mut dyn capstan_robots::MobileManipulator> {
        Ok(&mut self.0)
    }
    fn simulated(&self) -> bool {
        true
    }
}

fn free_endpoint() -> String {
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    format!("tcp/127.0.0.1:{port}")
}

struct Served {
    endpoint: String,
    shutdown: Arc<AtomicBool>,
    thread: JoinHandle<(Dummy, ServerStats, Vec<String>)>,
}

fn start(watchdog: Duration) -> Served {
    let config = ServerConfig { watchdog, ..ServerConfig::new(&free_endpoint()) };
    serve_dummy(config, Isometry3::translation(0.0, 0.0, 1.0))
}

/// A dummy robot with its camera at `world_from_camera`, served with `config` on a thread.
fn serve_dummy(config: ServerConfig, world_from_camera: Isometry3<f64>) -> Served {
    let endpoint = config.listen[0].clone();
    let shutdown = Arc::new(AtomicBool::new(false));
    let flag = shutdown.clone();
    let (ready_tx, ready) = std::sync::mpsc::channel();
    let thread = std::thread::spawn(move || {
        let mut backend = Dummy(DummyRobot::new(world_from_camera));
        let mut events = Vec::new();
        let stats = serve(&mut backend, &config, &flag, &mut |e| {
            if e.starts_with("serving") {
                let _ = ready_tx.send(());
            }
            events.push(e.to_string());
        })
        .unwrap();
        (backend, stats, events)
    });
    ready.recv_timeout(Duration::from_secs(20)).expect("the server started");
    Served { endpoint, shutdown, thread }
}

fn stop(s: Served) -> (Dummy, ServerStats, Vec<String>) {
    s.shutdown.store(true, Ordering::SeqCst);
    s.thread.join().unwrap()
}

fn client(endpoint: &str) -> RemoteRobot {
    connect_with(endpoint, None).unwrap()
}

/// A client of `endpoint` on top of the zenoh configuration file `zenoh_config`, if given.
fn connect_with(endpoint: &str, zenoh_config: Option<std::path::PathBuf>) -> capstan_robots::Result<RemoteRobot> {
    RemoteRobot::connect(ClientConfig { timeout: Duration::from_secs(2), zenoh_config, ..ClientConfig::new(endpoint) })
}

fn step() -> EndEffectorCommand {
    EndEffectorCommand { camera_from_target_camera: Isometry3::translation(0.01, 0.0, 0.02), gripper: 0.5 }
}

#[test]
fn a_served_robot_behaves_as_in_process_and_bad_messages_are_counted() {
    let served = start(Duration::from_secs(5));
    let mut robot = client(&served.endpoint);
    let mut local = DummyRobot::new(Isometry3::translation(0.0, 0.0, 1.0));
    for _ in 0..3 {
        robot.command_end_effector(&step()).unwrap();
        local.command_end_effector(&step()).unwrap();
    }
    let (remote_obs, local_obs) = (robot.observe().unwrap(), local.observe().unwrap());
    assert_eq!(remote_obs.world_from_camera, local_obs.world_from_camera, "poses cross bit for bit");
    assert_eq!((remote_obs.rgb, remote_obs.depth), (local_obs.rgb, local_obs.depth));

    // Garbage, wrong versions, unknown ops and bad poses: each answered `malformed` or refused.
    let raw = zenoh::open({
        let mut c = zenoh::Config::default();
        c.insert_json5("mode", "\"client\"").unwrap();
        c.insert_json5("connect/endpoints", &format!("[\"{}\"]", served.endpoint)).unwrap();
        c.insert_json5("scouting/multicast/enabled", "false").unwrap();
        c
    })
    .wait()
    .unwrap();
    let mut bad_version = Request::Home.to_frame(5).encode();
    bad_version[4] = 7;
    let garbage: Vec<Vec<u8>> = vec![
        Vec::new(),
        b"{\"op\": \"home\"}".to_vec(),
        b"CAPB\x01\x00\xff\xff\xff\x7f".to_vec(),
        bad_version,
        Frame::new(serde_json::json!({"id": 9, "op": "teleport"})).encode(),
        vec![0xff; 100_000],
    ];
    for bytes in &garbage {
        let replies =
            raw.get("capstan/v1/robot/rpc").payload(bytes.clone()).timeout(Duration::from_secs(2)).wait().unwrap();
        let reply = Frame::decode(&replies.recv().unwrap().result().unwrap().payload().to_bytes()).unwrap();
        assert_eq!(reply.header["error"]["kind"], "malformed", "{:?}", reply.header);
    }
    let not_unit = r#"{"op": "command", "camera_from_target_camera": {"translation_m": [0, 0, 0], "rotation_xyzw": [0, 0, 0, 3]}, "gripper": 1}"#;
    let mut header: serde_json::Value = serde_json::from_str(not_unit).unwrap();
    header["id"] = 10.into();
    let replies = raw.get("capstan/v1/robot/rpc").payload(Frame::new(header).encode()).wait().unwrap();
    let reply = Frame::decode(&replies.recv().unwrap().result().unwrap().payload().to_bytes()).unwrap();
    assert_eq!(reply.header["ok"], false);
    // And the server still serves.
    robot.command_end_effector(&step()).unwrap();

    // The e-stop latches: no motion, not even homing, until released.
    robot.estop().unwrap();
    assert!(matches!(robot.command_end_effector(&step()), Err(Error::Stopped)));
    assert!(matches!(robot.home(), Err(Error::Stopped)));
    robot.release().unwrap();
    robot.home().unwrap();
    robot.command_end_effector(&step()).unwrap();
    drop(raw);
    drop(robot);
    let (backend, stats, _) = stop(served);
    assert_eq!(stats.malformed, garbage.len() as u64);
    assert_eq!(backend.0.commands.len(), 5, "refused commands never reached the robot");
    println!("{stats:?}");
}

#[test]
fn a_client_gone_mid_motion_gets_its_robot_held_and_a_dead_server_fails_requests_clearly() {
    let served = start(Duration::from_secs(5));
    let mut robot = client(&served.endpoint);
    robot.command_end_effector(&step()).unwrap();
    // A bystander that only looked comes and goes: the robot keeps moving.
    let mut bystander = client(&served.endpoint);
    bystander.observe().unwrap();
    drop(bystander);
    std::thread::sleep(Duration::from_millis(100));
    robot.command_end_effector(&step()).unwrap();
    // The client goes away without a word (its session closes, as when the process dies).
    drop(robot);
    let deadline = std::time::Instant::now() + Duration::from_secs(3);
    let mut watcher = client(&served.endpoint);
    let state = loop {
        let s = watcher.server_state().unwrap();
        if s["held"].is_string() || std::time::Instant::now() > deadline {
            break s;
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    assert!(state["held"].as_str().unwrap_or("").contains("went away"), "{state}");
    let held_after_ms = state["stats"]["last_hold_after_ms"].as_f64().unwrap();
    assert!(held_after_ms < 200.0, "held {held_after_ms} ms after the last command");
    // Held: motion waits for a home.
    assert!(watcher.command_end_effector(&step()).is_err());
    watcher.home().unwrap();
    watcher.command_end_effector(&step()).unwrap();

    let (_, stats, events) = stop(served);
    assert_eq!(stats.holds_client_lost, 1, "{events:?}");
    // The server is gone: the next request fails with a link error, not a hang or a panic.
    let started = std::time::Instant::now();
    let e = watcher.observe().unwrap_err();
    assert!(matches!(e, Error::Link(_)), "{e}");
    assert!(started.elapsed() < Duration::from_secs(4), "{:?}", started.elapsed());
    println!("held {held_after_ms:.1} ms after the last command; then: {e}");
}

#[test]
fn the_watchdog_holds_a_robot_whose_commands_stop_mid_motion() {
    let served = start(Duration::from_millis(100));
    let mut robot = client(&served.endpoint);
    robot.command_end_effector(&step()).unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let state = robot.server_state().unwrap();
    assert!(state["held"].as_str().unwrap_or("").contains("no command"), "{state}");
    let (_, stats, _) = stop(served);
    assert_eq!(stats.holds_watchdog, 1);
    let after = stats.last_hold_after_ms.unwrap();
    assert!((100.0..200.0).contains(&after), "{after}");
    // No server at all: connecting says where it looked.
    let e =
        RemoteRobot::connect(ClientConfig { timeout: Duration::from_secs(1), ..ClientConfig::new(&free_endpoint()) })
            .unwrap_err();
    assert!(e.to_string().contains("127.0.0.1"), "{e}");
}

#[test]
fn authentication_comes_from_the_zenoh_configuration() {
    let dir = std::env::temp_dir().join(format!("capstan-bridge-auth-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let dictionary = dir.join("users.txt");
    std::fs::write(&dictionary, "operator:op-secret-1\n").unwrap();
    let server_config = dir.join("server.json5");
    std::fs::write(
        &server_config,
        format!("{{transport: {{auth: {{usrpwd: {{dictionary_file: \"{}\"}}}}}}}}", dictionary.display()),
    )
    .unwrap();
    let (good, bad) = (dir.join("good.json5"), dir.join("bad.json5"));
    std::fs::write(&good, "{transport: {auth: {usrpwd: {user: \"operator\", password: \"op-secret-1\"}}}}").unwrap();
    std::fs::write(&bad, "{transport: {auth: {usrpwd: {user: \"operator\", password: \"guess\"}}}}").unwrap();

    let endpoint = free_endpoint();
    let served = serve_dummy(
        ServerConfig { zenoh_config: Some(server_config), ..ServerConfig::new(&endpoint) },
        Isometry3::identity(),
    );
    let connect = |file| connect_with(&endpoint, file);
    assert!(connect(None).is_err(), "no credentials");
    assert!(connect(Some(bad)).is_err(), "a wrong password");
    let mut robot = connect(Some(good)).unwrap();
    robot.observe().unwrap();
    drop(robot);
    stop(served);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_mobile_manipulator_drives_homes_and_rests_over_the_bridge() {
    let served = start(Duration::from_millis(100));
    let mut robot = client(&served.endpoint);
    let mut local = DummyRobot::new(Isometry3::translation(0.0, 0.0, 1.0));
    // The base and the start pose behave as in process.
    for (forward_m, turn_rad) in [(0.1, 0.0), (0.05, 0.3), (0.0, -0.2)] {
        robot.step_base(forward_m, turn_rad).unwrap();
        local.step_base(forward_m, turn_rad).unwrap();
    }
    assert_eq!(robot.world_from_base().unwrap(), local.world_from_base);
    assert_eq!(robot.observe().unwrap().world_from_camera, local.world_from_camera);
    let start = Isometry3::translation(0.3, -0.2, 0.9);
    robot.set_start_pose(&start).unwrap();
    assert_eq!(robot.start_pose(), start);
    robot.home().unwrap();
    assert_eq!(robot.observe().unwrap().world_from_camera, start);
    // Out of reach is the same typed error as in process, with the IK's remaining error.
    let e = robot.set_start_pose(&Isometry3::translation(3.0, 0.0, 0.0)).unwrap_err();
    assert!(matches!(e, Error::Unreachable { position_error_m, .. } if position_error_m > 1.0), "{e}");
    assert!(robot.step_base(f64::NAN, 0.0).is_err());
    // A client that rests after moving is waiting, not gone quiet mid-motion: no hold.
    robot.step_base(0.05, 0.0).unwrap();
    robot.rest().unwrap();
    std::thread::sleep(Duration::from_millis(300));
    assert!(robot.server_state().unwrap()["held"].is_null());
    // Without the rest the watchdog holds it, and a held robot's base does not move until homed.
    robot.step_base(0.05, 0.0).unwrap();
    std::thread::sleep(Duration::from_millis(300));
    assert!(robot.server_state().unwrap()["held"].is_string());
    let e = robot.step_base(0.05, 0.0).unwrap_err();
    assert!(e.to_string().contains("held"), "{e}");
    robot.home().unwrap();
    robot.step_base(0.05, 0.0).unwrap();
    robot.rest().unwrap();
    let (_, stats, _) = stop(served);
    assert_eq!(stats.holds_watchdog, 1);
}

#[test]
fn tls_comes_from_the_zenoh_configuration() {
    let tls = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/tls");
    let dir = std::env::temp_dir().join(format!("capstan-bridge-tls-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = |name: &str| tls.join(name).display().to_string();
    let server_config = dir.join("server.json5");
    std::fs::write(
        &server_config,
        format!(
            "{{transport: {{link: {{tls: {{listen_private_key: \"{}\", listen_certificate: \"{}\"}}}}}}}}",
            file("server.key"),
            file("server.pem")
        ),
    )
    .unwrap();
    let client_config = dir.join("client.json5");
    std::fs::write(
        &client_config,
        format!("{{transport: {{link: {{tls: {{root_ca_certificate: \"{}\"}}}}}}}}", file("ca.pem")),
    )
    .unwrap();
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let endpoint = format!("tls/localhost:{port}");
    let served = serve_dummy(
        ServerConfig { zenoh_config: Some(server_config), ..ServerConfig::new(&endpoint) },
        Isometry3::identity(),
    );
    // Without the CA the server's certificate is not trusted; plain TCP finds no one there.
    assert!(connect_with(&endpoint, None).is_err(), "a client that does not trust the CA");
    assert!(connect_with(&format!("tcp/127.0.0.1:{port}"), Some(client_config.clone())).is_err(), "plain TCP");
    let mut robot = connect_with(&endpoint, Some(client_config)).unwrap();
    robot.command_end_effector(&step()).unwrap();
    assert!((robot.observe().unwrap().world_from_camera.translation.z - 0.02).abs() < 1e-12);
    drop(robot);
    stop(served);
    let _ = std::fs::remove_dir_all(&dir);
}
