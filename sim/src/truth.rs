//! The simulator's ground truth, and the one way to reach it: a [`TruthHandle`].
//!
//! What a robot knows is an [`Observation`]: images, intrinsics, its own kinematics and odometry.
//! What the simulator knows lives here: each frame's segmentation, every object's true pose,
//! every door's opening, where the fingers touch things. Only the scorer, the recorder and the
//! components that are oracles by name (the oracle pointer, the ground-truth verifier, the
//! experts) are given a handle. The crates a robot runs (`capstan-robots`, `capstan-skills`,
//! `capstan-vlm`, `capstan-verifier`, `capstan-tools-schema`, `capstan-agent`) do not depend
//! on this crate, so they cannot name these types, let alone read them: CI checks the dependency
//! graph with `cargo tree`.
//!
//! A simulated world publishes its truth into a [`TruthSlot`] once asked to
//! ([`crate::SimWorld::truth_handle`]): the frame's truth at every observation and the scene's
//! after every step. A robot server's simulator is reached the same way through a
//! [`TruthSource`] that asks the server.

use std::sync::{Arc, Mutex};

use capstan_robots::{Observation, SegmentationImage};
use nalgebra::{Isometry3, Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// The simulator's truth about one rendered frame: what the oracle pointer points from, the
/// experts plan from and the recorder writes beside each step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameTruth {
    /// The simulated time the frame was rendered at, s (the observation's `timestamp_s`).
    pub timestamp_s: f64,
    /// Where the camera truly is (the observation's pose is the robot's belief).
    pub world_from_camera: Isometry3<f64>,
    /// Per-pixel object ids; 0 is background, ids index `objects`.
    #[serde(with = "segmentation_runs")]
    pub segmentation: SegmentationImage,
    /// Every labelled object in the scene.
    pub objects: Vec<FrameObject>,
    /// Id of the task's target object or door/drawer (its front's id), if the task has one.
    pub target_id: Option<u16>,
    /// Doors and drawers.
    pub articulations: Vec<FrameArticulation>,
    /// Fixed places things can be put ("bin").
    pub places: Vec<FramePlace>,
    /// Where the fingers touch objects, doors and drawers now (the true contact that hindsight
    /// labels are measured against).
    pub finger_contacts: Vec<FingerContact>,
}

/// One point where a finger touches something.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FingerContact {
    /// Which finger: 0 and 1.
    pub finger: u8,
    /// Segmentation id of what it touches: an object, a door or drawer's front, or its handle.
    pub other_id: u16,
    /// Whether that is the task's target (the object, or the target's front or handle).
    pub on_target: bool,
    /// The contact point in the world, m (midway between the two surfaces).
    pub point_world: Point3<f64>,
}

/// Ground truth about a fixed place.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FramePlace {
    /// Segmentation id.
    pub id: u16,
    /// Name ("bin").
    pub name: String,
    /// Lower corner of its bounding box, world, m.
    pub world_aabb_min_m: Point3<f64>,
    /// Upper corner, m.
    pub world_aabb_max_m: Point3<f64>,
}

impl FrameTruth {
    /// The object with a given segmentation id.
    pub fn object(&self, id: u16) -> Option<&FrameObject> {
        self.objects.iter().find(|o| o.id == id)
    }

    /// The object with a given name.
    pub fn object_named(&self, name: &str) -> Option<&FrameObject> {
        self.objects.iter().find(|o| o.name == name)
    }

    /// The door or drawer whose front has a given id.
    pub fn articulation(&self, id: u16) -> Option<&FrameArticulation> {
        self.articulations.iter().find(|a| a.id == id)
    }

    /// The segmentation id of a named object, door, drawer or handle.
    pub fn id_named(&self, name: &str) -> Option<u16> {
        if let Some(p) = self.places.iter().find(|p| p.name == name) {
            return Some(p.id);
        }
        self.object_named(name).map(|o| o.id).or_else(|| {
            self.articulations.iter().find_map(|a| {
                if a.name == name {
                    Some(a.id)
                } else if a.handle_name == name {
                    Some(a.handle_id)
                } else {
                    None
                }
            })
        })
    }

