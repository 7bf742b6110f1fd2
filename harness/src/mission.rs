//! Mission files: a scene, a robot, a request or a script of tool calls, and the stages whose
//! success the simulator checks, in TOML; and the trial runner that plays one from a seed.
//!
//! ```toml
//! name = "coffee"
//! scene = "kitchen"            # a built-in scene, or a scene file relative to this file
//! robot = "stretch3"
//! request = "get the coffee beans from the cabinet and put them on the table"
//!
//! [[stage]]
//! name = "Open cabinet"
//! check = { open = "cabinet door" }
//! ```
//!
//! Stages count in order, as in the paper's tables: a stage is reached after the first call at
//! which its check holds and every stage before it has been reached.

use std::path::{Path, PathBuf};

use capstan_agent::episode::{EpisodeLog, OfflinePlanner, Planner, RawCall, ScriptedPlanner, run_episode};
use capstan_agent::executor::{Components, Executor, ExecutorConfig, ToolResult};
use capstan_agent::mission_world::MissionWorld;
use capstan_agent::planner::SceneVocabulary;
use capstan_agent::recording::{Recorder, Topic};
use capstan_robots::map::{Map, MapPlace, PlaceKind, StoredObject};
use capstan_sim::mission::{MapError, SceneFile};
use capstan_sim::stretch::Odometry;
use capstan_sim::truth::{SceneTruth, TruthHandle};
use capstan_skills::runner::CancelToken;
use capstan_verifier::Check;
use serde::{Deserialize, Serialize};

use crate::components::{Knowledge, PointerKind, PolicyKind, VerifierKind};
use crate::mission_world::{MissionRobot, MissionSpec};
use crate::oracles::{check_holds, object_at, object_held};
use crate::scoring::{ScoredJudgement, ScoredVerifier, TruthAnnotator, TruthLog};
use crate::{HarnessError, Result};

/// The paper's coffee-beans mission.
pub const COFFEE_MISSION: &str = include_str!("../missions/coffee.toml");
/// The paper's clear-table mission.
pub const CLEAR_TABLE_MISSION: &str = include_str!("../missions/clear_table.toml");
/// The mug from the top drawer onto the counter, and the drawer closed.
pub const MUG_DRAWER_MISSION: &str = include_str!("../missions/mug_drawer.toml");
/// Two objects from two cabinets onto the table, both doors closed.
pub const SET_TABLE_MISSION: &str = include_str!("../missions/set_table.toml");
/// Everything on the counter into the bin, the look-alikes on the table left alone.
pub const CLEAR_COUNTER_MISSION: &str = include_str!("../missions/clear_counter.toml");

/// The built-in missions' names, as [`MissionFile::builtin`] takes them.
pub const BUILTIN_MISSIONS: [&str; 5] = ["coffee", "clear_table", "mug_drawer", "set_table", "clear_counter"];

/// A simulator predicate a stage is judged by.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum StageCheck {
    /// The door or drawer is open (at least half way).
    Open(String),
    /// The door or drawer is closed (within 5% of its range).
    Closed(String),
    /// The object is lifted above its support (3 cm and more).
    Held(String),
    /// The object rests on the table.
    OnTable(String),
    /// The object is in the bin.
    InBin(String),
    /// At least this many objects are in the bin.
    InBinCount(usize),
    /// The object rests at the place: `on = ["red mug", "counter"]` (a surface, or the bin).
    On([String; 2]),
    /// Every object that started at this place is in the bin.
    AllInBin(String),
    /// Every object that started at this place is still where it started (within
    /// [`UNMOVED_TOLERANCE_M`]). Judged once more when the trial ends: a later knock undoes it.
    Unmoved(String),
}

/// How far an object may be from where it started and still count as unmoved, m (a touch that
/// nudges it a little is forgiven; a push or a pick is not).
pub const UNMOVED_TOLERANCE_M: f64 = 0.03;

impl std::fmt::Display for StageCheck {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            StageCheck::Open(p) => write!(f, "{p} open"),
            StageCheck::Closed(p) => write!(f, "{p} closed"),
            StageCheck::Held(o) => write!(f, "{o} held"),
            StageCheck::OnTable(o) => write!(f, "{o} on the table"),
            StageCheck::InBin(o) => write!(f, "{o} in the bin"),
            StageCheck::InBinCount(n) => write!(f, "{n} object(s) in the bin"),
            StageCheck::On([o, p]) => write!(f, "{o} at the {p}"),
            StageCheck::AllInBin(p) => write!(f, "everything from the {p} in the bin"),
            StageCheck::Unmoved(p) => write!(f, "everything on the {p} where it was"),
        }
    }
}

