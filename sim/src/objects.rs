//! The procedural object library: eight shape families with randomised size, mass, friction and
//! look. Every object is sized so that one horizontal direction fits between the open fingers.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::Rng;
use rapier3d::geometry::SharedShape;

use crate::mesh::Mesh;
use crate::render::{Material, Pattern};
use crate::util::to_rapier_pose;

/// A shape family of the object library.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum ObjectFamily {
    /// A rectangular box.
    Box,
    /// A standing cylinder, like a can.
    Cylinder,
    /// A ball.
    Sphere,
    /// A capsule lying on its side.
    Capsule,
    /// A bottle: body, shoulder and neck.
    Bottle,
    /// A mug with a handle.
    Mug,
    /// A small open bowl.
    Bowl,
    /// An irregular convex rock-like shape.
    Irregular,
    /// A standing bag with a sealed top, like a bag of coffee beans (only when a scene asks for
    /// it: not among the random families).
    Bag,
}

impl ObjectFamily {
    /// Every family, in a fixed order.
    pub const ALL: [ObjectFamily; 8] = [
        ObjectFamily::Box,
        ObjectFamily::Cylinder,
        ObjectFamily::Sphere,
        ObjectFamily::Capsule,
        ObjectFamily::Bottle,
        ObjectFamily::Mug,
        ObjectFamily::Bowl,
        ObjectFamily::Irregular,
    ];

    /// The noun used in object names.
    pub fn noun(self) -> &'static str {
        match self {
            ObjectFamily::Box => "box",
            ObjectFamily::Cylinder => "can",
            ObjectFamily::Sphere => "ball",
            ObjectFamily::Capsule => "capsule",
            ObjectFamily::Bottle => "bottle",
            ObjectFamily::Mug => "mug",
            ObjectFamily::Bowl => "bowl",
            ObjectFamily::Irregular => "rock",
            ObjectFamily::Bag => "bag",
        }
    }

    /// The family's name in filters and reports ("box", "cylinder", "mug", ...).
    pub fn name(self) -> &'static str {
        match self {
            ObjectFamily::Box => "box",
            ObjectFamily::Cylinder => "cylinder",
            ObjectFamily::Sphere => "sphere",
            ObjectFamily::Capsule => "capsule",
            ObjectFamily::Bottle => "bottle",
            ObjectFamily::Mug => "mug",
            ObjectFamily::Bowl => "bowl",
            ObjectFamily::Irregular => "irregular",
            ObjectFamily::Bag => "bag",
        }
    }

    /// The family of a [`name`](Self::name) or [`noun`](Self::noun), case-insensitively.
    pub fn from_name(name: &str) -> Option<ObjectFamily> {
        let name = name.trim().to_ascii_lowercase();
        ObjectFamily::ALL.iter().chain(&[ObjectFamily::Bag]).copied().find(|f| f.name() == name || f.noun() == name)
    }
}

/// The kinds of pattern objects are drawn with ([`Pattern::kind`]), in the order [`sample_object`]
/// picks them.
pub const OBJECT_PATTERN_KINDS: [&str; 4] =
    [Pattern::KINDS[0], Pattern::KINDS[2], Pattern::KINDS[3], Pattern::KINDS[1]];

/// Named colours objects are drawn in.
pub const COLORS: [(&str, [f32; 3]); 12] = [
    ("red", [0.80, 0.08, 0.07]),
    ("green", [0.10, 0.60, 0.15]),
    ("blue", [0.08, 0.20, 0.80]),
    ("yellow", [0.92, 0.80, 0.05]),
    ("orange", [0.95, 0.42, 0.04]),
    ("purple", [0.45, 0.12, 0.60]),
    ("white", [0.90, 0.90, 0.88]),
    ("black", [0.06, 0.06, 0.07]),
    ("pink", [0.95, 0.45, 0.65]),
    ("brown", [0.42, 0.25, 0.10]),
    ("grey", [0.45, 0.46, 0.48]),
    ("teal", [0.05, 0.50, 0.50]),
];

