//! What a mobile base knows of the room: obstacles seen from above and its own footprint.

use nalgebra::{Isometry3, Point2, Vector3};
use serde::{Deserialize, Serialize};

/// A world-aligned rectangle seen from above that a mobile base must not enter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Obstacle2d {
    /// What it is ("table", "cabinet").
    pub name: String,
    /// Smallest x and y, m.
    pub min_xy_m: [f64; 2],
    /// Largest x and y, m.
    pub max_xy_m: [f64; 2],
}

/// A base's outline in its own frame (x forward, y left), as a rectangle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BaseFootprint {
    /// Rear and front edges along x, m.
    pub x_m: (f64, f64),
    /// Right and left edges along y, m.
    pub y_m: (f64, f64),
}

impl BaseFootprint {
    /// Stretch 3's base: 34 cm long from the caster to the front bumper, 34 cm wide, with its
    /// origin between the drive wheels.
    pub fn stretch3() -> Self {
        Self { x_m: (-0.25, 0.09), y_m: (-0.17, 0.17) }
    }

    /// The four corners in the world for a base pose.
    pub fn corners_world(&self, world_from_base: &Isometry3<f64>) -> [Point2<f64>; 4] {
        let c = |x: f64, y: f64| {
            let p = world_from_base * nalgebra::Point3::new(x, y, 0.0);
            Point2::new(p.x, p.y)
        };
        [c(self.x_m.0, self.y_m.0), c(self.x_m.1, self.y_m.0), c(self.x_m.1, self.y_m.1), c(self.x_m.0, self.y_m.1)]
    }

    /// The first obstacle the footprint at `world_from_base`, grown by `margin_m`, overlaps.
    pub fn collision<'a>(
        &self,
        world_from_base: &Isometry3<f64>,
        obstacles: &'a [Obstacle2d],
        margin_m: f64,
    ) -> Option<&'a Obstacle2d> {
        let grown = Self {
            x_m: (self.x_m.0 - margin_m, self.x_m.1 + margin_m),
            y_m: (self.y_m.0 - margin_m, self.y_m.1 + margin_m),
        };
        let corners = grown.corners_world(world_from_base);
        let heading = world_from_base.rotation * Vector3::x();
        let axes = [
            nalgebra::Vector2::new(1.0, 0.0),
            nalgebra::Vector2::new(0.0, 1.0),
            nalgebra::Vector2::new(heading.x, heading.y),
            nalgebra::Vector2::new(-heading.y, heading.x),
        ];
        obstacles.iter().find(|o| {
            let rect = [
                Point2::new(o.min_xy_m[0], o.min_xy_m[1]),
                Point2::new(o.max_xy_m[0], o.min_xy_m[1]),
                Point2::new(o.max_xy_m[0], o.max_xy_m[1]),
                Point2::new(o.min_xy_m[0], o.max_xy_m[1]),
            ];
            // Separating axes: two convex polygons overlap unless some edge normal separates them.
            axes.iter().all(|a| {
                let span = |pts: &[Point2<f64>]| {
                    pts.iter().map(|p| p.coords.dot(a)).fold((f64::MAX, f64::MIN), |(lo, hi), v| (lo.min(v), hi.max(v)))
                };
                let (a0, a1) = span(&corners);
                let (b0, b1) = span(&rect);
                a0 < b1 && b0 < a1
            })
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_footprint_collides_only_when_it_overlaps() {
        let table = Obstacle2d { name: "table".into(), min_xy_m: [-0.5, -0.4], max_xy_m: [0.5, 0.4] };
        let f = BaseFootprint::stretch3();
        let clear = Isometry3::new(Vector3::new(0.0, -0.7, 0.0), Vector3::z() * std::f64::consts::PI);
        assert!(f.collision(&clear, std::slice::from_ref(&table), 0.02).is_none());
        let touching = Isometry3::new(Vector3::new(0.0, -0.5, 0.0), Vector3::z() * 0.3);
        assert_eq!(f.collision(&touching, std::slice::from_ref(&table), 0.02).map(|o| o.name.as_str()), Some("table"));
        // Turned 45 degrees beside a corner, clear of it.
        let diagonal = Isometry3::new(Vector3::new(0.75, -0.65, 0.0), Vector3::z() * std::f64::consts::FRAC_PI_4);
        assert!(f.collision(&diagonal, std::slice::from_ref(&table), 0.0).is_none());
    }
}
