//! The executor: validate a tool call, go where its target is, point, run the skill, verify, and
//! retry per the retry policy; return a typed result to the planner. Motions run strictly one at a
//! time (a call returns only when the robot is still).
//!
//! It drives a Stretch through a [`MissionWorld`] (the simulator in process, one served over the
//! bridge, or a real robot) with the robot's [`Map`]: named places with their stations, doors and
//! drawers, and where each object is stored, from the map at the start and from the executor's
//! own drops afterwards. Everything it knows comes from the robot's sensors and kinematics, the
//! map, and what the pointer (`look`, `point`) and the verifier answer.

use std::f64::consts::PI;
use std::time::Duration;

use capstan_robots::map::{BaseFootprint, Map, MapPlace, PlaceKind};
use capstan_robots::{Pixel, look_at};
use capstan_skills::motion::{ArmSpeed, move_camera_at, move_camera_to};
use capstan_skills::move_base::{MoveBaseConfig, MoveBaseOutcome, plan_turning, run_move_base};
use capstan_skills::runner::{CancelToken, CapSkillConfig, CapTask, StepEvent, run_cap_skill};
use capstan_skills::{ContactPolicy, DropConfig, container_opening, release_point, run_drop};
use capstan_tools_schema::{ToolCall, parse_tool_call_value};
use capstan_verifier::{Check, Evidence, Judgement, RetryPolicy, Verdict, Verifier};
use capstan_vlm::Pointer;
use nalgebra::{Isometry3, Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::mission_world::MissionWorld;
use crate::recording::{Recorder, Topic};

/// How far above a cabinet's door row the camera passes between views, m (the fingers hang 4 cm
/// below the optical axis).
const TRANSIT_CLEARANCE_M: f64 = 0.2;
/// The camera's least distance from the base towards the arm's side, with margin, m (0.24 m
/// with the arm retracted and the wrist straight).
const MIN_CAMERA_REACH_M: f64 = 0.3;
/// How far around the pointed point a container's rim is looked for, m (bins are up to 0.4 m
/// across).
const CONTAINER_SEARCH_M: f64 = 0.25;
/// Shallowest a release point on a surface lies behind its front edge, m.
const MIN_RELEASE_DEPTH_M: f64 = 0.12;
/// Deepest a release point on a surface lies behind its front edge, m.
const MAX_RELEASE_DEPTH_M: f64 = 0.22;
/// Holding something, the base does not re-station for a drop when it is this close already, m.
const HOLDING_STATION_TOLERANCE_M: f64 = 0.25;
/// A drive that turns less than this in all counts as straight: the arm need not tuck, rad.
const STRAIGHT_DRIVE_RAD: f64 = 0.3;
/// The camera's least distance from the base towards the arm's side with the arm retracted,
/// with 2 cm of margin, m.
const SHORTEST_CAMERA_REACH_M: f64 = 0.26;
/// How far from a cabinet's front the base backs away to with something held, m: clear of a
/// door open wide (up to 0.6 m out) with the arm tucked in.
const CABINET_EXIT_STANDOFF_M: f64 = 1.0;
/// How far above a place's working height the camera carries an object there, m: the object
/// hangs up to 0.27 m below the camera with the wrist pitched down.
const CARRY_ABOVE_PLACE_M: f64 = 0.32;
/// How far the open hand draws back towards the base after a release, m.
const RELEASE_WITHDRAW_M: f64 = 0.12;
/// How much lower than planned a view may be taken from, m, in order of preference.
const VIEW_LOWERINGS_M: [f64; 3] = [0.0, 0.1, 0.2];
/// How much lower a Pick's start may go for a tall object, m, in order of preference.
const START_LOWERINGS_M: [f64; 4] = [0.0, 0.08, 0.16, 0.24];
/// Lowest a table Pick's start goes above the pointed point, m.
const MIN_START_ABOVE_M: f64 = 0.03;
/// Room the arm needs above a Pick's start (the perturbed starts and the approach), m.
const START_HEADROOM_M: f64 = 0.06;
/// Standoff changes for the attempts at a drop, m: as planned, then further back, then closer.
const DROP_STANDOFF_SHIFTS_M: [f64; 3] = [0.0, 0.08, -0.06];
/// Passes over which an open door is closed.
const CLOSE_PASSES: usize = 3;
/// Where the base stands to find an open door's handle, m from the front.
const OPEN_DOOR_STANDOFF_M: f64 = 0.9;
/// How far from an open door's outer face the camera looks for its handle, m.
const OPEN_DOOR_VIEW_M: f64 = 0.35;
/// How far along the front the side views look from, m.
const VIEW_SHIFT_M: f64 = 0.2;
/// Distance of the base from a cabinet's front for picking inside it, m: closer than where it
/// looks and opens from (0.85 m, room for the door to swing), so that the arm reaches over what it
/// picks with the wrist pitched down (10/10 coffee picks at 0.44 m, 4/10 at 0.5 m, 5/10 at 0.4 m).
const CABINET_PICK_STANDOFF_M: f64 = 0.44;

/// Settings of an executor.
#[derive(Debug, Clone, PartialEq)]
pub struct ExecutorConfig {
    /// Attempts per skill and what happens between them (default: the paper's 10, the start
    /// perturbed between them).
    pub retry: RetryPolicy,
    /// Most tool calls per task, the step budget (default 40).
    pub max_calls: usize,
    /// Wall-clock budget per task (default 600 s).
    pub wall_budget: Duration,
}

impl Default for ExecutorConfig {
    fn default() -> Self {
        Self { retry: RetryPolicy::default(), max_calls: 40, wall_budget: Duration::from_secs(600) }
    }
}

/// Makes a fresh contact policy for a CAP skill, once per skill call.
pub type PolicyFactory = Box<dyn FnMut(CapTask) -> Box<dyn ContactPolicy> + Send>;

/// What the executor perceives and acts with: a perception model, a verifier and the policies
/// of the CAP skills.
pub struct Components {
    /// Points at targets and says what is in view.
    pub pointer: Box<dyn Pointer>,
    /// Judges every attempt.
    pub verifier: Box<dyn Verifier>,
    /// Runs Pick, Open and Close.
    pub policies: PolicyFactory,
}

impl std::fmt::Debug for Components {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Components")
            .field("pointer", &self.pointer.name())
            .field("verifier", &self.verifier.name())
            .finish()
    }
}