/// One stage of a mission.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Stage {
    /// Name in the table ("Pick bag").
    pub name: String,
    /// What the simulator must show.
    pub check: StageCheck,
}

/// One call of a mission script.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScriptCall {
    /// Tool name.
    pub tool: String,
    /// Arguments; an empty table when left out.
    #[serde(default = "empty_object")]
    pub arguments: serde_json::Value,
}

fn empty_object() -> serde_json::Value {
    serde_json::Value::Object(serde_json::Map::new())
}

fn default_robot() -> String {
    "stretch3".into()
}

/// A mission file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MissionFile {
    /// Name ("coffee").
    pub name: String,
    /// What it is, in words.
    #[serde(default)]
    pub description: String,
    /// A built-in scene name ("kitchen", "clear_table") or a scene file, relative to the
    /// mission file.
    pub scene: String,
    /// The robot ("stretch3", the only mobile manipulator in the simulator so far).
    #[serde(default = "default_robot")]
    pub robot: String,
    /// A request for the offline planner; or give `script`.
    #[serde(default)]
    pub request: Option<String>,
    /// Tool calls to run in order; or give `request`.
    #[serde(default)]
    pub script: Vec<ScriptCall>,
    /// The stages, in order.
    #[serde(default, rename = "stage")]
    pub stages: Vec<Stage>,
    /// Where the file was read from (to resolve a scene path), not part of the file.
    #[serde(skip)]
    pub dir: Option<PathBuf>,
}

impl MissionFile {
    /// Parses and checks a mission file's text.
    pub fn from_toml(text: &str) -> Result<Self> {
        let m: MissionFile =
            toml::from_str(text).map_err(|e| HarnessError::InvalidConfig(format!("mission file: {e}")))?;
        m.validate()?;
        Ok(m)
    }

    /// Reads a mission file.
    pub fn from_path(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| HarnessError::InvalidConfig(format!("cannot read {}: {e}", path.display())))?;
        let mut m =
            Self::from_toml(&text).map_err(|e| HarnessError::InvalidConfig(format!("{}: {e}", path.display())))?;
        m.dir = path.parent().map(Path::to_path_buf);
        Ok(m)
    }

    /// A built-in mission (one of [`BUILTIN_MISSIONS`]).
    pub fn builtin(name: &str) -> Result<Self> {
        match name {
            "coffee" => Self::from_toml(COFFEE_MISSION),
            "clear_table" => Self::from_toml(CLEAR_TABLE_MISSION),
            "mug_drawer" => Self::from_toml(MUG_DRAWER_MISSION),
            "set_table" => Self::from_toml(SET_TABLE_MISSION),
            "clear_counter" => Self::from_toml(CLEAR_COUNTER_MISSION),
            other => Err(HarnessError::InvalidConfig(format!(
                "no built-in mission {other:?}; the built-in ones are {}, or give a file",
                BUILTIN_MISSIONS.join(", ")
            ))),
        }
    }

    /// A built-in mission by name, or a file.
    pub fn load(name_or_path: &str) -> Result<Self> {
        let path = Path::new(name_or_path);
        if path.extension().is_some() || path.exists() { Self::from_path(path) } else { Self::builtin(name_or_path) }
    }

    fn validate(&self) -> Result<()> {
        match (&self.request, self.script.is_empty()) {
            (Some(_), false) => {
                return Err(HarnessError::InvalidConfig("give either `request` or `script`, not both".into()));
            }
            (None, true) => return Err(HarnessError::InvalidConfig("give a `request` or a `script`".into())),
            _ => {}
        }
        if self.robot != "stretch3" {
            return Err(HarnessError::InvalidConfig(format!(
                "robot {:?} is not available in the simulator; use \"stretch3\"",
                self.robot
            )));
        }
        // Stage tables and analyses key on the name: two stages of one name would read as one.
        for (i, stage) in self.stages.iter().enumerate() {
            if stage.name.trim().is_empty() {
                return Err(HarnessError::InvalidConfig(format!("stage {} has no name", i + 1)));
            }
            if self.stages[..i].iter().any(|s| s.name == stage.name) {
                return Err(HarnessError::InvalidConfig(format!("stage {:?} appears twice", stage.name)));
            }
        }
        if let Some(bad) = self.script.iter().position(|c| !c.arguments.is_object()) {
            return Err(HarnessError::InvalidConfig(format!(
                "script call {} has arguments that are not a table",
                bad + 1
            )));
        }
        Ok(())
    }

    /// Checks that every stage names a door, drawer or object the scene has (a stage about
    /// something else could never be reached).
    pub fn check_stages(&self, map: &Map) -> Result<()> {
        for stage in &self.stages {
            let (about, known) = match &stage.check {
                StageCheck::Open(p) | StageCheck::Closed(p) => (format!("{p:?}"), map.part(p).is_some()),
                StageCheck::Held(o) | StageCheck::OnTable(o) | StageCheck::InBin(o) => {
                    (format!("{o:?}"), map.stored_at(o).is_some())
                }
                StageCheck::InBinCount(n) => (format!("{n} objects"), *n <= map.inventory.len()),
                StageCheck::On([o, p]) => {
                    (format!("{o:?} at {p:?}"), map.stored_at(o).is_some() && map.place(p).is_some())
                }
                StageCheck::AllInBin(p) | StageCheck::Unmoved(p) => {
                    (format!("the objects at {p:?}"), map.inventory.iter().any(|s| s.place == *p))
                }
            };
            if !known {
                let objects = map.inventory.iter().map(|s| s.object.as_str());
                let has: Vec<&str> = objects.chain(map.parts.iter().map(|p| p.name.as_str())).collect();
                return Err(HarnessError::InvalidConfig(format!(
                    "stage {:?} asks about {about}, which scene {:?} does not have (it has {})",
                    stage.name,
                    map.name,
                    has.join(", ")
                )));
            }
        }
        Ok(())
    }

    /// The scene file this mission runs in.
    pub fn scene_file(&self) -> Result<SceneFile> {
        load_scene(&self.scene, self.dir.as_deref())
    }
}

