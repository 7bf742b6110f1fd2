//! Unprivileged Open and Close policies.
//!
//! They see the anchor, the depth image and the gripper state, and are not told whether they face
//! a door (hinged left or right) or a drawer. From depth around the anchor they find the handle
//! and the front it is mounted on, grasp (Open) or straddle (Close) the handle, and then move it
//! along the front's normal, re-measuring the front at every step. A hinged front turns as it
//! moves, and so does its normal: following the normal follows the arc about whichever side the
//! hinge is on, while a drawer's normal stays put and the motion stays straight. How the front
//! turned tells the two apart, and how far it has gone.

use capstan_robots::{CapAction, policy_frame};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

use crate::approach::{Plan, PlannedApproach, self_mask};
use crate::grasp::{GraspPhase, GraspSequence, TCP_CAMERA, TCP_TO_TIP_M, top_down_camera_pose};
use crate::perception::{perceive_front, perceive_handle};
use crate::policy::{ContactPolicy, PolicyInput};
use crate::{CLOSE_PUSH_COMMAND, OPEN_HOLD_COMMAND, Result};

/// Steps spent squeezing the handle before pulling.
const SQUEEZE_STEPS: usize = 2;
/// Motion of the grasp point per pulling or pushing step, m.
const MOVE_STEP_M: f64 = 0.035;
/// Open stops after turning the wrist this much in all to stay square to a hinged front, rad.
/// The grip lets the handle roll a little, so the wrist turns more than the door: 1.8 rad of
/// wrist is about 1.2 rad of door (measured in the simulator), well past half open. A door that
/// reaches its stop first makes the grip slip, which ends the pull as well.
const OPEN_TURN_RAD: f64 = 1.8;
/// Open stops after pulling a drawer this far, m.
const OPEN_TRAVEL_M: f64 = 0.36;
/// Open gives up on a door after pulling this far in all, m.
const OPEN_DOOR_TRAVEL_M: f64 = 1.0;
/// After pulling this far, m ...
const HINGE_EVIDENCE_M: f64 = 0.08;
/// ... a front that turned this much is on a hinge, rad.
const HINGE_EVIDENCE_RAD: f64 = 0.12;
/// The front moving this much farther from the grasp point than at the grasp means the handle
/// was lost, m.
const LOST_GRIP_M: f64 = 0.03;
/// How far from the pointed anchor the handle may show, px.
const POINTED_SEARCH_PX: u32 = 6;
/// How far from the fingertips a slipped handle may show, px.
const REGRASP_SEARCH_PX: u32 = 45;
/// A drawer that slips out of the grip after coming out this far has reached its end stop, m.
const DRAWER_STOP_EVIDENCE_M: f64 = 0.1;
/// Only a front that has clearly turned (a door) is grasped again after a slip; a drawer's
/// slip is its end stop, and re-grasping a fully open drawer tends to push it back in, rad.
const REGRASP_HINGE_EVIDENCE_RAD: f64 = 0.4;
/// Back-off steps allowed to find a slipped handle again.
const MAX_REGRASP_SEARCHES: usize = 3;
/// Back-off per search step, m.
const REGRASP_BACK_OFF_M: f64 = 0.04;
/// New grips allowed after the handle slipped out.
const MAX_REGRASPS: usize = 2;
/// Extra wrist turn per step, as a share of the measured misalignment.
const TURN_LEAD: f64 = 1.0;
/// Close stops when the camera moved less than this share of the commanded push, twice.
const STALL_SHARE: f64 = 0.3;
/// Most sideways shift per pulling step that re-centres the fingers on the handle, m.
const MAX_CENTRING_M: f64 = 0.01;
/// Close gives up after pushing this far in all, m.
const CLOSE_TRAVEL_M: f64 = 0.7;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Direction {
    Open,
    Close,
}