/// Why a call failed, as a short code a planner or an analysis can branch on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReasonCode {
    /// The call did not validate (unknown tool, missing or mistyped field).
    InvalidCall,
    /// The target or place is not in the scene.
    UnknownTarget,
    /// Drop with nothing held, or Pick with something held.
    WrongHandState,
    /// The target could not be seen or pointed at.
    NotVisible,
    /// The arm could not reach the pose the skill needed.
    Unreachable,
    /// The base could not get there without a collision.
    Blocked,
    /// Every attempt was judged a failure.
    AttemptsExhausted,
    /// The skill ran but the result is not what was asked (Drop: not where it should be).
    NotAchieved,
    /// Stopped by Ctrl-C or a budget.
    Stopped,
    /// The robot or simulator failed.
    RobotError,
    /// The verifier could not judge (its model failed after retries, or its budget is spent).
    VerifierFailed,
}

/// The result of one tool call, as returned to the planner and recorded.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ToolResult {
    /// Tool name as called.
    pub tool: String,
    /// Arguments as called.
    pub arguments: serde_json::Value,
    /// Whether the verifier (or, for scripted skills, the check) says it worked.
    pub success: bool,
    /// Why not, if not.
    pub reason: Option<ReasonCode>,
    /// What happened, in words (for the planner).
    pub message: String,
    /// Attempts made (0 when nothing ran).
    pub attempts: usize,
    /// Every verdict, in order.
    pub judgements: Vec<Judgement>,
    /// Robot steps the call took (driving included).
    pub steps: u64,
}

