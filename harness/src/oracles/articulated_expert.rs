//! Privileged experts for Open and Close: they read the target's joint and handle from ground
//! truth, grasp (Open) or straddle (Close) the handle, and move it along its joint's path.

use capstan_robots::CapAction;
use capstan_sim::truth::{ArticulationJoint, FrameArticulation, FrameTruth, TruthHandle};
use capstan_skills::grasp::{GraspPhase, GraspSequence, TCP_CAMERA, tcp_clamped_action, top_down_camera_pose};
use capstan_skills::{CLOSE_PUSH_COMMAND, ContactPolicy, OPEN_HOLD_COMMAND, PolicyInput, Result, SkillError};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

use super::pick_expert::frame_for;
/// Steps spent squeezing before pulling.
const SQUEEZE_STEPS: usize = 2;
/// Door rotation per pulling step, rad.
const HINGE_STEP_RAD: f64 = 0.09;
/// Drawer travel per pulling step, m.
const SLIDE_STEP_M: f64 = 0.04;
/// Open stops pulling at this fraction, comfortably past the success threshold.
const OPEN_TARGET_FRACTION: f64 = 0.75;
/// Close stops pushing at this fraction.
const CLOSE_TARGET_FRACTION: f64 = 0.01;
/// How far past the handle centre the grasp point presses when pushing, m (the fingertips then
/// reach the front).
const PUSH_DEPTH_M: f64 = 0.025;
/// Distance from the handle at which a hold counts as lost, m.
const LOST_HANDLE_M: f64 = 0.035;

fn target<'a>(view: &'a FrameTruth, name: &str) -> Result<&'a FrameArticulation> {
    view.target_id.and_then(|id| view.articulation(id)).ok_or_else(|| SkillError::Policy {
        policy: name.into(),
        reason: "the scene has no target door or drawer".into(),
    })
}

/// The camera pose that puts the grasp point on the handle's grip centre, looking into the front
/// and closing the fingers across the grip.
fn handle_grasp_pose(art: &FrameArticulation, camera_x_world: &Vector3<f64>, depth_m: f64) -> Isometry3<f64> {
    let r = art.world_from_handle.rotation;
    let into = r * Vector3::y();
    let closing = r * art.handle_closing_axis_part;
    let grip = Point3::from(art.world_from_handle.translation.vector) + into * depth_m;
    top_down_camera_pose(&grip, &(-into), &closing, camera_x_world)
}

/// The rigid motion (world) that moves the part by `amount` along its joint: radians about the
/// hinge or metres along the slide, positive opening.
fn joint_motion(joint: &ArticulationJoint, amount: f64) -> Isometry3<f64> {
    match *joint {
        ArticulationJoint::Revolute { hinge_point_world, axis_world } => {
            let rot = UnitQuaternion::from_scaled_axis(axis_world * amount);
            Isometry3::from_parts(Translation3::from(hinge_point_world.coords), rot)
                * Isometry3::from_parts(Translation3::from(-hinge_point_world.coords), UnitQuaternion::identity())
        }
        ArticulationJoint::Prismatic { axis_world } => {
            Isometry3::from_parts(Translation3::from(axis_world * amount), UnitQuaternion::identity())
        }
    }
}

fn step_amount(art: &FrameArticulation, towards_fraction: f64) -> f64 {
    let remaining = (towards_fraction - art.fraction) * art.range;
    let cap = match art.joint {
        ArticulationJoint::Revolute { .. } => HINGE_STEP_RAD,
        ArticulationJoint::Prismatic { .. } => SLIDE_STEP_M,
    };
    remaining.clamp(-cap, cap)
}

fn tcp_distance_to_handle(view: &FrameTruth, art: &FrameArticulation) -> f64 {
    let tcp = view.world_from_camera * Point3::from(TCP_CAMERA);
    (tcp - Point3::from(art.world_from_handle.translation.vector)).norm()
}