/// A built-in scene by name, or a scene file (relative to `dir` when given).
pub fn load_scene(name_or_path: &str, dir: Option<&Path>) -> Result<SceneFile> {
    let path = Path::new(name_or_path);
    if path.extension().is_none() && !path.exists() {
        return Ok(SceneFile::builtin(name_or_path)?);
    }
    let full = match dir {
        Some(d) if path.is_relative() => d.join(path),
        _ => path.to_path_buf(),
    };
    let text = std::fs::read_to_string(&full)
        .map_err(|e| HarnessError::InvalidConfig(format!("cannot read scene {}: {e}", full.display())))?;
    Ok(SceneFile::from_toml(&text)?)
}

/// The names a planner may use with a map: what its inventory lists, its doors and drawers,
/// its places.
pub fn vocabulary(map: &Map) -> SceneVocabulary {
    SceneVocabulary {
        objects: map.inventory.iter().map(|s| s.object.clone()).collect(),
        articulated: map.parts.iter().map(|p| p.name.clone()).collect(),
        places: map.places.iter().map(|p| p.name.clone()).collect(),
        object_places: map.inventory.iter().map(|s| (s.object.clone(), s.place.clone())).collect(),
        part_places: map.parts.iter().map(|p| (p.name.clone(), p.place.clone())).collect(),
        seen_open: None,
    }
}

/// What the stage checks of one trial are judged against besides the scene now: the places, and
/// where each object started (the map's inventory and the simulator's truth at the start).
#[derive(Debug, Clone, Copy)]
pub struct StageContext<'a> {
    /// The scene's places.
    pub places: &'a [MapPlace],
    /// Which place each object started at.
    pub inventory: &'a [StoredObject],
    /// The scene when the trial started.
    pub start: &'a SceneTruth,
}

impl StageContext<'_> {
    /// The objects that started at `place`.
    fn objects_from<'b>(&'b self, place: &'b str) -> impl Iterator<Item = &'b str> + 'b {
        self.inventory.iter().filter(move |s| s.place == place).map(|s| s.object.as_str())
    }
}

/// Whether a stage's check holds in the simulator's ground truth `truth` of a trial.
pub fn stage_holds(truth: &SceneTruth, context: &StageContext<'_>, check: &StageCheck) -> bool {
    let places = context.places;
    let first_of = |kind: PlaceKind| places.iter().find(|p| p.kind == kind);
    let named = |name: &str| places.iter().find(|p| p.name == name);
    let in_bin = |o: &str| object_at(truth, o, first_of(PlaceKind::Container));
    match check {
        StageCheck::Open(p) => check_holds(&Check::new("open", p), truth, places) == Some(true),
        StageCheck::Closed(p) => check_holds(&Check::new("close", p), truth, places) == Some(true),
        StageCheck::Held(o) => object_held(truth, o),
        StageCheck::OnTable(o) => object_at(truth, o, named("table")),
        StageCheck::InBin(o) => in_bin(o),
        StageCheck::InBinCount(n) => truth.objects.iter().filter(|s| s.in_bin).count() >= *n,
        StageCheck::On([o, p]) => object_at(truth, o, named(p)),
        StageCheck::AllInBin(p) => context.objects_from(p).all(in_bin),
        StageCheck::Unmoved(p) => context.objects_from(p).all(|o| {
            let (Some(now), Some(then)) = (truth.object(o), context.start.object(o)) else { return false };
            (now.world_from_object.translation.vector - then.world_from_object.translation.vector).norm()
                <= UNMOVED_TOLERANCE_M
        }),
    }
}

