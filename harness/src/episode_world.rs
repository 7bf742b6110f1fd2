//! Where an evaluation episode runs: the simulator in this process, or a simulator served by a
//! robot server over the bridge. The episode loop (point, run the skill, verify, retry) is the
//! same for both; only this seam differs. The policy and pointer never see more than an
//! observation; the world's truth handle scores the episode and feeds the oracles.

use capstan_robots::Robot;
use capstan_robots::safety::{EStop, OverSpeed, SafeRobot, SafetyLimits};
use capstan_sim::arm::ArmMountedRobot;
use capstan_sim::articulated::{
    ArticulatedFacts, ArticulatedSceneConfig, ArticulatedTask, articulated_facts, articulated_reward,
};
use capstan_sim::furniture::PartFilter;
use capstan_sim::truth::TruthHandle;
use capstan_sim::{
    PickFacts, PickSceneConfig, SimParams, SimRobot, articulated_task, pick_facts, pick_reward, pick_task,
};
use capstan_skills::CapTask;
use serde::{Deserialize, Serialize};
#[cfg(any(feature = "zenoh", test))]
use serde_json::{Value, json};

use crate::{HarnessError, Result};

/// One episode to set up: the task, its seed, and the scene's knobs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeSpec {
    /// The skill.
    pub task: CapTask,
    /// The episode's seed (already derived from the run's seed and the episode index).
    pub seed: u64,
    /// Fewest distractors.
    pub distractors_min: usize,
    /// Most distractors.
    pub distractors_max: usize,
    /// Open/Close: doors, drawers or both.
    pub part_filter: PartFilter,
    /// Open/Close: probability that the task is already done at the start.
    pub already_done_probability: f64,
}

impl EpisodeSpec {
    /// The Pick scene's configuration.
    pub fn pick_scene(&self) -> PickSceneConfig {
        PickSceneConfig {
            distractors_min: self.distractors_min,
            distractors_max: self.distractors_max,
            ..PickSceneConfig::default()
        }
    }

    /// The Open or Close scene's configuration.
    pub fn articulated_scene(&self, task: ArticulatedTask) -> ArticulatedSceneConfig {
        ArticulatedSceneConfig {
            filter: self.part_filter,
            distractors_min: self.distractors_min,
            distractors_max: self.distractors_max,
            already_done_probability: self.already_done_probability,
            ..ArticulatedSceneConfig::new(task)
        }
    }
}

/// What the episode loop needs to know of the scene it got.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct EpisodeScene {
    /// What the pointer is asked for (an object, or a door's or drawer's handle).
    pub pointing_target: String,
    /// What the task is about (the object, or the door or drawer).
    pub target: String,
    /// The target's id in the ground truth.
    pub target_id: u16,
    /// Distractors in the scene.
    pub distractors: usize,
}

/// The ground truth at an episode's end, for its classification.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum EpisodeFacts {
    /// A Pick episode's.
    Pick(PickFacts),
    /// An Open or Close episode's.
    Articulated(ArticulatedFacts),
}

impl EpisodeFacts {
    /// Pick: the target's largest lift, m.
    pub fn max_lift_m(&self) -> Option<f64> {
        match self {
            EpisodeFacts::Pick(f) => Some(f.target_max_lift_m),
            EpisodeFacts::Articulated(_) => None,
        }
    }

    /// Open/Close: the opening at the start, fraction of the range.
    pub fn initial_fraction(&self) -> Option<f64> {
        match self {
            EpisodeFacts::Pick(_) => None,
            EpisodeFacts::Articulated(f) => Some(f.initial_fraction),
        }
    }

    /// Open/Close: the opening now.
    pub fn final_fraction(&self) -> Option<f64> {
        match self {
            EpisodeFacts::Pick(_) => None,
            EpisodeFacts::Articulated(f) => Some(f.final_fraction),
        }
    }

