//! Contact-anchored skills.
//!
//! The [`runner`] owns what CAP's controller does around a policy: deproject the contact point,
//! track the anchor as the camera moves (`p_t = inv(A_t) * A_0 * p0`), freeze it once the gripper
//! closes, keep the 3-frame window, apply the stop rule and the post-grasp lift, and honour
//! cancellation. A [`ContactPolicy`] only maps a window to a 7-value CAP action.
//!
//! Policies shipped here see only the window: [`GeometricPickPolicy`] uses the anchor, the depth
//! image and the gripper state, like a real CAP with a depth camera, and
//! [`GeometricArticulatedPolicy`] does the same for Open and Close. (The simulator's privileged
//! experts are oracles and live with the simulator harness, which alone can give them ground
//! truth.)
//! - [`run_drop`]: the scripted Drop (carry over a pointed place, open, retract).

pub mod approach;
mod drop;
mod error;
mod geometric;
mod geometric_articulated;
pub mod grasp;
pub mod motion;
pub mod move_base;
mod perception;
mod policy;
pub mod runner;

pub use drop::{DropConfig, DropReport, container_opening, release_point, run_drop};
pub use error::{Result, SkillError};
pub use geometric::GeometricPickPolicy;
pub use geometric_articulated::GeometricArticulatedPolicy;
pub use perception::{
    Neck, PerceivedHandle, PerceivedObject, SupportPlane, Surroundings, perceive_front, perceive_handle,
    perceive_object,
};
pub use policy::{CLOSE_PUSH_COMMAND, ContactPolicy, OPEN_HOLD_COMMAND, PolicyFrame, PolicyInput};
pub use runner::{
    CancelToken, CapSkillConfig, CapSkillRun, CapTask, GripperRule, PostGrasp, SkillReport, SkillStatus, StepEvent,
    run_cap_skill,
};
