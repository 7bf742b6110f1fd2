//! Shared helpers for the workspace tests.
#![allow(dead_code)]

use capstan_harness::eval::{EvalConfig, PolicyKind};
use capstan_skills::CapTask;

/// A Pick evaluation config for tests.
pub fn config(policy: PolicyKind, episodes: usize, distractors: (usize, usize), seed: u64) -> EvalConfig {
    EvalConfig {
        episodes,
        seed,
        distractors_min: distractors.0,
        distractors_max: distractors.1,
        policy,
        ..EvalConfig::new(CapTask::Pick)
    }
}
