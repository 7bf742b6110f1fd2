//! The executor's tools: what `look`, `pick`, `open`, `close`, `drop` and `move_base` do, each
//! built from the generic attempt loop and the station's ways.

use capstan_robots::look_at;
use capstan_robots::map::{BaseFootprint, MapPlace, PlaceKind};
use capstan_skills::move_base::{MoveBaseConfig, MoveBaseOutcome, run_move_base};
use capstan_skills::runner::CapTask;
use capstan_tools_schema::ToolCall;
use capstan_verifier::{Check, Evidence, Verdict};
use nalgebra::{Isometry3, Point3, Vector3};

use super::station::*;
use super::{AttemptSpec, Executor, ReasonCode, ToolResult, look_message};

/// A tool's handler: runs one validated call to its end.
pub(super) type Handler = fn(&mut Executor, &ToolCall) -> ToolResult;

/// A handle standing out of its front by more than this belongs to an open drawer (or door)
/// whose Close may need the base farther out, m.
const DRAWER_OUT_RESTATION_M: f64 = 0.1;
/// How far in front of a handle Open and Close start, m: the evaluations' distance first.
const HANDLE_START_BACK_M: [f64; 4] = [0.37, 0.3, 0.25, 0.2];

/// The registry: every tool the executor runs, by the name a planner calls it by.
pub(super) const SKILLS: &[(&str, Handler)] = &[
    ("look", |ex, call| ex.look(call)),
    ("pick", |ex, call| match call {
        ToolCall::Pick(a) => ex.pick(call, &a.target),
        _ => mismatched(call),
    }),
    ("open", |ex, call| match call {
        ToolCall::Open(a) => ex.articulated(call, CapTask::Open, &a.target),
        _ => mismatched(call),
    }),
    ("close", |ex, call| match call {
        ToolCall::Close(a) => ex.articulated(call, CapTask::Close, &a.target),
        _ => mismatched(call),
    }),
    ("drop", |ex, call| match call {
        ToolCall::Drop(a) => ex.drop_at(call, a.place.as_deref()),
        _ => mismatched(call),
    }),
    ("move_base", |ex, call| match call {
        ToolCall::MoveBase(a) => ex.move_base(call, a.to.as_deref(), a.forward_m, a.turn_rad),
        _ => mismatched(call),
    }),
    ("done", |_, call| match call {
        ToolCall::Done(a) => {
            let mut r = ToolResult::new(call);
            r.success = true;
            r.message = a.summary.clone();
            r
        }
        _ => mismatched(call),
    }),
];

/// A call that reached a handler of another tool: the registry is keyed by the call's own name,
/// so this is a bug, reported as a failed call rather than a panic.
fn mismatched(call: &ToolCall) -> ToolResult {
    ToolResult::new(call).failed(ReasonCode::InvalidCall, format!("no handler for {}", call.name()))
}

impl Executor {
    /// What is in view, as the perception model says: the camera's current frame described.
    pub(super) fn look(&mut self, call: &ToolCall) -> ToolResult {
        let r = ToolResult::new(call);
        let obs = match self.observe() {
            Ok(o) => o,
            Err(e) => return r.failed(ReasonCode::RobotError, e.to_string()),
        };
        match self.ask_pointer(|pointer| pointer.describe(&obs)) {
            Ok(seen) => {
                let mut r = r;
                r.success = true;
                r.message = look_message(&seen);
                r
            }
            Err(e) => r.failed(ReasonCode::NotVisible, format!("could not tell what is in view: {e}")),
        }
    }

    pub(super) fn place(&self, name: &str) -> Option<MapPlace> {
        self.map.place(name).cloned()
    }

    pub(super) fn known_names(&self) -> String {
        let mut names: Vec<&str> = self.map.inventory.iter().map(|s| s.object.as_str()).collect();
        names.extend(self.map.parts.iter().map(|p| p.name.as_str()));
        names.extend(self.map.places.iter().map(|p| p.name.as_str()));
        names.join(", ")
    }

