//! Parity with the PyTorch reference (tools/reference_policy.py): small random checkpoints in
//! the released layout, their inputs and the expected values of every stage, generated once and
//! committed under tests/fixtures. Rust must match within 1e-4 absolute on both encoder engines.

use std::path::{Path, PathBuf};

use capstan_learned::{CapModel, Checkpoint, EncoderEngine, LearnedError, ModelConfig, ReleasedTask, read_rgb_png};
use serde_json::Value;

const TOLERANCE: f32 = 1e-4;

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures")
}

fn cases() -> Value {
    let text = std::fs::read_to_string(fixtures().join("cases.json")).expect("fixture cases");
    serde_json::from_str(&text).expect("cases JSON")
}

fn floats(v: &Value) -> Vec<f32> {
    v.as_array().expect("array").iter().map(|x| x.as_f64().expect("number") as f32).collect()
}

fn worst(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len(), "lengths differ");
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

/// Worst absolute differences of one case: features, GPT output, action; and whether codes match.
#[derive(Debug, Default, Clone, Copy)]
struct Diffs {
    features: f32,
    gpt: f32,
    action: f32,
}

fn run_case(model: &CapModel, case: &Value) -> (Diffs, bool, Vec<f32>) {
    let frames: Vec<_> = case["frames"]
        .as_array()
        .expect("frames")
        .iter()
        .map(|f| {
            let img = read_rgb_png(&fixtures().join(f["image"].as_str().expect("image"))).expect("fixture PNG");
            let a = floats(&f["anchor_cap"]);
            (img, [a[0], a[1], a[2]])
        })
        .collect();
    let history: Vec<_> = frames.iter().map(|(i, a)| (i, *a)).collect();
    let p = model.predict(&history).expect("prediction");
    let e = &case["expected"];
    let mut d = Diffs::default();
    for (got, want) in p.features.iter().zip(e["features"].as_array().expect("features")) {
        d.features = d.features.max(worst(got, &floats(want)));
    }
    for (got, want) in p.output.gpt_output.iter().zip(e["gpt_output"].as_array().expect("gpt")) {
        d.gpt = d.gpt.max(worst(got, &floats(want)));
    }
    d.action = worst(&p.output.action, &floats(&e["action"]));
    let codes: Vec<usize> =
        e["codes"].as_array().expect("codes").iter().map(|c| c.as_u64().expect("code") as usize).collect();
    (d, codes == p.output.codes.to_vec(), p.output.action)
}

#[test]
fn every_stage_matches_pytorch_on_both_engines() {
    let cases = cases();
    for (name, entry) in cases.as_object().expect("object") {
        let ckpt = Checkpoint::load(&fixtures().join(entry["checkpoint"].as_str().expect("path"))).expect("load .pt");
        for engine in [EncoderEngine::Gemm, EncoderEngine::Candle] {
            let model = CapModel::from_checkpoint(&ckpt, engine).expect("model");
            let mut all = Diffs::default();
            for case in entry["cases"].as_array().expect("cases") {
                let (d, codes_equal, _) = run_case(&model, case);
                assert!(codes_equal, "{name} on {}: codes differ", engine.name());
                all.features = all.features.max(d.features);
                all.gpt = all.gpt.max(d.gpt);
                all.action = all.action.max(d.action);
            }
            eprintln!(
                "{name} ({}): worst |diff| features {:.2e}, GPT output {:.2e}, action {:.2e}; codes equal",
                engine.name(),
                all.features,
                all.gpt,
                all.action
            );
            assert!(all.features < TOLERANCE && all.gpt < TOLERANCE && all.action < TOLERANCE, "{name}: {all:?}");
        }
    }
}

