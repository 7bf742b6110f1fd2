//! Where a mission runs: the simulated Stretch in this process, or one served by a robot server
//! over the bridge. The executor drives either through the agent's [`MissionWorld`]: the robot,
//! proprioception (where the camera is, the gripper's command) and an IK check, with the robot's
//! map. The simulator's ground truth goes past it, through a [`TruthHandle`], to the scorer and
//! the oracles only.

use capstan_agent::mission_world::{MissionWorld, Proprioception};
use capstan_robots::MobileBase;
use capstan_robots::MobileManipulator;
use capstan_robots::map::Map;
use capstan_sim::mission::{MapError, MissionScene, SceneFile, generate_mission_scene};
use capstan_sim::stretch::{Odometry, StretchSimRobot};
use capstan_sim::truth::TruthHandle;
use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

use crate::Result;

/// Where a mission's robot is.
#[derive(Debug, Clone, Default)]
pub enum MissionRobot {
    /// The simulated Stretch in this process.
    #[default]
    Sim,
    /// A simulated Stretch behind a robot server (`capstan robot-server --backend sim`); trial by
    /// trial on one connection.
    #[cfg(feature = "zenoh")]
    Remote(std::sync::Arc<crate::eval::RemoteHost>),
}

/// The simulated Stretch in this process.
#[derive(Debug)]
pub struct LocalMission {
    robot: StretchSimRobot,
    truth: TruthHandle,
}

impl LocalMission {
    /// Builds `scene` with the Stretch at its start place, knowing its base pose as `odometry`
    /// says.
    pub fn new(scene: &MissionScene, odometry: Odometry) -> Result<Self> {
        Self::with_params(scene, capstan_sim::SimParams::default(), odometry)
    }

    /// [`LocalMission::new`] with the simulator's parameters.
    pub fn with_params(scene: &MissionScene, params: capstan_sim::SimParams, odometry: Odometry) -> Result<Self> {
        let mut robot = scene.build_stretch_with(params, odometry)?;
        robot.set_target(None);
        let truth = robot.truth_handle();
        Ok(Self { robot, truth })
    }

    /// The simulated robot.
    pub fn sim(&self) -> &StretchSimRobot {
        &self.robot
    }

    /// The simulator's ground truth.
    pub fn truth(&self) -> &TruthHandle {
        &self.truth
    }
}

impl MissionWorld for LocalMission {
    fn robot(&mut self) -> &mut dyn MobileManipulator {
        &mut self.robot
    }

    fn proprioception(&mut self) -> Proprioception {
        let world = self.robot.world();
        Proprioception {
            world_from_camera: self.robot.believed_world_from_camera(),
            commanded_gripper: world.commanded_gripper(),
            actions: self.robot.actions(),
            time_s: world.time_s(),
        }
    }

    fn reaches(&mut self, world_from_camera: &Isometry3<f64>) -> bool {
        let Ok(base) = self.robot.world_from_base() else { return false };
        self.robot.embodiment().solve_camera(&(base.inverse() * world_from_camera), self.robot.joints()).is_ok()
    }
}

/// What a mission reset asks a robot server for; it answers with the robot's [`Map`] of the
/// scene it built.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MissionSpec {
    /// The scene file.
    pub scene: SceneFile,
    /// The trial's seed.
    pub seed: u64,
    /// How far the robot's map is off.
    pub map_error: MapError,
    /// How the base knows where it is.
    pub odometry: Odometry,
}

impl MissionSpec {
    /// Builds the spec's scene in process: the world, its truth, and the robot's map.
    pub fn build(&self, params: capstan_sim::SimParams) -> Result<(LocalMission, Map)> {
        self.map_error.validate()?;
        let scene = generate_mission_scene(&self.scene, self.seed)?;
        let world = LocalMission::with_params(&scene, params, self.odometry)?;
        Ok((world, scene.robot_map_with(&self.map_error)))
    }
}

/// The simulated Stretch behind a robot server. Dropped, it hands its connection back to the
/// host for the next trial.
#[cfg(feature = "zenoh")]
#[derive(Debug)]
pub struct RemoteMission {
    robot: Option<capstan_robots::bridge::RemoteRobot>,
    host: std::sync::Arc<crate::eval::RemoteHost>,
    last: Proprioception,
    truth: TruthHandle,
}

#[cfg(feature = "zenoh")]
use crate::episode_world::from_server;

