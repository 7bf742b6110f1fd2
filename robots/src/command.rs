use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::policy_frame;
use crate::{Error, Result};

/// An end-effector command as CAP issues it: a relative camera motion and an absolute gripper value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EndEffectorCommand {
    /// The wanted camera pose expressed in the current camera frame (`camera_t_from_camera_t+1`),
    /// optical convention. The robot executes it over one CAP step (about 0.27 s).
    pub camera_from_target_camera: Isometry3<f64>,
    /// Absolute gripper command, 0 = closed, 1 = open.
    pub gripper: f64,
}

impl EndEffectorCommand {
    /// A command that holds the pose and sets the gripper.
    pub fn hold(gripper: f64) -> Self {
        Self { camera_from_target_camera: Isometry3::identity(), gripper }
    }

    /// Checks for non-finite values and a gripper value outside `[0, 1]`.
    pub fn validate(&self) -> Result<()> {
        let t = self.camera_from_target_camera.translation.vector;
        let q = self.camera_from_target_camera.rotation.coords;
        if !(t.iter().all(|x| x.is_finite()) && q.iter().all(|x| x.is_finite())) {
            return Err(Error::InvalidCommand { reason: "non-finite delta pose".into() });
        }
        if !(0.0..=1.0).contains(&self.gripper) {
            return Err(Error::InvalidCommand { reason: format!("gripper command {} outside [0, 1]", self.gripper) });
        }
        Ok(())
    }
}

/// CAP's 7-value action in CAP's policy frame (x left, y forward, z down): delta translation in
/// metres, delta rotation as a rotation vector in radians, and the absolute gripper command.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CapAction(pub [f64; 7]);

impl CapAction {
    /// Builds an action from a relative camera motion in the optical frame and a gripper value.
    pub fn from_camera_delta(camera_from_target_camera: &Isometry3<f64>, gripper: f64) -> Self {
        let delta_cap = policy_frame::isometry_camera_to_cap(camera_from_target_camera);
        let t = delta_cap.translation.vector;
        let r = delta_cap.rotation.scaled_axis();
        Self([t.x, t.y, t.z, r.x, r.y, r.z, gripper])
    }

    /// The relative camera motion in the optical camera frame.
    pub fn camera_delta(&self) -> Isometry3<f64> {
        let a = self.0;
        let delta_cap = Isometry3::from_parts(
            Translation3::new(a[0], a[1], a[2]),
            UnitQuaternion::from_scaled_axis(Vector3::new(a[3], a[4], a[5])),
        );
        policy_frame::isometry_cap_to_camera(&delta_cap)
    }

    /// The absolute gripper command.
    pub fn gripper(&self) -> f64 {
        self.0[6]
    }

    /// The end-effector command this action asks for, with the gripper value clamped to `[0, 1]`.
    pub fn to_command(&self) -> EndEffectorCommand {
        EndEffectorCommand { camera_from_target_camera: self.camera_delta(), gripper: self.gripper().clamp(0.0, 1.0) }
    }
}