/// How one stage went in one trial.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageOutcome {
    /// The stage's name.
    pub name: String,
    /// Whether it was reached.
    pub reached: bool,
    /// The call (0-based) after which it was reached.
    pub at_call: Option<usize>,
    /// Attempts of the call that reached it.
    pub attempts: Option<usize>,
}

/// A call as executed (it reads as its [`ToolResult`]), with the simulator's truth beside each
/// verdict.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScoredCall {
    /// What the executor returned (and the planner was told).
    #[serde(flatten)]
    pub result: ToolResult,
    /// Whether each verdict's check truly held when it was judged, in the order of
    /// `judgements` (`None`: unknown).
    pub verdict_truths: Vec<Option<bool>>,
}

impl ScoredCall {
    /// `result` with the truths of its verdicts, in order.
    pub fn new(result: &ToolResult, truths: &[Option<bool>]) -> Self {
        let n = result.judgements.len();
        let verdict_truths = truths.iter().copied().chain(std::iter::repeat(None)).take(n).collect();
        Self { result: result.clone(), verdict_truths }
    }

    /// Every verdict with its truth.
    pub fn scored(&self) -> impl Iterator<Item = ScoredJudgement> + '_ {
        self.result
            .judgements
            .iter()
            .zip(&self.verdict_truths)
            .map(|(j, t)| ScoredJudgement { judgement: j.clone(), ground_truth: *t })
    }
}

impl std::ops::Deref for ScoredCall {
    type Target = ToolResult;

    fn deref(&self) -> &ToolResult {
        &self.result
    }
}

/// A trial's episode: every call as executed and scored, and how it ended.
pub type ScoredEpisode = EpisodeLog<ScoredCall>;

/// One trial of a mission.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrialReport {
    /// The trial's seed (scene and noise).
    pub seed: u64,
    /// Every stage's outcome, in order.
    pub stages: Vec<StageOutcome>,
    /// Every call as executed and how the episode ended.
    pub episode: ScoredEpisode,
    /// Whether every stage was reached.
    pub success: bool,
    /// Verdicts that called a failure a success (from the recorded ground truth).
    pub false_positives: usize,
    /// Verdicts that called a success a failure.
    pub false_negatives: usize,
    /// Whether a false positive came before the first stage that was not reached: the
    /// verifier's mistake let the mission go on as if that stage had worked.
    pub failed_from_false_positive: bool,
}

/// Tracks stage progress call by call.
#[derive(Debug, Clone)]
struct StageTracker {
    stages: Vec<StageOutcome>,
}

impl StageTracker {
    fn new(stages: &[Stage]) -> Self {
        Self {
            stages: stages
                .iter()
                .map(|s| StageOutcome { name: s.name.clone(), reached: false, at_call: None, attempts: None })
                .collect(),
        }
    }

    /// Marks the stages reached after a call.
    fn update(
        &mut self,
        checks: &[Stage],
        truth: &SceneTruth,
        context: &StageContext<'_>,
        call_index: usize,
        attempts: usize,
    ) {
        for (i, stage) in checks.iter().enumerate() {
            if self.stages[i].reached {
                continue;
            }
            if i > 0 && !self.stages[i - 1].reached {
                break;
            }
            if stage_holds(truth, context, &stage.check) {
                self.stages[i].reached = true;
                self.stages[i].at_call = Some(call_index);
                self.stages[i].attempts = Some(attempts);
            } else {
                break;
            }
        }
    }

    /// At the trial's end: an `unmoved` stage that no longer holds is not reached, nor is any
    /// stage after it (the robot knocked what it had left alone).
    fn finish(&mut self, checks: &[Stage], truth: &SceneTruth, context: &StageContext<'_>) {
        let undone = checks.iter().zip(&self.stages).position(|(stage, outcome)| {
            outcome.reached
                && matches!(stage.check, StageCheck::Unmoved(_))
                && !stage_holds(truth, context, &stage.check)
        });
        for outcome in self.stages.iter_mut().skip(undone.unwrap_or(usize::MAX)) {
            *outcome = StageOutcome { name: outcome.name.clone(), reached: false, at_call: None, attempts: None };
        }
    }
}

/// Makes a trial's planner from the request, the scene's names and the trial's seed (an LLM
/// planner over a provider, for instance).
pub type PlannerFactory<'a> = dyn Fn(&str, &SceneVocabulary, u64) -> Result<Box<dyn Planner>> + 'a;

