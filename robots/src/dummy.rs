//! A test double: a robot that moves its camera exactly as commanded and records every call.

use nalgebra::Isometry3;

use crate::camera::{CameraIntrinsics, DepthConvention};
use crate::command::EndEffectorCommand;
use crate::image::{DepthImage, Image};
use crate::observation::Observation;
use crate::traits::{EndEffector, Gripper, Home, MobileBase, Observe, StartPose, Stop};
use crate::{Error, Result};

/// A robot without a body: the camera jumps to each commanded pose, the gripper to each command,
/// and images are blank (depth a flat 1 m). For testing code that drives robots.
#[derive(Debug, Clone)]
pub struct DummyRobot {
    /// The camera pose now.
    pub world_from_camera: Isometry3<f64>,
    /// The home pose.
    pub world_from_camera_home: Isometry3<f64>,
    /// The gripper aperture now.
    pub gripper: f64,
    /// Every end-effector command received, in order.
    pub commands: Vec<EndEffectorCommand>,
    /// Whether the robot is stopped.
    pub stopped: bool,
    /// Where its base stands; base steps carry the camera with it.
    pub world_from_base: Isometry3<f64>,
    /// Farthest a start pose may be from the base, m: one farther is [`Error::Unreachable`].
    pub reach_m: f64,
    time_s: f64,
    intrinsics: CameraIntrinsics,
}

impl DummyRobot {
    /// A dummy at `world_from_camera`, which is also its home.
    pub fn new(world_from_camera: Isometry3<f64>) -> Self {
        Self {
            world_from_camera,
            world_from_camera_home: world_from_camera,
            gripper: 1.0,
            commands: Vec::new(),
            stopped: false,
            world_from_base: Isometry3::identity(),
            reach_m: 1.5,
            time_s: 0.0,
            intrinsics: CameraIntrinsics::iphone_resized(32, 32),
        }
    }
}

impl Observe for DummyRobot {
    fn observe(&mut self) -> Result<Observation> {
        let k = self.intrinsics;
        let depth = DepthImage { depth_m: Image::filled(k.width, k.height, 1.0), convention: DepthConvention::ZDepth };
        Ok(Observation::new(
            Image::filled(k.width, k.height, 0),
            depth,
            k,
            self.world_from_camera,
            self.gripper,
            self.time_s,
        ))
    }
}

impl EndEffector for DummyRobot {
    fn command_end_effector(&mut self, command: &EndEffectorCommand) -> Result<()> {
        command.validate()?;
        if self.stopped {
            return Err(Error::Stopped);
        }
        self.commands.push(*command);
        self.world_from_camera *= command.camera_from_target_camera;
        self.gripper = command.gripper;
        self.time_s += 8.0 / 30.0;
        Ok(())
    }
}

impl Gripper for DummyRobot {
    fn gripper_aperture(&mut self) -> Result<f64> {
        Ok(self.gripper)
    }

    fn command_gripper(&mut self, gripper: f64) -> Result<()> {
        self.command_end_effector(&EndEffectorCommand::hold(gripper))
    }
}

impl Home for DummyRobot {
    fn home(&mut self) -> Result<()> {
        self.stopped = false;
        self.world_from_camera = self.world_from_camera_home;
        self.gripper = 1.0;
        Ok(())
    }
}

impl Stop for DummyRobot {
    fn stop(&mut self) -> Result<()> {
        self.stopped = true;
        Ok(())
    }
}

impl StartPose for DummyRobot {
    fn set_start_pose(&mut self, world_from_camera: &Isometry3<f64>) -> Result<()> {
        let far_m = (world_from_camera.translation.vector - self.world_from_base.translation.vector).norm();
        if far_m > self.reach_m {
            return Err(Error::Unreachable { position_error_m: far_m - self.reach_m, rotation_error_rad: 0.0 });
        }
        self.world_from_camera_home = *world_from_camera;
        Ok(())
    }

    fn start_pose(&self) -> Isometry3<f64> {
        self.world_from_camera_home
    }
}

impl MobileBase for DummyRobot {
    fn world_from_base(&mut self) -> Result<Isometry3<f64>> {
        Ok(self.world_from_base)
    }

    fn step_base(&mut self, forward_m: f64, turn_rad: f64) -> Result<()> {
        if !(forward_m.is_finite() && turn_rad.is_finite()) {
            return Err(Error::InvalidCommand { reason: "non-finite base motion".into() });
        }
        if self.stopped {
            return Err(Error::Stopped);
        }
        let base_from_next = Isometry3::new(nalgebra::Vector3::x() * forward_m, nalgebra::Vector3::z() * turn_rad);
        let next = self.world_from_base * base_from_next;
        self.world_from_camera = next * self.world_from_base.inverse() * self.world_from_camera;
        self.world_from_base = next;
        self.time_s += 8.0 / 30.0;
        Ok(())
    }
}
