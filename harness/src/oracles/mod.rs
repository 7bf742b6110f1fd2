//! The components that are oracles by name: each reads the simulator's ground truth through a
//! [`TruthHandle`](capstan_sim::truth::TruthHandle) given to it here, and answers only what its
//! real counterpart would be asked.
//!
//! - [`OraclePointer`] and [`NoisyOraclePointer`]: a simulated VLM (`--vlm oracle|noisy`).
//! - [`GroundTruthVerifier`]: the simulator's verdict (`--verifier ground-truth`, and under
//!   `--verifier noisy`).
//! - [`PickExpert`] and [`ArticulatedExpert`]: privileged policies that plan from true poses
//!   (`--policy expert`), for demonstrations and for checking the physics.

mod articulated_expert;
mod noisy_pointer;
mod pick_expert;
pub(crate) mod pointer;
mod verifier;

pub use articulated_expert::ArticulatedExpert;
pub use noisy_pointer::{NoisyOraclePointer, PointingNoise};
pub use pick_expert::PickExpert;
pub use pointer::OraclePointer;
pub use verifier::{GroundTruthVerifier, check_holds, object_at, object_held};
