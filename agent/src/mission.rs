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

use capstan_sim::mission::{MissionScene, MissionTruth, PlaceKind, SceneFile, generate_mission_scene};
use capstan_skills::runner::CancelToken;
use serde::{Deserialize, Serialize};

use crate::episode::{EpisodeLog, OfflinePlanner, Planner, RawCall, ScriptedPlanner, run_episode};
use crate::executor::{Executor, ExecutorConfig, ToolResult, object_at_place};
use crate::planner::SceneVocabulary;
use crate::recording::{Recorder, Topic};
use crate::{AgentError, Result};

/// The paper's coffee-beans mission.
pub const COFFEE_MISSION: &str = include_str!("../missions/coffee.toml");
/// The paper's clear-table mission.
pub const CLEAR_TABLE_MISSION: &str = include_str!("../missions/clear_table.toml");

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
}

impl std::fmt::Display for StageCheck {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            StageCheck::Open(p) => write!(f, "{p} open"),
            StageCheck::Closed(p) => write!(f, "{p} closed"),
            StageCheck::Held(o) => write!(f, "{o} held"),
            StageCheck::OnTable(o) => write!(f, "{o} on the table"),
            StageCheck::InBin(o) => write!(f, "{o} in the bin"),
            StageCheck::InBinCount(n) => write!(f, "{n} object(s) in the bin"),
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
            toml::from_str(text).map_err(|e| AgentError::InvalidConfig(format!("mission file: {e}")))?;
        m.validate()?;
        Ok(m)
    }

    /// Reads a mission file.
    pub fn from_path(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| AgentError::InvalidConfig(format!("cannot read {}: {e}", path.display())))?;
        let mut m =
            Self::from_toml(&text).map_err(|e| AgentError::InvalidConfig(format!("{}: {e}", path.display())))?;
        m.dir = path.parent().map(Path::to_path_buf);
        Ok(m)
    }

    /// A built-in mission ("coffee", "clear_table").
    pub fn builtin(name: &str) -> Result<Self> {
        match name {
            "coffee" => Self::from_toml(COFFEE_MISSION),
            "clear_table" => Self::from_toml(CLEAR_TABLE_MISSION),
            other => Err(AgentError::InvalidConfig(format!(
                "no built-in mission {other:?}; the built-in ones are coffee and clear_table, or give a file"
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
                return Err(AgentError::InvalidConfig("give either `request` or `script`, not both".into()));
            }
            (None, true) => return Err(AgentError::InvalidConfig("give a `request` or a `script`".into())),
            _ => {}
        }
        if self.robot != "stretch3" {
            return Err(AgentError::InvalidConfig(format!(
                "robot {:?} is not available in the simulator; use \"stretch3\"",
                self.robot
            )));
        }
        if let Some(bad) = self.script.iter().position(|c| !c.arguments.is_object()) {
            return Err(AgentError::InvalidConfig(format!(
                "script call {} has arguments that are not a table",
                bad + 1
            )));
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
        .map_err(|e| AgentError::InvalidConfig(format!("cannot read scene {}: {e}", full.display())))?;
    Ok(SceneFile::from_toml(&text)?)
}

/// The names a planner may use in a scene.
pub fn vocabulary(scene: &MissionScene) -> SceneVocabulary {
    SceneVocabulary {
        objects: scene.objects.iter().map(|o| o.name.clone()).collect(),
        articulated: scene.cabinet.iter().flat_map(|c| c.parts.iter().map(|p| p.name.clone())).collect(),
        places: scene.places.iter().map(|p| p.name.clone()).collect(),
    }
}

/// Whether a stage's check holds in the simulator's ground truth of `scene`.
pub fn check_holds(truth: &MissionTruth, scene: &MissionScene, check: &StageCheck) -> bool {
    let place = |kind: PlaceKind| scene.places.iter().find(|p| p.kind == kind);
    let at = |kind: PlaceKind, o: &str| place(kind).is_some_and(|p| object_at_place(truth, o, p));
    match check {
        StageCheck::Open(p) => {
            truth.open_fraction(p).is_some_and(|f| f >= capstan_sim::articulated::OPEN_SUCCESS_FRACTION)
        }
        StageCheck::Closed(p) => {
            truth.open_fraction(p).is_some_and(|f| f <= capstan_sim::articulated::CLOSE_SUCCESS_FRACTION)
        }
        StageCheck::Held(o) => truth.object(o).is_some_and(|s| s.in_finger_contact && s.lift_m > 0.03),
        StageCheck::OnTable(o) => at(PlaceKind::Surface, o),
        StageCheck::InBin(o) => at(PlaceKind::Container, o),
        StageCheck::InBinCount(n) => truth.objects.iter().filter(|s| s.in_bin).count() >= *n,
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

/// One trial of a mission.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrialReport {
    /// The trial's seed (scene and noise).
    pub seed: u64,
    /// Every stage's outcome, in order.
    pub stages: Vec<StageOutcome>,
    /// Every call as executed and how the episode ended.
    pub episode: EpisodeLog,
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

    /// Marks the stages reached after a call; none without ground truth.
    fn update(&mut self, checks: &[Stage], executor: &mut Executor, call_index: usize, result: &ToolResult) {
        let Some(truth) = executor.ground_truth() else { return };
        for (i, stage) in checks.iter().enumerate() {
            if self.stages[i].reached {
                continue;
            }
            if i > 0 && !self.stages[i - 1].reached {
                break;
            }
            if check_holds(&truth, executor.scene(), &stage.check) {
                self.stages[i].reached = true;
                self.stages[i].at_call = Some(call_index);
                self.stages[i].attempts = Some(result.attempts);
            } else {
                break;
            }
        }
    }
}

/// Makes a trial's planner from the request, the scene's names and the trial's seed (an LLM
/// planner over a provider, for instance).
pub type PlannerFactory<'a> = dyn Fn(&str, &SceneVocabulary, u64) -> Result<Box<dyn Planner>> + 'a;

/// Plays one trial of a mission from `seed`, calling `progress` after every call. With a
/// recorder in `recorder`, the trial is recorded into it (episode boundaries, every call, every
/// skill step, the stages) and it is handed back when the trial ends.
pub fn run_trial(
    mission: &MissionFile,
    seed: u64,
    config: &ExecutorConfig,
    cancel: &CancelToken,
    recorder: &mut Option<Recorder>,
    progress: &mut dyn FnMut(&ToolResult),
) -> Result<TrialReport> {
    run_trial_with(mission, seed, config, cancel, recorder, progress, None)
}

/// [`run_trial`] with the planner of a mission's request made by `planner` instead of the
/// offline planner (a scripted mission keeps its script).
pub fn run_trial_with(
    mission: &MissionFile,
    seed: u64,
    config: &ExecutorConfig,
    cancel: &CancelToken,
    recorder: &mut Option<Recorder>,
    progress: &mut dyn FnMut(&ToolResult),
    planner: Option<&PlannerFactory<'_>>,
) -> Result<TrialReport> {
    let scene = generate_mission_scene(&mission.scene_file()?, seed)?;
    let mut planner: Box<dyn Planner> = match (&mission.request, planner) {
        (Some(request), Some(make)) => make(request, &vocabulary(&scene), seed)?,
        (Some(request), None) => Box::new(
            OfflinePlanner::new(request, &vocabulary(&scene))
                .map_err(|e| AgentError::InvalidConfig(format!("the offline planner cannot plan this: {e}")))?,
        ),
        (None, _) => Box::new(ScriptedPlanner::new(
            mission.script.iter().map(|c| RawCall { tool: c.tool.clone(), arguments: c.arguments.clone() }).collect(),
        )),
    };
    let mut executor = Executor::new(scene, config.clone(), seed, cancel.clone())?;
    if let Some(mut r) = recorder.take() {
        r.start_trial();
        executor.set_recorder(Some(r));
        executor.record(
            Topic::Episode,
            serde_json::json!({"event": "start", "mission": mission.name, "seed": seed, "request": mission.request,
                                "scene": mission.scene, "robot": mission.robot, "planner": planner.name()}),
        );
    }
    let mut tracker = StageTracker::new(&mission.stages);
    let mut calls = 0usize;
    let episode = run_episode(&mut executor, planner.as_mut(), &mut |ex, result| {
        tracker.update(&mission.stages, ex, calls, result);
        calls += 1;
        progress(result);
    });
    let stages = tracker.stages;
    let success = stages.iter().all(|s| s.reached);
    let (mut false_positives, mut false_negatives) = (0, 0);
    let first_missing_call = stages.iter().position(|s| !s.reached).map(|_| episode.calls.len());
    let mut failed_from_false_positive = false;
    for (i, call) in episode.calls.iter().enumerate() {
        for j in &call.judgements {
            match (j.verdict, j.ground_truth) {
                (capstan_verifier::Verdict::Pass, Some(false)) => {
                    false_positives += 1;
                    if first_missing_call.is_some_and(|c| i < c) && call.success {
                        failed_from_false_positive = true;
                    }
                }
                (capstan_verifier::Verdict::Fail, Some(true)) => false_negatives += 1,
                _ => {}
            }
        }
    }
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
        r.flush();
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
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
        ] {
            let e = MissionFile::from_toml(text).unwrap_err().to_string();
            assert!(e.contains(needle), "{e} should name {needle}");
        }
        assert!(MissionFile::builtin("moon").unwrap_err().to_string().contains("coffee"));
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
            run_trial(&mission, 3, &ExecutorConfig::default(), &CancelToken::new(), &mut None, &mut |_| {}).unwrap();
        assert_eq!(report.episode.calls.len(), 2);
        assert!(report.episode.calls.iter().all(|c| c.success), "{:?}", report.episode.calls);
        assert!(report.stages[0].reached && report.stages[0].at_call == Some(0));
        assert!(!report.stages[1].reached);
        assert!(!report.success);
    }
}