/// How a mission trial is run: the executor's budgets and retries, and what it perceives and
/// acts with, by name.
#[derive(Debug, Clone)]
pub struct TrialConfig {
    /// The executor's budgets and retries.
    pub executor: ExecutorConfig,
    /// Which policy runs the CAP skills (default: the geometric ones).
    pub policy: PolicyKind,
    /// Which verifier judges them (default: ground truth).
    pub verifier: VerifierKind,
    /// Which pointer gives contact points and says what is in view (default: the oracle).
    pub pointer: PointerKind,
    /// Where the robot is (default: the simulator in this process).
    pub robot: MissionRobot,
    /// How far the robot's map is off (default: 2 cm and 2 degrees per place).
    pub map_error: MapError,
    /// How the base knows where it is (default: odometry drifting 1% and 0.5 degrees per metre).
    pub odometry: Odometry,
}

impl Default for TrialConfig {
    fn default() -> Self {
        Self {
            executor: ExecutorConfig::default(),
            policy: PolicyKind::Geometric,
            verifier: VerifierKind::GroundTruth,
            pointer: PointerKind::Oracle,
            robot: MissionRobot::Sim,
            map_error: MapError::DEFAULT,
            odometry: Odometry::DEFAULT_DRIFT,
        }
    }
}

impl TrialConfig {
    /// What this configuration's figures are obtained with.
    pub fn knowledge(&self) -> Knowledge {
        Knowledge {
            pointer: self.pointer.label(),
            verifier: self.verifier.label(),
            map_error: self.map_error.label(),
            odometry: self.odometry.label(),
        }
    }
}

/// Plays one trial of a mission from `seed`, calling `progress` after every call. With a
/// recorder in `recorder`, the trial is recorded into it (episode boundaries, every call, every
/// skill step, the stages, the simulator's truth beside them) and it is handed back when the
/// trial ends.
pub fn run_trial(
    mission: &MissionFile,
    seed: u64,
    config: &TrialConfig,
    cancel: &CancelToken,
    recorder: &mut Option<Recorder>,
    progress: &mut dyn FnMut(&ToolResult),
) -> Result<TrialReport> {
    run_trial_with(mission, seed, config, cancel, recorder, progress, None)
}

/// A trial's robot in its world: the world, the simulator's truth and the robot's map of it.
pub struct TrialWorld {
    /// Where the robot is.
    pub world: Box<dyn MissionWorld>,
    /// The simulator's truth, for the scorer and the oracles.
    pub truth: TruthHandle,
    /// The robot's map (with the configured error).
    pub map: Map,
}

impl std::fmt::Debug for TrialWorld {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TrialWorld").field("map", &self.map.name).finish()
    }
}

impl TrialWorld {
    /// The Stretch in the scene of `spec`, in process or behind a robot server as `robot` says
    /// (which then builds the scene and sends the map).
    pub fn start(spec: &MissionSpec, robot: &MissionRobot) -> Result<Self> {
        Ok(match robot {
            MissionRobot::Sim => {
                let (world, map) = spec.build(capstan_sim::SimParams::default())?;
                let truth = world.truth().clone();
                Self { world: Box::new(world), truth, map }
            }
            #[cfg(feature = "zenoh")]
            MissionRobot::Remote(host) => {
                let (world, map) = crate::mission_world::RemoteMission::start(host.clone(), spec)?;
                let truth = world.truth().clone();
                Self { world: Box::new(world), truth, map }
            }
        })
    }

    /// An executor for this world with the components `config` names; the truth of every
    /// verdict goes into `log`.
    pub fn executor(
        self,
        config: &TrialConfig,
        seed: u64,
        cancel: &CancelToken,
        log: &TruthLog,
    ) -> Result<(Executor, TruthHandle)> {
        let TrialWorld { world, truth, map } = self;
        let places = map.places.clone();
        let verifier = config.verifier.build(seed, &truth, &places)?;
        let (policy, policy_truth) = (config.policy.clone(), truth.clone());
        let components = Components {
            pointer: config.pointer.build(seed, &truth)?,
            verifier: Box::new(ScoredVerifier::new(verifier, truth.clone(), places, log.clone())),
            policies: Box::new(move |task| policy.build(task, &policy_truth)),
        };
        let executor = Executor::new(world, map, components, config.executor.clone(), seed, cancel.clone());
        Ok((executor, truth))
    }
}

