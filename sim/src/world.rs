//! The physics world: table, objects and the floating CAP gripper, stepped by rapier.

use capstan_robots::{CameraIntrinsics, EndEffectorCommand};
use nalgebra::{Isometry3, Point3, Vector3};
use rapier3d::prelude::{
    ColliderBuilder, ColliderHandle, ImpulseJointHandle, JointAxis, MotorModel, PhysicsWorld, PrismaticJointBuilder,
    RevoluteJointBuilder, RigidBodyBuilder, RigidBodyHandle, SharedShape,
};

use crate::furniture::{CabinetSpec, HandleKind, PartJoint, PartSpec};
use crate::mesh::Mesh;
use crate::render::Lighting;
use crate::render::{Frame, Material, RenderItem, Renderer};
use crate::scene::{BIN_ID, BinSpec, CARCASS_ID, COUNTER_ID, FLOOR_ID, GRIPPER_ID, PlacedObject, TABLE_ID, TableSpec};
use crate::truth::{
    ArticulationJoint, FingerContact, FrameArticulation, FrameObject, FramePlace, FrameTruth, ObjectTruth, PartTruth,
    SceneTruth, TruthHandle, TruthSlot,
};
use crate::util::{from_rapier_pose, from_rapier_vec, to_rapier_pose, to_rapier_pose64, to_rapier_vec};

/// Physical parameters of the floating CAP gripper and of the stepping.
#[derive(Debug, Clone, PartialEq)]
pub struct SimParams {
    /// Physics substeps per CAP action step (default 120: 2.2 ms). At 40 (6.7 ms) a held
    /// object shook in the fingers and slipped out on a turn of the base: the contacts and the
    /// finger motors were under-resolved. On set_table seeds 0-19 the drops that found their
    /// object gone were 11, 5, 4 and 1 at 40, 80, 120 and 160 substeps.
    pub substeps_per_action: usize,
    /// Duration of one CAP action step, s (default 8/30: CAP's delta spans 8 frames at 30 fps).
    pub action_duration_s: f64,
    /// Most force the arm servo may exert on the gripper, N (default 60).
    pub arm_max_force_n: f32,
    /// Most force each finger motor exerts, N (default 20).
    pub finger_max_force_n: f32,
    /// Angular damping of the objects, 1/s (default 2). It stands in for rolling resistance,
    /// which Rapier does not model: without it a ball or a can nudged by a finger rolls on
    /// until it falls off the table. At 2/s a ball rolling at 0.3 m/s stops within about 0.5 m.
    pub object_angular_damping_per_s: f32,
    /// Finger speed, m/s per finger (default 0.15).
    pub finger_speed_m_per_s: f64,
    /// Friction of the finger pads (default 1.0).
    pub finger_friction: f32,
    /// Stiffness of contacts between moving bodies, Hz (default 60; see [`SimWorld::new`]).
    /// Stiffer, a mug held in the fingers stays there more often while the hand turns (the
    /// `hold_while_turning` example measures it), and Open's evaluation succeeds less often:
    /// the 60 Hz of issue 8 stays until both are weighed.
    pub contact_natural_frequency_hz: f32,
    /// Camera intrinsics (default: iPhone field of view at 224 x 224).
    pub intrinsics: CameraIntrinsics,
}

impl Default for SimParams {
    fn default() -> Self {
        Self {
            substeps_per_action: 120,
            action_duration_s: 8.0 / 30.0,
            arm_max_force_n: 60.0,
            finger_max_force_n: 20.0,
            object_angular_damping_per_s: 2.0,
            finger_speed_m_per_s: 0.15,
            finger_friction: 1.0,
            contact_natural_frequency_hz: 60.0,
            intrinsics: CameraIntrinsics::iphone_resized(224, 224),
        }
    }
}

/// Gripper geometry, in the camera (optical) frame, which is also the gripper body frame.
pub mod gripper_geometry {
    /// Largest gap between the finger pads, m.
    pub const MAX_GAP_M: f64 = 0.10;
    /// Half extents of a finger (thickness along x, height along y, length along z), m.
    pub const FINGER_HALF: [f32; 3] = [0.006, 0.011, 0.035];
    /// Centre of the fingers in y and z, m: 4 cm below and 15.5 cm in front of the camera.
    pub const FINGER_CENTER_YZ: [f32; 2] = [0.04, 0.155];
    /// Half extents of the palm, m.
    pub const PALM_HALF: [f32; 3] = [0.075, 0.015, 0.02];
    /// Centre of the palm, m.
    pub const PALM_CENTER: [f32; 3] = [0.0, 0.065, 0.10];
    /// The grasp point between the pads, 1.5 cm behind the tips, m.
    pub const TCP: [f64; 3] = [0.0, 0.04, 0.175];
}

use gripper_geometry as gg;

/// Finger motor stiffness, N/m: stiff enough that a millimetre short of the commanded aperture
/// already pushes with the full force limit, like a position-servoed gripper.
const FINGER_STIFFNESS: f32 = 20_000.0;
/// Finger motor damping, N s/m.
const FINGER_DAMPING: f32 = 60.0;
/// Fraction of the fingers' asymmetry the linkage removes per substep.
const FINGER_LINKAGE_GAIN: f64 = 0.3;

const USER_TABLE: u128 = 1;
const USER_FINGER_LEFT: u128 = 2;
const USER_FINGER_RIGHT: u128 = 3;
const USER_PALM: u128 = 4;
const USER_CARCASS: u128 = 5;
const USER_BIN: u128 = 6;
const USER_OBJECT_BASE: u128 = 100;
/// Part `i`'s front and box are `USER_PART_BASE + 2i`, its handle `+ 1`.
const USER_PART_BASE: u128 = 1000;
/// Shapes further apart than this are not touching, m.
const CONTACT_POINT_MAX_GAP_M: f32 = 0.002;

/// Doors and drawers of one cabinet do not collide with each other: their fronts are millimetres
/// apart, and the joints' small compliance under load would otherwise make them rub.
const FRONTS: rapier3d::geometry::InteractionGroups = rapier3d::geometry::InteractionGroups::new(
    rapier3d::geometry::Group::GROUP_2,
    rapier3d::geometry::Group::ALL.difference(rapier3d::geometry::Group::GROUP_2),
    rapier3d::geometry::InteractionTestMode::And,
);

/// What a world is built from: a borrowed view of any scene.
#[derive(Debug, Clone, Copy)]
pub struct WorldSpec<'a> {
    /// A table, if the scene has one.
    pub table: Option<&'a TableSpec>,
    /// Look of the floor.
    pub floor_material: Material,
    /// Loose objects.
    pub objects: &'a [PlacedObject],
    /// The cabinets and drawer units (their doors and drawers are numbered across all of them,
    /// in this order).
    pub cabinets: &'a [CabinetSpec],
    /// A second surface (a kitchen counter), if the scene has one; like the table, with its own
    /// segmentation id and place name.
    pub counter: Option<&'a TableSpec>,
    /// A bin, if the scene has one.
    pub bin: Option<&'a BinSpec>,
    /// Start pose of the wrist camera.
    pub world_from_camera_start: Isometry3<f64>,
    /// Lighting.
    pub lighting: Lighting,
}

