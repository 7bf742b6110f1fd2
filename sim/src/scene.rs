//! Seeded tabletop Pick scenes.

use nalgebra::{Isometry3, Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::objects::{COLORS, ObjectFamily, ObjectModel, sample_object};
use crate::render::{Lighting, Material, Pattern};
use crate::{Error, Result};

/// Segmentation id of the floor.
pub const FLOOR_ID: u16 = 1;
/// Segmentation id of the table.
pub const TABLE_ID: u16 = 2;
/// Segmentation id of the gripper.
pub const GRIPPER_ID: u16 = 3;
/// Segmentation id of a cabinet's carcass.
pub const CARCASS_ID: u16 = 4;
/// Segmentation id of the bin.
pub const BIN_ID: u16 = 5;
/// Segmentation id of a kitchen counter (a second surface beside the table).
pub const COUNTER_ID: u16 = 6;
/// Segmentation id of the first movable object.
pub const FIRST_OBJECT_ID: u16 = 10;

/// How Pick scenes are generated.
#[derive(Debug, Clone, PartialEq)]
pub struct PickSceneConfig {
    /// Fewest distractors (default 0).
    pub distractors_min: usize,
    /// Most distractors (default 4).
    pub distractors_max: usize,
    /// Range of the start position across the view, metres (default 0.16, as in the paper).
    pub start_jitter_horizontal_m: f64,
    /// Range of the start height, metres (default 0.11, as in the paper).
    pub start_jitter_vertical_m: f64,
    /// Whether a bin stands on the floor next to the table (default false).
    pub with_bin: bool,
}

impl Default for PickSceneConfig {
    fn default() -> Self {
        Self {
            distractors_min: 0,
            distractors_max: 4,
            start_jitter_horizontal_m: 0.16,
            start_jitter_vertical_m: 0.11,
            with_bin: false,
        }
    }
}

/// An open-topped bin standing on the floor, named "bin".
#[derive(Debug, Clone)]
pub struct BinSpec {
    /// Centre of its bottom, on the floor, m.
    pub bottom_center_m: Point3<f64>,
    /// Half the inner width (x) and depth (y), m.
    pub inner_half_m: (f64, f64),
    /// Height of the walls, m.
    pub height_m: f64,
    /// Wall thickness, m.
    pub wall_m: f64,
    /// Look.
    pub material: Material,
}

impl BinSpec {
    /// The bin's walls and bottom as boxes (centre, half extents), world frame.
    pub fn boxes(&self) -> Vec<(Point3<f64>, Vector3<f64>)> {
        let c = self.bottom_center_m;
        let (hx, hy) = self.inner_half_m;
        let (h, t) = (self.height_m, self.wall_m);
        vec![
            (c + Vector3::new(0.0, 0.0, t / 2.0), Vector3::new(hx + t, hy + t, t / 2.0)),
            (c + Vector3::new(hx + t / 2.0, 0.0, h / 2.0), Vector3::new(t / 2.0, hy + t, h / 2.0)),
            (c + Vector3::new(-hx - t / 2.0, 0.0, h / 2.0), Vector3::new(t / 2.0, hy + t, h / 2.0)),
            (c + Vector3::new(0.0, hy + t / 2.0, h / 2.0), Vector3::new(hx, t / 2.0, h / 2.0)),
            (c + Vector3::new(0.0, -hy - t / 2.0, h / 2.0), Vector3::new(hx, t / 2.0, h / 2.0)),
        ]
    }

    /// Whether a point is inside the bin (within its walls, below its rim), world frame.
    pub fn contains(&self, p: &Point3<f64>) -> bool {
        let d = p - self.bottom_center_m;
        d.x.abs() < self.inner_half_m.0 && d.y.abs() < self.inner_half_m.1 && d.z > 0.0 && d.z < self.height_m
    }
}

impl PickSceneConfig {
    /// Largest number of distractors a scene can hold.
    pub const MAX_DISTRACTORS: usize = 8;

    /// Checks the ranges.
    pub fn validate(&self) -> Result<()> {
        if self.distractors_min > self.distractors_max {
            return Err(Error::InvalidConfig(format!(
                "distractor range {}-{} is empty",
                self.distractors_min, self.distractors_max
            )));
        }
        if self.distractors_max > Self::MAX_DISTRACTORS {
            return Err(Error::InvalidConfig(format!(
                "at most {} distractors fit on the table, {} asked",
                Self::MAX_DISTRACTORS,
                self.distractors_max
            )));
        }
        for (name, v) in [("horizontal", self.start_jitter_horizontal_m), ("vertical", self.start_jitter_vertical_m)] {
            if !(0.0..=0.3).contains(&v) {
                return Err(Error::InvalidConfig(format!("{name} start jitter {v} m outside 0..0.3 m")));
            }
        }
        Ok(())
    }
}

/// The table.
#[derive(Debug, Clone)]
pub struct TableSpec {
    /// Half extents of the table top (x, y) and half its thickness (z), metres.
    pub half_extents_m: Vector3<f64>,
    /// Height of the top surface above the floor, metres.
    pub top_height_m: f64,
    /// Look of the top.
    pub material: Material,
    /// Friction coefficient of the top.
    pub friction: f32,
    /// Where the centre of the top is in the world's x and y, m.
    pub center_xy_m: [f64; 2],
    /// Turn of the table about the world z axis, rad.
    pub yaw_rad: f64,
}

impl TableSpec {
    /// The frame at the centre of the top surface, x and y along the table's edges, z up.
    pub fn world_from_top(&self) -> Isometry3<f64> {
        Isometry3::new(
            Vector3::new(self.center_xy_m[0], self.center_xy_m[1], self.top_height_m),
            Vector3::z() * self.yaw_rad,
        )
    }

    /// Whether a world point lies over the top (within `margin_m` of its edges, inward) and at
    /// most `above_m` above it.
    pub fn holds(&self, p: &Point3<f64>, margin_m: f64, above_m: f64) -> bool {
        let local = self.world_from_top().inverse() * p;
        local.x.abs() < self.half_extents_m.x - margin_m
            && local.y.abs() < self.half_extents_m.y - margin_m
            && local.z > -0.01
            && local.z < above_m
    }
}

/// An object placed in a scene.
#[derive(Debug, Clone)]
pub struct PlacedObject {
    /// Segmentation id.
    pub id: u16,
    /// Unique readable name ("red mug").
    pub name: String,
    /// Shape, look and physical properties.
    pub model: ObjectModel,
    /// Initial pose of the object frame.
    pub world_from_object: Isometry3<f64>,
}

/// A generated Pick scene.
#[derive(Debug, Clone)]
pub struct PickScene {
    /// The seed it was generated from.
    pub seed: u64,
    /// The table, centred at the world origin in x and y.
    pub table: TableSpec,
    /// Look of the floor.
    pub floor_material: Material,
    /// Objects; the target is `objects[target_index]`.
    pub objects: Vec<PlacedObject>,
    /// Index of the target in `objects`.
    pub target_index: usize,
    /// Start pose of the wrist camera.
    pub world_from_camera_start: Isometry3<f64>,
    /// Lighting.
    pub lighting: Lighting,
    /// A bin next to the table, if asked for.
    pub bin: Option<BinSpec>,
}

impl PickScene {
    /// The view of this scene the physics world is built from.
    pub fn world_spec(&self) -> crate::world::WorldSpec<'_> {
        crate::world::WorldSpec {
            table: Some(&self.table),
            floor_material: self.floor_material,
            objects: &self.objects,
            cabinets: &[],
            counter: None,
            bin: self.bin.as_ref(),
            world_from_camera_start: self.world_from_camera_start,
            lighting: self.lighting,
        }
    }

    /// The target object.
    pub fn target(&self) -> &PlacedObject {
        &self.objects[self.target_index]
    }

    /// Number of distractors.
    pub fn num_distractors(&self) -> usize {
        self.objects.len() - 1
    }
}

