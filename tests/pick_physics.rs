//! The simulator is honest: grasps hold by friction, the gripper cannot pass through the table,
//! closing on nothing lifts nothing, and the policies reach their success levels on fixed seeds.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use capstan_harness::eval::{PolicyKind, run_eval};
use capstan_harness::oracles::{OraclePointer, PickExpert};
use capstan_robots::{CapAction, EndEffector, EndEffectorCommand, Observe};
use capstan_sim::{PickOutcome, PickSceneConfig, SimParams, classify_pick, pick_facts, pick_task};
use capstan_skills::{CancelToken, CapSkillConfig, ContactPolicy, PolicyInput, SkillError, run_cap_skill};
use capstan_vlm::Pointer;
use nalgebra::{Isometry3, Vector3};

#[test]
fn expert_lifts_objects_by_friction() {
    let cfg = common::config(PolicyKind::Expert, 16, (0, 0), 21);
    let (results, _) = run_eval(&cfg, &CancelToken::new(), &|_, _| {}).unwrap();
    // Pinned: all 16 of these seeded episodes succeed (update on purpose, with the reason).
    assert_eq!(results.iter().filter(|r| r.success()).count(), 16, "expert: {results:?}");
    // The post-grasp lift raises the gripper 12 cm; a firmly held object follows most of it.
    let mut lifts: Vec<f64> = results.iter().filter(|r| r.success()).filter_map(|r| r.max_lift_m).collect();
    lifts.sort_by(f64::total_cmp);
    let median = lifts[lifts.len() / 2];
    assert!(median > 0.08, "median lift of successful grasps {median} m");
}

#[test]
fn geometric_policy_with_oracle_contact_picks_most_targets() {
    let cfg = common::config(PolicyKind::Geometric, 16, (0, 4), 5);
    let (results, _) = run_eval(&cfg, &CancelToken::new(), &|_, _| {}).unwrap();
    // Pinned: all 16 of these seeded episodes succeed with the oracle's point.
    assert_eq!(results.iter().filter(|r| r.success()).count(), 16, "geometric: {results:?}");
}

/// Closes at once wherever it is, then the runner lifts.
struct CloseNow;

impl ContactPolicy for CloseNow {
    fn name(&self) -> &str {
        "close-now"
    }
    fn reset(&mut self) {}
    fn act(&mut self, _input: &PolicyInput<'_>) -> capstan_skills::Result<CapAction> {
        Ok(CapAction::from_camera_delta(&Isometry3::identity(), 0.0))
    }
}

/// Runs a Pick with `policy` from the oracle's point on the scene's target.
fn pick_pointed(
    robot: &mut capstan_sim::SimRobot,
    scene: &capstan_sim::PickScene,
    policy: &mut dyn ContactPolicy,
) -> capstan_skills::Result<capstan_skills::SkillReport> {
    let truth = robot.truth_handle();
    let first = robot.observe().unwrap();
    let pixel = OraclePointer::new(truth).point(&first, &scene.target().name).unwrap();
    run_cap_skill(robot, policy, first, pixel, &CapSkillConfig::pick(), &CancelToken::new(), &mut |_| {})
}

#[test]
fn closing_far_from_the_object_lifts_nothing() {
    let (scene, mut robot) = pick_task(3, &PickSceneConfig::default(), SimParams::default()).unwrap();
    let report = pick_pointed(&mut robot, &scene, &mut CloseNow).unwrap();
    assert_eq!(report.closed_at_step, Some(0));
    let facts = pick_facts(robot.world(), scene.target().id);
    assert!(facts.target_max_lift_m < 0.005, "the target rose {} m without being grasped", facts.target_max_lift_m);
    assert_eq!(classify_pick(&facts), PickOutcome::EmptyGrasp);
}

#[test]
fn the_gripper_cannot_be_driven_through_the_table() {
    let (scene, mut robot) =
        pick_task(9, &PickSceneConfig { distractors_max: 0, ..PickSceneConfig::default() }, SimParams::default())
            .unwrap();
    let table_top = scene.table.top_height_m;
    for _ in 0..30 {
        // Push 5 cm straight down in the world per step, far past the table surface.
        let wfc = robot.world().world_from_camera();
        let down = wfc.rotation.inverse() * Vector3::new(0.0, 0.0, -0.05);
        robot
            .command_end_effector(&EndEffectorCommand {
                camera_from_target_camera: Isometry3::translation(down.x, down.y, down.z),
                gripper: 1.0,
            })
            .unwrap();
    }
    let lowest = robot.world().gripper_lowest_point_z();
    assert!(lowest > table_top - 0.01, "gripper reached {lowest} m, table top at {table_top} m");
}

#[test]
fn an_expert_without_the_truth_of_the_frame_refuses_to_run() {
    let (scene, mut robot) = pick_task(1, &PickSceneConfig::default(), SimParams::default()).unwrap();
    let truth = robot.truth_handle();
    let first = robot.observe().unwrap();
    let pixel = OraclePointer::new(truth).point(&first, &scene.target().name).unwrap();
    // The expert's handle reads another world, which has rendered no frame.
    let (_, mut other) = pick_task(2, &PickSceneConfig::default(), SimParams::default()).unwrap();
    let mut expert = PickExpert::new(other.truth_handle());
    let err =
        run_cap_skill(&mut robot, &mut expert, first, pixel, &CapSkillConfig::pick(), &CancelToken::new(), &mut |_| {});
    assert!(matches!(&err, Err(SkillError::Policy { reason, .. }) if reason.contains("no frame")), "{err:?}");
}

