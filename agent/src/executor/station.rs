//! The Stretch's way of working a station: where the base stands at a place (standoffs, the
//! stations along a front, others when the way is blocked), the views it looks for things from,
//! how the arm and base move without sweeping an open door, how it backs off a handle, and how it
//! finds and closes a door it opened; with the tuning constants of all of it. The generic loop (go there, look, point, run,
//! verify, retry) is in the parent module; a robot of another shape would replace this one.

use capstan_robots::map::BaseFootprint;
use capstan_robots::map::{MapPart, MapPlace, PlaceKind};
use capstan_robots::{Pixel, look_at};
use capstan_skills::grasp::top_down_camera_pose;
use capstan_skills::motion::{ArmSpeed, move_camera_at, move_camera_to};
use capstan_skills::move_base::{KeepHandHeading, MoveBaseConfig, MoveBaseOutcome, run_move_base};
use capstan_skills::runner::CapTask;
use capstan_skills::{DropConfig, container_opening, release_point, run_drop};
use nalgebra::{Isometry3, Point3, Vector3};

use super::{AttemptSpec, Executor, ReasonCode, ToolResult};

/// Where a drop released what it held, and the frame that point was found in.
pub(super) type Released = (Point3<f64>, capstan_robots::Observation);

/// How far above a cabinet's door row the camera passes between views, m (the fingers hang 4 cm
/// below the optical axis).
pub(super) const TRANSIT_CLEARANCE_M: f64 = 0.2;
/// The camera's least distance from the base towards the arm's side, with margin, m (0.24 m
/// with the arm retracted and the wrist straight).
pub(super) const MIN_CAMERA_REACH_M: f64 = 0.3;
/// How far around the pointed point a container's rim is looked for, m (bins are up to 0.4 m
/// across).
pub(super) const CONTAINER_SEARCH_M: f64 = 0.25;
/// Something seen further than this outside a table's or counter's footprint is not on it, m.
pub(super) const MAX_OFF_PLACE_M: f64 = 0.5;
/// How far above the map's height of a container's rim its rim may be seen, m: the map's error
/// and more.
pub(super) const RIM_ABOVE_MAP_M: f64 = 0.06;
/// How far from a container's centre the grasp point may let go when it cannot get lower, m
/// (openings are at least 0.24 m across).
pub(super) const OVER_OPENING_M: f64 = 0.06;
/// Shallowest a release point on a surface lies behind its front edge, m: a tall object (the
/// coffee bag) let go 12 cm in can topple over the edge (coffee seed 44).
pub(super) const MIN_RELEASE_DEPTH_M: f64 = 0.18;
/// Deepest a release point on a surface lies behind its front edge, m.
pub(super) const MAX_RELEASE_DEPTH_M: f64 = 0.22;
/// How many times a Pick looks for its object again after an attempt lost sight of it.
pub(super) const MAX_PICK_LOOKS: usize = 3;
/// Where along the front the base stands instead when the way to a place's station is
/// blocked, m, in order of preference.
pub(super) const BLOCKED_STATION_SHIFTS_M: [f64; 2] = [0.25, -0.25];
/// Holding something, the base does not re-station for a drop when it is this close already, m.
pub(super) const HOLDING_STATION_TOLERANCE_M: f64 = 0.25;
/// The camera's least distance from the base towards the arm's side with the arm retracted,
/// with 2 cm of margin, m.
pub(super) const SHORTEST_CAMERA_REACH_M: f64 = 0.26;
/// How far from a cabinet's front the base backs away to with something held, m: clear of a
/// door open wide (up to 0.6 m out) with the arm tucked in.
pub(super) const CABINET_EXIT_STANDOFF_M: f64 = 1.0;
/// How far above a place's working height the camera carries an object there, m: the object
/// hangs up to 0.27 m below the camera with the wrist pitched down.
pub(super) const CARRY_ABOVE_PLACE_M: f64 = 0.32;
/// Closest the base stands to a surface's front to reach a target at its back, m: its side
/// (0.17 m from its centre) stays 7 cm off the front.
pub(super) const MIN_REACHING_STANDOFF_M: f64 = 0.24;
/// Step of the search for how far short of a target the arm's reach ends, m.
const REACH_PROBE_STEP_M: f64 = 0.01;
/// Steps of that search: standing up to 15 cm closer is tried.
const REACH_PROBES: usize = 15;
/// How far behind the point seen on an object's top its grasp may lie, m (half the depth of
/// the largest objects).
const GRASP_BEHIND_POINT_M: f64 = 0.04;
/// Reach kept in hand when the base stands closer for a target, m.
const REACH_MARGIN_M: f64 = 0.02;
/// How far the open hand rises after a failed grasp before going to the next start, m: the
/// fingertips end 8.5 cm over the grasp point, above the top of what they reached round.
pub(super) const FAILED_GRASP_RISE_M: f64 = 0.1;
/// How far the open hand draws back towards the base after a release, m.
pub(super) const RELEASE_WITHDRAW_M: f64 = 0.12;
/// How much lower than planned a view may be taken from, m, in order of preference.
pub(super) const VIEW_LOWERINGS_M: [f64; 3] = [0.0, 0.1, 0.2];
/// How much lower a Pick's start may go for a tall object, m, in order of preference.
pub(super) const START_LOWERINGS_M: [f64; 4] = [0.0, 0.08, 0.16, 0.24];
/// Lowest a table Pick's start goes above the pointed point, m.
pub(super) const MIN_START_ABOVE_M: f64 = 0.03;
/// Room the arm needs above a Pick's start (the perturbed starts and the approach), m.
pub(super) const START_HEADROOM_M: f64 = 0.06;
/// Standoff changes for the attempts at a drop, m: as planned, then further back, then closer.
pub(super) const DROP_STANDOFF_SHIFTS_M: [f64; 3] = [0.0, 0.08, -0.06];
/// How far a Close start may turn from square to the door towards the robot, rad, in order of
/// preference.
pub(super) const CLOSE_START_TURNS_RAD: [f64; 3] = [0.0, 0.3, 0.6];
/// How far out from an open door's face a Close starts, m, in order of preference.
pub(super) const CLOSE_START_BACK_M: [f64; 2] = [0.37, 0.3];
/// How far above the handle a Close starts, m, in order of preference.
pub(super) const CLOSE_START_UP_M: [f64; 2] = [0.05, 0.15];
/// Farthest a sighting of an open door's handle may be from its arc, m (the map's error and
/// the handle's standoff from the face included).
pub(super) const ARC_TOLERANCE_M: f64 = 0.12;
/// Farthest a sighting from the views further back may be from the arc, m, at the height the
/// handle was seen closed: drift between Open and Close can draw the arc's radius a quarter of a
/// metre off.
pub(super) const WIDE_ARC_TOLERANCE_M: f64 = 0.3;
/// Opening angles at which an open door's handle is looked for when the hand's last hold on it
/// is not known, rad, in order of preference.
pub(super) const ARC_SEARCH_ANGLES_RAD: [f64; 7] = [1.57, 1.9, 1.25, 0.95, 0.6, 0.3, 0.1];
/// Standoff changes for a Close's station when no start is within reach, m.
pub(super) const CLOSE_STANDOFF_SHIFTS_M: [f64; 3] = [0.0, 0.1, -0.08];
/// View stations along the front from which an open door's handle is looked for.
pub(super) const CLOSE_VIEW_STATIONS: usize = 3;
/// Where the base stands to find an open door's handle, m from the front.
pub(super) const OPEN_DOOR_STANDOFF_M: f64 = 0.9;
/// How far from an open door's outer face the camera looks for its handle, m.
pub(super) const OPEN_DOOR_VIEW_M: f64 = 0.35;
/// How far back the camera looks from when no view at [`OPEN_DOOR_VIEW_M`] showed the handle,
/// m: the arc drawn from the map and the handle's closed sighting can be off by a decimetre
/// after the base's odometry drifted between Open and Close, and a door swung wider than the
/// arc says then puts its handle beside a close view's camera or behind it.
pub(super) const OPEN_DOOR_WIDE_VIEW_M: f64 = 0.7;
/// Views further than this to the hinge side of an open door are left out, m.
pub(super) const HINGE_SIDE_VIEW_M: f64 = 0.05;
/// How much closer the lean-in views into a cabinet are than its other views, m.
pub(super) const LEAN_IN_M: f64 = 0.2;
/// How far along the front the lean-in views look from, m.
pub(super) const LEAN_SHIFT_M: f64 = 0.32;
/// Below this aperture (0 closed, 1 open) a hand meant to hold something holds nothing: closing
/// on nothing leaves the pads touching (0). A bowl held by its 4 mm wall leaves 0.04, and one
/// pinched at its rim can leave under 0.015 (clear_table seed 5: a held bowl was called slipped
/// out at 0.015; the gripper verifier's 0.05 for Pick would call both empty).
pub(super) const EMPTY_HAND_APERTURE: f64 = 0.005;
/// How far along the front the side views look from, m.
pub(super) const VIEW_SHIFT_M: f64 = 0.2;
/// Into an open drawer the camera looks from above: this far out from the point looked at, m,
pub(super) const DRAWER_VIEW_OUT_M: f64 = 0.3;
/// and this far above it, m (between the drawer's front and back walls).
pub(super) const DRAWER_VIEW_UP_M: f64 = 0.42;
/// What an open drawer holds is looked for this far out from the closed front (a drawer opens
/// by 0.2 to 0.4 m, and what stands in it stands in its middle), m,
pub(super) const DRAWER_LOOK_OUT_M: f64 = 0.12;
/// and this far above its opening's bottom, m.
pub(super) const DRAWER_LOOK_UP_M: f64 = 0.06;
/// Distance of the base from a cabinet's front for picking inside it, m: closer than where it
/// looks and opens from (0.85 m, room for the door to swing), so that the arm reaches over what it
/// picks with the wrist pitched down (10/10 coffee picks at 0.44 m, 4/10 at 0.5 m, 5/10 at 0.4 m).
pub(super) const CABINET_PICK_STANDOFF_M: f64 = 0.44;