/// The verifier's false positives and negatives in a trial, and whether a trial that missed a
/// stage went on from a call passed on a false positive (the mistake let the mission go on as if
/// it had worked).
fn verifier_mistakes(episode: &ScoredEpisode, stages: &[StageOutcome]) -> (usize, usize, bool) {
    let (mut false_positives, mut false_negatives) = (0, 0);
    let missed_a_stage = stages.iter().any(|s| !s.reached);
    let mut failed_from_false_positive = false;
    for call in &episode.calls {
        for j in call.scored() {
            match (j.judgement.verdict, j.ground_truth) {
                (capstan_verifier::Verdict::Pass, Some(false)) => {
                    false_positives += 1;
                    failed_from_false_positive |= missed_a_stage && call.success;
                }
                (capstan_verifier::Verdict::Fail, Some(true)) => false_negatives += 1,
                _ => {}
            }
        }
    }
    (false_positives, false_negatives, failed_from_false_positive)
}

/// An executor on a fresh trial of `scene` from `seed` with `config`'s components, map error,
/// odometry and robot (for tests and tools that drive the executor call by call).
pub fn trial_executor(scene: &SceneFile, seed: u64, config: &TrialConfig) -> Result<(Executor, TruthHandle)> {
    let spec = MissionSpec { scene: scene.clone(), seed, map_error: config.map_error, odometry: config.odometry };
    TrialWorld::start(&spec, &config.robot)?.executor(config, seed, &CancelToken::new(), &TruthLog::default())
}

