//! Shared helpers for the workspace tests.

#![allow(dead_code)]

use capstan_agent::eval::{PickEvalConfig, PolicyKind};
use capstan_sim::{PickSceneConfig, SimParams};

/// An evaluation config for tests.
pub fn config(policy: PolicyKind, episodes: usize, distractors: (usize, usize), seed: u64) -> PickEvalConfig {
    PickEvalConfig {
        episodes,
        seed,
        scene: PickSceneConfig {
            distractors_min: distractors.0,
            distractors_max: distractors.1,
            ..PickSceneConfig::default()
        },
        policy,
        jobs: 1,
        horizon_steps: 80,
        sim: SimParams::default(),
    }
}
