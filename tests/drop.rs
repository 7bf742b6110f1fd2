//! The scripted Drop: an object picked by the Pick skill is carried over the bin and released
//! into it, by physics.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use capstan_robots::{EndEffector, EndEffectorCommand, Observe};
use capstan_sim::{PickSceneConfig, SimParams, pick_task};
use capstan_skills::{CancelToken, CapSkillConfig, DropConfig, PickExpert, run_cap_skill, run_drop};
use capstan_vlm::{OraclePointer, Pointer};
use nalgebra::Point3;

/// Picks the target with the expert, then drops it over the bin's centre (or where it is).
/// Returns whether the pick held, and whether the object ended in the bin.
fn pick_then_drop(seed: u64, into_bin: bool) -> (bool, bool) {
    let config =
        PickSceneConfig { distractors_min: 0, distractors_max: 0, with_bin: true, ..PickSceneConfig::default() };
    let (scene, mut robot) = pick_task(seed, &config, SimParams::default()).unwrap();
    let target = scene.target();
    let first = robot.observe().unwrap();
    let pixel = OraclePointer::new().point(&first, &target.name).unwrap();
    let cancel = CancelToken::new();
    run_cap_skill(&mut robot, &mut PickExpert::new(), first, pixel, &CapSkillConfig::pick(), &cancel, &mut |_| {})
        .unwrap();
    let held = robot.world().object_states().iter().any(|s| s.id == target.id && s.lift_m > 0.03);
    let bin = scene.bin.as_ref().unwrap();
    // The place is given here from the scene; finding the opening from a pointed pixel is the
    // pointer's job (issue 4).
    let place = into_bin.then(|| Point3::new(bin.bottom_center_m.x, bin.bottom_center_m.y, bin.height_m));
    run_drop(&mut robot, place, &DropConfig::default(), &cancel).unwrap();
    // Let it fall and settle.
    for _ in 0..6 {
        robot.command_end_effector(&EndEffectorCommand::hold(1.0)).unwrap();
    }
    (held, robot.world().object_in_bin(target.id))
}

#[test]
fn a_picked_object_dropped_over_the_bin_lands_in_it() {
    let runs: Vec<(bool, bool)> = (0..12).map(|s| pick_then_drop(s, true)).collect();
    let held = runs.iter().filter(|r| r.0).count();
    let landed = runs.iter().filter(|r| r.0 && r.1).count();
    assert!(held >= 10, "{runs:?}");
    // One miss in twelve is tolerated: a round object can bounce off the rim.
    assert!(landed + 1 >= held, "held objects must land in the bin: {runs:?}");
}

#[test]
fn an_object_released_elsewhere_is_not_in_the_bin() {
    let (held, in_bin) = pick_then_drop(1, false);
    assert!(held && !in_bin);
}
