//! Embodiments: a robot's kinematic chain from its description file, where the CAP camera sits on
//! it, its home pose and speed limits, with the IK that turns camera poses into joint targets.
//!
//! The project ships its own description files (in `robots/descriptions/`), written from the
//! manufacturers' published kinematic numbers and trimmed to the manipulation chain. The paper runs
//! one Pick checkpoint on all four, adapting only the mount and the IK: so does this module.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use crate::kinematics::{Chain, IkParams, JointCoupling, solve_ik, solve_ik_coupled};
use crate::{Error, Result};

/// Hello Robot Stretch 3's manipulation chain (virtual base translation, lift, four telescoping
/// arm segments, wrist yaw, pitch and roll, gripper body).
pub const STRETCH3_URDF: &str = include_str!("../descriptions/stretch3.urdf");
/// Franka Research 3, flange `fr3_link8`, with the Franka Hand's frames.
pub const FR3_URDF: &str = include_str!("../descriptions/fr3.urdf");
/// UFactory xArm 6, flange `link_eef`.
pub const XARM6_URDF: &str = include_str!("../descriptions/xarm6.urdf");
/// Universal Robots UR3e, `tool0` out of the tool plate.
pub const UR3E_URDF: &str = include_str!("../descriptions/ur3e.urdf");

/// The built-in embodiments, by name.
pub const BUILTIN: [&str; 4] = ["stretch3", "fr3", "xarm6", "ur3e"];

/// Speed caps of the authors' xArm controller (150 mm/s, 45 deg/s), used for every arm.
const CAP_SPEED_M_PER_S: f64 = 0.15;
const CAP_TURN_RAD_PER_S: f64 = std::f64::consts::PI / 4.0;

/// Where the camera of the CAP gripper sits when the gripper is bolted to an arm's flange: the
/// optical axis out along the flange's z (the gripper's approach), image x and y along the
/// flange's, 5 cm out from the flange face and 4 cm off the axis, so that the point between the
/// finger pads (camera `[0, 0.04, 0.175]` m, as on the simulated CAP gripper) lies on the flange
/// axis, 0.225 m out.
fn cap_gripper_on_flange() -> Isometry3<f64> {
    Isometry3::translation(0.0, -0.04, 0.05)
}

/// A robot arm with the CAP camera on it.
#[derive(Debug, Clone)]
pub struct Embodiment {
    /// Name ("stretch3", "fr3", "xarm6", "ur3e").
    pub name: &'static str,
    /// What it is, in words.
    pub summary: &'static str,
    /// The description file's text.
    pub urdf: &'static str,
    /// Chain from the base frame to the link the camera is mounted on.
    pub chain: Chain,
    /// The camera (OpenCV optical frame) in the mount link's frame.
    pub mount_from_camera: Isometry3<f64>,
    /// Joint values of the home pose, in chain order.
    pub home_joints: Vec<f64>,
    /// Joints that move as one (the Stretch's telescoping arm segments).
    pub coupling: JointCoupling,
    /// Largest camera speed, m/s.
    pub max_speed_m_per_s: f64,
    /// Largest camera turn rate, rad/s.
    pub max_turn_rad_per_s: f64,
}

