//! Verifiers judge whether a skill did what it was asked, and the retry policy says what to do
//! when they say no.
//!
//! - [`Verifier`]: the contract. A verifier gets the [`Check`] (what should now be true) and the
//!   [`Evidence`] (observations before, during and after): what a real robot has. (The
//!   simulator's ground-truth verifier is an oracle and lives with the simulator harness, which
//!   alone can give it ground truth.)
//! - [`NoisyVerifier`]: wraps another verifier and flips its answers with configured false-positive
//!   and false-negative rates, to study how a real VLM verifier's mistakes propagate (the paper
//!   names verifier false positives as the main remaining failure of long-horizon runs).
//! - [`RetryPolicy`]: a plain value: how many attempts, and what happens between them.
//! - [`ModelVerifier`]: a VLM shown the frames before, during and after, asked the check's
//!   question.
//! - [`GripperVerifier`]: the verifier a robot has without any model, from its gripper and its
//!   own arm motion; [`AllOf`] combines it with a model's verdict.
//! - [`parse_yes_no`]: a verifier model's answer read as a verdict, uncertain when unclear.

use capstan_robots::Observation;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

mod answer;
mod gripper;
mod model;

pub use answer::parse_yes_no;
pub use gripper::{AllOf, GripperThresholds, GripperVerifier};
pub use model::ModelVerifier;

/// Errors of verification.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum VerifierError {
    /// An oracle (the simulator's ground-truth verifier) cannot answer: its ground truth is not
    /// to be had.
    #[error("verifier {verifier} cannot answer: {why}")]
    Oracle {
        /// The verifier.
        verifier: String,
        /// Why.
        why: String,
    },
    /// A rate or limit is outside its range.
    #[error("invalid verifier configuration: {0}")]
    InvalidConfig(String),
    /// The verifier's model could not be asked (after retries), or the call budget is spent.
    #[error("the verifier model failed: {0}")]
    Model(String),
}

/// Result alias for this crate.
pub type Result<T, E = VerifierError> = std::result::Result<T, E>;

/// What a skill was asked to achieve.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Check {
    /// The skill ("pick", "open", "close", "drop", "move_base").
    pub skill: String,
    /// Its target, by name (a place, for Drop).
    pub target: String,
    /// The object the skill moves, where it is not the target (Drop: what was released).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub object: Option<String>,
    /// Where the skill made contact, world frame, m (CAP skills: the anchor at the start).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub anchor_world_m: Option<[f64; 3]>,
    /// Where the skill acted on the scene, world frame, m (Drop: the release point).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub point_world_m: Option<[f64; 3]>,
    /// The closed front of the door's or drawer's place as the robot's map has it (Open, Close).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub front: Option<PartFront>,
    /// The question, in words ("is the red mug held and lifted off the table?").
    pub question: String,
}

/// The plane a closed door or drawer front lies in, from the robot's map (off by its error).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PartFront {
    /// A point of the front at the floor, world frame, m.
    pub point_world_m: [f64; 3],
    /// The front's horizontal outward normal (towards where the robot stands), world frame.
    pub outward_world: [f64; 3],
}

impl PartFront {
    /// How far out of the front a world point is, m (negative behind it).
    pub fn out_m(&self, point: &nalgebra::Point3<f64>) -> f64 {
        (point - nalgebra::Point3::from(self.point_world_m)).dot(&nalgebra::Vector3::from(self.outward_world))
    }
}

impl Check {
    /// The check of a skill on a target, with the question a VLM verifier would be asked in the
    /// style of RUM: did the robot do it, and is it still true in the last frame.
    pub fn new(skill: &str, target: &str) -> Self {
        let question = match skill {
            "pick" => format!("Is the {target} held by the gripper and lifted, in the last frame?"),
            "open" => format!("Has the robot opened the {target}, and is it open in the last frame?"),
            "close" => format!("Has the robot closed the {target}, and is it closed in the last frame?"),
            "drop" => {
                format!("Has the robot released the object over the {target}, and is it there in the last frame?")
            }
            other => format!("Did the robot {other} {target}, and is that true in the last frame?"),
        };
        Self {
            skill: skill.to_string(),
            target: target.to_string(),
            object: None,
            anchor_world_m: None,
            point_world_m: None,
            front: None,
            question,
        }
    }