    /// Every name an id can be looked up by, for error messages.
    pub fn names(&self) -> Vec<&str> {
        let mut names: Vec<&str> = self.objects.iter().map(|o| o.name.as_str()).collect();
        for a in &self.articulations {
            names.push(&a.name);
            names.push(&a.handle_name);
        }
        names.extend(self.places.iter().map(|p| p.name.as_str()));
        names
    }
}

/// How a door or drawer moves, in the world.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum ArticulationJoint {
    /// A hinge: a positive rotation about `axis_world` through `hinge_point_world` opens it.
    Revolute {
        /// A point on the hinge line, m.
        hinge_point_world: Point3<f64>,
        /// Unit opening axis.
        axis_world: Vector3<f64>,
    },
    /// A slide: moving along `axis_world` opens it.
    Prismatic {
        /// Unit opening direction.
        axis_world: Vector3<f64>,
    },
}

/// Ground truth about a door or drawer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameArticulation {
    /// Segmentation id of the front.
    pub id: u16,
    /// Segmentation id of the handle.
    pub handle_id: u16,
    /// Name ("left cabinet door").
    pub name: String,
    /// Name of its handle ("handle of the left cabinet door").
    pub handle_name: String,
    /// How it moves.
    pub joint: ArticulationJoint,
    /// Opening as a fraction of the range (0 closed, 1 fully open).
    pub fraction: f64,
    /// Range: radians for hinges, metres for slides.
    pub range: f64,
    /// Pose of the front's centre (axes: x along the front, y into the cabinet, z up).
    pub world_from_part: Isometry3<f64>,
    /// Pose of the grip centre, same axes.
    pub world_from_handle: Isometry3<f64>,
    /// Direction (part frame) the fingers close along on the grip.
    pub handle_closing_axis_part: Vector3<f64>,
}

/// Ground truth about one object.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameObject {
    /// Segmentation id.
    pub id: u16,
    /// Human-readable name, unique in the scene ("red mug").
    pub name: String,
    /// Pose of the object's frame in the world.
    pub world_from_object: Isometry3<f64>,
    /// Half extents of the object's bounding box in its own frame, metres.
    pub half_extents_m: Vector3<f64>,
    /// A good grasp centre in the object frame.
    pub grasp_center_object: Point3<f64>,
    /// Direction (object frame, unit) along which the fingers should close.
    pub grasp_closing_axis_object: Vector3<f64>,
    /// Lower corner of the object's axis-aligned bounding box in the world, m.
    pub world_aabb_min_m: Point3<f64>,
    /// Upper corner of the object's axis-aligned bounding box in the world, m.
    pub world_aabb_max_m: Point3<f64>,
}

/// What the simulator says of one loose object now.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectTruth {
    /// Its name ("red mug").
    pub name: String,
    /// Its segmentation id.
    pub id: u16,
    /// Its pose now.
    pub world_from_object: Isometry3<f64>,
    /// Height of its centre above where it settled, m.
    pub lift_m: f64,
    /// Whether a finger touches it now.
    pub in_finger_contact: bool,
    /// Whether it is in the bin.
    pub in_bin: bool,
    /// Whether it rests on the table top (its centre no higher than its largest half extent, and
    /// 2 cm, above it; an open finger may still touch it), or lies there out of the hand.
    pub on_table: bool,
    /// Whether it rests on the counter, as `on_table` says for the table.
    #[serde(default)]
    pub on_counter: bool,
}

impl ObjectTruth {
    /// Whether it rests on the surface named `surface` ("table" or "counter").
    pub fn on_surface(&self, surface: &str) -> bool {
        match surface {
            "table" => self.on_table,
            "counter" => self.on_counter,
            _ => false,
        }
    }
}

/// A door's or drawer's opening now.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PartTruth {
    /// Its name ("cabinet door").
    pub name: String,
    /// Opening, fraction of its range (0 closed, 1 fully open).
    pub open_fraction: f64,
}

/// The simulator's state at one moment: what missions are scored by and what the ground-truth
/// verifier reads.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SceneTruth {
    /// Every loose object.
    pub objects: Vec<ObjectTruth>,
    /// Every door and drawer.
    pub parts: Vec<PartTruth>,
    /// Where a mobile robot's base truly is (its own belief drifts), if there is one.
    #[serde(default)]
    pub world_from_base: Option<Isometry3<f64>>,
}

