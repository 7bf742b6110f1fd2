//! Evaluations split over machines: shard `K/N` runs the episodes whose index is `K` modulo
//! `N` (each with the seed its index fixes), and [`merge`] joins the shards' results into the
//! result one run of all the episodes gives, whatever the order of the shards.
//!
//! A shard is what a Slurm array task or a Kubernetes Indexed Job runs: its index can come from
//! `SLURM_ARRAY_TASK_ID` or `JOB_COMPLETION_INDEX` ([`Shard::from_env`]).

use std::collections::BTreeSet;

use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::eval::{EpisodeResult, TaskOutcome, episode_seed};
use crate::labelling::task_named;
use crate::{HarnessError, Result};

/// The environment variables a shard's index is read from, in order: a Slurm array task's and a
/// Kubernetes Indexed Job's.
pub const SHARD_INDEX_VARIABLES: [&str; 2] = ["SLURM_ARRAY_TASK_ID", "JOB_COMPLETION_INDEX"];

/// Most shards of one evaluation.
pub const MAX_SHARDS: usize = 100_000;

/// One part of an evaluation: the episodes whose index is `index` modulo `count`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Shard {
    /// This shard, `0..count`.
    pub index: usize,
    /// How many shards the evaluation is split into.
    pub count: usize,
}