impl Executor {
    /// Drives to a place's station if the base is not there: first the arm pulls back out of
    /// whatever it reached into and rises, holding the gripper as it is.
    pub(super) fn go_to(&mut self, place: &MapPlace) -> std::result::Result<(), (ReasonCode, String)> {
        if self.at_place.as_deref() == Some(place.name.as_str()) {
            return Ok(());
        }
        // Something on the floor (a dropped object) in front of the station: stand further
        // along the front instead, where the base's translation still covers the place.
        let mut result = self.drive_to(place, &place.world_from_station());
        for along_m in BLOCKED_STATION_SHIFTS_M {
            match result {
                Err((ReasonCode::Blocked, _)) => {
                    result = self.drive_to(place, &place.work_station(along_m, place.standoff_m));
                }
                _ => break,
            }
        }
        result
    }

    /// Drives to a base pose at a place (arm pulled back and raised first), unless already there.
    pub(super) fn drive_to(
        &mut self,
        place: &MapPlace,
        goal: &Isometry3<f64>,
    ) -> std::result::Result<(), (ReasonCode, String)> {
        if let Ok(here) = self.world.robot().world_from_base()
            && (here.translation.vector - goal.translation.vector).norm() < 0.03
            && here.rotation.angle_to(&goal.rotation) < 0.05
        {
            self.at_place = Some(place.name.clone());
            return Ok(());
        }
        let gripper = self.world.proprioception().commanded_gripper;
        // Stow the arm (risen and tucked in) before every drive, even straight along an open
        // front (from a counter to the bin beside it): a held object carried out over the
        // counter swept the bottles standing between it and the bin off the edge.
        let reached_into =
            self.at_place.as_deref().and_then(|p| self.map.place(p)).is_none_or(|p| p.kind == PlaceKind::Cabinet);
        self.stow_for_driving(place, reached_into, gripper)?;
        self.run_base(goal).inspect_err(|_| self.at_place = None)?;
        self.at_place = Some(place.name.clone());
        Ok(())
    }

    /// Gets the arm ready to drive to `place`: tucked in and raised (with something held, high
    /// enough to arrive over the place's top), and out of a cabinet, backed away from its front.
    /// Out of a cabinet the arm pulls back before it rises (a shelf is above it); over an open
    /// top or an open drawer it rises first, so that what it holds passes over what stands
    /// between it and the front (a drawer's own front stands higher than its floor), and with
    /// something held pulls back all the way, out past the front edge.
    pub(super) fn stow_for_driving(
        &mut self,
        place: &MapPlace,
        reached_into: bool,
        gripper: f64,
    ) -> std::result::Result<(), (ReasonCode, String)> {
        let keep_m = if self.holding.is_some() { SHORTEST_CAMERA_REACH_M } else { MIN_CAMERA_REACH_M + 0.05 };
        let over_open_drawer =
            self.at_place.as_deref().and_then(|p| self.map.place(p)).is_some_and(|p| self.has_open_drawer(p));
        if reached_into && !over_open_drawer {
            self.tuck_arm(keep_m, gripper);
            self.raise_for_driving(place, gripper);
        } else {
            self.raise_for_driving(place, gripper);
            self.tuck_arm(keep_m, gripper);
        }
        // Holding something at a cabinet, back away from its front before going anywhere: a
        // drive along the front would carry the object into the open door.
        if reached_into
            && self.holding.is_some()
            && let Some(at) = self.at_place.as_deref().and_then(|p| self.map.place(p)).cloned()
            && let Ok(here) = self.world.robot().world_from_base()
        {
            let along_m = at.along_m(&Point3::from(here.translation.vector));
            let standoff_m = at.out_m(&Point3::from(here.translation.vector));
            if standoff_m < CABINET_EXIT_STANDOFF_M - 0.05 {
                let exit = at.work_station(along_m, CABINET_EXIT_STANDOFF_M);
                self.run_base(&exit).inspect_err(|_| self.at_place = None)?;
            }
        }
        Ok(())
    }

    /// Pulls the arm in until the camera is `keep_m` from the base towards the arm's side.
    fn tuck_arm(&mut self, keep_m: f64, gripper: f64) {
        let here = self.world.proprioception().world_from_camera;
        if let Ok(base) = self.world.robot().world_from_base() {
            let arm_out = base.rotation * -Vector3::y();
            let reach_m = (here.translation.vector - base.translation.vector).dot(&arm_out);
            let mut carry = here;
            carry.translation.vector -= arm_out * (reach_m - keep_m).max(0.0);
            self.move_camera(&carry, gripper, 20);
        }
    }