    /// Open/Close: `door` or `drawer`.
    pub fn kind(&self) -> Option<&'static str> {
        match self {
            EpisodeFacts::Pick(_) => None,
            EpisodeFacts::Articulated(f) => Some(f.kind),
        }
    }
}

/// Where the simulator spent its time in an episode.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct WorldTiming {
    /// Wall time in physics, s.
    pub physics_s: f64,
    /// Wall time rendering, s.
    pub render_s: f64,
    /// Frames rendered.
    pub frames: u64,
    /// Physics steps taken.
    pub physics_steps: u64,
}

/// One episode's world: the robot in it, and the simulator's ground truth.
pub trait EpisodeWorld {
    /// The robot.
    fn robot(&mut self) -> &mut dyn Robot;
    /// The simulator's ground truth, for the scorer and the oracles.
    fn truth(&self) -> &TruthHandle;
    /// Moves the home pose (retries start from a perturbed pose).
    fn set_home_offset(&mut self, sideways_m: f64, up_m: f64) -> Result<()>;
    /// The facts the outcome is classified from.
    fn facts(&mut self) -> Result<EpisodeFacts>;
    /// Where the simulator spent its time.
    fn timing(&mut self) -> Result<WorldTiming>;
    /// The robot waits while the client thinks (a model call): a remote robot's watchdog then
    /// stands down. Nothing to do in process.
    fn rest(&mut self) {}
}

/// An arm the simulated gripper goes on.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ArmChoice {
    /// A built-in arm's name (`fr3`, `xarm6`, `ur3e`).
    pub name: String,
    /// Whether the arm keeps to its embodiment's speed caps (150 mm/s and 45 deg/s): a faster
    /// step is then carried out at the capped speed, in sub-steps, as the authors' xArm controller
    /// does.
    pub speed_caps: bool,
}

/// The simulated gripper, floating (EgoGym's CAP gripper) or on an arm behind its speed caps.
#[derive(Debug)]
enum LocalRobot {
    Floating(Box<SimRobot>),
    Arm(Box<SafeRobot<ArmMountedRobot>>),
}

/// The simulator in this process.
#[derive(Debug)]
pub struct LocalWorld {
    robot: LocalRobot,
    task: CapTask,
    scene: EpisodeScene,
    truth: TruthHandle,
}

impl LocalWorld {
    fn sim(&self) -> &SimRobot {
        match &self.robot {
            LocalRobot::Floating(r) => r,
            LocalRobot::Arm(a) => a.inner().sim(),
        }
    }

    /// Builds the episode's scene in process, the gripper floating or mounted on `arm`.
    pub fn start_on(spec: &EpisodeSpec, params: SimParams, arm: Option<&ArmChoice>) -> Result<(EpisodeScene, Self)> {
        let (scene, mut world) = Self::start(spec, params)?;
        if let Some(arm) = arm {
            let LocalRobot::Floating(sim) = world.robot else { unreachable!("start builds a floating gripper") };
            let embodiment = capstan_robots::embodiment::Embodiment::builtin(&arm.name)?;
            let (speed, turn) = if arm.speed_caps {
                (embodiment.max_speed_m_per_s, embodiment.max_turn_rad_per_s)
            } else {
                (f64::INFINITY, f64::INFINITY)
            };
            let limits = SafetyLimits::speed_caps(speed, turn, OverSpeed::SlowDown);
            let mounted = ArmMountedRobot::new(*sim, embodiment)?;
            world.robot = LocalRobot::Arm(Box::new(SafeRobot::new(mounted, limits, EStop::new())));
        }
        Ok((scene, world))
    }

