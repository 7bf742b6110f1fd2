//! The scripted MoveBase skill: drive the base to a pose (turn, drive, turn, as a differential
//! drive does), checking every intermediate pose against the map before moving there.

use std::f64::consts::PI;

use capstan_robots::map::{BaseFootprint, Obstacle2d};
use capstan_robots::{EndEffector, EndEffectorCommand, MobileBase, Stop};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::Result;
use crate::grasp::TCP_CAMERA;
use crate::runner::CancelToken;

/// A base that keeps the hand's heading in the world while it turns: after each base step that
/// turns, the wrist turns the hand back by as much about the vertical through the grasp point,
/// as far as the arm allows (where it does not, the hand turns with the base). An object held
/// by friction alone creeps in fingers that turn about it and can swing out of them (the
/// simulator's `hold_while_turning` example: 25 of 37 mugs kept through a 4.8 rad turn); carried
/// along the same arc without turning, all 37 stay.
pub struct KeepHandHeading<'a, R: ?Sized> {
    robot: &'a mut R,
    /// The camera's orientation in the world, as the base's turns and the wrist's leave it.
    world_from_camera_rotation: UnitQuaternion<f64>,
    /// The gripper command held while driving (0 closed, 1 open).
    gripper: f64,
    /// Base steps whose turn the wrist could not take back.
    untaken_turns: usize,
}

impl<'a, R: MobileBase + EndEffector + ?Sized> KeepHandHeading<'a, R> {
    /// Drives `robot`, whose camera is at `world_from_camera` now, holding the gripper at
    /// `gripper`.
    pub fn new(robot: &'a mut R, world_from_camera: &Isometry3<f64>, gripper: f64) -> Self {
        Self { robot, world_from_camera_rotation: world_from_camera.rotation, gripper, untaken_turns: 0 }
    }

    /// How many of the base's turning steps the wrist could not take back.
    pub fn untaken_turns(&self) -> usize {
        self.untaken_turns
    }
}

impl<R: MobileBase + EndEffector + ?Sized> MobileBase for KeepHandHeading<'_, R> {
    fn world_from_base(&mut self) -> capstan_robots::Result<Isometry3<f64>> {
        self.robot.world_from_base()
    }

    fn step_base(&mut self, forward_m: f64, turn_rad: f64) -> capstan_robots::Result<()> {
        self.robot.step_base(forward_m, turn_rad)?;
        let turned = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), turn_rad);
        self.world_from_camera_rotation = turned * self.world_from_camera_rotation;
        if turn_rad == 0.0 {
            return Ok(());
        }
        // The turn back about the world's vertical, in the camera's frame, with the grasp point
        // where it is. (The base's heading error drops out of it: turns about the vertical
        // commute.)
        let c = self.world_from_camera_rotation;
        let back = c.inverse() * turned.inverse() * c;
        let tcp = Vector3::from(TCP_CAMERA);
        let command = EndEffectorCommand {
            camera_from_target_camera: Isometry3::from_parts(Translation3::from(tcp - back * tcp), back),
            gripper: self.gripper,
        };
        match self.robot.command_end_effector(&command) {
            Ok(()) => self.world_from_camera_rotation = turned.inverse() * c,
            Err(capstan_robots::Error::Unreachable { .. }) => self.untaken_turns += 1,
            Err(e) => return Err(e),
        }
        Ok(())
    }
}

impl<R: ?Sized> std::fmt::Debug for KeepHandHeading<'_, R> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("KeepHandHeading")
            .field("world_from_camera_rotation", &self.world_from_camera_rotation)
            .field("gripper", &self.gripper)
            .field("untaken_turns", &self.untaken_turns)
            .finish_non_exhaustive()
    }
}

impl<R: Stop + ?Sized> Stop for KeepHandHeading<'_, R> {
    fn stop(&mut self) -> capstan_robots::Result<()> {
        self.robot.stop()
    }
}

/// Settings of [`run_move_base`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MoveBaseConfig {
    /// Driving speed, m per step (default 0.08: 0.3 m/s over a 0.27 s step).
    pub step_m: f64,
    /// Turning speed, rad per step (default 0.16).
    pub step_rad: f64,
    /// Clearance kept from obstacles, m (default 0.03).
    pub margin_m: f64,
    /// Most steps (default 200).
    pub max_steps: usize,
}

impl Default for MoveBaseConfig {
    fn default() -> Self {
        Self { step_m: 0.08, step_rad: 0.16, margin_m: 0.03, max_steps: 200 }
    }
}

impl MoveBaseConfig {
    /// Slower, for driving with an object held by friction alone: half the speed and a third of
    /// the turning rate (the gripper swings far out when the base turns), twice the steps.
    pub fn carrying() -> Self {
        Self { step_m: 0.02, step_rad: 0.04, max_steps: 1000, ..Self::default() }
    }
}

