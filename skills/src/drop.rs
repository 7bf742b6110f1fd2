//! The scripted Drop skill: carry the held object over a place, open, and move back up.
//!
//! Scripted skills are not contact-anchored policies: they may use the robot's own camera pose
//! (kinematics), as the paper's scripted Drop does. The place comes from a pointed pixel.

use capstan_robots::{EndEffectorCommand, Observation, Pixel, Robot, deproject_pixel_robust};
use nalgebra::{Isometry3, Point3, Translation3, Vector3};
use serde::{Deserialize, Serialize};

use crate::grasp::{TCP_CAMERA, tcp_clamped_action};
use crate::runner::CancelToken;
use crate::{Result, SkillError};

/// Height above the higher of start and goal at which the object is carried across, m.
const TRAVEL_CLEARANCE_M: f64 = 0.05;
/// Largest carrying motion per step, m.
const CARRY_STEP_M: f64 = 0.035;

/// Settings of [`run_drop`]; fields left out of a serialized one take their defaults.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct DropConfig {
    /// Release height of the grasp point above the highest surface near the place, m (default 0.12).
    pub release_above_m: f64,
    /// Most steps to reach the release pose (default 60).
    pub max_motion_steps: usize,
    /// Steps spent opening (default 2).
    pub open_steps: usize,
    /// Height to move back up after releasing, m (default 0.1).
    pub retract_m: f64,
    /// Turn the hand to point straight down over the release point before opening, as far as
    /// the arm allows (default false): released from a hand pitched less, an object can come to
    /// rest on the lower finger.
    pub point_down_before_release: bool,
    /// Over the release point, move the hand sideways until what it holds, as depth sees it, is
    /// centred over the point (default false). An object held off-centre (a bag taken by one end
    /// hangs a decimetre beside the fingers) otherwise lands that far from where it was meant to,
    /// which near a table's edge tips it off.
    pub centre_held_over_place: bool,
}

impl Default for DropConfig {
    fn default() -> Self {
        Self {
            release_above_m: 0.12,
            max_motion_steps: 60,
            open_steps: 2,
            retract_m: 0.1,
            point_down_before_release: false,
            centre_held_over_place: false,
        }
    }
}

/// What a Drop did.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[non_exhaustive]
pub struct DropReport {
    /// Steps executed.
    pub steps: usize,
    /// Whether the release pose was reached before opening.
    pub reached_release_pose: bool,
    /// Where the object was released (grasp point), world frame.
    pub released_at_m: [f64; 3],
}

/// The release point for a pointed pixel: the highest surface within `radius_m` (horizontally) of
/// the deprojected point, so that a bin's rim and not its bottom sets the height. Depth within
/// 0.3 m of the camera (the fingers and what they hold) is left out.
pub fn release_point(observation: &Observation, pixel: Pixel, radius_m: f64) -> Result<Point3<f64>> {
    let centre = pointed_world(observation, pixel)?;
    let top = place_points(observation)
        .filter(|p| (p.xy() - centre.xy()).norm() < radius_m)
        .map(|p| p.z)
        .fold(centre.z, f64::max);
    Ok(Point3::new(centre.x, centre.y, top))
}

/// The world point under a pointed pixel (with a search for valid depth around it).
fn pointed_world(observation: &Observation, pixel: Pixel) -> Result<Point3<f64>> {
    let (p_camera, _) = deproject_pixel_robust(&observation.intrinsics, &observation.depth, pixel, 6, 0.0)
        .map_err(|e| SkillError::BadContact(e.to_string()))?;
    Ok(observation.world_from_camera * p_camera)
}

/// World points of every other pixel with valid depth, leaving out the gripper and what it holds
/// (depth within [`HELD_RANGE_M`]).
fn place_points(observation: &Observation) -> impl Iterator<Item = Point3<f64>> + '_ {
    observation.depth_points(2).filter(|p| p.depth_m > HELD_RANGE_M).map(|p| p.world_m)
}

