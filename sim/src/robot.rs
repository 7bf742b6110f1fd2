//! [`SimRobot`]: the simulator behind the robot traits.

use capstan_robots::{EndEffector, EndEffectorCommand, Error as RobotError, Gripper, Home, Observation, Observe, Stop};
use nalgebra::{Isometry3, UnitQuaternion};

use crate::world::SimWorld;

/// The floating CAP gripper in a simulated scene, as a robot.
#[derive(Debug)]
pub struct SimRobot {
    world: SimWorld,
    world_from_camera_home: Isometry3<f64>,
    world_from_camera_start: Isometry3<f64>,
    target_id: Option<u16>,
    stopped: bool,
    actions: u64,
}

impl SimRobot {
    /// A robot over a world; `home` is the start pose, `target_id` the task's target (the target
    /// of the frame truth).
    pub fn new(world: SimWorld, target_id: Option<u16>) -> Self {
        let world_from_camera_home = world.world_from_camera();
        Self {
            world,
            world_from_camera_home,
            world_from_camera_start: world_from_camera_home,
            target_id,
            stopped: false,
            actions: 0,
        }
    }

    /// Moves the home pose away from the start pose: `sideways_m` along the start camera's
    /// horizontal right, `up_m` up in the world (retries start from a perturbed pose, like RUM).
    pub fn set_home_offset(&mut self, sideways_m: f64, up_m: f64) {
        let start = self.world_from_camera_start;
        let right = start.rotation * nalgebra::Vector3::x();
        let right =
            nalgebra::Vector3::new(right.x, right.y, 0.0).try_normalize(1e-9).unwrap_or_else(nalgebra::Vector3::x);
        let shift = right * sideways_m + nalgebra::Vector3::z() * up_m;
        self.world_from_camera_home = Isometry3::from_parts((start.translation.vector + shift).into(), start.rotation);
    }

    /// The simulated world, for the scorer.
    pub fn world(&self) -> &SimWorld {
        &self.world
    }

    /// Number of action steps executed (homing included).
    pub fn actions(&self) -> u64 {
        self.actions
    }

    /// A handle to the world's ground truth, for the scorer, the recorder and the oracles (the
    /// task's target is the frame truth's target).
    pub fn truth_handle(&mut self) -> crate::truth::TruthHandle {
        self.world.truth_handle()
    }
}

impl Observe for SimRobot {
    fn observe(&mut self) -> capstan_robots::Result<Observation> {
        Ok(self.world.observation(self.target_id))
    }
}

impl EndEffector for SimRobot {
    fn command_end_effector(&mut self, command: &EndEffectorCommand) -> capstan_robots::Result<()> {
        command.validate()?;
        if self.stopped {
            return Err(RobotError::Stopped);
        }
        self.world.step_action(command);
        self.actions += 1;
        Ok(())
    }
}

impl Gripper for SimRobot {
    fn gripper_aperture(&mut self) -> capstan_robots::Result<f64> {
        Ok(self.world.gripper_aperture())
    }

    fn command_gripper(&mut self, gripper: f64) -> capstan_robots::Result<()> {
        self.command_end_effector(&EndEffectorCommand::hold(gripper))
    }
}

/// Largest motion per step while homing: 5 cm and 0.3 rad.
const HOME_STEP_M: f64 = 0.05;
const HOME_STEP_RAD: f64 = 0.3;

impl Home for SimRobot {
    fn home(&mut self) -> capstan_robots::Result<()> {
        self.stopped = false;
        for _ in 0..30 {
            let delta = self.world.world_from_camera().inverse() * self.world_from_camera_home;
            let dist = delta.translation.vector.norm();
            let angle = delta.rotation.angle();
            if dist < 0.003 && angle < 0.01 {
                break;
            }
            let s = (HOME_STEP_M / dist.max(1e-9)).min(HOME_STEP_RAD / angle.max(1e-9)).min(1.0);
            let step = Isometry3::from_parts(
                (delta.translation.vector * s).into(),
                UnitQuaternion::identity().slerp(&delta.rotation, s),
            );
            self.world.step_action(&EndEffectorCommand { camera_from_target_camera: step, gripper: 1.0 });
            self.actions += 1;
        }
        Ok(())
    }
}

impl Stop for SimRobot {
    fn stop(&mut self) -> capstan_robots::Result<()> {
        self.stopped = true;
        Ok(())
    }
}