/// Shared state of the two policies.
#[derive(Debug)]
struct FrontPolicy {
    direction: Direction,
    approach: PlannedApproach,
    engaged_steps: usize,
    turned_rad: f64,
    travelled_m: f64,
    grip_to_front_m: Option<f64>,
    stalls: usize,
    missing_front: usize,
    regrasps: usize,
    /// Back-off steps spent looking for a slipped handle.
    searches: usize,
    last_command: Option<Isometry3<f64>>,
    last_anchor_camera: Option<Point3<f64>>,
    done: bool,
}

impl FrontPolicy {
    fn new(direction: Direction) -> Self {
        let hold = match direction {
            Direction::Open => OPEN_HOLD_COMMAND,
            Direction::Close => CLOSE_PUSH_COMMAND,
        };
        Self {
            direction,
            approach: PlannedApproach::new(GraspSequence::default().closing_to(hold)),
            engaged_steps: 0,
            turned_rad: 0.0,
            travelled_m: 0.0,
            grip_to_front_m: None,
            stalls: 0,
            missing_front: 0,
            regrasps: 0,
            searches: 0,
            last_command: None,
            last_anchor_camera: None,
            done: false,
        }
    }

    /// Starts over from the approach, keeping what was pulled so far.
    fn regrasp(&mut self) {
        self.regrasps += 1;
        self.searches = 0;
        self.approach = PlannedApproach::new(GraspSequence::default().closing_to(self.hold())).with_frozen_anchor();
        self.engaged_steps = 0;
        self.grip_to_front_m = None;
        self.missing_front = 0;
    }

    fn hold(&self) -> f64 {
        match self.direction {
            Direction::Open => OPEN_HOLD_COMMAND,
            Direction::Close => CLOSE_PUSH_COMMAND,
        }
    }

    fn plan(input: &PolicyInput<'_>, anchor: &Point3<f64>, search_px: u32) -> Option<Plan> {
        let frame = input.current();
        let is_self = self_mask(&frame.intrinsics, frame.gripper_aperture);
        let h = perceive_handle(&frame.depth, &frame.intrinsics, anchor, search_px, &is_self).ok()?;
        let up = h.front.normal;
        let camera_x = Vector3::x();
        let grasp = top_down_camera_pose(&h.grip_center, &up, &h.closing_axis, &camera_x);
        let pre = top_down_camera_pose(&(h.grip_center + up * 0.08), &up, &h.closing_axis, &camera_x);
        Some(Plan { camera_from_pre: pre, camera_from_grasp: grasp, nearest_pre_m: None })
    }

    fn stop() -> CapAction {
        CapAction::from_camera_delta(&Isometry3::identity(), 0.0)
    }

    /// One step of moving the handle: turn about the grasp point so that the camera looks square
    /// onto the front again, and move the grasp point along the front's normal by `along_normal_m`
    /// (positive: out of the front) and along the camera's x by `sideways_m`.
    fn move_with_front(&mut self, normal: &Vector3<f64>, along_normal_m: f64, sideways_m: f64) -> CapAction {
        let tcp = Vector3::from(TCP_CAMERA);
        let square = UnitQuaternion::rotation_between(&Vector3::z(), &-normal).unwrap_or_else(UnitQuaternion::identity);
        // A hinged front keeps turning during the step: lead it by as much again, so the pull
        // stays along the arc instead of straining the grip.
        // Scale the rotation vector, not the quaternion: `powf` is NaN for no rotation at all,
        // which is exactly what a drawer gives.
        let turn = UnitQuaternion::from_scaled_axis(square.scaled_axis() * (1.0 + TURN_LEAD));
        let goal_tcp = tcp + normal * along_normal_m + Vector3::x() * sideways_m;
        let camera_from_goal = Isometry3::from_parts(Translation3::from(goal_tcp), turn)
            * Isometry3::from_parts(Translation3::from(-tcp), UnitQuaternion::identity());
        self.turned_rad += turn.angle();
        self.travelled_m += along_normal_m.abs();
        CapAction::from_camera_delta(&camera_from_goal, self.hold())
    }