/// A generated object: its look, its collision shapes and what a grasp should do with it.
/// The object frame has its origin at the centre of its bounding box, z up.
#[derive(Debug, Clone)]
pub struct ObjectModel {
    /// The family.
    pub family: ObjectFamily,
    /// Render mesh in the object frame.
    pub mesh: Mesh,
    /// Collision shapes with their poses in the object frame.
    pub shapes: Vec<(Isometry3<f32>, SharedShape)>,
    /// Half extents of the bounding box.
    pub half_extents_m: Vector3<f64>,
    /// Grasp centre in the object frame.
    pub grasp_center: Point3<f64>,
    /// Closing direction in the object frame (horizontal, unit).
    pub grasp_axis: Vector3<f64>,
    /// Mass, kg.
    pub mass_kg: f32,
    /// Friction coefficient.
    pub friction: f32,
    /// Look.
    pub material: Material,
    /// Index into [`COLORS`].
    pub color_index: usize,
}

fn z_up_cylinder(half_height: f32, radius: f32, z: f32) -> (Isometry3<f32>, SharedShape) {
    // Rapier's cylinders run along y; turn them to z.
    let rot = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f32::consts::FRAC_PI_2);
    (Isometry3::from_parts(Translation3::new(0.0, 0.0, z), rot), SharedShape::cylinder(half_height, radius))
}

fn at(x: f32, y: f32, z: f32) -> Isometry3<f32> {
    Isometry3::translation(x, y, z)
}

