//! What the unprivileged policies share: the robot's own fingers in the image, and an approach
//! that plans from depth, carries the plan along by its own commanded motions, removes drift with
//! the tracked anchor and looks again once from the pre-grasp pose.

use capstan_robots::{CameraIntrinsics, CapAction};
use nalgebra::{Isometry3, Point3, Vector3};

use crate::grasp::{GraspPhase, GraspSequence, TCP_CAMERA};

/// The CAP gripper's fingers in the camera frame: pad inner faces at `±gap/2`, each pad this
/// thick, spanning these y and z ranges (m).
pub(crate) const FINGER_THICKNESS_M: f64 = 0.012;
pub(crate) const FINGER_Y_M: (f64, f64) = (0.029, 0.051);
const FINGER_Z_M: (f64, f64) = (0.12, 0.19);
pub(crate) const MAX_GAP_M: f64 = 0.10;

/// A predicate for the pixels that show the robot's own fingers at a given aperture: inside the
/// fingers' projected rectangles (dilated by 3 px) and no farther than the fingertips.
pub fn self_mask(k: &CameraIntrinsics, aperture: f64) -> impl Fn(u32, u32, f64) -> bool + use<> {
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
    move |u: u32, v: u32, d: f64| {
        let (fu, fv) = (f64::from(u) + 0.5, f64::from(v) + 0.5);
        d < FINGER_Z_M.1 + 0.01 && boxes.iter().any(|(a, b, c, e)| fu >= *a && fu <= *b && fv >= *c && fv <= *e)
    }
}

/// Where to go, relative to the current camera.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// The pre-grasp camera pose in the current camera frame.
    pub camera_from_pre: Isometry3<f64>,
    /// The grasp camera pose in the current camera frame.
    pub camera_from_grasp: Isometry3<f64>,
    /// How near the grasp the pre-grasp may move, m, in steps of [`PREGRASP_GIVE_STEP_M`] each
    /// time a commanded motion towards it left the camera where it was (a joint at its limit:
    /// a tall object's pre-grasp above the lift's reach). `None`: it stays as planned. Without
    /// the give the hand waits there until the step budget runs out and closes short of the
    /// grasp, beside the object.
    pub nearest_pre_m: Option<f64>,
}

impl Plan {
    /// A plan that puts the grasp point on `point` with the current orientation, approaching
    /// along the line of sight: what is left when perception finds nothing.
    pub fn at_point(point: &Point3<f64>) -> Self {
        let tcp = Vector3::from(TCP_CAMERA);
        let grasp = Isometry3::translation(point.x - tcp.x, point.y - tcp.y, point.z - tcp.z);
        // Back off along the approach; when the point is already at the fingers (a frozen
        // anchor), along the optical axis.
        let back = grasp.translation.vector.try_normalize(1e-9).unwrap_or_else(Vector3::z) * 0.06;
        let pre = Isometry3::translation(
            grasp.translation.x - back.x,
            grasp.translation.y - back.y,
            grasp.translation.z - back.z,
        );
        Self { camera_from_pre: pre, camera_from_grasp: grasp, nearest_pre_m: None }
    }

    /// Moves the plan's poses into the frame of a camera that moved by `camera_motion`, then
    /// shifts them by `drift`.
    fn carry(&mut self, camera_motion: &Isometry3<f64>, drift: &Vector3<f64>) {
        let inv = camera_motion.inverse();
        for pose in [&mut self.camera_from_pre, &mut self.camera_from_grasp] {
            *pose = inv * *pose;
            pose.translation.vector += drift;
        }
    }
}

/// A planned approach to a grasp.
#[derive(Debug, Clone, Default)]
pub struct PlannedApproach {
    plan: Option<Plan>,
    /// Whether the anchor is a world point (tracked) rather than frozen to the gripper: only a
    /// tracked anchor tells how far the camera really moved.
    frozen_anchor: bool,
    refined: bool,
    sequence: GraspSequence,
    last_command: Option<Isometry3<f64>>,
    last_anchor_camera: Option<Point3<f64>>,
}

impl PlannedApproach {
    /// An approach driven by `sequence`.
    pub fn new(sequence: GraspSequence) -> Self {
        Self { sequence, ..Self::default() }
    }

    /// An approach whose anchor is frozen to the gripper (a re-grasp after the gripper closed):
    /// the plan is carried by the commanded motions alone.
    #[must_use]
    pub fn with_frozen_anchor(mut self) -> Self {
        self.frozen_anchor = true;
        self
    }

    /// Starts from a plan made by the caller.
    pub fn set_plan(&mut self, plan: Plan) {
        self.plan = Some(plan);
    }

    /// Whether a plan exists yet.
    pub fn has_plan(&self) -> bool {
        self.plan.is_some()
    }

    /// The phase of the grasp sequence.
    pub fn phase(&self) -> GraspPhase {
        self.sequence.phase()
    }