#[cfg(feature = "zenoh")]
impl RemoteMission {
    /// Has the server build the scene of `spec`; with the robot's map the server sends back.
    pub fn start(host: std::sync::Arc<crate::eval::RemoteHost>, spec: &MissionSpec) -> Result<(Self, Map)> {
        let robot = host.take()?;
        // Built first, so that every way out hands the connection back (on drop).
        let mut world = Self {
            robot: Some(robot),
            truth: crate::episode_world::RemoteTruth::handle(host.clone()),
            host,
            last: Proprioception {
                world_from_camera: Isometry3::identity(),
                commanded_gripper: 1.0,
                actions: 0,
                time_s: 0.0,
            },
        };
        let map: Map = from_server("map", world.ask("mission_reset", serde_json::json!(spec))?)?;
        map.validate()?;
        world.last = world.ask_proprioception()?;
        Ok((world, map))
    }

    /// The served simulator's ground truth.
    pub fn truth(&self) -> &TruthHandle {
        &self.truth
    }

    fn remote(&mut self) -> &mut capstan_robots::bridge::RemoteRobot {
        self.robot.as_mut().unwrap_or_else(|| unreachable!("the connection is handed back only on drop"))
    }

    fn ask(&mut self, name: &str, body: serde_json::Value) -> Result<serde_json::Value> {
        Ok(self.remote().extension(name, body)?)
    }

    fn ask_proprioception(&mut self) -> Result<Proprioception> {
        let v = self.ask("proprio", serde_json::Value::Null)?;
        let bad =
            || crate::HarnessError::InvalidConfig(format!("the robot server sent unreadable proprioception: {v}"));
        let pose: capstan_robots::bridge::protocol::PoseMsg =
            serde_json::from_value(v["world_from_camera"].clone()).map_err(|_| bad())?;
        Ok(Proprioception {
            world_from_camera: pose.to_isometry()?,
            commanded_gripper: v["commanded_gripper"].as_f64().ok_or_else(bad)?,
            actions: v["actions"].as_u64().ok_or_else(bad)?,
            time_s: v["time_s"].as_f64().ok_or_else(bad)?,
        })
    }
}

#[cfg(feature = "zenoh")]
impl Drop for RemoteMission {
    fn drop(&mut self) {
        if let Some(robot) = self.robot.take() {
            self.host.put(robot);
        }
    }
}

#[cfg(feature = "zenoh")]
impl MissionWorld for RemoteMission {
    fn robot(&mut self) -> &mut dyn MobileManipulator {
        self.remote()
    }

    fn proprioception(&mut self) -> Proprioception {
        if let Ok(p) = self.ask_proprioception() {
            self.last = p;
        }
        self.last
    }

    fn reaches(&mut self, world_from_camera: &Isometry3<f64>) -> bool {
        let pose = capstan_robots::bridge::protocol::PoseMsg::from_isometry(world_from_camera);
        self.ask("reaches", serde_json::json!({"world_from_camera": pose})).is_ok_and(|v| v == true)
    }

    fn rest(&mut self) {
        // A failed rest shows at the next motion, as any link failure does.
        let _ = self.remote().rest();
    }
}

/// Answers a mission's requests of a robot server's simulator (`ext`): `proprio` and `reaches`.
/// `None` if `name` is not one of them.
#[cfg(feature = "zenoh")]
pub(crate) fn serve_mission_request(
    world: &mut LocalMission,
    name: &str,
    body: &serde_json::Value,
) -> Option<capstan_robots::Result<serde_json::Value>> {
    use capstan_robots::bridge::protocol::PoseMsg;
    let bad = |why: &str| capstan_robots::Error::Protocol(why.to_string());
    Some(match name {
        "proprio" => {
            let p = world.proprioception();
            Ok(serde_json::json!({"world_from_camera": PoseMsg::from_isometry(&p.world_from_camera),
                                  "commanded_gripper": p.commanded_gripper, "actions": p.actions, "time_s": p.time_s}))
        }
        "reaches" => serde_json::from_value::<PoseMsg>(body["world_from_camera"].clone())
            .map_err(|e| bad(&format!("reaches needs world_from_camera, a pose: {e}")))
            .and_then(|p| p.to_isometry())
            .map(|pose| serde_json::Value::Bool(world.reaches(&pose))),
        _ => return None,
    })
}
