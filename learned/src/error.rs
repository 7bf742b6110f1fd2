//! Why a learned policy could not be loaded or run.

/// Errors of the learned-policy crate.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum LearnedError {
    /// The file could not be read or parsed.
    #[error("cannot read checkpoint {path}: {reason}")]
    Read {
        /// The file.
        path: String,
        /// What went wrong.
        reason: String,
    },
    /// A tensor the model needs is not in the checkpoint.
    #[error("checkpoint is missing `{key}`{}{}", shape_hint(.expected), unexpected_hint(.unexpected))]
    MissingKey {
        /// Full name, `model.` or `loss_fn.` first.
        key: String,
        /// The shape it should have.
        expected: Vec<usize>,
        /// A name the checkpoint has that the model does not (a rename shows as both).
        unexpected: Option<String>,
    },
    /// The checkpoint holds a tensor this model has no place for.
    #[error("checkpoint has an unexpected key `{key}` (shape {shape:?})")]
    UnexpectedKey {
        /// Full name.
        key: String,
        /// Its shape.
        shape: Vec<usize>,
    },
    /// A tensor has the wrong shape for the sizes read from the rest of the checkpoint.
    #[error("`{key}` has shape {actual:?}, expected {expected:?}")]
    ShapeMismatch {
        /// Full name.
        key: String,
        /// The shape the model needs.
        expected: Vec<usize>,
        /// The shape in the file.
        actual: Vec<usize>,
    },
    /// A valid checkpoint of a variant capstan does not run.
    #[error("unsupported checkpoint: {0}")]
    Unsupported(String),
    /// The configuration is inconsistent (e.g. a head count that does not divide the width).
    #[error("bad model configuration: {0}")]
    Config(String),
    /// An input frame or anchor is unusable.
    #[error("bad policy input: {0}")]
    Input(String),
    /// The model produced a NaN or infinite value.
    #[error("the model produced a non-finite {what}")]
    NonFinite {
        /// Which output.
        what: &'static str,
    },
    /// A tensor operation failed.
    #[error("tensor error: {0}")]
    Tensor(#[from] candle_core::Error),
    /// Writing a file failed.
    #[error("i/o error on {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The error.
        source: std::io::Error,
    },
}

fn shape_hint(shape: &[usize]) -> String {
    if shape.is_empty() { String::new() } else { format!(" (expected shape {shape:?})") }
}

fn unexpected_hint(name: &Option<String>) -> String {
    name.as_ref().map(|n| format!("; it has `{n}`, which the model does not use")).unwrap_or_default()
}

/// Result alias for this crate.
pub type Result<T, E = LearnedError> = std::result::Result<T, E>;
