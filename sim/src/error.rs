/// Errors of the simulator.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A scene or simulator configuration is invalid.
    #[error("invalid simulator configuration: {0}")]
    InvalidConfig(String),
    /// Ground truth was asked for and cannot be had (no frame yet, or a later one replaced it;
    /// over a link, the server's answer).
    #[error("ground truth: {0}")]
    Truth(String),
    /// Ground truth is asked of a robot server that is gone: nothing after this can be scored.
    #[error("ground truth: {0}")]
    TruthLinkLost(String),
}

/// Result alias for this crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;