impl SceneTruth {
    /// An object by name.
    pub fn object(&self, name: &str) -> Option<&ObjectTruth> {
        self.objects.iter().find(|o| o.name == name)
    }

    /// A door's or drawer's opening by name.
    pub fn open_fraction(&self, name: &str) -> Option<f64> {
        self.parts.iter().find(|p| p.name == name).map(|p| p.open_fraction)
    }
}

/// Where ground truth comes from: a simulated world in this process (a [`TruthSlot`]), or a
/// robot server's simulator.
pub trait TruthSource: Send {
    /// The truth of the latest frame rendered.
    fn latest_frame(&mut self) -> Result<Arc<FrameTruth>>;
    /// The scene's state now.
    fn scene(&mut self) -> Result<SceneTruth>;
}

/// The handle to a simulator's ground truth. Cheap to clone: clones read the same source.
#[derive(Clone)]
pub struct TruthHandle {
    source: Arc<Mutex<dyn TruthSource>>,
}

impl std::fmt::Debug for TruthHandle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("TruthHandle")
    }
}

impl TruthHandle {
    /// A handle reading `source`.
    pub fn new(source: impl TruthSource + 'static) -> Self {
        Self { source: Arc::new(Mutex::new(source)) }
    }

    fn with<T>(&self, f: impl FnOnce(&mut dyn TruthSource) -> Result<T>) -> Result<T> {
        let mut source = self.source.lock().map_err(|_| Error::Truth("the truth source was poisoned".into()))?;
        f(&mut *source)
    }

    /// The truth of the frame `observation` was made from. Fails if a later frame has been
    /// rendered since (the truth of that one is gone).
    pub fn frame_of(&self, observation: &Observation) -> Result<Arc<FrameTruth>> {
        self.frame_at(observation.timestamp_s)
    }

    /// The truth of the frame rendered at `timestamp_s` (an observation's timestamp), if it is
    /// the latest.
    pub fn frame_at(&self, timestamp_s: f64) -> Result<Arc<FrameTruth>> {
        let frame = self.latest_frame()?;
        if frame.timestamp_s.to_bits() != timestamp_s.to_bits() {
            return Err(Error::Truth(format!(
                "the truth of the frame at {timestamp_s:.3} s is gone: the latest frame is from {:.3} s",
                frame.timestamp_s
            )));
        }
        Ok(frame)
    }

    /// The truth of the latest frame rendered.
    pub fn latest_frame(&self) -> Result<Arc<FrameTruth>> {
        self.with(|s| s.latest_frame())
    }

    /// The scene's state now.
    pub fn scene(&self) -> Result<SceneTruth> {
        self.with(|s| s.scene())
    }
}

/// Where a world in this process publishes its truth.
#[derive(Debug, Clone, Default)]
pub struct TruthSlot {
    published: Arc<Mutex<Published>>,
}

#[derive(Debug, Default)]
struct Published {
    frame: Option<Arc<FrameTruth>>,
    scene: Option<SceneTruth>,
}

impl TruthSlot {
    pub(crate) fn publish_frame(&self, frame: FrameTruth) {
        if let Ok(mut p) = self.published.lock() {
            p.frame = Some(Arc::new(frame));
        }
    }

    pub(crate) fn publish_scene(&self, scene: SceneTruth) {
        if let Ok(mut p) = self.published.lock() {
            p.scene = Some(scene);
        }
    }
}

impl TruthSource for TruthSlot {
    fn latest_frame(&mut self) -> Result<Arc<FrameTruth>> {
        let p = self.published.lock().map_err(|_| Error::Truth("the truth slot was poisoned".into()))?;
        p.frame.clone().ok_or_else(|| Error::Truth("no frame has been rendered yet".into()))
    }

    fn scene(&mut self) -> Result<SceneTruth> {
        let p = self.published.lock().map_err(|_| Error::Truth("the truth slot was poisoned".into()))?;
        p.scene.clone().ok_or_else(|| Error::Truth("the scene has not been published yet".into()))
    }
}

/// Ground truth that does not change: one frame and one scene state (tests, replays of a
/// recorded frame).
#[derive(Debug, Clone)]
pub struct FixedTruth {
    /// The frame.
    pub frame: Arc<FrameTruth>,
    /// The scene.
    pub scene: SceneTruth,
}

