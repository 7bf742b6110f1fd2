//! Pointing: turning "where should the robot make contact with X" into a pixel.
//!
//! This crate will hold the pointers of each VLM family. For now it ships the simulator's oracle
//! pointer, the paper's "oracle contact prompt": the centre of the target's visible segmentation,
//! and a noisy variant that errs like a VLM (pixel noise, the wrong object more often among more
//! distractors).

mod noisy;
mod oracle;

pub use noisy::{NoisyOraclePointer, PointingNoise};
pub use oracle::OraclePointer;

use capstan_robots::{Observation, Pixel};

/// Errors of pointing.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum VlmError {
    /// The observation has no privileged data, so the oracle cannot answer.
    #[error("the oracle pointer needs simulator ground truth, which this observation lacks")]
    NoGroundTruth,
    /// No object with that name is in the scene.
    #[error("no object named {name:?} in the scene; known: {known}")]
    UnknownObject {
        /// The name asked for.
        name: String,
        /// The names that exist, comma-separated.
        known: String,
    },
    /// The object is not visible in the image.
    #[error("{name:?} is not visible in the camera image")]
    NotVisible {
        /// The object's name.
        name: String,
    },
}

/// Result alias for this crate.
pub type Result<T, E = VlmError> = std::result::Result<T, E>;

/// Something that points at a described object in an observation.
pub trait Pointer: Send {
    /// A short name.
    fn name(&self) -> &str;
    /// A contact pixel for `target` in `observation`'s image.
    fn point(&mut self, observation: &Observation, target: &str) -> Result<Pixel>;
}