    /// Raises the camera 10 cm, and with something held going to an open top, high enough that
    /// the object arrives over it, not under its edge.
    fn raise_for_driving(&mut self, place: &MapPlace, gripper: f64) {
        let mut raised = self.world.proprioception().world_from_camera;
        raised.translation.vector.z += 0.1;
        if self.holding.is_some() && place.kind != PlaceKind::Cabinet {
            raised.translation.vector.z = raised.translation.z.max(place.look_at_world().z + CARRY_ABOVE_PLACE_M);
        }
        self.move_camera(&raised, gripper, 16);
    }

    /// Drives the base to `goal` with MoveBase (slower when holding something). In front of a
    /// door this executor left open, the base first turns so that the arm, out to its side,
    /// points to the door's free side while it drives: turning the other way would sweep the
    /// arm through the door and swing it shut.
    pub(super) fn run_base(&mut self, goal: &Isometry3<f64>) -> std::result::Result<(), (ReasonCode, String)> {
        if let Some(place) = self.at_place.as_deref().and_then(|p| self.map.place(p)).cloned()
            && let Some(free) = self.open_door_free_side(&place)
            && let Ok(here) = self.world.robot().world_from_base()
        {
            let to_goal = goal.translation.vector - here.translation.vector;
            let to_goal = Vector3::new(to_goal.x, to_goal.y, 0.0);
            // Only a drive with a part towards or away from the front turns the arm round.
            if to_goal.norm() > 0.05 && to_goal.normalize().dot(&place.towards_robot()).abs() > 0.3 {
                let free_dir = place.along() * free;
                // The base drives along its x, the arm out along its -y: of the two headings
                // along the way (forwards or backwards), the one with the arm to the free side.
                let forward = to_goal.normalize();
                let arm_of = |x: Vector3<f64>| Vector3::z().cross(&x) * -1.0;
                let x = if arm_of(forward).dot(&free_dir) >= 0.0 { forward } else { -forward };
                let heading = nalgebra::UnitQuaternion::from_axis_angle(&Vector3::z_axis(), x.y.atan2(x.x));
                let turned = Isometry3::from_parts(here.translation, heading);
                self.run_base_directly(&turned)?;
            }
        }
        self.run_base_directly(goal)
    }

    /// Drives the base to `goal` with MoveBase as it plans the way.
    fn run_base_directly(&mut self, goal: &Isometry3<f64>) -> std::result::Result<(), (ReasonCode, String)> {
        let obstacles = self.obstacles.obstacles();
        let footprint = BaseFootprint::stretch3();
        let report = if self.holding.is_some() {
            // Carrying, the wrist takes back the base's turns: a held object turned about
            // creeps out of the fingers.
            let world_from_camera = self.world.proprioception().world_from_camera;
            let mut keeping = KeepHandHeading::new(self.world.robot(), &world_from_camera, 0.0);
            run_move_base(&mut keeping, goal, &footprint, &obstacles, &MoveBaseConfig::carrying(), &self.cancel)
        } else {
            run_move_base(self.world.robot(), goal, &footprint, &obstacles, &MoveBaseConfig::default(), &self.cancel)
        }
        .map_err(|e| (ReasonCode::RobotError, e.to_string()))?;
        match report.outcome {
            MoveBaseOutcome::Reached => Ok(()),
            MoveBaseOutcome::Cancelled => Err((ReasonCode::Stopped, "stopped while driving".into())),
            MoveBaseOutcome::Blocked { obstacle } | MoveBaseOutcome::GoalInCollision { obstacle } => {
                Err((ReasonCode::Blocked, format!("the way is blocked by the {obstacle}")))
            }
            other => Err((ReasonCode::Blocked, format!("could not drive there: {other:?}"))),
        }
    }

    /// Camera poses from which to look for things at a place: from `first_shift_m` along the
    /// front (past an open door: from its free side), straight at it, from either side, then
    /// turned to either side (an open door swings out of the straight view), and into a cabinet
    /// leaning in from either side, the free side first. `base_out_m` is how far the base stands out from the point looked at: the camera keeps
    /// the telescoping arm's shortest reach from it.
    pub(super) fn views(
        place: &MapPlace,
        look_at_world: &Point3<f64>,
        first_shift_m: f64,
        base_out_m: f64,
        into_open_drawer: bool,
    ) -> Vec<Isometry3<f64>> {
        let (dist, up): (f64, f64) = match place.kind {
            // Down between an open drawer's walls: from the front its contents hide behind it.
            PlaceKind::Cabinet if into_open_drawer => (DRAWER_VIEW_OUT_M, DRAWER_VIEW_UP_M),
            PlaceKind::Cabinet => (0.55, 0.12),
            PlaceKind::Surface => (0.4, 0.32),
            PlaceKind::Container => (0.35, 0.35),
        };
        let dist = dist.min(base_out_m - MIN_CAMERA_REACH_M);
        let side = place.along();
        let eye = look_at_world + place.towards_robot() * dist + Vector3::z() * up;
        let shifted = |s: f64| look_at(&(eye + side * s), &(look_at_world + side * (s / 2.0)));
        let mut views = Vec::new();
        if first_shift_m != 0.0 {
            views.push(shifted(first_shift_m));
        }
        views.push(look_at(&eye, look_at_world));
        for s in [VIEW_SHIFT_M, -VIEW_SHIFT_M] {
            if s != first_shift_m {
                views.push(shifted(s));
            }
        }
        for s in [0.3, -0.3] {
            views.push(look_at(&eye, &(look_at_world + side * s)));
        }
        // Into a cabinet, lean in from further to either side (the free side first): a door
        // open part way hides the compartment from the front.
        if place.kind == PlaceKind::Cabinet && !into_open_drawer {
            let lean = look_at_world + place.towards_robot() * (dist - LEAN_IN_M).max(0.2) + Vector3::z() * up;
            let first = if first_shift_m == 0.0 { 1.0 } else { first_shift_m.signum() };
            for s in [LEAN_SHIFT_M * first, -LEAN_SHIFT_M * first] {
                views.push(look_at(&(lean + side * s), &(look_at_world + side * (s / 3.0))));
            }
        }
        views
    }

    /// The free side (+1 or -1 along the front) of a door at `place` that this executor opened
    /// and has not closed again: the other side is behind the open door.
    pub(super) fn open_door_free_side(&self, place: &MapPlace) -> Option<f64> {
        self.opened_at(place)
            .filter(|(part, _)| part.is_door())
            .map(|(_, handle)| place.along_m(handle))
            .find(|a| a.abs() > 0.02)
            .map(f64::signum)
    }

