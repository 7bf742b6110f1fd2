//! The robot knows only what a real one would: a verifier's word decides a drop, not the
//! simulator's; its own fingers tell it that what it held slipped out; the map and odometry
//! errors are seeded and can be switched off.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use capstan_agent::executor::{Components, Executor, ExecutorConfig, ReasonCode};
use capstan_agent::mission_world::{MissionWorld, Proprioception};
use capstan_harness::components::PolicyKind;
use capstan_harness::mission::TrialWorld;
use capstan_harness::mission_world::{MissionRobot, MissionSpec};
use capstan_harness::oracles::{GroundTruthVerifier, OraclePointer, object_at};
use capstan_robots::map::Map;
use capstan_robots::{
    EndEffector, EndEffectorCommand, Gripper, Home, MobileBase, MobileManipulator, Observation, Observe, StartPose,
    Stop,
};
use capstan_sim::mission::{MapError, SceneFile};
use capstan_sim::stretch::Odometry;
use capstan_sim::truth::TruthHandle;
use capstan_skills::CancelToken;
use capstan_verifier::{Check, Evidence, Judgement, Verdict, Verifier};
use nalgebra::Isometry3;

/// Says no to every drop, and the simulator's truth to everything else.
struct NoToDrops(GroundTruthVerifier);

impl Verifier for NoToDrops {
    fn name(&self) -> &str {
        "no-to-drops"
    }

    fn verify(&mut self, check: &Check, evidence: &Evidence<'_>) -> capstan_verifier::Result<Judgement> {
        if check.skill == "drop" {
            return Ok(Judgement { verdict: Verdict::Fail, confidence: 1.0, rationale: "no".into(), raw: None });
        }
        self.0.verify(check, evidence)
    }
}

/// The kitchen of seed 0 with an exact map and odometry.
fn kitchen_seed_0() -> TrialWorld {
    let spec = MissionSpec {
        scene: SceneFile::builtin("kitchen").unwrap(),
        seed: 0,
        map_error: MapError::NONE,
        odometry: Odometry::Exact,
    };
    TrialWorld::start(&spec, &MissionRobot::Sim).unwrap()
}

/// An executor on `world` with the oracle pointer, the geometric skills and `verifier`.
fn executor(world: Box<dyn MissionWorld>, truth: &TruthHandle, map: Map, verifier: Box<dyn Verifier>) -> Executor {
    let policy_truth = truth.clone();
    let components = Components {
        pointer: Box::new(OraclePointer::new(truth.clone())),
        verifier,
        policies: Box::new(move |task| PolicyKind::Geometric.build(task, &policy_truth)),
    };
    Executor::new(world, map, components, ExecutorConfig::default(), 0, CancelToken::new())
}

/// Opens the cabinet and picks the bag (seed 0 does both), and returns the bag's name.
fn take_the_bag_out(ex: &mut Executor) -> &'static str {
    let bag = "yellow bag of coffee beans";
    for (tool, args) in
        [("open", serde_json::json!({"target": "cabinet door"})), ("pick", serde_json::json!({"target": bag}))]
    {
        let r = ex.execute_raw(tool, &args);
        assert!(r.success, "{r:?}");
    }
    bag
}

#[test]
fn a_drop_that_landed_is_reported_failed_when_the_verifier_says_no() {
    let TrialWorld { world, truth, map } = kitchen_seed_0();
    let table = map.place("table").cloned();
    let verifier = Box::new(NoToDrops(GroundTruthVerifier::new(truth.clone(), map.places.clone())));
    let mut ex = executor(world, &truth, map, verifier);
    let bag = take_the_bag_out(&mut ex);
    let r = ex.execute_raw("drop", &serde_json::json!({"place": "table"}));
    // The bag is on the table, by the simulator's account; the robot has only its verifier's.
    assert!(object_at(&truth.scene().unwrap(), bag, table.as_ref()), "seed 0's bag lands on the table");
    assert!(!r.success, "{r:?}");
    assert_eq!(r.reason, Some(ReasonCode::NotAchieved));
    assert_eq!(r.judgements.len(), 1);
    assert!(r.message.contains("not on the table"), "{}", r.message);
    // Nothing the planner is told comes from the simulator.
    let told = serde_json::to_string(&r).unwrap();
    assert!(!told.contains("ground_truth") && !told.contains("simulator"), "{told}");
}

/// The robot of a mission world whose gripper, once `empty` is set, senses fingers closed on
/// nothing: the held object slipped out, as far as the robot can tell.
struct SlippingHand {
    inner: Box<dyn MissionWorld>,
    empty: Arc<AtomicBool>,
    start: Isometry3<f64>,
}

impl SlippingHand {
    fn aperture(&self, sensed: f64) -> f64 {
        if self.empty.load(Ordering::SeqCst) { 0.0 } else { sensed }
    }
}

