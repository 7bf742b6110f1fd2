//! The simulator's ground truth as a verifier, and the one place that says what each skill's
//! check means in the simulator.

use capstan_robots::map::{MapPlace, PlaceKind};
use capstan_sim::articulated::{CLOSE_SUCCESS_FRACTION, OPEN_SUCCESS_FRACTION};
use capstan_sim::pick::PICK_SUCCESS_LIFT_M;
use capstan_sim::truth::{SceneTruth, TruthHandle};
use capstan_verifier::{Check, Evidence, Judgement, Result, Verdict, Verifier, VerifierError};

/// Whether an object is held now: in the fingers and lifted above EgoGym's Pick threshold. The
/// one Pick predicate: the ground-truth verifier, the stage checks and the scorer all use it
/// (EgoGym's episode outcome uses the same threshold on the largest lift).
pub fn object_held(scene: &SceneTruth, object: &str) -> bool {
    scene.object(object).is_some_and(|o| o.in_finger_contact && o.lift_m > PICK_SUCCESS_LIFT_M)
}

/// Whether `check` holds in the scene now: Pick, the object held ([`object_held`]);
/// Open, the part at least half open; Close, within 5% of closed; Drop, the object in the
/// container or on the surface `places` names. `None` for a check of another skill.
pub fn check_holds(check: &Check, scene: &SceneTruth, places: &[MapPlace]) -> Option<bool> {
    Some(match check.skill.as_str() {
        "pick" => object_held(scene, &check.target),
        "open" => scene.open_fraction(&check.target).is_some_and(|f| f >= OPEN_SUCCESS_FRACTION),
        "close" => scene.open_fraction(&check.target).is_some_and(|f| f <= CLOSE_SUCCESS_FRACTION),
        "drop" => {
            let place = places.iter().find(|p| p.name == check.target);
            check.object.as_deref().is_some_and(|o| object_at(scene, o, place))
        }
        _ => return None,
    })
}

/// Whether `object` is at `place` now: in the bin (a container), or resting on that surface
/// (the table, the counter); never in a cabinet or at an unknown place.
pub fn object_at(scene: &SceneTruth, object: &str, place: Option<&MapPlace>) -> bool {
    scene.object(object).is_some_and(|o| match place.map(|p| (p.kind, p.name.as_str())) {
        Some((PlaceKind::Container, _)) => o.in_bin,
        Some((PlaceKind::Surface, name)) => o.on_surface(name),
        _ => false,
    })
}

/// The simulator's answer to every check.
#[derive(Debug, Clone)]
pub struct GroundTruthVerifier {
    truth: TruthHandle,
    places: Vec<MapPlace>,
}

impl GroundTruthVerifier {
    /// The verifier of the simulator `truth` reads; `places` are the scene's (for Drop).
    pub fn new(truth: TruthHandle, places: Vec<MapPlace>) -> Self {
        Self { truth, places }
    }
}

impl Verifier for GroundTruthVerifier {
    fn name(&self) -> &str {
        "ground-truth"
    }

    fn verify(&mut self, check: &Check, _evidence: &Evidence<'_>) -> Result<Judgement> {
        let oracle = |why: String| VerifierError::Oracle { verifier: "ground-truth".into(), why };
        let scene = self.truth.scene().map_err(|e| oracle(e.to_string()))?;
        let truth = check_holds(check, &scene, &self.places)
            .ok_or_else(|| oracle(format!("the simulator has no check for {:?}", check.skill)))?;
        Ok(Judgement {
            verdict: if truth { Verdict::Pass } else { Verdict::Fail },
            confidence: 1.0,
            rationale: format!(
                "simulator state says the {} {} {}",
                check.skill,
                check.target,
                if truth { "succeeded" } else { "failed" }
            ),
            raw: None,
        })
    }
}

#[cfg(test)]
mod tests {
    use capstan_sim::truth::{FixedTruth, ObjectTruth, PartTruth};
    use nalgebra::Isometry3;

    use super::*;
    use crate::oracles::pointer::fixture;

    fn truth(lift_m: f64, open_fraction: f64, in_bin: bool) -> TruthHandle {
        let (_, frame) = fixture::scene(4, 4, &[], |_, _, _| false);
        let scene = SceneTruth {
            objects: vec![ObjectTruth {
                name: "red mug".into(),
                id: 10,
                world_from_object: Isometry3::identity(),
                lift_m,
                in_finger_contact: true,
                in_bin,
                on_table: false,
                on_counter: false,
            }],
            parts: vec![PartTruth { name: "top drawer".into(), open_fraction }],
            world_from_base: None,
        };
        TruthHandle::new(FixedTruth { frame: frame.latest_frame().unwrap(), scene })
    }

    fn bin() -> MapPlace {
        MapPlace {
            name: "bin".into(),
            kind: PlaceKind::Container,
            front_m: [0.0, 0.0],
            facing_xy: [0.0, -1.0],
            standoff_m: 0.45,
            look_at_m: [0.0, 0.1, 0.3],
            top_height_m: 0.3,
            footprint_m: vec![[-0.1, 0.0], [0.1, 0.0], [0.1, 0.2]],
        }
    }

    #[test]
    fn each_check_reads_its_own_truth() {
        let (observation, _) = fixture::scene(4, 4, &[], |_, _, _| false);
        let evidence = Evidence { before: None, during: None, after: &observation, steps: &[] };
        let mut held = GroundTruthVerifier::new(truth(0.05, 0.6, true), vec![bin()]);
        let verdict = |v: &mut GroundTruthVerifier, c: Check| v.verify(&c, &evidence).unwrap().verdict;
        assert_eq!(verdict(&mut held, Check::new("pick", "red mug")), Verdict::Pass);
        assert_eq!(verdict(&mut held, Check::new("pick", "blue can")), Verdict::Fail);
        assert_eq!(verdict(&mut held, Check::new("open", "top drawer")), Verdict::Pass);
        assert_eq!(verdict(&mut held, Check::new("close", "top drawer")), Verdict::Fail);
        assert_eq!(verdict(&mut held, Check::drop("red mug", "bin", true)), Verdict::Pass);
        assert_eq!(verdict(&mut held, Check::drop("red mug", "table", false)), Verdict::Fail);
        let mut low = GroundTruthVerifier::new(truth(0.02, 0.03, false), vec![bin()]);
        assert_eq!(verdict(&mut low, Check::new("pick", "red mug")), Verdict::Fail);
        assert_eq!(verdict(&mut low, Check::new("close", "top drawer")), Verdict::Pass);
        assert!(matches!(low.verify(&Check::new("move_base", "table"), &evidence), Err(VerifierError::Oracle { .. })));
    }
}