    pub(super) fn pick(&mut self, call: &ToolCall, target: &str) -> ToolResult {
        let r = ToolResult::new(call);
        if self.holding.is_some() {
            return r.failed(
                ReasonCode::WrongHandState,
                format!("already holding the {}; drop it first", self.holding.as_deref().unwrap_or("")),
            );
        }
        let Some(place) = self.place_of(target).and_then(|p| self.place(p)) else {
            return r.failed(
                ReasonCode::UnknownTarget,
                format!("there is no {target:?} here; known: {}", self.known_names()),
            );
        };
        // Into a cabinet the base stands closer than it looks from, so the arm reaches inside.
        let standoff = if place.kind == PlaceKind::Cabinet { CABINET_PICK_STANDOFF_M } else { place.standoff_m };
        let max_attempts = self.config.retry.max_attempts;
        let mut r = r;
        let mut next_attempt = 1;
        for looks in 0.. {
            let (obs, px) = match self.find(&place, target, 1.0, &|a| (a, a), standoff) {
                Ok(x) => x,
                Err((code, msg)) => return r.failed(code, msg),
            };
            let Some(p) = Self::point_world(&obs, px) else {
                return r.failed(ReasonCode::NotVisible, format!("no depth where the {target} was pointed at"));
            };
            let mut start = self.pick_start(&place, &p);
            // What came out with its drawer can stand nearer the base than the arm retracts, with
            // no start above it in reach: stand back by as much as it came out, as for the
            // drawer's handle.
            if self.has_open_drawer(&place) && !self.reachable(&start) {
                let station = place.work_station(place.along_m(&p), standoff + place.out_m(&p).max(0.0));
                if let Err((code, msg)) = self.drive_to(&place, &station) {
                    return r.failed(code, msg);
                }
                start = self.pick_start(&place, &p);
            }
            let spec = AttemptSpec {
                task: CapTask::Pick,
                pointing_target: target,
                check_target: target,
                start,
                back_off_from: None,
                stop_when_unseen: looks < MAX_PICK_LOOKS,
            };
            r = self.attempts(r, &spec, next_attempt..=max_attempts);
            // An attempt that no longer saw the target from its start (a failed grasp knocked
            // it away): look for it again from the place's views and start over from where it
            // is now, with the attempts left.
            if r.success || r.reason != Some(ReasonCode::NotVisible) || r.attempts >= max_attempts {
                break;
            }
            next_attempt = r.attempts + 1;
        }
        if r.success {
            self.holding = Some(target.to_string());
            self.object_places.retain(|(o, _)| o != target);
        }
        r
    }

    /// A Pick's start for an object seen at `p`, like the Pick evaluation's: behind and above
    /// it, looking at it. Closer to the base than the arm's shortest reach, the start moves up
    /// instead of back. In an open drawer the object is below the hand, as on a surface: the
    /// shelf's start (level with it, in front) would put the fingertips, 19 cm down the line of
    /// sight, on it.
    fn pick_start(&mut self, place: &MapPlace, p: &Point3<f64>) -> Isometry3<f64> {
        let on_a_shelf = place.kind == PlaceKind::Cabinet && !self.has_open_drawer(place);
        let (back, up) = if on_a_shelf { (0.3, 0.14) } else { (0.28, 0.27) };
        let base_out_m = self
            .world
            .robot()
            .world_from_base()
            .map_or(place.standoff_m, |b| place.out_m(&Point3::from(b.translation.vector)) - place.out_m(p));
        let reachable_back = (base_out_m - MIN_CAMERA_REACH_M).clamp(0.1, back);
        let up = up + (back - reachable_back) * 0.5;
        // A tall object (a bottle) puts that start above the lift's reach: look at it from
        // lower, more from the side, leaving the arm room to move above the start.
        let start_at = |up: f64| look_at(&(p + place.towards_robot() * reachable_back + Vector3::z() * up), p);
        START_LOWERINGS_M
            .iter()
            .map(|lower| start_at((up - lower).max(MIN_START_ABOVE_M)))
            .find(|s| self.reachable(&(Isometry3::translation(0.0, 0.0, START_HEADROOM_M) * s)))
            .unwrap_or_else(|| start_at(up))
    }

