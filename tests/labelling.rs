//! Hindsight contact labelling on demonstrations recorded from the privileged experts: the
//! dataset is written, its anchors agree with the camera poses, and its labels lie close to
//! the simulator's true contact.

#![allow(clippy::unwrap_used, clippy::expect_used)]
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use capstan_agent::recording::Recorder;
use capstan_harness::eval::{EvalConfig, PolicyKind, run_eval_recorded};
use capstan_harness::labelling::{DatasetWriter, LabelConfig};
use capstan_skills::{CancelToken, CapTask};
use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3};
use serde_json::Value;

fn record_expert_demos(dir: &Path, task: CapTask, episodes: usize) -> PathBuf {
    let path = dir.join(format!("{}.mcap", task.name()));
    let recorder = std::sync::Mutex::new(Recorder::create(&path, &BTreeMap::new()).unwrap());
    let config = EvalConfig { episodes, jobs: 2, policy: PolicyKind::Expert, ..EvalConfig::new(task) };
    run_eval_recorded(&config, &CancelToken::new(), &|_, _| {}, Some(&recorder)).unwrap();
    recorder.into_inner().unwrap().finish(&serde_json::json!({})).unwrap();
    path
}

fn lines(path: &Path) -> Vec<Value> {
    std::fs::read_to_string(path).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

fn pose(v: &Value) -> Isometry3<f64> {
    let t: Vec<f64> = serde_json::from_value(v["translation_m"].clone()).unwrap();
    let q: Vec<f64> = serde_json::from_value(v["rotation_xyzw"].clone()).unwrap();
    Isometry3::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        UnitQuaternion::from_quaternion(Quaternion::new(q[3], q[0], q[1], q[2])),
    )
}

fn point(v: &Value) -> Point3<f64> {
    let p: Vec<f64> = serde_json::from_value(v.clone()).unwrap();
    Point3::new(p[0], p[1], p[2])
}

