//! The training loop from the command line: `capstan demos`, `capstan train` (with a resumed
//! run) and `capstan eval --policy cap:DIR` on what was trained, which records how the model was
//! made.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::process::Command;

fn capstan(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_capstan")).args(args).output().expect("binary runs")
}

fn read_json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn text(o: &std::process::Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

#[test]
fn demonstrations_train_a_model_that_eval_runs() {
    let root = std::env::temp_dir().join(format!("capstan-training-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let (data, model, eval) = (root.join("data"), root.join("model"), root.join("eval.json"));
    let s = |p: &Path| p.to_str().unwrap().to_owned();

    let o = capstan(&["demos", "pick", "--episodes", "3", "--out", &s(&data)]);
    assert!(o.status.success(), "{}", text(&o));
    let info = read_json(&data.join("dataset.json"));
    assert_eq!(info["seeds"]["base"], 100_000, "the demonstration seeds are recorded: {info}");
    assert!(!data.join("recording.mcap").exists(), "the recording is removed unless kept");
    let o = capstan(&["demos", "pick", "--episodes", "3", "--out", &s(&data)]);
    assert!(!o.status.success() && text(&o).contains("--overwrite"), "{}", text(&o));

    let train = |extra: &[&str]| {
        let mut args = vec!["train", data.to_str().unwrap(), "--task", "pick", "--out", model.to_str().unwrap()];
        args.extend_from_slice(&["--vq-steps", "5", "--batch", "2", "--checkpoint-every", "1", "--val-fraction", "0"]);
        args.extend_from_slice(extra);
        capstan(&args)
    };
    let o = train(&["--steps", "2"]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        model.join("pick.safetensors").is_file() && model.join("checkpoints/pick-step000001.safetensors").is_file()
    );
    let o = train(&["--steps", "2"]);
    assert!(
        !o.status.success() && text(&o).contains("--resume"),
        "a second run does not overwrite the first: {}",
        text(&o)
    );
    let o = train(&["--steps", "3", "--resume"]);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(read_json(&model.join("train.json"))["summary"]["steps"], 3);

    let o = capstan(&[
        "eval",
        "pick",
        "--episodes",
        "2",
        "--seed",
        "1000",
        "--policy",
        &format!("cap:{}", s(&model)),
        "--json",
        &s(&eval),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let summary = read_json(&eval);
    let training = &summary["policy_training"];
    assert_eq!(training["trained_by"], "capstan train");
    assert_eq!(training["steps"], "3");
    assert!(
        training["dataset"].as_str().unwrap().contains("100000"),
        "the dataset's seeds travel with the model: {training}"
    );

    let o = capstan(&["train", "Cargo.toml", "--task", "pick", "--out", &s(&root.join("bad"))]);
    assert!(!o.status.success() && text(&o).contains("episodes.jsonl"), "{}", text(&o));
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn held_out_objects_stay_out_of_the_demonstrations_and_are_the_only_targets_of_an_eval() {
    let root = std::env::temp_dir().join(format!("capstan-held-out-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let (data, eval) = (root.join("data"), root.join("eval.json"));
    let s = |p: &Path| p.to_str().unwrap().to_owned();

    let o = capstan(&[
        "demos",
        "pick",
        "--episodes",
        "3",
        "--out",
        &s(&data),
        "--without-family",
        "mug",
        "--without-texture",
        "checker",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let objects = &read_json(&data.join("dataset.json"))["seeds"]["objects"];
    assert_eq!(objects["description"], "without mug, checker", "the dataset records what it left out: {objects}");
    assert!(objects["scenes_scanned"].as_u64().unwrap() >= 3);

    let o =
        capstan(&["eval", "pick", "--episodes", "3", "--seed", "1000", "--target-family", "mug", "--json", &s(&eval)]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("objects: target mug"), "{}", text(&o));
    let summary = read_json(&eval);
    let episodes = summary["episodes_detail"].as_array().unwrap();
    assert_eq!(episodes.len(), 3);
    for e in episodes {
        assert!(e["target"].as_str().unwrap().ends_with(" mug"), "only mugs are targets: {e}");
    }
    let indices: Vec<u64> = episodes.iter().map(|e| e["index"].as_u64().unwrap()).collect();
    assert!(indices.windows(2).all(|w| w[0] < w[1]), "the first passing indices, in order: {indices:?}");

    let o = capstan(&["eval", "pick", "--episodes", "1", "--target-family", "teapot"]);
    assert!(!o.status.success() && text(&o).contains("bottle"), "an unknown family lists the known ones: {}", text(&o));
    let o = capstan(&["eval", "open", "--episodes", "1", "--target-family", "mug"]);
    assert!(!o.status.success() && text(&o).contains("Pick scenes only"), "{}", text(&o));
    let _ = std::fs::remove_dir_all(&root);
}