    /// The doors and drawers at `place` this executor opened and has not closed, first opened
    /// first, each with where its handle was seen closed.
    fn opened_at<'s>(
        &'s self,
        place: &'s MapPlace,
    ) -> impl DoubleEndedIterator<Item = (&'s MapPart, &'s Point3<f64>)> + 's {
        self.closed_handles.iter().filter_map(move |(name, handle)| {
            self.map.part(name).filter(|part| part.place == place.name).map(|part| (part, handle))
        })
    }

    /// The drawer at `place` this executor opened last and has not closed, with where its handle
    /// was seen closed.
    fn open_drawer<'s>(&'s self, place: &'s MapPlace) -> Option<(&'s MapPart, &'s Point3<f64>)> {
        self.opened_at(place).rev().find(|(part, _)| !part.is_door())
    }

    /// Whether a drawer this executor opened at `place` still stands open: what is stored there
    /// lies in it, below the hand, as on a surface.
    pub(super) fn has_open_drawer(&self, place: &MapPlace) -> bool {
        self.open_drawer(place).is_some()
    }

    /// Where in the world to look for what is stored at `place`: inside the drawer this executor
    /// opened there and has not closed (out from the front and low in it), else the map's point.
    pub(super) fn look_point(&self, place: &MapPlace) -> Point3<f64> {
        match self.open_drawer(place) {
            Some((part, handle)) => {
                let mut p = handle + place.towards_robot() * DRAWER_LOOK_OUT_M;
                p.z = part.bottom_height_m + DRAWER_LOOK_UP_M;
                p
            }
            None => place.look_at_world(),
        }
    }

    /// Where to look from first at a place, m along its front: at a cabinet whose door was
    /// opened, from the door's free side (the handle's side), where the open door hides nothing.
    pub(super) fn first_view_shift_m(&self, place: &MapPlace) -> f64 {
        match (place.kind, self.closed_handles.last().map(|(_, p)| place.along_m(p))) {
            (PlaceKind::Cabinet, Some(a)) if a.abs() > 0.02 => VIEW_SHIFT_M.copysign(a),
            _ => 0.0,
        }
    }

    /// Moves the camera towards `goal` in at most `free_steps` steps of free motion, or slowly
    /// (with the steps that takes) while something is held. Best effort: a pose the arm cannot
    /// reach leaves it where it got to, and the next step's checks decide.
    pub(super) fn move_camera(&mut self, goal: &Isometry3<f64>, gripper: f64, free_steps: usize) {
        let (speed, steps) = if self.holding.is_some() {
            let ratio = (ArmSpeed::FREE.step_m / ArmSpeed::CARRYING.step_m)
                .max(ArmSpeed::FREE.step_rad / ArmSpeed::CARRYING.step_rad);
            #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
            let steps = (free_steps as f64 * ratio).ceil() as usize;
            (ArmSpeed::CARRYING, steps)
        } else {
            (ArmSpeed::FREE, free_steps)
        };
        let _ = move_camera_at(self.world.robot(), goal, gripper, steps, speed, &self.cancel);
    }

    /// Moves the camera to `goal` at a place. In front of a cabinet the way goes over the top of
    /// its door row: an open door stands out from the front, and a straight line from the handle
    /// to a view would sweep it shut.
    pub(super) fn transit(&mut self, place: &MapPlace, goal: &Isometry3<f64>, gripper: f64) {
        let from = self.world.proprioception().world_from_camera.translation.vector;
        self.transit_cartesian(place, goal, gripper);
        // An arm that could not even start along the straight way (a wrist at its limits after a
        // drop) goes to the pose in joint space, the joints for it being known; with nothing
        // held, as a hand moved that way swings what it carries.
        let here = self.world.proprioception().world_from_camera.translation.vector;
        if self.holding.is_none() && (here - from).norm() < 0.01 && (here - goal.translation.vector).norm() > 0.02 {
            let _ = self.world.robot().home();
        }
    }

    /// [`Self::transit`]'s straight moves.
    fn transit_cartesian(&mut self, place: &MapPlace, goal: &Isometry3<f64>, gripper: f64) {
        // Over the lowest row of fronts (the door's).
        let lowest_top_m = self.map.parts_of(&place.name).map(|p| p.top_height_m).reduce(f64::min);
        let safe_z = match place.kind {
            PlaceKind::Cabinet => lowest_top_m.map(|t| t + TRANSIT_CLEARANCE_M),
            _ => None,
        };
        if let Some(z) = safe_z {
            let mut up = self.world.proprioception().world_from_camera;
            if up.translation.z < z {
                up.translation.z = z;
                self.move_camera(&up, gripper, 24);
            }
            // Across at the height the lift got to: aiming higher than it reaches would fail
            // every step across, and the way down would then cut through the door.
            let reached_z = self.world.proprioception().world_from_camera.translation.z.min(z);
            let mut over = *goal;
            over.translation.z = over.translation.z.max(reached_z);
            self.move_camera(&over, gripper, 24);
        }
        self.move_camera(goal, gripper, 24);
    }

    /// Opens the hand where it is, for `steps` action steps (best effort: a robot that fails
    /// shows it at the next motion).
    fn open_hand(&mut self, steps: usize) {
        for _ in 0..steps {
            let _ = self.world.robot().command_gripper(1.0);
        }
    }

    /// After a failed grasp, opens the hand where it is and rises straight up out of what it
    /// reached round: the way to the next start, taken low with the fingers still round the
    /// object, dragged it along (balls pulled off the counter's edge).
    pub(super) fn let_go_upwards(&mut self) {
        self.open_hand(3);
        let mut up = self.world.proprioception().world_from_camera;
        up.translation.vector.z += FAILED_GRASP_RISE_M;
        let _ = move_camera_to(self.world.robot(), &up, 1.0, 8, &self.cancel);
    }

    /// Lets go of a handle and backs away from the front it was on, along the optical axis and
    /// then towards the robot as far as the arm goes, so that the next motion does not sweep the
    /// door or drawer back.
    pub(super) fn back_off(&mut self, place: &MapPlace) {
        self.open_hand(3);
        let back = self.world.proprioception().world_from_camera * Isometry3::translation(0.0, 0.0, -0.15);
        let _ = move_camera_to(self.world.robot(), &back, 1.0, 10, &self.cancel);
        let mut away = self.world.proprioception().world_from_camera;
        let out_m = place.out_m(&Point3::from(away.translation.vector));
        let base_out_m = self.world.robot().world_from_base().map(|b| place.out_m(&Point3::from(b.translation.vector)));
        let reachable_out_m = base_out_m.map_or(out_m, |b| b - MIN_CAMERA_REACH_M);
        if reachable_out_m > out_m {
            away.translation.vector += place.towards_robot() * (reachable_out_m - out_m);
            let _ = move_camera_to(self.world.robot(), &away, 1.0, 16, &self.cancel);
        }
    }

    /// Goes to the place and looks for `target` from its views; returns the pixel and the
    /// observation it was found in.
    /// `work_span` gives, for the point found, the span along the front the arm will work over
    /// (start, end, in metres along the front): the base then stands `standoff_m` from the front
    /// with the span centred on it, where the base's own translation covers it.
    pub(super) fn find(
        &mut self,
        place: &MapPlace,
        target: &str,
        gripper: f64,
        work_span: &dyn Fn(f64) -> (f64, f64),
        standoff_m: f64,
    ) -> std::result::Result<(capstan_robots::Observation, Pixel), (ReasonCode, String)> {
        self.go_to(place)?;
        let (obs, px) = self.look_for(place, &self.look_point(place), target, gripper)?;
        // Stand where the arm works best for what was found, and look again from there.
        let Some(p) = Self::point_world(&obs, px) else { return Ok((obs, px)) };
        // Knocked off a table and rolled away (clear_table seed 1027: a bottle 3.8 m off across
        // the floor), it is not at the table any more, and the station for it would be far out
        // along the front, where no view of the table is in the arm's reach. (A cabinet's open
        // door or drawer stands out of its footprint by design.)
        let off_m = place.obstacle().distance_m(&p.xy());
        if place.kind == PlaceKind::Surface && off_m > MAX_OFF_PLACE_M {
            return Err((
                ReasonCode::NotVisible,
                format!("the {target} was seen {off_m:.2} m off the {}: it is no longer there", place.name),
            ));
        }
        let (a, b) = work_span(place.along_m(&p));
        let mid = (a + b) / 2.0;
        let standoff_m = if place.kind == PlaceKind::Surface && self.holding.is_none() {
            self.standoff_reaching(place, &p, standoff_m)
        } else {
            standoff_m
        };
        let station = place.work_station(mid, standoff_m);
        if self.holding.is_some()
            && let Ok(here) = self.world.robot().world_from_base()
            && (here.translation.vector - station.translation.vector).norm() < HOLDING_STATION_TOLERANCE_M
            && here.rotation.angle_to(&station.rotation) < 0.1
        {
            // Close enough to release from: the base's own translation covers the rest.
            return Ok((obs, px));
        }
        match self.drive_to(place, &station) {
            // The way to the better station blocked: work from where the base stopped, short of
            // the obstacle, and near enough that the base's own translation covers the rest.
            Err((ReasonCode::Blocked, _)) => {
                self.at_place = Some(place.name.clone());
                return Ok((obs, px));
            }
            other => other?,
        }
        // Look at what was found, but never from lower than over the place's working height (a
        // point on a bin's floor is seen over its rim).
        let mut again = p;
        if place.kind != PlaceKind::Cabinet {
            again.z = again.z.max(place.look_at_world().z);
        }
        // Closer in, the views may all be out of the arm's reach or hidden by the front (a
        // cabinet's drawer row over its opening): then what was seen before the drive stands.
        // The drive was short, so odometry moved the world point by millimetres, and every
        // attempt points again from its own start.
        match self.look_for(place, &again, target, gripper) {
            Err((ReasonCode::NotVisible, _)) => Ok((obs, px)),
            other => other,
        }
    }

    /// The standoff from which a top-down grasp at `p` (a point on a surface) is in the arm's
    /// reach: `standoff_m`, or closer by as much as the reach falls short of it from where the
    /// base stands now, and a margin. At the back of a table the hand stopped 2 cm short of the
    /// object and 7 cm above it, the descent refused, and closed on nothing ten times.
    fn standoff_reaching(&mut self, place: &MapPlace, p: &Point3<f64>, standoff_m: f64) -> f64 {
        let Ok(base) = self.world.robot().world_from_base() else { return standoff_m };
        let (along, towards) = (place.along(), place.towards_robot());
        // Every way the wrist may turn to close across the object.
        let reaches_all = |this: &mut Self, q: Point3<f64>| {
            // The grasp goes to the middle of the object, behind the point seen on its top.
            let q = q - towards * GRASP_BEHIND_POINT_M;
            let grasp = Point3::new(q.x, q.y, (q.z - 0.02).max(place.top_height_m + 0.03));
            [along, -along, towards, -towards]
                .iter()
                .all(|closing| this.reachable(&top_down_camera_pose(&grasp, &Vector3::z(), closing, closing)))
        };
        if reaches_all(self, *p) {
            return standoff_m;
        }
        #[allow(clippy::cast_precision_loss)]
        let short_m =
            (1..=REACH_PROBES).map(|k| k as f64 * REACH_PROBE_STEP_M).find(|d| reaches_all(self, p + towards * *d));
        // Out of reach for another reason (too high): standing closer does not help.
        let Some(short_m) = short_m else { return standoff_m };
        let base_out_m = place.out_m(&Point3::from(base.translation.vector));
        standoff_m.min(base_out_m - short_m - REACH_MARGIN_M).max(MIN_REACHING_STANDOFF_M)
    }

    pub(super) fn look_for(
        &mut self,
        place: &MapPlace,
        look_at_world: &Point3<f64>,
        target: &str,
        gripper: f64,
    ) -> std::result::Result<(capstan_robots::Observation, Pixel), (ReasonCode, String)> {
        // Holding something, point from where the camera already is if the target is in view:
        // every arm motion with an object held by friction risks it.
        if self.holding.is_some() {
            let obs = self.observe().map_err(|e| (ReasonCode::RobotError, e.to_string()))?;
            if let Ok(px) = self.point(&obs, target) {
                return Ok((obs, px));
            }
        }
        self.look_from_views(place, look_at_world, target, gripper, &|_, _| Ok(())).map(|(obs, px, ())| (obs, px))
    }

    /// Looks for `target` from `place`'s views in turn (see [`Self::views`]), with the gripper
    /// at `gripper`, until the pointer finds it in a frame that `usable` makes something of (it
    /// says why not otherwise); returns the frame, the pixel and what `usable` made.
    pub(super) fn look_from_views<T>(
        &mut self,
        place: &MapPlace,
        look_at_world: &Point3<f64>,
        target: &str,
        gripper: f64,
        usable: &dyn Fn(&capstan_robots::Observation, Pixel) -> std::result::Result<T, String>,
    ) -> std::result::Result<(capstan_robots::Observation, Pixel, T), (ReasonCode, String)> {
        let mut last_error = String::new();
        let base_out_m = self.world.robot().world_from_base().map_or(place.standoff_m, |b| {
            place.out_m(&Point3::from(b.translation.vector)) - place.out_m(look_at_world)
        });
        // Holding something over a container, never look from lower than the camera is: what
        // hangs below the fingers would be swept through the table beside it and what stands
        // on it on the way down to the container's view.
        let lowest_z = (self.holding.is_some() && place.kind == PlaceKind::Container)
            .then(|| self.world.proprioception().world_from_camera.translation.z);
        let free_side = self.open_door_free_side(place);
        let into_drawer = self.has_open_drawer(place);
        for view in Self::views(place, look_at_world, self.first_view_shift_m(place), base_out_m, into_drawer) {
            // A view on the hinge side of a door left open is behind it, and the way there
            // sweeps the door shut.
            if let Some(side) = free_side
                && place.along_m(&Point3::from(view.translation.vector)) * side < -HINGE_SIDE_VIEW_M
            {
                continue;
            }
            let view = match lowest_z {
                Some(z) if view.translation.z < z => {
                    let mut eye = Point3::from(view.translation.vector);
                    eye.z = z;
                    look_at(&eye, look_at_world)
                }
                _ => view,
            };
            // Above the lift's reach (a view of a tall object), look from lower at the same point.
            let aim = view * Point3::new(0.0, 0.0, (view.translation.vector - look_at_world.coords).norm());
            let lowered = |by_m: f64| look_at(&(Point3::from(view.translation.vector) - Vector3::z() * by_m), &aim);
            if !VIEW_LOWERINGS_M.iter().any(|by_m| self.world.robot().set_start_pose(&lowered(*by_m)).is_ok()) {
                last_error = "the viewing pose is out of the arm's reach".into();
                continue;
            }
            let goal = self.world.robot().start_pose();
            self.transit(place, &goal, gripper);
            // A straight path the arm cannot follow (a wrist at its limits after a drop): go
            // there in joint space instead, the joints for the view being known.
            let off_m =
                (self.world.proprioception().world_from_camera.translation.vector - goal.translation.vector).norm();
            if off_m > 0.02 && place.kind != PlaceKind::Cabinet && self.holding.is_none() {
                let _ = self.world.robot().home();
            }
            let obs = self.observe().map_err(|e| (ReasonCode::RobotError, e.to_string()))?;
            match self.point(&obs, target).map_err(|e| e.to_string()).and_then(|px| usable(&obs, px).map(|t| (px, t))) {
                Ok((px, t)) => return Ok((obs, px, t)),
                Err(e) => last_error = e,
            }
        }
        Err((ReasonCode::NotVisible, format!("could not see the {target} at the {}: {last_error}", place.name)))
    }

    pub(super) fn point_world(obs: &capstan_robots::Observation, px: Pixel) -> Option<Point3<f64>> {
        capstan_robots::deproject_pixel_robust(&obs.intrinsics, &obs.depth, px, 6, 0.0)
            .ok()
            .map(|(p, _)| obs.world_from_camera * p)
    }

    /// Closes a door this executor opened, one attempt per sighting of its handle. The handle is
    /// looked for on the arc it turns on about the hinge (on the far side from where the handle
    /// was seen closed), from outside the door's outer face: first from where the base stands,
    /// then from view stations along the front. Once it is found, the base stands where its own
    /// translation covers the handle's whole way from there to closed, and the Close skill
    /// pushes it shut in one call. A failed attempt (the door left part open) looks for the
    /// handle again where it now is.
    pub(super) fn close_open_door(
        &mut self,
        mut r: ToolResult,
        place: &MapPlace,
        handle: &str,
        target: &str,
        closed: &Point3<f64>,
        mut released: Option<Point3<f64>>,
    ) -> ToolResult {
        let arc = DoorArc::new(place, closed);
        let max_attempts = self.config.retry.max_attempts;
        let mut last_error = String::from("no view of the door's arc was within reach");
        let mut next_attempt = 1;
        while next_attempt <= max_attempts {
            let h = match self.find_on_arc(&arc, handle, released.as_ref(), &mut last_error) {
                Ok(Some(h)) => h,
                Ok(None) => break,
                Err((code, msg)) => return r.failed(code, msg),
            };
            let start = match self.close_start(&arc, &h) {
                Ok(start) => start,
                Err((code, msg)) => return r.failed(code, msg),
            };
            let spec = AttemptSpec {
                task: CapTask::Close,
                pointing_target: handle,
                check_target: target,
                start,
                back_off_from: Some(place),
                stop_when_unseen: false,
            };
            // To the start over the door row: the arm's own way there from the last view can
            // cut through the open door and swing it wider.
            self.transit(place, &start, 1.0);
            r = self.attempts(r, &spec, next_attempt..=next_attempt);
            if r.success || r.reason == Some(ReasonCode::Stopped) {
                return r;
            }
            // The push that fell short let go of the handle where the door now stands.
            released = self.last_release.or(released);
            next_attempt = r.attempts.max(next_attempt) + 1;
        }
        if r.attempts == 0 {
            return r
                .failed(ReasonCode::NotVisible, format!("could not see the {handle} on the open door: {last_error}"));
        }
        r
    }

    /// Stands the base for closing the door whose handle is at `h`, and returns the Close's
    /// start: the station is centred on the way from the start to the handle's closed
    /// position, where the base's own translation covers all of it, and far enough out that the
    /// arm reaches the start.
    fn close_start(
        &mut self,
        arc: &DoorArc<'_>,
        h: &Point3<f64>,
    ) -> std::result::Result<Isometry3<f64>, (ReasonCode, String)> {
        let place = arc.place;
        let square = arc.start_for(h, 0.0, CLOSE_START_BACK_M[0], CLOSE_START_UP_M[0]);
        let start_at = Point3::from(square.translation.vector);
        let standoff_m = OPEN_DOOR_STANDOFF_M.max(place.out_m(&start_at) + MIN_CAMERA_REACH_M + 0.05);
        let (from_m, to_m) = (place.along_m(&start_at), place.along_m(&arc.closed));
        // Centred on the way; failing that, nearer the start, where a wide-open door's first
        // push goes along the front.
        let stations = [(from_m + to_m) / 2.0, (3.0 * from_m + to_m) / 4.0]
            .into_iter()
            .flat_map(|along_m| CLOSE_STANDOFF_SHIFTS_M.iter().map(move |shift_m| (along_m, standoff_m + shift_m)));
        for (along_m, standoff_m) in stations {
            self.drive_to(place, &place.work_station(along_m, standoff_m))?;
            // Square to the door's face, or, where the wrist cannot turn that far, turned
            // towards the robot (the policy squares up to the face as it pushes), closer or
            // higher.
            let start = CLOSE_START_BACK_M
                .iter()
                .flat_map(|back| {
                    CLOSE_START_TURNS_RAD
                        .iter()
                        .flat_map(move |turn| CLOSE_START_UP_M.iter().map(move |up| (*back, *turn, *up)))
                })
                .map(|(back, turn, up)| arc.start_for(h, turn, back, up))
                .find(|s| self.reachable(s));
            if let Some(start) = start {
                return Ok(start);
            }
        }
        Ok(square)
    }

    /// Looks for an open door's handle on its arc: from where the base stands, then from each
    /// view station along the front, first from close by and then from further back; at each,
    /// first where the hand let go of it (`released`), then at the opening angles nearest that.
    /// `None` when no view shows it.
    fn find_on_arc(
        &mut self,
        arc: &DoorArc<'_>,
        handle: &str,
        released: Option<&Point3<f64>>,
        last_error: &mut String,
    ) -> std::result::Result<Option<Point3<f64>>, (ReasonCode, String)> {
        let angles = arc.search_angles(released);
        // Where it is now, then stations along the front; for the views from further back, the
        // stations stand back as much further.
        let stations = |view_m: f64| {
            let standoff_m = OPEN_DOOR_STANDOFF_M + view_m - OPEN_DOOR_VIEW_M;
            std::iter::once(None).chain((0..CLOSE_VIEW_STATIONS).map(move |pass| {
                #[allow(clippy::cast_precision_loss)]
                let along = arc.hinge + arc.side * (-0.25 + 0.35 * pass as f64);
                Some(arc.place.work_station(along, standoff_m))
            }))
        };
        let views = [OPEN_DOOR_VIEW_M, OPEN_DOOR_WIDE_VIEW_M]
            .into_iter()
            .flat_map(|view_m| stations(view_m).map(move |station| (view_m, station)));
        for (view_m, station) in views {
            let arc_tolerance_m = if view_m > OPEN_DOOR_VIEW_M { WIDE_ARC_TOLERANCE_M } else { ARC_TOLERANCE_M };
            if let Some(s) = station {
                self.drive_to(arc.place, &s)?;
            } else if self.at_place.as_deref() != Some(arc.place.name.as_str()) {
                continue;
            }
            for &angle in &angles {
                let candidate = arc.handle_at(angle);
                let eye = candidate + arc.outward(angle) * view_m + Vector3::z() * 0.05;
                if self.world.robot().set_start_pose(&look_at(&eye, &candidate)).is_err() {
                    continue;
                }
                let goal = self.world.robot().start_pose();
                self.transit(arc.place, &goal, 1.0);
                let obs = self.observe().map_err(|e| (ReasonCode::RobotError, e.to_string()))?;
                match self.point(&obs, handle) {
                    Ok(px) => match Self::point_world(&obs, px) {
                        // A point off the arc is not the handle (depth through an edge-on
                        // handle to what is behind it): look on. Seen from further back, where
                        // the close views failed, it is more likely the arc that is off, so a
                        // sighting at the handle's height may be further from it.
                        Some(h)
                            if arc.off_arc_m(&h) < arc_tolerance_m && (h.z - arc.closed.z).abs() < ARC_TOLERANCE_M =>
                        {
                            return Ok(Some(h));
                        }
                        Some(h) => {
                            *last_error = format!("the handle was seen {:.2} m off its arc", arc.off_arc_m(&h));
                        }
                        None => *last_error = "no depth where the handle was pointed at".into(),
                    },
                    Err(e) => *last_error = e.to_string(),
                }
            }
        }
        Ok(None)
    }

    /// Whether the grasp point is over a container's opening whose rim centre is `opening`:
    /// horizontally within [`OVER_OPENING_M`] of it and above the rim.
    fn over_opening(&mut self, opening: &Point3<f64>) -> bool {
        let tcp = self.world.proprioception().world_from_camera * Point3::from(capstan_skills::grasp::TCP_CAMERA);
        (tcp.xy() - opening.xy()).norm() < OVER_OPENING_M && tcp.z > opening.z
    }

    /// Whether the arm reaches a camera pose from where the base stands now.
    pub(super) fn reachable(&mut self, world_from_camera: &Isometry3<f64>) -> bool {
        self.world.reaches(world_from_camera)
    }

    /// Looks at a place from its station for a drop there, `standoff_m` out (`restation`: drive
    /// there even when already close), and finds where to release over it.
    pub(super) fn release_point_at(
        &mut self,
        place: &MapPlace,
        standoff_m: f64,
        restation: bool,
    ) -> std::result::Result<(Point3<f64>, capstan_robots::Observation), (ReasonCode, String)> {
        if restation && let Ok(here) = self.world.robot().world_from_base() {
            let station = place.work_station(place.along_m(&Point3::from(here.translation.vector)), standoff_m);
            self.drive_to(place, &station)?;
        }
        let (mut obs, px) = self.find(place, &place.name, 0.0, &|a| (a, a), standoff_m)?;
        let opening = |obs: &capstan_robots::Observation, px: Pixel| {
            container_opening(obs, px, CONTAINER_SEARCH_M, place.top_height_m + RIM_ABOVE_MAP_M)
        };
        let mut found =
            if place.kind == PlaceKind::Container { opening(&obs, px) } else { release_point(&obs, px, 0.1) };
        if found.is_err() && place.kind == PlaceKind::Container {
            // Pointed at from where the carry left the camera, a bin can show a sliver of its rim
            // and no more (clear_table seed 21: the release point came out on its near rim):
            // look again from the bin's own views until one shows enough of it. What the hand
            // holds can hide most of it from all of them (a long box hanging before the camera):
            // then the opening is where the map has it.
            let usable = |obs: &capstan_robots::Observation, px: Pixel| opening(obs, px).map_err(|e| e.to_string());
            match self.look_from_views(place, &place.look_at_world(), &place.name, 0.0, &usable) {
                Ok((again, _, at)) => {
                    found = Ok(at);
                    obs = again;
                }
                Err((ReasonCode::NotVisible, _)) => {
                    found = Ok(place.look_at_world());
                    obs = self.observe().map_err(|e| (ReasonCode::RobotError, e.to_string()))?;
                }
                Err(e) => return Err(e),
            }
        }
        let point =
            found.map(|pt| Self::within_reach(place, pt)).map_err(|e| (ReasonCode::NotVisible, e.to_string()))?;
        Ok((point, obs))
    }

    /// Moves a release point on a surface so that it lies between [`MIN_RELEASE_DEPTH_M`] and
    /// [`MAX_RELEASE_DEPTH_M`] behind the front edge: where the arm reaches over it, and not so
    /// close to the edge that the object tips off.
    pub(super) fn within_reach(place: &MapPlace, point: Point3<f64>) -> Point3<f64> {
        if place.kind != PlaceKind::Surface {
            return point;
        }
        let depth_m = -place.out_m(&point);
        point + place.towards_robot() * (depth_m - depth_m.clamp(MIN_RELEASE_DEPTH_M, MAX_RELEASE_DEPTH_M))
    }

    /// Carries what is held to `place` (or releases it where it is, without one) and lets go:
    /// finds the release point from the place's station; if the carry runs into a joint limit,
    /// stands a little further back or closer and tries again, the object still in the hand
    /// (`attempts` counts the tries). Then lets it land and draws the open hand back towards the
    /// base, clear of what was released (an arm with no lift left cannot rise away from it).
    /// Returns the release point and the frame it was found in.
    pub(super) fn carry_and_release(
        &mut self,
        place: Option<&MapPlace>,
        attempts: &mut usize,
    ) -> std::result::Result<Option<Released>, (ReasonCode, String)> {
        let into = place.is_some_and(|p| p.kind == PlaceKind::Container);
        let on_surface = place.is_some_and(|p| p.kind == PlaceKind::Surface);
        let config =
            DropConfig { point_down_before_release: true, centre_held_over_place: on_surface, ..DropConfig::default() };
        let mut released = None;
        for (k, shift_m) in DROP_STANDOFF_SHIFTS_M.iter().enumerate() {
            *attempts = k + 1;
            if let Some(p) = place {
                released = Some(self.release_point_at(p, p.standoff_m + shift_m, k > 0)?);
            }
            match run_drop(self.world.robot(), released.as_ref().map(|(pt, _)| *pt), &config, &self.cancel) {
                Ok(_) => break,
                Err(capstan_skills::SkillError::Robot(e @ capstan_robots::Error::Unreachable { .. })) => {
                    // The last bit of the way down into a container out of reach, the hand
                    // already over its opening: let go there (it was left holding the object,
                    // and the next call failed on a full hand).
                    if into
                        && let Some((opening, _)) = &released
                        && self.over_opening(opening)
                    {
                        for _ in 0..config.open_steps {
                            self.world
                                .robot()
                                .command_gripper(1.0)
                                .map_err(|e| (ReasonCode::RobotError, format!("drop failed: {e}")))?;
                        }
                        break;
                    }
                    if place.is_none() || k + 1 == DROP_STANDOFF_SHIFTS_M.len() {
                        return Err((ReasonCode::Unreachable, format!("drop failed: {e}")));
                    }
                }
                Err(e) => return Err((ReasonCode::RobotError, format!("drop failed: {e}"))),
            }
        }
        self.open_hand(4);
        if let Ok(base) = self.world.robot().world_from_base() {
            let mut back = self.world.proprioception().world_from_camera;
            back.translation.vector -= base.rotation * -Vector3::y() * RELEASE_WITHDRAW_M;
            self.move_camera(&back, 1.0, 6);
        }
        Ok(released)
    }
}

