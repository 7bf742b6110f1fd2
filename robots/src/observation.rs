use nalgebra::{Isometry3, Point3, Vector3};

use crate::camera::CameraIntrinsics;
use crate::image::{DepthImage, RgbImage, SegmentationImage};

/// One observation of a robot with a wrist camera.
///
/// The unprivileged fields are what a real robot has. Simulator-only data lives in
/// [`PrivilegedSimData`], reachable only through [`Observation::privileged`], so that code meant to
/// be unprivileged has to ask for it by name; the skill runner never hands it to an unprivileged
/// policy at all.
#[derive(Debug, Clone)]
pub struct Observation {
    /// Colour image from the wrist camera.
    pub rgb: RgbImage,
    /// Metric depth registered to `rgb`.
    pub depth: DepthImage,
    /// Intrinsics of `rgb` and `depth`.
    pub intrinsics: CameraIntrinsics,
    /// Camera pose in the world (z up), from the robot's kinematics or odometry.
    pub world_from_camera: Isometry3<f64>,
    /// Measured gripper aperture, 0 = closed, 1 = open.
    pub gripper_aperture: f64,
    /// Time of capture in seconds since the robot (or simulation) started.
    pub timestamp_s: f64,
    privileged: Option<Box<PrivilegedSimData>>,
}

impl Observation {
    /// An observation without privileged data.
    pub fn new(
        rgb: RgbImage,
        depth: DepthImage,
        intrinsics: CameraIntrinsics,
        world_from_camera: Isometry3<f64>,
        gripper_aperture: f64,
        timestamp_s: f64,
    ) -> Self {
        Self { rgb, depth, intrinsics, world_from_camera, gripper_aperture, timestamp_s, privileged: None }
    }

    /// Attaches simulator ground truth.
    #[must_use]
    pub fn with_privileged(mut self, data: PrivilegedSimData) -> Self {
        self.privileged = Some(Box::new(data));
        self
    }

    /// Simulator ground truth, if this observation came from a simulator that provides it.
    /// Only privileged code (experts, oracle pointers, evaluators) may read it.
    pub fn privileged(&self) -> Option<&PrivilegedSimData> {
        self.privileged.as_deref()
    }

    /// A copy with the privileged data removed.
    #[must_use]
    pub fn without_privileged(&self) -> Self {
        Self { privileged: None, ..self.clone() }
    }
}

/// Ground truth a simulator attaches to an observation.
#[derive(Debug, Clone, PartialEq)]
pub struct PrivilegedSimData {
    /// Per-pixel object ids; 0 is background, ids index `objects`.
    pub segmentation: SegmentationImage,
    /// Every labelled object in the scene.
    pub objects: Vec<PrivilegedObject>,
    /// Id of the task's target object or door/drawer (its front's id), if the task has one.
    pub target_id: Option<u16>,
    /// Doors and drawers.
    pub articulations: Vec<PrivilegedArticulation>,
    /// Fixed places things can be put ("bin").
    pub places: Vec<PrivilegedPlace>,
    /// Where the fingers touch objects, doors and drawers now (the true contact that hindsight
    /// labels are measured against).
    pub finger_contacts: Vec<FingerContact>,
}

/// One point where a finger touches something.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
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
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PrivilegedPlace {
    /// Segmentation id.
    pub id: u16,
    /// Name ("bin").
    pub name: String,
    /// Lower corner of its bounding box, world, m.
    pub world_aabb_min_m: Point3<f64>,
    /// Upper corner, m.
    pub world_aabb_max_m: Point3<f64>,
}

impl PrivilegedSimData {
    /// The object with a given segmentation id.
    pub fn object(&self, id: u16) -> Option<&PrivilegedObject> {
        self.objects.iter().find(|o| o.id == id)
    }

    /// The object with a given name.
    pub fn object_named(&self, name: &str) -> Option<&PrivilegedObject> {
        self.objects.iter().find(|o| o.name == name)
    }

    /// The door or drawer whose front has a given id.
    pub fn articulation(&self, id: u16) -> Option<&PrivilegedArticulation> {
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
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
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
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PrivilegedArticulation {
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
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PrivilegedObject {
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