    /// Builds the episode's scene in process.
    pub fn start(spec: &EpisodeSpec, params: SimParams) -> Result<(EpisodeScene, Self)> {
        let (scene, robot) = match spec.task {
            CapTask::Pick => {
                let (scene, robot) = pick_task(spec.seed, &spec.pick_scene(), params)?;
                let t = scene.target();
                let s = EpisodeScene {
                    pointing_target: t.name.clone(),
                    target: t.name.clone(),
                    target_id: t.id,
                    distractors: scene.num_distractors(),
                };
                (s, robot)
            }
            CapTask::Open | CapTask::Close => {
                let (scene, robot) =
                    articulated_task(spec.seed, &spec.articulated_scene(articulated_of(spec.task)), params)?;
                let part = scene.target();
                let s = EpisodeScene {
                    pointing_target: part.handle_name(),
                    target: part.name.clone(),
                    target_id: part.id,
                    distractors: scene.objects.len(),
                };
                (s, robot)
            }
        };
        let mut robot = robot;
        let truth = robot.truth_handle();
        Ok((scene.clone(), Self { robot: LocalRobot::Floating(Box::new(robot)), task: spec.task, scene, truth }))
    }
}

impl LocalWorld {
    /// The paper's dense reward now: Pick, the target's lift from where it settled (m); Open,
    /// the fraction opened; Close, the residual to closed.
    pub fn reward(&self) -> Result<f64> {
        let world = self.sim().world();
        Ok(match self.task {
            CapTask::Pick => pick_reward(world, self.scene.target_id),
            CapTask::Open | CapTask::Close => articulated_reward(articulated_of(self.task), &self.part_facts()?),
        })
    }

    /// The target door's or drawer's facts now.
    fn part_facts(&self) -> Result<ArticulatedFacts> {
        articulated_facts(self.sim().world(), &self.scene.target)
            .ok_or_else(|| HarnessError::InvalidConfig(format!("the scene lost its target {:?}", self.scene.target)))
    }
}

/// The simulator's articulated task for an Open or Close (Pick has none; it is taken as Close).
fn articulated_of(task: CapTask) -> ArticulatedTask {
    if task == CapTask::Open { ArticulatedTask::Open } else { ArticulatedTask::Close }
}

impl EpisodeWorld for LocalWorld {
    fn robot(&mut self) -> &mut dyn Robot {
        match &mut self.robot {
            LocalRobot::Floating(r) => r.as_mut(),
            LocalRobot::Arm(a) => a.as_mut(),
        }
    }

    fn truth(&self) -> &TruthHandle {
        &self.truth
    }

    fn set_home_offset(&mut self, sideways_m: f64, up_m: f64) -> Result<()> {
        match &mut self.robot {
            LocalRobot::Floating(r) => r.set_home_offset(sideways_m, up_m),
            LocalRobot::Arm(a) => a.inner_mut().sim_mut().set_home_offset(sideways_m, up_m),
        }
        Ok(())
    }

    fn facts(&mut self) -> Result<EpisodeFacts> {
        let world = self.sim().world();
        Ok(match self.task {
            CapTask::Pick => EpisodeFacts::Pick(pick_facts(world, self.scene.target_id)),
            CapTask::Open | CapTask::Close => EpisodeFacts::Articulated(self.part_facts()?),
        })
    }

    fn timing(&mut self) -> Result<WorldTiming> {
        let world = self.sim().world();
        let t = world.timing();
        Ok(WorldTiming {
            physics_s: t.physics.as_secs_f64(),
            render_s: t.render.as_secs_f64(),
            frames: t.frames,
            physics_steps: world.physics_steps(),
        })
    }
}

/// Facts as they cross the bridge.
#[cfg(any(feature = "zenoh", test))]
fn facts_json(f: &EpisodeFacts) -> Value {
    match f {
        EpisodeFacts::Pick(p) => json!({"pick": p}),
        EpisodeFacts::Articulated(a) => json!({"articulated": a}),
    }
}

