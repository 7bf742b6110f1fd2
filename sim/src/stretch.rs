//! [`StretchSimRobot`]: a Hello Robot Stretch 3 in the simulator.
//!
//! The arm is kinematic: every end-effector command becomes joint targets by IK on the shipped
//! Stretch description (lift, telescoping arm, wrist yaw, pitch, roll and the base's forward
//! translation), within the joint limits; a command the arm cannot follow is refused with
//! [`RobotError::Unreachable`] and nothing moves. The base knows where it is from integrated
//! odometry, which drifts ([`Odometry`]): its pose, the camera pose in observations and every
//! pose it is given are in that believed frame, while the physics runs where the base truly is.
//! The gripper at the end of the arm is the same physical, force-limited CAP gripper as
//! everywhere else, servoed to the joints' forward kinematics, so contacts and grasps stay
//! physical. The base drives in the plane (forward and
//! turn, as a differential drive does) and carries the arm with it. The mast and arm links are not
//! collision bodies; the executor keeps the base's footprint clear of the robot's map and of what
//! depth shows.

use capstan_robots::embodiment::Embodiment;
use capstan_robots::{
    EndEffector, EndEffectorCommand, Error as RobotError, Gripper, Home, MobileBase, Observation, Observe, StartPose,
    Stop,
};
use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use rand::SeedableRng;
use serde::{Deserialize, Serialize};

use crate::util::gaussian;
use crate::world::SimWorld;

/// How the simulated Stretch knows where its base is.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Odometry {
    /// Exactly (`--odometry exact`, an ablation).
    Exact,
    /// Integrated wheel odometry that drifts, as a real base's does: per trial, a scale error
    /// of the distance driven and of the angle turned (each Gaussian, `scale_sigma`, default
    /// 1%) and a heading drift per metre driven (`heading_sigma_rad_per_m`, default 0.5
    /// degrees), so that after `d` metres the position is off by about 1% of `d` and the heading
    /// by 0.5 degrees per metre. No re-localisation.
    Drift {
        /// Standard deviation of the scale error of distances and turns.
        scale_sigma: f64,
        /// Standard deviation of the heading drift, rad per metre driven.
        heading_sigma_rad_per_m: f64,
    },
}

impl Odometry {
    /// Drift of 1% of the distance and 0.5 degrees per metre.
    pub const DEFAULT_DRIFT: Odometry =
        Odometry::Drift { scale_sigma: 0.01, heading_sigma_rad_per_m: 0.5 * std::f64::consts::PI / 180.0 };

    /// A short name for reports ("exact", "drift 1% 0.5deg/m").
    pub fn label(&self) -> String {
        match self {
            Odometry::Exact => "exact".into(),
            Odometry::Drift { scale_sigma, heading_sigma_rad_per_m } => {
                format!("drift {}% {}deg/m", scale_sigma * 100.0, heading_sigma_rad_per_m.to_degrees())
            }
        }
    }
}

impl Default for Odometry {
    fn default() -> Self {
        Self::DEFAULT_DRIFT
    }
}

/// This trial's odometry errors, drawn once.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct OdometryErrors {
    distance_scale: f64,
    turn_scale: f64,
    heading_rad_per_m: f64,
}

/// Largest joint motion per homing step: 5 cm on prismatic joints and 0.3 rad on the wrist.
const HOME_STEP_M: f64 = 0.05;
const HOME_STEP_RAD: f64 = 0.3;
/// How far a contact may have pushed the hand off the pose its joints hold for a command to go
/// from the joints' pose instead when the hand's own is out of reach, m.
const PUSHED_PAST_LIMIT_M: f64 = 0.02;

/// A Stretch 3 driving the simulated CAP gripper.
#[derive(Debug)]
pub struct StretchSimRobot {
    world: SimWorld,
    embodiment: Embodiment,
    /// Commanded joints, chain order.
    q: Vec<f64>,
    /// Joints of the start pose that homing returns to.
    home_q: Vec<f64>,
    /// Where the base truly is (physics and the scorer only).
    world_from_base: Isometry3<f64>,
    /// Where the base believes it is, from odometry.
    believed_world_from_base: Isometry3<f64>,
    odometry: OdometryErrors,
    target_id: Option<u16>,
    stopped: bool,
    actions: u64,
    refused: u64,
}

