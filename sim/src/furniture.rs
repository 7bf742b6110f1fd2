//! Procedural articulated furniture: cabinets with hinged doors and drawers, generated from a
//! seed at run time as EgoGym does.
//!
//! Cabinet frame: origin on the floor below the middle of the front face, x to the right as seen
//! from the front, y into the cabinet (away from the robot), z up. Fronts are overlay panels in
//! `y in [-thickness, 0]`; a part's frame is the centre of its panel when closed, axes as the
//! cabinet's.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::render::{Material, Pattern};

/// Which side a door's hinge is on, as seen from the front.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HingeSide {
    /// Hinge on the left edge; the door swings out to the left.
    Left,
    /// Hinge on the right edge; the door swings out to the right.
    Right,
}

/// How a part moves.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PartJoint {
    /// A door on a vertical hinge; range in radians.
    Hinge(HingeSide),
    /// A drawer sliding out along -y; range in metres.
    Slide,
}

impl PartJoint {
    /// "door" or "drawer".
    pub fn kind_name(self) -> &'static str {
        match self {
            PartJoint::Hinge(_) => "door",
            PartJoint::Slide => "drawer",
        }
    }
}

/// The shape of a handle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HandleKind {
    /// A bar on two posts.
    Bar,
    /// A round knob.
    Knob,
    /// A lip along the free edge of the front, to pull with the fingertips.
    EdgeGrip,
}

/// A handle on a part's front, in the part frame.
#[derive(Debug, Clone, PartialEq)]
pub struct HandleSpec {
    /// The shape.
    pub kind: HandleKind,
    /// Centre of the grip in the part frame, m.
    pub center_part: Point3<f64>,
    /// Whether the grip's long axis is vertical (doors) or horizontal (drawers).
    pub vertical: bool,
    /// Half length of the grip along its long axis, m (knobs: radius).
    pub half_length_m: f64,
    /// Half thickness across which the fingers close, m.
    pub half_thickness_m: f64,
    /// Distance from the panel's front face to the grip centre, m.
    pub standoff_m: f64,
}

impl HandleSpec {
    /// Direction (part frame) along which fingers close on the grip.
    pub fn closing_axis_part(&self) -> Vector3<f64> {
        if self.vertical { Vector3::x() } else { Vector3::z() }
    }
}

/// A door or drawer.
#[derive(Debug, Clone)]
pub struct PartSpec {
    /// Readable name, unique in the scene ("left cabinet door", "top drawer").
    pub name: String,
    /// Segmentation id of the front panel.
    pub id: u16,
    /// Segmentation id of the handle.
    pub handle_id: u16,
    /// How it moves.
    pub joint: PartJoint,
    /// Pose of the part frame (panel centre) when closed, cabinet frame.
    pub cabinet_from_part_closed: Isometry3<f64>,
    /// Half extents of the front panel (x width, y thickness, z height), m.
    pub panel_half_m: Vector3<f64>,
    /// Depth of a drawer's box behind its front, m (0 for doors).
    pub drawer_depth_m: f64,
    /// Joint range: radians for doors, metres for drawers.
    pub range: f64,
    /// Opening at the start, as a fraction of the range.
    pub initial_fraction: f64,
    /// Viscous damping of the joint (N s/m or N m s/rad).
    pub damping: f64,
    /// Largest friction force or torque of the joint (N or N m).
    pub friction: f64,
    /// Mass of the moving part, kg.
    pub mass_kg: f64,
    /// The handle.
    pub handle: HandleSpec,
    /// Look of the front.
    pub material: Material,
    /// Look of the handle.
    pub handle_material: Material,
}

impl PartSpec {
    /// The handle's name ("handle of the top drawer"), the pointing target for Open and Close.
    pub fn handle_name(&self) -> String {
        format!("handle of the {}", self.name)
    }

    /// Pose of the part frame at an opening `fraction` (0 closed, 1 fully open), cabinet frame.
    pub fn cabinet_from_part(&self, fraction: f64) -> Isometry3<f64> {
        let closed = self.cabinet_from_part_closed;
        let q = fraction.clamp(0.0, 1.0) * self.range;
        match self.joint {
            PartJoint::Slide => Isometry3::translation(0.0, -q, 0.0) * closed,
            PartJoint::Hinge(side) => {
                let hinge = closed * self.hinge_point_part();
                let axis = self.hinge_axis_cabinet(side);
                let rot = UnitQuaternion::from_axis_angle(&axis, q);
                Isometry3::from_parts(Translation3::from(hinge.coords), rot)
                    * Isometry3::from_parts(Translation3::from(-hinge.coords), UnitQuaternion::identity())
                    * closed
            }
        }
    }