impl ToolResult {
    fn new(call: &ToolCall) -> Self {
        Self {
            tool: call.name().to_string(),
            arguments: call_arguments(call),
            success: false,
            reason: None,
            message: String::new(),
            attempts: 0,
            judgements: Vec::new(),
            steps: 0,
        }
    }

    fn failed(mut self, reason: ReasonCode, message: impl Into<String>) -> Self {
        self.success = false;
        self.reason = Some(reason);
        self.message = message.into();
        self
    }

    /// A result for a call that did not validate: the error goes back to the planner.
    pub fn invalid(tool: &str, arguments: serde_json::Value, message: String) -> Self {
        Self {
            tool: tool.to_string(),
            arguments,
            success: false,
            reason: Some(ReasonCode::InvalidCall),
            message,
            attempts: 0,
            judgements: Vec::new(),
            steps: 0,
        }
    }
}

/// A tool call's arguments as JSON, as a model would have sent them.
pub fn call_arguments(call: &ToolCall) -> serde_json::Value {
    serde_json::to_value(call)
        .ok()
        .and_then(|v| v.as_object().and_then(|o| o.values().next().cloned()))
        .unwrap_or(serde_json::Value::Null)
}

/// Runs tool calls on a Stretch with its map.
pub struct Executor {
    world: Box<dyn MissionWorld>,
    map: Map,
    config: ExecutorConfig,
    pointer: Box<dyn Pointer>,
    verifier: Box<dyn Verifier>,
    policies: PolicyFactory,
    /// The place the base stands at, if at one.
    at_place: Option<String>,
    /// Where each object is now, by the executor's own account.
    object_places: Vec<(String, String)>,
    holding: Option<String>,
    /// Where each door's handle was seen before it was opened, m along its place's front.
    closed_handles: Vec<(String, Point3<f64>)>,
    cancel: CancelToken,
    seed: u64,
    recorder: Option<Recorder>,
}

/// What a run of CAP attempts does.
#[derive(Clone, Copy)]
struct AttemptSpec<'a> {
    task: CapTask,
    /// The name pointed at (a handle, for Open and Close).
    pointing_target: &'a str,
    /// The name the check is about (the object, the door or drawer).
    check_target: &'a str,
    /// The start pose before perturbation.
    start: Isometry3<f64>,
    /// Where to let go and back off from after each attempt (Open and Close).
    back_off_from: Option<&'a MapPlace>,
}

impl std::fmt::Debug for Executor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Executor").field("map", &self.map.name).field("at_place", &self.at_place).finish()
    }
}

impl Executor {
    /// An executor for the robot in `world` with its map, standing at the map's start place.
    /// `seed` is the trial's, kept for the record.
    pub fn new(
        world: Box<dyn MissionWorld>,
        map: Map,
        components: Components,
        config: ExecutorConfig,
        seed: u64,
        cancel: CancelToken,
    ) -> Self {
        let Components { pointer, verifier, policies } = components;
        Self {
            at_place: Some(map.start_place.clone()),
            object_places: map.inventory.iter().map(|s| (s.object.clone(), s.place.clone())).collect(),
            world,
            map,
            config,
            pointer,
            verifier,
            policies,
            holding: None,
            closed_handles: Vec::new(),
            cancel,
            seed,
            recorder: None,
        }
    }

    /// Records everything that happens from now on into `recorder` (or stops recording).
    pub fn set_recorder(&mut self, recorder: Option<Recorder>) {
        self.recorder = recorder;
    }

    /// Hands the recorder back.
    pub fn take_recorder(&mut self) -> Option<Recorder> {
        self.recorder.take()
    }

    /// Records a message at the simulator's current time, if recording.
    pub fn record(&mut self, topic: Topic, message: serde_json::Value) {
        if self.recorder.is_none() {
            return;
        }
        let t = self.world.proprioception().time_s;
        if let Some(r) = self.recorder.as_mut() {
            r.log(topic, t, message);
        }
    }

    /// A contact pixel for `target` from the pointer, its model calls recorded.
    fn point(&mut self, observation: &capstan_robots::Observation, target: &str) -> capstan_vlm::Result<Pixel> {
        self.world.rest();
        let pointed = self.pointer.point(observation, target);
        for exchange in self.pointer.take_exchanges() {
            self.record(Topic::Model, exchange);
        }
        pointed
    }