    /// The check of a Drop: `object` released at `place` (into a container, onto a surface).
    pub fn drop(object: &str, place: &str, into: bool) -> Self {
        let question = format!(
            "Has the robot released the {object} {} the {place}, and is it {} the {place} in the last frame?",
            if into { "into" } else { "onto" },
            if into { "in" } else { "on" },
        );
        Self {
            skill: "drop".into(),
            target: place.to_string(),
            object: Some(object.to_string()),
            anchor_world_m: None,
            point_world_m: None,
            front: None,
            question,
        }
    }
}

/// What the robot's arm and gripper reported at one step of a skill.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StepState {
    /// The camera pose (the robot's kinematics and odometry), world frame.
    pub world_from_camera: nalgebra::Isometry3<f64>,
    /// Measured aperture, 0 = closed, 1 = open.
    pub gripper_aperture: f64,
    /// The gripper command sent at the step.
    pub gripper_command: f64,
}

/// What a verifier may look at: what the robot saw, and what its arm and gripper did.
#[derive(Debug, Clone, Copy)]
pub struct Evidence<'a> {
    /// The observation before the skill ran.
    pub before: Option<&'a Observation>,
    /// An observation while it ran (at contact, where there was one).
    pub during: Option<&'a Observation>,
    /// The observation after.
    pub after: &'a Observation,
    /// The arm and gripper at every step of the skill, in order (empty for scripted skills).
    pub steps: &'a [StepState],
}

/// A verifier's answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum Verdict {
    /// It worked.
    Pass,
    /// It did not.
    Fail,
    /// The verifier cannot tell.
    Uncertain,
}

impl Verdict {
    /// Whether this verdict contradicts the truth `truth` (a false positive or a false
    /// negative); `None` for an uncertain verdict or an unknown truth.
    pub fn is_wrong(self, truth: Option<bool>) -> Option<bool> {
        let said = match self {
            Verdict::Pass => true,
            Verdict::Fail => false,
            Verdict::Uncertain => return None,
        };
        truth.map(|t| t != said)
    }
}

/// A verdict with its reasons.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Judgement {
    /// The answer.
    pub verdict: Verdict,
    /// Confidence in it, 0..1.
    pub confidence: f64,
    /// Why, in words.
    pub rationale: String,
    /// The model's raw answer, if a model gave it.
    pub raw: Option<String>,
}

impl Judgement {
    /// The judgement of an attempt whose skill never ran (no contact point could be had): a
    /// failure, without asking a verifier about a scene nothing happened in.
    pub fn not_run(why: &str) -> Self {
        Self { verdict: Verdict::Fail, confidence: 1.0, rationale: format!("the skill did not run: {why}"), raw: None }
    }
}