#[cfg(any(feature = "zenoh", test))]
fn facts_from_json(v: &Value) -> Result<EpisodeFacts> {
    let bad = |why: &str| HarnessError::InvalidConfig(format!("the robot server sent unreadable facts ({why}): {v}"));
    if let Some(p) = v.get("pick") {
        return Ok(EpisodeFacts::Pick(serde_json::from_value(p.clone()).map_err(|e| bad(&e.to_string()))?));
    }
    let a = v.get("articulated").ok_or_else(|| bad("neither pick nor articulated"))?;
    let number = |k: &str| a[k].as_f64().ok_or_else(|| bad(k));
    let flag = |k: &str| a[k].as_bool().ok_or_else(|| bad(k));
    Ok(EpisodeFacts::Articulated(ArticulatedFacts {
        initial_fraction: number("initial_fraction")?,
        final_fraction: number("final_fraction")?,
        max_fraction: number("max_fraction")?,
        min_fraction: number("min_fraction")?,
        touched_handle: flag("touched_handle")?,
        touched_front: flag("touched_front")?,
        touched_other: flag("touched_other")?,
        kind: match a["kind"].as_str() {
            Some("door") => "door",
            Some("drawer") => "drawer",
            _ => return Err(bad("kind")),
        },
        hinge_side: serde_json::from_value(a["hinge_side"].clone()).map_err(|e| bad(&e.to_string()))?,
    }))
}

/// A robot server's backend that serves the simulator: episode by episode for evaluations (a
/// client resets it to an [`EpisodeSpec`] with `ext reset`, then `home_offset`, and asks for
/// its score with `facts` and `timing`), or a mission scene with the Stretch in it (`ext
/// mission_reset`, answered with the robot's map, then `proprio` and `reaches`). Either way `frame_truth` and
/// `scene_truth` answer the simulator's ground truth, for the client's scorer and oracles (over
/// a second, bystander connection: see [`RemoteTruth`]).
#[cfg(feature = "zenoh")]
#[derive(Debug, Default)]
pub struct SimBackend {
    params: SimParams,
    served: Option<ServedWorld>,
}

/// What a [`SimBackend`] serves now.
#[cfg(feature = "zenoh")]
#[derive(Debug)]
enum ServedWorld {
    Episode(LocalWorld),
    Mission(Box<crate::mission_world::LocalMission>),
}

#[cfg(feature = "zenoh")]
impl SimBackend {
    /// A backend with no episode yet.
    pub fn new(params: SimParams) -> Self {
        Self { params, served: None }
    }

    fn world(&mut self) -> capstan_robots::Result<&mut LocalWorld> {
        match self.served.as_mut() {
            Some(ServedWorld::Episode(w)) => Ok(w),
            _ => Err(capstan_robots::Error::Backend("no episode yet: send `ext reset` first".into())),
        }
    }

    fn mission(&mut self) -> capstan_robots::Result<&mut crate::mission_world::LocalMission> {
        match self.served.as_mut() {
            Some(ServedWorld::Mission(m)) => Ok(m),
            _ => Err(capstan_robots::Error::Backend("no mission scene yet: send `ext mission_reset` first".into())),
        }
    }

    fn truth(&self) -> capstan_robots::Result<&TruthHandle> {
        match self.served.as_ref() {
            Some(ServedWorld::Episode(w)) => Ok(&w.truth),
            Some(ServedWorld::Mission(m)) => Ok(m.truth()),
            None => Err(capstan_robots::Error::Backend("no episode or mission scene yet".into())),
        }
    }
}

#[cfg(feature = "zenoh")]
fn backend_error(e: HarnessError) -> capstan_robots::Error {
    capstan_robots::Error::Backend(e.to_string())
}

#[cfg(feature = "zenoh")]
impl capstan_robots::bridge::BridgeBackend for SimBackend {
    fn robot(&mut self) -> capstan_robots::Result<&mut dyn Robot> {
        use capstan_agent::mission_world::MissionWorld;
        match self.served.as_mut() {
            Some(ServedWorld::Mission(m)) => Ok(m.robot()),
            Some(ServedWorld::Episode(w)) => Ok(w.robot()),
            None => Err(capstan_robots::Error::Backend(
                "no episode or mission scene yet: send `ext reset` or `ext mission_reset` first".into(),
            )),
        }
    }