impl StretchSimRobot {
    /// A Stretch whose base stands at `world_from_base` with the arm at `q`; the world's gripper
    /// must already be at the camera pose these give (see [`Self::camera_for`]).
    pub fn new(mut world: SimWorld, embodiment: Embodiment, world_from_base: Isometry3<f64>, q: Vec<f64>) -> Self {
        world.set_world_from_base(Some(world_from_base));
        Self {
            world,
            home_q: q.clone(),
            embodiment,
            q,
            world_from_base,
            believed_world_from_base: world_from_base,
            odometry: OdometryErrors::default(),
            target_id: None,
            stopped: false,
            actions: 0,
            refused: 0,
        }
    }

    /// The camera pose in the world for a base pose and joints.
    pub fn camera_for(
        embodiment: &Embodiment,
        world_from_base: &Isometry3<f64>,
        q: &[f64],
    ) -> capstan_robots::Result<Isometry3<f64>> {
        Ok(world_from_base * embodiment.base_from_camera(q)?)
    }

    /// How the base knows where it is from now on; `seed` draws this trial's drift. The belief
    /// starts where the base truly is (the robot was localised at its start).
    pub fn set_odometry(&mut self, odometry: Odometry, seed: u64) {
        self.odometry = match odometry {
            Odometry::Exact => OdometryErrors::default(),
            Odometry::Drift { scale_sigma, heading_sigma_rad_per_m } => {
                let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0x0d0_7e70_0000_0000);
                OdometryErrors {
                    distance_scale: scale_sigma * gaussian(&mut rng),
                    turn_scale: scale_sigma * gaussian(&mut rng),
                    heading_rad_per_m: heading_sigma_rad_per_m * gaussian(&mut rng),
                }
            }
        };
        self.believed_world_from_base = self.world_from_base;
        self.world.set_world_from_base(Some(self.world_from_base));
    }

    /// Where the camera is as the robot believes: its arm's pose on the base as measured, on the
    /// base where odometry puts it.
    pub fn believed_world_from_camera(&self) -> Isometry3<f64> {
        self.believed_world_from_base * self.world_from_base.inverse() * self.world.world_from_camera()
    }

    /// Sets the task's target (the target of the frame truth).
    pub fn set_target(&mut self, target_id: Option<u16>) {
        self.target_id = target_id;
    }

    /// The simulated world.
    pub fn world(&self) -> &SimWorld {
        &self.world
    }

    /// Commanded joint values, chain order (the embodiment's joint names).
    pub fn joints(&self) -> &[f64] {
        &self.q
    }

    /// The embodiment.
    pub fn embodiment(&self) -> &Embodiment {
        &self.embodiment
    }

    /// Action steps executed (base and homing included).
    pub fn actions(&self) -> u64 {
        self.actions
    }

    /// Commands refused because IK found no solution within the limits.
    pub fn refused_commands(&self) -> u64 {
        self.refused
    }

    /// A handle to the world's ground truth, for the scorer, the recorder and the oracles (the
    /// task's target is the frame truth's target).
    pub fn truth_handle(&mut self) -> crate::truth::TruthHandle {
        self.world.truth_handle()
    }

    fn servo_to_joints(&mut self, q: Vec<f64>, gripper: f64) -> capstan_robots::Result<()> {
        let goal = Self::camera_for(&self.embodiment, &self.world_from_base, &q)?;
        self.q = q;
        self.world.step_to(&goal, gripper);
        self.actions += 1;
        Ok(())
    }
}

impl Observe for StretchSimRobot {
    fn observe(&mut self) -> capstan_robots::Result<Observation> {
        let believed = self.believed_world_from_camera();
        Ok(self.world.observation_from(believed, self.target_id))
    }
}

impl EndEffector for StretchSimRobot {
    fn command_end_effector(&mut self, command: &EndEffectorCommand) -> capstan_robots::Result<()> {
        command.validate()?;
        if self.stopped {
            return Err(RobotError::Stopped);
        }
        // CAP's delta is relative to where the camera is; IK from the current joints.
        let now_base = self.world_from_base.inverse() * self.world.world_from_camera();
        let goal_base = now_base * command.camera_from_target_camera;
        let solved = self.embodiment.solve_camera(&goal_base, &self.q).or_else(|e| {
            // A contact can push the hand (its servo's force gives) a little past a joint's
            // limit, to a pose no joints reach: at its hard stop a real arm makes the motion
            // asked for from where its joints are. Without this a hand pushed out at full reach
            // refused even to hold still, and a grasp closed there was never lifted.
            let held_base = self.embodiment.base_from_camera(&self.q)?;
            if (held_base.translation.vector - now_base.translation.vector).norm() <= PUSHED_PAST_LIMIT_M {
                let motion_base = goal_base * now_base.inverse();
                self.embodiment.solve_camera(&(motion_base * held_base), &self.q)
            } else {
                Err(e)
            }
        });
        match solved {
            Ok(q) => self.servo_to_joints(q, command.gripper),
            Err(e) => {
                self.refused += 1;
                Err(e)
            }
        }
    }
}

