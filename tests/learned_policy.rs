//! A learned CAP drives the simulated robot through the same runner as every policy: its CAP-frame
//! action moves the camera by exactly that in the simulator, and a non-finite output is refused
//! before anything is sent.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::sync::Arc;

use candle_core::{Device, Tensor};
use capstan_harness::oracles::OraclePointer;
use capstan_learned::{CapModel, CapPolicy, Checkpoint, EncoderEngine};
use capstan_robots::Observe;
use capstan_sim::{PickSceneConfig, SimParams, pick_task};
use capstan_skills::{CancelToken, CapSkillConfig, ContactPolicy, SkillError, run_cap_skill};
use capstan_vlm::Pointer;

/// The small fixture checkpoint changed so that it outputs `action` whatever it sees: the VQ-VAE
/// decoder's last layer is its bias alone, and the offsets are zero.
fn constant_action_model(action: [f32; 7]) -> CapModel {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("learned/tests/fixtures/small_bottleneck.pt");
    let mut ckpt = Checkpoint::load(&path).unwrap();
    let zeros = |name: &str, ckpt: &Checkpoint| {
        Tensor::zeros(ckpt.get(name).unwrap().dims(), candle_core::DType::F32, &Device::Cpu).unwrap()
    };
    for vqvae in ["loss_fn._rvq", "loss_fn._vqbet._vqvae_model"] {
        let w = format!("{vqvae}.decoder.fc.weight");
        let z = zeros(&w, &ckpt);
        ckpt.insert(w, z).unwrap();
        ckpt.insert(format!("{vqvae}.decoder.fc.bias"), Tensor::new(&action, &Device::Cpu).unwrap()).unwrap();
    }
    for p in ["weight", "bias"] {
        let name = format!("loss_fn._vqbet._map_to_cbet_preds_offset.6.{p}");
        let z = zeros(&name, &ckpt);
        ckpt.insert(name, z).unwrap();
    }
    CapModel::from_checkpoint(&ckpt, EncoderEngine::Gemm).unwrap()
}

/// One policy step of Pick from the oracle's point on seed `seed`'s target; returns the camera's
/// motion in its own optical frame and the runner's result.
fn one_step(policy: &mut dyn ContactPolicy, seed: u64) -> (nalgebra::Isometry3<f64>, capstan_skills::Result<()>) {
    let config = PickSceneConfig { distractors_max: 0, ..PickSceneConfig::default() };
    let (scene, mut robot) = pick_task(seed, &config, SimParams::default()).unwrap();
    // The truth handle follows the frames observed after it is taken.
    let truth = robot.truth_handle();
    let first = robot.observe().unwrap();
    let before = first.world_from_camera;
    let pixel = OraclePointer::new(truth).point(&first, &scene.target().name).unwrap();
    let skill = CapSkillConfig { horizon_steps: 1, ..CapSkillConfig::pick() };
    let ran = run_cap_skill(&mut robot, policy, first, pixel, &skill, &CancelToken::new(), &mut |_| {}).map(drop);
    let after = robot.observe().unwrap().world_from_camera;
    (before.inverse() * after, ran)
}

#[test]
fn a_constant_cap_action_moves_the_camera_by_exactly_that() {
    // CAP's frame is x left, y forward, z down: 1 cm forward, gripper open.
    let model = Arc::new(constant_action_model([0.0, 0.01, 0.0, 0.0, 0.0, 0.0, 1.0]));
    let mut policy = CapPolicy::new(model.clone(), "constant");
    for seed in [1, 2] {
        let (moved, ran) = one_step(&mut policy, seed);
        ran.unwrap();
        // In the optical frame (x right, y down, z forward) that is +1 cm along z.
        let t = moved.translation.vector;
        eprintln!("seed {seed}: camera moved ({:.5}, {:.5}, {:.5}) m in its optical frame", t.x, t.y, t.z);
        assert!((t.z - 0.01).abs() < 5e-4 && t.x.abs() < 5e-4 && t.y.abs() < 5e-4, "seed {seed}: moved {t:?}");
        assert!(moved.rotation.angle() < 1e-3, "seed {seed}: turned {} rad", moved.rotation.angle());
    }
    // Left 1 cm in CAP's frame is -x in the optical frame.
    let mut left = CapPolicy::new(Arc::new(constant_action_model([0.01, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])), "left");
    let (moved, ran) = one_step(&mut left, 1);
    ran.unwrap();
    let t = moved.translation.vector;
    assert!((t.x + 0.01).abs() < 5e-4 && t.y.abs() < 5e-4 && t.z.abs() < 5e-4, "moved {t:?}");
}

#[test]
fn a_non_finite_action_is_a_typed_error_and_nothing_moves() {
    let model = Arc::new(constant_action_model([0.0, f32::NAN, 0.0, 0.0, 0.0, 0.0, 1.0]));
    let mut policy = CapPolicy::new(model, "nan");
    let (moved, ran) = one_step(&mut policy, 3);
    let err = ran.expect_err("a NaN action must not run");
    assert!(matches!(err, SkillError::Policy { .. }), "{err}");
    assert!(err.to_string().contains("non-finite"), "{err}");
    assert!(moved.translation.vector.norm() < 1e-9, "the robot moved {:?}", moved.translation.vector);
}
