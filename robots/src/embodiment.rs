//! Embodiments: a robot's kinematic chain from its description file, where the CAP camera sits on
//! it, and its home pose, with the IK that turns camera poses into joint targets.
//!
//! The project ships its own description files (in `robots/descriptions/`), written from the
//! manufacturers' published kinematic numbers and trimmed to the manipulation chain.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use crate::kinematics::{Chain, IkParams, JointCoupling, solve_ik_coupled};
use crate::{Error, Result};

/// Hello Robot Stretch 3's manipulation chain (virtual base translation, lift, four telescoping
/// arm segments, wrist yaw, pitch and roll, gripper body).
pub const STRETCH3_URDF: &str = include_str!("../descriptions/stretch3.urdf");

/// A robot arm with the CAP camera on it.
#[derive(Debug, Clone)]
pub struct Embodiment {
    /// Name ("stretch3").
    pub name: &'static str,
    /// Chain from the base frame to the link the camera is mounted on.
    pub chain: Chain,
    /// The camera (OpenCV optical frame) in the mount link's frame.
    pub mount_from_camera: Isometry3<f64>,
    /// Joint values of the home pose, in chain order.
    pub home_joints: Vec<f64>,
    /// Joints that move as one (the Stretch's telescoping arm segments).
    pub coupling: JointCoupling,
}

impl Embodiment {
    /// Hello Robot Stretch 3, with the CAP camera on the gripper: optical axis along the gripper's
    /// approach, image x along the fingers' closing direction, and the point between the finger
    /// pads at camera `[0, 0.04, 0.175]` m as on the simulated CAP gripper. Home is CAP's (lift
    /// 0.7 m, arm 0.02 m, wrist straight).
    pub fn stretch3() -> Result<Self> {
        let chain = Chain::from_urdf_str(STRETCH3_URDF, "virtual_base", "link_gripper_s3_body")?;
        // Camera z = gripper body z (approach), camera y = -body y, so camera x = -body x; the
        // grasp centre (body z = 0.23 m) is camera [0, 0.04, 0.175].
        let mount_from_camera = Isometry3::from_parts(
            Translation3::new(0.0, 0.04, 0.23 - 0.175),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI),
        );
        let mut home_joints = vec![0.0; chain.dof()];
        for (i, name) in chain.joint_names().iter().enumerate() {
            home_joints[i] = match *name {
                "joint_lift" => 0.7,
                // stretch_body reports one arm value; the four segments share it.
                n if n.starts_with("joint_arm_l") => 0.02 / 4.0,
                _ => 0.0,
            };
        }
        let arm_segments: Vec<usize> = chain
            .joint_names()
            .iter()
            .enumerate()
            .filter(|(_, n)| n.starts_with("joint_arm_l"))
            .map(|(i, _)| i)
            .collect();
        let coupling = JointCoupling { groups: vec![arm_segments] };
        Ok(Self { name: "stretch3", chain, mount_from_camera, home_joints, coupling })
    }

    /// The camera pose in the base frame at joint values `q`.
    pub fn base_from_camera(&self, q: &[f64]) -> Result<Isometry3<f64>> {
        Ok(self.chain.forward(q)? * self.mount_from_camera)
    }

    /// Joint values that put the camera at `base_from_camera`, seeded from `seed` (the current
    /// joints, so that consecutive small motions stay on one branch). Returns
    /// [`Error::Unreachable`] when no solution within the joint limits exists; it never clamps.
    /// Coupled joints (see [`Self::coupling`]) come back with equal values.
    pub fn solve_camera(&self, base_from_camera: &Isometry3<f64>, seed: &[f64]) -> Result<Vec<f64>> {
        let target = base_from_camera * self.mount_from_camera.inverse();
        let params = IkParams { tolerance_m: 5e-4, tolerance_rad: 5e-3, max_iterations: 600, ..IkParams::default() };
        solve_ik_coupled(&self.chain, &target, seed, &params, &self.coupling)
    }

    /// The index of a joint by name.
    pub fn joint_index(&self, name: &str) -> Result<usize> {
        self.chain
            .joint_names()
            .iter()
            .position(|n| *n == name)
            .ok_or_else(|| Error::Kinematics(format!("{} has no joint {name:?}", self.name)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_camera_sees_along_the_arm_with_the_pads_at_the_tcp() {
        let e = Embodiment::stretch3().unwrap();
        let camera = e.base_from_camera(&e.home_joints).unwrap();
        // At home the arm points to the robot's right (-y): so does the optical axis.
        let z = camera.rotation * Vector3::z();
        assert!((z - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-3, "{z}");
        // Image "down" is world down.
        assert!((camera.rotation * Vector3::y()).z < -0.99);
        let grasp_centre = e.chain.forward(&e.home_joints).unwrap() * nalgebra::Point3::new(0.0, 0.0, 0.23);
        let tcp = camera * nalgebra::Point3::new(0.0, 0.04, 0.175);
        assert!((grasp_centre - tcp).norm() < 1e-9);
    }

    #[test]
    fn ik_reaches_a_nearby_pose_and_reports_a_far_one() {
        let e = Embodiment::stretch3().unwrap();
        let home = e.base_from_camera(&e.home_joints).unwrap();
        let near = home * Isometry3::translation(0.03, -0.05, 0.08);
        let q = e.solve_camera(&near, &e.home_joints).unwrap();
        let got = e.base_from_camera(&q).unwrap();
        assert!((got.translation.vector - near.translation.vector).norm() < 1e-3);
        let far = home * Isometry3::translation(0.0, 0.0, 2.0);
        assert!(matches!(e.solve_camera(&far, &e.home_joints), Err(Error::Unreachable { .. })));
    }

    #[test]
    fn the_arm_segments_telescope_together_to_full_reach() {
        let e = Embodiment::stretch3().unwrap();
        let home = e.base_from_camera(&e.home_joints).unwrap();
        let arm = e.joint_index("joint_arm_l0").unwrap();
        // Out along the optical axis (the arm's direction) by 0.48 m, close to the 0.52 m stroke,
        // and in small steps as CAP commands it, each seeded from the last.
        let mut q = e.home_joints.clone();
        for k in 1..=24 {
            let goal = home * Isometry3::translation(0.0, 0.01 * f64::from(k % 3), 0.02 * f64::from(k));
            q = e.solve_camera(&goal, &q).unwrap();
        }
        let segments: Vec<f64> = e.coupling.groups[0].iter().map(|&i| q[i]).collect();
        assert!(segments.iter().all(|s| (s - segments[0]).abs() < 1e-12), "{segments:?}");
        assert!((segments.iter().sum::<f64>() - 0.02 - 0.48).abs() < 0.01, "{segments:?}");
        assert!(q[arm] <= 0.13);
        let beyond = home * Isometry3::translation(0.0, 0.0, 0.56);
        assert!(matches!(e.solve_camera(&beyond, &q), Err(Error::Unreachable { .. })));
    }
}