    /// The verifier's judgement, its model calls recorded.
    fn judge(&mut self, check: &Check, evidence: &Evidence<'_>) -> capstan_verifier::Result<Judgement> {
        self.world.rest();
        let judged = self.verifier.verify(check, evidence);
        for exchange in self.verifier.take_exchanges() {
            self.record(Topic::Model, exchange);
        }
        judged
    }

    /// Records a call's result: the result, each verdict, and where the base and camera are
    /// (poses only: images come with skill steps, and rendering one per call would slow the
    /// run); then closes the chunk so that a killed run keeps every finished call.
    pub fn record_result(&mut self, result: &ToolResult) {
        if self.recorder.is_none() {
            return;
        }
        self.record(Topic::ToolResult, serde_json::to_value(result).unwrap_or_default());
        for (attempt, j) in result.judgements.iter().enumerate() {
            self.record(
                Topic::Verdict,
                serde_json::json!({"tool": result.tool, "arguments": result.arguments, "attempt": attempt + 1,
                                    "judgement": j}),
            );
        }
        let proprio = self.world.proprioception();
        if let Ok(base) = self.world.robot().world_from_base()
            && let Some(r) = self.recorder.as_mut()
        {
            r.log_base(proprio.time_s, &base);
            r.log_camera(proprio.time_s, &proprio.world_from_camera);
            r.flush();
        }
    }

    /// Motion commands the robot has taken so far (arm, gripper and base steps).
    pub fn actions(&mut self) -> u64 {
        self.world.proprioception().actions
    }

    /// The robot's map.
    pub fn map(&self) -> &Map {
        &self.map
    }

    /// Where the robot believes its base is (its odometry).
    pub fn world_from_base(&mut self) -> capstan_robots::Result<Isometry3<f64>> {
        self.world.robot().world_from_base()
    }

    /// The settings.
    pub fn config(&self) -> &ExecutorConfig {
        &self.config
    }

    /// The seed.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// The object held, by the executor's account.
    pub fn holding(&self) -> Option<&str> {
        self.holding.as_deref()
    }

    /// Where an object is now, by the executor's account.
    pub fn place_of(&self, object: &str) -> Option<&str> {
        self.object_places.iter().find(|(o, _)| o == object).map(|(_, p)| p.as_str())
    }

    /// Whether the run was cancelled (Ctrl-C).
    pub fn is_cancelled(&self) -> bool {
        self.cancel.is_cancelled()
    }

    /// Stops the robot where it is (the episode is ending).
    pub fn stop_robot(&mut self) {
        let _ = self.world.robot().stop();
    }

    /// Validates a raw call (as a model sends it) and runs it.
    pub fn execute_raw(&mut self, name: &str, arguments: &serde_json::Value) -> ToolResult {
        match parse_tool_call_value(name, arguments) {
            Ok(call) => self.execute(&call),
            Err(e) => ToolResult::invalid(name, arguments.clone(), e.model_message()),
        }
    }

    /// Runs one validated call to its end.
    pub fn execute(&mut self, call: &ToolCall) -> ToolResult {
        let before = self.actions();
        let mut result = match call {
            ToolCall::Pick(a) => self.pick(call, &a.target),
            ToolCall::Open(a) => self.articulated(call, CapTask::Open, &a.target),
            ToolCall::Close(a) => self.articulated(call, CapTask::Close, &a.target),
            ToolCall::Drop(a) => self.drop_at(call, a.place.as_deref()),
            ToolCall::MoveBase(a) => self.move_base(call, a.to.as_deref(), a.forward_m, a.turn_rad),
            ToolCall::Look(_) => self.look(call),
            ToolCall::Done(a) => {
                let mut r = ToolResult::new(call);
                r.success = true;
                r.message = a.summary.clone();
                r
            }
            _ => ToolResult::new(call).failed(ReasonCode::InvalidCall, "this tool is not supported by this executor"),
        };
        result.steps = self.actions().saturating_sub(before);
        // The planner thinks next: the robot waits.
        self.world.rest();
        result
    }

