//! The agent layer: the EgoGym-style evaluation harness that runs seeded skill episodes in
//! parallel (with verifier-driven retries) and summarises them; the planners, the executor that
//! runs their tool calls, and missions.

pub mod analysis;
pub mod episode;
pub mod episode_world;
pub mod eval;
pub mod executor;
pub mod labelling;
#[cfg(feature = "rerun")]
pub mod live_view;
pub mod llm_planner;
pub mod mission;
pub mod mission_world;
pub mod planner;
pub mod recording;
mod stats;

pub use stats::{percentile, wilson_interval};

/// Errors of the agent layer.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum AgentError {
    /// The simulator rejected a configuration.
    #[error(transparent)]
    Sim(#[from] capstan_sim::Error),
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
    /// A configuration is invalid (an evaluation's, a mission's, a planner's), or a robot
    /// server sent something this client cannot read.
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