/// The centre of a container's opening near a pointed pixel, at the height of its rim.
///
/// A pointer asked for "the bin" lands anywhere on what it sees of it, most often the inside of
/// the far wall; releasing over that point drops the object onto the rim. From depth alone: take
/// the highest surface within `search_radius_m` of the point (the rim), and move to the centre
/// of the rim points found, a few times over, so that the whole ring comes into the search and
/// its centre is the opening's. Surfaces far above the pointed point (a table beside the bin) are
/// left out, and so is depth within 0.3 m of the camera. Surfaces above `max_rim_z_m` (the
/// map's height of the rim and a margin; infinite where it is not known) are not the rim either:
/// a table beside a bin can stand less than 0.4 m above the point on the rim the pointer hit. A
/// rim seen across less than [`MIN_RIM_SPAN_M`] is too little of it to place the opening:
/// [`SkillError::BadContact`].
pub fn container_opening(
    observation: &Observation,
    pixel: Pixel,
    search_radius_m: f64,
    max_rim_z_m: f64,
) -> Result<Point3<f64>> {
    let pointed = pointed_world(observation, pixel)?;
    let points: Vec<Point3<f64>> =
        place_points(observation).filter(|p| p.z < pointed.z + MAX_RIM_ABOVE_POINT_M && p.z < max_rim_z_m).collect();
    let (mut centre, mut rim_z) = (pointed.xy(), pointed.z);
    // The rim's extent along world x and y as last seen, m.
    let mut rim_span_m = (0.0, 0.0);
    for _ in 0..6 {
        let near: Vec<&Point3<f64>> = points.iter().filter(|p| (p.xy() - centre).norm() < search_radius_m).collect();
        let Some(top) = near.iter().map(|p| p.z).reduce(f64::max) else { break };
        rim_z = top;
        let rim: Vec<&&Point3<f64>> = near.iter().filter(|p| p.z > top - RIM_BAND_M).collect();
        let span = |f: &dyn Fn(&Point3<f64>) -> f64| {
            let (lo, hi) = rim.iter().fold((f64::MAX, f64::MIN), |(lo, hi), p| (lo.min(f(p)), hi.max(f(p))));
            hi - lo
        };
        rim_span_m = (span(&|p| p.x), span(&|p| p.y));
        #[allow(clippy::cast_precision_loss)]
        let n = rim.len() as f64;
        let next = rim.iter().fold(nalgebra::Vector2::zeros(), |acc, p| acc + p.xy().coords) / n;
        let moved = (next - centre.coords).norm();
        centre = next.into();
        if moved < 0.005 {
            break;
        }
    }
    let across_m = rim_span_m.0.min(rim_span_m.1);
    if across_m < MIN_RIM_SPAN_M {
        return Err(SkillError::BadContact(format!(
            "saw {across_m:.2} m of the container's rim across, too little to tell where its opening is"
        )));
    }
    Ok(Point3::new(centre.x, centre.y, rim_z))
}

/// A container's rim seen across less than this (world x or y) is a sliver of it, and the
/// centre of what was seen is not the opening's, m. A bin's opening is 0.24 m or more.
const MIN_RIM_SPAN_M: f64 = 0.15;

/// Depth closer than this is the gripper and what it holds, not the place, m (the fingertips are
/// 0.19 m in front of the camera, a held object reaches a little further).
const HELD_RANGE_M: f64 = 0.3;
/// How far above the pointed point a container's rim may be, m.
const MAX_RIM_ABOVE_POINT_M: f64 = 0.4;
/// Points within this of the highest one count as the rim, m.
const RIM_BAND_M: f64 = 0.02;