    /// What is in view, as the perception model says: the camera's current frame described.
    fn look(&mut self, call: &ToolCall) -> ToolResult {
        let r = ToolResult::new(call);
        let obs = match self.world.robot().observe() {
            Ok(o) => o,
            Err(e) => return r.failed(ReasonCode::RobotError, e.to_string()),
        };
        self.world.rest();
        let seen = self.pointer.describe(&obs);
        for exchange in self.pointer.take_exchanges() {
            self.record(Topic::Model, exchange);
        }
        match seen {
            Ok(seen) => {
                let mut r = r;
                r.success = true;
                r.message = if seen.is_empty() {
                    "nothing recognisable in view".into()
                } else {
                    format!("I see: {}", seen.join(", "))
                };
                r
            }
            Err(e) => r.failed(ReasonCode::NotVisible, format!("could not tell what is in view: {e}")),
        }
    }

    fn place(&self, name: &str) -> Option<MapPlace> {
        self.map.place(name).cloned()
    }

    fn known_names(&self) -> String {
        let mut names: Vec<&str> = self.map.inventory.iter().map(|s| s.object.as_str()).collect();
        names.extend(self.map.parts.iter().map(|p| p.name.as_str()));
        names.extend(self.map.places.iter().map(|p| p.name.as_str()));
        names.join(", ")
    }

    /// Drives to a place's station if the base is not there: first the arm pulls back out of
    /// whatever it reached into and rises, holding the gripper as it is.
    fn go_to(&mut self, place: &MapPlace) -> std::result::Result<(), (ReasonCode, String)> {
        if self.at_place.as_deref() == Some(place.name.as_str()) {
            return Ok(());
        }
        self.drive_to(place, &place.world_from_station())
    }

