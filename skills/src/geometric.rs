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
use crate::approach::{FINGER_THICKNESS_M, FINGER_Y_M, MAX_GAP_M, Plan, PlannedApproach, self_mask};
use crate::grasp::{
    NEAREST_PREGRASP_ABOVE_TOP_M, TCP_TO_TIP_M, body_grasp_heights, grasp_heights, palm_beside_neck_shift_m,
    top_down_camera_pose,
};
use crate::perception::{PerceivedObject, PerceptionParams, Surroundings, perceive_object};
use crate::policy::{ContactPolicy, PolicyInput};

/// Closing directions a grasp may take, as turns from the footprint's narrow side, rad; of
/// equally clear grasps the first is taken.
const CLOSING_TURNS_RAD: [f64; 6] = [
    0.0,
    std::f64::consts::FRAC_PI_6,
    -std::f64::consts::FRAC_PI_6,
    std::f64::consts::FRAC_PI_3,
    -std::f64::consts::FRAC_PI_3,
    std::f64::consts::FRAC_PI_2,
];
/// Shifts of the grasp point along the closing direction, m, for each direction, first to last
/// (closing, the nearer pad pushes the object the rest of the way to the middle).
const CLOSING_SHIFTS_M: [f64; 5] = [0.0, 0.01, -0.01, 0.02, -0.02];
/// A grasp across the narrow side at the object's bulk is kept when its fingers come down at
/// least this far from anything seen beside them, m.
const FINGER_MARGIN_M: f64 = 0.004;
/// How far round the object the depth is searched for what the fingers could land on, m.
const SURROUNDINGS_RADIUS_M: f64 = 0.15;
/// Lowest height above the support at which a seen point can stop a finger, m (the plane fit
/// is good to a few millimetres).
const LOWEST_OBSTACLE_M: f64 = 0.006;

/// A grasp's closing direction (unit, in the support) and its centre on the support.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Closing {
    direction: Vector3<f64>,
    center: Point3<f64>,
}