/// Turns the hand about the grasp point until the optical axis points straight down, in steps of
/// at most 0.08 rad; stops where the arm can turn no further.
fn point_down(robot: &mut dyn Robot, cancel: &CancelToken) -> Result<()> {
    for _ in 0..24 {
        if cancel.is_cancelled() {
            break;
        }
        let wfc = robot.observe()?.world_from_camera;
        let axis = wfc.rotation * Vector3::z();
        let Some(turn) = nalgebra::UnitQuaternion::rotation_between(&axis, &-Vector3::z()) else { break };
        let angle = turn.angle();
        if angle < 0.03 {
            break;
        }
        let step = nalgebra::UnitQuaternion::identity().slerp(&turn, (POINT_DOWN_STEP_RAD / angle).min(1.0));
        let tcp = wfc * Point3::from(TCP_CAMERA);
        let rotation = step * wfc.rotation;
        let goal = camera_for_tcp(&tcp, rotation);
        let command = EndEffectorCommand { camera_from_target_camera: wfc.inverse() * goal, gripper: 0.0 };
        match robot.command_end_effector(&command) {
            Ok(()) => {}
            Err(capstan_robots::Error::Unreachable { .. }) => break,
            Err(e) => return Err(e.into()),
        }
    }
    Ok(())
}

/// The camera pose that puts the grasp point at `tcp_world` with the camera turned `rotation`.
fn camera_for_tcp(tcp_world: &Point3<f64>, rotation: nalgebra::UnitQuaternion<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::from(tcp_world.coords - rotation * Vector3::from(TCP_CAMERA)), rotation)
}

/// Largest turn per step when pointing the hand down, rad.
const POINT_DOWN_STEP_RAD: f64 = 0.08;
/// What is held shows at least this far above the surface it is released over, m (the surface
/// itself, seen past the object, does not count).
const HELD_ABOVE_SURFACE_M: f64 = 0.02;
/// Fewest depth points (at a 2 px stride) that make a sighting of what is held.
const MIN_HELD_POINTS: usize = 20;
/// A held object whose seen centre is this close to the release point is centred, m.
const CENTRED_M: f64 = 0.015;
/// Farthest the hand moves sideways to centre what it holds, m in all.
const MAX_CENTRING_SHIFT_M: f64 = 0.15;

/// Where what the hand holds is, as depth sees it from the wrist: the centre of the points
/// within [`HELD_RANGE_M`] of the camera, off the fingers, and above `surface_z_m`. `None` when
/// too little of it shows.
fn held_centre_seen(observation: &Observation, surface_z_m: f64) -> Option<Point3<f64>> {
    let is_self = crate::approach::self_mask(&observation.intrinsics, observation.gripper_aperture);
    let (mut sum, mut count) = (Vector3::zeros(), 0usize);
    for p in observation.depth_points(2) {
        if p.depth_m >= HELD_RANGE_M || p.world_m.z < surface_z_m + HELD_ABOVE_SURFACE_M {
            continue;
        }
        if is_self(p.pixel.0, p.pixel.1, p.depth_m) {
            continue;
        }
        sum += p.world_m.coords;
        count += 1;
    }
    #[allow(clippy::cast_precision_loss)]
    (count >= MIN_HELD_POINTS).then(|| Point3::from(sum / count as f64))
}

/// Moves the hand sideways, at carrying speed and at the height it is at, until what it holds
/// is centred over `place` as depth sees it ([`held_centre_seen`]), or it has moved
/// [`MAX_CENTRING_SHIFT_M`]; stops where the arm goes no further or nothing held shows. Returns
/// the steps taken.
fn centre_held_over(robot: &mut dyn Robot, place: &Point3<f64>, cancel: &CancelToken) -> Result<usize> {
    let (mut steps, mut shifted_m) = (0, 0.0);
    while shifted_m < MAX_CENTRING_SHIFT_M && !cancel.is_cancelled() {
        let observation = robot.observe()?;
        let Some(held) = held_centre_seen(&observation, place.z) else { break };
        let off = Vector3::new(place.x - held.x, place.y - held.y, 0.0);
        if off.norm() < CENTRED_M {
            break;
        }
        let step = off * (CARRY_STEP_M.min(MAX_CENTRING_SHIFT_M - shifted_m) / off.norm()).min(1.0);
        let wfc = observation.world_from_camera;
        let goal = camera_for_tcp(&(wfc * Point3::from(TCP_CAMERA) + step), wfc.rotation);
        match robot.command_end_effector(&tcp_clamped_action(&(wfc.inverse() * goal), 0.0).to_command()) {
            Ok(()) => {}
            Err(capstan_robots::Error::Unreachable { .. }) => break,
            Err(e) => return Err(e.into()),
        }
        shifted_m += step.norm();
        steps += 1;
    }
    Ok(steps)
}