    pub(super) fn articulated(&mut self, call: &ToolCall, task: CapTask, target: &str) -> ToolResult {
        let r = ToolResult::new(call);
        let part = self.map.part(target).cloned();
        let place = part.as_ref().and_then(|p| self.place(&p.place));
        let (Some(part), Some(place)) = (part, place) else {
            return r.failed(
                ReasonCode::UnknownTarget,
                format!("there is no {target:?} here; known: {}", self.known_names()),
            );
        };
        if self.holding.is_some() {
            return r.failed(ReasonCode::WrongHandState, "the gripper is holding something; drop it first");
        }
        let handle = part.handle_name();
        // Handles sit near a door's free edge, so a handle right of the front's centre swings
        // left as the door opens; closing, it goes back to where it was seen closed.
        let closed_handle = self.closed_handles.iter().find(|(n, _)| *n == target).map(|(_, p)| *p);
        let closed_at = closed_handle.map(|p| place.along_m(&p));
        // An open door's handle stands out to the side, outside every view from the front.
        if task == CapTask::Close
            && part.is_door()
            && let Some(closed) = closed_handle
        {
            let released = self.released_handles.iter().find(|(n, _)| *n == target).map(|(_, p)| *p);
            let r = self.close_open_door(r, &place, &handle, target, &closed, released);
            if r.success {
                // Closed again: no longer in the way of views and arm motions.
                self.closed_handles.retain(|(n, _)| n != target);
                self.released_handles.retain(|(n, _)| n != target);
            }
            return r;
        }
        let span = move |a: f64| match (task, closed_at) {
            (CapTask::Close, Some(c)) => (a, c),
            (CapTask::Close, None) => (a, a),
            _ => (a, a - a.signum() * 0.5),
        };
        let (obs, px) = match self.find(&place, &handle, 1.0, &span, place.standoff_m) {
            Ok(x) => x,
            Err((code, msg)) => return r.failed(code, msg),
        };
        let Some(h) = Self::point_world(&obs, px) else {
            return r.failed(ReasonCode::NotVisible, format!("no depth where the {handle} was pointed at"));
        };
        if task == CapTask::Open {
            self.closed_handles.retain(|(n, _)| n != target);
            self.closed_handles.push((target.to_string(), h));
        }
        // In front of the handle, looking at it, as in the Open and Close evaluations.
        let start_at = |back_m: f64| look_at(&(h + place.towards_robot() * back_m + Vector3::z() * 0.05), &h);
        let mut start = start_at(HANDLE_START_BACK_M[0]);
        // An open drawer's handle stands out of the front towards the base, and the start in
        // front of it can be closer than the arm retracts: look from nearer the handle, or else
        // stand back by as much as it stands out.
        let out_m = place.out_m(&h);
        if out_m > DRAWER_OUT_RESTATION_M && !self.reachable(&start) {
            match HANDLE_START_BACK_M[1..].iter().map(|b| start_at(*b)).find(|s| self.reachable(s)) {
                Some(nearer) => start = nearer,
                None => {
                    let station = place.work_station(place.along_m(&h), place.standoff_m + out_m);
                    if let Err((code, msg)) = self.drive_to(&place, &station) {
                        return r.failed(code, msg);
                    }
                }
            }
        }
        let spec = AttemptSpec {
            task,
            pointing_target: &handle,
            check_target: target,
            start,
            back_off_from: Some(&place),
            stop_when_unseen: false,
        };
        let r = self.attempts(r, &spec, 1..=self.config.retry.max_attempts);
        if task == CapTask::Open && part.is_door() && r.success {
            self.released_handles.retain(|(n, _)| n != target);
            if let Some(released) = self.last_release {
                self.released_handles.push((target.to_string(), released));
            }
        }
        r
    }

    pub(super) fn drop_at(&mut self, call: &ToolCall, place_name: Option<&str>) -> ToolResult {
        let mut r = ToolResult::new(call);
        let Some(object) = self.holding.clone() else {
            return r.failed(ReasonCode::WrongHandState, "nothing is held; pick something up first");
        };
        let place = match place_name.map(|name| (name, self.place(name))) {
            None => None,
            Some((_, Some(p))) => Some(p),
            Some((name, None)) => {
                let places: Vec<&str> = self.map.places.iter().map(|p| p.name.as_str()).collect();
                return r.failed(
                    ReasonCode::UnknownTarget,
                    format!("there is no place {name:?}; places: {}", places.join(", ")),
                );
            }
        };
        if self.hand_closed_on_nothing() {
            self.holding = None;
            return r
                .failed(ReasonCode::WrongHandState, format!("the {object} is no longer in the hand: it slipped out"));
        }
        let released = match self.carry_and_release(place.as_ref(), &mut r.attempts) {
            Ok(released) => released,
            // A carry that failed because the object slipped out on the way says so, and the
            // hand counts as empty: the next call need not be refused for holding it.
            Err((code, message)) if self.hand_closed_on_nothing() => {
                self.holding = None;
                return r.failed(code, format!("{message}; the {object} slipped out of the hand on the way"));
            }
            Err((code, message)) => return r.failed(code, message),
        };
        self.holding = None;
        let Some(p) = place else {
            r.success = true;
            r.message = format!("released the {object}");
            return r;
        };
        self.object_places.push((object.clone(), p.name.clone()));
        self.judge_drop(r, &object, &p, released)
    }

