//! What a mobile robot knows of the room: its map (named places with their fronts, heights and
//! footprints, the doors and drawers, and what is stored where, as a prior scan records it),
//! obstacles seen from above, and its own footprint.
//!
//! A map is a file (JSON or TOML, the same fields); `docs/MAP.md` documents it. The simulator
//! writes one per scene with the error of a real scan (each place's pose off by a few
//! centimetres and degrees); it never writes the live state: whether a door is open is for
//! perception to tell.

use std::path::Path;

use nalgebra::{Isometry3, Point2, Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// What kind of place a map names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PlaceKind {
    /// Furniture with doors and drawers; things are stored inside.
    Cabinet,
    /// A surface things are put on (a table, a counter).
    Surface,
    /// A container things are dropped into (a bin).
    Container,
}

/// A named place of the map, with where the base stands to work at it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MapPlace {
    /// Name ("table").
    pub name: String,
    /// What it is.
    pub kind: PlaceKind,
    /// The floor point in the middle of its front edge, world x and y, m.
    pub front_m: [f64; 2],
    /// Horizontal unit vector from the front towards where the robot stands, world x and y.
    pub facing_xy: [f64; 2],
    /// How far from the front the base stands to work there, m.
    pub standoff_m: f64,
    /// The point to look at to see its working area, world, m.
    pub look_at_m: [f64; 3],
    /// Height of its top above the floor (a table's top, a bin's rim, a cabinet's top), m.
    pub top_height_m: f64,
    /// Its outline on the floor, world x and y of each corner, m: the base keeps out of it.
    pub footprint_m: Vec<[f64; 2]>,
}

/// A station at `standoff_m` from `front` (a floor point), parallel to the front, with the arm
/// (the base's -y) reaching towards it, as a Stretch works.
pub fn station_facing(front: &Point3<f64>, towards_robot: &Vector3<f64>, standoff_m: f64) -> Isometry3<f64> {
    let along = Vector3::z().cross(towards_robot);
    let x = -along;
    let yaw = x.y.atan2(x.x);
    let p = front + towards_robot * standoff_m;
    Isometry3::new(Vector3::new(p.x, p.y, 0.0), Vector3::z() * yaw)
}

impl MapPlace {
    /// Horizontal unit vector from the place towards where the robot stands.
    pub fn towards_robot(&self) -> Vector3<f64> {
        Vector3::new(self.facing_xy[0], self.facing_xy[1], 0.0)
    }

    /// The middle of its front edge, at the floor.
    pub fn front_world(&self) -> Point3<f64> {
        Point3::new(self.front_m[0], self.front_m[1], 0.0)
    }

    /// The point to look at to see it.
    pub fn look_at_world(&self) -> Point3<f64> {
        Point3::from(self.look_at_m)
    }

    /// Where the base stands to work there.
    pub fn world_from_station(&self) -> Isometry3<f64> {
        station_facing(&self.front_world(), &self.towards_robot(), self.standoff_m)
    }

    /// The horizontal direction along the front (the base's backward direction at a station).
    pub fn along(&self) -> Vector3<f64> {
        Vector3::z().cross(&self.towards_robot())
    }

    /// Where the base stands to work `along_m` along the front from [`Self::front_world`]:
    /// parallel to the front at `standoff_m` from it, the arm reaching towards that point.
    pub fn work_station(&self, along_m: f64, standoff_m: f64) -> Isometry3<f64> {
        let front = self.front_world() + self.along() * along_m;
        station_facing(&Point3::new(front.x, front.y, 0.0), &self.towards_robot(), standoff_m)
    }

    /// How far along the front a world point is, m.
    pub fn along_m(&self, point: &Point3<f64>) -> f64 {
        (point - self.front_world()).dot(&self.along())
    }

    /// How far out from the front towards the robot a world point is, m (negative behind it).
    pub fn out_m(&self, point: &Point3<f64>) -> f64 {
        (point - self.front_world()).dot(&self.towards_robot())
    }

    /// Its footprint as an obstacle for the base: the world-aligned rectangle around it.
    pub fn obstacle(&self) -> Obstacle2d {
        let (mut lo, mut hi) = ([f64::MAX; 2], [f64::MIN; 2]);
        for c in &self.footprint_m {
            lo = [lo[0].min(c[0]), lo[1].min(c[1])];
            hi = [hi[0].max(c[0]), hi[1].max(c[1])];
        }
        Obstacle2d { name: self.name.clone(), min_xy_m: lo, max_xy_m: hi }
    }
}

/// Which side a door's hinge is on, seen from in front of it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HingeSide {
    /// The hinge is on the left; the door swings open to the left.
    Left,
    /// The hinge is on the right.
    Right,
}

/// How a part of a place moves.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PartKind {
    /// A hinged door (its hinge's side in [`MapPart::hinge`]).
    Door,
    /// A drawer that slides out towards the robot.
    Drawer,
}

