use nalgebra::{Isometry3, Point3};

use crate::camera::{CameraIntrinsics, Pixel};
use crate::image::{DepthImage, RgbImage};

/// One observation of a robot with a wrist camera: what its sensors and its own kinematics give,
/// and nothing else.
///
/// A simulator's ground truth is not here and cannot be attached: it lives in `capstan-sim`
/// behind a truth handle that only the scorer, the recorder and the oracles get, and no crate
/// the robot runs (this one, `capstan-skills`, `capstan-vlm`, `capstan-verifier`,
/// `capstan-agent`) depends on `capstan-sim`. What the sensors give is read as fields:
///
/// ```
/// # fn f(obs: &capstan_robots::Observation) {
/// let seen = (&obs.rgb, &obs.depth, obs.world_from_camera, obs.gripper_aperture);
/// # }
/// ```
///
/// and nothing else is there to read:
///
/// ```compile_fail
/// # fn f(obs: &capstan_robots::Observation) {
/// let seen = (&obs.rgb, &obs.depth, obs.world_from_camera, obs.gripper_aperture);
/// let truth = obs.privileged();
/// # }
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    /// Colour image from the wrist camera.
    pub rgb: RgbImage,
    /// Metric depth registered to `rgb`.
    pub depth: DepthImage,
    /// Intrinsics of `rgb` and `depth`.
    pub intrinsics: CameraIntrinsics,
    /// Camera pose in the world (z up), from the robot's kinematics or odometry.
    pub world_from_camera: Isometry3<f64>,
    /// Measured gripper aperture, 0 = closed, 1 = open.
    pub gripper_aperture: f64,
    /// Time of capture in seconds since the robot (or simulation) started.
    pub timestamp_s: f64,
}

impl Observation {
    /// An observation from its parts.
    pub fn new(
        rgb: RgbImage,
        depth: DepthImage,
        intrinsics: CameraIntrinsics,
        world_from_camera: Isometry3<f64>,
        gripper_aperture: f64,
        timestamp_s: f64,
    ) -> Self {
        Self { rgb, depth, intrinsics, world_from_camera, gripper_aperture, timestamp_s }
    }

    /// What depth sees, as points: every `stride_px`-th pixel of every `stride_px`-th row
    /// (at least 1) that has a valid depth, row by row.
    pub fn depth_points(&self, stride_px: u32) -> impl Iterator<Item = DepthPoint> + '_ {
        let k = &self.intrinsics;
        let stride = stride_px.max(1) as usize;
        (0..k.height).step_by(stride).flat_map(move |v| {
            (0..k.width).step_by(stride).filter_map(move |u| {
                let depth_m = self.depth.valid_at(u, v)?;
                let pixel = Pixel::new(f64::from(u) + 0.5, f64::from(v) + 0.5);
                let camera_m = k.deproject(pixel, depth_m, self.depth.convention);
                Some(DepthPoint { pixel: (u, v), depth_m, camera_m, world_m: self.world_from_camera * camera_m })
            })
        })
    }
}

/// One pixel's depth as a point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthPoint {
    /// The pixel it was seen at: column and row.
    pub pixel: (u32, u32),
    /// The depth value, m, as the image's convention measures it.
    pub depth_m: f64,
    /// The point in the camera frame, m.
    pub camera_m: Point3<f64>,
    /// The point in the world, m (through the observation's camera pose).
    pub world_m: Point3<f64>,
}
