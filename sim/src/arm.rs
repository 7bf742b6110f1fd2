//! The simulated CAP gripper on an arm: every command goes through the arm's IK with its joint
//! limits, and the gripper then moves to the pose the joints reach, so a skill on an arm fails
//! where the arm cannot follow (out of reach, beyond a joint limit, at a singularity) instead of
//! floating there. The gripper itself (fingers, contacts, camera) is the simulator's; the arm's
//! links are kinematic only and do not collide.

use capstan_robots::embodiment::Embodiment;
use capstan_robots::{EndEffector, EndEffectorCommand, Gripper, Home, Observation, Observe, Stop};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use crate::SimRobot;

/// Where an arm's base may stand relative to the start camera: (behind it along its horizontal
/// heading, to its left, below it), m, in order of preference. The arm takes the first from
/// which it reaches the start and the line of sight towards what the camera looks at.
pub fn base_placements_m(arm: &str) -> &'static [(f64, f64, f64)] {
    match arm {
        // The UR3e, with the shortest reach, stands close and 20 cm to the side: straight behind
        // the camera its wrist passes over the shoulder's axis (a singularity), and further back
        // the object is at the edge of its reach (20 seeds: 100% from here, 15% from 35 cm
        // straight behind).
        "ur3e" => &[(0.15, 0.2, 0.2), (0.1, 0.2, 0.3), (0.0, 0.25, 0.3)],
        _ => &[(0.35, 0.0, 0.3), (0.3, 0.0, 0.25), (0.4, 0.0, 0.35)],
    }
}

/// How far along the optical axis the arm must also reach from its placement, m: the approach
/// towards what the camera looks at (a Pick start is about 0.39 m from its object).
const APPROACH_ALONG_AXIS_M: [f64; 2] = [0.1, 0.2];

/// The simulated gripper driven by an arm.
#[derive(Debug)]
pub struct ArmMountedRobot {
    inner: SimRobot,
    arm: Embodiment,
    world_from_base: Isometry3<f64>,
    joints: Vec<f64>,
    /// Commands refused because the arm could not follow.
    pub refused: u64,
}

impl ArmMountedRobot {
    /// Mounts `inner`'s gripper on `arm`, its base upright behind and below the current camera
    /// (the first of [`base_placements_m`] from which the arm can hold the camera where it is and
    /// move it 0.1 and 0.2 m along its optical axis), facing where the camera looks. Fails if the
    /// arm cannot from any.
    pub fn new(inner: SimRobot, arm: Embodiment) -> capstan_robots::Result<Self> {
        let camera = inner.world().world_from_camera();
        let look = camera.rotation * Vector3::z();
        let heading = Vector3::new(look.x, look.y, 0.0).try_normalize(1e-6).unwrap_or_else(Vector3::x);
        let facing = UnitQuaternion::from_euler_angles(0.0, 0.0, heading.y.atan2(heading.x));
        let left = Vector3::z().cross(&heading);
        let mut last = None;
        for &(behind_m, left_m, below_m) in base_placements_m(arm.name) {
            let at = camera.translation.vector - heading * behind_m + left * left_m - Vector3::z() * below_m;
            let world_from_base = Isometry3::from_parts(Translation3::from(at), facing);
            let base_from_camera = world_from_base.inverse() * camera;
            let joints = match arm.solve_camera(&base_from_camera, &arm.home_joints.clone()) {
                Ok(q) => q,
                Err(e) => {
                    last = Some(e);
                    continue;
                }
            };
            let approach = APPROACH_ALONG_AXIS_M.iter().try_fold(joints.clone(), |q, d| {
                arm.solve_camera(&(base_from_camera * Translation3::new(0.0, 0.0, *d)), &q)
            });
            match approach {
                Ok(_) => return Ok(Self { inner, arm, world_from_base, joints, refused: 0 }),
                Err(e) => last = Some(e),
            }
        }
        Err(last.unwrap_or(capstan_robots::Error::Kinematics("no base placement".into())))
    }

    /// The simulated robot underneath.
    pub fn sim(&self) -> &SimRobot {
        &self.inner
    }

    /// The simulated robot underneath, mutably (home offsets for retries).
    pub fn sim_mut(&mut self) -> &mut SimRobot {
        &mut self.inner
    }

    /// The arm's joints now.
    pub fn joints(&self) -> &[f64] {
        &self.joints
    }

    /// The arm's base in the world.
    pub fn world_from_base(&self) -> Isometry3<f64> {
        self.world_from_base
    }
}

impl Observe for ArmMountedRobot {
    fn observe(&mut self) -> capstan_robots::Result<Observation> {
        self.inner.observe()
    }
}

impl EndEffector for ArmMountedRobot {
    fn command_end_effector(&mut self, command: &EndEffectorCommand) -> capstan_robots::Result<()> {
        command.validate()?;
        let now = self.inner.world().world_from_camera();
        let wanted = self.world_from_base.inverse() * now * command.camera_from_target_camera;
        let joints = match self.arm.solve_camera(&wanted, &self.joints) {
            Ok(q) => q,
            Err(e) => {
                self.refused += 1;
                return Err(e);
            }
        };
        // The gripper goes where the joints put it (within IK tolerance of what was asked).
        let reached = self.world_from_base * self.arm.base_from_camera(&joints)?;
        self.joints = joints;
        self.inner.command_end_effector(&EndEffectorCommand {
            camera_from_target_camera: now.inverse() * reached,
            gripper: command.gripper,
        })
    }
}

impl Gripper for ArmMountedRobot {
    fn gripper_aperture(&mut self) -> capstan_robots::Result<f64> {
        self.inner.gripper_aperture()
    }

    fn command_gripper(&mut self, gripper: f64) -> capstan_robots::Result<()> {
        self.inner.command_gripper(gripper)
    }
}

impl Home for ArmMountedRobot {
    fn home(&mut self) -> capstan_robots::Result<()> {
        self.inner.home()?;
        let camera = self.world_from_base.inverse() * self.inner.world().world_from_camera();
        self.joints = self.arm.solve_camera(&camera, &self.joints)?;
        Ok(())
    }
}

impl Stop for ArmMountedRobot {
    fn stop(&mut self) -> capstan_robots::Result<()> {
        self.inner.stop()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_arm_holds_the_pick_start_and_refuses_what_it_cannot_reach() {
        for name in ["fr3", "xarm6", "ur3e"] {
            let (_, sim) =
                crate::pick_task(0, &crate::PickSceneConfig::default(), crate::SimParams::default()).unwrap();
            let mut r =
                ArmMountedRobot::new(sim, Embodiment::builtin(name).unwrap()).unwrap_or_else(|e| panic!("{name}: {e}"));
            let start = r.sim().world().world_from_camera();
            // A CAP-sized step forward is followed...
            let step =
                EndEffectorCommand { camera_from_target_camera: Isometry3::translation(0.0, 0.0, 0.03), gripper: 1.0 };
            r.command_end_effector(&step).unwrap();
            let moved = r.sim().world().world_from_camera();
            let along = (start.inverse() * moved).translation.vector;
            assert!((along.z - 0.03).abs() < 0.005, "{name}: {along}");
            // ...a jump of 2 m is refused, and the gripper stays where it was.
            let far =
                EndEffectorCommand { camera_from_target_camera: Isometry3::translation(0.0, 0.0, 2.0), gripper: 1.0 };
            assert!(r.command_end_effector(&far).is_err(), "{name}");
            assert_eq!(r.refused, 1);
            assert!((r.sim().world().world_from_camera().translation.vector - moved.translation.vector).norm() < 1e-3);
        }
    }
}
