//! Retry and verifier analytics over recordings and evaluation results.
//!
//! Reads MCAP recordings (`capstan run`, `capstan mission`) and evaluation JSON (`capstan eval
//! --json`, or its `.episodes.jsonl`), and reports: mission success by stage with Wilson 95%
//! intervals, attempts per skill, the verifier's confusion matrix against ground truth and the
//! mission failures that followed a false positive, failure modes per skill, evaluation success
//! by number of distractors, simulated time per skill call, and model use. Truncated
//! recordings are read up to their last whole chunk and named.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Serialize;
use serde_json::Value;

use crate::recording::{Topic, read_recording};
use crate::stats::wilson_interval;
use crate::{AgentError, Result};

/// A success count with its Wilson 95% interval.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Rate {
    /// Successes.
    pub successes: usize,
    /// Trials.
    pub trials: usize,
    /// Lower and upper bounds of the 95% interval.
    pub ci95: (f64, f64),
}

impl Rate {
    fn new(successes: usize, trials: usize) -> Self {
        Self { successes, trials, ci95: wilson_interval(successes, trials) }
    }

    /// Counts one more trial.
    fn add(&mut self, success: bool) {
        *self = Rate::new(self.successes + usize::from(success), self.trials + 1);
    }

    /// Successes over trials (0 with no trials).
    pub fn fraction(&self) -> f64 {
        if self.trials == 0 { 0.0 } else { self.successes as f64 / self.trials as f64 }
    }
}

/// One input file and what was read from it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FileRead {
    /// The file.
    pub path: PathBuf,
    /// `recording`, `eval` or `mission` (a `mission --json` result).
    pub kind: &'static str,
    /// Trials (recordings) or episodes (evaluations) found.
    pub episodes: usize,
    /// Why the file ends early, for a recording cut short.
    pub truncated: Option<String>,
    /// Why nothing could be read from it (not MCAP, not an evaluation result, broken JSON).
    pub error: Option<String>,
}

/// A mission's trials.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct MissionStats {
    /// Whole-mission success.
    pub overall: Rate,
    /// Each stage, in order.
    pub stages: Vec<(String, Rate)>,
    /// Failed trials where a false positive came before the first stage missed.
    pub failed_after_false_positive: usize,
}

/// One skill (tool) over every call.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct SkillStats {
    /// Calls that succeeded over calls made.
    pub success: Rate,
    /// Attempts per call: how many calls took 1, 2, ... attempts.
    pub attempts: BTreeMap<usize, usize>,
    /// Failed calls by reason code.
    pub failure_modes: BTreeMap<String, usize>,
    /// Simulated seconds per call, summed (from the recordings' timestamps).
    pub sim_seconds: f64,
    /// Calls with a measured duration.
    pub timed_calls: usize,
}

impl SkillStats {
    /// Counts one call: whether it worked, its attempts, and why not (if not).
    fn add_call(&mut self, success: bool, attempts: usize, failure_mode: &str) {
        self.success.add(success);
        *self.attempts.entry(attempts).or_default() += 1;
        if !success {
            *self.failure_modes.entry(failure_mode.to_string()).or_default() += 1;
        }
    }
}

/// The verifier against ground truth.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Confusion {
    /// Said pass, truth pass.
    pub true_pass: usize,
    /// Said pass, truth fail: a false positive.
    pub false_pass: usize,
    /// Said fail, truth pass: a false negative.
    pub false_fail: usize,
    /// Said fail, truth fail.
    pub true_fail: usize,
    /// The verifier could not tell (its answer was neither yes nor no).
    pub uncertain: usize,
    /// Verdicts without a ground truth.
    pub unknown: usize,
}

/// One evaluated task.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct EvalStats {
    /// Episode success.
    pub success: Rate,
    /// Success by number of distractors.
    pub by_distractors: BTreeMap<usize, Rate>,
    /// Episodes by outcome (failure mode).
    pub outcomes: BTreeMap<String, usize>,
    /// Attempts per episode (with verifier-driven retries).
    pub attempts: BTreeMap<usize, usize>,
}