/// State of a door or drawer, for evaluators.
#[derive(Debug, Clone, PartialEq)]
pub struct PartState {
    /// Name ("top drawer").
    pub name: String,
    /// Segmentation id of the front.
    pub id: u16,
    /// Segmentation id of the handle.
    pub handle_id: u16,
    /// How it moves.
    pub joint: PartJoint,
    /// Opening now, fraction of the range (0 closed, 1 fully open).
    pub fraction: f64,
    /// Opening when the episode started.
    pub initial_fraction: f64,
    /// Largest opening this episode.
    pub max_fraction: f64,
    /// Smallest opening this episode.
    pub min_fraction: f64,
    /// A finger touched the front or box this episode.
    pub touched_front: bool,
    /// A finger touched the handle this episode.
    pub touched_handle: bool,
    /// A finger touches the handle now.
    pub handle_in_contact: bool,
    /// Current pose of the part frame.
    pub world_from_part: Isometry3<f64>,
    /// Current pose of the grip centre (part axes).
    pub world_from_handle: Isometry3<f64>,
}

struct SimPart {
    spec: PartSpec,
    body: RigidBodyHandle,
    world_from_part_closed: Isometry3<f64>,
    front_mesh: Mesh,
    handle_mesh: Mesh,
    initial_fraction: f64,
    max_fraction: f64,
    min_fraction: f64,
    touched_front: bool,
    touched_handle: bool,
    handle_in_contact: bool,
}

/// Per-object state the evaluators read.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectState {
    /// Segmentation id.
    pub id: u16,
    /// Name.
    pub name: String,
    /// Current pose.
    pub world_from_object: Isometry3<f64>,
    /// Height of the centre of mass above where it settled, m.
    pub lift_m: f64,
    /// Largest lift so far, m.
    pub max_lift_m: f64,
    /// Whether a finger has touched it.
    pub touched_by_fingers: bool,
    /// Whether a finger touches it now.
    pub in_finger_contact: bool,
}

struct SimObject {
    id: u16,
    name: String,
    body: RigidBodyHandle,
    mesh: Mesh,
    material: Material,
    half_extents_m: Vector3<f64>,
    grasp_center: Point3<f64>,
    grasp_axis: Vector3<f64>,
    settled_z: f64,
    max_lift_m: f64,
    touched: bool,
    in_contact: bool,
}

struct GripperBodies {
    palm: RigidBodyHandle,
    fingers: [RigidBodyHandle; 2],
    joints: [ImpulseJointHandle; 2],
    finger_colliders: [ColliderHandle; 2],
    /// The ramped per-finger joint target, m.
    finger_target_m: f64,
    /// The commanded per-finger joint position, m.
    finger_goal_m: f64,
    /// The commanded aperture, 0 closed .. 1 open.
    commanded: f64,
}

/// The simulated scene with its physics.
pub struct SimWorld {
    params: SimParams,
    physics: PhysicsWorld,
    objects: Vec<SimObject>,
    parts: Vec<SimPart>,
    bin: Option<BinSpec>,
    table: Option<TableSpec>,
    counter: Option<TableSpec>,
    gripper: GripperBodies,
    /// Fixed scenery drawn every frame: the table, the carcass.
    statics: Vec<(Mesh, Isometry3<f32>, Material, u16)>,
    touched_carcass: bool,
    floor_mesh: Mesh,
    floor_material: Material,
    finger_mesh: Mesh,
    finger_material: Material,
    lighting: crate::render::Lighting,
    renderer: Renderer,
    time_s: f64,
    fingers_touched_each_other: bool,
    physics_steps: u64,
    timing: SimTiming,
    /// Where the world publishes its ground truth, once a handle to it was asked for.
    truth: Option<TruthSlot>,
    /// Where a mobile base carrying the gripper truly is, for the truth (the base is kinematic
    /// and lives in its robot).
    world_from_base: Option<Isometry3<f64>>,
}

/// Wall-clock time spent in the simulator, for benchmarks (never for assertions).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SimTiming {
    /// Time in physics (action steps, settling included).
    pub physics: std::time::Duration,
    /// Time rendering.
    pub render: std::time::Duration,
    /// Frames rendered.
    pub frames: u64,
    /// Action steps executed.
    pub actions: u64,
}

impl std::fmt::Debug for SimWorld {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimWorld").field("objects", &self.objects.len()).field("time_s", &self.time_s).finish()
    }
}

/// Per-finger joint coordinate for a pad gap: each finger centre sits half the gap plus half its
/// thickness away from the centre line.
fn finger_q(gap_m: f64) -> f64 {
    gap_m / 2.0 + f64::from(gg::FINGER_HALF[0])
}