    /// The hinge line's point at mid-height in the part frame: the back edge on the hinge side.
    pub fn hinge_point_part(&self) -> Point3<f64> {
        let h = self.panel_half_m;
        match self.joint {
            PartJoint::Hinge(HingeSide::Left) => Point3::new(-h.x, h.y, 0.0),
            PartJoint::Hinge(HingeSide::Right) => Point3::new(h.x, h.y, 0.0),
            PartJoint::Slide => Point3::origin(),
        }
    }

    /// The hinge axis (cabinet frame) about which a positive angle opens the door outwards.
    pub fn hinge_axis_cabinet(&self, side: HingeSide) -> nalgebra::Unit<Vector3<f64>> {
        match side {
            HingeSide::Left => -Vector3::z_axis(),
            HingeSide::Right => Vector3::z_axis(),
        }
    }
}

/// A cabinet: a fixed carcass with doors and drawers.
#[derive(Debug, Clone)]
pub struct CabinetSpec {
    /// Where the cabinet stands.
    pub world_from_cabinet: Isometry3<f64>,
    /// Outer width, m.
    pub width_m: f64,
    /// Outer depth, m.
    pub depth_m: f64,
    /// Height of the carcass bottom above the floor (plinth), m.
    pub base_m: f64,
    /// Height of the carcass, m.
    pub height_m: f64,
    /// Thickness of the carcass walls, m.
    pub wall_m: f64,
    /// Heights (bottom, top) of each row of fronts, from the bottom, cabinet frame, m.
    pub rows: Vec<(f64, f64)>,
    /// Look of the carcass.
    pub material: Material,
    /// Doors and drawers.
    pub parts: Vec<PartSpec>,
}

impl CabinetSpec {
    /// The carcass as boxes (centre, half extents) in the cabinet frame: sides, top, bottom,
    /// back and the dividers between rows.
    pub fn carcass_boxes(&self) -> Vec<(Point3<f64>, Vector3<f64>)> {
        let (w, d, b, h, t) = (self.width_m / 2.0, self.depth_m, self.base_m, self.height_m, self.wall_m);
        let mut boxes = vec![
            (Point3::new(-w + t / 2.0, d / 2.0, b + h / 2.0), Vector3::new(t / 2.0, d / 2.0, h / 2.0)),
            (Point3::new(w - t / 2.0, d / 2.0, b + h / 2.0), Vector3::new(t / 2.0, d / 2.0, h / 2.0)),
            (Point3::new(0.0, d / 2.0, b + h - t / 2.0), Vector3::new(w, d / 2.0, t / 2.0)),
            (Point3::new(0.0, d / 2.0, b + t / 2.0), Vector3::new(w, d / 2.0, t / 2.0)),
            (Point3::new(0.0, d - t / 2.0, b + h / 2.0), Vector3::new(w, t / 2.0, h / 2.0)),
        ];
        // The plinth under the carcass.
        if b > 0.005 {
            boxes.push((Point3::new(0.0, d / 2.0 + 0.03, b / 2.0), Vector3::new(w - 0.03, d / 2.0 - 0.03, b / 2.0)));
        }
        for win in self.rows.windows(2) {
            let z = (win[0].1 + win[1].0) / 2.0;
            boxes.push((Point3::new(0.0, d / 2.0, z), Vector3::new(w - t, d / 2.0 - t, t / 2.0)));
        }
        boxes
    }
}

/// Height of a drawer box's floor above the bottom edge of its front, m.
pub const DRAWER_BOTTOM_M: f64 = 0.03;

/// Gap between neighbouring fronts, m.
const FRONT_GAP_M: f64 = 0.003;

fn wood_material(rng: &mut impl Rng, light: bool) -> Material {
    let base = if light {
        let v = rng.random_range(0.75..0.95f32);
        [v, v * rng.random_range(0.95..1.0), v * rng.random_range(0.9..1.0)]
    } else {
        [rng.random_range(0.2..0.8), rng.random_range(0.15..0.7), rng.random_range(0.1..0.6)]
    };
    let accent = base.map(|c| c * rng.random_range(0.8..0.95f32));
    let pattern = match rng.random_range(0..3u8) {
        0 => Pattern::Solid,
        1 => Pattern::Wood { period_m: rng.random_range(0.01..0.03) },
        _ => Pattern::Noise { scale_m: rng.random_range(0.01..0.04) },
    };
    Material { base, accent, pattern }
}