    /// The next action. `perceive` plans from the current frame; it is called at the first step
    /// and once more at the pre-grasp pose. `anchor` is the tracked anchor, camera frame.
    pub fn next(
        &mut self,
        anchor: &Point3<f64>,
        perceive: &mut dyn FnMut() -> Option<Plan>,
    ) -> (CapAction, GraspPhase) {
        // Carry the plan through the last commanded motion, then remove translation drift using
        // the anchor, which is tracked with the robot's true camera motion.
        if let (Some(plan), Some(cmd), Some(last_anchor)) = (&mut self.plan, self.last_command, self.last_anchor_camera)
        {
            let drift = if self.frozen_anchor { Vector3::zeros() } else { anchor - cmd.inverse() * last_anchor };
            plan.carry(&cmd, &drift);
        }
        if self.plan.is_none() {
            self.plan = Some(perceive().unwrap_or_else(|| Plan::at_point(anchor)));
        }
        let held_still = self.sequence.phase() == GraspPhase::Approach && self.last_arm_held_still(anchor);
        if let Some(plan) = &mut self.plan
            && let (Some(nearest_m), true) = (plan.nearest_pre_m, held_still)
        {
            let to_pre = plan.camera_from_pre.translation.vector - plan.camera_from_grasp.translation.vector;
            let give = (to_pre.norm() - nearest_m).clamp(0.0, PREGRASP_GIVE_STEP_M);
            if let Some(dir) = to_pre.try_normalize(1e-9) {
                plan.camera_from_pre.translation.vector -= dir * give;
            }
        }
        // At the pre-grasp pose the target is seen square on: look again, once.
        if let Some(plan) = &self.plan
            && !self.refined
            && self.sequence.phase() == GraspPhase::Approach
            && GraspSequence::reached(&plan.camera_from_pre, 0.015, 0.08)
        {
            self.refined = true;
            if let Some(better) = perceive() {
                self.plan = Some(better);
            }
        }
        let plan = self.plan.as_ref().expect("plan set above");
        let (action, phase) = self.sequence.next(&plan.camera_from_pre, &plan.camera_from_grasp);
        self.last_command = Some(action.camera_delta());
        self.last_anchor_camera = Some(*anchor);
        (action, phase)
    }

    /// Whether the last command asked for motion and the tracked anchor shows none happened.
    fn last_arm_held_still(&self, anchor: &Point3<f64>) -> bool {
        match (self.last_command, self.last_anchor_camera) {
            (Some(cmd), Some(last)) if !self.frozen_anchor => {
                cmd.translation.vector.norm() > HELD_STILL_COMMAND_M && (anchor - last).norm() < HELD_STILL_M
            }
            _ => false,
        }
    }
}

/// How far the pre-grasp moves towards the grasp per motion the arm could not make, m.
pub const PREGRASP_GIVE_STEP_M: f64 = 0.01;
/// A command moving the camera at least this far asked for motion, m.
const HELD_STILL_COMMAND_M: f64 = 0.005;
/// The anchor moving less than this in the camera frame means the camera stayed, m.
const HELD_STILL_M: f64 = 0.001;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plan_at_the_fingertips_is_finite() {
        let plan = Plan::at_point(&Point3::from(TCP_CAMERA));
        for pose in [plan.camera_from_pre, plan.camera_from_grasp] {
            assert!(pose.translation.vector.iter().all(|x| x.is_finite()));
        }
        assert!((plan.camera_from_pre.translation.vector - Vector3::new(0.0, 0.0, -0.06)).norm() < 1e-12);
    }

    #[test]
    fn a_pregrasp_the_arm_cannot_reach_comes_down_towards_the_grasp_and_no_further() {
        // Looking straight down: the pre-grasp 10 cm above the grasp (camera z is down).
        let grasp = Isometry3::translation(0.0, 0.0, 0.3);
        let pre = Isometry3::translation(0.0, 0.0, 0.2);
        let anchor = Point3::new(0.0, 0.0, 0.4);
        let mut approach = PlannedApproach::default();
        approach.set_plan(Plan { camera_from_pre: pre, camera_from_grasp: grasp, nearest_pre_m: Some(0.065) });
        // The arm holds still at every step: the anchor stays where it is in the camera.
        for _ in 0..10 {
            let (action, phase) = approach.next(&anchor, &mut || None);
            assert_eq!(phase, GraspPhase::Approach);
            assert!(action.camera_delta().translation.vector.norm() > HELD_STILL_COMMAND_M);
        }
        let plan = approach.plan.as_ref().unwrap();
        let rise = (plan.camera_from_grasp.translation.vector - plan.camera_from_pre.translation.vector).norm();
        assert!((rise - 0.065).abs() < 1e-9, "{rise}");
        // Where the arm follows, the pre-grasp stays as planned.
        let mut approach = PlannedApproach::default();
        approach.set_plan(Plan { camera_from_pre: pre, camera_from_grasp: grasp, nearest_pre_m: Some(0.065) });
        let mut anchor = anchor;
        for _ in 0..3 {
            let (action, _) = approach.next(&anchor, &mut || None);
            anchor = action.camera_delta().inverse() * anchor;
        }
        let plan = approach.plan.as_ref().unwrap();
        let rise = (plan.camera_from_grasp.translation.vector - plan.camera_from_pre.translation.vector).norm();
        assert!((rise - 0.1).abs() < 1e-9, "{rise}");
    }

    #[test]
    fn the_self_mask_covers_the_fingers_only_up_close() {
        let k = CameraIntrinsics::iphone_resized(224, 224);
        let mask = self_mask(&k, 1.0);
        // The right finger at the open aperture, seen at its own depth, is masked...
        let px = k.project(&Point3::new(0.056, 0.04, 0.155)).unwrap();
        let (u, v) = px.index().unwrap();
        assert!(mask(u, v, 0.155));
        // ... but the same pixel showing something far away is not, nor is the image centre.
        assert!(!mask(u, v, 0.6));
        assert!(!mask(112, 112, 0.15));
    }
}