fn random_color(rng: &mut impl Rng) -> [f32; 3] {
    [rng.random_range(0.1..0.95), rng.random_range(0.1..0.95), rng.random_range(0.1..0.95)]
}

fn surface_material(rng: &mut impl Rng) -> Material {
    let base = random_color(rng);
    let accent = base.map(|c| c * rng.random_range(0.5..0.9f32));
    let pattern = match rng.random_range(0..4u8) {
        0 => Pattern::Wood { period_m: rng.random_range(0.01..0.04) },
        1 => Pattern::Checker { cell_m: rng.random_range(0.03..0.12) },
        2 => Pattern::Noise { scale_m: rng.random_range(0.01..0.05) },
        _ => Pattern::Stripes { period_m: rng.random_range(0.02..0.1), axis: rng.random_range(0..2) },
    };
    Material { base, accent, pattern }
}

/// A camera pose at `eye` looking at `target` (moved to the robot abstraction: the robot's own
/// code aims its camera with it too).
pub use capstan_robots::look_at;

/// Generates the Pick scene of a seed.
pub fn generate_pick_scene(seed: u64, config: &PickSceneConfig) -> Result<PickScene> {
    config.validate()?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let table = TableSpec {
        half_extents_m: Vector3::new(rng.random_range(0.35..0.6), rng.random_range(0.3..0.45), 0.02),
        top_height_m: rng.random_range(0.7..0.8),
        material: surface_material(&mut rng),
        friction: rng.random_range(0.5..0.9),
        center_xy_m: [0.0, 0.0],
        yaw_rad: 0.0,
    };
    let floor_material = surface_material(&mut rng);
    let distractors = rng.random_range(config.distractors_min..=config.distractors_max);
    let mut objects: Vec<PlacedObject> = Vec::with_capacity(distractors + 1);
    let mut used_names = std::collections::BTreeSet::new();
    let mut placed_discs: Vec<(f64, f64, f64)> = Vec::new();
    let target_xy = (rng.random_range(-0.06..0.06), rng.random_range(-0.05..0.05));
    let mut attempts = 0;
    while objects.len() < distractors + 1 && attempts < 200 {
        attempts += 1;
        let family = ObjectFamily::ALL[rng.random_range(0..ObjectFamily::ALL.len())];
        let color = rng.random_range(0..COLORS.len());
        let name = format!("{} {}", COLORS[color].0, family.noun());
        if used_names.contains(&name) {
            continue;
        }
        let model = sample_object(family, color, &mut rng);
        let radius = model.half_extents_m.xy().norm() + 0.015;
        let (x, y): (f64, f64) = if objects.is_empty() {
            target_xy
        } else {
            (target_xy.0 + rng.random_range(-0.22..0.22), target_xy.1 + rng.random_range(-0.16..0.16))
        };
        let on_table = x.abs() + radius < table.half_extents_m.x && y.abs() + radius < table.half_extents_m.y;
        let clear = placed_discs.iter().all(|(px, py, pr)| ((x - px).powi(2) + (y - py).powi(2)).sqrt() > pr + radius);
        if !on_table || !clear {
            continue;
        }
        let yaw = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
        // Drop objects from 2 mm above the table so that they settle without interpenetration.
        let z = table.top_height_m + model.half_extents_m.z + 0.002;
        let world_from_object = Isometry3::new(Vector3::new(x, y, z), Vector3::z() * yaw);
        #[allow(clippy::cast_possible_truncation)]
        let id = FIRST_OBJECT_ID + objects.len() as u16;
        used_names.insert(name.clone());
        placed_discs.push((x, y, radius));
        objects.push(PlacedObject { id, name, model, world_from_object });
    }
    let target = &objects[0];
    let target_point = target.world_from_object * target.model.grasp_center;
    // Start behind the target and above it, looking at it, jittered like the paper's 16 x 11 cm.
    let azimuth = rng.random_range(-0.35..0.35f64);
    let back = rng.random_range(0.26..0.32);
    let up = rng.random_range(0.25..0.30);
    let lateral = rng.random_range(-0.5..0.5) * config.start_jitter_horizontal_m;
    let vertical = rng.random_range(-0.5..0.5) * config.start_jitter_vertical_m;
    let dir = Vector3::new(azimuth.sin(), -azimuth.cos(), 0.0);
    let side = Vector3::new(-dir.y, dir.x, 0.0);
    let eye = target_point + dir * back + side * lateral + Vector3::z() * (up + vertical);
    let look = target_point + Vector3::new(rng.random_range(-0.02..0.02), rng.random_range(-0.02..0.02), 0.0);
    let world_from_camera_start = look_at(&eye, &look);
    let lighting = Lighting {
        towards_light_world: nalgebra::Vector3::new(
            rng.random_range(-0.6..0.6f32),
            rng.random_range(-0.6..0.6f32),
            1.0,
        )
        .normalize(),
        ambient: rng.random_range(0.25..0.45),
        background: random_color(&mut rng),
    };
    // The bin draws from its own generator, so that asking for one changes nothing else.
    let bin = config.with_bin.then(|| {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xb1_0000_0000);
        let inner = (rng.random_range(0.11..0.15), rng.random_range(0.11..0.15));
        BinSpec {
            bottom_center_m: Point3::new(
                table.half_extents_m.x + inner.0 + 0.08,
                target_xy.1 + rng.random_range(-0.08..0.08),
                0.0,
            ),
            inner_half_m: inner,
            height_m: rng.random_range(0.28..0.38),
            wall_m: 0.012,
            material: surface_material(&mut rng),
        }
    });
    Ok(PickScene { seed, table, floor_material, objects, target_index: 0, world_from_camera_start, lighting, bin })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scenes_are_seeded_and_names_unique() {
        let cfg = PickSceneConfig { distractors_min: 4, distractors_max: 4, ..PickSceneConfig::default() };
        for seed in 0..40 {
            let a = generate_pick_scene(seed, &cfg).unwrap();
            let b = generate_pick_scene(seed, &cfg).unwrap();
            assert_eq!(a.objects.len(), b.objects.len());
            assert_eq!(a.world_from_camera_start, b.world_from_camera_start);
            let names: std::collections::BTreeSet<_> = a.objects.iter().map(|o| o.name.clone()).collect();
            assert_eq!(names.len(), a.objects.len());
            assert_eq!(a.objects.len(), 5, "seed {seed} placed {}", a.objects.len());
        }
    }

    #[test]
    fn bad_ranges_are_rejected() {
        let cfg = PickSceneConfig { distractors_min: 3, distractors_max: 1, ..PickSceneConfig::default() };
        assert!(matches!(generate_pick_scene(0, &cfg), Err(Error::InvalidConfig(_))));
        let cfg = PickSceneConfig { distractors_max: 50, ..PickSceneConfig::default() };
        assert!(generate_pick_scene(0, &cfg).is_err());
    }

    #[test]
    fn look_at_points_the_optical_axis_at_the_target() {
        let eye = Point3::new(0.0, -0.3, 1.0);
        let target = Point3::new(0.05, 0.0, 0.75);
        let pose = look_at(&eye, &target);
        let t_cam = pose.inverse() * target;
        assert!(t_cam.x.abs() < 1e-9 && t_cam.y.abs() < 1e-9 && t_cam.z > 0.0);
        // Image "down" points down in the world.
        assert!((pose.rotation * Vector3::y()).z < 0.0);
    }
}
