//! Seeded skill evaluation in the EgoGym protocol: episodes in parallel over worker threads,
//! results identical whatever the number of workers.

use std::collections::BTreeMap;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use capstan_robots::Observe;
use capstan_sim::{PickOutcome, PickSceneConfig, SimParams, classify_pick, pick_facts, pick_task};
use capstan_skills::{
    CancelToken, CapSkillConfig, ContactPolicy, GeometricPickPolicy, PickExpert, SkillStatus, StepEvent, run_cap_skill,
};
use capstan_vlm::{OraclePointer, Pointer};
use serde::{Deserialize, Serialize};

use crate::{AgentError, Result, wilson_interval};

/// Which Pick policy to evaluate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PolicyKind {
    /// The unprivileged depth-and-anchor policy.
    Geometric,
    /// The privileged expert.
    Expert,
}

impl PolicyKind {
    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            PolicyKind::Geometric => "geometric",
            PolicyKind::Expert => "expert",
        }
    }

    /// A fresh policy of this kind.
    pub fn build(self) -> Box<dyn ContactPolicy> {
        match self {
            PolicyKind::Geometric => Box::new(GeometricPickPolicy::new()),
            PolicyKind::Expert => Box::new(PickExpert::new()),
        }
    }
}

/// An evaluation run.
#[derive(Debug, Clone)]
pub struct PickEvalConfig {
    /// Number of episodes.
    pub episodes: usize,
    /// Base seed; episode `i` uses [`episode_seed`]`(seed, i)`.
    pub seed: u64,
    /// Scene generation.
    pub scene: PickSceneConfig,
    /// The policy.
    pub policy: PolicyKind,
    /// Worker threads (default 1).
    pub jobs: usize,
    /// Episode horizon in CAP steps (default 80).
    pub horizon_steps: usize,
    /// Simulator parameters.
    pub sim: SimParams,
}

impl PickEvalConfig {
    /// Checks the configuration before anything runs.
    pub fn validate(&self) -> Result<()> {
        if self.episodes == 0 {
            return Err(AgentError::InvalidConfig("at least one episode is needed".into()));
        }
        if self.jobs == 0 {
            return Err(AgentError::InvalidConfig("--jobs must be at least 1".into()));
        }
        if self.horizon_steps == 0 {
            return Err(AgentError::InvalidConfig("the horizon must be at least one step".into()));
        }
        self.scene.validate()?;
        Ok(())
    }
}

/// The seed of episode `index`: SplitMix64 of the base seed and the index, so that episodes are
/// independent of each other and of how they are scheduled.
pub fn episode_seed(base: u64, index: usize) -> u64 {
    let mut z = base ^ (index as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15);
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The result of one episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeResult {
    /// Episode index in the run.
    pub index: usize,
    /// Scene seed.
    pub seed: u64,
    /// Distractors in the scene.
    pub distractors: usize,
    /// Target name.
    pub target: String,
    /// The classified outcome.
    pub outcome: PickOutcome,
    /// Largest target lift, m.
    pub max_lift_m: f64,
    /// CAP steps executed.
    pub steps: usize,
    /// How the skill ended, if it ran.
    pub status: Option<SkillStatus>,
    /// An error that ended the episode early (pointing or skill), if any.
    pub error: Option<String>,
    /// Time spent in physics, s (wall clock, informational).
    pub physics_s: f64,
    /// Time spent rendering, s (wall clock, informational).
    pub render_s: f64,
    /// Frames rendered.
    pub frames: u64,
    /// Physics steps taken.
    pub physics_steps: u64,
}

impl EpisodeResult {
    /// Whether the episode succeeded.
    pub fn success(&self) -> bool {
        self.outcome == PickOutcome::Success
    }
}

/// Runs one seeded Pick episode; `observer` sees every step (for demos and recordings).
pub fn run_pick_episode(
    index: usize,
    config: &PickEvalConfig,
    cancel: &CancelToken,
    observer: &mut dyn FnMut(&StepEvent<'_>),
) -> Result<EpisodeResult> {
    let seed = episode_seed(config.seed, index);
    let (scene, mut robot) = pick_task(seed, &config.scene, config.sim.clone())?;
    let target = scene.target();
    let first = robot.observe()?;
    let mut policy = config.policy.build();
    let skill = CapSkillConfig { horizon_steps: config.horizon_steps, ..CapSkillConfig::pick() };
    let (status, steps, error) = match OraclePointer::new().point(&first, &target.name) {
        Ok(pixel) => match run_cap_skill(&mut robot, policy.as_mut(), first, pixel, &skill, cancel, observer) {
            Ok(report) => (Some(report.status), report.steps, None),
            Err(e) => (None, 0, Some(e.to_string())),
        },
        Err(e) => (None, 0, Some(e.to_string())),
    };
    let facts = pick_facts(robot.world(), target.id);
    let timing = robot.world().timing();
    Ok(EpisodeResult {
        index,
        seed,
        distractors: scene.num_distractors(),
        target: target.name.clone(),
        outcome: classify_pick(&facts),
        max_lift_m: facts.target_max_lift_m,
        steps,
        status,
        error,
        physics_s: timing.physics.as_secs_f64(),
        render_s: timing.render.as_secs_f64(),
        frames: timing.frames,
        physics_steps: robot.world().physics_steps(),
    })
}

/// Success counts for one number of distractors.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Bucket {
    /// Episodes.
    pub episodes: usize,
    /// Successes.
    pub successes: usize,
}

/// The summary of an evaluation, as written by `--json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalSummary {
    /// "pick".
    pub task: String,
    /// Policy name.
    pub policy: String,
    /// Episodes finished.
    pub episodes: usize,
    /// Episodes asked for.
    pub episodes_requested: usize,
    /// Base seed.
    pub seed: u64,
    /// Distractor range, "min-max".
    pub distractors: String,
    /// Horizon, steps.
    pub horizon_steps: usize,
    /// Fraction of successes.
    pub success_rate: f64,
    /// Wilson 95% interval of the success rate.
    pub ci95: [f64; 2],
    /// Count per failure mode (success included), every mode listed.
    pub failure_modes: BTreeMap<String, usize>,
    /// Success by number of distractors.
    pub by_distractors: BTreeMap<usize, Bucket>,
    /// Episodes that ended with an error.
    pub errors: usize,
    /// Mean CAP steps per episode.
    pub mean_steps: f64,
    /// Episodes per wall-clock second.
    pub episodes_per_s: f64,
    /// CAP environment steps per wall-clock second.
    pub env_steps_per_s: f64,
    /// Worker threads.
    pub jobs: usize,
    /// Wall-clock time, s.
    pub wall_s: f64,
    /// Whether the run was interrupted before all episodes finished.
    pub interrupted: bool,
}

