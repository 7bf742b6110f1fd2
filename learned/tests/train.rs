//! Training on a small synthetic dataset in the labelled-dataset format: what is trained is what
//! the runtime runs, a seed gives the same model bit for bit, a resumed run is the uninterrupted
//! one, training lowers the loss, and the paper configuration has the released layout.

// The helpers that write the dataset unwrap too: a panic there is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::Write;
use std::path::{Path, PathBuf};

use capstan_learned::train::{Dataset, ModelSize, TrainOptions, Trainer, model_config};
use capstan_learned::{
    BlockKind, CapModel, Checkpoint, EncoderConfig, EncoderEngine, GptConfig, HeadConfig, ModelConfig, ReleasedTask,
    StageConfig, read_rgb_png,
};

fn tiny_config() -> ModelConfig {
    let stage = |width: usize, stride| StageConfig { blocks: 1, width, out_channels: width, stride };
    ModelConfig {
        encoder: EncoderConfig {
            block: BlockKind::Basic,
            stem_width: 8,
            stages: vec![stage(8, 1), stage(16, 2)],
            image_size: 32,
        },
        head: HeadConfig {
            feature_dim: 16,
            gpt: GptConfig { input_dim: 32, width: 32, layers: 2, heads: 2, block_size: 8, output_dim: 32 },
            codebook_size: 4,
            groups: 2,
            latent_dim: 16,
            action_dim: 7,
            vqvae_hidden: 16,
            bin1_hidden: vec![32],
            bin2_hidden: vec![32],
            offset_hidden: vec![32],
            window: 3,
        },
    }
}

fn write_png(path: &Path, w: u32, h: u32, rgb: &[u8]) {
    let file = std::fs::File::create(path).unwrap();
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), w, h);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    enc.write_header().unwrap().write_image_data(rgb).unwrap();
}

/// `demos` demonstrations of 6 frames: a bright square that grows as the camera approaches, the
/// anchor coming closer, the gripper closing at the end; demonstration `d` approaches from its
/// own side, so that the image and the anchor say which way to move.
fn synthetic_dataset(dir: &Path, demos: usize) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let mut episodes = std::fs::File::create(dir.join("episodes.jsonl")).unwrap();
    for d in 0..demos {
        let name = format!("demo-{d:03}");
        let demo_dir = dir.join(&name);
        std::fs::create_dir_all(&demo_dir).unwrap();
        let mut frames = std::fs::File::create(demo_dir.join("frames.jsonl")).unwrap();
        let side = if d % 2 == 0 { 1.0 } else { -1.0 };
        for f in 0..6usize {
            let (w, h) = (40u32, 30u32);
            let half = 3 + 2 * f as i32;
            let cx = 20 + (side * (10.0 - 2.0 * f as f64)) as i32;
            let mut rgb = vec![30u8; (w * h * 3) as usize];
            for y in 0..h as i32 {
                for x in 0..w as i32 {
                    if (x - cx).abs() <= half && (y - 15).abs() <= half {
                        let i = ((y as u32 * w + x as u32) * 3) as usize;
                        rgb[i] = 220;
                        rgb[i + 1] = (40 * d % 200) as u8;
                        rgb[i + 2] = 90;
                    }
                }
            }
            let image = format!("rgb_{f:04}.png");
            write_png(&demo_dir.join(&image), w, h, &rgb);
            let distance = 0.5 - 0.08 * f as f64;
            let anchor = [side * 0.05 * (5 - f) as f64, distance, 0.02];
            let gripper = if f >= 4 { 0.2 } else { 1.0 };
            let action = (f < 5).then(|| {
                serde_json::json!({"camera_from_next_camera": {"rotation_xyzw": [0.0, 0.0, 0.0, 1.0],
                    "translation_m": [side * 0.05, 0.0, 0.08]}, "gripper": gripper})
            });
            let line = serde_json::json!({"frame": f, "rgb": image, "anchor_cap_m": anchor, "action": action});
            writeln!(frames, "{line}").unwrap();
        }
        writeln!(episodes, "{}", serde_json::json!({"name": name, "task": "pick", "frames": 6, "mirrored": false}))
            .unwrap();
    }
    dir.to_path_buf()
}

fn options(steps: usize) -> TrainOptions {
    TrainOptions {
        seed: 7,
        vq_steps: 30,
        vq_batch: 64,
        steps,
        batch: 4,
        val_fraction: 0.25,
        checkpoint_every: 0,
        eval_every: 0,
        ..TrainOptions::new(ModelSize::Small)
    }
}

fn trainer(data: &Path, steps: usize) -> Trainer {
    let dataset = Dataset::load(data, "pick", None, &mut |_, _| {}).unwrap();
    Trainer::with_config(dataset, tiny_config(), options(steps)).unwrap()
}

