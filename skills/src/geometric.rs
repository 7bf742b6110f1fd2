//! The unprivileged geometric Pick policy.
//!
//! It sees what a real CAP with a depth camera sees: the anchor (in CAP's frame), the depth image
//! and the gripper state. From depth around the anchor it finds the supporting surface and the
//! object, plans a top-down grasp across the object's narrow side, and executes it. Between
//! perceptions it carries the plan along by its own commanded motions, and corrects translation
//! drift with the tracked anchor, which moves exactly as the camera does.

use capstan_robots::{CapAction, policy_frame};
use nalgebra::{Point3, Vector3};

use crate::Result;
use crate::approach::{Plan, PlannedApproach, self_mask};
use crate::grasp::{grasp_heights, top_down_camera_pose};
use crate::perception::{PerceivedObject, PerceptionParams, perceive_object};
use crate::policy::{ContactPolicy, PolicyInput};

/// Depth-and-anchor Pick policy.
#[derive(Debug)]
pub struct GeometricPickPolicy {
    approach: PlannedApproach,
    params: PerceptionParams,
}

impl Default for GeometricPickPolicy {
    fn default() -> Self {
        Self { approach: Self::approach(), params: PerceptionParams::default() }
    }
}

/// The nearest a pre-grasp may come down to the grasp when the arm cannot reach it, m: for an
/// object grasped [`crate::grasp::PALM_CLEARANCE_M`] below its top, the pre-grasp's grasp point
/// 2 cm above the top and the fingertips just over it.
const NEAREST_PREGRASP_M: f64 = 0.065;

impl GeometricPickPolicy {
    fn approach() -> PlannedApproach {
        PlannedApproach::default().with_pregrasp_give(NEAREST_PREGRASP_M)
    }

    /// A policy with default perception parameters.
    pub fn new() -> Self {
        Self::default()
    }

    fn plan_from(obj: &PerceivedObject) -> Plan {
        let up = obj.plane.normal;
        let (grasp_h, pre_h) = grasp_heights(obj.top_height_m);
        let grasp = obj.footprint_center + up * grasp_h;
        let pre = obj.footprint_center + up * pre_h;
        let camera_x = Vector3::x();
        Plan {
            camera_from_pre: top_down_camera_pose(&pre, &up, &obj.minor_axis, &camera_x),
            camera_from_grasp: top_down_camera_pose(&grasp, &up, &obj.minor_axis, &camera_x),
        }
    }

    fn perceive(&self, input: &PolicyInput<'_>, anchor: &Point3<f64>) -> Option<Plan> {
        let frame = input.current();
        let is_self = self_mask(&frame.intrinsics, frame.gripper_aperture);
        perceive_object(&frame.depth, &frame.intrinsics, anchor, &frame.up_camera, &self.params, &is_self)
            .ok()
            .map(|o| Self::plan_from(&o))
    }
}

impl ContactPolicy for GeometricPickPolicy {
    fn name(&self) -> &str {
        "geometric"
    }

    fn reset(&mut self) {
        *self = Self { approach: Self::approach(), params: self.params };
    }

    fn act(&mut self, input: &PolicyInput<'_>) -> Result<CapAction> {
        let anchor = policy_frame::point_cap_to_camera(&input.current().anchor_cap);
        let mut approach = std::mem::take(&mut self.approach);
        let (action, _) = approach.next(&anchor, &mut || self.perceive(input, &anchor));
        self.approach = approach;
        Ok(action)
    }
}