/// Carries the held object so that the grasp point is `release_above_m` over `place_world` (or
/// releases where it is, if `None`), opens and moves back up.
pub fn run_drop(
    robot: &mut dyn Robot,
    place_world: Option<Point3<f64>>,
    config: &DropConfig,
    cancel: &CancelToken,
) -> Result<DropReport> {
    let mut steps = 0;
    let mut reached = place_world.is_none();
    if let Some(place) = place_world {
        let goal_tcp = place + Vector3::z() * config.release_above_m;
        // Up, across, then down: a straight line from a table to a bin beside it goes through the
        // table's edge.
        let start = robot.observe()?.world_from_camera;
        let start_tcp = start * Point3::from(TCP_CAMERA);
        let travel_z = start_tcp.z.max(goal_tcp.z) + TRAVEL_CLEARANCE_M;
        let mut waypoints =
            [Point3::new(start_tcp.x, start_tcp.y, travel_z), Point3::new(goal_tcp.x, goal_tcp.y, travel_z), goal_tcp];
        let mut next = 0;
        let mut no_lift_left = false;
        for _ in 0..config.max_motion_steps {
            if cancel.is_cancelled() {
                robot.stop()?;
                break;
            }
            let wfc = robot.observe()?.world_from_camera;
            let tcp = wfc * Point3::from(TCP_CAMERA);
            while next < waypoints.len() {
                let off = waypoints[next] - tcp;
                // Going across without lift to spare, the height is what it is.
                let off = if no_lift_left && next == 1 { Vector3::new(off.x, off.y, off.z.min(0.0)) } else { off };
                if off.norm() >= 0.01 {
                    break;
                }
                next += 1;
            }
            if next == waypoints.len() {
                reached = true;
                break;
            }
            // Put the grasp point on the waypoint, slowly enough that the object stays in the
            // fingers.
            let mut offset = waypoints[next] - tcp;
            if no_lift_left {
                // The arm sags a little below each command under the load; rising to make up
                // for it would run the lift into its limit again.
                offset.z = offset.z.min(0.0);
            }
            let offset = if offset.norm() > CARRY_STEP_M { offset * (CARRY_STEP_M / offset.norm()) } else { offset };
            // Keep the current orientation (the carry sags a little under the load and that is
            // fine), unless the arm cannot follow it: then take the orientation the carry started
            // with, so that the sag does not add up into a pose out of reach.
            let step_goal = |rotation: nalgebra::UnitQuaternion<f64>| {
                let goal = camera_for_tcp(&(tcp + offset), rotation);
                tcp_clamped_action(&(wfc.inverse() * goal), 0.0).to_command()
            };
            // Failing both, tilt the view up a little: a wrist at its pitch limit (looking
            // straight down) has no room for the sag.
            let tilted = |rad: f64| wfc.rotation * nalgebra::UnitQuaternion::from_axis_angle(&Vector3::x_axis(), rad);
            let mut moved = robot.command_end_effector(&step_goal(wfc.rotation));
            for rotation in [start.rotation, tilted(0.15), tilted(0.3)] {
                if !matches!(moved, Err(capstan_robots::Error::Unreachable { .. })) {
                    break;
                }
                moved = robot.command_end_effector(&step_goal(rotation));
            }
            match moved {
                // An arm already carrying high may have no lift left for the clearance: go
                // across at the height it got to.
                Err(capstan_robots::Error::Unreachable { .. }) if next == 0 => {
                    next = 1;
                    waypoints[1].z = tcp.z.max(goal_tcp.z);
                    no_lift_left = true;
                }
                other => other?,
            }
            steps += 1;
        }
    }
    if reached && config.point_down_before_release {
        point_down(robot, cancel)?;
    }
    if reached
        && config.centre_held_over_place
        && let Some(place) = place_world
    {
        steps += centre_held_over(robot, &place, cancel)?;
    }
    let released_at = robot.observe()?.world_from_camera * Point3::from(TCP_CAMERA);
    for _ in 0..config.open_steps {
        robot.command_end_effector(&EndEffectorCommand::hold(1.0))?;
        steps += 1;
    }
    // Back the fingers off along the optical axis, out from around what was released (lifting
    // straight up can carry it along on a finger), or failing that move up; an arm that can do
    // neither stays (the object is out of the hand).
    let up = robot.observe()?.world_from_camera.rotation.inverse() * Vector3::new(0.0, 0.0, config.retract_m);
    for away in [Vector3::new(0.0, 0.0, -config.retract_m), up] {
        let command = EndEffectorCommand {
            camera_from_target_camera: Isometry3::from_parts(
                Translation3::from(away),
                nalgebra::UnitQuaternion::identity(),
            ),
            gripper: 1.0,
        };
        match robot.command_end_effector(&command) {
            Ok(()) => {
                steps += 1;
                break;
            }
            Err(capstan_robots::Error::Unreachable { .. }) => {}
            Err(e) => return Err(e.into()),
        }
    }
    Ok(DropReport {
        steps,
        reached_release_pose: reached,
        released_at_m: [released_at.x, released_at.y, released_at.z],
    })
}