/// Judges whether a check holds.
pub trait Verifier: Send {
    /// A short name.
    fn name(&self) -> &str;
    /// The judgement of `check` on `evidence`.
    fn verify(&mut self, check: &Check, evidence: &Evidence<'_>) -> Result<Judgement>;
    /// The judgement of an attempt whose skill never ran (default: [`Judgement::not_run`]);
    /// wrappers that keep account of verdicts see these too.
    fn judge_not_run(&mut self, _check: &Check, why: &str) -> Judgement {
        Judgement::not_run(why)
    }
    /// The model calls made since the last take, as recording records (none for verifiers
    /// that call no model).
    fn take_exchanges(&mut self) -> Vec<serde_json::Value> {
        Vec::new()
    }
}

/// Flips another verifier's pass/fail answers: a failure is reported as a pass with probability
/// `false_positive_rate`, a success as a failure with `false_negative_rate`. Seeded.
#[derive(Debug)]
pub struct NoisyVerifier<V> {
    inner: V,
    false_positive_rate: f64,
    false_negative_rate: f64,
    rng: ChaCha8Rng,
}

impl<V: Verifier> NoisyVerifier<V> {
    /// Wraps `inner`; rates must be in `[0, 1]`.
    pub fn new(inner: V, false_positive_rate: f64, false_negative_rate: f64, seed: u64) -> Result<Self> {
        for (name, r) in [("false-positive", false_positive_rate), ("false-negative", false_negative_rate)] {
            if !(0.0..=1.0).contains(&r) {
                return Err(VerifierError::InvalidConfig(format!("{name} rate {r} outside 0..1")));
            }
        }
        Ok(Self { inner, false_positive_rate, false_negative_rate, rng: ChaCha8Rng::seed_from_u64(seed) })
    }
}

impl<V: Verifier> Verifier for NoisyVerifier<V> {
    fn name(&self) -> &str {
        "noisy"
    }

    fn verify(&mut self, check: &Check, evidence: &Evidence<'_>) -> Result<Judgement> {
        let mut j = self.inner.verify(check, evidence)?;
        // Draw every time, so that the sequence of draws does not depend on the answers.
        let draw: f64 = self.rng.random();
        let flipped = match j.verdict {
            Verdict::Pass if draw < self.false_negative_rate => Some(Verdict::Fail),
            Verdict::Fail if draw < self.false_positive_rate => Some(Verdict::Pass),
            _ => None,
        };
        if let Some(v) = flipped {
            j.rationale = format!("{} (flipped by the noise model)", j.rationale);
            j.verdict = v;
        }
        Ok(j)
    }

    fn judge_not_run(&mut self, check: &Check, why: &str) -> Judgement {
        self.inner.judge_not_run(check, why)
    }

    fn take_exchanges(&mut self) -> Vec<serde_json::Value> {
        self.inner.take_exchanges()
    }
}

/// What happens between two attempts of a skill.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BetweenAttempts {
    /// Go back to the start pose and point again.
    ReturnToStart,
    /// Go back to the start pose moved by the next entry of RUM's schedule (base offsets up to
    /// ±8 cm, lift ±6 cm), and point again.
    PerturbStart,
}

/// The retry policy: a value, not a trait.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RetryPolicy {
    /// Attempts in all, the first included (default 10, as in the paper).
    pub max_attempts: usize,
    /// What happens between attempts (default: perturb the start, like RUM).
    pub between: BetweenAttempts,
}

impl Default for RetryPolicy {
    fn default() -> Self {
        Self { max_attempts: 10, between: BetweenAttempts::PerturbStart }
    }
}

/// RUM's schedule of start offsets (sideways m, up m) for retries, cycled.
pub const PERTURBATION_SCHEDULE_M: [(f64, f64); 10] = [
    (0.0, 0.0),
    (0.04, 0.0),
    (-0.04, 0.0),
    (0.0, 0.03),
    (0.0, -0.03),
    (0.08, 0.03),
    (-0.08, 0.03),
    (0.08, -0.03),
    (-0.08, -0.03),
    (0.0, 0.06),
];

impl RetryPolicy {
    /// A policy of `max_attempts`, which must be at least 1.
    pub fn new(max_attempts: usize, between: BetweenAttempts) -> Result<Self> {
        if max_attempts == 0 {
            return Err(VerifierError::InvalidConfig("at least one attempt is needed".into()));
        }
        Ok(Self { max_attempts, between })
    }

    /// Whether another attempt follows attempt `attempt` (1-based) judged `verdict`.
    pub fn should_retry(&self, attempt: usize, verdict: Verdict) -> bool {
        verdict != Verdict::Pass && attempt < self.max_attempts
    }

