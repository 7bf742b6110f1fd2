//! The executor: validate a tool call, go where its target is, point, run the skill, verify, and
//! retry per the retry policy; return a typed result to the planner. Motions run strictly one at a
//! time (a call returns only when the robot is still).
//!
//! It drives a Stretch through a [`MissionWorld`] (the simulator in process, one served over the
//! bridge, or a real robot) with the robot's [`Map`]: named places with their stations, doors and
//! drawers, and where each object is stored, from the map at the start and from the executor's
//! own drops afterwards. Everything it knows comes from the robot's sensors and kinematics, the
//! map, and what the pointer (`look`, `point`) and the verifier answer.

use std::time::Duration;

use capstan_robots::map::{Map, MapPlace};
use capstan_robots::{Observation, Pixel, Robot};
use capstan_skills::ContactPolicy;
use capstan_skills::runner::{CancelToken, CapSkillConfig, CapTask, SkillReport, StepEvent, run_cap_skill};
use capstan_tools_schema::{ToolCall, parse_tool_call_value};
use capstan_verifier::{Check, Evidence, Judgement, PartFront, RetryPolicy, StepState, Verdict, Verifier};
use capstan_vlm::Pointer;
use nalgebra::{Isometry3, Point3, Vector3};
use serde::{Deserialize, Serialize};

mod station;
mod tools;

use crate::mission_world::MissionWorld;
use crate::obstacles::ObstacleMemory;
use crate::recording::{Recorder, Topic};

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

/// What a skill step tells a verifier: the pose and aperture it observed, the gripper command
/// it sent.
fn step_state(event: &StepEvent<'_>) -> StepState {
    StepState {
        world_from_camera: event.observation.world_from_camera,
        gripper_aperture: event.observation.gripper_aperture,
        gripper_command: event.command.gripper,
    }
}

/// A CAP skill's run with what a verifier judges it by.
#[derive(Debug)]
pub struct WatchedRun {
    /// The runner's report, or why the skill failed.
    pub report: capstan_skills::Result<SkillReport>,
    /// The first frame after the anchor froze: the frame at contact.
    pub during: Option<Observation>,
    /// The arm and gripper at every step.
    pub steps: Vec<StepState>,
}

/// Runs a CAP skill from `first` at `contact`, keeping the frame at contact and every step for
/// the verifier; `on_step` sees each step as well (a recorder, an evaluation's observer).
pub fn run_watched(
    robot: &mut dyn Robot,
    policy: &mut dyn ContactPolicy,
    first: Observation,
    contact: Pixel,
    config: &CapSkillConfig,
    cancel: &CancelToken,
    on_step: &mut dyn FnMut(&StepEvent<'_>),
) -> WatchedRun {
    let (mut during, mut steps) = (None, Vec::new());
    let report = run_cap_skill(robot, policy, first, contact, config, cancel, &mut |event: &StepEvent<'_>| {
        if during.is_none() && event.anchor_frozen {
            during = Some(event.observation.clone());
        }
        steps.push(step_state(event));
        on_step(event);
    });
    WatchedRun { report, during, steps }
}

/// What `look` tells the planner of the names the perception model gave.
pub fn look_message(seen: &[String]) -> String {
    if seen.is_empty() { "nothing recognisable in view".into() } else { format!("{LOOK_PREFIX}{}", seen.join(", ")) }
}

/// The names a `look` result's message reports (none when nothing was recognised).
pub fn seen_in(message: &str) -> Vec<&str> {
    let names = message.strip_prefix(LOOK_PREFIX).unwrap_or("");
    names.split(", ").map(str::trim).filter(|n| !n.is_empty()).collect()
}

const LOOK_PREFIX: &str = "I see: ";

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
    /// Where the hand let go of each open door's handle, by its own proprioception (the grasp
    /// point when the Open that opened it ended): the first place a Close looks for it. Within a
    /// Close call, a push that falls short replaces it with where that push let go.
    released_handles: Vec<(String, Point3<f64>)>,
    /// Where the grasp point was when the last attempt that let go of a handle ended, within
    /// the last call of [`Self::attempts`].
    last_release: Option<Point3<f64>>,
    /// What the base keeps clear of.
    obstacles: ObstacleMemory,
    cancel: CancelToken,
    seed: u64,
    recorder: Option<Recorder>,
}

