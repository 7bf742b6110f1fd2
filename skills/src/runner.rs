//! The contact-anchored skill runner: anchor deprojection, tracking and freezing, the observation
//! window, the stop rule, the post-grasp motion and cancellation. Policies only map windows to
//! actions; everything else that CAP's controller does lives here.

use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use capstan_robots::{CapAction, ContactAnchor, EndEffectorCommand, Observation, Pixel, Robot, deproject_pixel_robust};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::policy::{ContactPolicy, PolicyFrame, PolicyInput};
use crate::{Result, SkillError};

/// The three contact-anchored skills.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CapTask {
    /// Grasp and lift an object.
    Pick,
    /// Open a door or drawer.
    Open,
    /// Close a door or drawer.
    Close,
}

impl CapTask {
    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            CapTask::Pick => "pick",
            CapTask::Open => "open",
            CapTask::Close => "close",
        }
    }
}

/// How the policy's gripper output becomes a command, and when it ends the skill.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum GripperRule {
    /// Command 1 above `threshold`, else 0; a 0 ends the skill (Pick: 0.7).
    Binarise {
        /// The threshold.
        threshold: f64,
    },
    /// Pass the value through, 0 below `threshold`; a value below it ends the skill
    /// (Open: 0.1, Close: 0.2).
    Continuous {
        /// The threshold.
        threshold: f64,
    },
}

impl GripperRule {
    /// The command for a policy output, and whether it ends the skill.
    pub fn apply(self, output: f64) -> (f64, bool) {
        let output = output.clamp(0.0, 1.0);
        match self {
            GripperRule::Binarise { threshold } => {
                if output > threshold {
                    (1.0, false)
                } else {
                    (0.0, true)
                }
            }
            GripperRule::Continuous { threshold } => {
                if output < threshold {
                    (0.0, true)
                } else {
                    (output, false)
                }
            }
        }
    }
}

/// The scripted motion after a grasp closes (Pick): hold while the fingers squeeze, then lift
/// straight up in the world, using the robot's own camera pose.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PostGrasp {
    /// Steps to hold closed before lifting (default 2).
    pub hold_steps: usize,
    /// Lifting steps (default 3).
    pub lift_steps: usize,
    /// Lift per step, m (default 0.04).
    pub lift_per_step_m: f64,
}

/// Configuration of one CAP skill.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CapSkillConfig {
    /// Which skill.
    pub task: CapTask,
    /// Most policy and post-grasp steps (default 80, EgoGym's horizon).
    pub horizon_steps: usize,
    /// Observation window length (default 3).
    pub window_len: usize,
    /// Depth offset added at deprojection, m (Pick 0.03, Open/Close 0).
    pub depth_offset_m: f64,
    /// Neighbourhood searched for valid depth around the contact pixel, px (default 4).
    pub depth_search_radius_px: u32,
    /// Gripper handling and stop rule.
    pub gripper_rule: GripperRule,
    /// Where the anchor freezes once the gripper closes, camera frame (default: the fingertips,
    /// 17.5 cm forward and 4 cm down).
    pub frozen_anchor_camera: [f64; 3],
    /// Motion after closing, if any.
    pub post_grasp: Option<PostGrasp>,
    /// The anchor freezes once the gripper command falls below this (the gripper is closing on
    /// something that will now move with it).
    pub freeze_below: f64,
}

impl CapSkillConfig {
    /// CAP's Pick: binarised at 0.7, +3 cm depth offset, then hold and lift.
    pub fn pick() -> Self {
        Self {
            task: CapTask::Pick,
            horizon_steps: 80,
            window_len: 3,
            depth_offset_m: 0.03,
            depth_search_radius_px: 4,
            gripper_rule: GripperRule::Binarise { threshold: 0.7 },
            frozen_anchor_camera: [0.0, 0.04, 0.175],
            post_grasp: Some(PostGrasp { hold_steps: 2, lift_steps: 3, lift_per_step_m: 0.04 }),
            freeze_below: 0.7,
        }
    }