/// Everything `capstan analyze` reports.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Analysis {
    /// The files read, in order.
    pub files: Vec<FileRead>,
    /// By mission name.
    pub missions: BTreeMap<String, MissionStats>,
    /// By tool name, over recordings and evaluations.
    pub skills: BTreeMap<String, SkillStats>,
    /// Every verdict against the ground truth recorded beside it.
    pub verifier: Confusion,
    /// The same, by skill (pick, open, close, drop).
    pub verifier_by_skill: BTreeMap<String, Confusion>,
    /// By task (pick, open, close).
    pub evals: BTreeMap<String, EvalStats>,
    /// Model calls recorded, by who made them (planner, pointer, verifier); none offline.
    pub models: BTreeMap<String, ModelCalls>,
    /// Whole-mission success by mission, then by the verifier the recording names
    /// ("ground truth", "noisy (fp 0.25, fn 0.1)", ...).
    pub missions_by_verifier: BTreeMap<String, BTreeMap<String, Rate>>,
    /// Evaluations of trained checkpoints: success by task, then by the number of training
    /// demonstrations and policy steps the checkpoint records (the learning curve).
    pub learning: Vec<LearningPoint>,
}

/// One evaluated trained checkpoint on the learning curve.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LearningPoint {
    /// The skill.
    pub task: String,
    /// Demonstrations it was trained on.
    pub demos: usize,
    /// Its policy (phase 2) steps.
    pub steps: usize,
    /// The steps its run's schedule was planned for (more than `steps` for a checkpoint saved
    /// on the way, whose learning rate had not decayed yet).
    pub planned_steps: usize,
    /// Single-try success in the evaluation.
    pub success: Rate,
}

/// The false-positive and false-negative rates of a noisy verifier's label
/// ("noisy (fp 0.25, fn 0.1)"); `None` for any other verifier.
pub fn noisy_verifier_rates(label: &str) -> Option<(f64, f64)> {
    let inner = label.strip_prefix("noisy (fp ")?.strip_suffix(')')?;
    let (fp, fnr) = inner.split_once(", fn ")?;
    Some((fp.trim().parse().ok()?, fnr.trim().parse().ok()?))
}

/// A mission's success against a noisy verifier's false-positive rate, at one false-negative rate.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FalsePositiveCurve {
    /// The mission.
    pub mission: String,
    /// The verifier's false-negative rate along the curve.
    pub false_negative_rate: f64,
    /// (false-positive rate, whole-mission success), by rising rate.
    pub points: Vec<(f64, Rate)>,
}

impl Analysis {
    /// Each mission's success against the false-positive rate of a noisy verifier, one curve
    /// per false-negative rate with at least two points.
    pub fn success_against_false_positives(&self) -> Vec<FalsePositiveCurve> {
        let mut out = Vec::new();
        for (mission, by) in &self.missions_by_verifier {
            let mut series: Vec<(f64, Vec<(f64, Rate)>)> = Vec::new();
            for (label, rate) in by {
                let Some((fp, fnr)) = noisy_verifier_rates(label) else { continue };
                match series.iter_mut().find(|(f, _)| *f == fnr) {
                    Some((_, points)) => points.push((fp, rate.clone())),
                    None => series.push((fnr, vec![(fp, rate.clone())])),
                }
            }
            for (fnr, mut points) in series.into_iter().filter(|(_, p)| p.len() >= 2) {
                points.sort_by(|a, b| a.0.total_cmp(&b.0));
                out.push(FalsePositiveCurve { mission: mission.clone(), false_negative_rate: fnr, points });
            }
        }
        out
    }
}

/// The recorded calls of one model role.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct ModelCalls {
    /// Calls made, retries included.
    pub calls: usize,
    /// Calls that failed (and were retried or surfaced).
    pub failed: usize,
    /// Tokens the answers report using.
    pub tokens: u64,
}

