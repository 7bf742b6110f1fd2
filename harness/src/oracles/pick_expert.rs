//! The privileged Pick expert: plans a top-down grasp from the target's true pose at every step.
//! It validates the physics and can generate demonstrations; it is never an unprivileged policy.

use capstan_robots::CapAction;
use capstan_sim::truth::{FrameTruth, TruthHandle};
use capstan_skills::grasp::{GraspSequence, grasp_heights, top_down_camera_pose};
use capstan_skills::{ContactPolicy, PolicyInput, Result, SkillError};
use nalgebra::Vector3;

/// Privileged top-down Pick expert.
#[derive(Debug)]
pub struct PickExpert {
    truth: TruthHandle,
    sequence: GraspSequence,
}

impl PickExpert {
    /// An expert reading the simulator `truth` reads.
    pub fn new(truth: TruthHandle) -> Self {
        Self { truth, sequence: GraspSequence::default() }
    }
}

/// The truth of the frame a policy step acts on, for an expert named `policy`.
pub(crate) fn frame_for(
    truth: &TruthHandle,
    input: &PolicyInput<'_>,
    policy: &str,
) -> Result<std::sync::Arc<FrameTruth>> {
    truth
        .frame_at(input.current().timestamp_s)
        .map_err(|e| SkillError::Policy { policy: policy.to_string(), reason: e.to_string() })
}

impl ContactPolicy for PickExpert {
    fn name(&self) -> &str {
        "expert"
    }

    fn reset(&mut self) {
        self.sequence = GraspSequence::default();
    }

    fn act(&mut self, input: &PolicyInput<'_>) -> Result<CapAction> {
        let view = frame_for(&self.truth, input, self.name())?;
        let target = view
            .target_id
            .and_then(|id| view.object(id))
            .ok_or_else(|| SkillError::Policy { policy: self.name().into(), reason: "scene has no target".into() })?;
        let wfo = target.world_from_object;
        // The true extent of the object in z, from its collision shapes (it may have tipped).
        let (bottom, top) = (target.world_aabb_min_m.z, target.world_aabb_max_m.z);
        let (grasp_h, pre_h) = grasp_heights(top - bottom);
        let mut grasp = wfo * target.grasp_center_object;
        grasp.z = bottom + grasp_h;
        let closing = wfo.rotation * target.grasp_closing_axis_object;
        let wfc = view.world_from_camera;
        let camera_x = wfc.rotation * Vector3::x();
        let world_from_grasp = top_down_camera_pose(&grasp, &Vector3::z(), &closing, &camera_x);
        let mut pre = grasp;
        pre.z = bottom + pre_h;
        let world_from_pre = top_down_camera_pose(&pre, &Vector3::z(), &closing, &camera_x);
        let (action, _) = self.sequence.next(&(wfc.inverse() * world_from_pre), &(wfc.inverse() * world_from_grasp));
        Ok(action)
    }
}