impl SimWorld {
    /// Builds the physics of a scene with the gripper at the scene's start pose, open, and lets
    /// the objects settle.
    pub fn new(scene: &WorldSpec<'_>, params: SimParams) -> Self {
        let mut physics =
            PhysicsWorld { gravity: rapier3d::math::Vector::new(0.0, 0.0, -9.81), ..PhysicsWorld::default() };
        #[allow(clippy::cast_possible_truncation, clippy::cast_precision_loss)]
        {
            physics.integration_parameters.dt = (params.action_duration_s / params.substeps_per_action as f64) as f32;
        }
        // Rapier's default moving-body contacts (30 Hz) let a 20 N finger sink about 1 cm into a
        // 50 g object, which squeezes it out of the grasp; 60 Hz is what Rapier already uses
        // against fixed bodies, and keeps that sinking near a millimetre.
        physics.integration_parameters.contact_softness = rapier3d::dynamics::SpringCoefficients::new(
            params.contact_natural_frequency_hz,
            rapier3d::dynamics::SpringCoefficients::<f32>::contact_defaults().damping_ratio,
        );
        let mut statics = Vec::new();
        // The floor as a fixed slab; the table top as a fixed cuboid.
        physics.insert(
            RigidBodyBuilder::fixed().translation(rapier3d::math::Vector::new(0.0, 0.0, -0.05)),
            ColliderBuilder::cuboid(5.0, 5.0, 0.05).friction(0.8),
        );
        for (t, id) in scene.table.iter().map(|t| (t, TABLE_ID)).chain(scene.counter.iter().map(|t| (t, COUNTER_ID))) {
            let table_pose = t.world_from_top() * Isometry3::translation(0.0, 0.0, -t.half_extents_m.z);
            #[allow(clippy::cast_possible_truncation)]
            let th = t.half_extents_m.cast::<f32>();
            physics.insert(
                RigidBodyBuilder::fixed().pose(to_rapier_pose64(&table_pose)),
                ColliderBuilder::cuboid(th.x, th.y, th.z).friction(t.friction).user_data(USER_TABLE),
            );
            statics.push((Mesh::cuboid(th), table_pose.cast::<f32>(), t.material, id));
        }
        let mut parts = Vec::new();
        for c in scene.cabinets {
            let first = parts.len();
            parts.extend(Self::build_cabinet(&mut physics, c, &mut statics, first));
        }
        if let Some(bin) = scene.bin {
            let body = physics.insert_body(RigidBodyBuilder::fixed());
            let mesh = add_fixed_boxes(&mut physics, body, &bin.boxes(), USER_BIN);
            statics.push((mesh, Isometry3::identity(), bin.material, BIN_ID));
        }
        let mut objects = Vec::with_capacity(scene.objects.len());
        for (i, o) in scene.objects.iter().enumerate() {
            let shape = crate::objects::collider_shape(&o.model);
            let mut collider =
                ColliderBuilder::new(shape).friction(o.model.friction).user_data(USER_OBJECT_BASE + i as u128).build();
            let unit_mass = collider.mass().max(1e-9);
            collider.set_density(o.model.mass_kg / unit_mass);
            let body = physics.insert_body(
                RigidBodyBuilder::dynamic()
                    .pose(to_rapier_pose64(&o.world_from_object))
                    .ccd_enabled(false)
                    .angular_damping(params.object_angular_damping_per_s),
            );
            physics.colliders.insert_with_parent(collider, body, &mut physics.bodies);
            objects.push(SimObject {
                id: o.id,
                name: o.name.clone(),
                body,
                mesh: o.model.mesh.clone(),
                material: o.model.material,
                half_extents_m: o.model.half_extents_m,
                grasp_center: o.model.grasp_center,
                grasp_axis: o.model.grasp_axis,
                settled_z: 0.0,
                max_lift_m: 0.0,
                touched: false,
                in_contact: false,
            });
        }
        let gripper = Self::build_gripper(&mut physics, &scene.world_from_camera_start, &params);
        let finger_mesh = Mesh::cuboid(Vector3::from(gg::FINGER_HALF));
        let mut world = Self {
            params,
            physics,
            objects,
            gripper,
            parts,
            bin: scene.bin.cloned(),
            table: scene.table.cloned(),
            counter: scene.counter.cloned(),
            statics,
            touched_carcass: false,
            floor_mesh: Mesh::quad(6.0, 6.0),
            floor_material: scene.floor_material,
            finger_mesh,
            finger_material: Material::solid([0.15, 0.15, 0.17]),
            lighting: scene.lighting,
            renderer: Renderer::new(),
            time_s: 0.0,
            fingers_touched_each_other: false,
            physics_steps: 0,
            timing: SimTiming::default(),
            truth: None,
            world_from_base: None,
        };
        world.settle();
        world
    }

    fn build_gripper(
        physics: &mut PhysicsWorld,
        world_from_camera: &Isometry3<f64>,
        params: &SimParams,
    ) -> GripperBodies {
        let ph = gg::PALM_HALF;
        let pc = gg::PALM_CENTER;
        let palm = physics.insert_body(
            RigidBodyBuilder::dynamic().pose(to_rapier_pose64(world_from_camera)).gravity_scale(0.0).can_sleep(false),
        );
        let palm_collider = ColliderBuilder::cuboid(ph[0], ph[1], ph[2])
            .translation(rapier3d::math::Vector::new(pc[0], pc[1], pc[2]))
            .density(1500.0)
            .user_data(USER_PALM);
        physics.colliders.insert_with_parent(palm_collider, palm, &mut physics.bodies);
        let fh = gg::FINGER_HALF;
        let [fy, fz] = gg::FINGER_CENTER_YZ;
        #[allow(clippy::cast_possible_truncation)]
        let q_open = finger_q(gg::MAX_GAP_M) as f32;
        let mut fingers = Vec::new();
        let mut joints = Vec::new();
        let mut colliders = Vec::new();
        for (side, user) in [(-1.0f32, USER_FINGER_LEFT), (1.0f32, USER_FINGER_RIGHT)] {
            let local = Isometry3::translation(side * q_open, fy, fz);
            let pose = world_from_camera.cast::<f32>() * local;
            let body = physics.insert_body(
                RigidBodyBuilder::dynamic().pose(to_rapier_pose(&pose)).gravity_scale(0.0).can_sleep(false),
            );
            let c = physics.colliders.insert_with_parent(
                ColliderBuilder::cuboid(fh[0], fh[1], fh[2])
                    .density(3500.0)
                    .friction(params.finger_friction)
                    .user_data(user),
                body,
                &mut physics.bodies,
            );
            #[allow(clippy::cast_possible_truncation)]
            let joint = PrismaticJointBuilder::new(rapier3d::math::Vector::new(side, 0.0, 0.0))
                .local_anchor1(rapier3d::math::Vector::new(0.0, fy, fz))
                .local_anchor2(rapier3d::math::Vector::ZERO)
                .limits([finger_q(-0.004) as f32, q_open])
                .motor_model(MotorModel::ForceBased)
                .motor_position(q_open, FINGER_STIFFNESS, FINGER_DAMPING)
                .motor_max_force(params.finger_max_force_n)
                .contacts_enabled(false);
            joints.push(physics.insert_impulse_joint(palm, body, joint));
            fingers.push(body);
            colliders.push(c);
        }
        GripperBodies {
            palm,
            fingers: [fingers[0], fingers[1]],
            joints: [joints[0], joints[1]],
            finger_colliders: [colliders[0], colliders[1]],
            finger_target_m: f64::from(q_open),
            finger_goal_m: f64::from(q_open),
            commanded: 1.0,
        }
    }

    fn settle(&mut self) {
        let hold = self.world_from_camera();
        for _ in 0..60 {
            self.substep(&hold);
        }
        for o in &mut self.objects {
            o.settled_z = f64::from(self.physics.bodies[o.body].center_of_mass().z);
            o.max_lift_m = 0.0;
            o.touched = false;
        }
        for i in 0..self.parts.len() {
            let f = self.part_fraction(i);
            let p = &mut self.parts[i];
            (p.initial_fraction, p.max_fraction, p.min_fraction) = (f, f, f);
            (p.touched_front, p.touched_handle) = (false, false);
        }
        self.fingers_touched_each_other = false;
        self.touched_carcass = false;
        self.time_s = 0.0;
    }