    /// The start offset (sideways, up) in metres for attempt `attempt` (1-based).
    pub fn start_offset_m(&self, attempt: usize) -> (f64, f64) {
        match self.between {
            BetweenAttempts::ReturnToStart => (0.0, 0.0),
            BetweenAttempts::PerturbStart => {
                PERTURBATION_SCHEDULE_M[attempt.saturating_sub(1) % PERTURBATION_SCHEDULE_M.len()]
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use capstan_robots::{CameraIntrinsics, DepthConvention, DepthImage, Image};

    fn obs() -> Observation {
        let k = CameraIntrinsics::iphone_resized(8, 8);
        let depth = DepthImage { depth_m: Image::filled(8, 8, 1.0), convention: DepthConvention::ZDepth };
        Observation::new(Image::filled(8, 8, 0), depth, k, nalgebra::Isometry3::identity(), 1.0, 0.0)
    }

    /// Says pass and fail in turn, starting with pass.
    struct Alternating(bool);

    impl Verifier for Alternating {
        fn name(&self) -> &str {
            "alternating"
        }

        fn verify(&mut self, _check: &Check, _evidence: &Evidence<'_>) -> Result<Judgement> {
            self.0 = !self.0;
            let verdict = if self.0 { Verdict::Pass } else { Verdict::Fail };
            Ok(Judgement { verdict, confidence: 1.0, rationale: String::new(), raw: None })
        }
    }

    #[test]
    fn verdicts_are_wrong_only_against_a_known_truth() {
        assert_eq!(Verdict::Pass.is_wrong(Some(false)), Some(true));
        assert_eq!(Verdict::Fail.is_wrong(Some(false)), Some(false));
        assert_eq!(Verdict::Pass.is_wrong(None), None);
        assert_eq!(Verdict::Uncertain.is_wrong(Some(true)), None);
        let drop = Check::drop("red mug", "bin", true);
        assert!(drop.question.contains("red mug into the bin"), "{}", drop.question);
        assert_eq!((drop.target.as_str(), drop.object.as_deref()), ("bin", Some("red mug")));
    }

    #[test]
    fn noisy_verifier_flips_at_the_configured_rates() {
        let o = obs();
        let check = Check::new("open", "top drawer");
        let mut v = NoisyVerifier::new(Alternating(false), 0.1, 0.3, 7).unwrap();
        let n = 20_000;
        let mut false_pos = 0;
        let mut false_neg = 0;
        for i in 0..n {
            // The inner verifier is right: it says pass on even draws, where the truth is pass.
            let truth = i % 2 == 0;
            let j = v.verify(&check, &Evidence { before: None, during: None, after: &o, steps: &[] }).unwrap();
            if j.verdict.is_wrong(Some(truth)) == Some(true) {
                if truth { false_neg += 1 } else { false_pos += 1 }
            }
        }
        let fp = f64::from(false_pos) / f64::from(n / 2);
        let fnr = f64::from(false_neg) / f64::from(n / 2);
        assert!((fp - 0.1).abs() < 0.015 && (fnr - 0.3).abs() < 0.015, "fp {fp} fn {fnr}");
        assert!(NoisyVerifier::new(Alternating(false), 1.5, 0.0, 0).is_err());
        // A skill that never ran is not a verdict to flip.
        assert_eq!(v.judge_not_run(&check, "no point").verdict, Verdict::Fail);
    }

    #[test]
    fn retry_policy_counts_attempts_and_cycles_the_schedule() {
        let p = RetryPolicy::default();
        assert!(p.should_retry(1, Verdict::Fail) && p.should_retry(9, Verdict::Uncertain));
        assert!(!p.should_retry(10, Verdict::Fail) && !p.should_retry(1, Verdict::Pass));
        assert_eq!(p.start_offset_m(1), (0.0, 0.0));
        assert_eq!(p.start_offset_m(11), p.start_offset_m(1));
        let back = RetryPolicy::new(3, BetweenAttempts::ReturnToStart).unwrap();
        assert_eq!(back.start_offset_m(2), (0.0, 0.0));
        assert!(RetryPolicy::new(0, BetweenAttempts::ReturnToStart).is_err());
    }
}
