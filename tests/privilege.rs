//! The robot knows only what a real one would: a verifier's word decides a drop, not the
//! simulator's; the map and odometry errors are seeded and can be switched off.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use capstan_agent::executor::{Components, Executor, ExecutorConfig, ReasonCode};
use capstan_harness::components::PolicyKind;
use capstan_harness::mission::TrialWorld;
use capstan_harness::mission_world::{MissionRobot, MissionSpec};
use capstan_harness::oracles::{GroundTruthVerifier, OraclePointer, object_at};
use capstan_sim::mission::{MapError, SceneFile};
use capstan_sim::stretch::Odometry;
use capstan_skills::CancelToken;
use capstan_verifier::{Check, Evidence, Judgement, Verdict, Verifier};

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

#[test]
fn a_drop_that_landed_is_reported_failed_when_the_verifier_says_no() {
    let spec = MissionSpec {
        scene: SceneFile::builtin("kitchen").unwrap(),
        seed: 0,
        map_error: MapError::NONE,
        odometry: Odometry::Exact,
    };
    let TrialWorld { world, truth, map } = TrialWorld::start(&spec, &MissionRobot::Sim).unwrap();
    let places = map.places.clone();
    let table = map.place("table").cloned();
    let policy_truth = truth.clone();
    let components = Components {
        pointer: Box::new(OraclePointer::new(truth.clone())),
        verifier: Box::new(NoToDrops(GroundTruthVerifier::new(truth.clone(), places))),
        policies: Box::new(move |task| PolicyKind::Geometric.build(task, &policy_truth)),
    };
    let mut ex = Executor::new(world, map, components, ExecutorConfig::default(), 0, CancelToken::new());
    let bag = "yellow bag of coffee beans";
    for (tool, args) in
        [("open", serde_json::json!({"target": "cabinet door"})), ("pick", serde_json::json!({"target": bag}))]
    {
        let r = ex.execute_raw(tool, &args);
        assert!(r.success, "{r:?}");
    }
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