/// Where the open fingers come down for a grasp at `grasp_h`: across the object's narrow side
/// at its bulk when both fingers stay [`FINGER_MARGIN_M`] clear of everything seen in depth
/// (the object itself, a neighbour, a drawer's wall, the carcass over the back of a drawer);
/// else the direction of [`CLOSING_TURNS_RAD`] and shift of [`CLOSING_SHIFTS_M`] whose fingers
/// stay farthest from it, the first of equals.
fn clear_closing(obj: &PerceivedObject, around: &Surroundings, grasp_h: f64) -> Closing {
    let up = obj.plane.normal;
    let tip_m = (grasp_h - TCP_TO_TIP_M).max(LOWEST_OBSTACLE_M);
    let pad_half_m = (FINGER_THICKNESS_M / 2.0, (FINGER_Y_M.1 - FINGER_Y_M.0) / 2.0);
    let pad_center_m = MAX_GAP_M / 2.0 + FINGER_THICKNESS_M / 2.0;
    let clearance_m = |c: &Closing| {
        let across = up.cross(&c.direction);
        let shift = c.center - obj.bulk_center;
        [-1.0, 1.0]
            .into_iter()
            .map(|side| {
                let pad = shift + c.direction * (side * pad_center_m);
                around.clearance_m(&pad, &c.direction, &across, pad_half_m, tip_m)
            })
            .fold(f64::INFINITY, f64::min)
    };
    let narrow = Closing { direction: obj.minor_axis, center: obj.bulk_center };
    let narrow_m = clearance_m(&narrow);
    if narrow_m >= FINGER_MARGIN_M {
        return narrow;
    }
    let mut best = (narrow_m, narrow);
    for turn in CLOSING_TURNS_RAD {
        let direction = obj.minor_axis * turn.cos() + up.cross(&obj.minor_axis) * turn.sin();
        for shift in CLOSING_SHIFTS_M {
            let c = Closing { direction, center: obj.bulk_center + direction * shift };
            let m = clearance_m(&c);
            if m > best.0 {
                best = (m, c);
            }
        }
    }
    best.1
}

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

    fn plan_from(obj: &PerceivedObject, around: &Surroundings) -> Plan {
        match &obj.neck {
            // Below the shoulder, with the neck beside the palm: held by the neck or the short
            // shoulder (where the palm's clearance put the fingers), a bottle hung 10 cm below
            // the pads, tilted in them on the way to the bin and slid out.
            Some(neck) => {
                let closing = Closing { direction: obj.minor_axis, center: neck.center };
                let mut plan = Self::top_down_plan(
                    obj,
                    &closing,
                    body_grasp_heights(obj.top_height_m, neck.bottom_height_m, neck.shoulder_bottom_height_m),
                );
                // Past the neck along the camera's y, so that the neck stands beside the palm.
                let beside = Isometry3::translation(0.0, palm_beside_neck_shift_m(neck.width_m), 0.0);
                for pose in [&mut plan.camera_from_pre, &mut plan.camera_from_grasp] {
                    *pose *= beside;
                }
                plan
            }
            None => {
                let heights = grasp_heights(obj.top_height_m);
                Self::top_down_plan(obj, &clear_closing(obj, around, heights.0), heights)
            }
        }
    }

    /// A top-down grasp closing along `closing`, at the grasp and pre-grasp heights
    /// `(grasp_h, pre_h)` above its centre on the support.
    fn top_down_plan(obj: &PerceivedObject, closing: &Closing, (grasp_h, pre_h): (f64, f64)) -> Plan {
        let up = obj.plane.normal;
        let grasp = closing.center + up * grasp_h;
        let pre = closing.center + up * pre_h;
        let camera_x = Vector3::x();
        Plan {
            camera_from_pre: top_down_camera_pose(&pre, &up, &closing.direction, &camera_x),
            camera_from_grasp: top_down_camera_pose(&grasp, &up, &closing.direction, &camera_x),
            // A pre-grasp above the arm's reach comes down until the fingertips are just over
            // the top, and no further: the fingers must still pass over it.
            nearest_pre_m: Some(obj.top_height_m + NEAREST_PREGRASP_ABOVE_TOP_M - grasp_h),
        }
    }

    fn perceive(&self, input: &PolicyInput<'_>, anchor: &Point3<f64>) -> Option<Plan> {
        let frame = input.current();
        let is_self = self_mask(&frame.intrinsics, frame.gripper_aperture);
        let obj =
            perceive_object(&frame.depth, &frame.intrinsics, anchor, &frame.up_camera, &self.params, &is_self).ok()?;
        let around = Surroundings::around(
            &frame.depth,
            &frame.intrinsics,
            &obj.plane,
            &obj.bulk_center,
            SURROUNDINGS_RADIUS_M,
            LOWEST_OBSTACLE_M,
            &is_self,
        );
        Some(Self::plan_from(&obj, &around))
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perception::tests::perceive_seen;
    use capstan_robots::CameraIntrinsics;

    /// The grasp chosen for a 8 x 6 x 8 cm box (narrow along y) on a floor, seen from in front
    /// and above, with `more` boxes round it.
    fn closing_with(more: &[([f64; 3], [f64; 3])]) -> Vector3<f64> {
        let mut boxes = vec![([-0.3, -0.3, -0.02], [0.3, 0.3, 0.0]), ([-0.04, -0.03, 0.0], [0.04, 0.03, 0.08])];
        boxes.extend_from_slice(more);
        let (obj, depth, world_from_camera) = perceive_seen(
            &boxes,
            Point3::new(0.0, -0.15, 0.42),
            Point3::new(0.0, 0.0, 0.04),
            Point3::new(0.0, 0.0, 0.06),
        );
        let around = Surroundings::around(
            &depth,
            &CameraIntrinsics::iphone_resized(224, 224),
            &obj.plane,
            &obj.bulk_center,
            SURROUNDINGS_RADIUS_M,
            LOWEST_OBSTACLE_M,
            &|_, _, _| false,
        );
        let closing = clear_closing(&obj, &around, grasp_heights(obj.top_height_m).0);
        world_from_camera.rotation * closing.direction
    }

    #[test]
    fn the_fingers_come_down_where_depth_shows_them_free() {
        // Alone, the box is grasped across its narrow side (y).
        assert!(closing_with(&[]).y.abs() > 0.99, "{:?}", closing_with(&[]));
        // Under the edge of a carcass top 1.5 cm behind it (as a mug at the back of an open
        // drawer), the back finger of that grasp would come down on the carcass: it closes
        // across the box's long side (x) instead, both fingers in front of the edge.
        let carcass_top = ([-0.3, 0.045, 0.12], [0.3, 0.3, 0.14]);
        let closing = closing_with(&[carcass_top]);
        assert!(closing.x.abs() > 0.99, "{closing:?}");
    }
}