/// How a MoveBase ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "outcome", rename_all = "snake_case")]
#[non_exhaustive]
pub enum MoveBaseOutcome {
    /// The base is at the goal.
    Reached,
    /// The next motion would have hit an obstacle; the base stopped before it.
    Blocked {
        /// What was in the way.
        obstacle: String,
    },
    /// The goal itself overlaps an obstacle; nothing moved.
    GoalInCollision {
        /// What is there.
        obstacle: String,
    },
    /// Stopped by a cancel.
    Cancelled,
    /// Out of steps.
    OutOfSteps,
}

/// What a MoveBase did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MoveBaseReport {
    /// How it ended.
    pub outcome: MoveBaseOutcome,
    /// Steps executed.
    pub steps: usize,
    /// Distance driven, m.
    pub driven_m: f64,
    /// Turned, rad (absolute sum).
    pub turned_rad: f64,
}

fn yaw(p: &Isometry3<f64>) -> f64 {
    let x = p.rotation * Vector3::x();
    x.y.atan2(x.x)
}

fn wrap(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI
}

/// How [`run_move_base`] will go from `here` to `goal`: whether it backs up, and how much it
/// turns in all, rad (turning towards the goal and then to its heading; none for a move under
/// 5 cm, which drives straight).
pub fn plan_turning(here: &Isometry3<f64>, goal: &Isometry3<f64>) -> (bool, f64) {
    let to_goal = goal.translation.vector.xy() - here.translation.vector.xy();
    if to_goal.norm() < 0.05 {
        return (false, wrap(yaw(goal) - yaw(here)).abs());
    }
    let bearing = to_goal.y.atan2(to_goal.x);
    let turning = |travel: f64| wrap(travel - yaw(here)).abs() + wrap(yaw(goal) - travel).abs();
    let (forward, backward) = (turning(bearing), turning(bearing + PI));
    if backward < forward { (true, backward) } else { (false, forward) }
}

/// The base pose after driving `forward_m` and turning `turn_rad` from `p` (turn at mid-drive).
fn advance(p: &Isometry3<f64>, forward_m: f64, turn_rad: f64) -> Isometry3<f64> {
    let half = nalgebra::UnitQuaternion::from_axis_angle(&Vector3::z_axis(), turn_rad / 2.0);
    let mut next = *p;
    next.translation.vector += p.rotation * half * Vector3::x() * forward_m;
    next.rotation = nalgebra::UnitQuaternion::from_axis_angle(&Vector3::z_axis(), turn_rad) * p.rotation;
    next
}

