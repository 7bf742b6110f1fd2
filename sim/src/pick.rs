//! EgoGym Pick semantics: reward, success and the paper's failure-mode classifier.

use serde::{Deserialize, Serialize};

use crate::world::SimWorld;

/// Lift above which a Pick succeeds, m (EgoGym: max reward > 0.03).
pub const PICK_SUCCESS_LIFT_M: f64 = 0.03;
/// Lift that counts as "lifted a little", m.
pub const PICK_MIN_LIFT_M: f64 = 0.005;
/// Aperture below which the gripper counts as closed at the end of an episode.
pub const CLOSED_APERTURE: f64 = 0.1;

/// The outcome of a Pick episode, in the paper's order (first match wins).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum PickOutcome {
    /// Max lift > 0.03 m.
    Success,
    /// Touched the target and lifted it at least 0.005 m, but not enough.
    DidNotLiftEnough,
    /// Touched the target but did not lift it.
    TouchedNotGrasped,
    /// Touched only distractors.
    PickedWrongObject,
    /// Closed on nothing: ended closed, or the fingers touched each other.
    EmptyGrasp,
    /// No meaningful contact.
    DidNotGrasp,
}

impl PickOutcome {
    /// Every outcome, in classification order.
    pub const ALL: [PickOutcome; 6] = [
        PickOutcome::Success,
        PickOutcome::DidNotLiftEnough,
        PickOutcome::TouchedNotGrasped,
        PickOutcome::PickedWrongObject,
        PickOutcome::EmptyGrasp,
        PickOutcome::DidNotGrasp,
    ];

    /// The label used in tables and JSON.
    pub fn label(self) -> &'static str {
        match self {
            PickOutcome::Success => "success",
            PickOutcome::DidNotLiftEnough => "did_not_lift_enough",
            PickOutcome::TouchedNotGrasped => "touched_not_grasped",
            PickOutcome::PickedWrongObject => "picked_wrong_object",
            PickOutcome::EmptyGrasp => "empty_grasp",
            PickOutcome::DidNotGrasp => "did_not_grasp",
        }
    }
}

/// What the classifier looks at.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PickFacts {
    /// Largest lift of the target, m.
    pub target_max_lift_m: f64,
    /// A finger touched the target.
    pub touched_target: bool,
    /// A finger touched some other object.
    pub touched_other: bool,
    /// The gripper ended closed.
    pub ended_closed: bool,
    /// The fingers touched each other.
    pub fingers_touched: bool,
}

/// The paper's ordered decision tree.
pub fn classify_pick(f: &PickFacts) -> PickOutcome {
    if f.target_max_lift_m > PICK_SUCCESS_LIFT_M {
        PickOutcome::Success
    } else if f.touched_target && f.target_max_lift_m >= PICK_MIN_LIFT_M {
        PickOutcome::DidNotLiftEnough
    } else if f.touched_target {
        PickOutcome::TouchedNotGrasped
    } else if f.touched_other {
        PickOutcome::PickedWrongObject
    } else if f.ended_closed || f.fingers_touched {
        PickOutcome::EmptyGrasp
    } else {
        PickOutcome::DidNotGrasp
    }
}

/// Collects the facts of the target `target_id` from the world.
pub fn pick_facts(world: &SimWorld, target_id: u16) -> PickFacts {
    let states = world.object_states();
    let target = states.iter().find(|s| s.id == target_id);
    PickFacts {
        target_max_lift_m: target.map_or(0.0, |t| t.max_lift_m),
        touched_target: target.is_some_and(|t| t.touched_by_fingers),
        touched_other: states.iter().any(|s| s.id != target_id && s.touched_by_fingers),
        ended_closed: world.gripper_aperture() < CLOSED_APERTURE,
        fingers_touched: world.fingers_touched_each_other(),
    }
}

/// EgoGym's Pick reward: vertical displacement of the target from where it settled, m.
pub fn pick_reward(world: &SimWorld, target_id: u16) -> f64 {
    world.object_states().iter().find(|s| s.id == target_id).map_or(0.0, |s| s.lift_m)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn facts() -> PickFacts {
        PickFacts {
            target_max_lift_m: 0.0,
            touched_target: false,
            touched_other: false,
            ended_closed: false,
            fingers_touched: false,
        }
    }

    #[test]
    fn decision_tree_order() {
        assert_eq!(classify_pick(&PickFacts { target_max_lift_m: 0.031, ..facts() }), PickOutcome::Success);
        // Lift alone (without contact) is success only above the threshold.
        assert_eq!(classify_pick(&PickFacts { target_max_lift_m: 0.01, ..facts() }), PickOutcome::DidNotGrasp);
        assert_eq!(
            classify_pick(&PickFacts { target_max_lift_m: 0.01, touched_target: true, touched_other: true, ..facts() }),
            PickOutcome::DidNotLiftEnough
        );
        assert_eq!(
            classify_pick(&PickFacts { touched_target: true, ended_closed: true, ..facts() }),
            PickOutcome::TouchedNotGrasped
        );
        assert_eq!(
            classify_pick(&PickFacts { touched_other: true, ended_closed: true, ..facts() }),
            PickOutcome::PickedWrongObject
        );
        assert_eq!(classify_pick(&PickFacts { fingers_touched: true, ..facts() }), PickOutcome::EmptyGrasp);
        assert_eq!(classify_pick(&PickFacts { ended_closed: true, ..facts() }), PickOutcome::EmptyGrasp);
        assert_eq!(classify_pick(&facts()), PickOutcome::DidNotGrasp);
    }
}