#[cfg(test)]
mod tests {
    use capstan_robots::{CameraIntrinsics, DepthConvention, DepthImage, Image};
    use nalgebra::UnitQuaternion;

    use super::*;

    /// The wrist camera 0.45 m straight above a surface at z = 0; what is held shows as a
    /// 30 px square at 0.2 m around pixel (`held_u`, 112), or not at all.
    fn looking_down(held_u: Option<u32>) -> Observation {
        let (w, h) = (224u32, 224u32);
        let depth: Vec<f32> = (0..h)
            .flat_map(|v| (0..w).map(move |u| (u, v)))
            .map(|(u, v)| match held_u {
                Some(c) if u.abs_diff(c) < 15 && v.abs_diff(112) < 15 => 0.2,
                _ => 0.45,
            })
            .collect();
        straight_down(depth, 0.45)
    }

    /// A 224 x 224 observation with `depth` (row by row) from a camera `height_m` straight
    /// above the world origin, camera x along world x.
    fn straight_down(depth: Vec<f32>, height_m: f64) -> Observation {
        let (w, h) = (224u32, 224u32);
        let rgb = Image::from_vec(w, h, vec![0; (w * h * 3) as usize]).unwrap();
        let down = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        Observation::new(
            rgb,
            DepthImage { depth_m: Image::from_vec(w, h, depth).unwrap(), convention: DepthConvention::ZDepth },
            CameraIntrinsics::iphone_resized(w, h),
            Isometry3::from_parts(Translation3::new(0.0, 0.0, height_m), down),
            0.0,
            0.0,
        )
    }

