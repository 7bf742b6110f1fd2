//! Top-down grasp geometry and the approach / descend / close sequence shared by the Pick
//! policies. Frames: any frame `F` in which the grasp is described (the world for the expert, the
//! camera for the geometric policy); the result is a camera pose in `F`.

use capstan_robots::CapAction;
use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::runner::clamped_action;

/// The gripper's grasp point (between the finger pads) in the camera frame, m.
pub const TCP_CAMERA: [f64; 3] = [0.0, 0.04, 0.175];
/// Distance from the grasp point to the fingertips along the optical axis, m.
pub const TCP_TO_TIP_M: f64 = 0.015;
/// Clearance of the fingertips above the support when grasping, m.
pub const TIP_CLEARANCE_M: f64 = 0.006;
/// The palm sits 5.5 cm behind the grasp point; grasping at most this far below an object's top
/// keeps the palm off it, m.
pub const PALM_CLEARANCE_M: f64 = 0.045;
/// Height of the grasp point above the object's top at pre-grasp, m.
pub const PREGRASP_ABOVE_TOP_M: f64 = 0.05;
/// The grasp point this far over an object's top has the fingertips just clear of it: the
/// lowest a pre-grasp may come down to when the arm cannot reach the planned one, m.
pub const NEAREST_PREGRASP_ABOVE_TOP_M: f64 = TCP_TO_TIP_M + 0.005;
/// Rise of the pre-grasp above the grasp, at least, m.
pub const PREGRASP_RISE_M: f64 = 0.08;

/// Heights above the support of the grasp point and of the pre-grasp point, for an object whose
/// top is `top_m` above the support: halfway up, but high enough for the fingertips to clear the
/// support and for the palm to clear the object's top.
pub fn grasp_heights(top_m: f64) -> (f64, f64) {
    let lowest = TCP_TO_TIP_M + TIP_CLEARANCE_M;
    let grasp = (0.5 * top_m).max(lowest).max(top_m - PALM_CLEARANCE_M).min((top_m - 0.005).max(TCP_TO_TIP_M));
    let pre = (grasp + PREGRASP_RISE_M).max(top_m + PREGRASP_ABOVE_TOP_M);
    (grasp, pre)
}

/// The palm's face nearest the line between the finger pads, camera y, m: a neck narrower than
/// the gap between that face and the pads' centre line (1 cm) passes beside the palm.
pub const PALM_NEAR_Y_M: f64 = 0.05;
/// Clearance kept between a neck and the palm beside it, m.
pub const PALM_NECK_CLEARANCE_M: f64 = 0.003;
/// How far below the top of a bottle's body the grasp point goes, m: with the fingertips 1.5 cm
/// further down, 3.5 cm of each pad holds the body.
pub const BELOW_SHOULDER_M: f64 = 0.02;

/// Heights above the support of the grasp point and of the pre-grasp point, for an object whose
/// top is `top_m` above the support, whose neck ends `neck_bottom_m` above it and whose body
/// (under the shoulder) ends `shoulder_bottom_m` above it: the pads on the body's top, the neck
/// beside the palm (see [`PALM_NEAR_Y_M`]) and the palm no lower than [`PALM_CLEARANCE_M`] under
/// the neck's end, over the shoulder. The pre-grasp is as for [`grasp_heights`].
pub fn body_grasp_heights(top_m: f64, neck_bottom_m: f64, shoulder_bottom_m: f64) -> (f64, f64) {
    let grasp = (shoulder_bottom_m - BELOW_SHOULDER_M)
        .max(neck_bottom_m - PALM_CLEARANCE_M)
        .max(TCP_TO_TIP_M + TIP_CLEARANCE_M)
        .min(top_m - 0.005);
    (grasp, (grasp + PREGRASP_RISE_M).max(top_m + PREGRASP_ABOVE_TOP_M))
}

/// How far along the camera's y axis the grasp point goes past a neck `neck_width_m` wide, so
/// that the neck passes beside the palm rather than under it, m (0 for a neck that already
/// does).
pub fn palm_beside_neck_shift_m(neck_width_m: f64) -> f64 {
    (neck_width_m / 2.0 + PALM_NECK_CLEARANCE_M - (PALM_NEAR_Y_M - TCP_CAMERA[1])).max(0.0)
}

/// Like [`clamped_action`], but the step is limited and made straight for the grasp point
/// between the fingers, not for the camera: turning the wrist then does not swing the fingertips
/// 18 cm away through whatever is below them.
pub fn tcp_clamped_action(camera_from_goal: &Isometry3<f64>, gripper: f64) -> CapAction {
    let camera_from_tcp = Isometry3::translation(TCP_CAMERA[0], TCP_CAMERA[1], TCP_CAMERA[2]);
    let tcp_from_goal_tcp = camera_from_tcp.inverse() * camera_from_goal * camera_from_tcp;
    let step_tcp = clamped_action(&tcp_from_goal_tcp, MAX_STEP_M, MAX_STEP_RAD, gripper).camera_delta();
    CapAction::from_camera_delta(&(camera_from_tcp * step_tcp * camera_from_tcp.inverse()), gripper)
}