/// A door or drawer of a place.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MapPart {
    /// Name ("cabinet door").
    pub name: String,
    /// The place it belongs to ("cabinet").
    pub place: String,
    /// How it moves.
    pub kind: PartKind,
    /// A door's hinge side (a drawer has none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hinge: Option<HingeSide>,
    /// Height of its bottom edge above the floor, m.
    pub bottom_height_m: f64,
    /// Height of its top edge above the floor, m.
    pub top_height_m: f64,
    /// Approximate height of its handle above the floor, m.
    pub handle_height_m: f64,
}

impl MapPart {
    /// The name of its handle, as a pointer is asked for it ("handle of the cabinet door").
    pub fn handle_name(&self) -> String {
        format!("handle of the {}", self.name)
    }

    /// Whether it is a hinged door.
    pub fn is_door(&self) -> bool {
        self.kind == PartKind::Door
    }
}

/// An object a prior scan saw stored at a place.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StoredObject {
    /// The object ("yellow bag of coffee beans").
    pub object: String,
    /// Where it is stored ("cabinet").
    pub place: String,
}

/// A robot's map of a room.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Map {
    /// Name of the room ("kitchen").
    pub name: String,
    /// The place the robot stands at when the map is handed to it.
    pub start_place: String,
    /// The places.
    #[serde(rename = "place")]
    pub places: Vec<MapPlace>,
    /// The doors and drawers.
    #[serde(rename = "part", default)]
    pub parts: Vec<MapPart>,
    /// What is stored where.
    #[serde(rename = "stored", default)]
    pub inventory: Vec<StoredObject>,
}

impl Map {
    /// A place by name.
    pub fn place(&self, name: &str) -> Option<&MapPlace> {
        self.places.iter().find(|p| p.name == name)
    }

    /// A door or drawer by name.
    pub fn part(&self, name: &str) -> Option<&MapPart> {
        self.parts.iter().find(|p| p.name == name)
    }

    /// The doors and drawers of a place.
    pub fn parts_of<'a>(&'a self, place: &'a str) -> impl Iterator<Item = &'a MapPart> + 'a {
        self.parts.iter().filter(move |p| p.place == place)
    }

    /// Where the inventory says an object is stored.
    pub fn stored_at(&self, object: &str) -> Option<&str> {
        self.inventory.iter().find(|s| s.object == object).map(|s| s.place.as_str())
    }

    /// Every place's footprint, as obstacles for the base.
    pub fn obstacles(&self) -> Vec<Obstacle2d> {
        self.places.iter().map(MapPlace::obstacle).collect()
    }

    /// Reads a map from JSON or TOML text (`toml`: which).
    pub fn parse(text: &str, toml: bool) -> Result<Self> {
        let map: Map = if toml {
            toml::from_str(text).map_err(|e| Error::Map(e.to_string()))?
        } else {
            serde_json::from_str(text).map_err(|e| Error::Map(e.to_string()))?
        };
        map.validate()?;
        Ok(map)
    }

    /// Reads a map file: TOML if it ends in `.toml`, JSON otherwise.
    pub fn read(path: &Path) -> Result<Self> {
        let text =
            std::fs::read_to_string(path).map_err(|e| Error::Map(format!("cannot read {}: {e}", path.display())))?;
        let toml = path.extension().is_some_and(|e| e == "toml");
        Self::parse(&text, toml).map_err(|e| Error::Map(format!("{}: {e}", path.display())))
    }

    /// The map as TOML text.
    pub fn to_toml(&self) -> Result<String> {
        toml::to_string(self).map_err(|e| Error::Map(e.to_string()))
    }

    /// Checks what a map must hold: unique names, finite numbers, unit facings, footprints,
    /// parts and stored objects at places that exist, a start place.
    pub fn validate(&self) -> Result<()> {
        let bad = |why: String| Err(Error::Map(why));
        if self.places.is_empty() {
            return bad("the map has no places".into());
        }
        for (i, p) in self.places.iter().enumerate() {
            if self.places[..i].iter().any(|q| q.name == p.name) {
                return bad(format!("place {:?} appears twice", p.name));
            }
            let numbers =
                p.front_m.iter().chain(&p.facing_xy).chain(&p.look_at_m).chain(p.footprint_m.iter().flatten());
            if !numbers.chain([&p.standoff_m, &p.top_height_m]).all(|v| v.is_finite()) {
                return bad(format!("place {:?} has a number that is not finite", p.name));
            }
            if (p.facing_xy[0].hypot(p.facing_xy[1]) - 1.0).abs() > 1e-6 {
                return bad(format!("place {:?}: facing_xy must be a unit vector", p.name));
            }
            if p.standoff_m <= 0.0 || p.top_height_m < 0.0 {
                return bad(format!("place {:?}: standoff_m must be positive and top_height_m not negative", p.name));
            }
            if p.footprint_m.len() < 3 {
                return bad(format!("place {:?}: a footprint needs at least 3 corners", p.name));
            }
        }
        if self.place(&self.start_place).is_none() {
            return bad(format!("start_place {:?} is not a place of the map", self.start_place));
        }
        for (i, part) in self.parts.iter().enumerate() {
            if self.parts[..i].iter().any(|q| q.name == part.name) {
                return bad(format!("part {:?} appears twice", part.name));
            }
            if self.place(&part.place).is_none() {
                return bad(format!("part {:?} is at {:?}, which is not a place of the map", part.name, part.place));
            }
            if part.is_door() != part.hinge.is_some() {
                return bad(format!("part {:?}: a door has a hinge side and a drawer none", part.name));
            }
            let heights = [part.bottom_height_m, part.handle_height_m, part.top_height_m];
            if !heights.iter().all(|h| h.is_finite()) || part.bottom_height_m > part.top_height_m {
                return bad(format!("part {:?}: its heights must be finite, bottom below top", part.name));
            }
        }
        for s in &self.inventory {
            if self.place(&s.place).is_none() {
                return bad(format!("{:?} is stored at {:?}, which is not a place of the map", s.object, s.place));
            }
        }
        Ok(())
    }
}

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