    /// CAP's Open: continuous gripper, a value below 0.1 ends the skill, no depth offset.
    pub fn open() -> Self {
        Self {
            task: CapTask::Open,
            depth_offset_m: 0.0,
            gripper_rule: GripperRule::Continuous { threshold: 0.1 },
            post_grasp: None,
            freeze_below: 0.5,
            ..Self::pick()
        }
    }

    /// CAP's Close: continuous gripper, a value below 0.2 ends the skill, no depth offset.
    pub fn close() -> Self {
        // Close pushes with the fingers loosely round the handle (0.35): the anchor stays a world
        // point while pushing and only freezes if the gripper really closes.
        Self {
            task: CapTask::Close,
            gripper_rule: GripperRule::Continuous { threshold: 0.2 },
            freeze_below: 0.3,
            ..Self::open()
        }
    }

    /// The configuration of a task.
    pub fn for_task(task: CapTask) -> Self {
        match task {
            CapTask::Pick => Self::pick(),
            CapTask::Open => Self::open(),
            CapTask::Close => Self::close(),
        }
    }
}

/// How a skill run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum SkillStatus {
    /// The stop rule fired and any post-grasp motion finished.
    Completed,
    /// The horizon ran out first.
    HorizonReached,
    /// The run was cancelled; the robot was stopped.
    Cancelled,
}

/// The result of one skill run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SkillReport {
    /// How it ended.
    pub status: SkillStatus,
    /// Steps executed (policy and post-grasp).
    pub steps: usize,
    /// Step at which the stop rule fired.
    pub closed_at_step: Option<usize>,
    /// The anchor in the world, m.
    pub anchor_world: [f64; 3],
}

/// What happened at one step, for viewers and recorders.
#[derive(Debug)]
pub struct StepEvent<'a> {
    /// Step index.
    pub step: usize,
    /// The observation the step acted on.
    pub observation: &'a Observation,
    /// The anchor in the optical camera frame.
    pub anchor_camera: Point3<f64>,
    /// The anchor's pixel, if it projects into the image.
    pub anchor_pixel: Option<Pixel>,
    /// Whether the anchor is frozen.
    pub anchor_frozen: bool,
    /// The command sent.
    pub command: EndEffectorCommand,
    /// Whether the step came from the policy or from the scripted post-grasp motion.
    pub scripted: bool,
}

/// A flag that cancels a running skill from another thread (for example on Ctrl-C).
#[derive(Debug, Clone, Default)]
pub struct CancelToken(Arc<AtomicBool>);

impl CancelToken {
    /// A token that is not cancelled.
    pub fn new() -> Self {
        Self::default()
    }

    /// Requests cancellation.
    pub fn cancel(&self) {
        self.0.store(true, Ordering::SeqCst);
    }

    /// Whether cancellation was requested.
    pub fn is_cancelled(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }

    /// Clears a request once the work it stopped has stopped, so that the next can run (a
    /// server that stops one call and takes the next).
    pub fn reset(&self) {
        self.0.store(false, Ordering::SeqCst);
    }
}

fn anchor_pixel(obs: &Observation, p: &Point3<f64>) -> Option<Pixel> {
    obs.intrinsics.project(p).ok().filter(|px| obs.intrinsics.contains(*px))
}

