//! How often a grasped object stays in the fingers while the hand turns about the vertical, as a
//! base turning in place turns it. Objects of one family are taken from seeded Pick scenes,
//! grasped from above across their narrow side, lifted 0.2 m and turned about an axis
//! `--radius` away, `--turn` rad per action step for `--steps` steps.
//!
//! ```text
//! cargo run --release -p capstan-sim --example hold_while_turning -- --family mug
//! cargo run --release -p capstan-sim --example hold_while_turning -- --family mug --contact-hz 120
//! ```
//!
//! It is an experiment on the simulator's contacts, so it places the hand from the object's true
//! pose: nothing here is a policy.

use std::f64::consts::FRAC_PI_2;

use capstan_sim::world::gripper_geometry::TCP;
use capstan_sim::{PickSceneConfig, SimParams, SimWorld, generate_pick_scene};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

/// The settings, from `--name value` pairs.
struct Settings {
    family: String,
    objects: usize,
    turn_rad: f64,
    radius_m: f64,
    steps: usize,
    contact_hz: f32,
}

fn settings() -> Result<Settings, String> {
    let mut s =
        Settings { family: "mug".into(), objects: 38, turn_rad: 0.04, radius_m: 0.5, steps: 120, contact_hz: 60.0 };
    let args: Vec<String> = std::env::args().skip(1).collect();
    for pair in args.chunks(2) {
        let [name, value] = pair else { return Err(format!("{} has no value", pair[0])) };
        let bad = |e: &dyn std::fmt::Display| format!("{name} {value}: {e}");
        match name.as_str() {
            "--family" => s.family.clone_from(value),
            "--objects" => s.objects = value.parse().map_err(|e| bad(&e))?,
            "--turn" => s.turn_rad = value.parse().map_err(|e| bad(&e))?,
            "--radius" => s.radius_m = value.parse().map_err(|e| bad(&e))?,
            "--steps" => s.steps = value.parse().map_err(|e| bad(&e))?,
            "--contact-hz" => s.contact_hz = value.parse().map_err(|e| bad(&e))?,
            _ => {
                return Err(format!(
                    "unknown {name}; settings: --family mug|bowl|bag|can|bottle|box|ball|capsule|rock, --objects N, \
                     --turn RAD, --radius M, --steps N, --contact-hz HZ"
                ));
            }
        }
    }
    Ok(s)
}

/// The camera pose that puts the grasp point at `tcp` with the camera turned `rotation`.
fn camera_for(tcp: &Point3<f64>, rotation: UnitQuaternion<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::from(tcp.coords - rotation * Vector3::from(TCP)), rotation)
}

/// Whether object `id` is between the fingers, and its pose in the camera frame.
fn in_hand(world: &SimWorld, id: u16) -> (bool, Isometry3<f64>) {
    let object = world.object_states().into_iter().find(|o| o.id == id);
    object.map_or((false, Isometry3::identity()), |o| {
        (o.in_finger_contact, world.world_from_camera().inverse() * o.world_from_object)
    })
}

fn main() {
    let s = match settings() {
        Ok(s) => s,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(2);
        }
    };
    let params = SimParams { contact_natural_frequency_hz: s.contact_hz, ..SimParams::default() };
    let (mut grasped, mut kept, mut turned_in_hand_deg) = (0, 0, Vec::new());
    let scene_config = PickSceneConfig { distractors_max: 0, ..PickSceneConfig::default() };
    let scenes = (0..2000u64).filter_map(|seed| generate_pick_scene(seed, &scene_config).ok());
    for scene in scenes.filter(|sc| sc.target().model.family.noun() == s.family).take(s.objects) {
        let target = scene.target();
        let mut world = SimWorld::new(&scene.world_spec(), params.clone());
        // From above, the fingers closing across the object's y (a mug's handle points along x).
        let yaw = target.world_from_object.rotation.euler_angles().2;
        let down = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw + FRAC_PI_2)
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        let grasp = Point3::from(target.world_from_object.translation.vector);
        let above = grasp + Vector3::z() * 0.15;
        for _ in 0..20 {
            world.step_to(&camera_for(&above, down), 1.0);
        }
        for k in 1..=15 {
            #[allow(clippy::cast_precision_loss)]
            let tcp = above + (grasp - above) * (f64::from(k) / 15.0);
            world.step_to(&camera_for(&tcp, down), 1.0);
        }
        for _ in 0..8 {
            world.step_to(&camera_for(&grasp, down), 0.0);
        }
        let lifted = grasp + Vector3::z() * 0.2;
        for k in 1..=10 {
            world.step_to(&camera_for(&(grasp + (lifted - grasp) * (f64::from(k) / 10.0)), down), 0.0);
        }
        let (held, before) = in_hand(&world, target.id);
        if !held {
            continue;
        }
        grasped += 1;
        let pivot = lifted - Vector3::y() * s.radius_m;
        for k in 1..=s.steps {
            #[allow(clippy::cast_precision_loss)]
            let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), s.turn_rad * k as f64);
            world.step_to(&camera_for(&(pivot + turn * (lifted - pivot)), turn * down), 0.0);
        }
        let (held, after) = in_hand(&world, target.id);
        if held {
            kept += 1;
            turned_in_hand_deg.push((before.rotation.inverse() * after.rotation).angle().to_degrees());
        }
    }
    turned_in_hand_deg.sort_by(f64::total_cmp);
    let median = turned_in_hand_deg.get(turned_in_hand_deg.len() / 2).copied().unwrap_or(f64::NAN);
    #[allow(clippy::cast_precision_loss)]
    let total_rad = s.turn_rad * s.steps as f64;
    println!(
        "{}: {kept} of {grasped} grasped stayed in the hand through a {total_rad:.2} rad turn ({} rad per step, \
         {} m from the axis, contacts at {} Hz); median turn in the hand of those kept {median:.1} deg",
        s.family, s.turn_rad, s.radius_m, s.contact_hz
    );
}