/// The arc an open door's handle turns on about its hinge, as the map and the handle's closed
/// position give it.
struct DoorArc<'a> {
    place: &'a MapPlace,
    /// The hinge, m along the front.
    hinge: f64,
    /// +1 when the handle is on the +along side of the hinge.
    side: f64,
    /// The handle's distance from the hinge, m.
    radius: f64,
    /// Where the handle was seen with the door closed.
    closed: Point3<f64>,
}

impl<'a> DoorArc<'a> {
    /// The arc of the door at `place` whose handle was seen closed at `closed`: the hinge is on
    /// the far side of the front's centre from the handle.
    fn new(place: &'a MapPlace, closed: &Point3<f64>) -> Self {
        let a = place.along_m(closed);
        let side = if a >= 0.0 { 1.0 } else { -1.0 };
        // Handles sit about 5 cm in from a door's free edge.
        let hinge = -side * (a.abs() + 0.05);
        Self { place, hinge, side, radius: (a - hinge).abs(), closed: *closed }
    }

    /// The handle with the door turned `angle` rad open.
    fn handle_at(&self, angle: f64) -> Point3<f64> {
        let front = self.place.front_world() + self.place.along() * self.hinge;
        let p = front
            + self.place.along() * (self.side * self.radius * angle.cos())
            + self.place.towards_robot() * (self.radius * angle.sin());
        Point3::new(p.x, p.y, self.closed.z)
    }

