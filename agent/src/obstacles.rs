//! What the base keeps clear of: the map's footprints, and what the depth camera has shown low
//! enough to hit the base. Never the simulator's colliders.

use std::collections::BTreeSet;

use capstan_robots::Observation;
use capstan_robots::map::Obstacle2d;

/// Side of the floor cells depth marks, m.
const CELL_M: f64 = 0.05;
/// Points lower than this are the floor, m.
const FLOOR_CLEARANCE_M: f64 = 0.03;
/// Points nearer the camera than this are the gripper or what it holds, m.
const NEAREST_M: f64 = 0.3;
/// Points further than this are too uncertain to plan around, m.
const FARTHEST_M: f64 = 3.0;
/// Depth pixels sampled: every this many in each direction.
const STRIDE_PX: u32 = 4;
/// A point this close to a mapped footprint belongs to that furniture (its map is a few
/// centimetres off), m.
const FOOTPRINT_SLACK_M: f64 = 0.05;

/// The map's footprints and the floor cells depth has shown occupied.
#[derive(Debug, Clone)]
pub struct ObstacleMemory {
    mapped: Vec<Obstacle2d>,
    base_height_m: f64,
    seen: BTreeSet<(i64, i64)>,
}

impl ObstacleMemory {
    /// A memory of the map's footprints, for a base `base_height_m` tall (what is higher swings
    /// over it).
    pub fn new(mapped: Vec<Obstacle2d>, base_height_m: f64) -> Self {
        Self { mapped, base_height_m, seen: BTreeSet::new() }
    }

    /// Marks the floor cells where `obs`'s depth shows something between the floor and the
    /// base's height, outside the mapped footprints.
    pub fn see(&mut self, obs: &Observation) {
        for point in obs.depth_points(STRIDE_PX) {
            if !(NEAREST_M..=FARTHEST_M).contains(&point.camera_m.coords.norm()) {
                continue;
            }
            let w = point.world_m;
            if w.z < FLOOR_CLEARANCE_M || w.z > self.base_height_m || self.is_mapped(w.x, w.y) {
                continue;
            }
            #[allow(clippy::cast_possible_truncation)]
            self.seen.insert(((w.x / CELL_M).floor() as i64, (w.y / CELL_M).floor() as i64));
        }
    }

    fn is_mapped(&self, x: f64, y: f64) -> bool {
        let s = FOOTPRINT_SLACK_M;
        self.mapped.iter().any(|o| {
            (o.min_xy_m[0] - s..=o.max_xy_m[0] + s).contains(&x) && (o.min_xy_m[1] - s..=o.max_xy_m[1] + s).contains(&y)
        })
    }

    /// Floor cells depth has shown occupied.
    pub fn seen_cells(&self) -> usize {
        self.seen.len()
    }

    /// Everything to keep clear of: the footprints, then one square per occupied cell.
    pub fn obstacles(&self) -> Vec<Obstacle2d> {
        let mut out = self.mapped.clone();
        #[allow(clippy::cast_precision_loss)]
        out.extend(self.seen.iter().map(|&(i, j)| Obstacle2d {
            name: "object seen on the floor".into(),
            min_xy_m: [i as f64 * CELL_M, j as f64 * CELL_M],
            max_xy_m: [(i + 1) as f64 * CELL_M, (j + 1) as f64 * CELL_M],
        }));
        out
    }
}

#[cfg(test)]
mod tests {
    use capstan_robots::{CameraIntrinsics, DepthConvention, DepthImage, Image, look_at};
    use nalgebra::Point3;

    use super::*;

    /// A camera 1 m up looking down at the floor 1 m ahead, depth from a flat floor with a box
    /// `box_height_m` tall standing where the view centre meets the floor.
    fn view(box_height_m: f64) -> Observation {
        let k = CameraIntrinsics::iphone_resized(64, 64);
        let pose = look_at(&Point3::new(0.0, 0.0, 1.0), &Point3::new(1.0, 0.0, 0.0));
        let mut depth = Image::filled(64, 64, 0.0f32);
        for v in 0..64 {
            for u in 0..64 {
                let pixel = capstan_robots::Pixel::new(f64::from(u) + 0.5, f64::from(v) + 0.5);
                let ray = k.deproject(pixel, 1.0, DepthConvention::ZDepth);
                let dir = pose.rotation * ray.coords;
                // Where the ray meets the box's top, or else the floor.
                let t_top = (box_height_m - 1.0) / dir.z;
                let top = pose.translation.vector + dir * t_top;
                let on_box = box_height_m > 0.0 && (top.x - 1.0).abs() < 0.1 && top.y.abs() < 0.1;
                let t = if on_box { t_top } else { -1.0 / dir.z };
                if t > 0.0 {
                    #[allow(clippy::cast_possible_truncation)]
                    let z = (ray.z * t) as f32;
                    depth.get_mut(u, v).unwrap()[0] = z;
                }
            }
        }
        Observation::new(
            Image::filled(64, 64, 0),
            DepthImage { depth_m: depth, convention: DepthConvention::ZDepth },
            k,
            pose,
            1.0,
            0.0,
        )
    }

    #[test]
    fn depth_marks_what_stands_on_the_floor_and_not_the_floor_or_mapped_furniture() {
        let mut m = ObstacleMemory::new(Vec::new(), 0.25);
        m.see(&view(0.0));
        assert_eq!(m.seen_cells(), 0, "the bare floor is no obstacle");
        m.see(&view(0.15));
        assert!(m.seen_cells() > 0);
        assert!(m.obstacles().iter().all(|o| (o.min_xy_m[0] - 1.0).abs() < 0.2 && o.min_xy_m[1].abs() < 0.2));
        let mapped = Obstacle2d { name: "bin".into(), min_xy_m: [0.9, -0.1], max_xy_m: [1.1, 0.1] };
        let mut known = ObstacleMemory::new(vec![mapped], 0.25);
        known.see(&view(0.15));
        assert_eq!(known.seen_cells(), 0, "what the map has is not marked again");
        assert_eq!(known.obstacles().len(), 1);
    }
}