    /// Drives to a base pose at a place (arm pulled back and raised first), unless already there.
    fn drive_to(&mut self, place: &MapPlace, goal: &Isometry3<f64>) -> std::result::Result<(), (ReasonCode, String)> {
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
    fn stow_for_driving(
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
    fn run_base(&mut self, goal: &Isometry3<f64>) -> std::result::Result<(), (ReasonCode, String)> {
        let obstacles = self.world.obstacles(BASE_HEIGHT_M).map_err(|e| (ReasonCode::RobotError, e.to_string()))?;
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
    fn views(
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
    fn first_view_shift_m(&self, place: &MapPlace) -> f64 {
        match (place.kind, self.closed_handles.last().map(|(_, p)| place.along_m(p))) {
            (PlaceKind::Cabinet, Some(a)) if a.abs() > 0.02 => VIEW_SHIFT_M.copysign(a),
            _ => 0.0,
        }
    }

    /// Moves the camera towards `goal` in at most `free_steps` steps of free motion, or slowly
    /// (with the steps that takes) while something is held. Best effort: a pose the arm cannot
    /// reach leaves it where it got to, and the next step's checks decide.
    fn move_camera(&mut self, goal: &Isometry3<f64>, gripper: f64, free_steps: usize) {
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
    fn transit(&mut self, place: &MapPlace, goal: &Isometry3<f64>, gripper: f64) {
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
    fn back_off(&mut self, place: &MapPlace) {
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
    fn find(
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

    fn look_for(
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
            let obs = self.world.robot().observe().map_err(|e| (ReasonCode::RobotError, e.to_string()))?;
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
            let obs = self.world.robot().observe().map_err(|e| (ReasonCode::RobotError, e.to_string()))?;
            match self.point(&obs, target) {
                Ok(px) => return Ok((obs, px)),
                Err(e) => last_error = e.to_string(),
            }
        }
        Err((ReasonCode::NotVisible, format!("could not see the {target} at the {}: {last_error}", place.name)))
    }

    fn point_world(obs: &capstan_robots::Observation, px: Pixel) -> Option<Point3<f64>> {
        capstan_robots::deproject_pixel_robust(&obs.intrinsics, &obs.depth, px, 6, 0.0)
            .ok()
            .map(|(p, _)| obs.world_from_camera * p)
    }

    fn pick(&mut self, call: &ToolCall, target: &str) -> ToolResult {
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
        let (obs, px) = match self.find(&place, target, 1.0, &|a| (a, a), standoff) {
            Ok(x) => x,
            Err((code, msg)) => return r.failed(code, msg),
        };
        let Some(p) = Self::point_world(&obs, px) else {
            return r.failed(ReasonCode::NotVisible, format!("no depth where the {target} was pointed at"));
        };
        // Start like the Pick evaluation: behind and above the object, looking at it.
        // Closer to the base than the arm's shortest reach, the start moves up instead of back.
        let (back, up) = if place.kind == PlaceKind::Cabinet { (0.3, 0.14) } else { (0.28, 0.27) };
        let base_out_m = self
            .world
            .robot()
            .world_from_base()
            .map_or(place.standoff_m, |b| place.out_m(&Point3::from(b.translation.vector)) - place.out_m(&p));
        let reachable_back = (base_out_m - MIN_CAMERA_REACH_M).clamp(0.1, back);
        let up = up + (back - reachable_back) * 0.5;
        // A tall object (a bottle) puts that start above the lift's reach: look at it from
        // lower, more from the side, leaving the arm room to move above the start.
        let start_at = |up: f64| look_at(&(p + place.towards_robot() * reachable_back + Vector3::z() * up), &p);
        let start = START_LOWERINGS_M
            .iter()
            .map(|lower| start_at((up - lower).max(MIN_START_ABOVE_M)))
            .find(|s| self.reachable(&(Isometry3::translation(0.0, 0.0, START_HEADROOM_M) * s)))
            .unwrap_or_else(|| start_at(up));
        let r = self.attempts(
            r,
            &AttemptSpec {
                task: CapTask::Pick,
                pointing_target: target,
                check_target: target,
                start,
                back_off_from: None,
            },
            1..=self.config.retry.max_attempts,
        );
        if r.success {
            self.holding = Some(target.to_string());
            self.object_places.retain(|(o, _)| o != target);
        }
        r
    }

    fn articulated(&mut self, call: &ToolCall, task: CapTask, target: &str) -> ToolResult {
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
            return self.close_open_door(r, &place, &handle, target, &closed);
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
        let start = look_at(&(h + place.towards_robot() * 0.37 + Vector3::z() * 0.05), &h);
        let spec =
            AttemptSpec { task, pointing_target: &handle, check_target: target, start, back_off_from: Some(&place) };
        self.attempts(r, &spec, 1..=self.config.retry.max_attempts)
    }

    /// Closes a door this executor opened. The handle is looked for on the arc it turns on
    /// about the hinge (on the far side from where the handle was seen closed), from outside the
    /// door's outer face. A wide-open door's handle travels further along the front than the
    /// base's own translation covers, so the closing goes in passes, each from a base station
    /// further towards the closed position, sharing the attempt budget.
    fn close_open_door(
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
                let obs = match self.world.robot().observe() {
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

    /// Point, run, verify, retry: the core loop of every CAP call.
    fn attempts(
        &mut self,
        mut r: ToolResult,
        spec: &AttemptSpec<'_>,
        attempt_range: std::ops::RangeInclusive<usize>,
    ) -> ToolResult {
        let AttemptSpec { task, pointing_target, check_target, start, back_off_from } = *spec;
        let check = Check::new(task.name(), check_target);
        let skill = CapSkillConfig::for_task(task);
        let mut policy = (self.policies)(task);
        let side = start.rotation * Vector3::x();
        let side = Vector3::new(side.x, side.y, 0.0).try_normalize(1e-9).unwrap_or_else(Vector3::x);
        let mut last_error = String::new();
        let mut started = false;
        for attempt in attempt_range {
            if self.cancel.is_cancelled() {
                return r.failed(ReasonCode::Stopped, "stopped");
            }
            r.attempts = attempt;
            let (s, u) = self.config.retry.start_offset_m(attempt);
            let mut pose = start;
            pose.translation.vector += side * s + Vector3::z() * u;
            // Out of reach, start a little closer along the line of sight: the target stays in
            // the middle of the view.
            let mut placed = Err(capstan_robots::Error::Unreachable { position_error_m: 0.0, rotation_error_rad: 0.0 });
            for closer_m in [0.0, 0.05, 0.1] {
                placed = self.world.robot().set_start_pose(&(pose * Isometry3::translation(0.0, 0.0, closer_m)));
                if placed.is_ok() {
                    break;
                }
            }
            if let Err(e) = placed.and_then(|()| self.world.robot().home()) {
                last_error = e.to_string();
                continue;
            }
            started = true;
            let before = match self.world.robot().observe() {
                Ok(o) => o,
                Err(e) => return r.failed(ReasonCode::RobotError, e.to_string()),
            };
            // The frame at contact, for a verifier that looks.
            let mut during: Option<capstan_robots::Observation> = None;
            let mut not_pointed = None;
            let ran = match self.point(&before, pointing_target) {
                Ok(px) => run_cap_skill(
                    self.world.robot(),
                    policy.as_mut(),
                    before.clone(),
                    px,
                    &skill,
                    &self.cancel,
                    &mut |event: &StepEvent<'_>| {
                        if during.is_none() && event.anchor_frozen {
                            during = Some(event.observation.clone());
                        }
                        if let Some(r) = self.recorder.as_mut() {
                            r.log_step(event);
                        }
                    },
                )
                .map(|_| ())
                .map_err(|e| e.to_string()),
                Err(e) => {
                    not_pointed = Some(e.to_string());
                    Err(e.to_string())
                }
            };
            if let Err(e) = ran {
                last_error = e;
            }
            // Let go of a handle before judging: what counts is what stays done.
            if let Some(place) = back_off_from {
                self.back_off(place);
            }
            let after = match self.world.robot().observe() {
                Ok(o) => o,
                Err(e) => return r.failed(ReasonCode::RobotError, e.to_string()),
            };
            let evidence = Evidence { before: Some(&before), during: during.as_ref(), after: &after };
            let judged = match &not_pointed {
                Some(why) => Ok(self.verifier.judge_not_run(&check, why)),
                None => self.judge(&check, &evidence),
            };
            let judgement = match judged {
                Ok(j) => j,
                Err(e) => return r.failed(ReasonCode::VerifierFailed, e.to_string()),
            };
            let verdict = judgement.verdict;
            r.judgements.push(judgement);
            if verdict == Verdict::Pass {
                r.success = true;
                r.reason = None;
                r.message = format!("{} {check_target}: done in {attempt} attempt(s)", task.name());
                return r;
            }
            if !self.config.retry.should_retry(attempt, verdict) {
                break;
            }
        }
        if !started {
            return r.failed(ReasonCode::Unreachable, format!("every start pose was out of reach: {last_error}"));
        }
        let detail = if last_error.is_empty() { String::new() } else { format!(" (last error: {last_error})") };
        let message = format!("{} {check_target} failed after {} attempts{detail}", task.name(), r.attempts);
        r.failed(ReasonCode::AttemptsExhausted, message)
    }

    fn drop_at(&mut self, call: &ToolCall, place_name: Option<&str>) -> ToolResult {
        let r = ToolResult::new(call);
        let Some(object) = self.holding.clone() else {
            return r.failed(ReasonCode::WrongHandState, "nothing is held; pick something up first");
        };
        let mut r = r;
        let place = match place_name {
            None => None,
            Some(name) => match self.place(name) {
                Some(p) => Some(p),
                None => {
                    return r.failed(
                        ReasonCode::UnknownTarget,
                        format!(
                            "there is no place {name:?}; places: {}",
                            self.map.places.iter().map(|p| p.name.as_str()).collect::<Vec<_>>().join(", ")
                        ),
                    );
                }
            },
        };
        let config = DropConfig { point_down_before_release: true, ..DropConfig::default() };
        // The frame the release point was found in, for the verifier.
        let mut before = None;
        // The carry to a release point can run into a joint limit on the way: then stand a
        // little further back or closer and try again, the object still in the hand.
        for (k, shift_m) in DROP_STANDOFF_SHIFTS_M.iter().enumerate() {
            r.attempts = k + 1;
            let release = match &place {
                None => None,
                Some(p) => match self.release_point_at(p, p.standoff_m + shift_m, k > 0) {
                    Ok((pt, seen)) => {
                        before = Some(seen);
                        Some(pt)
                    }
                    Err((code, msg)) => return r.failed(code, msg),
                },
            };
            match run_drop(self.world.robot(), release, &config, &self.cancel) {
                Ok(_) => break,
                Err(capstan_skills::SkillError::Robot(e @ capstan_robots::Error::Unreachable { .. })) => {
                    if place.is_none() || k + 1 == DROP_STANDOFF_SHIFTS_M.len() {
                        return r.failed(ReasonCode::Unreachable, format!("drop failed: {e}"));
                    }
                }
                Err(e) => return r.failed(ReasonCode::RobotError, format!("drop failed: {e}")),
            }
        }
        // Let it land, and draw the open hand back towards the base, clear of what was released
        // (an arm with no lift left cannot rise away from it).
        for _ in 0..4 {
            let _ = self.world.robot().command_gripper(1.0);
        }
        if let Ok(base) = self.world.robot().world_from_base() {
            let mut back = self.world.proprioception().world_from_camera;
            back.translation.vector -= base.rotation * -Vector3::y() * RELEASE_WITHDRAW_M;
            self.move_camera(&back, 1.0, 6);
        }
        self.holding = None;
        let Some(p) = place else {
            r.success = true;
            r.message = format!("released the {object}");
            return r;
        };
        self.object_places.push((object.clone(), p.name.clone()));
        // The verifier judges the drop from the frames before and after the release, like every
        // other skill.
        let after = match self.world.robot().observe() {
            Ok(o) => o,
            Err(e) => return r.failed(ReasonCode::RobotError, e.to_string()),
        };
        let into = p.kind == PlaceKind::Container;
        let check = Check::drop(&object, &p.name, into);
        let judged = self.judge(&check, &Evidence { before: before.as_ref(), during: None, after: &after });
        let judgement = match judged {
            Ok(j) => j,
            Err(e) => return r.failed(ReasonCode::VerifierFailed, e.to_string()),
        };
        let verdict = judgement.verdict;
        r.judgements.push(judgement);
        if verdict == Verdict::Pass {
            r.success = true;
            r.message = format!("released the {object} {} the {}", if into { "into" } else { "onto" }, p.name);
            r
        } else {
            r.failed(
                ReasonCode::NotAchieved,
                format!("released the {object}, but it is not {} the {}", if into { "in" } else { "on" }, p.name),
            )
        }
    }

    /// Whether the arm reaches a camera pose from where the base stands now.
    fn reachable(&mut self, world_from_camera: &Isometry3<f64>) -> bool {
        self.world.reaches(world_from_camera)
    }

    /// Looks at a place from its station for a drop there, `standoff_m` out (`restation`: drive
    /// there even when already close), and finds where to release over it.
    fn release_point_at(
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
    fn within_reach(place: &MapPlace, point: Point3<f64>) -> Point3<f64> {
        if place.kind != PlaceKind::Surface {
            return point;
        }
        let depth_m = -place.out_m(&point);
        point + place.towards_robot() * (depth_m - depth_m.clamp(MIN_RELEASE_DEPTH_M, MAX_RELEASE_DEPTH_M))
    }

    fn move_base(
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
        let obstacles = match self.world.obstacles(BASE_HEIGHT_M) {
            Ok(o) => o,
            Err(e) => return r.failed(ReasonCode::RobotError, e.to_string()),
        };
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

/// Height of the Stretch base, m: fronts whose bottom is above it swing over the base.
pub const BASE_HEIGHT_M: f64 = 0.25;
