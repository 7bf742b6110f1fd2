//! The components a run is built from, by name: which policy runs the CAP skills, which pointer
//! gives contact points, which verifier judges. The oracles among them get the simulator's truth
//! handle here, and nowhere else.

use std::sync::{Arc, Mutex};
use std::time::Instant;

use capstan_learned::bench::Latency;
use capstan_learned::{CapModel, CapPolicy};
use capstan_robots::CapAction;
use capstan_robots::map::MapPlace;
use capstan_sim::truth::TruthHandle;
use capstan_skills::{
    CapTask, ContactPolicy, GeometricArticulatedPolicy, GeometricPickPolicy, PolicyInput, SkillError,
};
use capstan_verifier::{AllOf, GripperVerifier, ModelVerifier, NoisyVerifier, Verifier};
use capstan_vlm::provider::{Budget, RetryPolicy as ModelRetry};
use capstan_vlm::{Endpoint, ModelPointer, PointFormat, Pointer};
use serde::Serialize;

use crate::Result;

/// What a run's figures were obtained with: the pointer, the verifier, the map's error and the
/// odometry. Every summary and JSON carries one, so that a figure always says what the robot knew.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, serde::Deserialize)]
pub struct Knowledge {
    /// The pointer ("oracle", "noisy oracle", a model).
    pub pointer: String,
    /// The verifier ("ground truth", "noisy (fp 0.5, fn 0.1)", "gripper", a model).
    pub verifier: String,
    /// How far the robot's map is off ("none", "2 cm and 2 deg per place", "no map").
    pub map_error: String,
    /// How the base knows where it is ("exact", "drift 1% 0.5deg/m", "no base").
    pub odometry: String,
}

impl Knowledge {
    /// One line for a summary.
    pub fn line(&self) -> String {
        format!(
            "pointer: {}, verifier: {}, map error: {}, odometry: {}",
            self.pointer, self.verifier, self.map_error, self.odometry
        )
    }
}
use crate::oracles::{
    ArticulatedExpert, GroundTruthVerifier, NoisyOraclePointer, OraclePointer, PickExpert, PointingNoise,
};

/// Which policy to evaluate.
#[derive(Debug, Clone)]
pub enum PolicyKind {
    /// The unprivileged depth-and-anchor policy of the task.
    Geometric,
    /// The privileged expert of the task.
    Expert,
    /// Learned CAPs (the paper's VQ-BeT) from checkpoints.
    Learned(LearnedPolicies),
}

impl PolicyKind {
    /// Lower-case name ("geometric", "expert", "cap:PATH").
    pub fn name(&self) -> String {
        match self {
            PolicyKind::Geometric => "geometric".into(),
            PolicyKind::Expert => "expert".into(),
            PolicyKind::Learned(l) => l.label(),
        }
    }

    /// A fresh policy of this kind for a task; an expert reads `truth`.
    pub fn build(&self, task: CapTask, truth: &TruthHandle) -> Box<dyn ContactPolicy> {
        match (self, task) {
            (PolicyKind::Geometric, CapTask::Pick) => Box::new(GeometricPickPolicy::new()),
            (PolicyKind::Expert, CapTask::Pick) => Box::new(PickExpert::new(truth.clone())),
            (PolicyKind::Geometric, CapTask::Open) => Box::new(GeometricArticulatedPolicy::open()),
            (PolicyKind::Expert, CapTask::Open) => Box::new(ArticulatedExpert::open(truth.clone())),
            (PolicyKind::Geometric, CapTask::Close) => Box::new(GeometricArticulatedPolicy::close()),
            (PolicyKind::Expert, CapTask::Close) => Box::new(ArticulatedExpert::close(truth.clone())),
            (PolicyKind::Learned(l), task) => l.build(task),
        }
    }

    /// Per-step latency of a learned policy over everything built from this kind so far.
    pub fn step_latency(&self) -> Option<StepLatency> {
        match self {
            PolicyKind::Learned(l) => l.step_latency(),
            _ => None,
        }
    }

    /// How a learned policy's checkpoint for `task` was trained, where it says.
    pub fn training_record(&self, task: CapTask) -> Option<std::collections::BTreeMap<String, String>> {
        match self {
            PolicyKind::Learned(l) => l.model(task).map(|m| m.provenance().clone()).filter(|p| !p.is_empty()),
            _ => None,
        }
    }
}

/// Learned CAPs for Pick, Open and Close: one checkpoint for all tasks (an evaluation of one
/// skill), or one per task. Each built policy has its own frame cache; the weights are shared.
#[derive(Debug, Clone)]
pub struct LearnedPolicies {
    models: Vec<(CapTask, Arc<CapModel>)>,
    source: String,
    step_ms: Arc<Mutex<Vec<f64>>>,
}

