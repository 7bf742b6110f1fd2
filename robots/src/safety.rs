//! Safety as a wrapper around any robot: a workspace box for the camera, Cartesian speed limits
//! per step, and an e-stop that latches. Commands that would break a limit are refused with a
//! typed error, never clamped silently; the robot is left where it was.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use nalgebra::Point3;

use crate::command::EndEffectorCommand;
use crate::observation::Observation;
use crate::traits::{EndEffector, Gripper, Home, Observe, Stop};
use crate::{Error, Result};

/// Limits enforced by [`SafeRobot`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafetyLimits {
    /// Lower corner of the box the camera must stay in, world frame, m.
    pub workspace_min_m: Point3<f64>,
    /// Upper corner of that box, m.
    pub workspace_max_m: Point3<f64>,
    /// Largest translation speed, m/s (default 0.15, the authors' xArm cap).
    pub max_speed_m_per_s: f64,
    /// Largest rotation speed, rad/s (default 45 deg/s).
    pub max_turn_rad_per_s: f64,
    /// Duration of one command, s (default 8/30, one CAP step).
    pub step_duration_s: f64,
}

impl SafetyLimits {
    /// Speed caps of the authors' xArm controller and a workspace box.
    pub fn new(workspace_min_m: Point3<f64>, workspace_max_m: Point3<f64>) -> Self {
        Self {
            workspace_min_m,
            workspace_max_m,
            max_speed_m_per_s: 0.15,
            max_turn_rad_per_s: 45f64.to_radians(),
            step_duration_s: 8.0 / 30.0,
        }
    }
}

/// A latching emergency stop, shareable across threads (a button, a watchdog, a signal handler).
#[derive(Debug, Clone, Default)]
pub struct EStop(Arc<AtomicBool>);

impl EStop {
    /// A released e-stop.
    pub fn new() -> Self {
        Self::default()
    }

    /// Presses it: every motion is refused until [`EStop::release`] and a [`Home::home`].
    pub fn press(&self) {
        self.0.store(true, Ordering::SeqCst);
    }

    /// Releases it.
    pub fn release(&self) {
        self.0.store(false, Ordering::SeqCst);
    }

    /// Whether it is pressed.
    pub fn is_pressed(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
}

/// Wraps a robot with [`SafetyLimits`] and an [`EStop`].
#[derive(Debug)]
pub struct SafeRobot<R> {
    inner: R,
    limits: SafetyLimits,
    estop: EStop,
    /// Refusals so far, for logs.
    pub refusals: u64,
}

impl<R: Observe + EndEffector + Gripper + Home + Stop> SafeRobot<R> {
    /// Wraps `inner`.
    pub fn new(inner: R, limits: SafetyLimits, estop: EStop) -> Self {
        Self { inner, limits, estop, refusals: 0 }
    }

    /// The wrapped robot.
    pub fn inner(&self) -> &R {
        &self.inner
    }

    fn refuse(&mut self, reason: String) -> Error {
        self.refusals += 1;
        Error::InvalidCommand { reason }
    }

    fn check(&mut self, command: &EndEffectorCommand) -> Result<()> {
        command.validate()?;
        if self.estop.is_pressed() {
            self.inner.stop()?;
            return Err(Error::Stopped);
        }
        let l = self.limits;
        let d = &command.camera_from_target_camera;
        let speed = d.translation.vector.norm() / l.step_duration_s;
        if speed > l.max_speed_m_per_s + 1e-12 {
            return Err(self.refuse(format!("{:.3} m/s exceeds the {:.3} m/s limit", speed, l.max_speed_m_per_s)));
        }
        let turn = d.rotation.angle() / l.step_duration_s;
        if turn > l.max_turn_rad_per_s + 1e-12 {
            return Err(self.refuse(format!("{:.3} rad/s exceeds the {:.3} rad/s limit", turn, l.max_turn_rad_per_s)));
        }
        let now = self.inner.observe()?.world_from_camera;
        let next = (now * d).translation.vector;
        let (lo, hi) = (l.workspace_min_m.coords, l.workspace_max_m.coords);
        if (0..3).any(|i| next[i] < lo[i] || next[i] > hi[i]) {
            return Err(self.refuse(format!(
                "the camera would leave the workspace box at ({:.3}, {:.3}, {:.3}) m",
                next.x, next.y, next.z
            )));
        }
        Ok(())
    }
}

impl<R: Observe> Observe for SafeRobot<R> {
    fn observe(&mut self) -> Result<Observation> {
        self.inner.observe()
    }
}

impl<R: Observe + EndEffector + Gripper + Home + Stop> EndEffector for SafeRobot<R> {
    fn command_end_effector(&mut self, command: &EndEffectorCommand) -> Result<()> {
        self.check(command)?;
        self.inner.command_end_effector(command)
    }
}

impl<R: Observe + EndEffector + Gripper + Home + Stop> Gripper for SafeRobot<R> {
    fn gripper_aperture(&mut self) -> Result<f64> {
        self.inner.gripper_aperture()
    }