    fn act(&mut self, input: &PolicyInput<'_>) -> CapAction {
        if self.done {
            return Self::stop();
        }
        let frame = input.current();
        let anchor = policy_frame::point_cap_to_camera(&frame.anchor_cap);
        if self.approach.phase() != GraspPhase::Close {
            // After a lost grip the anchor is frozen at the fingertips and the handle is near
            // it, not on it: search wider, and back off to see it if the fingers hide it.
            let search = if self.regrasps == 0 { POINTED_SEARCH_PX } else { REGRASP_SEARCH_PX };
            if self.regrasps > 0 && !self.approach.has_plan() {
                match Self::plan(input, &anchor, search) {
                    Some(plan) => self.approach.set_plan(plan),
                    None if self.searches < MAX_REGRASP_SEARCHES => {
                        self.searches += 1;
                        return CapAction::from_camera_delta(
                            &Isometry3::translation(0.0, 0.0, -REGRASP_BACK_OFF_M),
                            1.0,
                        );
                    }
                    None => {
                        self.done = true;
                        return Self::stop();
                    }
                }
            }
            let (action, phase) = self.approach.next(&anchor, &mut || Self::plan(input, &anchor, search));
            if phase != GraspPhase::Close {
                return action;
            }
        }
        self.engaged_steps += 1;
        if self.direction == Direction::Open && self.engaged_steps <= SQUEEZE_STEPS {
            return CapAction::from_camera_delta(&Isometry3::identity(), self.hold());
        }
        let is_self = self_mask(&frame.intrinsics, frame.gripper_aperture);
        let tcp = Point3::from(TCP_CAMERA);
        let Ok(front) = perceive_front(&frame.depth, &frame.intrinsics, &tcp, -0.01, 0.09, &is_self) else {
            self.missing_front += 1;
            if self.missing_front >= 3 {
                self.done = true;
                return Self::stop();
            }
            return CapAction::from_camera_delta(&Isometry3::identity(), self.hold());
        };
        self.missing_front = 0;
        let action = match self.direction {
            Direction::Open => {
                let gap = front.height(&tcp);
                let grip = *self.grip_to_front_m.get_or_insert(gap);
                // A front that has turned while being pulled hangs on a hinge: judge it by how
                // far it turned. One that has not is a drawer: judge it by how far it came out.
                let hinged = self.travelled_m >= HINGE_EVIDENCE_M && self.turned_rad >= HINGE_EVIDENCE_RAD;
                let far_enough = if hinged {
                    self.turned_rad >= OPEN_TURN_RAD || self.travelled_m >= OPEN_DOOR_TRAVEL_M
                } else {
                    self.travelled_m >= OPEN_TRAVEL_M
                };
                if far_enough {
                    self.done = true;
                    return Self::stop();
                }
                if gap > grip + LOST_GRIP_M {
                    // The handle slipped out. A drawer pulled this far has hit its end stop:
                    // done. Otherwise let go, find the handle again and take a new grip.
                    let clearly_hinged = self.turned_rad >= REGRASP_HINGE_EVIDENCE_RAD;
                    if self.regrasps >= MAX_REGRASPS || (!clearly_hinged && self.travelled_m >= DRAWER_STOP_EVIDENCE_M)
                    {
                        self.done = true;
                        return Self::stop();
                    }
                    self.regrasp();
                    return CapAction::from_camera_delta(&Isometry3::identity(), 1.0);
                }
                // A straight pull leaves the handle's arc a little at every step, and the door
                // pushes the handle sideways against one finger, harder than a finger holds
                // (about 40 N against 20 N in the simulator) and pries the grip open. Follow
                // the handle across the fingers' closing axis (camera x) as a compliant arm would.
                let centring = perceive_handle(&frame.depth, &frame.intrinsics, &tcp, POINTED_SEARCH_PX, &is_self)
                    .map_or(0.0, |h| (h.grip_center.x - tcp.x).clamp(-MAX_CENTRING_M, MAX_CENTRING_M));
                self.move_with_front(&front.normal, MOVE_STEP_M, centring)
            }
            Direction::Close => {
                // The anchor is not frozen while pushing: it is a world point seen from the
                // moving camera, so it tells how far the last push really moved the camera.
                if let (Some(cmd), Some(last)) = (self.last_command, self.last_anchor_camera) {
                    let commanded = (cmd.inverse() * last - last).norm();
                    let achieved = (anchor - last).norm();
                    if commanded > 1e-3 && achieved < STALL_SHARE * commanded {
                        self.stalls += 1;
                    } else {
                        self.stalls = 0;
                    }
                }
                if self.stalls >= 2 || self.travelled_m >= CLOSE_TRAVEL_M {
                    self.done = true;
                    return Self::stop();
                }
                // First bring the fingertips onto the front, then keep pushing along its normal.
                let reach = if self.travelled_m == 0.0 { (front.height(&tcp) - TCP_TO_TIP_M).max(0.0) } else { 0.0 };
                self.move_with_front(&front.normal, -(MOVE_STEP_M + reach), 0.0)
            }
        };
        self.last_command = Some(action.camera_delta());
        self.last_anchor_camera = Some(anchor);
        action
    }
}

