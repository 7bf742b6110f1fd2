//! Fault injection through the whole mission path: `capstan run` with the planner, the pointer
//! and the verifier each on a model server of its own (real HTTP servers on 127.0.0.1 that
//! replay scripted answers), with faults of every kind mixed into each script. Every fault must
//! be retried or surface as a clear error in a tool result; the run must end cleanly, its
//! recording must be complete and hold every model call; no key may appear anywhere.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;
use std::process::Command;
use std::time::Duration;

use capstan_vlm::replay::{Reply, openai_text, openai_tool_call, serve};
use serde_json::json;

/// A script of replies and the faults in it, by kind.
#[derive(Default)]
struct Script {
    replies: Vec<Reply>,
    faults: BTreeMap<&'static str, usize>,
}

impl Script {
    fn ok(mut self, body: String) -> Self {
        self.replies.push(Reply::Http(200, Vec::new(), body));
        self
    }

    fn fault(mut self, kind: &'static str, reply: Reply) -> Self {
        *self.faults.entry(kind).or_default() += 1;
        self.replies.push(reply);
        self
    }
}

fn server_error() -> Reply {
    Reply::Http(500, Vec::new(), json!({"error": {"message": "the model is overloaded"}}).to_string())
}

fn rate_limited() -> Reply {
    Reply::Http(429, vec![("retry-after", "0")], json!({"error": {"message": "slow down"}}).to_string())
}

/// Longer than `--model-timeout-s`.
fn too_slow(body: String) -> Reply {
    Reply::Slow(Duration::from_millis(2500), body)
}

#[test]
fn faults_at_every_model_are_retried_or_surfaced_and_the_recording_stays_whole() {
    let target = "yellow bottle";
    let call = |id: &str, tool: &str, args: serde_json::Value| openai_tool_call(id, tool, &args);
    let planner = Script::default()
        .fault("HTTP 500", server_error())
        .fault(
            "tool call with bad arguments",
            Reply::Http(200, Vec::new(), call("c1", "pick", json!({"object": target}))),
        )
        .fault("429 with Retry-After", rate_limited())
        .fault("unknown tool", Reply::Http(200, Vec::new(), call("c2", "fly", json!({"target": target}))))
        .fault("truncated JSON", Reply::Http(200, Vec::new(), "{\"choices\": [{\"message\": {\"role\"".into()))
        .fault("timeout (slow answer)", too_slow(call("cx", "pick", json!({"target": target}))))
        .ok(call("c3", "pick", json!({"target": target})))
        .fault("dropped connection", Reply::Drop)
        .fault("empty answer", Reply::Http(200, Vec::new(), "{\"choices\": []}".into()))
        .fault("malformed JSON", Reply::Http(200, Vec::new(), "<html>bad gateway</html>".into()))
        .ok(call("c4", "done", json!({"summary": "picked", "success": true})));
    let point = openai_text("[{\"point\": [500, 500], \"label\": \"yellow bottle\"}]");
    let mut pointer = Script::default()
        .fault("HTTP 500", server_error())
        .fault("point outside the image", Reply::Http(200, Vec::new(), openai_text("[{\"point\": [500, 1300]}]")))
        .fault("unreadable answer", Reply::Http(200, Vec::new(), openai_text("It is the yellow thing.")))
        .ok(point.clone())
        .fault("no point", Reply::Http(200, Vec::new(), openai_text("[]")))
        .fault("timeout (slow answer)", too_slow(point.clone()));
    for _ in 0..30 {
        pointer = pointer.ok(point.clone());
    }
    let mut verifier = Script::default()
        .fault("HTTP 500", server_error())
        .fault("unclear verdict", Reply::Http(200, Vec::new(), openai_text("Hard to say from these frames.")))
        .fault("429 with Retry-After", rate_limited())
        .fault("dropped connection", Reply::Drop);
    for _ in 0..10 {
        verifier = verifier.ok(openai_text("No. The bottle is still on the table."));
    }
    let injected: Vec<(&str, BTreeMap<&str, usize>)> = vec![
        ("planner", planner.faults.clone()),
        ("pointer", pointer.faults.clone()),
        ("verifier", verifier.faults.clone()),
    ];
    let servers = [serve(planner.replies).unwrap(), serve(pointer.replies).unwrap(), serve(verifier.replies).unwrap()];

    let dir = std::env::temp_dir().join(format!("capstan-model-faults-{}", std::process::id()));
    let record = dir.join("faults.mcap");
    let secret = "sk-fault-suite-never-shown-93c1";
    let o = Command::new(env!("CARGO_BIN_EXE_capstan"))
        .args(["run", "pick up the yellow bottle", "--planner", "openai", "--base-url", &servers[0].url])
        .args(["--vlm", "openai", "--vlm-base-url", &servers[1].url])
        .args(["--verifier", "vlm", "--verifier-base-url", &servers[2].url])
        .args(["--model-timeout-s", "1", "--attempts", "3", "--record", &record.to_string_lossy()])
        .env("OPENAI_API_KEY", secret)
        .output()
        .unwrap();
    let (out, err) = (String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "{out}{err}");
    assert!(!err.contains("panicked"), "{err}");
    // The bad calls came back to the model as errors it could correct, then the real one ran.
    assert!(out.contains("pick {\"object\":\"yellow bottle\"} -> FAILED [invalid_call]"), "{out}");
    assert!(out.contains("fly {\"target\":\"yellow bottle\"} -> FAILED [invalid_call]"), "{out}");
    assert!(out.contains("pick {\"target\":\"yellow bottle\"} -> "), "{out}");

    // Every request any server got is a model call in the recording, and the file is whole.
    let requests: Vec<usize> = servers.iter().map(|s| s.requests.lock().unwrap().len()).collect();
    let read = capstan_agent::recording::read_recording(&record, &|_| true).unwrap();
    assert!(read.truncated.is_none(), "the recording was not finished: {:?}", read.truncated);
    let total = requests.iter().sum::<usize>() as u64;
    assert_eq!(read.counts.get("/model"), Some(&total), "requests per server: {requests:?}");
    for t in ["/tool/call", "/tool/result", "/verifier/verdict", "/camera/image", "/summary"] {
        assert!(read.counts.get(t).is_some_and(|n| *n > 0), "{t} missing: {:?}", read.counts);
    }
    // Each role's failed calls, as analyze counts them.
    let a = Command::new(env!("CARGO_BIN_EXE_capstan")).args(["analyze", &record.to_string_lossy()]).output().unwrap();
    let report = String::from_utf8_lossy(&a.stdout);
    assert!(a.status.success(), "{report}");
    for role in ["planner", "pointer", "verifier"] {
        assert!(report.contains(&format!("model calls, {role}: ")), "{report}");
    }
    // The key went to the servers and nowhere else.
    assert!(servers[0].requests.lock().unwrap()[0].0.contains(secret), "the key was not sent");
    assert!(!out.contains(secret) && !err.contains(secret) && !report.contains(secret), "the key was printed");
    let bytes = std::fs::read(&record).unwrap();
    assert!(!bytes.windows(secret.len()).any(|w| w == secret.as_bytes()), "the key is in the recording");

    let mut table = String::from("faults injected (role, kind, count):\n");
    for (role, faults) in &injected {
        for (kind, n) in faults {
            table.push_str(&format!("  {role:9} {kind:30} {n}\n"));
        }
    }
    eprintln!("{table}requests per server (planner, pointer, verifier): {requests:?}\n{report}");
    let _ = std::fs::remove_dir_all(&dir);
}
