//! The unprivileged geometric Pick policy.
//!
//! It sees what a real CAP with a depth camera sees: the anchor (in CAP's frame), the depth image
//! and the gripper state. From depth around the anchor it finds the supporting surface and the
//! object, plans a top-down grasp across the object's narrow side, and executes it. Between
//! perceptions it carries the plan along by its own commanded motions, and corrects translation
//! drift with the tracked anchor, which moves exactly as the camera does.

use capstan_robots::{CameraIntrinsics, CapAction, policy_frame};
use nalgebra::{Isometry3, Point3, Vector3};

use crate::Result;
use crate::grasp::{GraspPhase, GraspSequence, grasp_heights, top_down_camera_pose};
use crate::perception::{PerceivedObject, PerceptionParams, perceive_object};
use crate::policy::{ContactPolicy, PolicyInput};

/// The CAP gripper's fingers in the camera frame: pad inner faces at `±gap/2`, each pad this
/// thick, spanning these y and z ranges (m). Pixels showing them are ignored by perception.
const FINGER_THICKNESS_M: f64 = 0.012;
const FINGER_Y_M: (f64, f64) = (0.029, 0.051);
const FINGER_Z_M: (f64, f64) = (0.12, 0.19);
const MAX_GAP_M: f64 = 0.10;

#[derive(Debug, Clone)]
struct Plan {
    camera_from_pre: Isometry3<f64>,
    camera_from_grasp: Isometry3<f64>,
}

/// Depth-and-anchor Pick policy.
#[derive(Debug, Default)]
pub struct GeometricPickPolicy {
    plan: Option<Plan>,
    refined: bool,
    sequence: GraspSequence,
    last_command: Option<Isometry3<f64>>,
    last_anchor_camera: Option<Point3<f64>>,
    params: PerceptionParams,
}

impl GeometricPickPolicy {
    /// A policy with default perception parameters.
    pub fn new() -> Self {
        Self::default()
    }

    /// Image rectangles where the fingers are for an aperture, dilated by 3 px.
    fn finger_boxes(k: &CameraIntrinsics, aperture: f64) -> Vec<(f64, f64, f64, f64)> {
        let half_gap = aperture.clamp(0.0, 1.0) * MAX_GAP_M / 2.0;
        let mut boxes = Vec::with_capacity(2);
        for side in [-1.0, 1.0] {
            let (mut u_lo, mut u_hi, mut v_lo, mut v_hi) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
            for x in [half_gap, half_gap + FINGER_THICKNESS_M] {
                for y in [FINGER_Y_M.0, FINGER_Y_M.1] {
                    for z in [FINGER_Z_M.0, FINGER_Z_M.1] {
                        if let Ok(px) = k.project(&Point3::new(side * x, y, z)) {
                            u_lo = u_lo.min(px.u);
                            u_hi = u_hi.max(px.u);
                            v_lo = v_lo.min(px.v);
                            v_hi = v_hi.max(px.v);
                        }
                    }
                }
            }
            boxes.push((u_lo - 3.0, u_hi + 3.0, v_lo - 3.0, v_hi + 3.0));
        }
        boxes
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

    /// Without a perceived object, aim the grasp point at the anchor itself, keeping the
    /// current orientation.
    fn plan_at_anchor(anchor: &Point3<f64>) -> Plan {
        let tcp = Vector3::from(crate::grasp::TCP_CAMERA);
        let grasp = Isometry3::translation(anchor.x - tcp.x, anchor.y - tcp.y, anchor.z - tcp.z);
        let back = grasp.translation.vector.normalize() * 0.06;
        let pre = Isometry3::translation(
            grasp.translation.x - back.x,
            grasp.translation.y - back.y,
            grasp.translation.z - back.z,
        );
        Plan { camera_from_pre: pre, camera_from_grasp: grasp }
    }

    fn perceive(&self, input: &PolicyInput<'_>, anchor: &Point3<f64>) -> Option<Plan> {
        let frame = input.current();
        let boxes = Self::finger_boxes(&frame.intrinsics, frame.gripper_aperture);
        let is_self = |u: u32, v: u32, d: f64| {
            let (fu, fv) = (f64::from(u) + 0.5, f64::from(v) + 0.5);
            d < FINGER_Z_M.1 + 0.01 && boxes.iter().any(|(a, b, c, e)| fu >= *a && fu <= *b && fv >= *c && fv <= *e)
        };
        perceive_object(&frame.depth, &frame.intrinsics, anchor, &self.params, &is_self)
            .ok()
            .map(|o| Self::plan_from(&o))
    }
}

impl ContactPolicy for GeometricPickPolicy {
    fn name(&self) -> &str {
        "geometric"
    }

    fn reset(&mut self) {
        *self = Self { params: self.params, ..Self::default() };
    }

    fn act(&mut self, input: &PolicyInput<'_>) -> Result<CapAction> {
        let frame = input.current();
        let anchor = policy_frame::point_cap_to_camera(&frame.anchor_cap);
        // Carry the plan through the last commanded motion, then remove translation drift
        // using the anchor, which is tracked with the robot's true camera motion.
        if let (Some(plan), Some(cmd), Some(last_anchor)) = (&mut self.plan, self.last_command, self.last_anchor_camera)
        {
            let inv = cmd.inverse();
            let predicted = inv * last_anchor;
            let drift = anchor - predicted;
            for pose in [&mut plan.camera_from_pre, &mut plan.camera_from_grasp] {
                *pose = inv * *pose;
                pose.translation.vector += drift;
            }
        }
        if self.plan.is_none() {
            self.plan = Some(self.perceive(input, &anchor).unwrap_or_else(|| Self::plan_at_anchor(&anchor)));
        }
        let plan = self.plan.clone().expect("plan set above");
        // At the pre-grasp pose the object is seen from straight above: look again, once.
        if !self.refined
            && self.sequence.phase() == GraspPhase::Approach
            && GraspSequence::reached(&plan.camera_from_pre, 0.015, 0.08)
        {
            self.refined = true;
            if let Some(better) = self.perceive(input, &anchor) {
                self.plan = Some(better);
            }
        }
        let plan = self.plan.clone().expect("plan set above");
        let (action, _) = self.sequence.next(&plan.camera_from_pre, &plan.camera_from_grasp);
        self.last_command = Some(action.camera_delta());
        self.last_anchor_camera = Some(anchor);
        Ok(action)
    }
}
