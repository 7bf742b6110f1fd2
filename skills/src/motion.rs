//! Scripted arm motion: move the camera to a pose in bounded straight steps, holding the gripper.
//!
//! Used between skills (to a place's viewing pose, to a carrying pose) where no contact is meant
//! to happen. Works on any robot through end-effector commands, so an arm's IK applies.

use capstan_robots::{EndEffectorCommand, Robot};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};

use crate::Result;
use crate::runner::CancelToken;

/// How fast scripted arm motion goes: the largest camera motion per step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmSpeed {
    /// Largest translation per step, m.
    pub step_m: f64,
    /// Largest rotation per step, rad.
    pub step_rad: f64,
}

impl ArmSpeed {
    /// With nothing in the gripper: 5 cm and 0.25 rad per step.
    pub const FREE: Self = Self { step_m: 0.05, step_rad: 0.25 };
    /// Carrying an object held by friction alone: 2 cm and 0.08 rad per step, so that it stays
    /// in the fingers.
    pub const CARRYING: Self = Self { step_m: 0.02, step_rad: 0.08 };
}

/// [`move_camera_at`] at [`ArmSpeed::FREE`].
pub fn move_camera_to(
    robot: &mut dyn Robot,
    world_from_camera_goal: &Isometry3<f64>,
    gripper: f64,
    max_steps: usize,
    cancel: &CancelToken,
) -> Result<bool> {
    move_camera_at(robot, world_from_camera_goal, gripper, max_steps, ArmSpeed::FREE, cancel)
}

/// Moves the camera towards `world_from_camera_goal` at `speed`, holding the gripper at
/// `gripper`, for at most `max_steps` steps. Returns whether it got within 1 cm and 0.03 rad.
pub fn move_camera_at(
    robot: &mut dyn Robot,
    world_from_camera_goal: &Isometry3<f64>,
    gripper: f64,
    max_steps: usize,
    speed: ArmSpeed,
    cancel: &CancelToken,
) -> Result<bool> {
    for _ in 0..max_steps {
        if cancel.is_cancelled() {
            robot.stop()?;
            return Ok(false);
        }
        let wfc = robot.observe()?.world_from_camera;
        let delta = wfc.inverse() * world_from_camera_goal;
        let (dist, angle) = (delta.translation.vector.norm(), delta.rotation.angle());
        if dist < 0.01 && angle < 0.03 {
            return Ok(true);
        }
        let s = (speed.step_m / dist.max(1e-9)).min(speed.step_rad / angle.max(1e-9)).min(1.0);
        let step = Isometry3::from_parts(
            Translation3::from(delta.translation.vector * s),
            UnitQuaternion::identity().slerp(&delta.rotation, s),
        );
        robot.command_end_effector(&EndEffectorCommand { camera_from_target_camera: step, gripper })?;
    }
    let wfc = robot.observe()?.world_from_camera;
    let delta = wfc.inverse() * world_from_camera_goal;
    Ok(delta.translation.vector.norm() < 0.01 && delta.rotation.angle() < 0.03)
}
