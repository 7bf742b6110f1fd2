use crate::camera::Pixel;

/// Errors of the robot abstraction and its geometry.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A pixel lies outside the image.
    #[error("pixel ({u:.1}, {v:.1}) is outside the {width}x{height} image")]
    PixelOutOfBounds {
        /// Column of the pixel.
        u: f64,
        /// Row of the pixel.
        v: f64,
        /// Image width in pixels.
        width: u32,
        /// Image height in pixels.
        height: u32,
    },
    /// No valid depth was found around a pixel.
    #[error("no valid depth within {radius_px} px of pixel ({}, {})", .pixel.u, .pixel.v)]
    NoValidDepth {
        /// The pixel that was asked for.
        pixel: Pixel,
        /// The neighbourhood radius that was searched.
        radius_px: u32,
    },
    /// A point is behind the camera or on its centre plane and cannot be projected.
    #[error("point at z = {z_m:.4} m is not in front of the camera")]
    BehindCamera {
        /// Its z coordinate in the camera frame.
        z_m: f64,
    },
    /// Image buffers and declared sizes disagree.
    #[error("image buffer has {actual} values, {expected} expected for {width}x{height}")]
    ImageSize {
        /// Values the buffer should hold.
        expected: usize,
        /// Values it holds.
        actual: usize,
        /// Declared width.
        width: u32,
        /// Declared height.
        height: u32,
    },
    /// A command was rejected as invalid (non-finite values, out-of-range gripper).
    #[error("invalid command: {reason}")]
    InvalidCommand {
        /// Why it was rejected.
        reason: String,
    },
    /// The robot backend failed.
    #[error("robot backend error: {0}")]
    Backend(String),
    /// A URDF could not be read or does not hold the asked chain.
    #[error("URDF: {0}")]
    Urdf(String),
    /// A kinematics call was given inconsistent input.
    #[error("kinematics: {0}")]
    Kinematics(String),
    /// IK did not reach the target: out of reach, or beyond the joint limits.
    #[error("target unreachable: {position_error_m:.4} m and {rotation_error_rad:.4} rad left after IK")]
    Unreachable {
        /// Remaining position error, m.
        position_error_m: f64,
        /// Remaining orientation error, rad.
        rotation_error_rad: f64,
    },
    /// IK found joints only at a singularity, where the arm cannot move freely.
    #[error("the solution is at a singularity (smallest Jacobian singular value {min_singular_value:.2e})")]
    Singular {
        /// The Jacobian's smallest singular value there.
        min_singular_value: f64,
    },
    /// A map file could not be read, or it does not hold what a map must.
    #[error("map: {0}")]
    Map(String),
    /// A bridge message could not be read (bad frame, unknown version, missing field).
    #[error("bridge protocol: {0}")]
    Protocol(String),
    /// The robot server did not answer, or the link to it is gone.
    #[error("robot link: {0}")]
    Link(String),
    /// The robot was stopped and refuses motion until it is homed.
    #[error("robot is stopped; home it before commanding motion")]
    Stopped,
}

/// Result alias for this crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;