impl Obstacle2d {
    /// How far a floor point (world x and y) lies outside the rectangle, m: 0 inside it.
    pub fn distance_m(&self, point: &Point2<f64>) -> f64 {
        let dx = (self.min_xy_m[0] - point.x).max(point.x - self.max_xy_m[0]).max(0.0);
        let dy = (self.min_xy_m[1] - point.y).max(point.y - self.max_xy_m[1]).max(0.0);
        dx.hypot(dy)
    }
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

    fn table() -> MapPlace {
        MapPlace {
            name: "table".into(),
            kind: PlaceKind::Surface,
            front_m: [1.4, -0.9],
            facing_xy: [0.0, -1.0],
            standoff_m: 0.36,
            look_at_m: [1.4, -0.7, 0.75],
            top_height_m: 0.75,
            footprint_m: vec![[1.0, -0.9], [1.8, -0.9], [1.8, -0.2], [1.0, -0.2]],
        }
    }

    #[test]
    fn a_map_reads_back_from_toml_and_json_and_bad_ones_are_named() {
        let map = Map {
            name: "kitchen".into(),
            start_place: "table".into(),
            places: vec![table()],
            parts: vec![MapPart {
                name: "table drawer".into(),
                place: "table".into(),
                kind: PartKind::Drawer,
                hinge: None,
                bottom_height_m: 0.6,
                top_height_m: 0.7,
                handle_height_m: 0.65,
            }],
            inventory: vec![StoredObject { object: "red mug".into(), place: "table".into() }],
        };
        let text = map.to_toml().unwrap();
        assert_eq!(Map::parse(&text, true).unwrap(), map);
        assert_eq!(Map::parse(&serde_json::to_string(&map).unwrap(), false).unwrap(), map);
        let station = map.places[0].world_from_station();
        assert!((station.translation.vector - Vector3::new(1.4, -1.26, 0.0)).norm() < 1e-12);
        assert_eq!(map.obstacles()[0].min_xy_m, [1.0, -0.9]);
        let mut wrong = map.clone();
        wrong.inventory[0].place = "garage".into();
        assert!(wrong.validate().unwrap_err().to_string().contains("garage"));
        let mut wrong = map.clone();
        wrong.parts[0].hinge = Some(HingeSide::Left);
        assert!(wrong.validate().unwrap_err().to_string().contains("hinge"));
        let mut wrong = map.clone();
        wrong.places[0].facing_xy = [1.0, 1.0];
        assert!(wrong.validate().unwrap_err().to_string().contains("unit"));
        let mut wrong = map;
        wrong.start_place = "attic".into();
        assert!(wrong.validate().unwrap_err().to_string().contains("attic"));
        assert!(Map::parse("name = 3", true).is_err());
    }

    #[test]
    fn a_point_is_as_far_off_a_rectangle_as_its_nearest_edge_or_corner() {
        let o = Obstacle2d { name: "table".into(), min_xy_m: [-0.5, -0.3], max_xy_m: [0.5, 0.3] };
        assert_eq!(o.distance_m(&Point2::new(0.2, -0.1)), 0.0);
        assert!((o.distance_m(&Point2::new(0.9, 0.0)) - 0.4).abs() < 1e-12);
        assert!((o.distance_m(&Point2::new(0.0, -0.5)) - 0.2).abs() < 1e-12);
        assert!((o.distance_m(&Point2::new(0.8, 0.7)) - 0.5).abs() < 1e-12);
    }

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
