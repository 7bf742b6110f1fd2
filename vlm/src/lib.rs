//! Perception models: turning "where should the robot make contact with X" into a pixel, and
//! "what do you see" into names.
//!
//! It ships the pointing formats of the VLM families (`pointing`): how to ask each for a contact
//! point, how to read its native answer, and how to check the answer against the observation;
//! the description query (`describe`); a pointer that asks a VLM over any provider
//! ([`ModelPointer`]); and the model-provider contract (`provider`, `endpoint`): chat messages,
//! tools, capabilities, classified errors, retries with backoff, budgets. (The simulator's oracle
//! pointers read ground truth, so they live with the simulator harness.)

pub mod describe;
pub mod endpoint;
pub mod gemini;
mod http;
mod model_pointer;
pub mod openai;
pub mod pointing;
pub mod provider;
pub mod replay;

pub use endpoint::{Endpoint, Protocol};
pub use model_pointer::ModelPointer;
pub use pointing::{PointFormat, choose_point};

use capstan_robots::{Observation, Pixel};

/// Errors of pointing.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum VlmError {
    /// An oracle (the simulator's pointer) cannot answer: its ground truth is not to be had.
    #[error("the oracle cannot answer: {0}")]
    Oracle(String),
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
    /// A model's pointing answer could not be read.
    #[error("{family} pointing answer unreadable ({why}): {answer:?}")]
    UnreadableAnswer {
        /// The VLM family whose format was expected.
        family: &'static str,
        /// What is wrong with it.
        why: String,
        /// The start of the answer.
        answer: String,
    },
    /// The model pointed at nothing.
    #[error("the model gave no point")]
    NoPoints,
    /// The model gave more points than asked for.
    #[error("the model gave {count} points, at most {max} were asked for")]
    TooManyPoints {
        /// Points given.
        count: usize,
        /// Points asked for.
        max: usize,
    },
    /// The point is outside the image.
    #[error("the point ({u:.1}, {v:.1}) is outside the {width}x{height} image")]
    OutsideImage {
        /// Column, px.
        u: f64,
        /// Row, px.
        v: f64,
        /// Image width, px.
        width: u32,
        /// Image height, px.
        height: u32,
    },
    /// A model provider's call failed; `kind` says how, and whether retrying may help.
    #[error("{provider}: {message}")]
    Provider {
        /// The provider and model.
        provider: String,
        /// The class of failure.
        kind: provider::ProviderErrorKind,
        /// What happened, without secrets.
        message: String,
    },
    /// No valid depth at or near the point (a hole, a reflection, the sky).
    #[error("no valid depth at or near the point ({u:.1}, {v:.1})")]
    NoDepth {
        /// Column, px.
        u: f64,
        /// Row, px.
        v: f64,
    },
}

/// The first `max_chars` characters of a model's or server's text, for error messages.
pub fn excerpt(text: &str, max_chars: usize) -> String {
    let mut s: String = text.chars().take(max_chars).collect();
    if text.chars().count() > max_chars {
        s.push('…');
    }
    s
}

/// Result alias for this crate.
pub type Result<T, E = VlmError> = std::result::Result<T, E>;

/// A perception model: it points at a described object in an observation, and says what it
/// sees.
pub trait Pointer: Send {
    /// A short name.
    fn name(&self) -> &str;
    /// A contact pixel for `target` in `observation`'s image.
    fn point(&mut self, observation: &Observation, target: &str) -> Result<Pixel>;
    /// The names of what is in view in `observation`'s image (objects, furniture, doors and
    /// drawers), each once.
    fn describe(&mut self, observation: &Observation) -> Result<Vec<String>>;
    /// The model calls made since the last take, as recording records (none for pointers that
    /// call no model).
    fn take_exchanges(&mut self) -> Vec<serde_json::Value> {
        Vec::new()
    }
}