/// The inputs under `paths`: files as given, folders searched (recursively) for `.mcap`,
/// `.json` and `.episodes.jsonl` files, sorted.
pub fn collect_inputs(paths: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for p in paths {
        if p.is_dir() {
            let mut stack = vec![p.clone()];
            while let Some(dir) = stack.pop() {
                let entries = std::fs::read_dir(&dir)
                    .map_err(|e| AgentError::InvalidConfig(format!("cannot read {}: {e}", dir.display())))?;
                for entry in entries.flatten() {
                    let path = entry.path();
                    if path.is_dir() {
                        stack.push(path);
                    } else if is_input(&path) {
                        out.push(path);
                    }
                }
            }
        } else if p.exists() {
            out.push(p.clone());
        } else {
            return Err(AgentError::InvalidConfig(format!("{} does not exist", p.display())));
        }
    }
    out.sort();
    out.dedup();
    // `eval --json F.json` also writes F.episodes.jsonl with the same episodes: read one.
    let all = out.clone();
    out.retain(|p| {
        let name = p.to_string_lossy();
        !name.strip_suffix(".episodes.jsonl").is_some_and(|stem| all.contains(&PathBuf::from(format!("{stem}.json"))))
    });
    Ok(out)
}

/// Whether a file found in a folder is an input: a recording, an evaluation's episode lines,
/// or evaluation JSON. A mission's `--json` result is read when named, not when found in a
/// folder, where the run's recording (the same trials) often lies beside it.
fn is_input(path: &Path) -> bool {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    name.ends_with(".mcap")
        || name.ends_with(".episodes.jsonl")
        || (name.ends_with(".json") && std::fs::read_to_string(path).is_ok_and(|t| t.contains("\"episodes_detail\"")))
}

impl Analysis {
    /// Reads every file, reporting each as it finishes through `progress`. A file that cannot
    /// be read is listed with its error and the others are still analysed.
    pub fn of_files(files: &[PathBuf], progress: &mut dyn FnMut(&FileRead)) -> Result<Self> {
        let mut a = Analysis::default();
        for path in files {
            let read = a.add_file(path).unwrap_or_else(|e| FileRead {
                path: path.clone(),
                kind: "unreadable",
                episodes: 0,
                truncated: None,
                error: Some(e.to_string()),
            });
            progress(&read);
            a.files.push(read);
        }
        Ok(a)
    }

    fn add_file(&mut self, path: &Path) -> Result<FileRead> {
        let name = path.to_string_lossy();
        if name.ends_with(".mcap") {
            self.add_recording(path)
        } else if name.ends_with(".jsonl") {
            let text = std::fs::read_to_string(path)
                .map_err(|e| AgentError::InvalidConfig(format!("cannot read {}: {e}", path.display())))?;
            let mut episodes = Vec::new();
            for (i, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
                episodes.push(serde_json::from_str::<Value>(line).map_err(|e| {
                    AgentError::InvalidConfig(format!("{}:{}: not an episode line: {e}", path.display(), i + 1))
                })?);
            }
            // The lines carry no task name; the file name does (`pick.episodes.jsonl`).
            let task = path
                .file_name()
                .and_then(|n| n.to_string_lossy().split('.').next().map(str::to_string))
                .unwrap_or_else(|| "eval".into());
            Ok(self.add_eval_episodes(path, &task, &episodes))
        } else {
            let text = std::fs::read_to_string(path)
                .map_err(|e| AgentError::InvalidConfig(format!("cannot read {}: {e}", path.display())))?;
            let v: Value = serde_json::from_str(&text)
                .map_err(|e| AgentError::InvalidConfig(format!("{}: not JSON: {e}", path.display())))?;
            if let (Some(mission), Some(trials)) = (v["mission"]["name"].as_str(), v["trials"].as_array()) {
                let verifier = v["knowledge"]["verifier"].as_str().unwrap_or("unknown");
                return Ok(self.add_mission_result(path, mission, verifier, trials));
            }
            let (Some(task), Some(episodes)) = (v["task"].as_str(), v["episodes_detail"].as_array()) else {
                return Err(AgentError::InvalidConfig(format!(
                    "{}: neither an evaluation result (task and episodes_detail) nor a mission's (mission and trials)",
                    path.display()
                )));
            };
            let training = &v["policy_training"];
            let count = |k: &str| training[k].as_str().and_then(|n| n.parse::<usize>().ok());
            if let (Some(demos), Some(steps)) = (count("train_demos"), count("steps")) {
                let planned_steps = count("planned_steps").unwrap_or(steps);
                let key = (task, demos, steps, planned_steps);
                // Two evaluations of one checkpoint (or of one recipe) pool their episodes.
                let at = match self
                    .learning
                    .iter()
                    .position(|p| (p.task.as_str(), p.demos, p.steps, p.planned_steps) == key)
                {
                    Some(i) => i,
                    None => {
                        let success = Rate::default();
                        self.learning.push(LearningPoint {
                            task: task.to_string(),
                            demos,
                            steps,
                            planned_steps,
                            success,
                        });
                        self.learning.len() - 1
                    }
                };
                episodes.iter().for_each(|e| self.learning[at].success.add(e["outcome"] == "success"));
                self.learning.sort_by(|a, b| {
                    (&a.task, a.planned_steps, a.steps, a.demos).cmp(&(&b.task, b.planned_steps, b.steps, b.demos))
                });
            }
            Ok(self.add_eval_episodes(path, task, episodes))
        }
    }