/// Summarises finished episodes.
pub fn summarise(config: &PickEvalConfig, results: &[EpisodeResult], wall: Duration, interrupted: bool) -> EvalSummary {
    let n = results.len();
    let successes = results.iter().filter(|r| r.success()).count();
    let mut failure_modes: BTreeMap<String, usize> =
        PickOutcome::ALL.iter().map(|o| (o.label().to_string(), 0)).collect();
    let mut by_distractors: BTreeMap<usize, Bucket> = BTreeMap::new();
    for r in results {
        *failure_modes.entry(r.outcome.label().to_string()).or_default() += 1;
        let b = by_distractors.entry(r.distractors).or_default();
        b.episodes += 1;
        b.successes += usize::from(r.success());
    }
    let steps: usize = results.iter().map(|r| r.steps).sum();
    let (lo, hi) = wilson_interval(successes, n);
    let wall_s = wall.as_secs_f64().max(1e-9);
    #[allow(clippy::cast_precision_loss)]
    EvalSummary {
        task: "pick".into(),
        policy: config.policy.name().into(),
        episodes: n,
        episodes_requested: config.episodes,
        seed: config.seed,
        distractors: format!("{}-{}", config.scene.distractors_min, config.scene.distractors_max),
        horizon_steps: config.horizon_steps,
        success_rate: if n == 0 { 0.0 } else { successes as f64 / n as f64 },
        ci95: [lo, hi],
        failure_modes,
        by_distractors,
        errors: results.iter().filter(|r| r.error.is_some()).count(),
        mean_steps: if n == 0 { 0.0 } else { steps as f64 / n as f64 },
        episodes_per_s: n as f64 / wall_s,
        env_steps_per_s: steps as f64 / wall_s,
        jobs: config.jobs,
        wall_s,
        interrupted,
    }
}

/// Runs an evaluation over `config.jobs` threads. `on_done` is called after each episode (from
/// worker threads) with the number finished so far. Cancelling stops scheduling new episodes and
/// cancels running ones; the episodes finished before are returned, ordered by index.
pub fn run_pick_eval(
    config: &PickEvalConfig,
    cancel: &CancelToken,
    on_done: &(dyn Fn(usize) + Sync),
) -> Result<(Vec<EpisodeResult>, EvalSummary)> {
    config.validate()?;
    let start = Instant::now();
    let next = AtomicUsize::new(0);
    let finished = AtomicUsize::new(0);
    let slots: Mutex<Vec<Option<Result<EpisodeResult>>>> = Mutex::new((0..config.episodes).map(|_| None).collect());
    std::thread::scope(|s| {
        for _ in 0..config.jobs.min(config.episodes) {
            s.spawn(|| {
                loop {
                    if cancel.is_cancelled() {
                        break;
                    }
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    if i >= config.episodes {
                        break;
                    }
                    let r = run_pick_episode(i, config, cancel, &mut |_| {});
                    // A cancelled episode is incomplete: leave it out rather than count it.
                    if cancel.is_cancelled() {
                        break;
                    }
                    slots.lock().expect("no worker panics while holding the lock")[i] = Some(r);
                    on_done(finished.fetch_add(1, Ordering::SeqCst) + 1);
                }
            });
        }
    });
    let slots = slots.into_inner().expect("workers finished");
    let mut results = Vec::with_capacity(config.episodes);
    for slot in slots.into_iter().flatten() {
        results.push(slot?);
    }
    let interrupted = results.len() < config.episodes;
    let summary = summarise(config, &results, start.elapsed(), interrupted);
    Ok((results, summary))
}
