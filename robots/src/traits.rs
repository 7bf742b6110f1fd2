//! Capability traits. Each covers one capability, is object-safe and `Send`, so that backends
//! (simulator, network client, real drivers) and wrappers (safety limits) compose through `Box`.

use nalgebra::Isometry3;

use crate::Result;
use crate::command::EndEffectorCommand;
use crate::observation::Observation;

/// Produces observations from the wrist camera and proprioception.
pub trait Observe: Send {
    /// Captures the current observation.
    fn observe(&mut self) -> Result<Observation>;
}

/// Moves the end effector by CAP-style relative commands.
pub trait EndEffector: Send {
    /// Executes one command: the relative camera motion over one CAP step (about 0.27 s) and the
    /// absolute gripper command. Returns when the step is over.
    fn command_end_effector(&mut self, command: &EndEffectorCommand) -> Result<()>;
}

/// The gripper on its own.
pub trait Gripper: Send {
    /// Measured aperture, 0 = closed, 1 = open.
    fn gripper_aperture(&mut self) -> Result<f64>;
    /// Sets the gripper target without moving the arm, and waits one CAP step.
    fn command_gripper(&mut self, gripper: f64) -> Result<()>;
}

/// Returns to the start pose of the current task.
pub trait Home: Send {
    /// Moves to the home (start) pose and opens the gripper; clears a stop.
    fn home(&mut self) -> Result<()>;
}

/// Stops motion.
pub trait Stop: Send {
    /// Holds the current pose and refuses motion until [`Home::home`] is called.
    fn stop(&mut self) -> Result<()>;
}

/// A robot with the capabilities a contact-anchored skill needs.
pub trait Robot: Observe + EndEffector + Gripper + Home + Stop {}

impl<T: Observe + EndEffector + Gripper + Home + Stop> Robot for T {}

/// Where [`Home::home`] goes: the start pose of the next skill.
pub trait StartPose: Send {
    /// Sets the camera pose (world frame) that homing returns to. Fails with
    /// [`crate::Error::Unreachable`] when the arm cannot reach it from where the base stands.
    fn set_start_pose(&mut self, world_from_camera: &Isometry3<f64>) -> Result<()>;
    /// The camera pose homing returns to now.
    fn start_pose(&self) -> Isometry3<f64>;
}

/// A base that drives in the plane.
pub trait MobileBase: Send {
    /// Where the base stands: its frame in the world (x forward, z up).
    fn world_from_base(&mut self) -> Result<Isometry3<f64>>;
    /// One control step of base motion (about 0.27 s): drive `forward_m` along the heading while
    /// turning by `turn_rad`. The arm keeps its joints and moves with the base.
    fn step_base(&mut self, forward_m: f64, turn_rad: f64) -> Result<()>;
}

/// A mobile manipulator: what a long-horizon mission needs.
pub trait MobileManipulator: Robot + StartPose + MobileBase {}

impl<T: Robot + StartPose + MobileBase> MobileManipulator for T {}

impl<T: Observe + ?Sized> Observe for Box<T> {
    fn observe(&mut self) -> Result<Observation> {
        (**self).observe()
    }
}

impl<T: EndEffector + ?Sized> EndEffector for Box<T> {
    fn command_end_effector(&mut self, command: &EndEffectorCommand) -> Result<()> {
        (**self).command_end_effector(command)
    }
}

impl<T: Gripper + ?Sized> Gripper for Box<T> {
    fn gripper_aperture(&mut self) -> Result<f64> {
        (**self).gripper_aperture()
    }
    fn command_gripper(&mut self, gripper: f64) -> Result<()> {
        (**self).command_gripper(gripper)
    }
}

impl<T: Home + ?Sized> Home for Box<T> {
    fn home(&mut self) -> Result<()> {
        (**self).home()
    }
}

impl<T: StartPose + ?Sized> StartPose for Box<T> {
    fn set_start_pose(&mut self, world_from_camera: &Isometry3<f64>) -> Result<()> {
        (**self).set_start_pose(world_from_camera)
    }
    fn start_pose(&self) -> Isometry3<f64> {
        (**self).start_pose()
    }
}

impl<T: MobileBase + ?Sized> MobileBase for Box<T> {
    fn world_from_base(&mut self) -> Result<Isometry3<f64>> {
        (**self).world_from_base()
    }
    fn step_base(&mut self, forward_m: f64, turn_rad: f64) -> Result<()> {
        (**self).step_base(forward_m, turn_rad)
    }
}

impl<T: Stop + ?Sized> Stop for Box<T> {
    fn stop(&mut self) -> Result<()> {
        (**self).stop()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn robot_is_object_safe_and_send() {
        fn assert_send<T: Send + ?Sized>() {}
        assert_send::<Box<dyn Robot>>();
        let _: Option<Box<dyn Observe>> = None;
        let _: Option<Box<dyn EndEffector>> = None;
    }
}