#[test]
fn a_contact_point_off_the_image_is_a_clear_error() {
    let (_, mut robot) = pick_task(1, &PickSceneConfig::default(), SimParams::default()).unwrap();
    let first = robot.observe().unwrap();
    let err = run_cap_skill(
        &mut robot,
        &mut CloseNow,
        first,
        capstan_robots::Pixel::new(500.0, 10.0),
        &CapSkillConfig::pick(),
        &CancelToken::new(),
        &mut |_| {},
    )
    .unwrap_err();
    assert_eq!(err.kind(), "bad_contact");
    assert!(err.to_string().contains("outside"), "{err}");
}

/// Moves the hand by `world_delta` (a translation in the world and a turn about world up at the
/// camera), gripper closed.
fn move_closed(robot: &mut capstan_sim::SimRobot, translation: Vector3<f64>, turn_rad: f64) {
    let wfc = robot.world().world_from_camera();
    let turn = nalgebra::UnitQuaternion::from_axis_angle(&Vector3::z_axis(), turn_rad);
    let goal = Isometry3::from_parts((wfc.translation.vector + translation).into(), turn * wfc.rotation);
    robot
        .command_end_effector(&EndEffectorCommand { camera_from_target_camera: wfc.inverse() * goal, gripper: 0.0 })
        .unwrap();
}

/// Sideways at 0.11 m/s, reversing every 10 steps, then turning 0.1 rad per step back and forth,
/// gripper closed: what a carried object must survive.
fn shake_and_turn(robot: &mut capstan_sim::SimRobot) {
    for k in 0..20 {
        move_closed(robot, Vector3::new(if (k / 10) % 2 == 0 { 0.03 } else { -0.03 }, 0.0, 0.0), 0.0);
    }
    for k in 0..20 {
        move_closed(robot, Vector3::zeros(), if (k / 10) % 2 == 0 { 0.1 } else { -0.1 });
    }
}

#[test]
fn grasped_objects_stay_in_the_hand_while_it_moves_and_turns() {
    // A carried object must survive a drive and a turn: sideways at 0.11 m/s, reversing every
    // 10 steps, then turning 0.1 rad per step back and forth. Before the fingers were linked and
    // the contacts stiffened, half of these fell out.
    let (mut grasped, mut kept) = (0, 0);
    let mut drifts_m = Vec::new();
    for seed in 0..8u64 {
        let config = PickSceneConfig { distractors_max: 0, ..PickSceneConfig::default() };
        let (scene, mut robot) = pick_task(seed, &config, SimParams::default()).unwrap();
        let id = scene.target().id;
        let mut expert = PickExpert::new(robot.truth_handle());
        let _ = pick_pointed(&mut robot, &scene, &mut expert);
        let in_hand = |robot: &capstan_sim::SimRobot| {
            let w = robot.world();
            let o = w.object_states().into_iter().find(|o| o.id == id).unwrap();
            (
                o.in_finger_contact && o.lift_m > 0.03,
                (w.world_from_camera().inverse() * o.world_from_object).translation.vector,
            )
        };
        let (held, before) = in_hand(&robot);
        if !held {
            continue;
        }
        grasped += 1;
        shake_and_turn(&mut robot);
        let (held, after) = in_hand(&robot);
        if held {
            kept += 1;
            drifts_m.push((after - before).norm());
        }
    }
    assert!(grasped >= 7, "the expert grasped only {grasped} of 8");
    assert!(kept + 1 >= grasped, "{kept} of {grasped} grasped objects stayed in the hand");
    drifts_m.sort_by(f64::total_cmp);
    let median = drifts_m[drifts_m.len() / 2];
    assert!(median < 0.01, "held objects slid {median} m in the hand (median)");
}

#[test]
fn bottles_picked_below_the_shoulder_stay_in_the_hand_while_it_moves_and_turns() {
    // The geometric policy from the oracle's point, on the first six seeds whose target is a
    // bottle, then the same drive and turn as above: the body's grasp below the shoulder, the
    // neck beside the palm, holds. (The shoulder's grasp it replaces held here too, tilting less,
    // but lost a third of clear_counter's bottles on the drive to the bin; the body's lost 2 of 63
    // on seeds 1000-1099.) Measured on these seeds: tilts of 0.16 to 0.37 rad.
    let config = PickSceneConfig { distractors_max: 0, ..PickSceneConfig::default() };
    let mut tried = 0;
    let mut failures = Vec::new();
    for seed in 0..200u64 {
        if tried == 6 {
            break;
        }
        let (scene, mut robot) = pick_task(seed, &config, SimParams::default()).unwrap();
        if scene.target().model.family != capstan_sim::objects::ObjectFamily::Bottle {
            continue;
        }
        tried += 1;
        let id = scene.target().id;
        let mut policy = capstan_skills::GeometricPickPolicy::new();
        let picked = pick_pointed(&mut robot, &scene, &mut policy);
        let bottle =
            |robot: &capstan_sim::SimRobot| robot.world().object_states().into_iter().find(|o| o.id == id).unwrap();
        if !(picked.is_ok() && bottle(&robot).in_finger_contact && bottle(&robot).lift_m > 0.03) {
            failures.push(format!("seed {seed}: not picked ({:?})", picked.err()));
            continue;
        }
        shake_and_turn(&mut robot);
        let o = bottle(&robot);
        let tilt_rad = (o.world_from_object.rotation * Vector3::z()).angle(&Vector3::z());
        if !(o.in_finger_contact && o.lift_m > 0.03 && tilt_rad < 0.5) {
            failures.push(format!(
                "seed {seed}: after the carry, in the fingers {}, {:.3} m up, tilted {tilt_rad:.2} rad",
                o.in_finger_contact, o.lift_m
            ));
        }
    }
    assert_eq!(tried, 6, "fewer than six bottle seeds below 200");
    assert!(failures.is_empty(), "{failures:?}");
}