impl Gripper for StretchSimRobot {
    fn gripper_aperture(&mut self) -> capstan_robots::Result<f64> {
        Ok(self.world.gripper_aperture())
    }

    fn command_gripper(&mut self, gripper: f64) -> capstan_robots::Result<()> {
        if self.stopped {
            return Err(RobotError::Stopped);
        }
        self.servo_to_joints(self.q.clone(), gripper)
    }
}

impl Home for StretchSimRobot {
    /// Moves the joints to the start pose in bounded steps, gripper open; clears a stop.
    fn home(&mut self) -> capstan_robots::Result<()> {
        self.stopped = false;
        let kinds: Vec<bool> = self
            .embodiment
            .chain
            .joints
            .iter()
            .filter(|j| j.is_movable())
            .map(|j| j.kind == capstan_robots::kinematics::JointKind::Prismatic)
            .collect();
        for _ in 0..60 {
            let scale = self
                .q
                .iter()
                .zip(&self.home_q)
                .zip(&kinds)
                .map(|((a, b), prismatic)| (b - a).abs() / if *prismatic { HOME_STEP_M } else { HOME_STEP_RAD })
                .fold(0.0f64, f64::max);
            let at_home = scale < 1e-3;
            let s = if scale > 1.0 { 1.0 / scale } else { 1.0 };
            let next: Vec<f64> = self.q.iter().zip(&self.home_q).map(|(a, b)| a + (b - a) * s).collect();
            self.servo_to_joints(next, 1.0)?;
            let tracking = (self.world.world_from_camera().translation.vector
                - Self::camera_for(&self.embodiment, &self.world_from_base, &self.q)?.translation.vector)
                .norm();
            if at_home && tracking < 0.005 {
                break;
            }
        }
        Ok(())
    }
}

impl Stop for StretchSimRobot {
    fn stop(&mut self) -> capstan_robots::Result<()> {
        self.stopped = true;
        Ok(())
    }
}

impl StartPose for StretchSimRobot {
    fn set_start_pose(&mut self, world_from_camera: &Isometry3<f64>) -> capstan_robots::Result<()> {
        // A pose in the robot's own (believed) frame.
        let goal_base = self.believed_world_from_base.inverse() * world_from_camera;
        // Seed from the current joints, then from home: a start pose is usually near one of them.
        let q = self
            .embodiment
            .solve_camera(&goal_base, &self.q)
            .or_else(|_| self.embodiment.solve_camera(&goal_base, &self.embodiment.home_joints))?;
        self.home_q = q;
        Ok(())
    }

    fn start_pose(&self) -> Isometry3<f64> {
        Self::camera_for(&self.embodiment, &self.believed_world_from_base, &self.home_q)
            .unwrap_or_else(|_| self.believed_world_from_camera())
    }
}

impl MobileBase for StretchSimRobot {
    fn world_from_base(&mut self) -> capstan_robots::Result<Isometry3<f64>> {
        Ok(self.believed_world_from_base)
    }

    fn step_base(&mut self, forward_m: f64, turn_rad: f64) -> capstan_robots::Result<()> {
        if self.stopped {
            return Err(RobotError::Stopped);
        }
        if !(forward_m.is_finite() && turn_rad.is_finite()) {
            return Err(RobotError::InvalidCommand { reason: "non-finite base motion".into() });
        }
        self.world_from_base = drive(&self.world_from_base, forward_m, turn_rad);
        // What the wheels measure of it, with this trial's errors.
        let e = self.odometry;
        let measured_forward = forward_m * (1.0 + e.distance_scale);
        let measured_turn = turn_rad * (1.0 + e.turn_scale) + e.heading_rad_per_m * forward_m.abs();
        self.believed_world_from_base = drive(&self.believed_world_from_base, measured_forward, measured_turn);
        self.world.set_world_from_base(Some(self.world_from_base));
        let gripper = self.world.commanded_gripper();
        self.servo_to_joints(self.q.clone(), gripper)
    }
}

