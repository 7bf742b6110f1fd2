//! The command line: help, bad input and the JSON summary.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::process::Command;

fn capstan(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_capstan")).args(args).output().expect("binary runs")
}

fn stderr(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn help_explains_the_commands() {
    let o = capstan(&["--help"]);
    assert!(o.status.success());
    let text = String::from_utf8_lossy(&o.stdout);
    for word in ["eval", "demo", "bench"] {
        assert!(text.contains(word), "help lacks {word}: {text}");
    }
    // Options an MCP session does not use are not offered in its help.
    let mcp = String::from_utf8_lossy(&capstan(&["mcp", "--help"]).stdout).into_owned();
    assert!(mcp.contains("--http") && mcp.contains("--verifier"), "{mcp}");
    for hidden in ["--planner ", "--base-url", "--json"] {
        assert!(!mcp.contains(hidden), "mcp --help offers {hidden}");
    }
    let o = capstan(&["eval", "pick", "--help"]);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("--distractors") && text.contains("--jobs") && text.contains("--json"));
}

#[test]
fn bad_input_gets_a_clear_error_not_a_panic() {
    let cases: &[(&[&str], &str)] = &[
        (&["eval", "pick", "--bogus"], "--bogus"),
        (&["eval", "pick", "--distractors", "4-1"], "empty"),
        (&["eval", "pick", "--distractors", "0-99"], "at most"),
        (&["eval", "open", "--distractors", "0-5"], "at most 3"),
        (&["eval", "pick", "--kind", "door"], "apply to open and close"),
        (&["eval", "open", "--already-done", "1.5"], "probability"),
        (&["eval", "wiggle"], "wiggle"),
        (&["eval", "pick", "--distractors", "a-b"], "not a whole number"),
        (&["eval", "pick", "--episodes", "0"], "at least 1"),
        (&["eval", "pick", "--jobs", "0"], "at least 1"),
        (&["eval", "pick", "--policy", "magic"], "magic"),
        (&["eval", "pick", "--episodes", "1", "--policy", "cap:/no/such/pick.pt"], "no such file"),
        (&["eval", "pick", "--episodes", "1", "--policy", "cap:Cargo.toml"], "cannot use Cargo.toml as a CAP policy"),
        (
            &[
                "mission",
                "coffee",
                "--trials",
                "1",
                "--no-record",
                "--policy",
                "cap:learned/tests/fixtures/small_basic.pt",
            ],
            "give a folder with pick, open and close checkpoints",
        ),
        (&["eval", "close", "--episodes", "1", "--policy", "cap:learned/tests/fixtures"], "has no close.safetensors"),
        (
            &["policy", "predict", "--weights", "learned/tests/fixtures/small_basic.pt", "--input", "Cargo.toml"],
            "not a window file",
        ),
        (&["eval", "pick", "--episodes", "1", "--json", "/proc/no/such/dir/out.json"], "cannot"),
        // A recording that cannot be created stops the run before it starts, saying where.
        (&["mission", "coffee", "--trials", "1", "--record", "/proc/no/such/dir/run.mcap"], "recording: /proc/no/such"),
        (&["eval", "pick", "--episodes", "1", "--record", "/proc/no/such/dir/run.mcap"], "recording: /proc/no/such"),
        (&["analyze", "/proc/no/such/run.mcap"], "does not exist"),
        // Missions need the Stretch: an arm is refused before anything runs.
        (
            &["mission", "coffee", "--trials", "1", "--no-record", "--robot", "fr3"],
            "missions need a mobile manipulator",
        ),
        (&["run", "open the cabinet door", "--no-record", "--robot", "pr2"], "--robot takes sim or zenoh:ENDPOINT"),
        // An MCP session is planned by its client: the mission planner's options are refused.
        (&["mcp", "--planner", "openai"], "--planner does not apply to `capstan mcp`"),
        (&["mcp", "--json", "/tmp/never.json"], "--json does not apply to `capstan mcp`"),
        (&["bench", "open", "--curves", "--episodes", "1"], "measured on pick"),
        (&["bench", "pick", "--curves", "--episodes", "1", "--robot", "fr3"], "leave --robot out"),
        (&["bench", "pick", "--curves", "--episodes", "1", "--chart", "/proc/no/such/curves.txt"], ".svg or a .png"),
        (&["bench", "pick", "--chart", "/proc/no/such/curves.svg"], "--curves"),
    ];
    for (args, needle) in cases {
        let o = capstan(args);
        let err = stderr(&o);
        assert!(!o.status.success(), "{args:?} succeeded");
        assert!(!err.contains("panicked"), "{args:?} panicked: {err}");
        assert!(err.contains(needle), "{args:?}: {err:?} lacks {needle:?}");
    }
}