/// How one attempt went: its verdict, and the error that cut it short, if one did.
struct Attempted {
    judgement: Judgement,
    error: Option<String>,
    /// The pointer did not see the target from the start: it moved or left the view.
    unseen: bool,
    /// The skill ran (the pointer found the target).
    ran: bool,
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
    /// End the run after an attempt whose start did not show the target, with reason
    /// `NotVisible`, so that the caller looks for it again (a knocked object has moved).
    stop_when_unseen: bool,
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
        let obstacles = ObstacleMemory::new(map.obstacles(), BASE_HEIGHT_M);
        Self {
            obstacles,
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
            released_handles: Vec::new(),
            last_release: None,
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

    /// The camera's frame now; what its depth shows on the floor is remembered for driving.
    fn observe(&mut self) -> capstan_robots::Result<capstan_robots::Observation> {
        let obs = self.world.robot().observe()?;
        self.obstacles.see(&obs);
        Ok(obs)
    }

    /// A contact pixel for `target` from the pointer, its model calls recorded, and the frame it
    /// was asked about (a view that did not show the target is evidence of why a call failed).
    fn point(&mut self, observation: &capstan_robots::Observation, target: &str) -> capstan_vlm::Result<Pixel> {
        if let Some(r) = self.recorder.as_mut() {
            r.log_observation(observation);
        }
        self.ask_pointer(|pointer| pointer.point(observation, target))
    }

    /// Asks the perception model, the robot resting meanwhile (an answer can take seconds), and
    /// records its model calls.
    fn ask_pointer<T>(&mut self, ask: impl FnOnce(&mut dyn Pointer) -> T) -> T {
        self.world.rest();
        let answer = ask(self.pointer.as_mut());
        for exchange in self.pointer.take_exchanges() {
            self.record(Topic::Model, exchange);
        }
        answer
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

    /// The camera's image now, as PNG (what a client sees after a call).
    pub fn camera_png(&mut self) -> crate::Result<Vec<u8>> {
        Ok(capstan_robots::rgb_png(&self.observe()?.rgb))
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
        let mut result = match tools::SKILLS.iter().find(|(name, _)| *name == call.name()) {
            Some((_, run)) => run(self, call),
            None => {
                ToolResult::new(call).failed(ReasonCode::InvalidCall, "this tool is not supported by this executor")
            }
        };
        result.steps = self.actions().saturating_sub(before);
        // The planner thinks next: the robot waits.
        self.world.rest();
        result
    }

    /// The tools this executor runs, by name.
    pub fn tools() -> impl Iterator<Item = &'static str> {
        tools::SKILLS.iter().map(|(name, _)| *name)
    }

    /// Point, run, verify, retry: the core loop of every CAP call.
    fn attempts(
        &mut self,
        mut r: ToolResult,
        spec: &AttemptSpec<'_>,
        attempt_range: std::ops::RangeInclusive<usize>,
    ) -> ToolResult {
        let mut check = Check::new(spec.task.name(), spec.check_target);
        check.front = spec.back_off_from.map(|place| PartFront {
            point_world_m: place.front_world().into(),
            outward_world: place.towards_robot().into(),
        });
        let mut policy = (self.policies)(spec.task);
        // Where these attempts let go of a handle, if one does; none yet.
        self.last_release = None;
        let mut last_error = String::new();
        let mut started = false;
        let last_attempt = *attempt_range.end();
        for attempt in attempt_range {
            if self.cancel.is_cancelled() {
                return r.failed(ReasonCode::Stopped, "stopped");
            }
            r.attempts = attempt;
            if let Err(e) = self.place_start(&spec.start, attempt) {
                last_error = e;
                continue;
            }
            started = true;
            let attempted = match self.attempt_once(spec, &check, policy.as_mut()) {
                Ok(a) => a,
                Err((code, message)) => return r.failed(code, message),
            };
            if let Some(e) = attempted.error {
                last_error = e;
            }
            // A stopped attempt is not judged a success, whatever the scene shows.
            if self.cancel.is_cancelled() {
                r.judgements.push(attempted.judgement);
                return r.failed(ReasonCode::Stopped, "stopped");
            }
            let verdict = attempted.judgement.verdict;
            r.judgements.push(attempted.judgement);
            if verdict == Verdict::Pass {
                r.success = true;
                r.reason = None;
                r.message = format!("{} {}: done in {attempt} attempt(s)", spec.task.name(), spec.check_target);
                return r;
            }
            if spec.task == CapTask::Pick && attempted.ran {
                self.let_go_upwards();
            }
            if attempted.unseen && spec.stop_when_unseen && attempt < last_attempt {
                return r.failed(ReasonCode::NotVisible, last_error);
            }
            if !self.config.retry.should_retry(attempt, verdict) {
                break;
            }
        }
        if !started {
            return r.failed(ReasonCode::Unreachable, format!("every start pose was out of reach: {last_error}"));
        }
        let detail = if last_error.is_empty() { String::new() } else { format!(" (last error: {last_error})") };
        let message =
            format!("{} {} failed after {} attempts{detail}", spec.task.name(), spec.check_target, r.attempts);
        r.failed(ReasonCode::AttemptsExhausted, message)
    }

    /// Puts the arm at attempt `attempt`'s start: `start` moved by the retry policy's schedule
    /// (sideways in the view and up), a little closer along the line of sight where that is
    /// out of reach (the target stays in the middle of the view); then homes there.
    fn place_start(&mut self, start: &Isometry3<f64>, attempt: usize) -> std::result::Result<(), String> {
        let side = start.rotation * Vector3::x();
        let side = Vector3::new(side.x, side.y, 0.0).try_normalize(1e-9).unwrap_or_else(Vector3::x);
        let (s, u) = self.config.retry.start_offset_m(attempt);
        let mut pose = *start;
        pose.translation.vector += side * s + Vector3::z() * u;
        let mut placed = Err(capstan_robots::Error::Unreachable { position_error_m: 0.0, rotation_error_rad: 0.0 });
        for closer_m in [0.0, 0.05, 0.1] {
            placed = self.world.robot().set_start_pose(&(pose * Isometry3::translation(0.0, 0.0, closer_m)));
            if placed.is_ok() {
                break;
            }
        }
        placed.and_then(|()| self.world.robot().home()).map_err(|e| e.to_string())
    }

    /// One attempt from the start pose: observe, point, run the skill (every step recorded and
    /// kept for the verifier), let go of a handle, observe again, and judge. A robot or
    /// verifier failure ends the call.
    fn attempt_once(
        &mut self,
        spec: &AttemptSpec<'_>,
        check: &Check,
        policy: &mut dyn ContactPolicy,
    ) -> std::result::Result<Attempted, (ReasonCode, String)> {
        let robot_error = |e: capstan_robots::Error| (ReasonCode::RobotError, e.to_string());
        let before = self.observe().map_err(robot_error)?;
        let skill = CapSkillConfig::for_task(spec.task);
        // The frame at contact, and the arm and gripper at every step, for the verifier.
        let (mut during, mut steps) = (None, Vec::new());
        let mut check = check.clone();
        let mut error = None;
        let pointed = self.point(&before, spec.pointing_target);
        if let Ok(px) = &pointed {
            let recorder = &mut self.recorder;
            let ran =
                run_watched(self.world.robot(), policy, before.clone(), *px, &skill, &self.cancel, &mut |event| {
                    if let Some(r) = recorder.as_mut() {
                        r.log_step(event);
                    }
                });
            match ran.report {
                Ok(report) => check.anchor_world_m = Some(report.anchor_world),
                Err(e) => error = Some(e.to_string()),
            }
            (during, steps) = (ran.during, ran.steps);
        }
        // Let go of a handle before judging: what counts is what stays done.
        if let Some(place) = spec.back_off_from {
            let world_from_camera = self.world.proprioception().world_from_camera;
            self.last_release = Some(world_from_camera * Point3::from(capstan_skills::grasp::TCP_CAMERA));
            self.back_off(place);
        }
        let after = self.observe().map_err(robot_error)?;
        let judged = match &pointed {
            Err(why) => {
                error = Some(why.to_string());
                Ok(self.verifier.judge_not_run(&check, &why.to_string()))
            }
            Ok(_) => self.judge(
                &check,
                &Evidence { before: Some(&before), during: during.as_ref(), after: &after, steps: &steps },
            ),
        };
        let judgement = judged.map_err(|e| (ReasonCode::VerifierFailed, e.to_string()))?;
        let unseen = matches!(pointed, Err(capstan_vlm::VlmError::NotVisible { .. }));
        Ok(Attempted { judgement, error, unseen, ran: pointed.is_ok() })
    }
}

/// Height of the Stretch base, m: fronts whose bottom is above it swing over the base.
pub const BASE_HEIGHT_M: f64 = 0.25;