/// Runs one CAP skill from `first` (the observation the contact point was chosen on) until its
/// stop rule, the horizon or cancellation.
pub fn run_cap_skill(
    robot: &mut dyn Robot,
    policy: &mut dyn ContactPolicy,
    first: Observation,
    contact: Pixel,
    config: &CapSkillConfig,
    cancel: &CancelToken,
    observer: &mut dyn FnMut(&StepEvent<'_>),
) -> Result<SkillReport> {
    policy.reset();
    let mut run = CapSkillRun::start(first, contact, config)?;
    loop {
        if let Some(report) = run.report() {
            return Ok(report.clone());
        }
        if cancel.is_cancelled() {
            robot.stop()?;
            return Ok(run.end(SkillStatus::Cancelled, run.step(), None));
        }
        let action = {
            let frames = run.window();
            policy.act(&PolicyInput::new(&frames, run.step()))?
        };
        // The run refuses a non-finite action itself; the error names the policy that made it.
        run.apply(robot, &action, cancel, observer).map_err(|e| match e {
            SkillError::NonFiniteAction { step, .. } => {
                SkillError::NonFiniteAction { policy: policy.name().to_string(), step }
            }
            e => e,
        })?;
    }
}

/// One CAP skill run a step at a time, its actions coming from outside: [`run_cap_skill`] asks
/// a policy for each, a Gymnasium environment takes them from its caller. It holds what CAP's
/// controller keeps between steps: the anchor (tracked, then frozen at the fingertips once the
/// gripper closes), the observation window and the step count, and applies the stop rule and
/// the post-grasp motion.
#[derive(Debug)]
pub struct CapSkillRun {
    config: CapSkillConfig,
    anchor: ContactAnchor,
    anchor_world: [f64; 3],
    window: VecDeque<PolicyFrame>,
    observation: Observation,
    step: usize,
    report: Option<SkillReport>,
}

impl CapSkillRun {
    /// Deprojects `contact` on `first` (the observation it was chosen on) and makes the first
    /// step's frame.
    pub fn start(first: Observation, contact: Pixel, config: &CapSkillConfig) -> Result<Self> {
        let (p0, _) = deproject_pixel_robust(
            &first.intrinsics,
            &first.depth,
            contact,
            config.depth_search_radius_px,
            config.depth_offset_m,
        )
        .map_err(|e| SkillError::BadContact(e.to_string()))?;
        let anchor = ContactAnchor::new(p0, first.world_from_camera);
        let w = anchor.point_world();
        let mut run = Self {
            config: config.clone(),
            anchor,
            anchor_world: [w.x, w.y, w.z],
            window: VecDeque::with_capacity(config.window_len.max(1)),
            observation: first,
            step: 0,
            report: None,
        };
        run.push_frame();
        if config.horizon_steps == 0 {
            run.report = Some(run.end(SkillStatus::HorizonReached, 0, None));
        }
        Ok(run)
    }

    fn end(&self, status: SkillStatus, steps: usize, closed_at_step: Option<usize>) -> SkillReport {
        SkillReport { status, steps, closed_at_step, anchor_world: self.anchor_world }
    }

    /// The frame of the current observation joins the window.
    fn push_frame(&mut self) {
        let obs = &self.observation;
        let anchor_camera = self.anchor.point_camera(&obs.world_from_camera);
        let frame = PolicyFrame {
            rgb: obs.rgb.clone(),
            depth: obs.depth.clone(),
            intrinsics: obs.intrinsics,
            gripper_aperture: obs.gripper_aperture,
            anchor_cap: capstan_robots::policy_frame::point_camera_to_cap(&anchor_camera),
            up_camera: obs.world_from_camera.rotation.inverse() * Vector3::z(),
            timestamp_s: obs.timestamp_s,
        };
        if self.window.len() == self.config.window_len.max(1) {
            self.window.pop_front();
        }
        self.window.push_back(frame);
    }

    /// Observes the robot once the run has ended on its stop rule, so that [`Self::frame`] shows
    /// the scene after the post-grasp motion (a run itself renders no frame nobody acts on).
    pub fn observe_after_end(&mut self, robot: &mut dyn Robot) -> Result<()> {
        if self.report.is_none() {
            return Err(SkillError::StillRunning);
        }
        self.observation = robot.observe()?;
        self.push_frame();
        Ok(())
    }

    /// The step the next action is for (0 first).
    pub fn step(&self) -> usize {
        self.step
    }

    /// How the run ended, once it has.
    pub fn report(&self) -> Option<&SkillReport> {
        self.report.as_ref()
    }

    /// The observation the next action acts on (after the stop rule: the last one acted on).
    pub fn observation(&self) -> &Observation {
        &self.observation
    }

    /// The current step's frame: the observation with the anchor in CAP's frame.
    pub fn frame(&self) -> &PolicyFrame {
        // `start` pushes the first frame, so the window is never empty.
        &self.window[self.window.len() - 1]
    }

    /// The policy's input window, oldest first: a short history is padded by repeating the
    /// first entry, as CAP does.
    pub fn window(&self) -> Vec<&PolicyFrame> {
        let len = self.config.window_len.max(1);
        let mut frames: Vec<&PolicyFrame> = Vec::with_capacity(len);
        for _ in self.window.len()..len {
            frames.push(&self.window[0]);
        }
        frames.extend(self.window.iter());
        frames
    }

    /// Carries out one action: the gripper rule, the command (one the arm cannot follow holds
    /// still), the anchor freezing when the gripper closes, and on the stop rule the post-grasp
    /// motion. Returns the report once the run has ended (the stop rule, the horizon, or
    /// cancellation during the post-grasp motion); an action after the end is refused.
    pub fn apply(
        &mut self,
        robot: &mut dyn Robot,
        action: &CapAction,
        cancel: &CancelToken,
        observer: &mut dyn FnMut(&StepEvent<'_>),
    ) -> Result<Option<&SkillReport>> {
        if self.report.is_some() {
            return Err(SkillError::Ended);
        }
        if !action.0.iter().all(|x| x.is_finite()) {
            return Err(SkillError::NonFiniteAction { policy: "the caller".into(), step: self.step });
        }
        let step = self.step;
        let (gripper, stop) = self.config.gripper_rule.apply(action.gripper());
        let command = EndEffectorCommand { camera_from_target_camera: action.camera_delta(), gripper };
        let anchor_camera = self.anchor.point_camera(&self.observation.world_from_camera);
        observer(&StepEvent {
            step,
            observation: &self.observation,
            anchor_camera,
            anchor_pixel: anchor_pixel(&self.observation, &anchor_camera),
            anchor_frozen: self.anchor.is_frozen(),
            command,
            scripted: false,
        });
        command_within_reach(robot, &command)?;
        if (stop || gripper < self.config.freeze_below) && !self.anchor.is_frozen() {
            self.anchor.freeze_at(Point3::from(self.config.frozen_anchor_camera));
        }
        if stop {
            let (steps, cancelled) = post_grasp(robot, &self.anchor, step + 1, &self.config, cancel, observer)?;
            let status = if cancelled { SkillStatus::Cancelled } else { SkillStatus::Completed };
            // The observation stays the one the last policy step acted on: a caller that wants
            // the scene after the lift observes it (a run does not render a frame nobody sees).
            self.step = steps;
            self.report = Some(self.end(status, steps, Some(step)));
            return Ok(self.report.as_ref());
        }
        self.observation = robot.observe()?;
        self.step = step + 1;
        if self.step == self.config.horizon_steps {
            self.report = Some(self.end(SkillStatus::HorizonReached, self.step, None));
            return Ok(self.report.as_ref());
        }
        self.push_frame();
        Ok(None)
    }
}

/// Runs the scripted post-grasp motion; returns the step count and whether it was cancelled.
fn post_grasp(
    robot: &mut dyn Robot,
    anchor: &ContactAnchor,
    mut step: usize,
    config: &CapSkillConfig,
    cancel: &CancelToken,
    observer: &mut dyn FnMut(&StepEvent<'_>),
) -> Result<(usize, bool)> {
    let Some(pg) = config.post_grasp else { return Ok((step, false)) };
    let total = pg.hold_steps + pg.lift_steps;
    for i in 0..total {
        if step >= config.horizon_steps {
            break;
        }
        if cancel.is_cancelled() {
            robot.stop()?;
            return Ok((step, true));
        }
        let obs = robot.observe()?;
        let delta = if i < pg.hold_steps {
            Isometry3::identity()
        } else {
            // World up, expressed in the current camera frame.
            let up_camera = obs.world_from_camera.rotation.inverse() * Vector3::new(0.0, 0.0, pg.lift_per_step_m);
            Isometry3::from_parts(Translation3::from(up_camera), UnitQuaternion::identity())
        };
        let command = EndEffectorCommand { camera_from_target_camera: delta, gripper: 0.0 };
        let anchor_camera = anchor.point_camera(&obs.world_from_camera);
        observer(&StepEvent {
            step,
            observation: &obs,
            anchor_camera,
            anchor_pixel: anchor_pixel(&obs, &anchor_camera),
            anchor_frozen: true,
            command,
            scripted: true,
        });
        match robot.command_end_effector(&command) {
            // The lift at its limit: what is held stays held where it got to.
            Err(capstan_robots::Error::Unreachable { .. }) => break,
            other => other?,
        }
        step += 1;
    }
    Ok((step, false))
}

/// Sends a policy's command; one the arm cannot follow (a joint at its limit) leaves the arm
/// where it is and still sets the gripper, as a real arm that saturates would, and the policy
/// sees the result at the next step. Only a hand that cannot even hold still is an error.
fn command_within_reach(robot: &mut dyn Robot, command: &EndEffectorCommand) -> Result<()> {
    match robot.command_end_effector(command) {
        Err(capstan_robots::Error::Unreachable { .. }) => {
            Ok(robot.command_end_effector(&EndEffectorCommand::hold(command.gripper))?)
        }
        other => Ok(other?),
    }
}

/// Turns a wanted relative camera pose into an action no larger than `max_step_m` and
/// `max_step_rad`, scaling translation and rotation together so the path stays straight.
pub fn clamped_action(
    camera_from_goal: &Isometry3<f64>,
    max_step_m: f64,
    max_step_rad: f64,
    gripper: f64,
) -> CapAction {
    let dist = camera_from_goal.translation.vector.norm();
    let angle = camera_from_goal.rotation.angle();
    let s = (max_step_m / dist.max(1e-12)).min(max_step_rad / angle.max(1e-12)).min(1.0);
    let step = Isometry3::from_parts(
        Translation3::from(camera_from_goal.translation.vector * s),
        UnitQuaternion::identity().slerp(&camera_from_goal.rotation, s),
    );
    CapAction::from_camera_delta(&step, gripper)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gripper_rules_follow_cap() {
        let pick = GripperRule::Binarise { threshold: 0.7 };
        assert_eq!(pick.apply(0.71), (1.0, false));
        assert_eq!(pick.apply(0.7), (0.0, true));
        let open = GripperRule::Continuous { threshold: 0.1 };
        assert_eq!(open.apply(0.5), (0.5, false));
        assert_eq!(open.apply(0.05), (0.0, true));
        assert_eq!(open.apply(7.0), (1.0, false));
    }

    #[test]
    fn clamped_action_respects_limits_and_direction() {
        let goal = Isometry3::new(Vector3::new(0.3, 0.0, 0.4), Vector3::new(0.0, 0.5, 0.0));
        let a = clamped_action(&goal, 0.05, 0.3, 1.0);
        let d = a.camera_delta();
        assert!(d.translation.vector.norm() <= 0.05 + 1e-9);
        assert!(d.rotation.angle() <= 0.3 + 1e-9);
        assert!(d.translation.vector.normalize().dot(&goal.translation.vector.normalize()) > 0.999);
        // A small goal is reached in one step.
        let near = Isometry3::translation(0.01, 0.0, 0.0);
        let b = clamped_action(&near, 0.05, 0.3, 1.0).camera_delta();
        assert!((b.translation.vector - near.translation.vector).norm() < 1e-9);
    }
}