impl Default for Shard {
    /// The whole evaluation.
    fn default() -> Self {
        Self { index: 0, count: 1 }
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl Serialize for Shard {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for Shard {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        let text = String::deserialize(d)?;
        Shard::parse(&text, |_| None).map_err(serde::de::Error::custom)
    }
}

impl Shard {
    /// Parses `K/N`; `K` may be `env`, read from the first of [`SHARD_INDEX_VARIABLES`] that
    /// `var` gives.
    pub fn parse(text: &str, var: impl Fn(&str) -> Option<String>) -> Result<Self> {
        let bad = |why: &str| HarnessError::InvalidConfig(format!("shard {text:?}: {why}"));
        let (k, n) = text.split_once('/').ok_or_else(|| bad("give it as K/N, such as 3/8, or env/N"))?;
        let count: usize = n.trim().parse().map_err(|_| bad("N is not a whole number"))?;
        if !(1..=MAX_SHARDS).contains(&count) {
            return Err(bad(&format!("N must be 1 to {MAX_SHARDS}")));
        }
        let k = k.trim();
        let (index_text, from) = if k == "env" {
            SHARD_INDEX_VARIABLES
                .iter()
                .find_map(|name| var(name).map(|v| (v, format!(" (from {name})"))))
                .ok_or_else(|| bad(&format!("none of {} is set", SHARD_INDEX_VARIABLES.join(", "))))?
        } else {
            (k.to_string(), String::new())
        };
        let index: usize = index_text.trim().parse().map_err(|_| bad(&format!("K{from} is not a whole number")))?;
        if index >= count {
            return Err(bad(&format!("K{from} must be below N ({index} is not below {count})")));
        }
        Ok(Self { index, count })
    }

    /// [`Shard::parse`] with the process's environment.
    pub fn from_env(text: &str) -> Result<Self> {
        Self::parse(text, |name| std::env::var(name).ok())
    }

    /// Whether episode `index` is this shard's.
    pub fn contains(&self, index: usize) -> bool {
        index % self.count == self.index
    }

    /// Whether this is the whole evaluation.
    pub fn is_whole(&self) -> bool {
        self.count == 1
    }
}

/// An episode written by `eval --json` (its JSON file's `episodes_detail`, or a line of its
/// `.episodes.jsonl` stream), read back for the evaluation of `task` with base seed `seed`.
pub fn episode_from_json(value: Value, task: capstan_skills::CapTask, seed: u64) -> Result<EpisodeResult> {
    let mut episode: EpisodeResult = serde_json::from_value(value)
        .map_err(|e| HarnessError::InvalidConfig(format!("not an episode result: {e}")))?;
    let label = episode.outcome.label();
    episode.outcome = TaskOutcome::from_label(task, label).ok_or_else(|| {
        HarnessError::InvalidConfig(format!(
            "episode {}: {label:?} is not an outcome of {}",
            episode.index,
            task.name()
        ))
    })?;
    if episode.seed != episode_seed(seed, episode.index) {
        return Err(HarnessError::InvalidConfig(format!(
            "episode {} has seed {}, which is not episode {} of base seed {seed}",
            episode.index, episode.seed, episode.index
        )));
    }
    Ok(episode)
}

/// The fields of a summary that say which evaluation it is: shards of one evaluation agree on
/// all of them.
const IDENTITY_FIELDS: [&str; 9] = [
    "task",
    "policy",
    "policy_training",
    "episodes_requested",
    "seed",
    "distractors",
    "horizon_steps",
    "max_attempts",
    "knowledge",
];

/// One shard's `eval --json` file, read.
#[derive(Debug, Clone)]
pub struct ShardResult {
    /// Which shard it is.
    pub shard: Shard,
    /// The evaluation's task.
    pub task: capstan_skills::CapTask,
    /// Its summary as written.
    pub summary: Value,
    /// Its episodes.
    pub episodes: Vec<EpisodeResult>,
}

impl ShardResult {
    /// Reads the JSON `eval --json` wrote for a shard (or for a whole run: shard 0/1).
    pub fn from_json(value: Value) -> Result<Self> {
        let bad = |why: String| HarnessError::InvalidConfig(format!("not an eval --json result: {why}"));
        let task_name = value["task"].as_str().ok_or_else(|| bad("no task".into()))?;
        let task = task_named(task_name).ok_or_else(|| bad(format!("unknown task {task_name:?}")))?;
        let seed = value["seed"].as_u64().ok_or_else(|| bad("no seed".into()))?;
        let shard = match value.get("shard") {
            Some(s) => serde_json::from_value(s.clone()).map_err(|e| bad(e.to_string()))?,
            None => Shard::default(),
        };
        let details = value["episodes_detail"].as_array().ok_or_else(|| bad("no episodes_detail".into()))?;
        let episodes = details.iter().map(|e| episode_from_json(e.clone(), task, seed)).collect::<Result<Vec<_>>>()?;
        if let Some(e) = episodes.iter().find(|e| !shard.contains(e.index)) {
            return Err(bad(format!("episode {} is not one of shard {shard}'s", e.index)));
        }
        let mut summary = value;
        if let Some(map) = summary.as_object_mut() {
            map.remove("episodes_detail");
        }
        Ok(Self { shard, task, summary, episodes })
    }
}

/// Joins shards into the result of one run over every episode: the episodes in index order and
/// the summary computed from them by `summarise` (through `tally`). Every shard of the split
/// must be there once, agree on what evaluation it is, and no episode may come twice. Timing
/// fields add up: `wall_s` is the shards' total, the rates are per second of it.
pub fn merge(shards: Vec<ShardResult>) -> Result<(Value, Vec<EpisodeResult>)> {
    let first = shards.first().ok_or_else(|| HarnessError::InvalidConfig("no shard results to merge".into()))?;
    let count = first.shard.count;
    let mut seen = BTreeSet::new();
    for s in &shards {
        if s.shard.count != count {
            return Err(HarnessError::InvalidConfig(format!(
                "shard {} is one of {}, shard {} one of {count}: not one split",
                s.shard, s.shard.count, first.shard
            )));
        }
        for field in IDENTITY_FIELDS {
            if s.summary.get(field) != first.summary.get(field) {
                return Err(HarnessError::InvalidConfig(format!(
                    "shards {} and {} are of different evaluations: their {field} differ",
                    first.shard, s.shard
                )));
            }
        }
        if !seen.insert(s.shard.index) {
            return Err(HarnessError::InvalidConfig(format!("shard {} is given twice", s.shard)));
        }
    }
    if let Some(missing) = (0..count).find(|k| !seen.contains(k)) {
        return Err(HarnessError::InvalidConfig(format!("shard {missing}/{count} is missing")));
    }
    let mut episodes: Vec<EpisodeResult> = shards.iter().flat_map(|s| s.episodes.iter().cloned()).collect();
    episodes.sort_by_key(|e| e.index);
    if let Some(w) = episodes.windows(2).find(|w| w[0].index == w[1].index) {
        return Err(HarnessError::InvalidConfig(format!("episode {} comes twice", w[0].index)));
    }
    let wall_s: f64 = shards.iter().map(|s| s.summary["wall_s"].as_f64().unwrap_or(0.0)).sum();
    let interrupted = shards.iter().any(|s| s.summary["interrupted"].as_bool().unwrap_or(true));
    let mut summary = first.summary.clone();
    let tally = serde_json::to_value(crate::eval::tally(first.task, &episodes))
        .map_err(|e| HarnessError::InvalidConfig(format!("the merged summary: {e}")))?;
    if let (Some(out), Some(fields)) = (summary.as_object_mut(), tally.as_object()) {
        out.extend(fields.clone());
        out.remove("shard");
        let steps: usize = episodes.iter().map(|e| e.steps).sum();
        #[allow(clippy::cast_precision_loss)]
        let rates = [
            ("episodes_per_s", episodes.len() as f64 / wall_s.max(1e-9)),
            ("env_steps_per_s", steps as f64 / wall_s.max(1e-9)),
        ];
        for (name, v) in rates {
            out.insert(name.into(), v.into());
        }
        out.insert("episodes".into(), episodes.len().into());
        out.insert("wall_s".into(), wall_s.into());
        out.insert("interrupted".into(), interrupted.into());
        let jobs: u64 = shards.iter().map(|s| s.summary["jobs"].as_u64().unwrap_or(1)).sum();
        out.insert("jobs".into(), jobs.into());
        // A learned policy's latency percentiles cannot be added up; each shard has its own.
        out.remove("policy_step_ms");
    }
    Ok((summary, episodes))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_parse_from_text_and_from_the_schedulers_variables() {
        let none = |_: &str| None;
        assert_eq!(Shard::parse("3/8", none).unwrap(), Shard { index: 3, count: 8 });
        let slurm = |name: &str| (name == "SLURM_ARRAY_TASK_ID").then(|| "5".to_string());
        assert_eq!(Shard::parse("env/8", slurm).unwrap(), Shard { index: 5, count: 8 });
        let k8s = |name: &str| (name == "JOB_COMPLETION_INDEX").then(|| "7".to_string());
        assert_eq!(Shard::parse("env/8", k8s).unwrap(), Shard { index: 7, count: 8 });
        for (text, why) in [
            ("8/8", "must be below N"),
            ("1", "K/N"),
            ("a/2", "not a whole number"),
            ("0/0", "N must be 1"),
            ("env/4", "none of SLURM_ARRAY_TASK_ID"),
        ] {
            let e = Shard::parse(text, none).unwrap_err().to_string();
            assert!(e.contains(why), "{text}: {e}");
        }
        assert!(Shard::parse("env/4", k8s).unwrap_err().to_string().contains("from JOB_COMPLETION_INDEX"));
        let s = Shard { index: 2, count: 3 };
        assert_eq!((0..9).filter(|&i| s.contains(i)).collect::<Vec<_>>(), vec![2, 5, 8]);
        assert_eq!(serde_json::to_value(s).unwrap(), "2/3");
        assert_eq!(serde_json::from_value::<Shard>("2/3".into()).unwrap(), s);
    }
}