    /// How far a world point is from the arc, m: horizontally from the circle the handle turns
    /// on, and in height from where it was seen closed.
    fn off_arc_m(&self, p: &Point3<f64>) -> f64 {
        let hinge = self.place.front_world() + self.place.along() * self.hinge;
        let radial = ((p.xy() - hinge.xy()).norm() - self.radius).abs();
        radial.max((p.z - self.closed.z).abs())
    }

    /// The opening angles to look for the handle at, in order: where the hand let go of it, if
    /// known, then [`ARC_SEARCH_ANGLES_RAD`] nearest that first. A view at a wrong angle can put
    /// the arm where the door stands and swing it; the hand's own last position makes the first
    /// view the right one.
    fn search_angles(&self, released: Option<&Point3<f64>>) -> Vec<f64> {
        let mut angles = ARC_SEARCH_ANGLES_RAD.to_vec();
        if let Some(p) = released {
            let widest = ARC_SEARCH_ANGLES_RAD.iter().copied().fold(0.0, f64::max);
            let at = self.angle_of(p).clamp(0.0, widest);
            angles.sort_by(|a, b| (a - at).abs().total_cmp(&(b - at).abs()));
            angles.insert(0, at);
        }
        angles
    }

    /// The opening angle at which the handle would be at `p`, rad (from its place along and out
    /// from the front).
    fn angle_of(&self, p: &Point3<f64>) -> f64 {
        self.place.out_m(p).atan2(self.side * (self.place.along_m(p) - self.hinge))
    }