    fn mobile(&mut self) -> capstan_robots::Result<&mut dyn capstan_robots::MobileManipulator> {
        use capstan_agent::mission_world::MissionWorld;
        Ok(self.mission()?.robot())
    }

    fn extension(&mut self, name: &str, body: &Value) -> capstan_robots::Result<Value> {
        match name {
            "reset" => {
                let spec: EpisodeSpec = serde_json::from_value(body.clone())
                    .map_err(|e| capstan_robots::Error::Protocol(format!("bad episode spec: {e}")))?;
                let (scene, world) = LocalWorld::start(&spec, self.params.clone()).map_err(backend_error)?;
                self.served = Some(ServedWorld::Episode(world));
                Ok(json!(scene))
            }
            "mission_reset" => {
                let spec: crate::mission_world::MissionSpec = serde_json::from_value(body.clone())
                    .map_err(|e| capstan_robots::Error::Protocol(format!("bad mission spec: {e}")))?;
                let (world, map) = spec.build(self.params.clone()).map_err(backend_error)?;
                self.served = Some(ServedWorld::Mission(Box::new(world)));
                // The robot's map, as a robot's own server would hold it.
                Ok(json!(map))
            }
            "home_offset" => {
                let (side, up) = (body["sideways_m"].as_f64(), body["up_m"].as_f64());
                let (Some(side), Some(up)) = (side, up) else {
                    return Err(capstan_robots::Error::Protocol("home_offset needs sideways_m and up_m".into()));
                };
                self.world()?.set_home_offset(side, up).map_err(backend_error)?;
                Ok(Value::Null)
            }
            "frame_truth" => {
                let frame = self.truth()?.latest_frame().map_err(|e| capstan_robots::Error::Backend(e.to_string()))?;
                Ok(json!(*frame))
            }
            "scene_truth" => {
                Ok(json!(self.truth()?.scene().map_err(|e| capstan_robots::Error::Backend(e.to_string()))?))
            }
            "facts" => Ok(facts_json(&self.world()?.facts().map_err(backend_error)?)),
            "timing" => Ok(json!(self.world()?.timing().map_err(backend_error)?)),
            other => {
                let mission = self.mission().map_err(|_| {
                    capstan_robots::Error::Backend(format!("the simulator backend has no request {other:?} here"))
                })?;
                crate::mission_world::serve_mission_request(mission, other, body).unwrap_or_else(|| {
                    Err(capstan_robots::Error::Backend(format!("the simulator backend has no request {other:?}")))
                })
            }
        }
    }

    fn replaces_robot(&self, name: &str) -> bool {
        name == "reset" || name == "mission_reset"
    }

    fn simulated(&self) -> bool {
        true
    }
}

/// A robot server's answer read as `T`; `what` names it in the error.
#[cfg(feature = "zenoh")]
pub(crate) fn from_server<T: serde::de::DeserializeOwned>(what: &str, v: Value) -> Result<T> {
    serde_json::from_value(v.clone())
        .map_err(|e| HarnessError::InvalidConfig(format!("the robot server sent unreadable {what} ({e}): {v}")))
}

/// The ground truth of a simulator behind a robot server, asked for over a bystander
/// connection of the host's (`ext frame_truth`, `scene_truth`), so that the robot's own
/// connection carries only what a robot's would.
#[cfg(feature = "zenoh")]
#[derive(Debug)]
pub struct RemoteTruth {
    host: std::sync::Arc<crate::eval::RemoteHost>,
}

#[cfg(feature = "zenoh")]
impl RemoteTruth {
    /// The truth of the simulator `host` serves.
    pub fn handle(host: std::sync::Arc<crate::eval::RemoteHost>) -> TruthHandle {
        TruthHandle::new(Self { host })
    }

