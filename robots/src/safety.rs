//! Safety as a wrapper around any robot: a workspace box for the camera, Cartesian speed limits
//! per step, and an e-stop that latches. Commands that would break a limit are refused with a
//! typed error, never clamped silently; the robot is left where it was. A command faster than the
//! speed caps is either refused or, as the authors' xArm controller does, carried out at the capped
//! speed: in equal sub-steps that take longer than one step ([`OverSpeed`]).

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
    /// What a command faster than the caps gets (default: refused).
    pub over_speed: OverSpeed,
}

/// What [`SafeRobot`] does with a command that would move faster than its caps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum OverSpeed {
    /// Refuse it with [`Error::InvalidCommand`]; the robot stays where it was.
    #[default]
    Refuse,
    /// Carry it out at the capped speed: in the fewest equal sub-steps (along the same path) that
    /// keep within the caps, each one step long. The target is reached, later.
    SlowDown,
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
            over_speed: OverSpeed::Refuse,
        }
    }

    /// Speed caps alone, no workspace box (an arm whose IK bounds its reach), with `over_speed`.
    pub fn speed_caps(max_speed_m_per_s: f64, max_turn_rad_per_s: f64, over_speed: OverSpeed) -> Self {
        let far = Point3::new(f64::INFINITY, f64::INFINITY, f64::INFINITY);
        Self { max_speed_m_per_s, max_turn_rad_per_s, over_speed, ..Self::new(-far, far) }
    }

    /// Sub-steps a motion of `camera_from_target_camera` needs to keep within the caps (1 when it
    /// already does).
    pub fn substeps(&self, camera_from_target_camera: &nalgebra::Isometry3<f64>) -> usize {
        let along =
            camera_from_target_camera.translation.vector.norm() / (self.max_speed_m_per_s * self.step_duration_s);
        let turn = camera_from_target_camera.rotation.angle() / (self.max_turn_rad_per_s * self.step_duration_s);
        // Rounding off what is within the cap to a part per million keeps an exact-cap step whole.
        let needed = along.max(turn) - 1e-6;
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
        let n = needed.ceil().max(1.0) as usize;
        n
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
    /// Commands carried out slower than asked ([`OverSpeed::SlowDown`]), for logs.
    pub slowed: u64,
}

impl<R: Observe + EndEffector + Gripper + Home + Stop> SafeRobot<R> {
    /// Wraps `inner`.
    pub fn new(inner: R, limits: SafetyLimits, estop: EStop) -> Self {
        Self { inner, limits, estop, refusals: 0, slowed: 0 }
    }

    /// The wrapped robot.
    pub fn inner(&self) -> &R {
        &self.inner
    }

    /// The wrapped robot, mutably (a simulator's own settings; commands go through the wrapper).
    pub fn inner_mut(&mut self) -> &mut R {
        &mut self.inner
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
        if l.over_speed == OverSpeed::Refuse {
            let speed = d.translation.vector.norm() / l.step_duration_s;
            if speed > l.max_speed_m_per_s + 1e-12 {
                return Err(self.refuse(format!("{:.3} m/s exceeds the {:.3} m/s limit", speed, l.max_speed_m_per_s)));
            }
            let turn = d.rotation.angle() / l.step_duration_s;
            if turn > l.max_turn_rad_per_s + 1e-12 {
                return Err(
                    self.refuse(format!("{:.3} rad/s exceeds the {:.3} rad/s limit", turn, l.max_turn_rad_per_s))
                );
            }
        }
        let (lo, hi) = (l.workspace_min_m.coords, l.workspace_max_m.coords);
        if lo.iter().chain(hi.iter()).all(|v| v.is_infinite()) {
            // No box: nothing to look up.
            return Ok(());
        }
        let now = self.inner.observe()?.world_from_camera;
        let next = (now * d).translation.vector;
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
        let n = self.limits.substeps(&command.camera_from_target_camera);
        if n == 1 || self.limits.over_speed == OverSpeed::Refuse {
            return self.inner.command_end_effector(command);
        }
        // The same straight path in n equal parts, each relative to where the last one ended.
        self.slowed += 1;
        let whole = command.camera_from_target_camera;
        let part = |k: usize| {
            #[allow(clippy::cast_precision_loss)]
            let s = k as f64 / n as f64;
            nalgebra::Isometry3::identity().lerp_slerp(&whole, s)
        };
        for k in 1..=n {
            if self.estop.is_pressed() {
                self.inner.stop()?;
                return Err(Error::Stopped);
            }
            let step = part(k - 1).inverse() * part(k);
            self.inner.command_end_effector(&EndEffectorCommand { camera_from_target_camera: step, ..*command })?;
        }
        Ok(())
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
    fn slowing_down_reaches_the_target_in_steps_within_the_caps() {
        let limits = SafetyLimits::speed_caps(0.15, 45f64.to_radians(), OverSpeed::SlowDown);
        let start = Isometry3::translation(0.0, 0.0, 1.0);
        let mut r = SafeRobot::new(DummyRobot::new(start), limits, EStop::new());
        // 9 cm and 0.3 rad at once: 3 sub-steps by distance (4 cm each at most), 2 by turn.
        let command = moving(0.09, 0.3);
        r.command_end_effector(&command).unwrap();
        let sent = &r.inner().commands;
        assert_eq!(sent.len(), 3);
        for c in sent {
            assert!(c.camera_from_target_camera.translation.vector.norm() <= 0.04 + 1e-12);
            assert!(c.camera_from_target_camera.rotation.angle() <= 45f64.to_radians() * 8.0 / 30.0 + 1e-12);
        }
        let reached = r.inner().world_from_camera;
        let wanted = start * command.camera_from_target_camera;
        assert!((reached.translation.vector - wanted.translation.vector).norm() < 1e-12);
        assert!(reached.rotation.angle_to(&wanted.rotation) < 1e-12);
        assert_eq!((r.slowed, r.refusals), (1, 0));
        // A step within the caps goes as it is.
        r.command_end_effector(&moving(0.02, 0.0)).unwrap();
        assert_eq!((r.inner().commands.len(), r.slowed), (4, 1));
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