#[test]
fn eval_writes_the_json_summary() {
    let dir = std::env::temp_dir().join(format!("capstan-cli-{}", std::process::id()));
    let path = dir.join("pick.json");
    let o = capstan(&[
        "eval",
        "pick",
        "--episodes",
        "3",
        "--seed",
        "2",
        "--distractors",
        "1-2",
        "--jobs",
        "2",
        "--json",
        path.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("success rate") && stdout.contains("episodes/s"), "{stdout}");
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    for key in
        ["task", "policy", "episodes", "seed", "success_rate", "ci95", "failure_modes", "episodes_per_s", "mean_steps"]
    {
        assert!(v.get(key).is_some(), "summary lacks {key}: {v}");
    }
    assert_eq!(v["task"], "pick");
    assert_eq!(v["episodes"], 3);
    assert_eq!(v["ci95"].as_array().unwrap().len(), 2);
    assert_eq!(v["failure_modes"].as_object().unwrap().len(), 6);
    assert_eq!(v["episodes_detail"].as_array().unwrap().len(), 3);
    // Every episode was also streamed as it finished.
    let stream = std::fs::read_to_string(dir.join("pick.episodes.jsonl")).unwrap();
    assert_eq!(stream.lines().count(), 3);
    for line in stream.lines() {
        let e: serde_json::Value = serde_json::from_str(line).unwrap();
        assert!(e["outcome"].is_string());
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn open_eval_reports_doors_and_drawers_apart() {
    let dir = std::env::temp_dir().join(format!("capstan-cli-open-{}", std::process::id()));
    let path = dir.join("open.json");
    let o = capstan(&["eval", "open", "--episodes", "4", "--seed", "1", "--json", path.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("already_open") && stdout.contains("by kind"), "{stdout}");
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    assert_eq!(v["task"], "open");
    assert_eq!(v["failure_modes"].as_object().unwrap().len(), 7);
    let kinds: Vec<&str> =
        v["episodes_detail"].as_array().unwrap().iter().map(|e| e["kind"].as_str().unwrap()).collect();
    assert!(kinds.iter().all(|k| *k == "door" || *k == "drawer"), "{kinds:?}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn demo_writes_frames_with_anchor() {
    let dir = std::env::temp_dir().join(format!("capstan-demo-{}", std::process::id()));
    let o = capstan(&["demo", "close", "--seed", "4", "--out", dir.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let names: Vec<String> =
        std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    for prefix in ["rgb_000.png", "depth_000.png", "depth_mm_000.png", "seg_000.png", "episode.json"] {
        assert!(names.iter().any(|n| n == prefix), "{prefix} missing in {names:?}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn tools_schema_prints_both_forms_and_check_reports_field_errors() {
    for (format, marker) in [("openai", "\"strict\": true"), ("gemini", "functionDeclarations")] {
        let o = capstan(&["tools", "schema", "--format", format]);
        assert!(o.status.success(), "{}", stderr(&o));
        let out = String::from_utf8_lossy(&o.stdout);
        let v: serde_json::Value = serde_json::from_str(&out).unwrap();
        assert!(v.is_array() && out.contains(marker), "{out}");
    }
    let ok = capstan(&["tools", "check", "pick", r#"{"target": "red mug"}"#]);
    assert!(ok.status.success());
    let bad = capstan(&["tools", "check", "pick", r#"{"target": 7}"#]);
    assert_eq!(bad.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&bad.stdout).contains("pick.target: expected a string"));
}

#[test]
fn plan_shows_steps_or_refuses_naming_the_scene() {
    let o = capstan(&["plan", "pick up the elephant", "--seed", "3"]);
    assert_eq!(o.status.code(), Some(1));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("elephant") && out.contains("table"), "{out}");
    let o = capstan(&["plan", "put everything on the table", "--scene", "table", "--seed", "3"]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{out}");
    assert!(out.contains("1. pick") && out.contains("done"), "{out}");
    // The plan that takes something from behind a door says the look decides.
    let o = capstan(&["plan", "take the coffee out of the cupboard and set it down on the table"]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("1. look") && out.contains("2. open") && out.contains("decides"), "{out}");
}

#[test]
fn plan_corpus_checks_the_shipped_requests_and_names_what_it_gets_wrong() {
    let o = capstan(&["plan", "--corpus", "agent/data/requests.toml"]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{out}{}", stderr(&o));
    assert!(out.contains("of 196 requests planned right"), "{out}");
    let dir = std::env::temp_dir().join(format!("capstan-cli-corpus-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let corpus = dir.join("c.toml");
    let text =
        "[scenes.s]\nplaces = [\"table\"]\n[[case]]\nscene = \"s\"\nrequest = \"go to the table\"\nplan = [\"look\"]\n";
    std::fs::write(&corpus, text).unwrap();
    let o = capstan(&["plan", "--corpus", &corpus.to_string_lossy()]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("WRONG") && out.contains("move_base table") && out.contains("0 of 1"), "{out}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn run_carries_out_the_coffee_request_and_mission_prints_the_stage_table() {
    let dir = std::env::temp_dir().join(format!("capstan-cli-run-{}", std::process::id()));
    let json = dir.join("run.json");
    let json_arg = json.to_string_lossy().into_owned();
    let request = "get the coffee beans from the cabinet and put them on the table";
    let record = dir.join("runs");
    let record_arg = record.to_string_lossy().into_owned();
    let o = capstan(&["run", request, "--seed", "0", "--json", &json_arg, "--record", &record_arg]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{out}{}", stderr(&o));
    assert!(out.contains("open {\"target\":\"cabinet door\"} -> ok"), "{out}");
    // Recorded into a timestamped file in the folder given, and the run says where.
    let files: Vec<std::path::PathBuf> = std::fs::read_dir(&record).unwrap().map(|e| e.unwrap().path()).collect();
    assert_eq!(files.len(), 1, "{files:?}");
    assert!(files[0].extension().is_some_and(|e| e == "mcap"));
    assert!(out.contains(&format!("recorded: {}", files[0].display())), "{out}");
    let written: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let calls = written["trials"][0]["episode"]["calls"].as_array().unwrap();
    // It looks first whether the door stands open, and it does not: it opens it.
    assert_eq!((calls[0]["tool"].as_str(), calls[1]["tool"].as_str()), (Some("look"), Some("open")));
    assert!(json.with_extension("trials.jsonl").exists());
    let o = capstan(&["mission", "coffee", "--trials", "2", "--no-record"]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{out}{}", stderr(&o));
    assert!(out.contains("Open cabinet") && out.contains("overall") && out.contains("false positive"), "{out}");
    let o = capstan(&["mission", "no-such-mission"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("coffee"), "{}", stderr(&o));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn analyze_reports_an_evaluation_once_with_html_and_json() {
    let dir = std::env::temp_dir().join(format!("capstan-cli-analyze-{}", std::process::id()));
    let eval = dir.join("pick.json");
    let o = capstan(&["eval", "pick", "--episodes", "6", "--json", &eval.to_string_lossy()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let (html, json, png) = (dir.join("report.html"), dir.join("report.json"), dir.join("png"));
    let o = capstan(&[
        "analyze",
        &eval.to_string_lossy(),
        &eval.with_extension("episodes.jsonl").to_string_lossy(),
        "--html",
        &html.to_string_lossy(),
        "--json",
        &json.to_string_lossy(),
        "--png",
        &png.to_string_lossy(),
    ]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{out}{}", stderr(&o));
    // pick.json and pick.episodes.jsonl hold the same episodes: counted once.
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(report["analysis"]["evals"]["pick"]["success"]["trials"], 6, "{report}");
    assert!(out.contains("eval pick") && out.contains("verifier vs ground truth"), "{out}");
    let page = std::fs::read_to_string(&html).unwrap();
    assert!(page.contains("<svg") && page.contains("success by distractors"));
    let chart = std::fs::read(png.join("eval-pick-distractors.png")).unwrap();
    assert!(chart.starts_with(b"\x89PNG"));
    // Nothing to analyse, or a file that is not a result, is a clear error.
    let o = capstan(&["analyze", "/no/such/dir"]);
    assert!(!o.status.success() && stderr(&o).contains("does not exist"), "{}", stderr(&o));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn label_turns_recorded_expert_demonstrations_into_a_dataset() {
    let dir = std::env::temp_dir().join(format!("capstan-cli-label-{}", std::process::id()));
    let (demos, dataset) = (dir.join("demos.mcap"), dir.join("dataset"));
    let o = capstan(&["eval", "open", "--policy", "expert", "--episodes", "3", "--record", &demos.to_string_lossy()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = capstan(&["label", &demos.to_string_lossy(), &dataset.to_string_lossy(), "--mirror"]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{out}{}", stderr(&o));
    assert!(out.contains("open: 3 demonstrations, 3 labelled (+3 mirrored)"), "{out}");
    assert!(out.contains("label error at contact"), "{out}");
    assert!(dataset.join("dataset.json").exists() && dataset.join("episodes.jsonl").exists());
    // A second run does not overwrite the dataset unless asked; no recordings is an error.
    let o = capstan(&["label", &demos.to_string_lossy(), &dataset.to_string_lossy()]);
    assert!(!o.status.success() && stderr(&o).contains("--overwrite"), "{}", stderr(&o));
    let o = capstan(&["label", &dir.join("dataset").to_string_lossy(), &dir.join("other").to_string_lossy()]);
    assert!(!o.status.success() && stderr(&o).contains("no recordings"), "{}", stderr(&o));
    let _ = std::fs::remove_dir_all(&dir);
}

#[cfg(feature = "rerun")]
#[test]
fn a_run_saves_its_live_view_as_rrd_and_survives_a_missing_viewer() {
    let dir = std::env::temp_dir().join(format!("capstan-cli-rrd-{}", std::process::id()));
    let rrd = dir.join("coffee.rrd");
    let o = capstan(&["mission", "coffee", "--trials", "1", "--no-record", "--rrd", &rrd.to_string_lossy()]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{out}{}", stderr(&o));
    assert!(out.contains(&format!("rerun recording: {}", rrd.display())), "{out}");
    let bytes = std::fs::read(&rrd).unwrap();
    assert!(bytes.starts_with(b"RRF2") && bytes.len() > 100_000, "{} bytes", bytes.len());
    // No viewer listening: a clear error before the run starts.
    let free_port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let url = format!("rerun+http://127.0.0.1:{free_port}/proxy");
    let o = capstan(&["mission", "coffee", "--trials", "1", "--no-record", "--rerun", &url]);
    assert!(!o.status.success() && stderr(&o).contains("no viewer is listening"), "{}", stderr(&o));
    // Something that accepts connections but is no viewer (a viewer that died): the run
    // completes and says the live view is incomplete.
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let url = format!("rerun+http://{}/proxy", listener.local_addr().unwrap());
    std::thread::spawn(move || {
        for stream in listener.incoming() {
            drop(stream);
        }
    });
    let o = capstan(&["mission", "coffee", "--trials", "1", "--no-record", "--rerun", &url]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("incomplete"), "{}", stderr(&o));
    let o = capstan(&["mission", "coffee", "--rerun", "nowhere"]);
    assert!(!o.status.success() && stderr(&o).contains("expected `spawn` or a viewer URL"), "{}", stderr(&o));
    let _ = std::fs::remove_dir_all(&dir);
}

/// The answers of a planner model that opens the cabinet and says it is done, in the OpenAI
/// and the Gemini protocol.
fn planner_answers(gemini: bool) -> Vec<capstan_vlm::replay::Reply> {
    use capstan_vlm::replay::Reply;
    let turns = [
        ("open", serde_json::json!({"target": "cabinet door"})),
        ("done", serde_json::json!({"summary": "open", "success": true})),
    ];
    turns
        .iter()
        .enumerate()
        .map(|(i, (name, args))| {
            let body = if gemini {
                capstan_vlm::replay::gemini_tool_call(name, args)
            } else {
                capstan_vlm::replay::openai_tool_call(&format!("call_{i}"), name, args)
            };
            Reply::Http(200, Vec::new(), body)
        })
        .collect()
}

#[test]
fn run_plans_with_a_model_over_openai_and_gemini_and_never_shows_the_key() {
    let dir = std::env::temp_dir().join(format!("capstan-cli-llm-{}", std::process::id()));
    for (planner, var, gemini) in [("openai", "OPENAI_API_KEY", false), ("gemini", "GEMINI_API_KEY", true)] {
        let server = capstan_vlm::replay::serve(planner_answers(gemini)).unwrap();
        let record = dir.join(format!("{planner}.mcap"));
        let secret = format!("sk-{planner}-do-not-leak-7d1f");
        let o = Command::new(env!("CARGO_BIN_EXE_capstan"))
            .args([
                "run",
                "open the cabinet door",
                "--planner",
                planner,
                "--base-url",
                &server.url,
                "--model",
                "scripted",
            ])
            .args(["--record", &record.to_string_lossy()])
            .env(var, &secret)
            .output()
            .unwrap();
        let (out, err) = (String::from_utf8_lossy(&o.stdout), stderr(&o));
        assert!(o.status.success(), "{planner}: {out}{err}");
        assert!(out.contains("open {\"target\":\"cabinet door\"} -> ok"), "{planner}: {out}");
        assert!(out.contains("1/1 trial(s) did every step"), "{planner}: {out}");
        // The key reached the server, and nowhere else: not the output, not the recording.
        let requests = server.requests.lock().unwrap().clone();
        assert_eq!(requests.len(), 2, "{planner}");
        assert!(requests[0].0.contains(&secret), "{planner}: the key was not sent");
        assert!(!out.contains(&secret) && !err.contains(&secret), "{planner}: the key was printed");
        let bytes = std::fs::read(&record).unwrap();
        assert!(!bytes.windows(secret.len()).any(|w| w == secret.as_bytes()), "{planner}: the key is in the recording");
        let read = capstan_agent::recording::read_recording(&record, &|_| true).unwrap();
        assert_eq!(read.counts.get("/model"), Some(&2), "{planner}: every model exchange is recorded");
    }
    // A public API without a key: refused before anything runs or is recorded.
    let record = dir.join("refused");
    let o = Command::new(env!("CARGO_BIN_EXE_capstan"))
        .args(["run", "open the cabinet door", "--planner", "openai", "--record", &record.to_string_lossy()])
        .env_remove("OPENAI_API_KEY")
        .output()
        .unwrap();
    assert!(!o.status.success() && stderr(&o).contains("set OPENAI_API_KEY"), "{}", stderr(&o));
    assert!(!record.exists(), "nothing is recorded for a run that did not start");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn providers_check_tells_what_is_configured_and_what_answers() {
    use capstan_vlm::replay::{Reply, serve};
    let models = serde_json::json!({"data": [{"id": "scripted"}, {"id": "other"}]}).to_string();
    let server = serve(vec![Reply::Http(200, Vec::new(), models)]).unwrap();
    // A port nothing listens on: bind one, then let it go.
    let dead = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap();
    let secret = "sk-check-never-printed-51ab";
    let o = Command::new(env!("CARGO_BIN_EXE_capstan"))
        .args(["providers", "check", "--planner", "openai", "--model", "scripted", "--base-url", &server.url])
        .args(["--vlm", "gemini-er", "--verifier", "vlm", "--verifier-base-url", &format!("http://{dead}/v1")])
        .env("OPENAI_API_KEY", secret)
        .env_remove("GEMINI_API_KEY")
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(1), "{out}{}", stderr(&o));
    assert!(out.contains("OPENAI_API_KEY   set") && out.contains("GEMINI_API_KEY   not set"), "{out}");
    assert!(out.contains("2 model(s), scripted served"), "{out}");
    assert!(out.contains("pointer   NOT USABLE") && out.contains("set GEMINI_API_KEY"), "{out}");
    assert!(out.contains("verifier  openai gpt-4o") && out.contains("NOT REACHABLE"), "{out}");
    assert!(!out.contains(secret), "the key was printed");
    // The listing was asked with the key, as a GET of /models.
    let head = server.requests.lock().unwrap()[0].0.clone();
    assert!(head.starts_with("GET /v1/models") && head.contains(secret), "{head}");
}

#[test]
fn providers_bench_times_both_protocols() {
    let o = capstan(&["providers", "bench", "--calls", "3"]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{out}{}", stderr(&o));
    for line in ["openai  request and answer in process", "gemini  whole call over loopback"] {
        assert!(out.contains(line), "{out}");
    }
}

#[test]
fn a_mission_killed_mid_run_leaves_a_readable_recording() {
    let dir = std::env::temp_dir().join(format!("capstan-cli-kill-{}", std::process::id()));
    let path = dir.join("killed.mcap");
    let mut child = Command::new(env!("CARGO_BIN_EXE_capstan"))
        .args(["mission", "coffee", "--trials", "5", "--record", &path.to_string_lossy()])
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // Wait until several chunks are on disk, then SIGKILL: no chance to finish the file.
    let started = std::time::Instant::now();
    while std::fs::metadata(&path).map_or(0, |m| m.len()) < 4 * capstan_agent::recording::CHUNK_BYTES {
        assert!(started.elapsed().as_secs() < 300, "the recording never grew");
        assert!(child.try_wait().unwrap().is_none(), "the mission ended before it could be killed");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let read = capstan_agent::recording::read_recording(&path, &|_| true).unwrap();
    assert!(read.truncated.is_some(), "a killed run's file has no summary");
    assert!(read.counts["/camera/image"] > 0 && read.counts["/tf"] > 0, "{:?}", read.counts);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn robots_fk_and_ik_on_a_reference_urdf() {
    let dir = std::env::var("CAPSTAN_REFERENCE_DIR")
        .unwrap_or_else(|_| concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/reference/robots").to_string());
    let urdf_path = format!("{dir}/xarm6.urdf");
    if !std::path::Path::new(&urdf_path).exists() {
        // CI always has the reference files beside the checkout.
        assert!(std::env::var_os("CI").is_none(), "reference URDF missing at {urdf_path}");
        eprintln!("SKIPPED: reference URDF not found at {urdf_path}; set CAPSTAN_REFERENCE_DIR");
        return;
    }
    let urdf = urdf_path.as_str();
    // A URDF path works where a robot name does; its only tip is the default link.
    let o = capstan(&["robots", "fk", urdf, "--joints", "0,0.2,-0.3,0,0.5,0", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let fk: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(fk["link"], "link_eef");
    let p: Vec<f64> = fk["pose"]["position"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    let q: Vec<f64> = fk["pose"]["quaternion_xyzw"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    let pose = format!("{},{},{},{},{},{},{}", p[0], p[1], p[2], q[0], q[1], q[2], q[3]);
    // The built-in xArm has the same kinematics: IK by name reaches the URDF's pose.
    let o = capstan(&["robots", "ik", "xarm6", "--pose", &pose, "--json"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stdout));
    let ik: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let reached = &ik["pose"]["position"];
    assert!((0..3).all(|i| (reached[i].as_f64().unwrap() - p[i]).abs() < 1e-3), "{ik}");
    // Bad input: wrong joint count, a missing file, an unknown link, an unreachable pose, a singular one.
    let o = capstan(&["robots", "fk", "fr3", "--joints", "0,0"]);
    assert!(!o.status.success() && stderr(&o).contains("joint values given"), "{}", stderr(&o));
    let o = capstan(&["robots", "fk", "/no/such.urdf"]);
    assert!(!o.status.success() && stderr(&o).contains("neither a built-in robot"), "{}", stderr(&o));
    let o = capstan(&["robots", "fk", "ur3e", "--link", "nose"]);
    assert!(!o.status.success() && stderr(&o).contains("no link named \"nose\""), "{}", stderr(&o));
    let o = capstan(&["robots", "ik", urdf, "--pose", "5,0,0,0,0,0,1", "--json"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stdout).contains("\"error_kind\": \"unreachable\""));
    let o = capstan(&["robots", "fk", "xarm6", "--joints", "0,0,0,0,0,0", "--json"]);
    let zero: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let (p, q) = (&zero["pose"]["position"], &zero["pose"]["quaternion_xyzw"]);
    let at_zero =
        (0..3).map(|i| p[i].to_string()).chain((0..4).map(|i| q[i].to_string())).collect::<Vec<_>>().join(",");
    let o = capstan(&["robots", "ik", "xarm6", "--pose", &at_zero, "--seed-joints", "0,0,0,0,0,0", "--json"]);
    assert_eq!(o.status.code(), Some(1), "{}", String::from_utf8_lossy(&o.stdout));
    assert!(String::from_utf8_lossy(&o.stdout).contains("\"error_kind\": \"singular\""));
    // The list names all four, with their mounts and caps.
    let o = capstan(&["robots", "list", "--json"]);
    let list: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let names: Vec<&str> = list.as_array().unwrap().iter().map(|r| r["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["stretch3", "fr3", "xarm6", "ur3e"]);
    assert!(list.as_array().unwrap().iter().all(|r| r["max_speed_m_per_s"] == 0.15));
}

#[test]
fn eval_on_an_arm_runs_the_pick_cap_through_its_ik() {
    let dir = std::env::temp_dir().join(format!("capstan-cli-arm-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut successes = Vec::new();
    for robot in ["sim", "fr3"] {
        let json = dir.join(format!("{robot}.json"));
        let o = capstan(&["eval", "pick", "--episodes", "8", "--robot", robot, "--json", &json.to_string_lossy()]);
        assert!(o.status.success(), "{robot}: {}", stderr(&o));
        let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        successes.push(v["success_rate"].as_f64().unwrap());
    }
    // The same seeds on the arm: the Pick CAP transfers (the paper: 79% on a real FR3).
    assert!(successes[1] >= successes[0] - 0.25, "{successes:?}");
    let o = capstan(&["eval", "pick", "--episodes", "1", "--robot", "pr2"]);
    assert!(!o.status.success() && stderr(&o).contains("--robot takes sim, fr3, xarm6, ur3e"), "{}", stderr(&o));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn look_says_what_the_oracle_and_a_model_see() {
    // The oracle: the names of what is in view in the simulated frame.
    let o = Command::new(env!("CARGO_BIN_EXE_capstan"))
        .args(["run", "what do you see", "--scene", "clear_table", "--seed", "1000", "--no-record"])
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{out}{}", stderr(&o));
    assert!(out.contains("look {} -> ok") && out.contains("I see: "), "{out}");
    println!("oracle: {}", out.lines().find(|l| l.contains("I see")).unwrap_or_default().trim());
    // A model on its own server (scripted here): its answer is what the robot sees.
    let answer = "```json\n[\"Red mug\", \"table\", \"blue bin\"]\n```";
    let server = capstan_vlm::replay::serve(vec![capstan_vlm::replay::Reply::Http(
        200,
        Vec::new(),
        capstan_vlm::replay::openai_text(answer),
    )])
    .unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_capstan"))
        .args(["run", "what do you see", "--scene", "clear_table", "--seed", "1000", "--no-record"])
        .args(["--vlm", "molmo", "--vlm-base-url", &server.url])
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{out}{}", stderr(&o));
    assert!(out.contains("I see: red mug, table, blue bin"), "{out}");
    println!("model: {}", out.lines().find(|l| l.contains("I see")).unwrap_or_default().trim());
    let (_, body) = server.requests.lock().unwrap()[0].clone();
    let prompt = body["messages"][0]["content"].to_string();
    assert!(prompt.contains("JSON array") && prompt.contains("image_url"), "{prompt}");
}

#[test]
fn analyze_fails_when_no_file_can_be_read_and_bounds_are_clear_errors() {
    let dir = std::env::temp_dir().join(format!("capstan-cli-unreadable-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let junk = dir.join("junk.mcap");
    std::fs::write(&junk, b"not an mcap file").unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_capstan")).args(["analyze", &junk.to_string_lossy()]).output().unwrap();
    assert!(!o.status.success(), "{}", String::from_utf8_lossy(&o.stdout));
    assert!(stderr(&o).contains("could be read"), "{}", stderr(&o));
    for (args, needle) in [
        (vec!["eval", "pick", "--episodes", "99999999999999"], "more than the 1000000"),
        (vec!["eval", "pick", "--jobs", "100000"], "worker threads"),
        (vec!["mission", "coffee", "--trials", "1000001"], "trials"),
        (vec!["mission", "coffee", "--map-error", "2,2"], "map error"),
        (vec!["robots", "ik", "fr3", "--pose", "nan,0,0,0,0,0,1"], "not a finite number"),
    ] {
        let o = Command::new(env!("CARGO_BIN_EXE_capstan")).args(&args).output().unwrap();
        assert!(!o.status.success(), "{args:?}");
        assert!(stderr(&o).contains(needle) && !stderr(&o).contains("panicked"), "{args:?}: {}", stderr(&o));
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// `capstan policy convert` and `predict` on a fixture in the released layout: the action PyTorch
/// computed for the window, from the `.pt` and from its safetensors.
#[test]
fn policy_convert_and_predict_give_the_reference_action() {
    let fixtures = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("learned/tests/fixtures");
    let cases: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(fixtures.join("cases.json")).unwrap()).unwrap();
    let case = &cases["small_basic"]["cases"][1];
    let dir = std::env::temp_dir().join(format!("capstan-cli-policy-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let frames: Vec<serde_json::Value> = case["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| {
            let image = fixtures.join(f["image"].as_str().unwrap());
            serde_json::json!({"image": image.display().to_string(), "anchor_cap": f["anchor_cap"]})
        })
        .collect();
    let window = dir.join("window.json");
    std::fs::write(&window, serde_json::json!({ "frames": frames }).to_string()).unwrap();
    let st = dir.join("small_basic.safetensors");
    let pt = fixtures.join("small_basic.pt");
    let o = capstan(&["policy", "convert", pt.to_str().unwrap(), st.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    for weights in [&pt, &st] {
        let out = dir.join("predicted.json");
        let o = capstan(&[
            "policy",
            "predict",
            "--weights",
            weights.to_str().unwrap(),
            "--input",
            window.to_str().unwrap(),
            "--json",
            out.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let got: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
        assert_eq!(got["codes"], case["expected"]["codes"], "{}", weights.display());
        let (a, b) = (got["action"].as_array().unwrap(), case["expected"]["action"].as_array().unwrap());
        for (x, y) in a.iter().zip(b) {
            assert!((x.as_f64().unwrap() - y.as_f64().unwrap()).abs() < 1e-4, "{a:?} vs {b:?}");
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn mcp_over_http_does_not_start_without_its_token() {
    let o = Command::new(env!("CARGO_BIN_EXE_capstan"))
        .args(["mcp", "--http", "--no-record", "--token-env", "CAPSTAN_TEST_NO_SUCH_TOKEN"])
        .env_remove("CAPSTAN_TEST_NO_SUCH_TOKEN")
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(stderr(&o).contains("CAPSTAN_TEST_NO_SUCH_TOKEN"), "{}", stderr(&o));
}

#[test]
fn a_reader_that_went_away_ends_the_command_quietly() {
    // `capstan plan ... | head`: the read end is closed before anything is written.
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let o = Command::new(env!("CARGO_BIN_EXE_capstan"))
        .args(["plan", "put everything on the table", "--scene", "table", "--seed", "3"])
        .stdout(writer)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(141), "{}", stderr(&o));
    assert!(!stderr(&o).contains("panicked"), "{}", stderr(&o));
}

#[test]
fn bench_curves_measure_every_setting_and_the_memory_of_each_embodiment() {
    let dir = std::env::temp_dir().join(format!("capstan-curves-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (json, chart) = (dir.join("curves.json"), dir.join("curves.svg"));
    let o = capstan(&[
        "bench",
        "pick",
        "--curves",
        "--episodes",
        "1",
        "--json",
        json.to_str().unwrap(),
        "--chart",
        chart.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let settings: Vec<String> = v["points"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| format!("{} {}", p["curve"].as_str().unwrap(), p["setting"].as_str().unwrap()))
        .collect();
    let expected = [
        "distractors 0",
        "distractors 4",
        "distractors 8",
        "image_px 224",
        "image_px 448",
        "embodiment floating",
        "embodiment fr3",
        "embodiment stretch",
        "workers 1",
        "workers 2",
    ];
    assert_eq!(settings, expected);
    for p in v["points"].as_array().unwrap() {
        assert!(p["env_steps_per_s"].as_f64().unwrap() > 0.0, "{p}");
        assert!(p["env_steps"].as_u64().unwrap() > 0, "{p}");
    }
    // A world holds its physics, meshes and the renderer's buffers: more than nothing, and far
    // less than a GPU simulator's environment.
    for m in v["memory"].as_array().unwrap() {
        let mb = m["resident_mb_per_env"].as_f64().unwrap();
        assert!(mb > 0.1 && mb < 50.0, "{m}");
    }
    let svg = std::fs::read_to_string(&chart).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("embodiment stretch") && svg.contains("workers 2"));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn substeps_reach_the_simulator() {
    let dir = std::env::temp_dir().join(format!("capstan-substeps-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let json = dir.join("bench.json");
    for (asked, expected) in [(Some("60"), 60), (None, 120)] {
        let mut args = vec!["bench", "pick", "--episodes", "1", "--json", json.to_str().unwrap()];
        args.extend(asked.iter().flat_map(|n| ["--substeps", n]));
        let o = capstan(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
        assert_eq!(v["substeps_per_env_step"], expected, "{asked:?}");
    }
    let o = capstan(&["bench", "pick", "--episodes", "1", "--substeps", "0"]);
    assert!(!o.status.success() && stderr(&o).contains("at least 1"), "{}", stderr(&o));
    std::fs::remove_dir_all(&dir).unwrap();
}
