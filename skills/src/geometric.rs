//! The unprivileged geometric Pick policy.
//!
//! It sees what a real CAP with a depth camera sees: the anchor (in CAP's frame), the depth image
//! and the gripper state. From depth around the anchor it finds the supporting surface and the
//! object, plans a top-down grasp across the object's narrow side, and executes it. Between
//! perceptions it carries the plan along by its own commanded motions, and corrects translation
//! drift with the tracked anchor, which moves exactly as the camera does.

use capstan_robots::{CapAction, policy_frame};
use nalgebra::{Isometry3, Point3, Vector3};

use crate::Result;
use crate::approach::{Plan, PlannedApproach, self_mask};
use crate::grasp::{
    NEAREST_PREGRASP_ABOVE_TOP_M, body_grasp_heights, grasp_heights, palm_beside_neck_shift_m, top_down_camera_pose,
};
use crate::perception::{PerceivedObject, PerceptionParams, perceive_object};
use crate::policy::{ContactPolicy, PolicyInput};

/// Depth-and-anchor Pick policy.
#[derive(Debug, Default)]
pub struct GeometricPickPolicy {
    approach: PlannedApproach,
    params: PerceptionParams,
}

impl GeometricPickPolicy {
    /// A policy with default perception parameters.
    pub fn new() -> Self {
        Self::default()
    }

    fn plan_from(obj: &PerceivedObject) -> Plan {
        match &obj.neck {
            // Below the shoulder, with the neck beside the palm: held by the neck or the short
            // shoulder (where the palm's clearance put the fingers), a bottle hung 10 cm below
            // the pads, tilted in them on the way to the bin and slid out.
            Some(neck) => {
                let mut plan = Self::top_down_plan(
                    obj,
                    &neck.center,
                    body_grasp_heights(obj.top_height_m, neck.bottom_height_m, neck.shoulder_bottom_height_m),
                );
                // Past the neck along the camera's y, so that the neck stands beside the palm.
                let beside = Isometry3::translation(0.0, palm_beside_neck_shift_m(neck.width_m), 0.0);
                for pose in [&mut plan.camera_from_pre, &mut plan.camera_from_grasp] {
                    *pose *= beside;
                }
                plan
            }
            None => Self::top_down_plan(obj, &obj.footprint_center, grasp_heights(obj.top_height_m)),
        }
    }

    /// A top-down grasp across the object's narrow side at `center` (on the support), at the
    /// grasp and pre-grasp heights `(grasp_h, pre_h)` above it.
    fn top_down_plan(obj: &PerceivedObject, center: &Point3<f64>, (grasp_h, pre_h): (f64, f64)) -> Plan {
        let up = obj.plane.normal;
        let grasp = center + up * grasp_h;
        let pre = center + up * pre_h;
        let camera_x = Vector3::x();
        Plan {
            camera_from_pre: top_down_camera_pose(&pre, &up, &obj.minor_axis, &camera_x),
            camera_from_grasp: top_down_camera_pose(&grasp, &up, &obj.minor_axis, &camera_x),
            // A pre-grasp above the arm's reach comes down until the fingertips are just over
            // the top, and no further: the fingers must still pass over it.
            nearest_pre_m: Some(obj.top_height_m + NEAREST_PREGRASP_ABOVE_TOP_M - grasp_h),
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
        *self = Self { approach: PlannedApproach::default(), params: self.params };
    }

    fn act(&mut self, input: &PolicyInput<'_>) -> Result<CapAction> {
        let anchor = policy_frame::point_cap_to_camera(&input.current().anchor_cap);
        let mut approach = std::mem::take(&mut self.approach);
        let (action, _) = approach.next(&anchor, &mut || self.perceive(input, &anchor));
        self.approach = approach;
        Ok(action)
    }
}