/// Less progress than this over two descending steps counts as blocked, m.
pub const STALL_PROGRESS_M: f64 = 0.003;

/// Largest translation per action step, m.
pub const MAX_STEP_M: f64 = 0.05;
/// Largest rotation per action step, rad.
pub const MAX_STEP_RAD: f64 = 0.3;

/// The camera pose (in `F`) that puts the grasp point at `grasp_f`, looks along `-up_f` and
/// closes the fingers along `closing_f`. Of the two closing directions the one nearer to
/// `camera_x_f` (the camera's current x axis in `F`) is used, so the wrist turns least.
pub fn top_down_camera_pose(
    grasp_f: &Point3<f64>,
    up_f: &Vector3<f64>,
    closing_f: &Vector3<f64>,
    camera_x_f: &Vector3<f64>,
) -> Isometry3<f64> {
    let z = -up_f.normalize();
    let mut x = closing_f - z * closing_f.dot(&z);
    if x.norm() < 1e-6 {
        x = camera_x_f - z * camera_x_f.dot(&z);
    }
    let mut x = x.normalize();
    if x.dot(camera_x_f) < 0.0 {
        x = -x;
    }
    let y = z.cross(&x);
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_basis_unchecked(&[x, y, z]));
    let tcp = rot * Vector3::from(TCP_CAMERA);
    Isometry3::from_parts(Translation3::from(grasp_f.coords - tcp), rot)
}

/// Phases of a top-down grasp.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GraspPhase {
    /// Moving to the pre-grasp pose above the object.
    Approach,
    /// Moving straight down to the grasp pose.
    Descend,
    /// Closing the gripper.
    Close,
}

/// Tolerances of the phase switches and the step budget per phase.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GraspTolerances {
    /// Translation tolerance to leave Approach, m.
    pub approach_m: f64,
    /// Rotation tolerance to leave Approach, rad.
    pub approach_rad: f64,
    /// Translation tolerance to leave Descend, m.
    pub descend_m: f64,
    /// Most steps in Approach and Descend together before closing anyway.
    pub max_motion_steps: usize,
}

impl Default for GraspTolerances {
    fn default() -> Self {
        Self { approach_m: 0.01, approach_rad: 0.05, descend_m: 0.004, max_motion_steps: 60 }
    }
}

/// The grasp sequence: given where the pre-grasp and grasp camera poses are relative to the
/// current camera, the next action.
#[derive(Debug, Clone)]
pub struct GraspSequence {
    phase: GraspPhase,
    /// Gripper command once closing (Pick: 0, which ends the skill; Open: a holding value).
    close_command: f64,
    motion_steps: usize,
    tolerances: GraspTolerances,
    /// Distance to the grasp pose at the previous descending steps, newest last.
    descend_history_m: Vec<f64>,
}

impl Default for GraspSequence {
    fn default() -> Self {
        Self::new(GraspTolerances::default())
    }
}

impl GraspSequence {
    /// A sequence at its start.
    pub fn new(tolerances: GraspTolerances) -> Self {
        Self {
            phase: GraspPhase::Approach,
            close_command: 0.0,
            motion_steps: 0,
            tolerances,
            descend_history_m: Vec::new(),
        }
    }

    /// A sequence that commands `close_command` instead of 0 once it closes.
    #[must_use]
    pub fn closing_to(mut self, close_command: f64) -> Self {
        self.close_command = close_command;
        self
    }

    /// The current phase.
    pub fn phase(&self) -> GraspPhase {
        self.phase
    }

    /// Whether the pre-grasp pose is reached within the approach tolerance.
    pub fn reached(camera_from_goal: &Isometry3<f64>, tol_m: f64, tol_rad: f64) -> bool {
        camera_from_goal.translation.vector.norm() < tol_m && camera_from_goal.rotation.angle() < tol_rad
    }