impl Observe for SlippingHand {
    fn observe(&mut self) -> capstan_robots::Result<Observation> {
        let mut o = self.inner.robot().observe()?;
        o.gripper_aperture = self.aperture(o.gripper_aperture);
        Ok(o)
    }
}
impl EndEffector for SlippingHand {
    fn command_end_effector(&mut self, command: &EndEffectorCommand) -> capstan_robots::Result<()> {
        self.inner.robot().command_end_effector(command)
    }
}
impl Gripper for SlippingHand {
    fn gripper_aperture(&mut self) -> capstan_robots::Result<f64> {
        let sensed = self.inner.robot().gripper_aperture()?;
        Ok(self.aperture(sensed))
    }
    fn command_gripper(&mut self, gripper: f64) -> capstan_robots::Result<()> {
        self.inner.robot().command_gripper(gripper)
    }
}
impl Home for SlippingHand {
    fn home(&mut self) -> capstan_robots::Result<()> {
        self.inner.robot().home()
    }
}
impl Stop for SlippingHand {
    fn stop(&mut self) -> capstan_robots::Result<()> {
        self.inner.robot().stop()
    }
}
impl StartPose for SlippingHand {
    fn set_start_pose(&mut self, world_from_camera: &Isometry3<f64>) -> capstan_robots::Result<()> {
        self.inner.robot().set_start_pose(world_from_camera)?;
        self.start = self.inner.robot().start_pose();
        Ok(())
    }
    fn start_pose(&self) -> Isometry3<f64> {
        self.start
    }
}
impl MobileBase for SlippingHand {
    fn world_from_base(&mut self) -> capstan_robots::Result<Isometry3<f64>> {
        self.inner.robot().world_from_base()
    }
    fn step_base(&mut self, forward_m: f64, turn_rad: f64) -> capstan_robots::Result<()> {
        self.inner.robot().step_base(forward_m, turn_rad)
    }
}
impl MissionWorld for SlippingHand {
    fn robot(&mut self) -> &mut dyn MobileManipulator {
        self
    }
    fn proprioception(&mut self) -> Proprioception {
        self.inner.proprioception()
    }
    fn reaches(&mut self, world_from_camera: &Isometry3<f64>) -> bool {
        self.inner.reaches(world_from_camera)
    }
}

#[test]
fn a_hand_that_closed_on_nothing_is_empty_and_says_what_slipped() {
    let TrialWorld { mut world, truth, map } = kitchen_seed_0();
    let empty = Arc::new(AtomicBool::new(false));
    let start = world.robot().start_pose();
    let hand = SlippingHand { inner: world, empty: empty.clone(), start };
    let verifier = Box::new(GroundTruthVerifier::new(truth.clone(), map.places.clone()));
    let mut ex = executor(Box::new(hand), &truth, map, verifier);
    let bag = take_the_bag_out(&mut ex);
    // The fingers now sense nothing between them: the drop says so instead of carrying air
    // to the table, and the hand counts as empty for the calls after it.
    empty.store(true, Ordering::SeqCst);
    let r = ex.execute_raw("drop", &serde_json::json!({"place": "table"}));
    assert!(!r.success, "{r:?}");
    assert_eq!(r.reason, Some(ReasonCode::WrongHandState));
    assert!(r.message.contains("slipped out") && r.message.contains(bag), "{}", r.message);
    let again = ex.execute_raw("drop", &serde_json::json!({"place": "table"}));
    assert!(again.message.contains("nothing is held"), "{}", again.message);
}

#[test]
fn the_map_error_and_the_odometry_drift_are_seeded_and_can_be_switched_off() {
    let kitchen = SceneFile::builtin("kitchen").unwrap();
    let scene = capstan_sim::mission::generate_mission_scene(&kitchen, 7).unwrap();
    let exact = scene.robot_map_with(&MapError::NONE);
    assert_eq!(exact, scene.robot_map());
    let a = scene.robot_map_with(&MapError::DEFAULT);
    let b = scene.robot_map_with(&MapError::DEFAULT);
    assert_eq!(a, b, "the same seed draws the same map");
    for (true_place, mapped) in exact.places.iter().zip(&a.places) {
        let off = ((mapped.front_m[0] - true_place.front_m[0]).powi(2)
            + (mapped.front_m[1] - true_place.front_m[1]).powi(2))
        .sqrt();
        assert!(off > 0.0 && off < 0.15, "{}: {off} m off", true_place.name);
        assert_eq!((&mapped.name, mapped.kind), (&true_place.name, true_place.kind));
    }
    assert_eq!(a.inventory, exact.inventory, "the inventory is right");

    // Driving 2 m: exact odometry knows where it is, drifting odometry does not quite.
    use capstan_robots::MobileBase;
    let drive = |odometry: Odometry| {
        let mut robot = scene.build_stretch_with(capstan_sim::SimParams::default(), odometry).unwrap();
        let truth = robot.truth_handle();
        for _ in 0..20 {
            robot.step_base(0.1, 0.02).unwrap();
        }
        let believed = robot.world_from_base().unwrap();
        let real = truth.scene().unwrap().world_from_base.unwrap();
        (believed.translation.vector - real.translation.vector).norm()
    };
    assert!(drive(Odometry::Exact) < 1e-12);
    let drifted = drive(Odometry::DEFAULT_DRIFT);
    assert!(drifted > 1e-4 && drifted < 0.2, "{drifted} m after 2 m");
}