    /// The camera 1.2 m straight above a bin at the world origin (opening 0.26 m square, rim
    /// 12 mm wide at 0.33 m), on a floor at 0, beside a table top at 0.72 m for x < -0.2 m. Pixels
    /// for which `seen` is false show what the hand holds, 0.2 m away.
    fn over_a_bin(seen: &dyn Fn(u32, u32) -> bool) -> Observation {
        let (w, h) = (224u32, 224u32);
        let k = CameraIntrinsics::iphone_resized(w, h);
        // Each surface: its height and where it is (world x, y).
        type Outline<'a> = &'a dyn Fn(f64, f64) -> bool;
        let surfaces: [(f64, Outline<'_>); 3] = [
            (0.72, &|x, _| x < -0.2),
            (0.33, &|x: f64, y: f64| x.abs().max(y.abs()) > 0.13 && x.abs().max(y.abs()) < 0.142),
            (0.0, &|_, _| true),
        ];
        let depth: Vec<f32> = (0..h)
            .flat_map(|v| (0..w).map(move |u| (u, v)))
            .map(|(u, v)| {
                if !seen(u, v) {
                    return 0.2;
                }
                let (xr, yr) = ((f64::from(u) + 0.5 - k.cx) / k.fx, (f64::from(v) + 0.5 - k.cy) / k.fy);
                let (z, _) = surfaces
                    .iter()
                    .find(|(z, on)| on((1.2 - z) * xr, -(1.2 - z) * yr))
                    .expect("the floor is everywhere");
                #[allow(clippy::cast_possible_truncation)]
                let d = (1.2 - z) as f32;
                d
            })
            .collect();
        straight_down(depth, 1.2)
    }

    /// The pixel that shows world point `p` in [`over_a_bin`]'s view.
    fn pixel_of(p: Point3<f64>) -> Pixel {
        let k = CameraIntrinsics::iphone_resized(224, 224);
        k.project(&Point3::new(p.x, -p.y, 1.2 - p.z)).unwrap()
    }

    #[test]
    fn a_bins_opening_is_the_middle_of_its_rim_below_the_maps_height_and_a_sliver_is_not_enough() {
        let everything = over_a_bin(&|_, _| true);
        // Pointed at the floor inside, near the far wall: the opening is the rim's middle.
        let opening = container_opening(&everything, pixel_of(Point3::new(0.02, 0.1, 0.0)), 0.25, 0.39).unwrap();
        assert!(opening.xy().coords.norm() < 0.01 && (opening.z - 0.33).abs() < 0.005, "{opening}");
        // Pointed at the rim by the table, the table top (0.39 m above the rim) is not the rim,
        // as the map's height of the rim says ...
        let on_rim = pixel_of(Point3::new(-0.136, 0.0, 0.33));
        let opening = container_opening(&everything, on_rim, 0.25, 0.39).unwrap();
        assert!(opening.xy().coords.norm() < 0.01 && (opening.z - 0.33).abs() < 0.005, "{opening}");
        // ... where without it the table's edge is taken for the rim, and the rim is not found.
        let unbounded = container_opening(&everything, on_rim, 0.25, f64::INFINITY);
        assert!(unbounded.as_ref().map_or(true, |p| (p.z - 0.33).abs() > 0.1), "{unbounded:?}");
        // What the hand holds hides all but the rim's right side: too little to find the middle.
        let right_side = pixel_of(Point3::new(0.136, 0.0, 0.33));
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
        let from_u = right_side.u as u32 - 3;
        let sliver = over_a_bin(&|u, _| u >= from_u);
        let err = container_opening(&sliver, right_side, 0.25, 0.39).unwrap_err();
        assert!(matches!(err, SkillError::BadContact(_)), "{err}");
    }

    #[test]
    fn what_the_hand_holds_is_seen_where_it_hangs_and_the_surface_is_left_out() {
        let k = CameraIntrinsics::iphone_resized(224, 224);
        // 50 px right of the centre at 0.2 m: 0.2 * 50 / fx to the camera's right, which looking
        // straight down is world +x; the top of what is held is 0.25 m above the surface.
        let held = held_centre_seen(&looking_down(Some(162)), 0.0).unwrap();
        let expected_x = 0.2 * (162.0 + 0.5 - k.cx) / k.fx;
        assert!((held.x - expected_x).abs() < 0.005, "{held}");
        assert!(held.y.abs() < 0.005 && (held.z - 0.25).abs() < 0.005, "{held}");
        // Nothing held: only the surface shows, and that is not a sighting.
        assert_eq!(held_centre_seen(&looking_down(None), 0.0), None);
        // Seen over a surface as high as what is held, it is the surface.
        assert_eq!(held_centre_seen(&looking_down(Some(162)), 0.24), None);
    }
}