/// Drives the base to `world_from_base_goal` (its x, y and heading): turn towards the goal (or
/// away from it, to back up, when that turns less in all), drive straight, turn to the heading;
/// short moves (under 5 cm) drive directly, backwards if behind.
/// Every next pose is checked against `obstacles` first; the base never enters one.
pub fn run_move_base<R: MobileBase + Stop + ?Sized>(
    robot: &mut R,
    world_from_base_goal: &Isometry3<f64>,
    footprint: &BaseFootprint,
    obstacles: &[Obstacle2d],
    config: &MoveBaseConfig,
    cancel: &CancelToken,
) -> Result<MoveBaseReport> {
    let mut report = MoveBaseReport { outcome: MoveBaseOutcome::OutOfSteps, steps: 0, driven_m: 0.0, turned_rad: 0.0 };
    if let Some(o) = footprint.collision(world_from_base_goal, obstacles, config.margin_m) {
        report.outcome = MoveBaseOutcome::GoalInCollision { obstacle: o.name.clone() };
        return Ok(report);
    }
    let goal_xy = world_from_base_goal.translation.vector.xy();
    let goal_yaw = yaw(world_from_base_goal);
    // Drive forwards or backwards, whichever turns less in all: a base carrying its arm out to
    // the side sweeps it through whatever is near when it turns.
    let (reverse, _) = plan_turning(&robot.world_from_base()?, world_from_base_goal);
    let facing = |bearing: f64| if reverse { wrap(bearing + PI) } else { bearing };
    let direction = if reverse { -1.0 } else { 1.0 };
    // Phases: 0 turn towards (or away from) the goal, 1 drive, 2 turn to the heading.
    let mut phase = 0;
    while report.steps < config.max_steps {
        if cancel.is_cancelled() {
            robot.stop()?;
            report.outcome = MoveBaseOutcome::Cancelled;
            return Ok(report);
        }
        let here = robot.world_from_base()?;
        let to_goal = goal_xy - here.translation.vector.xy();
        let dist = to_goal.norm();
        let heading = yaw(&here);
        let (forward, turn) = match phase {
            0 if dist < 0.05 => {
                phase = 2;
                continue;
            }
            0 => {
                let err = wrap(facing(to_goal.y.atan2(to_goal.x)) - heading);
                if err.abs() < 1e-3 {
                    phase = 1;
                    continue;
                }
                (0.0, err.clamp(-config.step_rad, config.step_rad))
            }
            1 => {
                if dist < 1e-3 {
                    phase = 2;
                    continue;
                }
                // Drive along the heading; correct small heading errors on the way.
                let err = wrap(facing(to_goal.y.atan2(to_goal.x)) - heading);
                let along = dist * err.cos();
                if along <= 1e-3 {
                    phase = 2;
                    continue;
                }
                (direction * along.min(config.step_m), err.clamp(-0.05, 0.05))
            }
            _ => {
                let err = wrap(goal_yaw - heading);
                if err.abs() < 2e-3 && dist < 0.05 {
                    // Close the last centimetres straight, forwards or backwards.
                    let local = here.rotation.inverse() * Vector3::new(to_goal.x, to_goal.y, 0.0);
                    if local.x.abs() < 2e-3 {
                        report.outcome = MoveBaseOutcome::Reached;
                        return Ok(report);
                    }
                    (local.x.clamp(-config.step_m, config.step_m), 0.0)
                } else {
                    (0.0, err.clamp(-config.step_rad, config.step_rad))
                }
            }
        };
        let next = advance(&here, forward, turn);
        if let Some(o) = footprint.collision(&next, obstacles, config.margin_m) {
            report.outcome = MoveBaseOutcome::Blocked { obstacle: o.name.clone() };
            return Ok(report);
        }
        robot.step_base(forward, turn)?;
        report.steps += 1;
        report.driven_m += forward.abs();
        report.turned_rad += turn.abs();
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use capstan_robots::Result as RobotResult;
    use nalgebra::Point3;

    /// A base that moves exactly as told.
    struct IdealBase(Isometry3<f64>);

    impl MobileBase for IdealBase {
        fn world_from_base(&mut self) -> RobotResult<Isometry3<f64>> {
            Ok(self.0)
        }
        fn step_base(&mut self, forward_m: f64, turn_rad: f64) -> RobotResult<()> {
            self.0 = advance(&self.0, forward_m, turn_rad);
            Ok(())
        }
    }

    impl Stop for IdealBase {
        fn stop(&mut self) -> RobotResult<()> {
            Ok(())
        }
    }

    /// An ideal base with an arm whose wrist turns the hand at most `wrist_limit_rad` in all.
    struct ArmOnBase {
        base: IdealBase,
        base_from_camera: Isometry3<f64>,
        wrist_turned_rad: f64,
        wrist_limit_rad: f64,
    }

    impl ArmOnBase {
        fn world_from_camera(&self) -> Isometry3<f64> {
            self.base.0 * self.base_from_camera
        }
    }

    impl MobileBase for ArmOnBase {
        fn world_from_base(&mut self) -> RobotResult<Isometry3<f64>> {
            self.base.world_from_base()
        }
        fn step_base(&mut self, forward_m: f64, turn_rad: f64) -> RobotResult<()> {
            self.base.step_base(forward_m, turn_rad)
        }
    }

    impl Stop for ArmOnBase {
        fn stop(&mut self) -> RobotResult<()> {
            Ok(())
        }
    }

    impl EndEffector for ArmOnBase {
        fn command_end_effector(&mut self, command: &EndEffectorCommand) -> RobotResult<()> {
            let next = self.base_from_camera * command.camera_from_target_camera;
            let turn_rad = self.base_from_camera.rotation.angle_to(&next.rotation);
            if self.wrist_turned_rad + turn_rad > self.wrist_limit_rad + 1e-9 {
                return Err(capstan_robots::Error::Unreachable { position_error_m: 0.0, rotation_error_rad: turn_rad });
            }
            self.wrist_turned_rad += turn_rad;
            self.base_from_camera = next;
            Ok(())
        }
    }

    /// Drives an arm on a base half a turn round on the spot with the hand kept; returns the
    /// arm, how far the hand turned in the world, rad, and the turns the wrist could not take.
    fn turn_keeping_the_hand(wrist_limit_rad: f64) -> (ArmOnBase, f64, usize) {
        // The hand out to the base's right, pitched down 60 degrees.
        let base_from_camera = Isometry3::new(Vector3::new(0.1, -0.5, 0.8), Vector3::x() * 2.1);
        let mut arm = ArmOnBase {
            base: IdealBase(Isometry3::new(Vector3::new(0.0, -2.0, 0.0), Vector3::zeros())),
            base_from_camera,
            wrist_turned_rad: 0.0,
            wrist_limit_rad,
        };
        let start = arm.world_from_camera();
        let goal = Isometry3::new(Vector3::new(0.0, -2.0, 0.0), Vector3::z() * 3.0);
        let mut keeping = KeepHandHeading::new(&mut arm, &start, 0.0);
        let r = run_move_base(
            &mut keeping,
            &goal,
            &BaseFootprint::stretch3(),
            &[],
            &MoveBaseConfig::carrying(),
            &CancelToken::new(),
        )
        .unwrap();
        assert_eq!(r.outcome, MoveBaseOutcome::Reached, "{r:?}");
        let untaken = keeping.untaken_turns();
        let turned = start.rotation.angle_to(&arm.world_from_camera().rotation);
        (arm, turned, untaken)
    }

    #[test]
    fn carrying_the_wrist_takes_back_the_bases_turns_with_the_grasp_point_where_the_base_carries_it() {
        let tcp = Point3::from(TCP_CAMERA);
        let (arm, turned, untaken) = turn_keeping_the_hand(4.0);
        assert_eq!(untaken, 0);
        assert!(turned < 1e-6, "the hand turned {turned} rad in the world");
        // The grasp point stays where it was on the base: the wrist turns the hand about it.
        let before = Isometry3::new(Vector3::new(0.1, -0.5, 0.8), Vector3::x() * 2.1) * tcp;
        assert!((arm.base_from_camera * tcp - before).norm() < 1e-9);
        assert!((arm.wrist_turned_rad - 3.0).abs() < 1e-6, "{}", arm.wrist_turned_rad);
    }

    #[test]
    fn past_the_wrists_limit_the_hand_turns_with_the_base() {
        let (arm, turned, untaken) = turn_keeping_the_hand(1.0);
        assert!(untaken > 0);
        assert!(arm.wrist_turned_rad <= 1.0 + 1e-9);
        assert!((turned - 2.0).abs() < 0.05, "the hand turned {turned} rad, the wrist took back 1 of 3");
    }

    fn table() -> Vec<Obstacle2d> {
        vec![Obstacle2d { name: "table".into(), min_xy_m: [-0.5, -0.4], max_xy_m: [0.5, 0.4] }]
    }

    /// Drives the ideal base to `goal` around the table with the default settings.
    fn drive(base: &mut IdealBase, goal: &Isometry3<f64>) -> MoveBaseReport {
        run_move_base(base, goal, &BaseFootprint::stretch3(), &table(), &MoveBaseConfig::default(), &CancelToken::new())
            .unwrap()
    }

    #[test]
    fn it_reaches_a_pose_turning_and_driving() {
        let mut base = IdealBase(Isometry3::new(Vector3::new(-1.0, -1.0, 0.0), Vector3::zeros()));
        let goal = Isometry3::new(Vector3::new(1.0, -0.9, 0.0), Vector3::z() * 2.0);
        let r = drive(&mut base, &goal);
        assert_eq!(r.outcome, MoveBaseOutcome::Reached, "{r:?}");
        assert!((base.0.translation.vector - goal.translation.vector).norm() < 0.06);
        assert!(base.0.rotation.angle_to(&goal.rotation) < 0.01);
        assert!((r.driven_m - 2.0).abs() < 0.1, "{r:?}");
    }

    #[test]
    fn a_goal_behind_with_the_same_heading_is_reached_backing_up_without_turning() {
        let start = Isometry3::new(Vector3::new(0.5, -1.5, 0.0), Vector3::zeros());
        let mut base = IdealBase(start);
        let goal = Isometry3::new(Vector3::new(-0.4, -1.5, 0.0), Vector3::zeros());
        let r = drive(&mut base, &goal);
        assert_eq!(r.outcome, MoveBaseOutcome::Reached, "{r:?}");
        assert!(r.turned_rad < 0.01, "{r:?}");
        assert!((base.0.translation.vector - goal.translation.vector).norm() < 0.06);
    }

    #[test]
    fn it_stops_before_an_obstacle_and_refuses_a_goal_inside_one() {
        let start = Isometry3::new(Vector3::new(0.0, -1.2, 0.0), Vector3::zeros());
        let mut base = IdealBase(start);
        let through = Isometry3::new(Vector3::new(0.0, 1.2, 0.0), Vector3::zeros());
        let r = drive(&mut base, &through);
        assert_eq!(r.outcome, MoveBaseOutcome::Blocked { obstacle: "table".into() });
        assert!(BaseFootprint::stretch3().collision(&base.0, &table(), 0.0).is_none());
        let mut base = IdealBase(start);
        let inside = Isometry3::new(Vector3::new(0.0, 0.0, 0.0), Vector3::zeros());
        let r = drive(&mut base, &inside);
        assert_eq!(r.outcome, MoveBaseOutcome::GoalInCollision { obstacle: "table".into() });
        assert_eq!(base.0, start);
    }
}