    fn command_gripper(&mut self, gripper: f64) -> Result<()> {
        if self.estop.is_pressed() {
            return Err(Error::Stopped);
        }
        self.inner.command_gripper(gripper)
    }
}

impl<R: Home> Home for SafeRobot<R> {
    fn home(&mut self) -> Result<()> {
        // A pressed e-stop stays in force: homing does not release it.
        if self.estop.is_pressed() {
            return Err(Error::Stopped);
        }
        self.inner.home()
    }
}

impl<R: Stop> Stop for SafeRobot<R> {
    fn stop(&mut self) -> Result<()> {
        self.inner.stop()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::DummyRobot;
    use nalgebra::{Isometry3, Vector3};

    fn robot() -> SafeRobot<DummyRobot> {
        let limits = SafetyLimits::new(Point3::new(-1.0, -1.0, 0.0), Point3::new(1.0, 1.0, 1.5));
        SafeRobot::new(DummyRobot::new(Isometry3::translation(0.0, 0.0, 1.0)), limits, EStop::new())
    }

    fn moving(x: f64, turn: f64) -> EndEffectorCommand {
        EndEffectorCommand {
            camera_from_target_camera: Isometry3::new(Vector3::new(x, 0.0, 0.0), Vector3::z() * turn),
            gripper: 1.0,
        }
    }

    #[test]
    fn speed_limits_refuse_fast_steps_without_moving() {
        let mut r = robot();
        // 0.15 m/s over 0.267 s is 4 cm per step.
        assert!(r.command_end_effector(&moving(0.039, 0.0)).is_ok());
        let err = r.command_end_effector(&moving(0.05, 0.0)).unwrap_err();
        assert!(err.to_string().contains("m/s"), "{err}");
        assert!(r.command_end_effector(&moving(0.0, 0.3)).is_err());
        assert_eq!(r.inner().commands.len(), 1, "a refused command must not reach the robot");
        assert_eq!(r.refusals, 2);
    }

    #[test]
    fn the_workspace_box_is_enforced() {
        let mut r = robot();
        for _ in 0..30 {
            let _ = r.command_end_effector(&moving(0.039, 0.0));
        }
        let x = r.inner().world_from_camera.translation.x;
        assert!(x <= 1.0 && x > 0.95, "stopped at the wall, x = {x}");
        assert!(r.refusals > 0);
    }

    #[test]
    fn the_e_stop_latches_until_released() {
        let estop = EStop::new();
        let limits = SafetyLimits::new(Point3::new(-1.0, -1.0, 0.0), Point3::new(1.0, 1.0, 1.5));
        let mut r = SafeRobot::new(DummyRobot::new(Isometry3::translation(0.0, 0.0, 1.0)), limits, estop.clone());
        estop.press();
        assert!(matches!(r.command_end_effector(&moving(0.01, 0.0)), Err(Error::Stopped)));
        assert!(matches!(r.home(), Err(Error::Stopped)), "homing must not clear a pressed e-stop");
        assert!(r.inner().stopped, "the robot itself was stopped");
        estop.release();
        r.home().unwrap();
        assert!(r.command_end_effector(&moving(0.01, 0.0)).is_ok());
    }
}