/// Which way an articulated expert moves the part.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Direction {
    Open,
    Close,
}

/// The privileged Open or Close expert.
#[derive(Debug)]
pub struct ArticulatedExpert {
    truth: TruthHandle,
    direction: Direction,
    sequence: GraspSequence,
    closed_steps: usize,
}

impl ArticulatedExpert {
    /// An expert that opens, reading the simulator `truth` reads.
    pub fn open(truth: TruthHandle) -> Self {
        Self { truth, direction: Direction::Open, sequence: Self::sequence(Direction::Open), closed_steps: 0 }
    }

    /// An expert that closes, reading the simulator `truth` reads.
    pub fn close(truth: TruthHandle) -> Self {
        Self { truth, direction: Direction::Close, sequence: Self::sequence(Direction::Close), closed_steps: 0 }
    }

    fn sequence(direction: Direction) -> GraspSequence {
        GraspSequence::default().closing_to(match direction {
            Direction::Open => OPEN_HOLD_COMMAND,
            Direction::Close => CLOSE_PUSH_COMMAND,
        })
    }

    fn hold(&self) -> f64 {
        match self.direction {
            Direction::Open => OPEN_HOLD_COMMAND,
            Direction::Close => CLOSE_PUSH_COMMAND,
        }
    }
}

impl ContactPolicy for ArticulatedExpert {
    fn name(&self) -> &str {
        match self.direction {
            Direction::Open => "open-expert",
            Direction::Close => "close-expert",
        }
    }

    fn reset(&mut self) {
        self.sequence = Self::sequence(self.direction);
        self.closed_steps = 0;
    }

    fn act(&mut self, input: &PolicyInput<'_>) -> Result<CapAction> {
        let view = frame_for(&self.truth, input, self.name())?;
        let art = target(&view, self.name())?.clone();
        let wfc = view.world_from_camera;
        let camera_x = wfc.rotation * Vector3::x();
        let done = match self.direction {
            Direction::Open => art.fraction >= OPEN_TARGET_FRACTION,
            Direction::Close => art.fraction <= CLOSE_TARGET_FRACTION,
        };
        if done && self.closed_steps > 0 {
            return Ok(CapAction::from_camera_delta(&Isometry3::identity(), 0.0));
        }
        if self.sequence.phase() == GraspPhase::Close {
            // Holding (Open) or straddling (Close): lost it? Start over.
            if self.closed_steps > SQUEEZE_STEPS && tcp_distance_to_handle(&view, &art) > LOST_HANDLE_M + PUSH_DEPTH_M {
                self.reset();
            } else {
                self.closed_steps += 1;
                if self.closed_steps <= SQUEEZE_STEPS && self.direction == Direction::Open {
                    return Ok(CapAction::from_camera_delta(&Isometry3::identity(), self.hold()));
                }
                let (towards, depth) = match self.direction {
                    Direction::Open => (1.0, 0.0),
                    Direction::Close => (0.0, PUSH_DEPTH_M),
                };
                let amount = step_amount(&art, towards);
                // Holding (Open), move the gripper as it is along the joint's path, so that it
                // does not fight its own grip; pushing (Close), keep the fingers square on the
                // handle, which they only straddle.
                let from = match self.direction {
                    Direction::Open => wfc,
                    Direction::Close => handle_grasp_pose(&art, &camera_x, depth),
                };
                let goal = joint_motion(&art.joint, amount) * from;
                return Ok(tcp_clamped_action(&(wfc.inverse() * goal), self.hold()));
            }
        }
        let grasp = handle_grasp_pose(&art, &camera_x, 0.0);
        let back = grasp.rotation * Vector3::new(0.0, 0.0, -0.08);
        let pre = Isometry3::from_parts(Translation3::from(grasp.translation.vector + back), grasp.rotation);
        let (action, _) = self.sequence.next(&(wfc.inverse() * pre), &(wfc.inverse() * grasp));
        Ok(action)
    }
}