    /// The next action. Returns the phase the action belongs to.
    pub fn next(
        &mut self,
        camera_from_pregrasp: &Isometry3<f64>,
        camera_from_grasp: &Isometry3<f64>,
    ) -> (CapAction, GraspPhase) {
        let t = self.tolerances;
        if self.motion_steps >= t.max_motion_steps {
            self.phase = GraspPhase::Close;
        }
        if self.phase == GraspPhase::Approach && Self::reached(camera_from_pregrasp, t.approach_m, t.approach_rad) {
            self.phase = GraspPhase::Descend;
        }
        if self.phase == GraspPhase::Descend {
            let remaining = camera_from_grasp.translation.vector.norm();
            // Blocked (fingertips on the support, palm on the object): close where it is rather
            // than push until the step budget runs out.
            let stalled = self.descend_history_m.len() >= 2
                && self.descend_history_m[self.descend_history_m.len() - 2] - remaining < STALL_PROGRESS_M;
            if remaining < t.descend_m || stalled {
                self.phase = GraspPhase::Close;
            }
            self.descend_history_m.push(remaining);
        }
        let phase = self.phase;
        let action = match phase {
            GraspPhase::Approach => tcp_clamped_action(camera_from_pregrasp, 1.0),
            GraspPhase::Descend => tcp_clamped_action(camera_from_grasp, 1.0),
            GraspPhase::Close => CapAction::from_camera_delta(&Isometry3::identity(), self.close_command),
        };
        self.motion_steps += 1;
        (action, phase)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grasp_heights_keep_tips_and_palm_clear() {
        for top in [0.02, 0.03, 0.05, 0.08, 0.12, 0.18] {
            let (g, pre) = grasp_heights(top);
            assert!(g - TCP_TO_TIP_M >= -1e-12, "tips in the table for top {top}");
            assert!(top - g <= PALM_CLEARANCE_M + 1e-12, "palm on the object for top {top}");
            assert!(g < top, "grasp above a {top} m object");
            assert!(pre >= top + PREGRASP_ABOVE_TOP_M && pre >= g + PREGRASP_RISE_M);
        }
    }

    #[test]
    fn a_body_under_a_neck_is_held_below_its_shoulder_with_the_neck_beside_the_palm() {
        // A bottle 16 cm tall whose body ends 10 cm up, under a 2.5 cm shoulder and a neck
        // 2.4 cm wide.
        let (g, pre) = body_grasp_heights(0.16, 0.125, 0.10);
        assert!((g - 0.08).abs() < 1e-12);
        assert!(pre >= 0.16 + PREGRASP_ABOVE_TOP_M);
        // A longer shoulder keeps the palm over it: the grasp comes up.
        let (g, _) = body_grasp_heights(0.16, 0.135, 0.07);
        assert!((g - (0.135 - PALM_CLEARANCE_M)).abs() < 1e-12);
        let shift = palm_beside_neck_shift_m(0.024);
        let neck_y = TCP_CAMERA[1] - shift;
        assert!(neck_y + 0.012 + PALM_NECK_CLEARANCE_M <= PALM_NEAR_Y_M + 1e-12);
        assert!(neck_y >= TCP_CAMERA[1] - 0.011, "the neck's axis is off the pads");
        assert_eq!(palm_beside_neck_shift_m(0.01), 0.0);
    }

    #[test]
    fn tcp_steps_are_straight_for_the_fingers() {
        // A pure wrist turn about the grasp point must not move the grasp point.
        let camera_from_tcp = Isometry3::translation(TCP_CAMERA[0], TCP_CAMERA[1], TCP_CAMERA[2]);
        let turn = camera_from_tcp * Isometry3::rotation(Vector3::new(0.0, 0.0, 1.0)) * camera_from_tcp.inverse();
        let step = tcp_clamped_action(&turn, 1.0).camera_delta();
        let tcp = Point3::from(TCP_CAMERA);
        assert!((step * tcp - tcp).norm() < 1e-12);
        assert!((step.rotation.angle() - MAX_STEP_RAD).abs() < 1e-9);
    }

    #[test]
    fn top_down_pose_puts_tcp_on_the_grasp_point() {
        let g = Point3::new(0.1, 0.2, 0.75);
        let pose = top_down_camera_pose(&g, &Vector3::z(), &Vector3::new(1.0, 1.0, 0.0), &Vector3::new(-1.0, 0.0, 0.0));
        assert!((pose * Point3::from(TCP_CAMERA) - g).norm() < 1e-12);
        let z = pose.rotation * Vector3::z();
        assert!((z - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12);
        // The closing axis was flipped towards the current x axis.
        let x = pose.rotation * Vector3::x();
        assert!(x.dot(&Vector3::new(-1.0, 0.0, 0.0)) > 0.0);
        assert!(x.dot(&Vector3::new(1.0, 1.0, 0.0).normalize()).abs() > 0.999);
    }

    #[test]
    fn sequence_approaches_descends_then_closes() {
        let mut s = GraspSequence::default();
        let far = Isometry3::translation(0.0, 0.0, 0.2);
        let (a, p) = s.next(&far, &far);
        assert_eq!(p, GraspPhase::Approach);
        assert!(a.gripper() > 0.7);
        // A blocked descent closes after two steps without progress.
        let mut blocked = GraspSequence::default();
        let goal = Isometry3::translation(0.0, 0.0, 0.03);
        let phases: Vec<GraspPhase> = (0..4).map(|_| blocked.next(&Isometry3::identity(), &goal).1).collect();
        assert_eq!(phases, [GraspPhase::Descend, GraspPhase::Descend, GraspPhase::Close, GraspPhase::Close]);
        let (_, p) = s.next(&Isometry3::identity(), &Isometry3::translation(0.0, 0.0, 0.08));
        assert_eq!(p, GraspPhase::Descend);
        let (a, p) = s.next(&Isometry3::identity(), &Isometry3::identity());
        assert_eq!(p, GraspPhase::Close);
        assert!(a.gripper() < 0.7);
    }
}