    /// The carcass and the fronts of `cabinet`, whose first part is the world's part
    /// `first_part` (collider user data number parts across cabinets).
    fn build_cabinet(
        physics: &mut PhysicsWorld,
        cabinet: &CabinetSpec,
        statics: &mut Vec<(Mesh, Isometry3<f32>, Material, u16)>,
        first_part: usize,
    ) -> Vec<SimPart> {
        let wfc = cabinet.world_from_cabinet;
        let carcass = physics.insert_body(RigidBodyBuilder::fixed().pose(to_rapier_pose64(&wfc)));
        let carcass_mesh = add_fixed_boxes(physics, carcass, &cabinet.carcass_boxes(), USER_CARCASS);
        statics.push((carcass_mesh, wfc.cast::<f32>(), cabinet.material, CARCASS_ID));
        let mut parts = Vec::with_capacity(cabinet.parts.len());
        for (i, spec) in cabinet.parts.iter().enumerate() {
            let user = USER_PART_BASE + 2 * (first_part + i) as u128;
            let (front_shapes, handle_shapes) = part_shapes(spec);
            let world_from_part_closed = wfc * spec.cabinet_from_part_closed;
            let start = wfc * spec.cabinet_from_part(spec.initial_fraction);
            let body = physics.insert_body(RigidBodyBuilder::dynamic().pose(to_rapier_pose64(&start)).can_sleep(true));
            let mut front_mesh = Mesh::default();
            let mut handle_mesh = Mesh::default();
            let total_volume: f64 = front_shapes.iter().chain(&handle_shapes).map(|(_, h)| 8.0 * h.x * h.y * h.z).sum();
            let density = spec.mass_kg / total_volume.max(1e-9);
            for (shapes, mesh, u) in
                [(&front_shapes, &mut front_mesh, user), (&handle_shapes, &mut handle_mesh, user + 1)]
            {
                for (pose, h) in shapes {
                    #[allow(clippy::cast_possible_truncation)]
                    let hf = h.cast::<f32>();
                    let posef = pose.cast::<f32>();
                    let shape = if spec.handle.kind == HandleKind::Knob && u == user + 1 && shapes.len() == 1 {
                        // Knobs are round: a cylinder along y.
                        SharedShape::cylinder(hf.y, hf.x)
                    } else {
                        SharedShape::cuboid(hf.x, hf.y, hf.z)
                    };
                    #[allow(clippy::cast_possible_truncation)]
                    physics.colliders.insert_with_parent(
                        ColliderBuilder::new(shape)
                            .position(to_rapier_pose(&posef))
                            .density(density as f32)
                            .friction(0.8)
                            .collision_groups(FRONTS)
                            .user_data(u),
                        body,
                        &mut physics.bodies,
                    );
                    if spec.handle.kind == HandleKind::Knob && u == user + 1 && shapes.len() == 1 {
                        let turn =
                            nalgebra::UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f32::consts::FRAC_PI_2);
                        mesh.append(
                            &Mesh::cylinder(hf.x, hf.y, 20),
                            &(posef * Isometry3::from_parts(nalgebra::Translation3::identity(), turn)),
                        );
                    } else {
                        mesh.append(&Mesh::cuboid(hf), &posef);
                    }
                }
            }
            let anchor_carcass = spec.cabinet_from_part_closed * spec.hinge_point_part();
            let anchor_part = spec.hinge_point_part();
            #[allow(clippy::cast_possible_truncation)]
            let (a1, a2) = (anchor_carcass.coords.cast::<f32>(), anchor_part.coords.cast::<f32>());
            #[allow(clippy::cast_possible_truncation)]
            let (range, damping, friction) = (spec.range as f32, spec.damping as f32, spec.friction as f32);
            // The joint type fixes the free axis; anchors, range, damping and friction are common.
            let (mut joint, free) = match spec.joint {
                PartJoint::Hinge(side) => {
                    let axis = spec.hinge_axis_cabinet(side).cast::<f32>();
                    let v = rapier3d::math::Vector::new(axis.x, axis.y, axis.z);
                    (RevoluteJointBuilder::new(v).build().data, JointAxis::AngX)
                }
                PartJoint::Slide => {
                    let v = rapier3d::math::Vector::new(0.0, -1.0, 0.0);
                    (PrismaticJointBuilder::new(v).build().data, JointAxis::LinX)
                }
            };
            joint
                .set_local_anchor1(rapier3d::math::Vector::new(a1.x, a1.y, a1.z))
                .set_local_anchor2(rapier3d::math::Vector::new(a2.x, a2.y, a2.z))
                .set_limits(free, [0.0, range])
                .set_motor_model(free, MotorModel::ForceBased)
                .set_motor_velocity(free, 0.0, damping)
                .set_motor_max_force(free, friction)
                .set_contacts_enabled(false);
            physics.insert_impulse_joint(carcass, body, joint);
            parts.push(SimPart {
                spec: spec.clone(),
                body,
                world_from_part_closed,
                front_mesh,
                handle_mesh,
                initial_fraction: spec.initial_fraction,
                max_fraction: spec.initial_fraction,
                min_fraction: spec.initial_fraction,
                touched_front: false,
                touched_handle: false,
                handle_in_contact: false,
            });
        }
        parts
    }

    /// Opening of part `i` as a fraction of its range, from the body's pose relative to closed.
    fn part_fraction(&self, i: usize) -> f64 {
        let p = &self.parts[i];
        let current = from_rapier_pose(self.physics.bodies[p.body].position());
        let rel = p.world_from_part_closed.inverse() * current;
        let q = match p.spec.joint {
            PartJoint::Hinge(_) => rel.rotation.angle(),
            PartJoint::Slide => -rel.translation.y,
        };
        (q / p.spec.range).clamp(0.0, 1.0)
    }

    /// The state of every door and drawer.
    pub fn part_states(&self) -> Vec<PartState> {
        (0..self.parts.len())
            .map(|i| {
                let p = &self.parts[i];
                let world_from_part = from_rapier_pose(self.physics.bodies[p.body].position());
                PartState {
                    name: p.spec.name.clone(),
                    id: p.spec.id,
                    handle_id: p.spec.handle_id,
                    joint: p.spec.joint,
                    fraction: self.part_fraction(i),
                    initial_fraction: p.initial_fraction,
                    max_fraction: p.max_fraction,
                    min_fraction: p.min_fraction,
                    touched_front: p.touched_front,
                    touched_handle: p.touched_handle,
                    handle_in_contact: p.handle_in_contact,
                    world_from_part,
                    world_from_handle: world_from_part
                        * Isometry3::translation(
                            p.spec.handle.center_part.x,
                            p.spec.handle.center_part.y,
                            p.spec.handle.center_part.z,
                        ),
                }
            })
            .collect()
    }

    /// Whether the object with segmentation id `id` is inside the bin now.
    pub fn object_in_bin(&self, id: u16) -> bool {
        let Some(bin) = &self.bin else { return false };
        self.objects
            .iter()
            .find(|o| o.id == id)
            .is_some_and(|o| bin.contains(&Point3::from(from_rapier_vec(self.physics.bodies[o.body].center_of_mass()))))
    }

    /// Whether a finger touched the fixed carcass this episode.
    pub fn touched_carcass(&self) -> bool {
        self.touched_carcass
    }

    /// The simulation parameters.
    pub fn params(&self) -> &SimParams {
        &self.params
    }

    /// Simulated time since the episode started, s.
    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    /// Number of physics steps taken, settling included.
    pub fn physics_steps(&self) -> u64 {
        self.physics_steps
    }

    /// The wrist camera pose (the gripper body frame).
    pub fn world_from_camera(&self) -> Isometry3<f64> {
        from_rapier_pose(self.physics.bodies[self.gripper.palm].position())
    }

    /// Measured aperture, 0 = closed, 1 = open, from the finger joint positions.
    pub fn gripper_aperture(&self) -> f64 {
        let palm = self.physics.bodies[self.gripper.palm].position();
        let mut gap = 0.0;
        for f in self.gripper.fingers {
            let local = palm.inverse() * *self.physics.bodies[f].position();
            gap += f64::from(local.translation.x.abs()) - f64::from(gg::FINGER_HALF[0]);
        }
        (gap / gg::MAX_GAP_M).clamp(0.0, 1.0)
    }

    /// Executes one CAP step: moves the camera by `command`'s delta along a straight path over
    /// [`SimParams::action_duration_s`] while the fingers move towards the commanded aperture.
    pub fn step_action(&mut self, command: &EndEffectorCommand) {
        let goal = self.world_from_camera() * command.camera_from_target_camera;
        self.step_to(&goal, command.gripper);
    }

    /// Executes one step towards a camera pose in the world: a straight path from where the
    /// gripper is over [`SimParams::action_duration_s`], with the fingers moving towards
    /// `gripper` (0 closed, 1 open). The arm servo's force limit still applies.
    pub fn step_to(&mut self, world_from_camera_goal: &Isometry3<f64>, gripper: f64) {
        let t0 = std::time::Instant::now();
        let start = self.world_from_camera();
        self.gripper.commanded = gripper.clamp(0.0, 1.0);
        self.gripper.finger_goal_m = finger_q(self.gripper.commanded * gg::MAX_GAP_M);
        let n = self.params.substeps_per_action.max(1);
        for i in 0..n {
            #[allow(clippy::cast_precision_loss)]
            let s = (i + 1) as f64 / n as f64;
            let waypoint = start.lerp_slerp(world_from_camera_goal, s);
            self.substep(&waypoint);
        }
        self.timing.physics += t0.elapsed();
        self.timing.actions += 1;
        if let Some(slot) = &self.truth {
            slot.publish_scene(self.scene_truth());
        }
    }

    /// The last commanded aperture (0 closed, 1 open).
    pub fn commanded_gripper(&self) -> f64 {
        self.gripper.commanded
    }

    /// The table, if the scene has one.
    pub fn table(&self) -> Option<&TableSpec> {
        self.table.as_ref()
    }

    /// Wall-clock time spent so far.
    pub fn timing(&self) -> SimTiming {
        self.timing
    }

    fn substep(&mut self, waypoint: &Isometry3<f64>) {
        let dt = f64::from(self.physics.integration_parameters.dt);
        // Ramp the finger target at a finite speed; the motor force limit does the squeezing.
        let g = &mut self.gripper;
        let max_step = self.params.finger_speed_m_per_s * dt;
        g.finger_target_m += (g.finger_goal_m - g.finger_target_m).clamp(-max_step, max_step);
        #[allow(clippy::cast_possible_truncation)]
        let q = g.finger_target_m as f32;
        for j in g.joints {
            if let Some(joint) = self.physics.impulse_joints.get_mut(j, true) {
                joint.data.set_motor_position(JointAxis::LinX, q, FINGER_STIFFNESS, FINGER_DAMPING);
            }
        }
        self.couple_fingers(dt);
        // Arm servo: the velocity that reaches the waypoint in one substep, applied as a force
        // that the arm's force limit caps, so the gripper cannot push through the table.
        let palm = &mut self.physics.bodies[self.gripper.palm];
        let current = from_rapier_pose(palm.position());
        let err_t = waypoint.translation.vector - current.translation.vector;
        let err_r = (waypoint.rotation * current.rotation.inverse()).scaled_axis();
        let omega = err_r / dt;
        let com = from_rapier_vec(palm.center_of_mass());
        let v_com = err_t / dt + omega.cross(&(com - current.translation.vector));
        let mass = f64::from(palm.mass());
        let dv = v_com - from_rapier_vec(palm.linvel());
        let mut impulse = dv * mass;
        let cap = f64::from(self.params.arm_max_force_n) * dt;
        if impulse.norm() > cap {
            impulse *= cap / impulse.norm();
        }
        palm.apply_impulse(to_rapier_vec(&impulse), true);
        palm.set_angvel(to_rapier_vec(&omega), true);
        self.physics.step();
        self.physics_steps += 1;
        self.time_s += dt;
        self.update_contacts();
    }

    /// The fingers' linkage: a parallel gripper moves both fingers by the same amount. Two
    /// independent force-limited fingers squeezing an object balance anywhere, so the object
    /// and both fingers would drift sideways under any load across the grasp and slide out.
    /// Before each substep this removes the antisymmetric part of the fingers' motion relative
    /// to the palm and pulls their offsets back towards symmetric; the closing motion and the
    /// squeezing force are left to the finger motors.
    fn couple_fingers(&mut self, dt: f64) {
        let palm = &self.physics.bodies[self.gripper.palm];
        let world_from_palm = from_rapier_pose(palm.position());
        let axis = world_from_palm.rotation * Vector3::x();
        let (palm_v, palm_w) = (from_rapier_vec(palm.linvel()), from_rapier_vec(palm.angvel()));
        let palm_com = from_rapier_vec(palm.center_of_mass());
        // Per finger: its outward offset from the palm and its outward speed relative to it.
        let mut offset_m = [0.0; 2];
        let mut speed_m_per_s = [0.0; 2];
        for (k, (side, f)) in [-1.0, 1.0].into_iter().zip(self.gripper.fingers).enumerate() {
            let finger = &self.physics.bodies[f];
            let com = from_rapier_vec(finger.center_of_mass());
            let relative_v = from_rapier_vec(finger.linvel()) - (palm_v + palm_w.cross(&(com - palm_com)));
            speed_m_per_s[k] = side * relative_v.dot(&axis);
            offset_m[k] =
                side * (from_rapier_vec(finger.translation()) - world_from_palm.translation.vector).dot(&axis);
        }
        let asymmetry_m = (offset_m[0] - offset_m[1]) / 2.0;
        let asymmetry_speed = (speed_m_per_s[0] - speed_m_per_s[1]) / 2.0;
        let correction = -asymmetry_m * FINGER_LINKAGE_GAIN / dt - asymmetry_speed;
        // Finger 0 (side -1) gets +correction outward, finger 1 (side +1) -correction outward:
        // both move the same way along the axis, by -correction.
        for f in self.gripper.fingers {
            let finger = &mut self.physics.bodies[f];
            let v = from_rapier_vec(finger.linvel()) - axis * correction;
            finger.set_linvel(to_rapier_vec(&v), true);
        }
    }

    fn update_contacts(&mut self) {
        for o in &mut self.objects {
            o.in_contact = false;
        }
        for p in &mut self.parts {
            p.handle_in_contact = false;
        }
        for (k, fc) in self.gripper.finger_colliders.iter().enumerate() {
            for pair in self.physics.narrow_phase.contact_pairs_with(*fc) {
                if !pair.has_any_active_contact() {
                    continue;
                }
                let other = if pair.collider1 == *fc { pair.collider2 } else { pair.collider1 };
                let Some(collider) = self.physics.colliders.get(other) else { continue };
                let user = collider.user_data;
                if user >= USER_PART_BASE {
                    let i = ((user - USER_PART_BASE) / 2) as usize;
                    if let Some(p) = self.parts.get_mut(i) {
                        if (user - USER_PART_BASE) % 2 == 1 {
                            p.touched_handle = true;
                            p.handle_in_contact = true;
                        } else {
                            p.touched_front = true;
                        }
                    }
                } else if user == USER_CARCASS {
                    self.touched_carcass = true;
                } else if user >= USER_OBJECT_BASE {
                    let i = (user - USER_OBJECT_BASE) as usize;
                    if let Some(o) = self.objects.get_mut(i) {
                        o.in_contact = true;
                        o.touched = true;
                    }
                } else if (k == 0 && user == USER_FINGER_RIGHT) || (k == 1 && user == USER_FINGER_LEFT) {
                    self.fingers_touched_each_other = true;
                }
            }
        }
        for o in &mut self.objects {
            let z = f64::from(self.physics.bodies[o.body].center_of_mass().z);
            o.max_lift_m = o.max_lift_m.max(z - o.settled_z);
        }
        for i in 0..self.parts.len() {
            let f = self.part_fraction(i);
            let p = &mut self.parts[i];
            p.max_fraction = p.max_fraction.max(f);
            p.min_fraction = p.min_fraction.min(f);
        }
    }

    /// Whether the two fingers have touched each other this episode.
    pub fn fingers_touched_each_other(&self) -> bool {
        self.fingers_touched_each_other
    }

    /// The state of every object.
    pub fn object_states(&self) -> Vec<ObjectState> {
        self.objects
            .iter()
            .map(|o| {
                let body = &self.physics.bodies[o.body];
                ObjectState {
                    id: o.id,
                    name: o.name.clone(),
                    world_from_object: from_rapier_pose(body.position()),
                    lift_m: f64::from(body.center_of_mass().z) - o.settled_z,
                    max_lift_m: o.max_lift_m,
                    touched_by_fingers: o.touched,
                    in_finger_contact: o.in_contact,
                }
            })
            .collect()
    }

    /// The lowest point of the gripper's collision shapes in the world, m.
    pub fn gripper_lowest_point_z(&self) -> f64 {
        let mut lowest = f64::MAX;
        for body in [self.gripper.palm, self.gripper.fingers[0], self.gripper.fingers[1]] {
            for c in self.physics.bodies[body].colliders() {
                if let Some(col) = self.physics.colliders.get(*c) {
                    lowest = lowest.min(f64::from(col.compute_aabb().mins.z));
                }
            }
        }
        lowest
    }

    /// The grasp point between the finger pads in the world.
    pub fn world_tcp(&self) -> Point3<f64> {
        self.world_from_camera() * Point3::from(gg::TCP)
    }

    /// Renders the wrist camera: RGB, z-depth and segmentation.
    pub fn render(&mut self) -> Frame {
        let t0 = std::time::Instant::now();
        let camera = self.world_from_camera().cast::<f32>();
        let poses: Vec<Isometry3<f32>> = self
            .objects
            .iter()
            .map(|o| from_rapier_pose(self.physics.bodies[o.body].position()).cast::<f32>())
            .collect();
        let fingers: Vec<Isometry3<f32>> = self
            .gripper
            .fingers
            .iter()
            .map(|f| from_rapier_pose(self.physics.bodies[*f].position()).cast::<f32>())
            .collect();
        // Front to back (fingers, objects, table, floor): the z-test then rejects hidden pixels
        // before they are shaded, which is most of the table and floor.
        let mut items = Vec::with_capacity(self.objects.len() + 4);
        for pose in &fingers {
            items.push(RenderItem {
                mesh: &self.finger_mesh,
                world_from_mesh: *pose,
                material: &self.finger_material,
                segmentation_id: GRIPPER_ID,
            });
        }
        for (o, pose) in self.objects.iter().zip(&poses) {
            items.push(RenderItem {
                mesh: &o.mesh,
                world_from_mesh: *pose,
                material: &o.material,
                segmentation_id: o.id,
            });
        }
        let part_poses: Vec<Isometry3<f32>> =
            self.parts.iter().map(|p| from_rapier_pose(self.physics.bodies[p.body].position()).cast::<f32>()).collect();
        for (p, pose) in self.parts.iter().zip(&part_poses) {
            items.push(RenderItem {
                mesh: &p.handle_mesh,
                world_from_mesh: *pose,
                material: &p.spec.handle_material,
                segmentation_id: p.spec.handle_id,
            });
            items.push(RenderItem {
                mesh: &p.front_mesh,
                world_from_mesh: *pose,
                material: &p.spec.material,
                segmentation_id: p.spec.id,
            });
        }
        for (mesh, pose, material, id) in &self.statics {
            items.push(RenderItem { mesh, world_from_mesh: *pose, material, segmentation_id: *id });
        }
        items.push(RenderItem {
            mesh: &self.floor_mesh,
            world_from_mesh: Isometry3::identity(),
            material: &self.floor_material,
            segmentation_id: FLOOR_ID,
        });
        let intrinsics = self.params.intrinsics;
        let lighting = self.lighting;
        let frame = self.renderer.render(&intrinsics, &camera, &items, &lighting);
        self.timing.render += t0.elapsed();
        self.timing.frames += 1;
        frame
    }

    /// Renders the wrist camera and packs an observation, the camera where it truly is; with a
    /// truth handle out, the frame's truth (its segmentation, `target_id` as the task's target)
    /// is published beside it.
    pub fn observation(&mut self, target_id: Option<u16>) -> capstan_robots::Observation {
        self.observation_from(self.world_from_camera(), target_id)
    }

    /// [`Self::observation`] with the camera pose the robot believes it has (from odometry).
    pub fn observation_from(
        &mut self,
        believed_world_from_camera: Isometry3<f64>,
        target_id: Option<u16>,
    ) -> capstan_robots::Observation {
        let frame = self.render();
        if let Some(slot) = &self.truth {
            slot.publish_frame(self.frame_truth(frame.segmentation, target_id));
        }
        capstan_robots::Observation::new(
            frame.rgb,
            frame.depth,
            self.params.intrinsics,
            believed_world_from_camera,
            self.gripper_aperture(),
            self.time_s,
        )
    }

    /// Tells the world where the base carrying the gripper truly is (its truth reports it).
    pub fn set_world_from_base(&mut self, world_from_base: Option<Isometry3<f64>>) {
        self.world_from_base = world_from_base;
    }

    /// A handle to this world's ground truth (for the scorer, the recorder and the oracles):
    /// from now on every observation publishes its frame's truth and every step the scene's.
    pub fn truth_handle(&mut self) -> TruthHandle {
        let slot = self.truth.get_or_insert_with(TruthSlot::default).clone();
        slot.publish_scene(self.scene_truth());
        TruthHandle::new(slot)
    }

    /// The scene's state now: every object (lift, contact, in the bin, on the table) and every
    /// door's and drawer's opening.
    pub fn scene_truth(&self) -> SceneTruth {
        let objects = self
            .object_states()
            .into_iter()
            .zip(&self.objects)
            .map(|(o, sim)| {
                let centre = Point3::from(o.world_from_object.translation.vector);
                let on = |t: &TableSpec| {
                    let resting = centre.z - t.top_height_m <= sim.half_extents_m.max() + 0.02;
                    t.holds(&centre, 0.0, 0.25) && (resting || !o.in_finger_contact)
                };
                ObjectTruth {
                    in_bin: self.object_in_bin(o.id),
                    on_table: self.table.as_ref().is_some_and(on),
                    on_counter: self.counter.as_ref().is_some_and(on),
                    name: o.name,
                    id: o.id,
                    world_from_object: o.world_from_object,
                    lift_m: o.lift_m,
                    in_finger_contact: o.in_finger_contact,
                }
            })
            .collect();
        let parts =
            self.part_states().into_iter().map(|p| PartTruth { name: p.name, open_fraction: p.fraction }).collect();
        SceneTruth { objects, parts, world_from_base: self.world_from_base }
    }

    /// The truth of a frame whose segmentation is `segmentation`, with `target_id` as the
    /// task's target.
    fn frame_truth(&self, segmentation: capstan_robots::SegmentationImage, target_id: Option<u16>) -> FrameTruth {
        FrameTruth {
            timestamp_s: self.time_s,
            world_from_camera: self.world_from_camera(),
            segmentation,
            objects: self.frame_objects(),
            target_id,
            articulations: self.frame_articulations(),
            places: self.frame_places(),
            finger_contacts: self.finger_contacts(target_id),
        }
    }

    /// Every object's pose, size, grasp frame and world bounding box now.
    fn frame_objects(&self) -> Vec<FrameObject> {
        self.objects
            .iter()
            .map(|o| {
                let body = &self.physics.bodies[o.body];
                let (mut lo, mut hi) =
                    (Point3::new(f64::MAX, f64::MAX, f64::MAX), Point3::new(f64::MIN, f64::MIN, f64::MIN));
                for c in body.colliders() {
                    if let Some(col) = self.physics.colliders.get(*c) {
                        let aabb = col.compute_aabb();
                        lo = lo.inf(&Point3::from(from_rapier_vec(aabb.mins)));
                        hi = hi.sup(&Point3::from(from_rapier_vec(aabb.maxs)));
                    }
                }
                FrameObject {
                    id: o.id,
                    name: o.name.clone(),
                    world_from_object: from_rapier_pose(body.position()),
                    half_extents_m: o.half_extents_m,
                    grasp_center_object: o.grasp_center,
                    grasp_closing_axis_object: o.grasp_axis,
                    world_aabb_min_m: lo,
                    world_aabb_max_m: hi,
                }
            })
            .collect()
    }

    /// Every door and drawer: its joint, how far open it is, its and its handle's pose now.
    fn frame_articulations(&self) -> Vec<FrameArticulation> {
        self.part_states()
            .into_iter()
            .zip(&self.parts)
            .map(|(state, part)| {
                let spec = &part.spec;
                let joint = match spec.joint {
                    PartJoint::Hinge(side) => ArticulationJoint::Revolute {
                        hinge_point_world: state.world_from_part * spec.hinge_point_part(),
                        // The hinge axis turns with nothing: it is fixed in the cabinet.
                        axis_world: part.world_from_part_closed.rotation * spec.hinge_axis_cabinet(side).into_inner(),
                    },
                    PartJoint::Slide => ArticulationJoint::Prismatic {
                        axis_world: part.world_from_part_closed.rotation * -Vector3::y(),
                    },
                };
                FrameArticulation {
                    id: spec.id,
                    handle_id: spec.handle_id,
                    name: spec.name.clone(),
                    handle_name: spec.handle_name(),
                    joint,
                    fraction: state.fraction,
                    range: spec.range,
                    world_from_part: state.world_from_part,
                    world_from_handle: state.world_from_handle,
                    handle_closing_axis_part: spec.handle.closing_axis_part(),
                }
            })
            .collect()
    }

    /// The bin's and the table's world bounding boxes.
    fn frame_places(&self) -> Vec<FramePlace> {
        let surfaces = self
            .table
            .iter()
            .map(|t| (t, TABLE_ID, "table"))
            .chain(self.counter.iter().map(|t| (t, COUNTER_ID, "counter")));
        let table = surfaces.map(|(t, id, name)| {
            let top = t.world_from_top();
            let (mut lo, mut hi) =
                (Point3::new(f64::MAX, f64::MAX, f64::MAX), Point3::new(f64::MIN, f64::MIN, f64::MIN));
            for sx in [-1.0, 1.0] {
                for sy in [-1.0, 1.0] {
                    for z in [-2.0 * t.half_extents_m.z, 0.0] {
                        let p = top * Point3::new(sx * t.half_extents_m.x, sy * t.half_extents_m.y, z);
                        lo = lo.inf(&p);
                        hi = hi.sup(&p);
                    }
                }
            }
            FramePlace { id, name: name.into(), world_aabb_min_m: lo, world_aabb_max_m: hi }
        });
        self.bin
            .iter()
            .map(|b| {
                let boxes = b.boxes();
                let lo = boxes.iter().fold(Point3::new(f64::MAX, f64::MAX, f64::MAX), |acc, (c, h)| acc.inf(&(c - h)));
                let hi = boxes.iter().fold(Point3::new(f64::MIN, f64::MIN, f64::MIN), |acc, (c, h)| acc.sup(&(c + h)));
                FramePlace { id: BIN_ID, name: "bin".into(), world_aabb_min_m: lo, world_aabb_max_m: hi }
            })
            .chain(table)
            .collect()
    }

    /// Where the fingers touch objects, fronts and handles now: for each finger and each
    /// collider it touches, the deepest point of contact, from the shapes' current poses (the
    /// solver's cached manifold points can be a step old).
    fn finger_contacts(&self, target_id: Option<u16>) -> Vec<FingerContact> {
        let mut out = Vec::new();
        for (k, fc) in self.gripper.finger_colliders.iter().enumerate() {
            let Some(finger) = self.physics.colliders.get(*fc) else { continue };
            for pair in self.physics.narrow_phase.contact_pairs_with(*fc) {
                let other = if pair.collider1 == *fc { pair.collider2 } else { pair.collider1 };
                let Some(o) = self.physics.colliders.get(other) else { continue };
                let Some((other_id, on_target)) = self.contact_id(o.user_data, target_id) else { continue };
                let contact = rapier3d::parry::query::contact(
                    finger.position(),
                    finger.shape(),
                    o.position(),
                    o.shape(),
                    CONTACT_POINT_MAX_GAP_M,
                );
                if let Ok(Some(c)) = contact {
                    out.push(FingerContact {
                        finger: u8::try_from(k).unwrap_or(u8::MAX),
                        other_id,
                        on_target,
                        point_world: Point3::from((from_rapier_vec(c.point1) + from_rapier_vec(c.point2)) / 2.0),
                    });
                }
            }
        }
        out
    }

    /// The segmentation id of a collider's owner (an object, a front or a handle) and whether
    /// it is the target; `None` for anything else (the carcass, the other finger, the table).
    fn contact_id(&self, user: u128, target_id: Option<u16>) -> Option<(u16, bool)> {
        if user >= USER_PART_BASE {
            let i = usize::try_from((user - USER_PART_BASE) / 2).ok()?;
            let spec = &self.parts.get(i)?.spec;
            let id = if (user - USER_PART_BASE) % 2 == 1 { spec.handle_id } else { spec.id };
            Some((id, target_id == Some(spec.id)))
        } else if user >= USER_OBJECT_BASE {
            let id = self.objects.get(usize::try_from(user - USER_OBJECT_BASE).ok()?)?.id;
            Some((id, target_id == Some(id)))
        } else {
            None
        }
    }
}