#[test]
fn a_released_layout_pt_converts_to_safetensors_and_back_to_the_same_actions() {
    let cases = cases();
    let dir = std::env::temp_dir().join(format!("capstan-learned-convert-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    for (name, entry) in cases.as_object().expect("object") {
        let pt = Checkpoint::load(&fixtures().join(entry["checkpoint"].as_str().expect("path"))).expect("load .pt");
        let out = dir.join(format!("{name}.safetensors"));
        pt.save_safetensors(&out).expect("save");
        let st = Checkpoint::load(&out).expect("load safetensors");
        #[cfg(unix)]
        {
            // A converted model can be shared: it gets the permissions any new file here gets.
            use std::os::unix::fs::PermissionsExt;
            let plain = dir.join(format!("{name}.plain"));
            std::fs::write(&plain, b"").expect("plain file");
            let mode = |p: &std::path::Path| std::fs::metadata(p).expect("metadata").permissions().mode() & 0o777;
            assert_eq!(mode(&out), mode(&plain), "{name}: permissions");
        }
        // The sizes the shapes cannot say travel in the safetensors metadata.
        assert_eq!(st.meta, pt.meta, "{name}: metadata");
        assert_eq!(st.layout(), pt.layout(), "{name}: layout");
        let a = CapModel::from_checkpoint(&pt, EncoderEngine::Gemm).expect("model from .pt");
        let b = CapModel::from_checkpoint(&st, EncoderEngine::Gemm).expect("model from safetensors");
        for case in entry["cases"].as_array().expect("cases") {
            assert_eq!(run_case(&a, case).2, run_case(&b, case).2, "{name}: actions differ after conversion");
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn the_released_layout_is_what_the_configuration_expects() {
    let text = std::fs::read_to_string(fixtures().join("released_layout.json")).expect("layout fixture");
    let layout: Value = serde_json::from_str(&text).expect("layout JSON");
    let ours = ModelConfig::released(ReleasedTask::Pick).layout();
    for (dict, prefix) in [("loss_fn", "loss_fn."), ("model", "model.")] {
        let mut want: Vec<(String, Vec<usize>)> = layout[dict]
            .as_array()
            .expect("list")
            .iter()
            .map(|e| {
                let shape = e[1].as_array().expect("shape").iter().map(|d| d.as_u64().expect("dim") as usize).collect();
                (format!("{prefix}{}", e[0].as_str().expect("name")), shape)
            })
            .collect();
        let mut got: Vec<_> = ours.iter().filter(|(k, _)| k.starts_with(prefix)).cloned().collect();
        want.sort();
        got.sort();
        assert_eq!(got, want, "{dict} layout");
    }
    assert_eq!(ours.iter().filter(|(k, _)| k.starts_with("loss_fn.")).count(), 169);
}

#[test]
fn a_renamed_key_and_a_wrong_shape_are_named_in_the_error() {
    let path = fixtures().join("small_bottleneck.pt");
    let good = Checkpoint::load(&path).expect("load");

    let mut renamed = good.clone();
    let key = "loss_fn._vqbet._gpt_model.transformer.h.1.mlp.c_fc.weight";
    let t = renamed.remove(key).expect("key present");
    renamed.insert("loss_fn._vqbet._gpt_model.transformer.h.1.mlp.fc.weight".into(), t).expect("insert");
    let err = CapModel::from_checkpoint(&renamed, EncoderEngine::Gemm).expect_err("renamed key must fail");
    assert!(matches!(&err, LearnedError::MissingKey { key: k, .. } if k == key), "{err}");
    let msg = err.to_string();
    assert!(msg.contains(key) && msg.contains("h.1.mlp.fc.weight"), "{msg}");

    let mut wrong = good.clone();
    let key = "model.model.layer3.0.bn2.running_var";
    wrong
        .insert(
            key.into(),
            candle_core::Tensor::ones(7, candle_core::DType::F32, &candle_core::Device::Cpu).expect("t"),
        )
        .expect("insert");
    let err = CapModel::from_checkpoint(&wrong, EncoderEngine::Gemm).expect_err("wrong shape must fail");
    assert!(
        matches!(&err, LearnedError::ShapeMismatch { key: k, actual, .. } if k == key && actual == &vec![7]),
        "{err}"
    );

    let mut extra = good.clone();
    extra
        .insert(
            "loss_fn._depth_net.weight".into(),
            candle_core::Tensor::ones(3, candle_core::DType::F32, &candle_core::Device::Cpu).expect("t"),
        )
        .expect("insert");
    let err = CapModel::from_checkpoint(&extra, EncoderEngine::Gemm).expect_err("an extra key must fail");
    assert!(err.to_string().contains("_depth_net.weight"), "{err}");

    let err = Checkpoint::load(&fixtures().join("cases.json")).expect_err("a JSON file is not a checkpoint");
    assert!(matches!(err, LearnedError::Read { .. }), "{err}");
}
