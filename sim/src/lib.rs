//! capstan's built-in simulator: rapier physics, procedural scenes, a software RGB-D and
//! segmentation renderer, ground truth and EgoGym task semantics.
//!
//! Everything physical goes through rapier: the floating CAP gripper is a dynamic body driven by a
//! force-limited servo, its fingers are prismatic joints with force-limited motors, linked so that
//! they move symmetrically as a parallel gripper's do, and objects are held by friction alone.
//! Nothing is welded and gravity stays on for every object.
//!
//! rapier 0.36 uses glam f32 types; conversions to our nalgebra f64 types live in [`util`].

pub mod arm;
pub mod articulated;
mod error;
pub mod furniture;
pub mod mesh;
pub mod mission;
pub mod objects;
pub mod pick;
pub mod reference_views;
pub mod render;
mod robot;
pub mod scene;
pub mod stretch;
pub mod truth;
pub mod util;
pub mod world;

pub use error::{Error, Result};
pub use pick::{PickFacts, PickOutcome, classify_pick, pick_facts, pick_reward};
pub use robot::SimRobot;
pub use scene::{PickScene, PickSceneConfig, generate_pick_scene};
pub use truth::{FrameTruth, SceneTruth, TruthHandle, TruthSource};
pub use world::{ObjectState, PartState, SimParams, SimTiming, SimWorld, WorldSpec};

/// A ready Pick task: the scene of a seed and a robot in it.
pub fn pick_task(seed: u64, config: &PickSceneConfig, params: SimParams) -> Result<(PickScene, SimRobot)> {
    let scene = generate_pick_scene(seed, config)?;
    let world = SimWorld::new(&scene.world_spec(), params);
    let target = scene.target().id;
    Ok((scene, SimRobot::new(world, Some(target))))
}

/// A ready Open or Close task: the scene of a seed and a robot in it. The robot's privileged
/// target is the target part's front.
pub fn articulated_task(
    seed: u64,
    config: &articulated::ArticulatedSceneConfig,
    params: SimParams,
) -> Result<(articulated::ArticulatedScene, SimRobot)> {
    let scene = articulated::generate_articulated_scene(seed, config)?;
    let world = SimWorld::new(&scene.world_spec(), params);
    let target = scene.target().id;
    Ok((scene, SimRobot::new(world, Some(target))))
}