/// Per-step latency of a learned policy, ms (wall clock on this machine).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StepLatency {
    /// Median.
    pub p50_ms: f64,
    /// 99th percentile.
    pub p99_ms: f64,
    /// Steps timed.
    pub steps: usize,
}

impl LearnedPolicies {
    /// One model for every task; `source` names it in reports (`cap:pick.safetensors`).
    pub fn single(model: CapModel, source: impl Into<String>) -> Self {
        let model = Arc::new(model);
        Self {
            models: [CapTask::Pick, CapTask::Open, CapTask::Close].into_iter().map(|t| (t, model.clone())).collect(),
            source: source.into(),
            step_ms: Arc::default(),
        }
    }

    /// One model per task.
    pub fn per_task(models: Vec<(CapTask, CapModel)>, source: impl Into<String>) -> Self {
        Self {
            models: models.into_iter().map(|(t, m)| (t, Arc::new(m))).collect(),
            source: source.into(),
            step_ms: Arc::default(),
        }
    }

    /// The name in reports.
    pub fn label(&self) -> String {
        self.source.clone()
    }

    /// The model of a task, if there is one.
    pub fn model(&self, task: CapTask) -> Option<&Arc<CapModel>> {
        self.models.iter().find(|(t, _)| *t == task).map(|(_, m)| m)
    }

    fn build(&self, task: CapTask) -> Box<dyn ContactPolicy> {
        match self.model(task) {
            Some(model) => Box::new(TimedPolicy {
                inner: CapPolicy::new(model.clone(), format!("{} ({})", self.source, task.name())),
                step_ms: self.step_ms.clone(),
            }),
            None => Box::new(MissingModel { name: format!("{} has no {} checkpoint", self.source, task.name()) }),
        }
    }

    fn step_latency(&self) -> Option<StepLatency> {
        let ms = self.step_ms.lock().ok()?.clone();
        let steps = ms.len();
        let l = Latency::of_ms(ms)?;
        Some(StepLatency { p50_ms: l.p50_ms, p99_ms: l.p99_ms, steps })
    }
}

/// A learned policy whose steps are timed for the run's summary.
#[derive(Debug)]
struct TimedPolicy {
    inner: CapPolicy,
    step_ms: Arc<Mutex<Vec<f64>>>,
}

impl ContactPolicy for TimedPolicy {
    fn name(&self) -> &str {
        self.inner.name()
    }

    fn reset(&mut self) {
        self.inner.reset();
    }

    fn act(&mut self, input: &PolicyInput<'_>) -> capstan_skills::Result<CapAction> {
        let start = Instant::now();
        let action = self.inner.act(input);
        if let Ok(mut ms) = self.step_ms.lock() {
            ms.push(start.elapsed().as_secs_f64() * 1e3);
        }
        action
    }
}

/// The policy of a task a folder of checkpoints has none for: every step fails with that reason.
#[derive(Debug)]
struct MissingModel {
    name: String,
}

impl ContactPolicy for MissingModel {
    fn name(&self) -> &str {
        &self.name
    }

    fn reset(&mut self) {}

    fn act(&mut self, _input: &PolicyInput<'_>) -> capstan_skills::Result<CapAction> {
        Err(SkillError::Policy { policy: self.name.clone(), reason: "no checkpoint for this task".into() })
    }
}

/// A model behind an endpoint, and how many calls it may take per episode or trial.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModelChoice {
    /// Where the model is.
    pub endpoint: Endpoint,
    /// Most calls per episode (eval) or trial (missions), retries included.
    pub max_calls: u64,
}

impl ModelChoice {
    pub(crate) fn budget(&self) -> Budget {
        Budget::new(Some(self.max_calls), None)
    }
}

/// Which verifier judges each attempt.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum VerifierKind {
    /// The simulator's ground truth.
    GroundTruth,
    /// Ground truth flipped at these rates.
    Noisy {
        /// Probability of calling a failure a success.
        false_positive_rate: f64,
        /// Probability of calling a success a failure.
        false_negative_rate: f64,
    },
    /// A VLM shown the frames before, during and after.
    Model(ModelChoice),
    /// The robot's gripper and arm motion, no model (`--verifier gripper`).
    Gripper,
    /// The gripper first, then a VLM for what it passes (`--verifier gripper+vlm`).
    GripperAndModel(ModelChoice),
}

