//! The robot abstraction shared by every capstan backend, and the geometry it needs.
//!
//! - [`Observation`] and [`EndEffectorCommand`]: what a robot reports and what it is told, in the
//!   camera frame as CAP uses it.
//! - Capability traits ([`Observe`], [`EndEffector`], [`Gripper`], [`Home`], [`Stop`]) and their
//!   composition [`Robot`]; all object-safe and `Send`.
//! - [`CameraIntrinsics`]: pinhole projection and deprojection with an explicit [`DepthConvention`].
//! - [`ContactAnchor`]: the contact point, deprojected once and tracked as the camera moves.
//! - [`policy_frame`]: CAP's policy frame (x left, y forward, z down) and its conversions.
//! - [`safety`]: a workspace box, Cartesian speed limits and a latching e-stop, as a wrapper.
//! - [`DummyRobot`]: a test double that records commands.
//! - [`kinematics`]: serial chains from URDF with FK, Jacobian and damped least-squares IK.
//! - [`embodiment`]: the shipped robot descriptions with their camera mounts and home poses.
//!
//! Frames follow `a_from_b` naming (`p_a = a_from_b * p_b`); the world is z-up and the camera frame
//! is OpenCV optical (x right, y down, z forward). Gripper aperture: 0 = closed, 1 = open.

mod anchor;
pub mod bridge;
mod camera;
mod command;
mod dummy;
pub mod embodiment;
mod error;
mod image;
pub mod kinematics;
pub mod map;
mod observation;
pub mod policy_frame;
pub mod safety;
mod traits;

pub use anchor::{ContactAnchor, DepthSample, deproject_pixel_robust};
pub use camera::{CameraIntrinsics, DepthConvention, Pixel, look_at};
pub use command::{CapAction, EndEffectorCommand};
pub use dummy::DummyRobot;
pub use error::{Error, Result};
pub use image::{DepthImage, Image, RgbImage, SegmentationImage, png_bytes, rgb_png};
pub use observation::{DepthPoint, Observation};
pub use traits::{EndEffector, Gripper, Home, MobileBase, MobileManipulator, Observe, Robot, StartPose, Stop};

/// Re-exported linear algebra types, so that downstream crates agree on one nalgebra.
pub mod math {
    pub use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
}
