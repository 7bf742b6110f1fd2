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

#[test]
fn the_slurm_array_and_the_kubernetes_indexed_job_run_the_shards_of_one_evaluation() {
    let d = dir("jobs");
    let eval = ["pick", "--episodes", "8", "--seed", "1000"];
    let o = capstan(
        &[&["jobs", "slurm", "--shards", "4", "--jobs", "1", "--out-dir", d.to_str().unwrap(), "--"][..], &eval]
            .concat(),
        &[],
    );
    ok(&o);
    let script = String::from_utf8(o.stdout).unwrap();
    assert!(script.contains("#SBATCH --array=0-3\n") && script.contains("#SBATCH --cpus-per-task=1\n"), "{script}");
    // Play the array here: each task is the script with its SLURM_ARRAY_TASK_ID, capstan on PATH.
    let script_path = d.join("eval.sbatch");
    std::fs::write(&script_path, &script).unwrap();
    let bin_dir = Path::new(env!("CARGO_BIN_EXE_capstan")).parent().unwrap().to_path_buf();
    let path = format!("{}:{}", bin_dir.display(), std::env::var("PATH").unwrap_or_default());
    for task in ["3", "1", "0", "2"] {
        let o = Command::new("bash")
            .arg(&script_path)
            .env("SLURM_ARRAY_TASK_ID", task)
            .env("PATH", &path)
            .output()
            .unwrap();
        ok(&o);
    }
    let shards: Vec<String> = (0..4).map(|k| d.join(format!("shard-{k}.json")).to_str().unwrap().to_string()).collect();
    let merged = d.join("merged.json");
    let mut args: Vec<&str> = vec!["merge"];
    args.extend(shards.iter().map(String::as_str));
    args.extend(["--json", merged.to_str().unwrap()]);
    ok(&capstan(&args, &[]));
    let whole = d.join("whole.json");
    ok(&capstan(&[&["eval"][..], &eval, &["--json", whole.to_str().unwrap()]].concat(), &[]));
    assert_eq!(without_timing(read(&merged)), without_timing(read(&whole)));

    let o =
        capstan(&[&["jobs", "kubernetes", "--shards", "4", "--image", "lab/capstan:1", "--"][..], &eval].concat(), &[]);
    ok(&o);
    let job: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(job["kind"], "Job");
    let spec = &job["spec"];
    assert_eq!(
        (spec["completionMode"].as_str(), spec["completions"].as_u64(), spec["parallelism"].as_u64()),
        (Some("Indexed"), Some(4), Some(4))
    );
    let pod = &spec["template"]["spec"];
    assert_eq!(pod["restartPolicy"], "Never");
    let container = &pod["containers"][0];
    assert_eq!(container["image"], "lab/capstan:1");
    let command: Vec<&str> = container["command"].as_array().unwrap().iter().map(|w| w.as_str().unwrap()).collect();
    assert_eq!(command.last(), Some(&"/results/shard-$(JOB_COMPLETION_INDEX).json"));
    assert_eq!(container["volumeMounts"][0]["mountPath"], "/results");
    // The pod's command, as the kubelet expands it, runs one shard.
    let index = "2";
    let out = d.join(format!("k8s-shard-{index}.json"));
    let mut expanded: Vec<String> = command[1..].iter().map(|w| w.to_string()).collect();
    *expanded.last_mut().unwrap() = out.to_str().unwrap().to_string();
    let refs: Vec<&str> = expanded.iter().map(String::as_str).collect();
    ok(&capstan(&refs, &[("JOB_COMPLETION_INDEX", index)]));
    let shard2 = read(&out);
    assert_eq!(shard2["shard"], "2/4");
    assert_eq!(
        without_timing(shard2)["episodes_detail"],
        without_timing(read(Path::new(&shards[2])))["episodes_detail"]
    );
    std::fs::remove_dir_all(&d).unwrap();
}