/// A differential drive's step: translate along the heading at mid-turn, then turn.
fn drive(world_from_base: &Isometry3<f64>, forward_m: f64, turn_rad: f64) -> Isometry3<f64> {
    let half_turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), turn_rad / 2.0);
    let heading = world_from_base.rotation * half_turn * Vector3::x();
    let mut next = *world_from_base;
    next.translation.vector += heading * forward_m;
    next.rotation = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), turn_rad) * next.rotation;
    next
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mission::{SceneFile, generate_mission_scene};

    fn stretch() -> StretchSimRobot {
        let scene = generate_mission_scene(&SceneFile::builtin("clear_table").unwrap(), 0).unwrap();
        scene.build_stretch(crate::SimParams::default()).unwrap()
    }

    #[test]
    fn small_motions_follow_by_ik_and_far_ones_are_refused_without_moving() {
        let mut robot = stretch();
        let start = robot.world().world_from_camera();
        let up =
            EndEffectorCommand { camera_from_target_camera: Isometry3::translation(0.0, -0.03, 0.0), gripper: 1.0 };
        robot.command_end_effector(&up).unwrap();
        let moved = robot.world().world_from_camera();
        // Image "up" is world up at home: the camera rose about 3 cm.
        assert!((moved.translation.z - start.translation.z - 0.03).abs() < 0.01, "{start} -> {moved}");
        let joints = robot.joints().to_vec();
        let far = EndEffectorCommand { camera_from_target_camera: Isometry3::translation(0.0, 0.0, 1.5), gripper: 1.0 };
        assert!(matches!(robot.command_end_effector(&far), Err(RobotError::Unreachable { .. })));
        assert_eq!(robot.joints(), &joints[..]);
        assert_eq!(robot.refused_commands(), 1);
    }

    #[test]
    fn a_hand_pushed_past_full_reach_still_holds_and_lifts() {
        let mut robot = stretch();
        // Out along the optical axis (the arm's direction at home) until the arm is within a
        // millimetre of its limit.
        let out = |m: f64| EndEffectorCommand {
            camera_from_target_camera: Isometry3::translation(0.0, 0.0, m),
            gripper: 1.0,
        };
        for step_m in [0.05, 0.01, 0.001] {
            let mut refused = false;
            for _ in 0..30 {
                if robot.command_end_effector(&out(step_m)).is_err() {
                    refused = true;
                    break;
                }
            }
            assert!(refused, "the arm never reached its limit");
        }
        // A contact pushes the hand 3 mm further out than its joints hold it, and rolls it a little.
        let pushed =
            robot.world.world_from_camera() * Isometry3::new(Vector3::new(0.0, 0.0, 0.003), Vector3::z() * 0.04);
        robot.world.step_to(&pushed, 1.0);
        let before = robot.world().world_from_camera();
        robot.command_end_effector(&EndEffectorCommand::hold(0.0)).unwrap();
        // Image "up" is world up at home.
        let lift =
            EndEffectorCommand { camera_from_target_camera: Isometry3::translation(0.0, -0.04, 0.0), gripper: 0.0 };
        robot.command_end_effector(&lift).unwrap();
        let after = robot.world().world_from_camera();
        assert!((after.translation.z - before.translation.z - 0.04).abs() < 0.01, "{before} -> {after}");
        // Further out is still refused.
        assert!(robot.command_end_effector(&out(0.01)).is_err());
    }

    #[test]
    fn the_base_carries_the_arm_and_homing_returns_the_joints() {
        let mut robot = stretch();
        let c0 = robot.world().world_from_camera();
        for _ in 0..3 {
            robot.step_base(0.05, 0.0).unwrap();
        }
        let c1 = robot.world().world_from_camera();
        let heading = robot.world_from_base().unwrap().rotation * Vector3::x();
        assert!(((c1.translation.vector - c0.translation.vector) - heading * 0.15).norm() < 0.01);
        let home = robot.joints().to_vec();
        let nudge =
            EndEffectorCommand { camera_from_target_camera: Isometry3::translation(0.04, 0.0, 0.05), gripper: 0.3 };
        robot.command_end_effector(&nudge).unwrap();
        robot.home().unwrap();
        for (a, b) in robot.joints().iter().zip(&home) {
            assert!((a - b).abs() < 1e-6);
        }
    }
}