fn handle_material(rng: &mut impl Rng) -> Material {
    let v = rng.random_range(0.1..0.85f32);
    Material::solid([v, v, v * rng.random_range(0.9..1.1)])
}

/// Which parts a generated cabinet should contain.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PartFilter {
    /// Doors or drawers.
    Any,
    /// Only cabinets whose target is a door.
    Door,
    /// Only cabinets whose target is a drawer.
    Drawer,
}

/// The shape and look of a cabinet before its fronts are generated.
#[derive(Debug, Clone, PartialEq)]
pub struct CabinetLayout {
    /// Outer width, m.
    pub width_m: f64,
    /// Outer depth, m.
    pub depth_m: f64,
    /// Plinth height, m.
    pub base_m: f64,
    /// Height of each row of fronts, bottom first, m.
    pub row_heights_m: Vec<f64>,
    /// The row of doors, if any.
    pub door_row: Option<usize>,
    /// Whether the door row has two doors; `None` draws it (only wide cabinets get two).
    pub double_door: Option<bool>,
    /// Look of the carcass.
    pub carcass: Material,
    /// Look of the fronts.
    pub fronts: Material,
    /// Look of the handles.
    pub handles: Material,
}

/// Samples the layout of an evaluation cabinet: 1 to 3 rows of fronts, at most one row of doors.
pub fn sample_layout<R: Rng>(rng: &mut R, filter: PartFilter) -> CabinetLayout {
    let width = rng.random_range(0.4..0.75);
    let depth = rng.random_range(0.4..0.55);
    let base = rng.random_range(0.08..0.35);
    let n_rows = rng.random_range(1..=3usize);
    let door_row = match filter {
        PartFilter::Drawer => None,
        PartFilter::Door => Some(rng.random_range(0..n_rows)),
        PartFilter::Any => (rng.random_bool(0.6)).then(|| rng.random_range(0..n_rows)),
    };
    let heights: Vec<f64> = (0..n_rows)
        .map(|r| if Some(r) == door_row { rng.random_range(0.35..0.55) } else { rng.random_range(0.14..0.24) })
        .collect();
    let light_carcass = rng.random_bool(0.5);
    let carcass = wood_material(rng, light_carcass);
    let light_front = rng.random_bool(0.6);
    let fronts = wood_material(rng, light_front);
    let handles = handle_material(rng);
    CabinetLayout {
        width_m: width,
        depth_m: depth,
        base_m: base,
        row_heights_m: heights,
        door_row,
        double_door: None,
        carcass,
        fronts,
        handles,
    }
}

/// A white painted look (kitchen cabinets), with a little variation.
pub fn white_material<R: Rng>(rng: &mut R) -> Material {
    let v = rng.random_range(0.88..0.96f32);
    Material { base: [v, v, v * rng.random_range(0.97..1.0)], accent: [v * 0.93; 3], pattern: Pattern::Solid }
}

/// Generates a cabinet with 1 to 3 rows of fronts (at most one row of doors) and returns it with
/// the index of a part of the kind `filter` asks for.
pub fn generate_cabinet<R: Rng>(rng: &mut R, filter: PartFilter, first_id: u16) -> (CabinetSpec, usize) {
    let layout = sample_layout(rng, filter);
    let cabinet = build_cabinet(rng, &layout, first_id);
    let candidates: Vec<usize> = cabinet
        .parts
        .iter()
        .enumerate()
        .filter(|(_, p)| match filter {
            PartFilter::Any => true,
            PartFilter::Door => matches!(p.joint, PartJoint::Hinge(_)),
            PartFilter::Drawer => p.joint == PartJoint::Slide,
        })
        .map(|(i, _)| i)
        .collect();
    let target = candidates[rng.random_range(0..candidates.len())];
    (cabinet, target)
}

