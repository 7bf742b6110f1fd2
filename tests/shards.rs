//! Split evaluations: `eval --shard K/N`, `--resume` and `capstan merge` give the result of one
//! run, whatever the order of the shards and wherever a run was cut off.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

fn capstan(args: &[&str], env: &[(&str, &str)]) -> std::process::Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_capstan"));
    c.args(args).env_remove("SLURM_ARRAY_TASK_ID").env_remove("JOB_COMPLETION_INDEX");
    for (k, v) in env {
        c.env(k, v);
    }
    c.output().expect("binary runs")
}

fn ok(o: &std::process::Output) {
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

fn read(p: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(p).unwrap()).unwrap()
}

/// A result without what depends on the clock and the machine.
fn without_timing(mut v: Value) -> Value {
    let map = v.as_object_mut().unwrap();
    for k in ["wall_s", "episodes_per_s", "env_steps_per_s", "jobs"] {
        map.remove(k);
    }
    for e in map.get_mut("episodes_detail").unwrap().as_array_mut().unwrap() {
        let e = e.as_object_mut().unwrap();
        e.remove("physics_s");
        e.remove("render_s");
    }
    v
}

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("capstan-shards-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

const RUN: [&str; 6] = ["eval", "pick", "--episodes", "9", "--seed", "1000"];

#[test]
fn shards_merged_in_any_order_are_one_run() {
    let d = dir("merge");
    let whole = d.join("whole.json");
    ok(&capstan(&[&RUN[..], &["--json", whole.to_str().unwrap()]].concat(), &[]));
    let shard_file = |k: usize| d.join(format!("shard{k}.json"));
    // Shard 1 takes its index from Slurm's variable, shard 2 from a Kubernetes Indexed Job's.
    ok(&capstan(&[&RUN[..], &["--shard", "0/3", "--json", shard_file(0).to_str().unwrap()]].concat(), &[]));
    let f1 = shard_file(1);
    ok(&capstan(
        &[&RUN[..], &["--shard", "env/3", "--json", f1.to_str().unwrap()]].concat(),
        &[("SLURM_ARRAY_TASK_ID", "1")],
    ));
    let f2 = shard_file(2);
    ok(&capstan(
        &[&RUN[..], &["--shard", "env/3", "--json", f2.to_str().unwrap()]].concat(),
        &[("JOB_COMPLETION_INDEX", "2")],
    ));
    for (k, f) in [(1, &f1), (2, &f2)] {
        let v = read(f);
        assert_eq!(v["shard"], format!("{k}/3"));
        let indices: Vec<u64> =
            v["episodes_detail"].as_array().unwrap().iter().map(|e| e["index"].as_u64().unwrap()).collect();
        assert_eq!(indices, [k, k + 3, k + 6]);
    }
    let merged = d.join("merged.json");
    let (s0, s1, s2) = (shard_file(0), f1.clone(), f2.clone());
    ok(&capstan(
        &[
            "merge",
            s2.to_str().unwrap(),
            s0.to_str().unwrap(),
            s1.to_str().unwrap(),
            "--json",
            merged.to_str().unwrap(),
        ],
        &[],
    ));
    assert_eq!(without_timing(read(&merged)), without_timing(read(&whole)));
    // What cannot be one run is refused.
    let out = d.join("bad.json");
    for (files, why) in [
        (vec![&s0, &s1], "shard 2/3 is missing"),
        (vec![&s0, &s1, &s2, &s1], "shard 1/3 is given twice"),
        (vec![&s0, &s1, &whole], "not one split"),
    ] {
        let mut args = vec!["merge"];
        args.extend(files.iter().map(|f| f.to_str().unwrap()));
        args.extend(["--json", out.to_str().unwrap()]);
        let o = capstan(&args, &[]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && err.contains(why), "{why}: {err}");
    }
    let o = capstan(&[&RUN[..], &["--shard", "env/3"]].concat(), &[]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("none of SLURM_ARRAY_TASK_ID, JOB_COMPLETION_INDEX is set"));
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn a_run_cut_off_mid_line_resumes_to_the_same_result() {
    let d = dir("resume");
    let whole = d.join("whole.json");
    ok(&capstan(&[&RUN[..], &["--json", whole.to_str().unwrap()]].concat(), &[]));
    let stream = std::fs::read_to_string(d.join("whole.episodes.jsonl")).unwrap();
    let lines: Vec<&str> = stream.lines().collect();
    // Four episodes written whole, the fifth cut off by the crash.
    let cut = format!("{}\n{}", lines[..4].join("\n"), &lines[4][..30]);
    std::fs::write(d.join("run.episodes.jsonl"), cut).unwrap();
    let run = d.join("run.json");
    let o = capstan(&[&RUN[..], &["--json", run.to_str().unwrap(), "--resume"]].concat(), &[]);
    ok(&o);
    assert!(String::from_utf8_lossy(&o.stdout).contains("resuming: 4 episodes already done"));
    assert_eq!(without_timing(read(&run)), without_timing(read(&whole)));
    let resumed = std::fs::read_to_string(d.join("run.episodes.jsonl")).unwrap();
    let mut indices: Vec<u64> =
        resumed.lines().map(|l| serde_json::from_str::<Value>(l).unwrap()["index"].as_u64().unwrap()).collect();
    indices.sort_unstable();
    assert_eq!(indices, (0..9).collect::<Vec<_>>(), "each episode once in the stream");
    // Another evaluation's stream is not resumed into this one.
    let o =
        capstan(&["eval", "pick", "--episodes", "9", "--seed", "7", "--json", run.to_str().unwrap(), "--resume"], &[]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("not of this evaluation"));
    std::fs::remove_dir_all(&d).unwrap();
}
