//! The scripted MoveBase skill: drive the base to a pose (turn, drive, turn, as a differential
//! drive does), checking every intermediate pose against the map before moving there.

use std::f64::consts::PI;

use capstan_robots::map::{BaseFootprint, Obstacle2d};
use capstan_robots::{MobileBase, Stop};
use nalgebra::{Isometry3, Vector3};
use serde::{Deserialize, Serialize};

use crate::Result;
use crate::runner::CancelToken;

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