impl Embodiment {
    /// A built-in embodiment by name (see [`BUILTIN`]).
    pub fn builtin(name: &str) -> Result<Self> {
        match name {
            "stretch3" => Self::stretch3(),
            "fr3" => Self::fr3(),
            "xarm6" => Self::xarm6(),
            "ur3e" => Self::ur3e(),
            other => Err(Error::Kinematics(format!("no built-in robot {other:?}; known: {}", BUILTIN.join(", ")))),
        }
    }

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
        Ok(Self {
            name: "stretch3",
            summary: "Hello Robot Stretch 3: base translation, lift, telescoping arm, 3-axis wrist",
            urdf: STRETCH3_URDF,
            chain,
            mount_from_camera,
            home_joints,
            coupling,
            max_speed_m_per_s: CAP_SPEED_M_PER_S,
            max_turn_rad_per_s: CAP_TURN_RAD_PER_S,
        })
    }

    /// An arm with the CAP gripper on its flange.
    fn arm(name: &'static str, summary: &'static str, urdf: &'static str, base: &str, flange: &str) -> Result<Self> {
        let chain = Chain::from_urdf_str(urdf, base, flange)?;
        let dof = chain.dof();
        Ok(Self {
            name,
            summary,
            urdf,
            chain,
            mount_from_camera: cap_gripper_on_flange(),
            home_joints: vec![0.0; dof],
            coupling: JointCoupling::default(),
            max_speed_m_per_s: CAP_SPEED_M_PER_S,
            max_turn_rad_per_s: CAP_TURN_RAD_PER_S,
        })
    }

    /// Franka Research 3, the CAP gripper on the flange (`fr3_link8`). Home is Franka's ready
    /// pose `[0, -pi/4, 0, -3pi/4, 0, pi/2, pi/4]`.
    pub fn fr3() -> Result<Self> {
        use std::f64::consts::{FRAC_PI_2, FRAC_PI_4};
        let mut e = Self::arm("fr3", "Franka Research 3: 7-DoF arm", FR3_URDF, "fr3_link0", "fr3_link8")?;
        e.home_joints = vec![0.0, -FRAC_PI_4, 0.0, -3.0 * FRAC_PI_4, 0.0, FRAC_PI_2, FRAC_PI_4];
        Ok(e)
    }

    /// UFactory xArm 6, the CAP gripper on the flange (`link_eef`). Home is CAP's xArm home: the
    /// flange at `[0.18, -0.00113, 0.28]` m, roll 180 deg, pitch 20 deg (pointing down and
    /// forward), solved once here from UFactory's "hold-up" pose.
    pub fn xarm6() -> Result<Self> {
        let mut e = Self::arm("xarm6", "UFactory xArm 6: 6-DoF arm", XARM6_URDF, "link_base", "link_eef")?;
        let home = Isometry3::from_parts(
            Translation3::new(0.18, -0.00113, 0.28),
            UnitQuaternion::from_euler_angles(std::f64::consts::PI, 20f64.to_radians(), 0.0),
        );
        let hold_up = [0.0, 0.0, 0.0, 0.0, -std::f64::consts::FRAC_PI_2, 0.0];
        e.home_joints = solve_ik(&e.chain, &home, &hold_up, &IkParams::default())?;
        Ok(e)
    }

    /// Universal Robots UR3e, the CAP gripper on `tool0`, in the ROS base frame `base_link`.
    /// Home is elbow up, tool down, `[0, -pi/2, pi/2, -pi/2, -pi/2, 0]`: UR's own initial pose
    /// `[0, -1.57, 0, -1.57, 0, 0]` (arm straight up, wrist 2 at zero) is singular twice over.
    pub fn ur3e() -> Result<Self> {
        use std::f64::consts::FRAC_PI_2;
        let mut e = Self::arm("ur3e", "Universal Robots UR3e: 6-DoF arm", UR3E_URDF, "base_link", "tool0")?;
        e.home_joints = vec![0.0, -FRAC_PI_2, FRAC_PI_2, -FRAC_PI_2, -FRAC_PI_2, 0.0];
        Ok(e)
    }

    /// The camera pose in the base frame at joint values `q`.
    pub fn base_from_camera(&self, q: &[f64]) -> Result<Isometry3<f64>> {
        Ok(self.chain.forward(q)? * self.mount_from_camera)
    }

    /// Joint values that put the camera at `base_from_camera`, seeded from `seed` (the current
    /// joints, so that consecutive small motions stay on one branch). Returns
    /// [`Error::Unreachable`] when no solution within the joint limits exists and
    /// [`Error::Singular`] when the only solution found is at a singularity; it never clamps.
    /// Coupled joints (see [`Self::coupling`]) come back with equal values.
    pub fn solve_camera(&self, base_from_camera: &Isometry3<f64>, seed: &[f64]) -> Result<Vec<f64>> {
        let target = base_from_camera * self.mount_from_camera.inverse();
        let params = IkParams { tolerance_m: 5e-4, tolerance_rad: 5e-3, max_iterations: 600, ..IkParams::default() };
        let q = solve_ik_coupled(&self.chain, &target, seed, &params, &self.coupling)?;
        // The Stretch's base and lift are prismatic and its Jacobian is never square: only arms
        // have the wrist and elbow singularities this guards against.
        if self.coupling.groups.is_empty() {
            let sigma = self.chain.min_singular_value(&q)?;
            if sigma < SINGULAR_BELOW {
                return Err(Error::Singular { min_singular_value: sigma });
            }
        }
        Ok(q)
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

/// Below this smallest singular value of the Jacobian a configuration counts as singular: a
/// 1 mm/s camera motion along the weakest direction would need more than 1 rad/s of joint speed.
pub const SINGULAR_BELOW: f64 = 1e-3;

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
    fn every_arm_moves_its_camera_near_home_and_refuses_what_it_cannot_do() {
        for name in ["fr3", "xarm6", "ur3e"] {
            let e = Embodiment::builtin(name).unwrap();
            assert_eq!(e.home_joints.len(), e.chain.dof(), "{name}");
            let limits = e.chain.limits();
            assert!(
                e.home_joints.iter().zip(&limits).all(|(q, (lo, hi))| q >= lo && q <= hi),
                "{name}: home outside limits"
            );
            let home = e.base_from_camera(&e.home_joints).unwrap();
            // The pads point is on the flange axis, 0.225 m out.
            let flange = e.chain.forward(&e.home_joints).unwrap();
            let tcp = home * nalgebra::Point3::new(0.0, 0.04, 0.175);
            assert!((flange.inverse() * tcp - nalgebra::Point3::new(0.0, 0.0, 0.225)).norm() < 1e-12, "{name}");
            // CAP-sized steps in the camera frame, each seeded from the last.
            let mut q = e.home_joints.clone();
            let mut goal = home;
            for _ in 0..10 {
                goal *= Isometry3::new(Vector3::new(0.01, -0.005, 0.02), Vector3::new(0.0, 0.03, 0.0));
                q = e.solve_camera(&goal, &q).unwrap_or_else(|err| panic!("{name}: {err}"));
            }
            let got = e.base_from_camera(&q).unwrap();
            assert!((got.translation.vector - goal.translation.vector).norm() < 1e-3, "{name}");
            let far = home * Isometry3::translation(0.0, 0.0, 3.0);
            assert!(matches!(e.solve_camera(&far, &e.home_joints), Err(Error::Unreachable { .. })), "{name}");
        }
        // The xArm's zero pose has joint 5 at 0: joints 4 and 6 line up, a wrist singularity.
        let x = Embodiment::xarm6().unwrap();
        let zero = vec![0.0; 6];
        let at_zero = x.base_from_camera(&zero).unwrap();
        assert!(matches!(x.solve_camera(&at_zero, &zero), Err(Error::Singular { .. })));
        assert!(Embodiment::builtin("pr2").is_err());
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
