//! The contract between the skill runner and a contact policy.

use capstan_robots::{CameraIntrinsics, CapAction, DepthImage, PrivilegedSimData, RgbImage};
use nalgebra::{Isometry3, Point3};

use crate::Result;

/// What an unprivileged policy sees at one step: the camera images, the gripper state and the
/// anchor in CAP's policy frame. Nothing else.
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
    /// Capture time, s.
    pub timestamp_s: f64,
}

/// Simulator ground truth, only for policies that declare themselves privileged.
#[derive(Debug, Clone)]
pub struct PrivilegedView {
    /// Object poses and labels.
    pub sim: PrivilegedSimData,
    /// The camera pose in the world.
    pub world_from_camera: Isometry3<f64>,
}

/// The input of one policy step.
#[derive(Debug)]
pub struct PolicyInput<'a> {
    frames: &'a [&'a PolicyFrame],
    privileged: Option<&'a PrivilegedView>,
    step: usize,
}

impl<'a> PolicyInput<'a> {
    /// Builds an input; `frames` is the window, oldest first, newest last.
    ///
    /// # Panics
    /// If `frames` is empty: a policy always sees at least the current frame.
    pub fn new(frames: &'a [&'a PolicyFrame], privileged: Option<&'a PrivilegedView>, step: usize) -> Self {
        assert!(!frames.is_empty(), "a policy window holds at least the current frame");
        Self { frames, privileged, step }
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

    /// Simulator ground truth. Present only for policies whose
    /// [`ContactPolicy::is_privileged`] is true, and only on a simulator.
    pub fn privileged(&self) -> Option<&'a PrivilegedView> {
        self.privileged
    }
}

/// A contact-anchored policy: a window of observations and anchors in, a CAP action out.
pub trait ContactPolicy: Send {
    /// A short name for logs and reports.
    fn name(&self) -> &str;

    /// Clears internal state before a new attempt.
    fn reset(&mut self);

    /// Whether the policy reads simulator ground truth (default: no). Unprivileged policies are
    /// never given it.
    fn is_privileged(&self) -> bool {
        false
    }

    /// The next action.
    fn act(&mut self, input: &PolicyInput<'_>) -> Result<CapAction>;
}