    /// The door's outer face normal with the door turned `angle` rad open.
    fn outward(&self, angle: f64) -> Vector3<f64> {
        self.place.towards_robot() * angle.cos() - self.place.along() * (self.side * angle.sin())
    }

    /// The Close skill's start for a handle seen at `h`: in front of the door's outer face
    /// there, looking at it, as in the Close evaluation; `back_m` out from the face and `up_m`
    /// above the handle, turned `towards_robot_rad` from the face's normal towards the robot.
    fn start_for(&self, h: &Point3<f64>, towards_robot_rad: f64, back_m: f64, up_m: f64) -> Isometry3<f64> {
        let turned = (self.angle_of(h) - towards_robot_rad).max(0.0);
        look_at(&(h + self.outward(turned) * back_m + Vector3::z() * up_m), h)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A cabinet whose front is at the origin facing -y, its door's handle seen closed 0.2 m
    /// along the front (+x) at 0.6 m up: the hinge is on the other side.
    fn cabinet() -> MapPlace {
        MapPlace {
            name: "cabinet".into(),
            kind: PlaceKind::Cabinet,
            front_m: [0.0, 0.0],
            facing_xy: [0.0, -1.0],
            standoff_m: 0.85,
            look_at_m: [0.0, 0.0, 0.5],
            top_height_m: 1.0,
            footprint_m: vec![[-0.3, -0.04], [0.3, -0.04], [0.3, 0.45], [-0.3, 0.45]],
        }
    }

    fn arc(place: &MapPlace) -> DoorArc<'_> {
        DoorArc::new(place, &Point3::new(0.2, 0.0, 0.6))
    }