/// Builds a cabinet's carcass and fronts (with their handles, sizes and joint properties drawn
/// from `rng`) from a layout.
pub fn build_cabinet<R: Rng>(rng: &mut R, layout: &CabinetLayout, first_id: u16) -> CabinetSpec {
    let (width, depth, base) = (layout.width_m, layout.depth_m, layout.base_m);
    let wall = 0.018;
    let n_rows = layout.row_heights_m.len();
    let door_row = layout.door_row;
    let heights = &layout.row_heights_m;
    let height: f64 = heights.iter().sum::<f64>() + 2.0 * wall;
    let (material, front_material, handle_mat) = (layout.carcass, layout.fronts, layout.handles);
    let mut rows = Vec::with_capacity(n_rows);
    let mut z = base + wall;
    for h in heights {
        rows.push((z, z + h));
        z += h;
    }
    let drawers = (0..n_rows).filter(|r| Some(*r) != door_row).count();
    let mut parts = Vec::new();
    let mut id = first_id;
    let thickness = rng.random_range(0.016..0.024);
    let bar_like = |rng: &mut R| match rng.random_range(0..10u8) {
        0..=5 => HandleKind::Bar,
        6..=7 => HandleKind::Knob,
        _ => HandleKind::EdgeGrip,
    };
    let mut drawer_seen = 0;
    for (r, &(z0, z1)) in rows.iter().enumerate() {
        let zc = (z0 + z1) / 2.0;
        let half_h = (z1 - z0) / 2.0 - FRONT_GAP_M;
        if Some(r) == door_row {
            let double = layout.double_door.unwrap_or_else(|| width > 0.55 && rng.random_bool(0.5));
            let sides: Vec<(HingeSide, f64, f64)> = if double {
                vec![(HingeSide::Left, -width / 2.0, 0.0), (HingeSide::Right, 0.0, width / 2.0)]
            } else {
                let side = if rng.random_bool(0.5) { HingeSide::Left } else { HingeSide::Right };
                vec![(side, -width / 2.0, width / 2.0)]
            };
            for (side, x0, x1) in sides {
                let half_w = (x1 - x0) / 2.0 - FRONT_GAP_M;
                let xc = (x0 + x1) / 2.0;
                let mut kind = bar_like(rng);
                if double && kind == HandleKind::EdgeGrip {
                    kind = HandleKind::Bar;
                }
                // Handles sit near the free edge, opposite the hinge.
                let free = match side {
                    HingeSide::Left => 1.0,
                    HingeSide::Right => -1.0,
                };
                let (hx, half_len, half_thick, standoff) = match kind {
                    HandleKind::Bar => (
                        free * (half_w - rng.random_range(0.035..0.06)),
                        rng.random_range(0.04..0.08),
                        rng.random_range(0.006..0.009),
                        rng.random_range(0.028..0.036),
                    ),
                    HandleKind::Knob => (
                        free * (half_w - rng.random_range(0.035..0.05)),
                        rng.random_range(0.012..0.016),
                        rng.random_range(0.012..0.016),
                        rng.random_range(0.028..0.034),
                    ),
                    HandleKind::EdgeGrip => (free * (half_w - 0.006), rng.random_range(0.05..0.09), 0.006, 0.02),
                };
                let hz = rng.random_range(-0.25..0.25) * half_h;
                let name = if double {
                    match side {
                        HingeSide::Left => "left cabinet door".to_string(),
                        HingeSide::Right => "right cabinet door".to_string(),
                    }
                } else {
                    "cabinet door".to_string()
                };
                parts.push(PartSpec {
                    name,
                    id,
                    handle_id: id + 1,
                    joint: PartJoint::Hinge(side),
                    cabinet_from_part_closed: Isometry3::translation(xc, -thickness / 2.0, zc),
                    panel_half_m: Vector3::new(half_w, thickness / 2.0, half_h),
                    drawer_depth_m: 0.0,
                    range: rng.random_range(1.7..2.0),
                    initial_fraction: 0.0,
                    damping: rng.random_range(0.05..0.4),
                    friction: rng.random_range(0.1..0.6),
                    mass_kg: rng.random_range(1.0..2.5),
                    handle: HandleSpec {
                        kind,
                        center_part: Point3::new(hx, -thickness / 2.0 - standoff, hz),
                        vertical: true,
                        half_length_m: half_len,
                        half_thickness_m: half_thick,
                        standoff_m: standoff,
                    },
                    material: front_material,
                    handle_material: handle_mat,
                });
                id += 2;
            }
        } else {
            drawer_seen += 1;
            let name = match (drawers, drawer_seen) {
                (1, _) => "drawer".to_string(),
                (2, 1) => "bottom drawer".to_string(),
                (2, _) => "top drawer".to_string(),
                (_, 1) => "bottom drawer".to_string(),
                (_, 2) => "middle drawer".to_string(),
                _ => "top drawer".to_string(),
            };
            let half_w = width / 2.0 - FRONT_GAP_M;
            let kind = bar_like(rng);
            let (hz, half_len, half_thick, standoff) = match kind {
                HandleKind::Bar => (
                    rng.random_range(-0.2..0.3) * half_h,
                    rng.random_range(0.05..0.1),
                    rng.random_range(0.006..0.009),
                    rng.random_range(0.028..0.036),
                ),
                HandleKind::Knob => (
                    rng.random_range(-0.2..0.3) * half_h,
                    rng.random_range(0.012..0.016),
                    rng.random_range(0.012..0.016),
                    rng.random_range(0.028..0.034),
                ),
                HandleKind::EdgeGrip => (half_h - 0.006, rng.random_range(0.07..0.12), 0.006, 0.02),
            };
            let box_depth = depth - wall - 0.03;
            parts.push(PartSpec {
                name,
                id,
                handle_id: id + 1,
                joint: PartJoint::Slide,
                cabinet_from_part_closed: Isometry3::translation(0.0, -thickness / 2.0, zc),
                panel_half_m: Vector3::new(half_w, thickness / 2.0, half_h),
                drawer_depth_m: box_depth,
                range: rng.random_range(0.55..0.8) * box_depth,
                initial_fraction: 0.0,
                damping: rng.random_range(0.5..3.0),
                friction: rng.random_range(0.3..1.5),
                mass_kg: rng.random_range(0.8..2.0),
                handle: HandleSpec {
                    kind,
                    center_part: Point3::new(0.0, -thickness / 2.0 - standoff, hz),
                    vertical: false,
                    half_length_m: half_len,
                    half_thickness_m: half_thick,
                    standoff_m: standoff,
                },
                material: front_material,
                handle_material: handle_mat,
            });
            id += 2;
        }
    }
    CabinetSpec {
        world_from_cabinet: Isometry3::identity(),
        width_m: width,
        depth_m: depth,
        base_m: base,
        height_m: height,
        wall_m: wall,
        rows,
        material,
        parts,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn cabinets_have_unique_names_and_the_asked_target() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        for filter in [PartFilter::Any, PartFilter::Door, PartFilter::Drawer] {
            for _ in 0..200 {
                let (c, t) = generate_cabinet(&mut rng, filter, 100);
                let names: std::collections::BTreeSet<_> = c.parts.iter().map(|p| p.name.clone()).collect();
                assert_eq!(names.len(), c.parts.len(), "{names:?}");
                match filter {
                    PartFilter::Door => assert!(matches!(c.parts[t].joint, PartJoint::Hinge(_))),
                    PartFilter::Drawer => assert_eq!(c.parts[t].joint, PartJoint::Slide),
                    PartFilter::Any => {}
                }
                for p in &c.parts {
                    // The grip fits between open fingers and stands clear of the front.
                    assert!(2.0 * p.handle.half_thickness_m < 0.05);
                    assert!(p.handle.standoff_m >= 0.02);
                }
            }
        }
    }

    #[test]
    fn doors_open_outwards_about_their_hinge() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let (c, t) = generate_cabinet(&mut rng, PartFilter::Door, 100);
        let p = &c.parts[t];
        let closed = p.cabinet_from_part(0.0);
        let open = p.cabinet_from_part(0.5);
        // The hinge line stays put.
        let hinge = closed * p.hinge_point_part();
        assert!((open * p.hinge_point_part() - hinge).norm() < 1e-12);
        // The handle moves towards the robot (-y).
        let h0 = closed * p.handle.center_part;
        let h1 = open * p.handle.center_part;
        assert!(h1.y < h0.y - 0.05, "{h0} -> {h1}");
    }

    #[test]
    fn drawers_slide_outwards() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let (c, t) = generate_cabinet(&mut rng, PartFilter::Drawer, 100);
        let p = &c.parts[t];
        let d = p.cabinet_from_part(1.0).translation.vector - p.cabinet_from_part(0.0).translation.vector;
        assert!((d - Vector3::new(0.0, -p.range, 0.0)).norm() < 1e-12);
    }
}
