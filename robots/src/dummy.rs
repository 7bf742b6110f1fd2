//! A test double: a robot that moves its camera exactly as commanded and records every call.

use nalgebra::Isometry3;

use crate::camera::{CameraIntrinsics, DepthConvention};
use crate::command::EndEffectorCommand;
use crate::image::{DepthImage, Image};
use crate::observation::Observation;
use crate::traits::{EndEffector, Gripper, Home, Observe, Stop};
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