    #[test]
    fn an_open_doors_handle_turns_on_the_arc_about_its_hinge() {
        let place = cabinet();
        let arc = arc(&place);
        // Closed, the handle is where it was seen; a quarter turn open, it stands out towards
        // the robot in front of the hinge, the radius away.
        assert!((arc.handle_at(0.0) - arc.closed).norm() < 1e-9);
        let quarter = arc.handle_at(std::f64::consts::FRAC_PI_2);
        assert!((place.along_m(&quarter) - arc.hinge).abs() < 1e-9);
        assert!((place.out_m(&quarter) - arc.radius).abs() < 1e-9);
        // The outer face's normal: towards the robot when closed, towards the hinge's far side
        // (away from where the handle was) when a quarter open.
        assert!((arc.outward(0.0) - place.towards_robot()).norm() < 1e-9);
        assert!((arc.outward(std::f64::consts::FRAC_PI_2) + place.along() * arc.side).norm() < 1e-9);
        // Every point of the arc is on it; a point through the handle onto what is behind is not.
        for k in 0..=10 {
            assert!(arc.off_arc_m(&arc.handle_at(0.16 * f64::from(k))) < 1e-9);
        }
        let behind = arc.handle_at(1.0) + place.towards_robot() * -0.3;
        assert!(arc.off_arc_m(&behind) > ARC_TOLERANCE_M);
    }

    #[test]
    fn a_close_start_looks_at_the_handle_from_in_front_of_the_doors_face() {
        let place = cabinet();
        let arc = arc(&place);
        for angle in [0.3, 0.9, 1.4] {
            let h = arc.handle_at(angle);
            let start = arc.start_for(&h, 0.0, 0.37, 0.05);
            let eye = Point3::from(start.translation.vector);
            // 0.37 m out along the face's normal, 5 cm up, and the optical axis on the handle.
            let out = eye - h;
            assert!((Vector3::new(out.x, out.y, 0.0) - arc.outward(angle) * 0.37).norm() < 1e-9);
            assert!((out.z - 0.05).abs() < 1e-9);
            let axis = start.rotation * Vector3::z();
            assert!(axis.angle(&(h - eye)) < 1e-6, "{}", axis.angle(&(h - eye)));
            // Turned towards the robot, the start stands more in front of the cabinet.
            let turned = Point3::from(arc.start_for(&h, 0.3, 0.37, 0.05).translation.vector);
            assert!(place.out_m(&turned) > place.out_m(&eye) - 1e-9);
        }
    }

    #[test]
    fn the_handle_is_looked_for_first_where_the_hand_let_go_of_it() {
        let place = cabinet();
        let arc = arc(&place);
        // Not known: the fixed order, widest views early.
        assert_eq!(arc.search_angles(None), ARC_SEARCH_ANGLES_RAD.to_vec());
        // Let go with the door 1.1 rad open (a little off the arc, as odometry leaves it): that
        // angle first, then the fixed angles nearest it; none left out.
        let released = arc.handle_at(1.1) + place.towards_robot() * 0.02;
        let angles = arc.search_angles(Some(&released));
        assert!((angles[0] - 1.1).abs() < 0.05, "{angles:?}");
        assert_eq!(&angles[1..3], &[1.25, 0.95]);
        assert_eq!(angles.len(), ARC_SEARCH_ANGLES_RAD.len() + 1);
        // A release point beyond the widest angle is looked at from the widest one.
        let beyond = arc.handle_at(2.4);
        assert!((arc.search_angles(Some(&beyond))[0] - 1.9).abs() < 1e-12);
    }
}