/// The unprivileged Open or Close policy.
#[derive(Debug)]
pub struct GeometricArticulatedPolicy(FrontPolicy);

impl GeometricArticulatedPolicy {
    /// A policy that opens.
    pub fn open() -> Self {
        Self(FrontPolicy::new(Direction::Open))
    }

    /// A policy that closes.
    pub fn close() -> Self {
        Self(FrontPolicy::new(Direction::Close))
    }
}

impl ContactPolicy for GeometricArticulatedPolicy {
    fn name(&self) -> &str {
        match self.0.direction {
            Direction::Open => "geometric-open",
            Direction::Close => "geometric-close",
        }
    }

    fn reset(&mut self) {
        self.0 = FrontPolicy::new(self.0.direction);
    }

    fn act(&mut self, input: &PolicyInput<'_>) -> Result<CapAction> {
        Ok(self.0.act(input))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moving_with_a_square_front_is_finite_and_straight() {
        // A drawer's front stays square to the camera: no turn at all.
        let mut p = FrontPolicy::new(Direction::Open);
        let a = p.move_with_front(&Vector3::new(0.0, 0.0, -1.0), MOVE_STEP_M, 0.0);
        assert!(a.0.iter().all(|x| x.is_finite()), "{a:?}");
        let d = a.camera_delta();
        assert!(d.rotation.angle() < 1e-12);
        // The grasp point moves out of the front, towards the camera.
        assert!((d.translation.vector - Vector3::new(0.0, 0.0, -MOVE_STEP_M)).norm() < 1e-12);
        // Following a handle pressed against one finger shifts the grasp point across the
        // fingers as well.
        let d = p.move_with_front(&Vector3::new(0.0, 0.0, -1.0), MOVE_STEP_M, 0.004).camera_delta();
        assert!((d.translation.vector - Vector3::new(0.004, 0.0, -MOVE_STEP_M)).norm() < 1e-12);
    }

    #[test]
    fn moving_with_a_turned_front_turns_the_wrist_about_the_grasp_point() {
        let mut p = FrontPolicy::new(Direction::Open);
        let n = Vector3::new(-0.1, 0.0, -1.0).normalize();
        let a = p.move_with_front(&n, 0.0, 0.0);
        let d = a.camera_delta();
        let tcp = Point3::from(TCP_CAMERA);
        assert!((d * tcp - tcp).norm() < 1e-9, "the grasp point moved");
        // Turned towards the front by the measured angle plus the lead.
        let measured = Vector3::z().angle(&-n);
        assert!((d.rotation.angle() - measured * (1.0 + TURN_LEAD)).abs() < 1e-9);
    }
}