    fn ask<T: serde::de::DeserializeOwned>(&mut self, name: &str) -> capstan_sim::Result<T> {
        let failed = |e: String| capstan_sim::Error::Truth(format!("the robot server's {name}: {e}"));
        // A server gone is told apart from a bad answer: it ends the run, keeping what finished.
        let robot_failed = |e: capstan_robots::Error| match e {
            capstan_robots::Error::Link(_) => {
                capstan_sim::Error::TruthLinkLost(format!("the robot server's {name}: {e}"))
            }
            other => failed(other.to_string()),
        };
        let mut link = self.host.take_truth_link().map_err(robot_failed)?;
        let answer = link.extension(name, Value::Null);
        self.host.put_truth_link(link);
        serde_json::from_value(answer.map_err(robot_failed)?).map_err(|e| failed(e.to_string()))
    }
}

#[cfg(feature = "zenoh")]
impl capstan_sim::truth::TruthSource for RemoteTruth {
    fn latest_frame(&mut self) -> capstan_sim::Result<std::sync::Arc<capstan_sim::truth::FrameTruth>> {
        self.ask("frame_truth").map(std::sync::Arc::new)
    }

    fn scene(&mut self) -> capstan_sim::Result<capstan_sim::truth::SceneTruth> {
        self.ask("scene_truth")
    }
}

/// The simulator behind a robot server.
#[cfg(feature = "zenoh")]
#[derive(Debug)]
pub struct RemoteWorld {
    robot: capstan_robots::bridge::RemoteRobot,
    truth: TruthHandle,
}

#[cfg(feature = "zenoh")]
impl RemoteWorld {
    /// Resets the server's simulator to `spec` over `robot`'s connection; its truth is asked of
    /// `host`.
    pub fn start(
        mut robot: capstan_robots::bridge::RemoteRobot,
        host: std::sync::Arc<crate::eval::RemoteHost>,
        spec: &EpisodeSpec,
    ) -> Result<(EpisodeScene, Self)> {
        let scene = from_server("scene", robot.extension("reset", json!(spec))?)?;
        Ok((scene, Self { robot, truth: RemoteTruth::handle(host) }))
    }

    /// The connection, for the next episode.
    pub fn into_robot(self) -> capstan_robots::bridge::RemoteRobot {
        self.robot
    }
}

#[cfg(feature = "zenoh")]
impl EpisodeWorld for RemoteWorld {
    fn robot(&mut self) -> &mut dyn Robot {
        &mut self.robot
    }

    fn truth(&self) -> &TruthHandle {
        &self.truth
    }

    fn set_home_offset(&mut self, sideways_m: f64, up_m: f64) -> Result<()> {
        self.robot.extension("home_offset", json!({"sideways_m": sideways_m, "up_m": up_m}))?;
        Ok(())
    }

    fn facts(&mut self) -> Result<EpisodeFacts> {
        facts_from_json(&self.robot.extension("facts", Value::Null)?)
    }

    fn rest(&mut self) {
        // A failed rest shows at the next motion, as any link failure does.
        let _ = self.robot.rest();
    }

    fn timing(&mut self) -> Result<WorldTiming> {
        from_server("timing", self.robot.extension("timing", Value::Null)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn articulated_facts_cross_the_wire_unchanged() {
        let f = ArticulatedFacts {
            initial_fraction: 0.1,
            final_fraction: 0.75,
            max_fraction: 0.8,
            min_fraction: 0.05,
            touched_handle: true,
            touched_front: false,
            touched_other: true,
            kind: "door",
            hinge_side: Some(capstan_sim::furniture::HingeSide::Left),
        };
        let back =
            facts_from_json(&serde_json::from_str(&facts_json(&EpisodeFacts::Articulated(f)).to_string()).unwrap());
        assert_eq!(back.unwrap(), EpisodeFacts::Articulated(f));
        assert!(facts_from_json(&json!({"articulated": {"kind": "window"}})).is_err());
    }
}
