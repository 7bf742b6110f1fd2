//! The contract between the skill runner and a contact policy.

use capstan_robots::{CameraIntrinsics, CapAction, DepthImage, RgbImage};
use nalgebra::{Point3, Vector3};

use crate::Result;

/// What an unprivileged policy sees at one step: the camera images, the gripper state, the
/// anchor in CAP's policy frame and which way is up. Nothing else.
#[derive(Debug, Clone)]
pub struct PolicyFrame {
    /// Colour image.
    pub rgb: RgbImage,
    /// Metric depth registered to `rgb`.
    pub depth: DepthImage,
    /// Intrinsics of both.
    pub intrinsics: CameraIntrinsics,
    /// Measured aperture, 0 = closed, 1 = open.
    pub gripper_aperture: f64,
    /// The contact anchor in CAP's policy frame (x left, y forward, z down), metres.
    pub anchor_cap: Point3<f64>,
    /// World up (against gravity) in the camera frame, unit: what a real robot knows from its
    /// joint encoders and base IMU. It comes from the robot's believed camera pose; odometry
    /// drift turns that pose only about the vertical, so up is as right as the arm's kinematics.
    pub up_camera: Vector3<f64>,
    /// Capture time, s.
    pub timestamp_s: f64,
}

/// The input of one policy step: the window and the step index, nothing else. A policy that is
/// an oracle by name (a simulator's expert) reads the ground truth through its own handle, which
/// only the simulator side can give it.
#[derive(Debug)]
pub struct PolicyInput<'a> {
    frames: &'a [&'a PolicyFrame],
    step: usize,
}

impl<'a> PolicyInput<'a> {
    /// Builds an input; `frames` is the window, oldest first, newest last.
    ///
    /// # Panics
    /// If `frames` is empty: a policy always sees at least the current frame.
    pub fn new(frames: &'a [&'a PolicyFrame], step: usize) -> Self {
        assert!(!frames.is_empty(), "a policy window holds at least the current frame");
        Self { frames, step }
    }

    /// The observation window, oldest first (CAP uses 3; a short history repeats the first).
    pub fn window(&self) -> &'a [&'a PolicyFrame] {
        self.frames
    }

    /// The newest frame.
    pub fn current(&self) -> &'a PolicyFrame {
        self.frames.last().expect("the runner never builds an empty window")
    }

    /// The step index within the skill, from 0.
    pub fn step(&self) -> usize {
        self.step
    }
}

/// Gripper command that squeezes a handle without ending Open (its stop rule is below 0.1).
pub const OPEN_HOLD_COMMAND: f64 = 0.1;
/// Gripper command that loosely surrounds a handle while pushing (Close stops below 0.2).
pub const CLOSE_PUSH_COMMAND: f64 = 0.35;

/// A contact-anchored policy: a window of observations and anchors in, a CAP action out.
pub trait ContactPolicy: Send {
    /// A short name for logs and reports.
    fn name(&self) -> &str;

    /// Clears internal state before a new attempt.
    fn reset(&mut self);

    /// The next action.
    fn act(&mut self, input: &PolicyInput<'_>) -> Result<CapAction>;
}