/// Samples an object of `family` with a colour from [`COLORS`].
pub fn sample_object(family: ObjectFamily, color_index: usize, rng: &mut impl Rng) -> ObjectModel {
    let seg = 24;
    let (mesh, shapes, half, grasp_center, grasp_axis) = match family {
        ObjectFamily::Box => {
            let hx = rng.random_range(0.015..0.034f32);
            let hy = rng.random_range(hx..0.06f32);
            let hz = rng.random_range(0.015..0.05f32);
            let mesh = Mesh::cuboid(Vector3::new(hx, hy, hz));
            (
                mesh,
                vec![(at(0.0, 0.0, 0.0), SharedShape::cuboid(hx, hy, hz))],
                [hx, hy, hz],
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
            )
        }
        ObjectFamily::Cylinder => {
            let r = rng.random_range(0.022..0.036f32);
            let hh = rng.random_range(0.025..0.065f32);
            (Mesh::cylinder(r, hh, seg), vec![z_up_cylinder(hh, r, 0.0)], [r, r, hh], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0])
        }
        ObjectFamily::Sphere => {
            let r = rng.random_range(0.025..0.036f32);
            (
                Mesh::sphere(r, 8, seg),
                vec![(at(0.0, 0.0, 0.0), SharedShape::ball(r))],
                [r, r, r],
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
            )
        }
        ObjectFamily::Capsule => {
            let r = rng.random_range(0.016..0.03f32);
            let hh = rng.random_range(0.02..0.05f32);
            let mut mesh = Mesh::default();
            let lie = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f32::consts::FRAC_PI_2);
            mesh.append(&Mesh::capsule(r, hh, 6, seg), &Isometry3::from_parts(Translation3::identity(), lie));
            (
                mesh,
                vec![(at(0.0, 0.0, 0.0), SharedShape::capsule_x(hh, r))],
                [hh + r, r, r],
                [0.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
            )
        }
        ObjectFamily::Bottle => {
            let r = rng.random_range(0.024..0.034f32);
            let body = rng.random_range(0.08..0.12f32);
            let neck_r = rng.random_range(0.010..0.014f32);
            let shoulder = 0.025f32;
            let neck = rng.random_range(0.025..0.035f32);
            let h = body + shoulder + neck;
            let z0 = -h / 2.0;
            let profile =
                [(0.0, z0), (r, z0), (r, z0 + body), (neck_r, z0 + body + shoulder), (neck_r, z0 + h), (0.0, z0 + h)];
            let mesh = Mesh::lathe(&profile, seg);
            let shapes = vec![
                z_up_cylinder(body / 2.0, r, z0 + body / 2.0),
                z_up_cylinder(shoulder / 2.0, (r + neck_r) / 2.0, z0 + body + shoulder / 2.0),
                z_up_cylinder(neck / 2.0, neck_r, z0 + body + shoulder + neck / 2.0),
            ];
            (mesh, shapes, [r, r, h / 2.0], [0.0, 0.0, z0 + 0.5 * body], [1.0, 0.0, 0.0])
        }
        ObjectFamily::Mug => {
            let r = rng.random_range(0.028..0.037f32);
            let hh = rng.random_range(0.035..0.05f32);
            let reach = 0.022f32;
            let t = 0.006f32;
            let mut mesh = Mesh::default();
            let wall = 0.004f32;
            // Outer wall, rim, inner wall and bottom inside: an open mug.
            let profile = [(0.0, -hh), (r, -hh), (r, hh), (r - wall, hh), (r - wall, -hh + 0.008), (0.0, -hh + 0.008)];
            mesh.append(&Mesh::lathe(&profile, seg), &Isometry3::identity());
            let handle_pieces = [
                (Vector3::new(reach / 2.0, t / 2.0, t / 2.0), at(r + reach / 2.0 - 0.002, 0.0, hh * 0.55)),
                (Vector3::new(reach / 2.0, t / 2.0, t / 2.0), at(r + reach / 2.0 - 0.002, 0.0, -hh * 0.55)),
                (Vector3::new(t / 2.0, t / 2.0, hh * 0.55 + t / 2.0), at(r + reach - t / 2.0, 0.0, 0.0)),
            ];
            let mut shapes = vec![z_up_cylinder(hh, r, 0.0)];
            for (h, pose) in &handle_pieces {
                mesh.append(&Mesh::cuboid(*h), pose);
                shapes.push((*pose, SharedShape::cuboid(h.x, h.y, h.z)));
            }
            // Recentre on the bounding box: the handle shifts it towards +x.
            let shift = reach / 2.0;
            let recentre = at(-shift, 0.0, 0.0);
            let mut centred = Mesh::default();
            centred.append(&mesh, &recentre);
            let shapes = shapes.into_iter().map(|(p, s)| (recentre * p, s)).collect();
            (centred, shapes, [r + shift, r, hh], [-shift, 0.0, 0.0], [0.0, 1.0, 0.0])
        }
        ObjectFamily::Bowl => {
            let r = rng.random_range(0.032..0.040f32);
            let hh = rng.random_range(0.018..0.025f32);
            let wall = 0.004f32;
            let base_r = r * 0.6;
            let profile =
                [(0.0, -hh), (base_r, -hh), (r, hh), (r - wall, hh), (base_r - wall, -hh + wall), (0.0, -hh + wall)];
            let mesh = Mesh::lathe(&profile, seg);
            let mut shapes = vec![z_up_cylinder(wall / 2.0, base_r, -hh + wall / 2.0)];
            let n = 12;
            let slope = ((r - base_r) / (2.0 * hh)).atan();
            let mid_r = (r + base_r) / 2.0 - wall / 2.0;
            let wall_len = ((r - base_r).powi(2) + (2.0 * hh).powi(2)).sqrt();
            let chord = std::f32::consts::TAU * r / n as f32 * 0.62;
            for i in 0..n {
                #[allow(clippy::cast_precision_loss)]
                let a = std::f32::consts::TAU * i as f32 / n as f32;
                let rot = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), a)
                    * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), slope);
                let pose = Isometry3::from_parts(Translation3::new(mid_r * a.cos(), mid_r * a.sin(), 0.0), rot);
                shapes.push((pose, SharedShape::cuboid(wall / 2.0, chord, wall_len / 2.0)));
            }
            (mesh, shapes, [r, r, hh], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0])
        }
        ObjectFamily::Bag => {
            // A 250 g coffee bag: narrow across, tall, with a crimped seal along the top.
            let hx = rng.random_range(0.028..0.036f32);
            let hy = rng.random_range(0.05..0.065f32);
            let hz = rng.random_range(0.07..0.09f32);
            // The seal is a fold as thick as half the bag: a thin fin on top would be grasped
            // by its edge and slip out of the fingers as soon as the bag is carried.
            let seal = Vector3::new(hx * 0.5, hy * 0.95, 0.008);
            let mut mesh = Mesh::default();
            mesh.append(&Mesh::cuboid(Vector3::new(hx, hy, hz - seal.z)), &at(0.0, 0.0, -seal.z));
            mesh.append(&Mesh::cuboid(seal), &at(0.0, 0.0, hz - seal.z));
            (
                mesh,
                vec![
                    (at(0.0, 0.0, -seal.z), SharedShape::cuboid(hx, hy, hz - seal.z)),
                    (at(0.0, 0.0, hz - seal.z), SharedShape::cuboid(seal.x, seal.y, seal.z)),
                ],
                [hx, hy, hz],
                [0.0, 0.0, 0.2 * hz],
                [1.0, 0.0, 0.0],
            )
        }
        ObjectFamily::Irregular => {
            let ax = rng.random_range(0.02..0.032f32);
            let ay = rng.random_range(ax..0.045f32);
            let az = rng.random_range(0.018..0.035f32);
            let mut pts = Vec::with_capacity(16);
            for _ in 0..16 {
                let d = Vector3::new(
                    rng.random_range(-1.0..1.0f32),
                    rng.random_range(-1.0..1.0f32),
                    rng.random_range(-1.0..1.0f32),
                );
                let d = if d.norm() > 1e-3 { d.normalize() } else { Vector3::x() };
                let s = rng.random_range(0.75..1.0f32);
                pts.push(Point3::new(d.x * ax * s, d.y * ay * s, d.z * az * s));
            }
            let mesh = Mesh::convex_hull(&pts);
            let (lo, hi) = mesh.bounds();
            let c = nalgebra::center(&lo, &hi);
            let mut centred = Mesh::default();
            centred.append(&mesh, &at(-c.x, -c.y, -c.z));
            let vs: Vec<rapier3d::math::Vector> =
                centred.positions.iter().map(|p| rapier3d::math::Vector::new(p.x, p.y, p.z)).collect();
            let shape = SharedShape::convex_hull(&vs).unwrap_or_else(|| SharedShape::cuboid(ax, ay, az));
            let h = (hi - lo) / 2.0;
            (centred, vec![(at(0.0, 0.0, 0.0), shape)], [h.x, h.y, h.z], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0])
        }
    };
    let base = COLORS[color_index % COLORS.len()].1;
    let accent = base.map(|c| (c * rng.random_range(0.55..0.85f32)).min(1.0));
    let pattern = match rng.random_range(0..4u8) {
        0 => Pattern::Solid,
        1 => Pattern::Stripes { period_m: rng.random_range(0.01..0.03), axis: 2 },
        2 => Pattern::Noise { scale_m: rng.random_range(0.005..0.02) },
        _ => Pattern::Checker { cell_m: rng.random_range(0.008..0.02) },
    };
    ObjectModel {
        family,
        mesh,
        shapes,
        half_extents_m: Vector3::new(f64::from(half[0]), f64::from(half[1]), f64::from(half[2])),
        grasp_center: Point3::new(f64::from(grasp_center[0]), f64::from(grasp_center[1]), f64::from(grasp_center[2])),
        grasp_axis: Vector3::new(grasp_axis[0], grasp_axis[1], grasp_axis[2]),
        mass_kg: rng.random_range(0.05..0.3),
        friction: rng.random_range(0.6..1.0),
        material: Material { base, accent, pattern },
        color_index,
    }
}

