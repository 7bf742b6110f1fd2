//! The network bridge: a robot served over zenoh, and the client that drives it as if it were
//! in process. This is the seam where a real robot driver plugs in: implement the wire protocol
//! of [`protocol`] (described in `docs/BRIDGE.md`) in any language, answer on
//! `<prefix>/rpc`, publish on `<prefix>/observation` and `<prefix>/state`.
//!
//! - [`protocol`]: frames, requests, replies, observations (no zenoh needed).
//! - `server` (feature `zenoh`): [`serve`] answers requests for a [`BridgeBackend`], with a
//!   watchdog that holds the robot when its client goes away or stops commanding mid-motion,
//!   and a latching e-stop.
//! - `client` (feature `zenoh`): [`RemoteRobot`], a [`crate::Robot`] on the other side, and a
//!   [`crate::MobileManipulator`] where the server serves one (start pose and base, for missions).

pub mod protocol;

#[cfg(feature = "zenoh")]
mod client;
#[cfg(feature = "zenoh")]
mod server;
#[cfg(feature = "zenoh")]
mod session;

#[cfg(feature = "zenoh")]
pub use client::{ClientConfig, ObservationStream, Published, RemoteRobot};
#[cfg(feature = "zenoh")]
pub use server::{BridgeBackend, ServerConfig, ServerStats, serve};

/// The key prefix a robot is served under unless told otherwise.
pub const DEFAULT_PREFIX: &str = "capstan/v1/robot";