    fn add_eval_episodes(&mut self, path: &Path, task: &str, episodes: &[Value]) -> FileRead {
        for e in episodes {
            self.add_eval_episode(task, e);
            for j in e["judgements"].as_array().into_iter().flatten() {
                self.add_verdict(task, j);
            }
        }
        FileRead { path: path.to_path_buf(), kind: "eval", episodes: episodes.len(), truncated: None, error: None }
    }

    /// Counts a `mission --json` result: each trial's stages and success (by the verifier its
    /// settings name, for the false-positive curve), each call, and each verdict against the
    /// ground truth written beside it. Calls have no timestamps there, so no simulated time.
    fn add_mission_result(&mut self, path: &Path, mission: &str, verifier: &str, trials: &[Value]) -> FileRead {
        for t in trials {
            let stages: Vec<(String, bool)> = t["stages"]
                .as_array()
                .into_iter()
                .flatten()
                .map(|s| (s["name"].as_str().unwrap_or("?").to_string(), s["reached"].as_bool().unwrap_or(false)))
                .collect();
            let success = t["success"].as_bool().unwrap_or(false);
            let after_false_positive = t["failed_from_false_positive"].as_bool().unwrap_or(false);
            self.add_mission_trial(mission, verifier, success, after_false_positive, &stages);
            for call in t["episode"]["calls"].as_array().into_iter().flatten() {
                let tool = call["tool"].as_str().unwrap_or("?");
                #[allow(clippy::cast_possible_truncation)]
                let attempts = call["attempts"].as_u64().unwrap_or(0) as usize;
                let reason = call["reason"].as_str().unwrap_or("unknown");
                self.skills.entry(tool.to_string()).or_default().add_call(
                    call["success"].as_bool().unwrap_or(false),
                    attempts,
                    reason,
                );
                let truths = call["verdict_truths"].as_array().cloned().unwrap_or_default();
                for (i, j) in call["judgements"].as_array().into_iter().flatten().enumerate() {
                    let mut judgement = j.clone();
                    judgement["ground_truth"] = truths.get(i).cloned().unwrap_or(Value::Null);
                    self.add_verdict(tool, &judgement);
                }
            }
        }
        FileRead { path: path.to_path_buf(), kind: "mission", episodes: trials.len(), truncated: None, error: None }
    }

    /// Counts one mission trial: overall, by verifier, and stage by stage.
    fn add_mission_trial(
        &mut self,
        mission: &str,
        verifier: &str,
        success: bool,
        failed_after_false_positive: bool,
        stages: &[(String, bool)],
    ) {
        let stats = self.missions.entry(mission.to_string()).or_default();
        stats.overall.add(success);
        if !success && failed_after_false_positive {
            stats.failed_after_false_positive += 1;
        }
        for (i, (name, reached)) in stages.iter().enumerate() {
            if stats.stages.len() <= i {
                stats.stages.push((name.clone(), Rate::default()));
            }
            stats.stages[i].1.add(*reached);
        }
        self.missions_by_verifier
            .entry(mission.to_string())
            .or_default()
            .entry(verifier.to_string())
            .or_default()
            .add(success);
    }