/// Rapier shapes for a model's collider, as one compound when it has several parts.
pub fn collider_shape(model: &ObjectModel) -> SharedShape {
    if model.shapes.len() == 1 && model.shapes[0].0 == Isometry3::identity() {
        return model.shapes[0].1.clone();
    }
    SharedShape::compound(model.shapes.iter().map(|(p, s)| (to_rapier_pose(p), s.clone())).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn objects_are_drawn_with_exactly_the_listed_pattern_kinds() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let drawn: std::collections::BTreeSet<&str> =
            (0..200).map(|i| sample_object(ObjectFamily::Box, i, &mut rng).material.pattern.kind()).collect();
        let listed: std::collections::BTreeSet<&str> = OBJECT_PATTERN_KINDS.into_iter().collect();
        assert_eq!(drawn, listed);
    }

    #[test]
    fn every_family_fits_the_gripper_and_has_a_horizontal_grasp_axis() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for _ in 0..50 {
            for &family in ObjectFamily::ALL.iter().chain(&[ObjectFamily::Bag]) {
                let m = sample_object(family, 0, &mut rng);
                let width = 2.0 * m.grasp_axis.abs().dot(&m.half_extents_m);
                assert!(width < 0.085, "{family:?} is {width} m across its grasp axis");
                assert!(m.grasp_axis.z.abs() < 1e-9);
                assert!(!m.mesh.triangles.is_empty() && !m.shapes.is_empty());
                // The mesh fits in the declared bounds.
                let (lo, hi) = m.mesh.bounds();
                for k in 0..3 {
                    assert!(f64::from(hi[k]) <= m.half_extents_m[k] + 1e-4, "{family:?} axis {k}");
                    assert!(f64::from(lo[k]) >= -m.half_extents_m[k] - 1e-4, "{family:?} axis {k}");
                }
            }
        }
    }
}
