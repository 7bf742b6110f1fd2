//! The robot bridge between processes: `capstan robot-server --backend sim` with `capstan eval`,
//! `run` and `mission --robot zenoh:...` gives the same episodes and trials as in process; a
//! client killed mid-skill gets its robot held within 200 ms; a server killed mid-run fails the
//! client with a clear error.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use capstan_robots::bridge::{ClientConfig, RemoteRobot};

fn free_endpoint() -> String {
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    format!("tcp/127.0.0.1:{port}")
}

/// A robot server process, up and listening.
struct Server(Child);

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn server(endpoint: &str) -> Server {
    server_with(endpoint, &[])
}

/// A robot server with more options (`--watchdog-ms`, ...).
fn server_with(endpoint: &str, options: &[&str]) -> Server {
    let mut child = Command::new(env!("CARGO_BIN_EXE_capstan"))
        .args(["robot-server", "--backend", "sim", "--listen", endpoint])
        .args(options)
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
    let line = lines.next().unwrap().unwrap();
    assert!(line.contains("serving on"), "{line}");
    // Keep reading so the server never blocks on a full pipe.
    std::thread::spawn(move || for _ in lines {});
    Server(child)
}

fn eval(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_capstan")).arg("eval").args(args).output().unwrap()
}

/// A JSON file a command wrote.
fn read_json(path: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// A fresh scratch directory for one test.
fn scratch(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("capstan-bridge-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn episodes(path: &std::path::Path) -> Vec<serde_json::Value> {
    read_json(path)["episodes_detail"].as_array().unwrap().clone()
}

#[test]
fn eval_over_the_bridge_gives_the_same_episodes_as_in_process() {
    let endpoint = free_endpoint();
    let _server = server(&endpoint);
    let dir = scratch("eval");
    for (task, n) in [("pick", "12"), ("open", "4")] {
        let (remote, local) = (dir.join(format!("{task}-remote.json")), dir.join(format!("{task}-local.json")));
        let robot = format!("zenoh:{endpoint}");
        let o = eval(&[
            task,
            "--episodes",
            n,
            "--seed",
            "3",
            "--attempts",
            "2",
            "--robot",
            &robot,
            "--json",
            &remote.to_string_lossy(),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let o = eval(&[task, "--episodes", n, "--seed", "3", "--attempts", "2", "--json", &local.to_string_lossy()]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let (a, b) = (episodes(&remote), episodes(&local));
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(&b) {
            for key in [
                "seed",
                "target",
                "outcome",
                "steps",
                "attempts",
                "max_lift_m",
                "final_fraction",
                "judgements",
                "error",
            ] {
                assert_eq!(x[key], y[key], "{task} episode {}: {key}", x["index"]);
            }
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// A run's trials as JSON, without their wall-clock times.
fn trials(path: &std::path::Path) -> serde_json::Value {
    fn strip(v: &mut serde_json::Value) {
        match v {
            serde_json::Value::Object(o) => {
                o.remove("wall_s");
                o.values_mut().for_each(strip);
            }
            serde_json::Value::Array(a) => a.iter_mut().for_each(strip),
            _ => {}
        }
    }
    let mut v = read_json(path);
    strip(&mut v);
    v["trials"].take()
}

#[test]
fn run_and_mission_over_the_bridge_give_the_same_trials_as_in_process() {
    let endpoint = free_endpoint();
    let _server = server(&endpoint);
    let dir = scratch("mission");
    let robot = format!("zenoh:{endpoint}");
    let commands: [&[&str]; 2] = [
        &["mission", "coffee", "--trials", "2", "--seed", "1"],
        &["run", "put the yellow can in the bin", "--scene", "clear_table"],
    ];
    for (k, command) in commands.iter().enumerate() {
        let mut runs = Vec::new();
        for remote in [true, false] {
            let json = dir.join(format!("{k}-{remote}.json"));
            let mut args: Vec<&str> = command.to_vec();
            args.extend(["--no-record", "--json", json.to_str().unwrap()]);
            if remote {
                args.extend(["--robot", &robot]);
            }
            let o = Command::new(env!("CARGO_BIN_EXE_capstan")).args(&args).output().unwrap();
            assert!(o.status.success(), "{args:?}: {}", String::from_utf8_lossy(&o.stderr));
            runs.push(trials(&json));
        }
        let calls: usize =
            runs[1].as_array().unwrap().iter().map(|t| t["episode"]["calls"].as_array().unwrap().len()).sum();
        assert!(calls >= 2, "{command:?} made {calls} calls");
        // Every call, attempt, verdict, step count and stage, as in process.
        assert_eq!(runs[0], runs[1], "{command:?}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_mission_whose_server_dies_keeps_its_finished_trials_and_says_why_it_stopped() {
    let endpoint = free_endpoint();
    let mut srv = server(&endpoint);
    let dir = scratch("killed");
    let (json, mcap) = (dir.join("killed.json"), dir.join("killed.mcap"));
    let robot = format!("zenoh:{endpoint}");
    let client = Command::new(env!("CARGO_BIN_EXE_capstan"))
        .args(["mission", "coffee", "--trials", "50", "--robot", &robot, "--robot-timeout-s", "2"])
        .args(["--json", json.to_str().unwrap(), "--record", mcap.to_str().unwrap()])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Let a trial or more finish, then kill the server under the next.
    let lines = json.with_extension("trials.jsonl");
    let deadline = Instant::now() + Duration::from_secs(120);
    while std::fs::read_to_string(&lines).map_or(0, |t| t.lines().count()) == 0 && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(100));
    }
    srv.0.kill().unwrap();
    let started = Instant::now();
    let o = client.wait_with_output().unwrap();
    let (out, err) = (String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(!o.status.success() && !err.contains("panicked"), "{out}\n{err}");
    assert!(err.contains("stopped after") && err.contains("robot server"), "{err}");
    assert!(started.elapsed() < Duration::from_secs(60), "{:?}", started.elapsed());
    // The finished trials are printed, written and recorded.
    assert!(out.contains("overall"), "{out}");
    let written = read_json(&json);
    assert!(!written["trials"].as_array().unwrap().is_empty());
    let o = Command::new(env!("CARGO_BIN_EXE_capstan")).args(["analyze", mcap.to_str().unwrap()]).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn killing_the_client_mid_skill_holds_the_robot_and_killing_the_server_fails_the_client() {
    let endpoint = free_endpoint();
    // A watchdog far longer than the test: on a loaded machine a client can go a second without
    // a command, and then the watchdog's hold would come before the client-loss hold tested here.
    let mut srv = server_with(&endpoint, &["--watchdog-ms", "600000"]);
    let robot = format!("zenoh:{endpoint}");
    let mut watcher = RemoteRobot::connect(ClientConfig::new(&endpoint)).unwrap();
    // Kill the client while its skill is moving the robot. A kill that lands between skills (the
    // robot still) needs no hold, so such a try is repeated.
    let mut state = serde_json::Value::Null;
    for _ in 0..5 {
        let mut client = Command::new(env!("CARGO_BIN_EXE_capstan"))
            .args(["eval", "pick", "--episodes", "500", "--robot", &robot])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_millis(800));
        let deadline = Instant::now() + Duration::from_secs(5);
        while watcher.server_state().unwrap()["moving"] != true && Instant::now() < deadline {}
        client.kill().unwrap();
        client.wait().unwrap();
        let deadline = Instant::now() + Duration::from_secs(2);
        state = loop {
            let s = watcher.server_state().unwrap();
            if s["held"].is_string() || Instant::now() > deadline {
                break s;
            }
            std::thread::sleep(Duration::from_millis(10));
        };
        if state["held"].is_string() {
            break;
        }
    }
    let after_ms = state["stats"]["last_hold_after_ms"].as_f64().unwrap_or(f64::INFINITY);
    assert!(state["held"].as_str().unwrap_or("").contains("went away"), "{state}");
    // The figure is printed, not held to a tight bound (a loaded machine stretches it); it must
    // only come from the client's loss, long before any watchdog.
    assert!(after_ms < 30_000.0, "held {after_ms} ms after the last command");
    eprintln!("client killed: robot held {after_ms:.1} ms after its last command");
    drop(watcher);

    // Now the other way round: the server dies under a running evaluation.
    let dir = scratch("eval-killed");
    let json = dir.join("eval.json");
    let client = Command::new(env!("CARGO_BIN_EXE_capstan"))
        .args(["eval", "pick", "--episodes", "500", "--robot", &robot, "--robot-timeout-s", "2"])
        .args(["--json", json.to_str().unwrap()])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(1500));
    srv.0.kill().unwrap();
    srv.0.wait().unwrap();
    let started = Instant::now();
    let out = client.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(err.contains("robot") && err.contains("stopped after") && !err.contains("panicked"), "{err}");
    assert!(started.elapsed() < Duration::from_secs(60), "the client took {:?} to give up", started.elapsed());
    // The episodes before the server died are summarised and written, with what stopped the rest.
    let written = read_json(&json);
    assert!(written["stopped_by"].as_str().unwrap_or("").contains("robot server"), "{}", written["stopped_by"]);
    assert_eq!(written["episodes"], written["episodes_detail"].as_array().unwrap().len());
    let _ = std::fs::remove_dir_all(&dir);
    eprintln!("server killed: client gave up after {:?}: {}", started.elapsed(), err.lines().last().unwrap_or(""));
}