    /// Counts one verdict of a skill, overall and for the skill.
    fn add_verdict(&mut self, skill: &str, judgement: &Value) {
        self.verifier.add(judgement);
        self.verifier_by_skill.entry(skill.to_string()).or_default().add(judgement);
    }

    /// Counts one evaluation episode (its verdicts are counted by the caller).
    fn add_eval_episode(&mut self, task: &str, e: &Value) {
        let outcome = e["outcome"].as_str().unwrap_or("unknown");
        let success = outcome == "success";
        #[allow(clippy::cast_possible_truncation)]
        let (distractors, attempts) =
            (e["distractors"].as_u64().unwrap_or(0) as usize, e["attempts"].as_u64().unwrap_or(1) as usize);
        let stats = self.evals.entry(task.to_string()).or_default();
        stats.by_distractors.entry(distractors).or_default().add(success);
        stats.success.add(success);
        *stats.outcomes.entry(outcome.to_string()).or_default() += 1;
        *stats.attempts.entry(attempts).or_default() += 1;
        self.skills.entry(task.to_string()).or_default().add_call(success, attempts, outcome);
    }

    fn add_recording(&mut self, path: &Path) -> Result<FileRead> {
        let wanted = |t: Topic| {
            matches!(
                t,
                Topic::ToolCall | Topic::ToolResult | Topic::Verdict | Topic::Episode | Topic::Stage | Topic::Model
            )
        };
        let read = read_recording(path, &wanted)?;
        let verifier = read.metadata.get("verifier").cloned().unwrap_or_else(|| "unknown".into());
        let mut trials = 0;
        let mut mission = String::from("request");
        let mut call_started_ns = None;
        // Stages of the trial being read: name, and whether it was reached.
        let mut stages: Vec<(String, bool)> = Vec::new();
        for (topic, time_ns, m) in &read.messages {
            match topic {
                Topic::Episode if m["event"] == "start" => {
                    mission = m["mission"].as_str().unwrap_or("request").to_string();
                    stages.clear();
                }
                Topic::Stage if m["stage"].is_object() => {
                    stages.push((
                        m["stage"]["name"].as_str().unwrap_or("?").to_string(),
                        m["stage"]["reached"].as_bool().unwrap_or(false),
                    ));
                }
                Topic::Episode if m["event"] == "end" && m["eval_task"].is_string() => {
                    trials += 1;
                    // Its verdicts are counted from their own channel.
                    self.add_eval_episode(m["eval_task"].as_str().unwrap_or("eval"), m);
                }
                Topic::Episode if m["event"] == "end" => {
                    trials += 1;
                    let success = m["success"].as_bool().unwrap_or(false);
                    let after_false_positive = m["failed_from_false_positive"].as_bool().unwrap_or(false);
                    self.add_mission_trial(&mission, &verifier, success, after_false_positive, &stages);
                }
                Topic::ToolCall => call_started_ns = Some(*time_ns),
                Topic::ToolResult => {
                    let skill = self.skills.entry(m["tool"].as_str().unwrap_or("?").to_string()).or_default();
                    #[allow(clippy::cast_possible_truncation)]
                    let attempts = m["attempts"].as_u64().unwrap_or(0) as usize;
                    let reason = m["reason"].as_str().unwrap_or("unknown");
                    skill.add_call(m["success"].as_bool().unwrap_or(false), attempts, reason);
                    if let Some(start) = call_started_ns.take() {
                        skill.sim_seconds += time_ns.saturating_sub(start) as f64 / 1e9;
                        skill.timed_calls += 1;
                    }
                }
                Topic::Verdict => self.add_verdict(m["tool"].as_str().unwrap_or("?"), &m["judgement"]),
                Topic::Model => {
                    let calls = self.models.entry(m["role"].as_str().unwrap_or("planner").to_string()).or_default();
                    calls.calls += 1;
                    calls.failed += usize::from(m.get("error").is_some());
                    let usage = &m["usage"];
                    calls.tokens +=
                        usage["input_tokens"].as_u64().unwrap_or(0) + usage["output_tokens"].as_u64().unwrap_or(0);
                }
                _ => {}
            }
        }
        Ok(FileRead {
            path: path.to_path_buf(),
            kind: "recording",
            episodes: trials,
            truncated: read.truncated,
            error: None,
        })
    }
}