#[test]
fn expert_pick_demonstrations_are_labelled_close_to_the_true_contact() {
    let dir = std::env::temp_dir().join(format!("capstan-label-pick-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let recording = record_expert_demos(&dir, CapTask::Pick, 6);
    let out = dir.join("dataset");
    let mut writer = DatasetWriter::create(&out, LabelConfig::default(), false).unwrap();
    writer.add_recording(&recording, &mut |_, _| {}).unwrap();
    let report = writer.finish().unwrap();
    let pick = &report.tasks["pick"];
    assert_eq!(pick.demos, 6);
    assert!(pick.labelled >= 5, "{pick:?}");
    assert!(pick.frames_kept < pick.frames, "the static-frame filter drops the frames that barely move");
    assert_eq!(pick.contact_error_m.len(), pick.labelled, "every labelled expert grasp has a true contact");
    // The label is the point between the fingertips; the true contact is where the fingers
    // touch the object: within a few centimetres (the object sits between the finger pads).
    let worst = pick.contact_error_m.iter().copied().fold(0.0, f64::max);
    assert!(worst < 0.05, "label error at contact up to {worst} m");

    let episodes = lines(&out.join("episodes.jsonl"));
    assert_eq!(episodes.len(), pick.labelled);
    let dataset: Value = serde_json::from_str(&std::fs::read_to_string(out.join("dataset.json")).unwrap()).unwrap();
    assert_eq!(dataset["format"], "capstan.contact_labels");
    for e in &episodes {
        let demo = out.join(e["name"].as_str().unwrap());
        let frames = lines(&demo.join("frames.jsonl"));
        assert_eq!(frames.len() as u64, e["frames"].as_u64().unwrap());
        let contact = usize::try_from(e["contact_frame"].as_u64().unwrap()).unwrap();
        // Before contact every anchor is one world point: the fingertips at contact.
        let at_contact = pose(&frames[contact]["world_from_camera"]) * point(&frames[contact]["anchor_camera_m"]);
        for f in &frames[..contact] {
            let world = pose(&f["world_from_camera"]) * point(&f["anchor_camera_m"]);
            assert!((world - at_contact).norm() < 1e-6, "{}: {world} vs {at_contact}", e["name"]);
            assert_eq!(f["phase"], "approach");
        }
        // From contact on the anchor stays at the fingertips.
        for f in &frames[contact..] {
            assert!((point(&f["anchor_camera_m"]) - Point3::new(0.0, 0.04, 0.175)).norm() < 1e-12);
        }
        for f in &frames {
            for key in ["rgb", "depth"] {
                let bytes = std::fs::read(demo.join(f[key].as_str().unwrap())).unwrap();
                assert!(bytes.starts_with(b"\x89PNG"), "{key} of {}", e["name"]);
            }
        }
        assert!(frames.last().unwrap()["action"].is_null());
        assert!(frames[0]["action"]["camera_from_next_camera"].is_object());
    }
    // An existing dataset is not overwritten by accident.
    assert!(DatasetWriter::create(&out, LabelConfig::default(), false).is_err());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn close_demonstrations_use_the_contact_marker_and_mirror() {
    let dir = std::env::temp_dir().join(format!("capstan-label-close-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let recording = record_expert_demos(&dir, CapTask::Close, 4);
    let out = dir.join("dataset");
    let config = LabelConfig { mirror: true, ..LabelConfig::default() };
    let mut writer = DatasetWriter::create(&out, config, false).unwrap();
    writer.add_recording(&recording, &mut |_, _| {}).unwrap();
    let report = writer.finish().unwrap();
    let close = &report.tasks["close"];
    assert!(close.labelled >= 2, "{close:?}");
    assert_eq!(close.mirrored, close.labelled);
    let episodes = lines(&out.join("episodes.jsonl"));
    let original = episodes.iter().find(|e| e["mirrored"] == false).unwrap();
    let name = original["name"].as_str().unwrap();
    let mirrored = lines(&out.join(format!("{name}-mirrored")).join("frames.jsonl"));
    let frames = lines(&out.join(name).join("frames.jsonl"));
    assert_eq!(frames.len(), mirrored.len());
    for (f, m) in frames.iter().zip(&mirrored) {
        let (a, b) = (point(&f["anchor_camera_m"]), point(&m["anchor_camera_m"]));
        assert!((Vector3::new(-a.x, a.y, a.z) - b.coords).norm() < 1e-12);
        let w = f["intrinsics"]["width"].as_f64().unwrap();
        if let (Some(u), Some(mu)) = (f["anchor_pixel"][0].as_f64(), m["anchor_pixel"][0].as_f64()) {
            assert!((u + mu - w).abs() < 1e-6, "pixel {u} mirrors to {mu} in a {w} wide image");
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn two_recordings_with_one_file_name_label_into_one_dataset_side_by_side() {
    // Every `capstan demos --keep-recording` leaves a `recording.mcap`: labelling two of them into
    // one dataset must keep both sets of demonstrations.
    let dir = std::env::temp_dir().join(format!("capstan-label-two-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let first = record_expert_demos(&dir.join("a"), CapTask::Pick, 3);
    let second = record_expert_demos(&dir.join("b"), CapTask::Pick, 3);
    assert_eq!(first.file_name(), second.file_name());
    let out = dir.join("dataset");
    let mut writer = DatasetWriter::create(&out, LabelConfig::default(), false).unwrap();
    writer.add_recording(&first, &mut |_, _| {}).unwrap();
    writer.add_recording(&second, &mut |_, _| {}).unwrap();
    let report = writer.finish().unwrap();
    let labelled = report.tasks["pick"].labelled;
    assert!(labelled >= 4, "{:?}", report.tasks["pick"]);
    let names: Vec<String> =
        lines(&out.join("episodes.jsonl")).iter().map(|e| e["name"].as_str().unwrap().to_owned()).collect();
    assert_eq!(names.len(), labelled);
    let distinct: std::collections::BTreeSet<&String> = names.iter().collect();
    assert_eq!(distinct.len(), names.len(), "a name is used twice: {names:?}");
    for name in &names {
        assert!(out.join(name).join("frames.jsonl").is_file(), "{name} has no frames");
    }
    // Each demonstration carries its episode's seed, and dataset.json lists them: the scenes
    // an evaluation must not use. Both recordings ran seed 0's first three episodes.
    let seeds: std::collections::BTreeSet<u64> = lines(&out.join("episodes.jsonl"))
        .iter()
        .map(|e| e["seed"].as_u64().expect("a seed per demonstration"))
        .collect();
    let possible: std::collections::BTreeSet<u64> = (0..3).map(|i| capstan_harness::eval::episode_seed(0, i)).collect();
    assert!(seeds.is_subset(&possible) && !seeds.is_empty(), "{seeds:?}");
    let dataset: Value = serde_json::from_str(&std::fs::read_to_string(out.join("dataset.json")).unwrap()).unwrap();
    let listed: std::collections::BTreeSet<u64> =
        dataset["seeds"]["episodes"].as_array().unwrap().iter().map(|s| s.as_u64().unwrap()).collect();
    assert_eq!(listed, seeds);
    let _ = std::fs::remove_dir_all(&dir);
}
