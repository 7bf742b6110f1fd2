//! The privileged Pick expert: plans a top-down grasp from the target's true pose at every step.
//! It validates the physics and can generate demonstrations; it is never an unprivileged policy.

use capstan_robots::CapAction;
use nalgebra::{Point3, Vector3};

use crate::grasp::{GraspSequence, TCP_TO_TIP_M, top_down_camera_pose};
use crate::policy::{ContactPolicy, PolicyInput};
use crate::{Result, SkillError};

/// Clearance of the fingertips above the table when grasping, m.
const TIP_CLEARANCE_M: f64 = 0.006;
/// Height of the grasp point above the object's top at pre-grasp, m.
const PREGRASP_ABOVE_TOP_M: f64 = 0.05;

/// Privileged top-down Pick expert.
#[derive(Debug, Default)]
pub struct PickExpert {
    sequence: GraspSequence,
}

impl PickExpert {
    /// A new expert.
    pub fn new() -> Self {
        Self::default()
    }
}

impl ContactPolicy for PickExpert {
    fn name(&self) -> &str {
        "expert"
    }

    fn reset(&mut self) {
        self.sequence = GraspSequence::default();
    }

    fn is_privileged(&self) -> bool {
        true
    }

    fn act(&mut self, input: &PolicyInput<'_>) -> Result<CapAction> {
        let view = input.privileged().ok_or_else(|| SkillError::PrivilegedDataMissing(self.name().into()))?;
        let target = view
            .sim
            .target_id
            .and_then(|id| view.sim.object(id))
            .ok_or_else(|| SkillError::Policy { policy: self.name().into(), reason: "scene has no target".into() })?;
        let wfo = target.world_from_object;
        // Bottom and top of the object from its bounding box in the world (it may have tipped).
        let corners = (0..8).map(|i| {
            let h = target.half_extents_m;
            let s = |b: usize| if i & (1 << b) == 0 { -1.0 } else { 1.0 };
            wfo * Point3::new(s(0) * h.x, s(1) * h.y, s(2) * h.z)
        });
        let (bottom, top) = corners.fold((f64::MAX, f64::MIN), |(lo, hi), p| (lo.min(p.z), hi.max(p.z)));
        let mut grasp = wfo * target.grasp_center_object;
        grasp.z = grasp.z.max(bottom + TCP_TO_TIP_M + TIP_CLEARANCE_M).min(top - 0.005);
        let closing = wfo.rotation * target.grasp_closing_axis_object;
        let wfc = view.world_from_camera;
        let camera_x = wfc.rotation * Vector3::x();
        let world_from_grasp = top_down_camera_pose(&grasp, &Vector3::z(), &closing, &camera_x);
        let mut pre = grasp;
        pre.z = (grasp.z + 0.08).max(top + PREGRASP_ABOVE_TOP_M);
        let world_from_pre = top_down_camera_pose(&pre, &Vector3::z(), &closing, &camera_x);
        let (action, _) = self.sequence.next(&(wfc.inverse() * world_from_pre), &(wfc.inverse() * world_from_grasp));
        Ok(action)
    }
}