impl Confusion {
    fn add(&mut self, judgement: &Value) {
        match (judgement["verdict"].as_str(), judgement["ground_truth"].as_bool()) {
            (Some("pass"), Some(true)) => self.true_pass += 1,
            (Some("pass"), Some(false)) => self.false_pass += 1,
            (Some("fail"), Some(true)) => self.false_fail += 1,
            (Some("fail"), Some(false)) => self.true_fail += 1,
            (Some("uncertain"), _) => self.uncertain += 1,
            _ => self.unknown += 1,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noisy_verifier_labels_give_their_rates_and_others_none() {
        assert_eq!(noisy_verifier_rates("noisy (fp 0.25, fn 0.1)"), Some((0.25, 0.1)));
        assert_eq!(noisy_verifier_rates("noisy (fp 0, fn 0.1)"), Some((0.0, 0.1)));
        assert_eq!(noisy_verifier_rates("ground truth"), None);
        assert_eq!(noisy_verifier_rates("noisy (fp x, fn 0.1)"), None);
    }

    /// A `mission --json` result as the command writes it, two trials of `mission` judged by
    /// `verifier`: the first succeeds; the second fails its second stage after a false positive.
    fn mission_result(mission: &str, verifier: &str) -> Value {
        let call = |tool: &str, success: bool, verdicts: &[(&str, bool)]| {
            serde_json::json!({
                "tool": tool, "success": success, "attempts": verdicts.len(),
                "reason": if success { Value::Null } else { "attempts_exhausted".into() },
                "judgements": verdicts.iter().map(|(v, _)| serde_json::json!({"verdict": v})).collect::<Vec<_>>(),
                "verdict_truths": verdicts.iter().map(|(_, t)| *t).collect::<Vec<_>>(),
            })
        };
        let stages =
            |second: bool| serde_json::json!([{"name": "Open", "reached": true}, {"name": "Pick", "reached": second}]);
        serde_json::json!({
            "knowledge": {"verifier": verifier},
            "mission": {"name": mission},
            "trials": [
                {"seed": 0, "success": true, "failed_from_false_positive": false, "stages": stages(true),
                 "episode": {"calls": [call("open", true, &[("fail", false), ("pass", true)]), call("pick", true, &[("pass", true)])]}},
                {"seed": 1, "success": false, "failed_from_false_positive": true, "stages": stages(false),
                 "episode": {"calls": [call("open", true, &[("pass", true)]), call("pick", false, &[("pass", false), ("fail", true)])]}},
            ],
        })
    }

    #[test]
    fn a_mission_result_counts_its_trials_calls_and_verdicts_under_its_verifier() {
        let dir = std::env::temp_dir().join(format!("capstan-analysis-mission-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut files = Vec::new();
        for fp in ["0", "0.5"] {
            let path = dir.join(format!("coffee-fp{fp}.json"));
            let result = mission_result("coffee", &format!("noisy (fp {fp}, fn 0.1)"));
            std::fs::write(&path, serde_json::to_string(&result).unwrap()).unwrap();
            files.push(path);
        }
        let a = Analysis::of_files(&files, &mut |_| {}).unwrap();
        let _ = std::fs::remove_dir_all(&dir);
        assert!(a.files.iter().all(|f| f.kind == "mission" && f.episodes == 2 && f.error.is_none()));
        let coffee = &a.missions["coffee"];
        assert_eq!((coffee.overall.successes, coffee.overall.trials), (2, 4));
        assert_eq!(coffee.failed_after_false_positive, 2);
        let stage_rates: Vec<(&str, usize)> = coffee.stages.iter().map(|(n, r)| (n.as_str(), r.successes)).collect();
        assert_eq!(stage_rates, vec![("Open", 4), ("Pick", 2)]);
        assert_eq!(a.skills["pick"].failure_modes["attempts_exhausted"], 2);
        assert_eq!(a.skills["open"].attempts[&2], 2);
        // Verdicts against the truth written beside them: per file 3 true passes, 1 false pass,
        // 1 false fail, 1 true fail.
        assert_eq!(
            (a.verifier.true_pass, a.verifier.false_pass, a.verifier.false_fail, a.verifier.true_fail),
            (6, 2, 2, 2)
        );
        let curves = a.success_against_false_positives();
        assert_eq!(curves.len(), 1);
        let points: Vec<(f64, usize)> = curves[0].points.iter().map(|(fp, r)| (*fp, r.successes)).collect();
        assert_eq!(points, vec![(0.0, 1), (0.5, 1)]);
    }

    #[test]
    fn evaluations_of_trained_checkpoints_make_the_learning_curve() {
        let dir = std::env::temp_dir().join(format!("capstan-analysis-learning-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let eval = |demos: &str, steps: &str, outcomes: &[&str]| {
            let detail: Vec<Value> =
                outcomes.iter().map(|o| serde_json::json!({"outcome": o, "distractors": 1, "attempts": 1})).collect();
            serde_json::json!({"task": "pick", "policy": "cap:m", "episodes_detail": detail,
                               "policy_training": {"train_demos": demos, "steps": steps, "seed": "0"}})
        };
        let runs = [
            ("300", "2000", vec!["success", "success", "missed"]),
            ("100", "2000", vec!["success", "missed"]),
            ("100", "2000", vec!["success"]),
        ];
        let mut files = vec![];
        for (i, (demos, steps, outcomes)) in runs.iter().enumerate() {
            let path = dir.join(format!("pick-{i}.json"));
            std::fs::write(&path, eval(demos, steps, outcomes).to_string()).unwrap();
            files.push(path);
        }
        // An evaluation of a geometric policy is not on the curve.
        let plain = dir.join("plain.json");
        std::fs::write(&plain, serde_json::json!({"task": "pick", "episodes_detail": []}).to_string()).unwrap();
        files.push(plain);
        let a = Analysis::of_files(&files, &mut |_| {}).unwrap();
        let _ = std::fs::remove_dir_all(&dir);
        let points: Vec<(usize, usize, usize, usize)> =
            a.learning.iter().map(|p| (p.demos, p.steps, p.success.successes, p.success.trials)).collect();
        assert_eq!(points, vec![(100, 2000, 2, 3), (300, 2000, 2, 3)]);
        assert!(a.learning.iter().all(|p| p.planned_steps == p.steps), "no plan recorded: the run's own steps");
    }

    #[test]
    fn success_against_false_positives_is_one_sorted_series_per_false_negative_rate() {
        let mut a = Analysis::default();
        let by = a.missions_by_verifier.entry("coffee".into()).or_default();
        by.insert("noisy (fp 0.5, fn 0.1)".into(), Rate::new(30, 100));
        by.insert("noisy (fp 0, fn 0.1)".into(), Rate::new(90, 100));
        by.insert("noisy (fp 0.25, fn 0.1)".into(), Rate::new(60, 100));
        // A lone point of another series and a verifier without rates are left out.
        by.insert("noisy (fp 0.1, fn 0.2)".into(), Rate::new(80, 100));
        by.insert("ground truth".into(), Rate::new(95, 100));
        let curves = a.success_against_false_positives();
        assert_eq!(curves.len(), 1);
        let c = &curves[0];
        assert_eq!((c.mission.as_str(), c.false_negative_rate), ("coffee", 0.1));
        let got: Vec<(f64, usize)> = c.points.iter().map(|(fp, r)| (*fp, r.successes)).collect();
        assert_eq!(got, vec![(0.0, 90), (0.25, 60), (0.5, 30)]);
    }
}