    /// Whether the fingers, meant to hold something, have closed on nothing (the robot's own
    /// sensing, no model): the aperture is below [`EMPTY_HAND_APERTURE`].
    fn hand_closed_on_nothing(&mut self) -> bool {
        self.holding.is_some() && self.observe().is_ok_and(|o| o.gripper_aperture < EMPTY_HAND_APERTURE)
    }

    /// The verifier's judgement of a drop, from the frames before and after the release, like
    /// every other skill's.
    fn judge_drop(
        &mut self,
        mut r: ToolResult,
        object: &str,
        place: &MapPlace,
        released: Option<Released>,
    ) -> ToolResult {
        let after = match self.observe() {
            Ok(o) => o,
            Err(e) => return r.failed(ReasonCode::RobotError, e.to_string()),
        };
        let into = place.kind == PlaceKind::Container;
        let mut check = Check::drop(object, &place.name, into);
        check.point_world_m = released.as_ref().map(|(p, _)| [p.x, p.y, p.z]);
        let before = released.as_ref().map(|(_, seen)| seen);
        let judged = self.judge(&check, &Evidence { before, during: None, after: &after, steps: &[] });
        let judgement = match judged {
            Ok(j) => j,
            Err(e) => return r.failed(ReasonCode::VerifierFailed, e.to_string()),
        };
        let verdict = judgement.verdict;
        r.judgements.push(judgement);
        if verdict == Verdict::Pass {
            r.success = true;
            r.message = format!("released the {object} {} the {}", if into { "into" } else { "onto" }, place.name);
            r
        } else {
            let what =
                format!("released the {object}, but it is not {} the {}", if into { "in" } else { "on" }, place.name);
            r.failed(ReasonCode::NotAchieved, what)
        }
    }

    pub(super) fn move_base(
        &mut self,
        call: &ToolCall,
        to: Option<&str>,
        forward_m: Option<f64>,
        turn_rad: Option<f64>,
    ) -> ToolResult {
        let mut r = ToolResult::new(call);
        r.attempts = 1;
        if let Some(name) = to {
            let Some(place) = self.place(name) else {
                return r.failed(
                    ReasonCode::UnknownTarget,
                    format!(
                        "there is no place {name:?}; places: {}",
                        self.map.places.iter().map(|p| p.name.as_str()).collect::<Vec<_>>().join(", ")
                    ),
                );
            };
            return match self.go_to(&place) {
                Ok(()) => {
                    r.success = true;
                    r.message = format!("at the {name}");
                    r
                }
                Err((code, msg)) => r.failed(code, msg),
            };
        }
        let here = match self.world.robot().world_from_base() {
            Ok(h) => h,
            Err(e) => return r.failed(ReasonCode::RobotError, e.to_string()),
        };
        let turn = turn_rad.unwrap_or(0.0);
        let mut goal = here;
        goal.translation.vector += here.rotation * Vector3::x() * forward_m.unwrap_or(0.0);
        goal.rotation = nalgebra::UnitQuaternion::from_axis_angle(&Vector3::z_axis(), turn) * here.rotation;
        let obstacles = self.obstacles.obstacles();
        match run_move_base(
            self.world.robot(),
            &goal,
            &BaseFootprint::stretch3(),
            &obstacles,
            &if self.holding.is_some() { MoveBaseConfig::carrying() } else { MoveBaseConfig::default() },
            &self.cancel,
        ) {
            Ok(rep) if rep.outcome == MoveBaseOutcome::Reached => {
                self.at_place = None;
                r.success = true;
                r.message = format!("drove {:.2} m and turned {:.2} rad", rep.driven_m, rep.turned_rad);
                r
            }
            Ok(rep) => r.failed(ReasonCode::Blocked, format!("{:?}", rep.outcome)),
            Err(e) => r.failed(ReasonCode::RobotError, e.to_string()),
        }
    }
}
