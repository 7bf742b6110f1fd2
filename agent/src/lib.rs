//! The agent layer, what runs on a robot: the planners (offline and LLM), the executor that runs
//! their tool calls (validate, go to the place, look, point, run, verify, retry), the episode
//! loop with its budgets, recording (MCAP) and the rerun live view, and analytics over
//! recordings.
//!
//! It knows only what a real robot knows: its sensors and kinematics, its map and what
//! perception models answer. It does not depend on the simulator, so it cannot reach the
//! simulator's ground truth. Its own types are there:
//!
//! ```
//! use capstan_agent::executor::Executor;
//! use capstan_robots::Observation;
//! ```
//!
//! and the same with the simulator's truth handle does not compile (`capstan-agent` has no path
//! to `capstan-sim`, not even as a dev-dependency, so its doc tests cannot name it either):
//!
//! ```compile_fail
//! use capstan_agent::executor::Executor;
//! use capstan_robots::Observation;
//! use capstan_sim::truth::TruthHandle;
//! ```

pub mod analysis;
pub mod episode;
pub mod executor;
#[cfg(feature = "rerun")]
pub mod live_view;
pub mod llm_planner;
pub mod mission_world;
pub mod obstacles;
pub mod planner;
pub mod planner_corpus;
pub mod recording;
mod stats;

pub use stats::{percentile, wilson_interval};

/// Errors of the agent layer.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum AgentError {
    /// A skill failed.
    #[error(transparent)]
    Skill(#[from] capstan_skills::SkillError),
    /// A robot call failed.
    #[error(transparent)]
    Robot(#[from] capstan_robots::Error),
    /// Pointing failed.
    #[error(transparent)]
    Pointing(#[from] capstan_vlm::VlmError),
    /// A verifier failed or was misconfigured.
    #[error(transparent)]
    Verifier(#[from] capstan_verifier::VerifierError),
    /// A recording could not be written or read.
    #[error("recording: {0}")]
    Recording(String),
    /// A configuration is invalid (a map's, a planner's, an executor's), or a robot server sent
    /// something this client cannot read.
    #[error("invalid configuration: {0}")]
    InvalidConfig(String),
}

impl AgentError {
    /// Whether the link to a robot server is gone: no episode or trial after it can run.
    pub fn is_link_lost(&self) -> bool {
        matches!(self, AgentError::Robot(capstan_robots::Error::Link(_)))
    }
}

/// Result alias for this crate.
pub type Result<T, E = AgentError> = std::result::Result<T, E>;