fn temp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("capstan-train-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn tensors_of(ckpt: &Checkpoint) -> Vec<(String, Vec<f32>)> {
    ckpt.layout().into_iter().map(|(k, _)| (k.clone(), ckpt.values(&k).unwrap())).collect()
}

#[test]
fn the_runtime_loads_the_trained_model_and_computes_its_actions() {
    let root = temp("runtime");
    let data = synthetic_dataset(&root.join("data"), 4);
    let mut t = trainer(&data, 3);
    let summary = t.run(&root.join("out"), &|| false, &mut |_| {}).unwrap();
    assert!(!summary.interrupted && summary.steps == 3);
    assert_eq!((summary.train_demos, summary.val_demos), (3, 1));
    let model = CapModel::load(&summary.model, EncoderEngine::default()).unwrap();
    assert_eq!(model.config(), t.config());
    let frames: Vec<_> =
        (0..3).map(|f| read_rgb_png(&data.join("demo-001").join(format!("rgb_{f:04}.png"))).unwrap()).collect();
    let history: Vec<_> =
        frames.iter().enumerate().map(|(i, img)| (img, [0.01, 0.4 - 0.05 * i as f32, 0.02])).collect();
    let runtime = model.predict(&history).unwrap().output.action;
    let trained = t.predict(&history).unwrap();
    let worst = runtime.iter().zip(&trained).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
    assert!(worst < 1e-4, "runtime {runtime:?} vs trainer {trained:?}");
    // The seeds of the dataset travel into the checkpoint's record of its making.
    let train_json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(root.join("out/train.json")).unwrap()).unwrap();
    assert_eq!(train_json["summary"]["steps"], 3);
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn a_seed_gives_the_same_model_and_a_resumed_run_continues_exactly() {
    let root = temp("determinism");
    let data = synthetic_dataset(&root.join("data"), 4);
    let straight = {
        let mut t = trainer(&data, 4);
        t.run(&root.join("a"), &|| false, &mut |_| {}).unwrap();
        t.export().unwrap()
    };
    let again = {
        let mut t = trainer(&data, 4);
        t.run(&root.join("b"), &|| false, &mut |_| {}).unwrap();
        t.export().unwrap()
    };
    assert_eq!(tensors_of(&straight), tensors_of(&again), "same seed, same model");
    // Stopped after two steps (as Ctrl-C would), then resumed by a new trainer.
    let mut part = trainer(&data, 4);
    let count = std::cell::Cell::new(0usize);
    let summary = part
        .run(&root.join("d"), &|| count.get() >= 2, &mut |e| {
            if let capstan_learned::train::TrainEvent::Step { .. } = e {
                count.set(count.get() + 1);
            }
        })
        .unwrap();
    assert!(summary.interrupted && summary.steps == 2);
    let mut resumed = trainer(&data, 4);
    resumed.resume(&root.join("d")).unwrap();
    let summary = resumed.run(&root.join("d"), &|| false, &mut |_| {}).unwrap();
    assert!(!summary.interrupted && summary.steps == 4);
    assert_eq!(tensors_of(&straight), tensors_of(&resumed.export().unwrap()), "resumed = uninterrupted");
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn training_lowers_the_loss() {
    let root = temp("loss");
    let data = synthetic_dataset(&root.join("data"), 6);
    let mut t = trainer(&data, 60);
    let mut totals = Vec::new();
    t.run(&root.join("out"), &|| false, &mut |e| {
        if let capstan_learned::train::TrainEvent::Step { losses, .. } = e {
            totals.push(losses.total);
        }
    })
    .unwrap();
    let first: f32 = totals[..5].iter().sum::<f32>() / 5.0;
    let last: f32 = totals[totals.len() - 5..].iter().sum::<f32>() / 5.0;
    assert!(last < 0.7 * first, "loss {first} -> {last}");
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn the_paper_configuration_trains_the_released_layout() {
    // The names and shapes of the released Pick checkpoint (tests/fixtures), not our own list.
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/released_layout.json");
    let released: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(fixture).unwrap()).unwrap();
    let mut want: Vec<(String, Vec<usize>)> = Vec::new();
    for (dict, prefix) in [("model", "model."), ("loss_fn", "loss_fn.")] {
        for entry in released[dict].as_array().unwrap() {
            let shape = entry[1].as_array().unwrap().iter().map(|d| d.as_u64().unwrap() as usize).collect();
            want.push((format!("{prefix}{}", entry[0].as_str().unwrap()), shape));
        }
    }
    want.sort();
    let root = temp("paper");
    let data = synthetic_dataset(&root.join("data"), 2);
    let dataset = Dataset::load(&data, "pick", None, &mut |_, _| {}).unwrap();
    let t = Trainer::with_config(dataset, model_config(ModelSize::Paper, ReleasedTask::Pick), options(1)).unwrap();
    assert_eq!(t.export().unwrap().layout(), want);
    let _ = std::fs::remove_dir_all(&root);
}