impl TruthSource for FixedTruth {
    fn latest_frame(&mut self) -> Result<Arc<FrameTruth>> {
        Ok(self.frame.clone())
    }

    fn scene(&mut self) -> Result<SceneTruth> {
        Ok(self.scene.clone())
    }
}

/// A segmentation image as runs of equal ids, `[id, count]` row by row: a frame's few regions
/// cross a robot server's link in a few kilobytes.
mod segmentation_runs {
    use capstan_robots::SegmentationImage;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    #[derive(Serialize, Deserialize)]
    struct Runs {
        width: u32,
        height: u32,
        runs: Vec<[u32; 2]>,
    }

    pub fn serialize<S: Serializer>(image: &SegmentationImage, s: S) -> Result<S::Ok, S::Error> {
        let mut runs: Vec<[u32; 2]> = Vec::new();
        for &id in image.as_slice() {
            match runs.last_mut() {
                Some(last) if last[0] == u32::from(id) => last[1] += 1,
                _ => runs.push([u32::from(id), 1]),
            }
        }
        Runs { width: image.width(), height: image.height(), runs }.serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<SegmentationImage, D::Error> {
        use serde::de::Error;
        let r = Runs::deserialize(d)?;
        let expected = u64::from(r.width) * u64::from(r.height);
        let total: u64 = r.runs.iter().map(|[_, n]| u64::from(*n)).sum();
        if total != expected || expected > 1 << 26 {
            return Err(D::Error::custom(format!(
                "segmentation runs cover {total} pixels, {expected} expected for {}x{}",
                r.width, r.height
            )));
        }
        let mut data = Vec::with_capacity(usize::try_from(expected).map_err(D::Error::custom)?);
        for [id, n] in r.runs {
            let id = u16::try_from(id).map_err(|_| D::Error::custom(format!("segmentation id {id} is not a u16")))?;
            data.extend(std::iter::repeat_n(id, usize::try_from(n).map_err(D::Error::custom)?));
        }
        SegmentationImage::from_vec(r.width, r.height, data).map_err(D::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use capstan_robots::Image;

    #[test]
    fn a_frame_truth_crosses_json_unchanged() {
        let mut seg = Image::filled(7, 5, 0u16);
        seg.get_mut(3, 2).unwrap()[0] = 12;
        seg.get_mut(4, 2).unwrap()[0] = 12;
        let frame = FrameTruth {
            timestamp_s: 1.25,
            world_from_camera: Isometry3::translation(0.1, 0.2, 0.3),
            segmentation: seg,
            objects: Vec::new(),
            target_id: Some(12),
            articulations: Vec::new(),
            places: Vec::new(),
            finger_contacts: Vec::new(),
        };
        let text = serde_json::to_string(&frame).unwrap();
        assert!(text.contains("[12,2]"), "{text}");
        let back: FrameTruth = serde_json::from_str(&text).unwrap();
        assert_eq!(back, frame);
        let short = text.replace("[12,2]", "[12,1]");
        assert!(serde_json::from_str::<FrameTruth>(&short).is_err());
    }

    #[test]
    fn the_truth_of_a_frame_is_only_given_for_that_frame() {
        let slot = TruthSlot::default();
        let handle = TruthHandle::new(slot.clone());
        let k = capstan_robots::CameraIntrinsics::iphone_resized(4, 4);
        let depth = capstan_robots::DepthImage {
            depth_m: Image::filled(4, 4, 1.0),
            convention: capstan_robots::DepthConvention::ZDepth,
        };
        let obs = Observation::new(Image::filled(4, 4, 0), depth, k, Isometry3::identity(), 1.0, 2.0);
        assert!(handle.frame_of(&obs).is_err());
        let frame = |t: f64| FrameTruth {
            timestamp_s: t,
            world_from_camera: Isometry3::identity(),
            segmentation: Image::filled(4, 4, 0),
            objects: Vec::new(),
            target_id: None,
            articulations: Vec::new(),
            places: Vec::new(),
            finger_contacts: Vec::new(),
        };
        slot.publish_frame(frame(2.0));
        assert_eq!(handle.frame_of(&obs).unwrap().timestamp_s, 2.0);
        slot.publish_frame(frame(2.5));
        assert!(handle.frame_of(&obs).unwrap_err().to_string().contains("gone"));
    }
}
