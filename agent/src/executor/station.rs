//! The Stretch's way of working a station: where the base stands at a place (standoffs, the
//! stations along a front), the views it looks for things from, how the arm travels between
//! them without sweeping a door, how it backs off a handle, and the passes that close a door it
//! opened; with the tuning constants of all of it. The generic loop (go there, look, point, run,
//! verify, retry) is in the parent module; a robot of another shape would replace this one.

use std::f64::consts::PI;

use capstan_robots::map::BaseFootprint;
use capstan_robots::map::{MapPlace, PlaceKind};
use capstan_robots::{Pixel, look_at};
use capstan_skills::motion::{ArmSpeed, move_camera_at, move_camera_to};
use capstan_skills::move_base::{MoveBaseConfig, MoveBaseOutcome, plan_turning, run_move_base};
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
/// Shallowest a release point on a surface lies behind its front edge, m.
pub(super) const MIN_RELEASE_DEPTH_M: f64 = 0.12;
/// Deepest a release point on a surface lies behind its front edge, m.
pub(super) const MAX_RELEASE_DEPTH_M: f64 = 0.22;
/// Holding something, the base does not re-station for a drop when it is this close already, m.
pub(super) const HOLDING_STATION_TOLERANCE_M: f64 = 0.25;
/// A drive that turns less than this in all counts as straight: the arm need not tuck, rad.
pub(super) const STRAIGHT_DRIVE_RAD: f64 = 0.3;
/// The camera's least distance from the base towards the arm's side with the arm retracted,
/// with 2 cm of margin, m.
pub(super) const SHORTEST_CAMERA_REACH_M: f64 = 0.26;
/// How far from a cabinet's front the base backs away to with something held, m: clear of a
/// door open wide (up to 0.6 m out) with the arm tucked in.
pub(super) const CABINET_EXIT_STANDOFF_M: f64 = 1.0;
/// How far above a place's working height the camera carries an object there, m: the object
/// hangs up to 0.27 m below the camera with the wrist pitched down.
pub(super) const CARRY_ABOVE_PLACE_M: f64 = 0.32;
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
/// Passes over which an open door is closed.
pub(super) const CLOSE_PASSES: usize = 3;
/// Where the base stands to find an open door's handle, m from the front.
pub(super) const OPEN_DOOR_STANDOFF_M: f64 = 0.9;
/// How far from an open door's outer face the camera looks for its handle, m.
pub(super) const OPEN_DOOR_VIEW_M: f64 = 0.35;
/// How far along the front the side views look from, m.
pub(super) const VIEW_SHIFT_M: f64 = 0.2;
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
        self.drive_to(place, &place.world_from_station())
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
        // Before turning, tuck the arm in (a held object rides close to the base) and rise out
        // of whatever it reached into. Driving straight along an open front (from a table to the
        // bin beside it) the arm stays as it is: every arm motion with an object held by
        // friction risks it. Out of a cabinet it always pulls back first.
        let turning_rad = self.world.robot().world_from_base().map_or(PI, |here| plan_turning(&here, goal).1);
        let reached_into =
            self.at_place.as_deref().and_then(|p| self.map.place(p)).is_none_or(|p| p.kind == PlaceKind::Cabinet);
        if !(self.holding.is_some() && turning_rad < STRAIGHT_DRIVE_RAD && !reached_into) {
            self.stow_for_driving(place, reached_into, gripper)?;
        }
        self.run_base(goal).inspect_err(|_| self.at_place = None)?;
        self.at_place = Some(place.name.clone());
        Ok(())
    }

    /// Gets the arm ready to drive to `place`: tucked in and raised (with something held, high
    /// enough to arrive over the place's top), and out of a cabinet, backed away from its front.
    pub(super) fn stow_for_driving(
        &mut self,
        place: &MapPlace,
        reached_into: bool,
        gripper: f64,
    ) -> std::result::Result<(), (ReasonCode, String)> {
        let here = self.world.proprioception().world_from_camera;
        if let Ok(base) = self.world.robot().world_from_base() {
            let arm_out = base.rotation * -Vector3::y();
            let reach_m = (here.translation.vector - base.translation.vector).dot(&arm_out);
            // Out of a cabinet all the way in, so that what is held clears the front.
            let keep_m = if reached_into && self.holding.is_some() {
                SHORTEST_CAMERA_REACH_M
            } else {
                MIN_CAMERA_REACH_M + 0.05
            };
            let tuck_m = (reach_m - keep_m).max(0.0);
            let mut carry = here;
            carry.translation.vector -= arm_out * tuck_m;
            self.move_camera(&carry, gripper, 20);
        }
        let mut raised = self.world.proprioception().world_from_camera;
        raised.translation.vector.z += 0.1;
        if self.holding.is_some() && place.kind != PlaceKind::Cabinet {
            // Carry high enough that the object arrives over the top it goes onto, not under its
            // edge.
            raised.translation.vector.z = raised.translation.z.max(place.look_at_world().z + CARRY_ABOVE_PLACE_M);
        }
        self.move_camera(&raised, gripper, 16);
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

    /// Drives the base to `goal` with MoveBase (slower when holding something).
    pub(super) fn run_base(&mut self, goal: &Isometry3<f64>) -> std::result::Result<(), (ReasonCode, String)> {
        let obstacles = self.obstacles.obstacles();
        let config = if self.holding.is_some() { MoveBaseConfig::carrying() } else { MoveBaseConfig::default() };
        let report =
            run_move_base(self.world.robot(), goal, &BaseFootprint::stretch3(), &obstacles, &config, &self.cancel)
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
    /// turned to either side (an open door swings out of the straight view).
    /// `base_out_m` is how far the base stands out from the point looked at: the camera keeps
    /// the telescoping arm's shortest reach from it.
    pub(super) fn views(
        place: &MapPlace,
        look_at_world: &Point3<f64>,
        first_shift_m: f64,
        base_out_m: f64,
    ) -> Vec<Isometry3<f64>> {
        let (dist, up): (f64, f64) = match place.kind {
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
        views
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
            let mut over = *goal;
            over.translation.z = over.translation.z.max(z);
            self.move_camera(&over, gripper, 24);
        }
        self.move_camera(goal, gripper, 24);
    }

    /// Lets go of a handle and backs away from the front it was on, along the optical axis and
    /// then towards the robot as far as the arm goes, so that the next motion does not sweep the
    /// door or drawer back.
    pub(super) fn back_off(&mut self, place: &MapPlace) {
        for _ in 0..3 {
            let _ = self.world.robot().command_gripper(1.0);
        }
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
        let (obs, px) = self.look_for(place, &place.look_at_world(), target, gripper)?;
        // Stand where the arm works best for what was found, and look again from there.
        let Some(p) = Self::point_world(&obs, px) else { return Ok((obs, px)) };
        let (a, b) = work_span(place.along_m(&p));
        let mid = (a + b) / 2.0;
        let station = place.work_station(mid, standoff_m);
        if self.holding.is_some()
            && let Ok(here) = self.world.robot().world_from_base()
            && (here.translation.vector - station.translation.vector).norm() < HOLDING_STATION_TOLERANCE_M
            && here.rotation.angle_to(&station.rotation) < 0.1
        {
            // Close enough to release from: the base's own translation covers the rest.
            return Ok((obs, px));
        }
        self.drive_to(place, &station)?;
        // Look at what was found, but never from lower than over the place's working height (a
        // point on a bin's floor is seen over its rim).
        let mut again = p;
        if place.kind != PlaceKind::Cabinet {
            again.z = again.z.max(place.look_at_world().z);
        }
        self.look_for(place, &again, target, gripper)
    }

    pub(super) fn look_for(
        &mut self,
        place: &MapPlace,
        look_at_world: &Point3<f64>,
        target: &str,
        gripper: f64,
    ) -> std::result::Result<(capstan_robots::Observation, Pixel), (ReasonCode, String)> {
        let mut last_error = String::new();
        // Holding something, point from where the camera already is if the target is in view:
        // every arm motion with an object held by friction risks it.
        if self.holding.is_some() {
            let obs = self.observe().map_err(|e| (ReasonCode::RobotError, e.to_string()))?;
            if let Ok(px) = self.point(&obs, target) {
                return Ok((obs, px));
            }
        }
        let base_out_m = self.world.robot().world_from_base().map_or(place.standoff_m, |b| {
            place.out_m(&Point3::from(b.translation.vector)) - place.out_m(look_at_world)
        });
        for view in Self::views(place, look_at_world, self.first_view_shift_m(place), base_out_m) {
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
            match self.point(&obs, target) {
                Ok(px) => return Ok((obs, px)),
                Err(e) => last_error = e.to_string(),
            }
        }
        Err((ReasonCode::NotVisible, format!("could not see the {target} at the {}: {last_error}", place.name)))
    }

    pub(super) fn point_world(obs: &capstan_robots::Observation, px: Pixel) -> Option<Point3<f64>> {
        capstan_robots::deproject_pixel_robust(&obs.intrinsics, &obs.depth, px, 6, 0.0)
            .ok()
            .map(|(p, _)| obs.world_from_camera * p)
    }

    /// Closes a door this executor opened. The handle is looked for on the arc it turns on
    /// about the hinge (on the far side from where the handle was seen closed), from outside the
    /// door's outer face. A wide-open door's handle travels further along the front than the
    /// base's own translation covers, so the closing goes in passes, each from a base station
    /// further towards the closed position, sharing the attempt budget.
    pub(super) fn close_open_door(
        &mut self,
        mut r: ToolResult,
        place: &MapPlace,
        handle: &str,
        target: &str,
        closed: &Point3<f64>,
    ) -> ToolResult {
        let a = place.along_m(closed);
        let side = if a >= 0.0 { 1.0 } else { -1.0 };
        // Handles sit about 5 cm in from a door's free edge.
        let hinge = -side * (a.abs() + 0.05);
        let radius = (a - hinge).abs();
        let (along, towards) = (place.along(), place.towards_robot());
        let front = place.front_world() + along * hinge;
        let max_attempts = self.config.retry.max_attempts;
        let per_pass = max_attempts.div_ceil(CLOSE_PASSES);
        let mut next_attempt = 1;
        let mut last_error = String::from("no view of the door's arc was within reach");
        for pass in 0..CLOSE_PASSES {
            if next_attempt > max_attempts {
                break;
            }
            #[allow(clippy::cast_precision_loss)]
            let station_along = hinge + side * (-0.25 + 0.35 * pass as f64);
            if let Err((code, msg)) = self.drive_to(place, &place.work_station(station_along, OPEN_DOOR_STANDOFF_M)) {
                return r.failed(code, msg);
            }
            let mut found = None;
            for angle in [1.57f64, 1.9, 1.25, 0.95, 0.6, 0.3] {
                let on_arc = front + along * (side * radius * angle.cos()) + towards * (radius * angle.sin());
                let candidate = Point3::new(on_arc.x, on_arc.y, closed.z);
                let outward = towards * angle.cos() - along * (side * angle.sin());
                let eye = candidate + outward * OPEN_DOOR_VIEW_M + Vector3::z() * 0.05;
                if self.world.robot().set_start_pose(&look_at(&eye, &candidate)).is_err() {
                    continue;
                }
                let goal = self.world.robot().start_pose();
                self.transit(place, &goal, 1.0);
                let obs = match self.observe() {
                    Ok(o) => o,
                    Err(e) => return r.failed(ReasonCode::RobotError, e.to_string()),
                };
                match self.point(&obs, handle) {
                    Ok(px) => {
                        found = Self::point_world(&obs, px);
                        break;
                    }
                    Err(e) => last_error = e.to_string(),
                }
            }
            let Some(h) = found else { continue };
            // The face's normal where the handle is.
            let out = place.out_m(&h);
            let turned = out.atan2(side * (place.along_m(&h) - hinge));
            let outward = towards * turned.cos() - along * (side * turned.sin());
            let start = look_at(&(h + outward * 0.37 + Vector3::z() * 0.05), &h);
            let last = (next_attempt + per_pass - 1).min(max_attempts);
            let spec = AttemptSpec {
                task: CapTask::Close,
                pointing_target: handle,
                check_target: target,
                start,
                back_off_from: Some(place),
            };
            r = self.attempts(r, &spec, next_attempt..=last);
            if r.success || r.reason == Some(ReasonCode::Stopped) {
                return r;
            }
            next_attempt = r.attempts.max(next_attempt) + 1;
        }
        if r.attempts == 0 {
            return r
                .failed(ReasonCode::NotVisible, format!("could not see the {handle} on the open door: {last_error}"));
        }
        r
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
        let (obs, px) = self.find(place, &place.name, 0.0, &|a| (a, a), standoff_m)?;
        let found = if place.kind == PlaceKind::Container {
            container_opening(&obs, px, CONTAINER_SEARCH_M)
        } else {
            release_point(&obs, px, 0.1)
        };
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
        let config = DropConfig { point_down_before_release: true, ..DropConfig::default() };
        let mut released = None;
        for (k, shift_m) in DROP_STANDOFF_SHIFTS_M.iter().enumerate() {
            *attempts = k + 1;
            if let Some(p) = place {
                released = Some(self.release_point_at(p, p.standoff_m + shift_m, k > 0)?);
            }
            match run_drop(self.world.robot(), released.as_ref().map(|(pt, _)| *pt), &config, &self.cancel) {
                Ok(_) => break,
                Err(capstan_skills::SkillError::Robot(e @ capstan_robots::Error::Unreachable { .. })) => {
                    if place.is_none() || k + 1 == DROP_STANDOFF_SHIFTS_M.len() {
                        return Err((ReasonCode::Unreachable, format!("drop failed: {e}")));
                    }
                }
                Err(e) => return Err((ReasonCode::RobotError, format!("drop failed: {e}"))),
            }
        }
        for _ in 0..4 {
            let _ = self.world.robot().command_gripper(1.0);
        }
        if let Ok(base) = self.world.robot().world_from_base() {
            let mut back = self.world.proprioception().world_from_camera;
            back.translation.vector -= base.rotation * -Vector3::y() * RELEASE_WITHDRAW_M;
            self.move_camera(&back, 1.0, 6);
        }
        Ok(released)
    }
}