/// Which pointer picks the contact point.
#[derive(Debug, Clone, PartialEq)]
pub enum PointerKind {
    /// The centre of the target's visible segmentation.
    Oracle,
    /// The oracle with a VLM's mistakes.
    Noisy(PointingNoise),
    /// A VLM asked in its family's format.
    Model {
        /// The family's pointing format.
        format: PointFormat,
        /// The model.
        model: ModelChoice,
    },
}

impl PointerKind {
    /// The pointer in words, for reports ("oracle", "noisy oracle", "molmo (allenai/Molmo-7B-D-0924)").
    pub fn label(&self) -> String {
        match self {
            PointerKind::Oracle => "oracle".into(),
            PointerKind::Noisy(_) => "noisy oracle".into(),
            PointerKind::Model { format, model } => format!("{} ({})", format.name(), model.endpoint.model),
        }
    }

    /// The pointer of this kind; `seed` drives its noise and its retries' jitter, and the
    /// oracles read `truth`.
    pub fn build(&self, seed: u64, truth: &TruthHandle) -> Result<Box<dyn Pointer>> {
        Ok(match self {
            PointerKind::Oracle => Box::new(OraclePointer::new(truth.clone())),
            PointerKind::Noisy(noise) => Box::new(NoisyOraclePointer::new(truth.clone(), *noise, seed ^ 0x5eed_0001)),
            PointerKind::Model { format, model } => Box::new(ModelPointer::new(
                model.endpoint.connect()?,
                *format,
                ModelRetry::default(),
                model.budget(),
                seed ^ 0x5eed_0003,
            )),
        })
    }

    /// Checks what can be checked before a run (a model's key and timeout).
    pub fn check(&self) -> Result<()> {
        if let PointerKind::Model { model, .. } = self {
            model.endpoint.check()?;
        }
        Ok(())
    }
}

impl VerifierKind {
    /// The verifier of this kind; `seed` drives its noise and its retries' jitter, and the
    /// oracle reads `truth` (`places`: the scene's, for Drop's check).
    pub fn build(&self, seed: u64, truth: &TruthHandle, places: &[MapPlace]) -> Result<Box<dyn Verifier>> {
        let oracle = || GroundTruthVerifier::new(truth.clone(), places.to_vec());
        Ok(match self {
            VerifierKind::GroundTruth => Box::new(oracle()),
            VerifierKind::Noisy { false_positive_rate, false_negative_rate } => {
                Box::new(NoisyVerifier::new(oracle(), *false_positive_rate, *false_negative_rate, seed ^ 0x5eed_0002)?)
            }
            VerifierKind::Model(model) => Box::new(Self::model(model, seed)?),
            VerifierKind::Gripper => Box::new(GripperVerifier::default()),
            VerifierKind::GripperAndModel(model) => {
                Box::new(AllOf::new(vec![Box::new(GripperVerifier::default()), Box::new(Self::model(model, seed)?)]))
            }
        })
    }

    fn model(model: &ModelChoice, seed: u64) -> Result<ModelVerifier> {
        Ok(ModelVerifier::new(model.endpoint.connect()?, ModelRetry::default(), model.budget(), seed ^ 0x5eed_0004))
    }

    /// The verifier in words, for reports ("ground truth", "noisy (fp 0.5, fn 0.1)", "gripper").
    pub fn label(&self) -> String {
        match self {
            VerifierKind::GroundTruth => "ground truth".into(),
            VerifierKind::Noisy { false_positive_rate, false_negative_rate } => {
                format!("noisy (fp {false_positive_rate}, fn {false_negative_rate})")
            }
            VerifierKind::Model(m) => format!("vlm ({})", m.endpoint.model),
            VerifierKind::Gripper => "gripper".into(),
            VerifierKind::GripperAndModel(m) => format!("gripper+vlm ({})", m.endpoint.model),
        }
    }

    /// Checks what can be checked before a run: the noise rates, a model's key and timeout.
    pub fn check(&self) -> Result<()> {
        match self {
            VerifierKind::Model(model) | VerifierKind::GripperAndModel(model) => model.endpoint.check()?,
            VerifierKind::Noisy { false_positive_rate, false_negative_rate } => {
                for (name, r) in [("false-positive", false_positive_rate), ("false-negative", false_negative_rate)] {
                    if !(0.0..=1.0).contains(r) {
                        return Err(crate::HarnessError::InvalidConfig(format!("{name} rate {r} outside 0..1")));
                    }
                }
            }
            VerifierKind::GroundTruth | VerifierKind::Gripper => {}
        }
        Ok(())
    }
}