/// [`run_trial`] with the planner of a mission's request made by `planner` instead of the
/// offline planner (a scripted mission keeps its script).
pub fn run_trial_with(
    mission: &MissionFile,
    seed: u64,
    config: &TrialConfig,
    cancel: &CancelToken,
    recorder: &mut Option<Recorder>,
    progress: &mut dyn FnMut(&ToolResult),
    planner: Option<&PlannerFactory<'_>>,
) -> Result<TrialReport> {
    let spec =
        MissionSpec { scene: mission.scene_file()?, seed, map_error: config.map_error, odometry: config.odometry };
    let trial = TrialWorld::start(&spec, &config.robot)?;
    let map = trial.map.clone();
    mission.check_stages(&map)?;
    let mut planner: Box<dyn Planner> = match (&mission.request, planner) {
        (Some(request), Some(make)) => make(request, &vocabulary(&map), seed)?,
        (Some(request), None) => Box::new(
            OfflinePlanner::new(request, &vocabulary(&map))
                .map_err(|e| HarnessError::InvalidConfig(format!("the offline planner cannot plan this: {e}")))?,
        ),
        (None, _) => Box::new(ScriptedPlanner::new(
            mission.script.iter().map(|c| RawCall { tool: c.tool.clone(), arguments: c.arguments.clone() }).collect(),
        )),
    };
    let log = TruthLog::default();
    let (mut executor, truth) = trial.executor(config, seed, cancel, &log)?;
    if let Some(mut r) = recorder.take() {
        r.start_trial();
        r.set_annotator(Some(Box::new(TruthAnnotator::new(truth.clone(), log.clone()))));
        executor.set_recorder(Some(r));
        executor.record(
            Topic::Episode,
            serde_json::json!({"event": "start", "mission": mission.name, "seed": seed, "request": mission.request,
                                "scene": mission.scene, "robot": mission.robot, "planner": planner.name()}),
        );
    }
    let mut tracker = StageTracker::new(&mission.stages);
    let start = truth.scene()?;
    let context = StageContext { places: &map.places, inventory: &map.inventory, start: &start };
    let mut scored: Vec<ScoredCall> = Vec::new();
    let mut truths_seen = 0;
    let episode = run_episode(&mut executor, planner.as_mut(), &mut |_, result| {
        let truths: Vec<Option<bool>> =
            (truths_seen..truths_seen + result.judgements.len()).map(|k| log.get(k)).collect();
        truths_seen += truths.len();
        scored.push(ScoredCall::new(result, &truths));
        if let Ok(now) = truth.scene() {
            tracker.update(&mission.stages, &now, &context, scored.len() - 1, result.attempts);
        }
        progress(result);
    });
    if let Ok(now) = truth.scene() {
        tracker.finish(&mission.stages, &now, &context);
    }
    let stages = tracker.stages;
    let success = stages.iter().all(|s| s.reached);
    let episode = episode.with_calls(scored);
    let (false_positives, false_negatives, failed_from_false_positive) = verifier_mistakes(&episode, &stages);
    let report =
        TrialReport { seed, stages, episode, success, false_positives, false_negatives, failed_from_false_positive };
    for (i, stage) in report.stages.iter().enumerate() {
        executor.record(Topic::Stage, serde_json::json!({"seed": seed, "index": i, "stage": stage}));
    }
    executor.record(
        Topic::Episode,
        serde_json::json!({"event": "end", "mission": mission.name, "seed": seed, "end": report.episode.end,
                            "success": report.success, "calls": report.episode.calls.len(),
                            "false_positives": report.false_positives, "false_negatives": report.false_negatives,
                            "failed_from_false_positive": report.failed_from_false_positive,
                            "wall_s": report.episode.wall_s}),
    );
    *recorder = executor.take_recorder();
    if let Some(r) = recorder.as_mut() {
        r.set_annotator(None);
        r.flush();
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use capstan_agent::executor::ReasonCode;

    use super::*;

    #[test]
    fn the_shipped_missions_parse_and_bad_files_name_the_problem() {
        let coffee = MissionFile::builtin("coffee").unwrap();
        assert_eq!(coffee.scene, "kitchen");
        assert!(coffee.request.is_some());
        assert_eq!(coffee.stages.len(), 4);
        let clear = MissionFile::builtin("clear_table").unwrap();
        assert_eq!(clear.stages.last().unwrap().check, StageCheck::InBinCount(5));
        for (text, needle) in [
            ("name = \"x\"\nscene = \"kitchen\"\n", "request"),
            ("name = \"x\"\nscene = \"kitchen\"\nrequest = \"a\"\n[[script]]\ntool = \"look\"\n", "not both"),
            ("name = \"x\"\nscene = \"kitchen\"\nrequest = \"a\"\nrobot = \"franka\"\n", "franka"),
            (
                "name = \"x\"\nscene = \"kitchen\"\nrequest = \"a\"\n[[stage]]\nname = \"s\"\ncheck = { ajar = \"d\" }\n",
                "ajar",
            ),
            ("name = \"x\"\nscene = \"kitchen\"\nrequest = \"a\"\ncolour = 3\n", "colour"),
            (
                "name = \"x\"\nscene = \"kitchen\"\nrequest = \"a\"\n[[stage]]\nname = \"s\"\ncheck = { held = \"m\" }\n\
                 [[stage]]\nname = \"s\"\ncheck = { held = \"n\" }\n",
                "appears twice",
            ),
            (
                "name = \"x\"\nscene = \"kitchen\"\nrequest = \"a\"\n[[stage]]\nname = \" \"\ncheck = { held = \"m\" }\n",
                "no name",
            ),
        ] {
            let e = MissionFile::from_toml(text).unwrap_err().to_string();
            assert!(e.contains(needle), "{e} should name {needle}");
        }
        assert!(MissionFile::builtin("moon").unwrap_err().to_string().contains("coffee"));
    }

    #[test]
    fn every_builtin_mission_plans_offline_and_asks_about_what_its_scene_has() {
        for name in BUILTIN_MISSIONS {
            let mission = MissionFile::builtin(name).unwrap();
            for seed in [0, 1000] {
                let scene = capstan_sim::mission::generate_mission_scene(&mission.scene_file().unwrap(), seed).unwrap();
                let map = scene.robot_map();
                mission.check_stages(&map).unwrap_or_else(|e| panic!("{name} seed {seed}: {e}"));
                let request = mission.request.as_deref().unwrap();
                capstan_agent::planner::plan(request, &vocabulary(&map))
                    .unwrap_or_else(|e| panic!("{name} seed {seed}: {e}"));
            }
        }
    }

    fn object(name: &str, at: [f64; 3], in_bin: bool, on_counter: bool) -> capstan_sim::truth::ObjectTruth {
        capstan_sim::truth::ObjectTruth {
            name: name.into(),
            id: 10,
            world_from_object: nalgebra::Isometry3::translation(at[0], at[1], at[2]),
            lift_m: 0.0,
            in_finger_contact: false,
            in_bin,
            on_table: false,
            on_counter,
        }
    }

    #[test]
    fn stages_about_where_things_started_judge_by_the_inventory_and_the_start() {
        let place = |name: &str, kind| MapPlace {
            name: name.into(),
            kind,
            front_m: [0.0, 0.0],
            facing_xy: [0.0, -1.0],
            standoff_m: 0.4,
            look_at_m: [0.0, 0.0, 0.8],
            top_height_m: 0.8,
            footprint_m: Vec::new(),
        };
        let places = vec![place("counter", PlaceKind::Surface), place("bin", PlaceKind::Container)];
        let stored = |o: &str, p: &str| StoredObject { object: o.into(), place: p.into() };
        let inventory =
            vec![stored("red mug", "counter"), stored("blue can", "counter"), stored("orange mug", "table")];
        let scene = |objects| SceneTruth { objects, ..SceneTruth::default() };
        let start = scene(vec![
            object("red mug", [0.0, 0.0, 0.9], false, true),
            object("blue can", [0.2, 0.0, 0.9], false, true),
            object("orange mug", [-1.5, 0.0, 0.8], false, false),
        ]);
        let context = StageContext { places: &places, inventory: &inventory, start: &start };
        let cleared = StageCheck::AllInBin("counter".into());
        let untouched = StageCheck::Unmoved("table".into());
        let on_counter = StageCheck::On(["red mug".into(), "counter".into()]);
        assert!(!stage_holds(&start, &context, &cleared));
        assert!(stage_holds(&start, &context, &untouched) && stage_holds(&start, &context, &on_counter));
        let done = scene(vec![
            object("red mug", [0.9, -0.1, 0.1], true, false),
            object("blue can", [0.9, 0.0, 0.1], true, false),
            object("orange mug", [-1.5, 0.02, 0.8], false, false),
        ]);
        assert!(stage_holds(&done, &context, &cleared) && stage_holds(&done, &context, &untouched));
        assert!(!stage_holds(&done, &context, &on_counter));
        // A look-alike knocked after its stage was reached undoes it when the trial ends.
        let stages = [
            Stage { name: "Counter cleared".into(), check: cleared },
            Stage { name: "Table untouched".into(), check: untouched },
        ];
        let mut tracker = StageTracker::new(&stages);
        tracker.update(&stages, &done, &context, 7, 1);
        assert!(tracker.stages.iter().all(|s| s.reached));
        let knocked = scene(vec![
            object("red mug", [0.9, -0.1, 0.1], true, false),
            object("blue can", [0.9, 0.0, 0.1], true, false),
            object("orange mug", [-1.4, 0.0, 0.0], false, false),
        ]);
        tracker.finish(&stages, &knocked, &context);
        assert!(tracker.stages[0].reached && !tracker.stages[1].reached);
        assert_eq!(tracker.stages[1].at_call, None);
    }

    #[test]
    fn a_script_mission_reaches_its_stages_in_order() {
        let text = r#"
            name = "look and drive"
            scene = "clear_table"
            [[script]]
            tool = "look"
            [[script]]
            tool = "move_base"
            arguments = { to = "bin" }
            [[stage]]
            name = "Nothing in the bin yet"
            check = { in_bin_count = 0 }
            [[stage]]
            name = "One object in the bin"
            check = { in_bin_count = 1 }
        "#;
        let mission = MissionFile::from_toml(text).unwrap();
        let report =
            run_trial(&mission, 3, &TrialConfig::default(), &CancelToken::new(), &mut None, &mut |_| {}).unwrap();
        assert_eq!(report.episode.calls.len(), 2);
        assert!(report.episode.calls.iter().all(|c| c.success), "{:?}", report.episode.calls);
        assert!(report.stages[0].reached && report.stages[0].at_call == Some(0));
        assert!(!report.stages[1].reached);
        assert!(!report.success);
    }

    fn executor() -> Executor {
        trial_executor(&SceneFile::builtin("kitchen").unwrap(), 0, &TrialConfig::default()).unwrap().0
    }

    #[test]
    fn bad_calls_come_back_as_typed_results_and_move_nothing() {
        use capstan_tools_schema::{DropArgs, MoveBaseArgs, PickArgs, ToolCall};
        let mut ex = executor();
        let r = ex.execute_raw("fly", &serde_json::json!({}));
        assert_eq!(r.reason, Some(ReasonCode::InvalidCall));
        assert!(r.message.contains("fly"), "{}", r.message);
        let r = ex.execute_raw("pick", &serde_json::json!({"target": 3}));
        assert_eq!(r.reason, Some(ReasonCode::InvalidCall));
        assert!(r.message.contains("target"), "{}", r.message);
        let r = ex.execute(&ToolCall::Pick(PickArgs { target: "elephant".into() }));
        assert_eq!(r.reason, Some(ReasonCode::UnknownTarget));
        assert!(r.message.contains("yellow bag of coffee beans"), "{}", r.message);
        let r = ex.execute(&ToolCall::Drop(DropArgs { place: Some("table".into()) }));
        assert_eq!(r.reason, Some(ReasonCode::WrongHandState));
        let r = ex.execute(&ToolCall::MoveBase(MoveBaseArgs {
            to: Some("garage".into()),
            forward_m: None,
            turn_rad: None,
        }));
        assert_eq!(r.reason, Some(ReasonCode::UnknownTarget));
        assert_eq!(ex.actions(), 0);
    }

    #[test]
    fn move_base_drives_to_a_named_place() {
        use capstan_tools_schema::{MoveBaseArgs, ToolCall};
        let mut ex = executor();
        let r =
            ex.execute(&ToolCall::MoveBase(MoveBaseArgs { to: Some("table".into()), forward_m: None, turn_rad: None }));
        assert!(r.success, "{r:?}");
        let table = ex.map().place("table").unwrap().world_from_station();
        let here = ex.world_from_base().unwrap();
        assert!((here.translation.vector - table.translation.vector).norm() < 0.06);
    }
}
