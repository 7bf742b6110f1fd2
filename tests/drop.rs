//! The scripted Drop: an object picked by the Pick skill is carried over the bin and released
//! into it, by physics.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use capstan_harness::oracles::{OraclePointer, PickExpert};
use capstan_robots::map::BaseFootprint;
use capstan_robots::{EndEffector, EndEffectorCommand, Observe};
use capstan_robots::{Home, StartPose, look_at};
use capstan_sim::mission::{SceneFile, generate_mission_scene};
use capstan_sim::{PickSceneConfig, SimParams, pick_task};
use capstan_skills::move_base::{MoveBaseConfig, MoveBaseOutcome, run_move_base};
use capstan_skills::{
    CancelToken, CapSkillConfig, DropConfig, container_opening, release_point, run_cap_skill, run_drop,
};
use capstan_vlm::Pointer;
use nalgebra::{Point3, Vector3};

/// Picks the target with the expert, then drops it over the bin's centre (or where it is).
/// Returns whether the pick held, and whether the object ended in the bin.
fn pick_then_drop(seed: u64, into_bin: bool) -> (bool, bool) {
    let config =
        PickSceneConfig { distractors_min: 0, distractors_max: 0, with_bin: true, ..PickSceneConfig::default() };
    let (scene, mut robot) = pick_task(seed, &config, SimParams::default()).unwrap();
    let target = scene.target();
    let truth = robot.truth_handle();
    let first = robot.observe().unwrap();
    let pixel = OraclePointer::new(truth.clone()).point(&first, &target.name).unwrap();
    let cancel = CancelToken::new();
    let mut expert = PickExpert::new(truth);
    run_cap_skill(&mut robot, &mut expert, first, pixel, &CapSkillConfig::pick(), &cancel, &mut |_| {}).unwrap();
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

#[test]
fn the_opening_of_a_pointed_bin_is_found_from_depth() {
    // The oracle points at the centre of what it sees of the bin, usually the inside of its far
    // wall; the opening's centre must come out of depth alone. The Stretch drives to the bin of
    // the clear-table scene and looks into it.
    let cancel = CancelToken::new();
    for seed in 0..4 {
        let scene = generate_mission_scene(&SceneFile::builtin("clear_table").unwrap(), seed).unwrap();
        let mut robot = scene.build_stretch(SimParams::default()).unwrap();
        let truth = robot.truth_handle();
        let place = scene.place("bin").unwrap().clone();
        // What the executor keeps clear of before depth has shown anything: the map's footprints.
        let obstacles = scene.robot_map().obstacles();
        let config = MoveBaseConfig::default();
        let report = run_move_base(
            &mut robot,
            &place.world_from_station(),
            &BaseFootprint::stretch3(),
            &obstacles,
            &config,
            &cancel,
        )
        .unwrap();
        assert_eq!(report.outcome, MoveBaseOutcome::Reached, "seed {seed}");
        let eye = place.look_at_world() + place.towards_robot() * 0.3 + Vector3::z() * 0.35;
        robot.set_start_pose(&look_at(&eye, &place.look_at_world())).unwrap();
        robot.home().unwrap();
        let obs = robot.observe().unwrap();
        let pixel = OraclePointer::new(truth).point(&obs, "bin").unwrap();
        let bin = scene.bin.as_ref().unwrap();
        let opening = container_opening(&obs, pixel, 0.25, place.top_height_m + 0.06).unwrap();
        let pointed = release_point(&obs, pixel, 0.1).unwrap();
        let centre = nalgebra::Vector2::new(bin.bottom_center_m.x, bin.bottom_center_m.y);
        let off = (opening.xy().coords - centre).norm();
        assert!(off < 0.05, "seed {seed}: opening {opening} is {off:.3} m from the centre (pointed {pointed})");
        assert!((opening.z - bin.height_m).abs() < 0.02, "seed {seed}: rim at {} not {}", opening.z, bin.height_m);
        // The pointed point itself is not the opening: that is why it is needed.
        let pointed_off = (pointed.xy().coords - centre).norm();
        assert!(pointed_off > off, "seed {seed}: {pointed_off:.3} vs {off:.3}");
    }
}