/// Adds boxes (centre, half extents, in `body`'s frame) as colliders of a fixed body, and returns
/// their render mesh in the same frame.
fn add_fixed_boxes(
    physics: &mut PhysicsWorld,
    body: RigidBodyHandle,
    boxes: &[(Point3<f64>, Vector3<f64>)],
    user: u128,
) -> Mesh {
    let mut mesh = Mesh::default();
    for (c, h) in boxes {
        #[allow(clippy::cast_possible_truncation)]
        let (cf, hf) = (c.cast::<f32>(), h.cast::<f32>());
        physics.colliders.insert_with_parent(
            ColliderBuilder::cuboid(hf.x, hf.y, hf.z)
                .translation(rapier3d::math::Vector::new(cf.x, cf.y, cf.z))
                .friction(0.6)
                .user_data(user),
            body,
            &mut physics.bodies,
        );
        mesh.append(&Mesh::cuboid(hf), &Isometry3::translation(cf.x, cf.y, cf.z));
    }
    mesh
}

/// Collision boxes (pose in the part frame, half extents) of a part's front (with a drawer's box)
/// and of its handle.
type Boxes = Vec<(Isometry3<f64>, Vector3<f64>)>;

fn part_shapes(spec: &PartSpec) -> (Boxes, Boxes) {
    let h = spec.panel_half_m;
    let mut front = vec![(Isometry3::identity(), h)];
    if spec.joint == PartJoint::Slide {
        // The drawer box behind the front: bottom, two sides, back, each 1 cm thick.
        let t = 0.005;
        let d = spec.drawer_depth_m;
        let (w, hh) = (h.x - 0.03, h.z - 0.02);
        let y0 = h.y;
        let floor_z = -h.z + crate::furniture::DRAWER_BOTTOM_M;
        front.push((Isometry3::translation(0.0, y0 + d / 2.0, floor_z - t), Vector3::new(w, d / 2.0, t)));
        front.push((Isometry3::translation(-w + t, y0 + d / 2.0, 0.0), Vector3::new(t, d / 2.0, hh - 0.01)));
        front.push((Isometry3::translation(w - t, y0 + d / 2.0, 0.0), Vector3::new(t, d / 2.0, hh - 0.01)));
        front.push((Isometry3::translation(0.0, y0 + d - t, 0.0), Vector3::new(w, t, hh - 0.01)));
    }
    let g = &spec.handle;
    let c = g.center_part;
    let face_y = -h.y;
    let mut handle = Vec::new();
    match g.kind {
        HandleKind::Bar => {
            let (long, thick) = (g.half_length_m, g.half_thickness_m);
            let grip = if g.vertical { Vector3::new(thick, thick, long) } else { Vector3::new(long, thick, thick) };
            handle.push((Isometry3::translation(c.x, c.y, c.z), grip));
            // Two posts from the face to the grip.
            let post_len = (c.y - face_y).abs() / 2.0;
            for s in [-1.0, 1.0] {
                let off = s * (long - 0.008);
                let (px, pz) = if g.vertical { (c.x, c.z + off) } else { (c.x + off, c.z) };
                handle.push((Isometry3::translation(px, face_y - post_len, pz), Vector3::new(0.005, post_len, 0.005)));
            }
        }
        HandleKind::Knob => {
            // A cylinder along -y from the face to just past the grip centre (x: radius, y: half length).
            let half_len = (c.y - face_y).abs() / 2.0 + g.half_thickness_m / 2.0;
            handle.push((
                Isometry3::translation(c.x, face_y - half_len, c.z),
                Vector3::new(g.half_length_m, half_len, g.half_length_m),
            ));
        }
        HandleKind::EdgeGrip => {
            let depth = (c.y - face_y).abs() + 0.012;
            let lip = if g.vertical {
                Vector3::new(g.half_thickness_m, depth / 2.0, g.half_length_m)
            } else {
                Vector3::new(g.half_length_m, depth / 2.0, g.half_thickness_m)
            };
            handle.push((Isometry3::translation(c.x, face_y - depth / 2.0, c.z), lip));
        }
    }
    (front, handle)
}
