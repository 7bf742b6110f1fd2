//! Where a mission runs, as the executor sees it: a mobile manipulator, what it knows of itself
//! without a camera frame, and an IK check. (What the base keeps clear of comes from the map and
//! the depth camera: [`crate::obstacles`].) The simulated
//! Stretch in process and the one behind a robot server implement it in the simulator harness;
//! a real robot's driver would too. Nothing here reaches the simulator's ground truth.

use capstan_robots::MobileManipulator;
use nalgebra::Isometry3;

/// What the robot knows of itself without a camera frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Proprioception {
    /// Where the camera is (the robot's kinematics and odometry), world frame.
    pub world_from_camera: Isometry3<f64>,
    /// The gripper's last command, 0 = closed, 1 = open.
    pub commanded_gripper: f64,
    /// Motion commands so far (arm, gripper and base steps).
    pub actions: u64,
    /// The robot's clock, s (simulated time in the simulator).
    pub time_s: f64,
}

/// One mission's world: a mobile manipulator and what it knows of itself and the room.
pub trait MissionWorld: Send {
    /// The robot.
    fn robot(&mut self) -> &mut dyn MobileManipulator;
    /// What the robot knows of itself now. Over a link that fails this is the last known state:
    /// the failure shows at the next motion, which fails its call.
    fn proprioception(&mut self) -> Proprioception;
    /// Whether the arm reaches a camera pose (world frame) from where the base stands now.
    fn reaches(&mut self, world_from_camera: &Isometry3<f64>) -> bool;
    /// The robot waits while the client thinks (a model call): a remote robot's watchdog then
    /// stands down. Nothing to do in process.
    fn rest(&mut self) {}
}
