//! Scenes for long-horizon missions, described in TOML and filled in from a seed.
//!
//! A scene file names what is in the room (a cabinet, a table, a bin, objects by name or
//! "random") and may fix or bound any size or position: a number fixes it, a `[low, high]` pair
//! draws it per seed. Everything left out is drawn from defaults. The generator also places the
//! robot's stations: where the base stands to work at each place.
//!
//! ```toml
//! name = "kitchen"
//! start = "cabinet"            # the place the robot starts at
//!
//! [cabinet]
//! color = "white"
//! door_height_m = [0.55, 0.65]
//! inside = ["yellow bag of coffee beans"]
//!
//! [table]
//! center_m = [[1.3, 1.5], [-0.7, -0.5]]
//! objects = []
//! ```

use std::collections::BTreeSet;

use capstan_robots::embodiment::Embodiment;
use capstan_robots::map::{HingeSide, Map, MapPart, MapPlace, PartKind, PlaceKind, StoredObject};
use nalgebra::{Isometry3, Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::furniture::{CabinetLayout, CabinetSpec, PartJoint, build_cabinet, white_material};
use crate::objects::{COLORS, ObjectFamily, ObjectModel, sample_object};
use crate::render::{Lighting, Material, Pattern};
use crate::scene::{BinSpec, FIRST_OBJECT_ID, PlacedObject, TableSpec};
use crate::stretch::{Odometry, StretchSimRobot};
use crate::util::gaussian;
use crate::world::{SimParams, SimWorld, WorldSpec};
use crate::{Error, Result};

/// A number, or a `[low, high]` range drawn per seed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Range {
    /// Always this value.
    Fixed(f64),
    /// Drawn uniformly from `[low, high]`.
    Between([f64; 2]),
}

impl Range {
    fn draw(self, rng: &mut impl Rng, what: &str) -> Result<f64> {
        match self {
            Range::Fixed(v) if v.is_finite() => Ok(v),
            Range::Between([lo, hi]) if lo.is_finite() && hi.is_finite() && lo <= hi => {
                Ok(if lo == hi { lo } else { rng.random_range(lo..hi) })
            }
            _ => Err(Error::InvalidConfig(format!("{what}: {self:?} is not a number or a [low, high] range"))),
        }
    }
}

/// A cabinet or drawer unit of a scene file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CabinetFile {
    /// Its place name in the robot's map ("cabinet" by default; "left cabinet", "drawers"). A
    /// cabinet not called "cabinet" prefixes its doors' names with its own ("left cabinet
    /// door"), and those of its drawers when it also has a door ("left cabinet top drawer").
    #[serde(default = "cabinet_name")]
    pub name: String,
    /// Centre of the front at the floor, x and y, m (default `[0, 0]`).
    #[serde(default = "zero_xy")]
    pub front_center_m: [Range; 2],
    /// Width, m (default 0.5..0.6).
    #[serde(default = "cabinet_width")]
    pub width_m: Range,
    /// Depth, m (default 0.42..0.5).
    #[serde(default = "cabinet_depth")]
    pub depth_m: Range,
    /// Plinth height under the door, m (default 0.3..0.4).
    #[serde(default = "cabinet_plinth")]
    pub plinth_m: Range,
    /// Height of the door, m (default 0.55..0.65).
    #[serde(default = "cabinet_door")]
    pub door_height_m: Range,
    /// A row with a door at the bottom (default true); without one the cabinet is a drawer unit.
    #[serde(default = "yes")]
    pub door: bool,
    /// A drawer row above the door (default true), when `drawers` is not given.
    #[serde(default = "yes")]
    pub top_drawer: bool,
    /// How many rows of drawers stand above the door (or make up a drawer unit); each row is
    /// 0.15 to 0.2 m high. Default: one if `top_drawer`, else none.
    #[serde(default)]
    pub drawers: Option<usize>,
    /// "white" (default) or "wood".
    #[serde(default = "white")]
    pub color: String,
    /// Objects standing inside, behind the door (names like "yellow bag of coffee beans"); in a
    /// drawer unit, in its top drawer.
    #[serde(default)]
    pub inside: Vec<String>,
}

impl CabinetFile {
    fn drawer_rows(&self) -> usize {
        self.drawers.unwrap_or(usize::from(self.top_drawer))
    }
}

/// The table of a scene file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TableFile {
    /// Centre of the top, x and y, m (default `[0, 0]`).
    #[serde(default = "zero_xy")]
    pub center_m: [Range; 2],
    /// Length (x) and width (y) of the top, m (default 0.8..1.0 by 0.6..0.75).
    #[serde(default = "table_size")]
    pub size_m: [Range; 2],
    /// Height of the top, m (default 0.72..0.78).
    #[serde(default = "table_height")]
    pub height_m: Range,
    /// Objects on the top: names ("red mug"), "random", or "similar" (the kind of an object
    /// placed before it elsewhere in the scene, in the nearest other colour: a look-alike that a
    /// careless robot would confuse with it).
    #[serde(default)]
    pub objects: Vec<String>,
    /// How many more random objects stand on it, drawn per seed from `[low, high]` (default none).
    #[serde(default)]
    pub random_objects: [usize; 2],
}

/// The bin of a scene file: it stands beside the right end of the table (or the counter), on the
/// robot's side.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BinFile {
    /// The surface it stands beside: "table" (default) or "counter".
    #[serde(default = "table_name")]
    pub beside: String,
    /// Wall height, m (default 0.28..0.36).
    #[serde(default = "bin_height")]
    pub height_m: Range,
    /// Inner width and depth, m (default 0.24..0.3 each).
    #[serde(default = "bin_size")]
    pub inner_m: [Range; 2],
}

/// A scene file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneFile {
    /// Name of the scene.
    pub name: String,
    /// Where the robot starts: a place name (default: the first of the cabinets, the table, the
    /// counter).
    #[serde(default)]
    pub start: Option<String>,
    /// A cabinet.
    #[serde(default)]
    pub cabinet: Option<CabinetFile>,
    /// More cabinets and drawer units (`[[cabinets]]`), each with its own `name`.
    #[serde(default)]
    pub cabinets: Vec<CabinetFile>,
    /// A table.
    #[serde(default)]
    pub table: Option<TableFile>,
    /// A kitchen counter: a second surface, described like the table.
    #[serde(default)]
    pub counter: Option<TableFile>,
    /// A bin beside the table.
    #[serde(default)]
    pub bin: Option<BinFile>,
}

fn zero_xy() -> [Range; 2] {
    [Range::Fixed(0.0), Range::Fixed(0.0)]
}
fn cabinet_width() -> Range {
    Range::Between([0.5, 0.6])
}
fn cabinet_depth() -> Range {
    Range::Between([0.42, 0.5])
}
fn cabinet_plinth() -> Range {
    Range::Between([0.3, 0.4])
}
fn cabinet_door() -> Range {
    Range::Between([0.55, 0.65])
}
fn table_size() -> [Range; 2] {
    [Range::Between([0.8, 1.0]), Range::Between([0.6, 0.75])]
}
fn table_height() -> Range {
    Range::Between([0.72, 0.78])
}
fn bin_height() -> Range {
    Range::Between([0.28, 0.36])
}
fn bin_size() -> [Range; 2] {
    [Range::Between([0.24, 0.3]), Range::Between([0.24, 0.3])]
}
fn yes() -> bool {
    true
}
fn cabinet_name() -> String {
    "cabinet".into()
}
fn table_name() -> String {
    "table".into()
}
fn white() -> String {
    "white".into()
}

/// Most loose objects a scene holds: the cabinet's doors and drawers take the segmentation ids
/// after them.
pub const MAX_SCENE_OBJECTS: usize = 40;

/// The scene of the paper's coffee mission: a white kitchen cabinet whose door hides a yellow bag
/// of coffee beans, and a table beside it.
pub const KITCHEN_TOML: &str = include_str!("../scenes/kitchen.toml");
/// The scene of the paper's clear-table mission: five assorted objects on a table, a bin beside it.
pub const CLEAR_TABLE_TOML: &str = include_str!("../scenes/clear_table.toml");
/// A drawer unit with a mug in its top drawer, and a counter.
pub const DRAWER_KITCHEN_TOML: &str = include_str!("../scenes/drawer_kitchen.toml");
/// Two cabinets with an object behind each door, and a table.
pub const TWO_CABINETS_TOML: &str = include_str!("../scenes/two_cabinets.toml");
/// A counter with five to eight objects and a bin beside it, and a table with look-alikes.
pub const COUNTER_BIN_TOML: &str = include_str!("../scenes/counter_bin.toml");

/// The built-in scenes' names, as [`SceneFile::builtin`] takes them.
pub const BUILTIN_SCENES: [&str; 5] = ["kitchen", "clear_table", "drawer_kitchen", "two_cabinets", "counter_bin"];

impl SceneFile {
    /// Parses a scene file, with the line and column of any mistake.
    pub fn from_toml(text: &str) -> Result<Self> {
        let file: Self = toml::from_str(text).map_err(|e| Error::InvalidConfig(format!("scene file: {e}")))?;
        file.validate()?;
        Ok(file)
    }

    /// A built-in scene by name (one of [`BUILTIN_SCENES`]).
    pub fn builtin(name: &str) -> Result<Self> {
        match name {
            "kitchen" => Self::from_toml(KITCHEN_TOML),
            "clear_table" | "clear-table" | "table" => Self::from_toml(CLEAR_TABLE_TOML),
            "drawer_kitchen" => Self::from_toml(DRAWER_KITCHEN_TOML),
            "two_cabinets" => Self::from_toml(TWO_CABINETS_TOML),
            "counter_bin" => Self::from_toml(COUNTER_BIN_TOML),
            other => Err(Error::InvalidConfig(format!(
                "no built-in scene {other:?}; the built-in scenes are {}, or give a .toml file",
                BUILTIN_SCENES.join(", ")
            ))),
        }
    }

    /// The cabinet and then the further cabinets, in the order they are generated.
    pub fn all_cabinets(&self) -> impl Iterator<Item = &CabinetFile> {
        self.cabinet.iter().chain(&self.cabinets)
    }

    /// The table and then the counter, with their place names.
    fn surfaces(&self) -> impl Iterator<Item = (&'static str, &TableFile)> {
        self.table.iter().map(|t| ("table", t)).chain(self.counter.iter().map(|t| ("counter", t)))
    }

    fn validate(&self) -> Result<()> {
        if self.all_cabinets().next().is_none() && self.surfaces().next().is_none() {
            return Err(Error::InvalidConfig(format!("scene {:?} has no cabinet, table or counter", self.name)));
        }
        if let Some(b) = &self.bin {
            let has = match b.beside.as_str() {
                "table" => self.table.is_some(),
                "counter" => self.counter.is_some(),
                other => {
                    return Err(Error::InvalidConfig(format!(
                        "bin beside {other:?}: it stands beside \"table\" or \"counter\""
                    )));
                }
            };
            if !has {
                return Err(Error::InvalidConfig(format!(
                    "a bin stands beside the {}, so the scene needs a {}",
                    b.beside, b.beside
                )));
            }
        }
        for c in self.all_cabinets() {
            if !matches!(c.color.as_str(), "white" | "wood") {
                return Err(Error::InvalidConfig(format!("{} color {:?}: use \"white\" or \"wood\"", c.name, c.color)));
            }
            if !c.door && c.drawer_rows() == 0 {
                return Err(Error::InvalidConfig(format!("{}: it has neither a door nor drawers", c.name)));
            }
            if c.drawer_rows() > 4 {
                return Err(Error::InvalidConfig(format!("{}: at most 4 rows of drawers", c.name)));
            }
        }
        let places = self.place_names();
        if let Some(dup) = first_repeated(&places) {
            return Err(Error::InvalidConfig(format!("two places are called {dup:?}; name each cabinet differently")));
        }
        if let Some(s) = &self.start
            && !places.contains(&s.as_str())
        {
            return Err(Error::InvalidConfig(format!(
                "start {s:?} is not a place of this scene ({})",
                places.join(", ")
            )));
        }
        let count = self.all_cabinets().map(|c| c.inside.len()).sum::<usize>()
            + self.surfaces().map(|(_, t)| t.objects.len() + t.random_objects[1]).sum::<usize>();
        if count > MAX_SCENE_OBJECTS {
            return Err(Error::InvalidConfig(format!(
                "scene {:?} has {count} objects; a scene holds at most {MAX_SCENE_OBJECTS}",
                self.name
            )));
        }
        for (place, t) in self.surfaces() {
            if t.random_objects[0] > t.random_objects[1] {
                return Err(Error::InvalidConfig(format!(
                    "{place} random_objects {:?}: give [fewest, most]",
                    t.random_objects
                )));
            }
        }
        let cabinet_objects = self.all_cabinets().flat_map(|c| &c.inside);
        for name in cabinet_objects.chain(self.surfaces().flat_map(|(_, t)| &t.objects)) {
            if name != "random" && name != "similar" {
                parse_object_name(name)?;
            }
        }
        Ok(())
    }

    fn place_names(&self) -> Vec<&str> {
        let mut out: Vec<&str> = self.all_cabinets().map(|c| c.name.as_str()).collect();
        out.extend(self.surfaces().map(|(name, _)| name));
        if self.bin.is_some() {
            out.push("bin");
        }
        out
    }
}

/// The first item that appeared before it in `items` (a name given twice).
fn first_repeated<T: PartialEq>(items: &[T]) -> Option<&T> {
    items.iter().enumerate().find_map(|(i, item)| items[..i].contains(item).then_some(item))
}

/// Splits "yellow bag of coffee beans" into a colour index and a family.
fn parse_object_name(name: &str) -> Result<(usize, ObjectFamily)> {
    let words: Vec<&str> = name.split_whitespace().collect();
    let color = words.first().and_then(|w| COLORS.iter().position(|(c, _)| c == w));
    let family = words
        .get(1)
        .and_then(|w| ObjectFamily::ALL.iter().chain(&[ObjectFamily::Bag]).copied().find(|f| f.noun() == *w));
    match (color, family) {
        (Some(c), Some(f)) => Ok((c, f)),
        _ => {
            let colors: Vec<&str> = COLORS.iter().map(|(c, _)| *c).collect();
            let nouns: Vec<&str> = ObjectFamily::ALL.iter().chain(&[ObjectFamily::Bag]).map(|f| f.noun()).collect();
            Err(Error::InvalidConfig(format!(
                "object {name:?}: name it colour then kind, then anything (\"yellow bag of coffee beans\"); colours: {}; kinds: {}",
                colors.join(", "),
                nouns.join(", ")
            )))
        }
    }
}

/// How far a robot's map is off from the scene, as a prior scan's would be: each place's pose is
/// drawn per place and seed with these standard deviations.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MapError {
    /// Of each coordinate of a place's position (x, y and height), m (default 0.02).
    pub place_sigma_m: f64,
    /// Of its heading, rad (default 2 degrees).
    pub place_sigma_rad: f64,
}

impl MapError {
    /// In words, for reports ("none", "2 cm and 2 deg per place").
    pub fn label(&self) -> String {
        if *self == Self::NONE {
            "none".into()
        } else {
            format!("{} cm and {} deg per place", self.place_sigma_m * 100.0, self.place_sigma_rad.to_degrees())
        }
    }

    /// Reads `--map-error`: `0` (or `none`) for an exact map, else `METRES,DEGREES` (`0.02,2`).
    pub fn parse(text: &str) -> Result<Self> {
        let t = text.trim();
        if t == "0" || t.eq_ignore_ascii_case("none") {
            return Ok(Self::NONE);
        }
        let bad = || Error::InvalidConfig(format!("map error {t:?}: give 0, or metres and degrees as in 0.02,2"));
        let (m, deg) = t.split_once(',').ok_or_else(bad)?;
        let (m, deg): (f64, f64) = (m.trim().parse().map_err(|_| bad())?, deg.trim().parse().map_err(|_| bad())?);
        let e = Self { place_sigma_m: m, place_sigma_rad: deg.to_radians() };
        e.validate()?;
        Ok(e)
    }

    /// A map exactly as the scene is (`--map-error 0`, for ablations).
    pub const NONE: MapError = MapError { place_sigma_m: 0.0, place_sigma_rad: 0.0 };

    /// A scan's error: 2 cm and 2 degrees.
    pub const DEFAULT: MapError = MapError { place_sigma_m: 0.02, place_sigma_rad: 2.0 * std::f64::consts::PI / 180.0 };

    /// Checks that both deviations are finite and not negative, and below 0.5 m and 30 degrees
    /// (more is no map at all).
    pub fn validate(&self) -> Result<()> {
        let ok = |v: f64, most: f64| v.is_finite() && (0.0..=most).contains(&v);
        if ok(self.place_sigma_m, 0.5) && ok(self.place_sigma_rad, 30f64.to_radians()) {
            Ok(())
        } else {
            Err(Error::InvalidConfig(format!(
                "map error {} m, {} degrees: each must be a number from 0 (up to 0.5 m and 30 degrees)",
                self.place_sigma_m,
                self.place_sigma_rad.to_degrees()
            )))
        }
    }
}

impl Default for MapError {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// A generated mission scene.
#[derive(Debug, Clone)]
pub struct MissionScene {
    /// The file it was generated from (with `seed`, all it takes to generate it again, as a
    /// robot server does).
    pub file: SceneFile,
    /// Seed it was generated from.
    pub seed: u64,
    /// Name from the file.
    pub name: String,
    /// The table.
    pub table: Option<TableSpec>,
    /// The counter.
    pub counter: Option<TableSpec>,
    /// The cabinets and drawer units, in the file's order (`cabinet` first).
    pub cabinets: Vec<CabinetSpec>,
    /// Each cabinet's place name, in the order of `cabinets`.
    pub cabinet_names: Vec<String>,
    /// The bin.
    pub bin: Option<BinSpec>,
    /// Loose objects.
    pub objects: Vec<PlacedObject>,
    /// Where each object starts: object name and place name.
    pub object_places: Vec<(String, String)>,
    /// Look of the floor.
    pub floor_material: Material,
    /// Lighting.
    pub lighting: Lighting,
    /// The places, exactly as the scene has them (the robot's map is [`Self::robot_map`]).
    pub places: Vec<MapPlace>,
    /// The place the robot starts at.
    pub start_place: String,
}

/// Distance from a place's front to the base origin, m, where the robot stands to look. The
/// base stands parallel to the front with the arm (base -y) reaching straight towards it, as a
/// Stretch works: the telescoping arm moves the camera towards and away from the place, the base's
/// forward translation (the IK's first joint, +-0.5 m) along the front, and the lift up and down.
/// With the wrist straight the point between the pads reaches 0.42 to 0.94 m from the base.
const CABINET_STANDOFF_M: f64 = 0.85;
/// Room above what stands in a drawer, under the divider or top above it, m.
const DRAWER_HEADROOM_M: f64 = 0.04;
const TABLE_STANDOFF_M: f64 = 0.36;
const BIN_STANDOFF_M: f64 = 0.45;

fn object_at(
    name: &str,
    rng: &mut ChaCha8Rng,
    used: &mut BTreeSet<String>,
    placed: &[PlacedObject],
) -> Result<(String, crate::objects::ObjectModel)> {
    if name == "similar" {
        return similar_object(rng, used, placed);
    }
    if name == "random" {
        for _ in 0..100 {
            let family = ObjectFamily::ALL[rng.random_range(0..ObjectFamily::ALL.len())];
            let color = rng.random_range(0..COLORS.len());
            let n = format!("{} {}", COLORS[color].0, family.noun());
            if used.insert(n.clone()) {
                return Ok((n, sample_object(family, color, rng)));
            }
        }
        return Err(Error::InvalidConfig("could not find an unused random object name".into()));
    }
    let (color, family) = parse_object_name(name)?;
    if !used.insert(name.to_string()) {
        return Err(Error::InvalidConfig(format!("object {name:?} appears twice")));
    }
    Ok((name.to_string(), sample_object(family, color, rng)))
}

/// A look-alike of an object already placed: its kind, in the nearest colour (RGB distance) that
/// no object of that kind has yet.
fn similar_object(
    rng: &mut ChaCha8Rng,
    used: &mut BTreeSet<String>,
    placed: &[PlacedObject],
) -> Result<(String, ObjectModel)> {
    if placed.is_empty() {
        return Err(Error::InvalidConfig(
            "a \"similar\" object copies one placed before it: list it after the object it resembles".into(),
        ));
    }
    let start = rng.random_range(0..placed.len());
    for k in 0..placed.len() {
        let model = &placed[(start + k) % placed.len()].model;
        let rgb = COLORS[model.color_index].1;
        let distance = |c: [f32; 3]| (0..3).map(|i| (c[i] - rgb[i]).powi(2)).sum::<f32>();
        let mut colours: Vec<usize> = (0..COLORS.len()).filter(|&c| c != model.color_index).collect();
        colours.sort_by(|a, b| distance(COLORS[*a].1).total_cmp(&distance(COLORS[*b].1)));
        for c in colours {
            let name = format!("{} {}", COLORS[c].0, model.family.noun());
            if used.insert(name.clone()) {
                return Ok((name, sample_object(model.family, c, rng)));
            }
        }
    }
    Err(Error::InvalidConfig("no colour is left for a \"similar\" object".into()))
}

/// What a scene's furniture holds and the map's places, gathered as each piece is generated.
#[derive(Default)]
struct SceneStock {
    objects: Vec<PlacedObject>,
    object_places: Vec<(String, String)>,
    used: BTreeSet<String>,
    places: Vec<MapPlace>,
}

impl SceneStock {
    /// Places an object `name` at `place`, with the next segmentation id.
    fn add(&mut self, name: String, model: ObjectModel, world_from_object: Isometry3<f64>, place: &str) {
        let id = FIRST_OBJECT_ID + u16::try_from(self.objects.len()).unwrap_or(0);
        self.objects.push(PlacedObject { id, name: name.clone(), model, world_from_object });
        self.object_places.push((name, place.to_string()));
    }
}

/// Generates a scene from a file and a seed.
pub fn generate_mission_scene(file: &SceneFile, seed: u64) -> Result<MissionScene> {
    file.validate()?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x6d15_5100_0000_0000);
    let mut stock = SceneStock::default();
    // The draws happen in this order (cabinets, counter, table, bin, room): a scene is its seed's.
    let mut cabinets: Vec<CabinetSpec> = Vec::new();
    let mut first_part_id = FIRST_OBJECT_ID + u16::try_from(MAX_SCENE_OBJECTS).unwrap_or(40);
    for c in file.all_cabinets() {
        let spec = generate_cabinet(c, first_part_id, &mut rng, &mut stock)?;
        first_part_id += 2 * u16::try_from(spec.parts.len()).unwrap_or(0);
        cabinets.push(spec);
    }
    let part_names: Vec<&str> = cabinets.iter().flat_map(|c| c.parts.iter().map(|p| p.name.as_str())).collect();
    if let Some(dup) = first_repeated(&part_names) {
        return Err(Error::InvalidConfig(format!(
            "two doors or drawers are called {dup:?}; give the cabinets names of their own"
        )));
    }
    // The counter before the table: look-alikes on the table copy what stands on the counter.
    let counter = file.counter.as_ref().map(|t| generate_table(t, "counter", &mut rng, &mut stock)).transpose()?;
    let table = file.table.as_ref().map(|t| generate_table(t, "table", &mut rng, &mut stock)).transpose()?;
    let beside = file.bin.as_ref().and_then(|b| {
        let surface = match b.beside.as_str() {
            "table" => table.as_ref(),
            "counter" => counter.as_ref(),
            _ => None,
        };
        surface.map(|t| (b, t))
    });
    let bin = beside.map(|(b, t)| generate_bin(b, t, &mut rng, &mut stock)).transpose()?;
    let SceneStock { objects, object_places, places, .. } = stock;
    let start_place = file.start.clone().unwrap_or_else(|| places[0].name.clone());
    let lighting = crate::articulated::room_lighting(&mut rng);
    let floor_material = Material {
        base: [rng.random_range(0.3..0.7), rng.random_range(0.3..0.6), rng.random_range(0.25..0.5)],
        accent: [rng.random_range(0.2..0.5), rng.random_range(0.2..0.5), rng.random_range(0.2..0.5)],
        pattern: Pattern::Checker { cell_m: rng.random_range(0.2..0.5) },
    };
    Ok(MissionScene {
        file: file.clone(),
        seed,
        name: file.name.clone(),
        table,
        counter,
        cabinet_names: file.all_cabinets().map(|c| c.name.clone()).collect(),
        cabinets,
        bin,
        objects,
        object_places,
        floor_material,
        lighting,
        places,
        start_place,
    })
}

/// A cabinet of a scene and what is stored inside it; its doors and drawers take segmentation
/// ids from `first_part_id` on.
fn generate_cabinet(
    c: &CabinetFile,
    first_part_id: u16,
    rng: &mut ChaCha8Rng,
    stock: &mut SceneStock,
) -> Result<CabinetSpec> {
    let (fx, fy) = (
        c.front_center_m[0].draw(rng, "cabinet front_center_m")?,
        c.front_center_m[1].draw(rng, "cabinet front_center_m")?,
    );
    let door_h = c.door_height_m.draw(rng, "cabinet door_height_m")?;
    // What a drawer unit holds is drawn first: its top drawer is made tall enough for it.
    let mut in_drawer = Vec::new();
    if !c.door {
        for name in &c.inside {
            in_drawer.push(object_at(name, rng, &mut stock.used, &stock.objects)?);
        }
    }
    let mut rows = if c.door { vec![door_h] } else { Vec::new() };
    for _ in 0..c.drawer_rows() {
        rows.push(rng.random_range(0.15..0.2));
    }
    let tallest_m = in_drawer.iter().map(|(_, m)| 2.0 * m.half_extents_m.z).fold(0.0, f64::max);
    if let Some(top) = rows.last_mut().filter(|_| !in_drawer.is_empty()) {
        // Front gaps, the drawer's floor and headroom: a drawer that opens drags what it holds
        // along only if nothing above rubs it.
        *top = top.max(tallest_m + crate::furniture::DRAWER_BOTTOM_M + DRAWER_HEADROOM_M);
    }
    let (carcass, fronts) = if c.color == "white" {
        (white_material(rng), white_material(rng))
    } else {
        let m = Material {
            base: [rng.random_range(0.4..0.7), rng.random_range(0.3..0.5), rng.random_range(0.2..0.35)],
            accent: [0.3, 0.2, 0.12],
            pattern: Pattern::Wood { period_m: rng.random_range(0.01..0.03) },
        };
        (m, m)
    };
    let v = rng.random_range(0.15..0.6f32);
    let layout = CabinetLayout {
        width_m: c.width_m.draw(rng, "cabinet width_m")?,
        depth_m: c.depth_m.draw(rng, "cabinet depth_m")?,
        base_m: c.plinth_m.draw(rng, "cabinet plinth_m")?,
        row_heights_m: rows,
        door_row: c.door.then_some(0),
        double_door: Some(false),
        carcass,
        fronts,
        handles: Material::solid([v, v, v]),
    };
    if layout.width_m < 0.3 || layout.depth_m < 0.3 || (c.door && door_h < 0.4) {
        return Err(Error::InvalidConfig(format!(
            "{}: a cabinet must be at least 0.3 m wide and deep with a door of at least 0.4 m",
            c.name
        )));
    }
    let mut spec = build_cabinet(rng, &layout, first_part_id);
    spec.world_from_cabinet = Isometry3::translation(fx, fy, 0.0);
    if c.name != "cabinet" {
        for part in &mut spec.parts {
            part.name = match (&part.joint, c.door) {
                (PartJoint::Hinge(_), _) => part.name.replacen("cabinet", &c.name, 1),
                (PartJoint::Slide, true) => format!("{} {}", c.name, part.name),
                (PartJoint::Slide, false) => part.name.clone(),
            };
        }
    }
    // Inside, on the floor of the door's compartment, towards the handle's side so that the
    // open door does not hide it; in a drawer unit, in the top drawer's box, across its width.
    let (free_side, floor_z, row) = if c.door {
        let free = match spec.parts[0].joint {
            PartJoint::Hinge(crate::furniture::HingeSide::Left) => 1.0,
            _ => -1.0,
        };
        (free, spec.rows[0].0, 0)
    } else {
        let top = spec.parts.last().map_or(0.0, |p| p.cabinet_from_part_closed.translation.z - p.panel_half_m.z);
        (1.0, top + crate::furniture::DRAWER_BOTTOM_M, spec.rows.len() - 1)
    };
    let mut in_drawer = in_drawer.into_iter();
    for (k, name) in c.inside.iter().enumerate() {
        let (name, model) = match in_drawer.next() {
            Some(drawn) => drawn,
            None => object_at(name, rng, &mut stock.used, &stock.objects)?,
        };
        #[allow(clippy::cast_precision_loss)]
        let x = if c.door {
            fx + free_side * (0.06 + 0.12 * k as f64) + rng.random_range(-0.02..0.02)
        } else {
            fx + (k as f64 - (c.inside.len() as f64 - 1.0) / 2.0) * 0.14 + rng.random_range(-0.02..0.02)
        };
        let y = fy + rng.random_range(0.16..0.22);
        // Inside the door's compartment, clear of the walls.
        let r = model.half_extents_m.xy().norm();
        let headroom_m = if c.door { 0.0 } else { DRAWER_HEADROOM_M - 0.01 };
        let fits_under = floor_z + 2.0 * model.half_extents_m.z + headroom_m <= spec.rows[row].1;
        // A drawer's box stands 3.5 cm inside the carcass's sides and 5 cm short of its back.
        let (side_m, back_m) = if c.door { (spec.wall_m, spec.wall_m) } else { (0.05, 0.05) };
        let room =
            (x - fx).abs() + r <= spec.width_m / 2.0 - side_m && y + r <= fy + spec.depth_m - back_m && fits_under;
        if !room {
            return Err(Error::InvalidConfig(format!(
                "the {} ({:.2} m wide, {:.2} m deep) has no room inside for {name:?}: it holds {k} of the {} objects asked",
                c.name,
                spec.width_m,
                spec.depth_m,
                c.inside.len()
            )));
        }
        let z = floor_z + model.half_extents_m.z + 0.002;
        let yaw = rng.random_range(-0.3..0.3);
        stock.add(name, model, Isometry3::new(Vector3::new(x, y, z), Vector3::z() * yaw), &c.name);
    }
    let (hw, d) = (spec.width_m / 2.0, spec.depth_m);
    stock.places.push(MapPlace {
        name: c.name.clone(),
        kind: PlaceKind::Cabinet,
        front_m: [fx, fy],
        facing_xy: [0.0, -1.0],
        standoff_m: CABINET_STANDOFF_M,
        look_at_m: [fx, fy, (spec.rows[row].0 + spec.rows[row].1) / 2.0],
        top_height_m: spec.base_m + spec.height_m,
        // The closed fronts stand a few centimetres proud of the carcass.
        footprint_m: vec![[fx - hw, fy - 0.04], [fx + hw, fy - 0.04], [fx + hw, fy + d], [fx - hw, fy + d]],
    });
    Ok(spec)
}

/// A surface of a scene (the table or the counter, by `place`) and the objects on it.
fn generate_table(t: &TableFile, place: &str, rng: &mut ChaCha8Rng, stock: &mut SceneStock) -> Result<TableSpec> {
    let spec = TableSpec {
        half_extents_m: Vector3::new(
            t.size_m[0].draw(rng, "table size_m")? / 2.0,
            t.size_m[1].draw(rng, "table size_m")? / 2.0,
            0.02,
        ),
        top_height_m: t.height_m.draw(rng, "table height_m")?,
        material: Material {
            base: [rng.random_range(0.4..0.8), rng.random_range(0.3..0.6), rng.random_range(0.2..0.45)],
            accent: [0.3, 0.2, 0.12],
            pattern: Pattern::Wood { period_m: rng.random_range(0.01..0.04) },
        },
        friction: rng.random_range(0.6..0.9),
        center_xy_m: [t.center_m[0].draw(rng, "table center_m")?, t.center_m[1].draw(rng, "table center_m")?],
        yaw_rad: 0.0,
    };
    if spec.half_extents_m.x < 0.25 || spec.half_extents_m.y < 0.2 || !(0.4..1.2).contains(&spec.top_height_m) {
        return Err(Error::InvalidConfig(format!("the {place} must be at least 0.5 x 0.4 m and 0.4 to 1.2 m high")));
    }
    // Objects stand in the half of the top nearest the robot, where the arm reaches.
    let (hx, hy) = (spec.half_extents_m.x, spec.half_extents_m.y);
    let mut discs: Vec<(f64, f64, f64)> = Vec::new();
    let mut names = t.objects.clone();
    let [fewest, most] = t.random_objects;
    if most > 0 {
        names.extend(std::iter::repeat_n("random".to_string(), rng.random_range(fewest..=most)));
    }
    for name in &names {
        let (name, model) = object_at(name, rng, &mut stock.used, &stock.objects)?;
        let r = model.half_extents_m.xy().norm() + 0.02;
        let mut placed = None;
        for _ in 0..200 {
            let x = rng.random_range(-(hx - 0.12).min(0.28)..(hx - 0.12).min(0.28));
            let y = rng.random_range(-hy + 0.1..(-hy + 0.1 + 0.22).min(hy - r));
            if discs.iter().all(|(px, py, pr)| ((x - px).powi(2) + (y - py).powi(2)).sqrt() > pr + r) {
                placed = Some((x, y));
                break;
            }
        }
        // Crowded near the front (large objects, a small table): anywhere on the near half
        // of the top, still within the arm's reach from the table's station. Only seeds
        // whose placement failed take this path, so every other scene stays as it was.
        if placed.is_none() {
            for _ in 0..400 {
                let x = rng.random_range(-(hx - r)..(hx - r));
                let y = rng.random_range(-hy + r..(-hy + 0.4).min(hy - r));
                if discs.iter().all(|(px, py, pr)| ((x - px).powi(2) + (y - py).powi(2)).sqrt() > pr + r) {
                    placed = Some((x, y));
                    break;
                }
            }
        }
        let (x, y) = placed.ok_or_else(|| Error::InvalidConfig(format!("no room on the {place} for {name:?}")))?;
        discs.push((x, y, r));
        let z = spec.top_height_m + model.half_extents_m.z + 0.002;
        let p = spec.world_from_top() * Point3::new(x, y, 0.0);
        let yaw = rng.random_range(-3.1..3.1);
        stock.add(name, model, Isometry3::new(Vector3::new(p.x, p.y, z), Vector3::z() * yaw), place);
    }
    let c = spec.world_from_top();
    let front = c * Point3::new(0.0, -hy, 0.0);
    let look = c * Point3::new(0.0, -hy + 0.2, 0.0);
    let corner = |x: f64, y: f64| {
        let p = c * Point3::new(x, y, 0.0);
        [p.x, p.y]
    };
    stock.places.push(MapPlace {
        name: place.into(),
        kind: PlaceKind::Surface,
        front_m: [front.x, front.y],
        facing_xy: [0.0, -1.0],
        standoff_m: TABLE_STANDOFF_M,
        look_at_m: [look.x, look.y, look.z],
        top_height_m: spec.top_height_m,
        footprint_m: vec![corner(-hx, -hy), corner(hx, -hy), corner(hx, hy), corner(-hx, hy)],
    });
    Ok(spec)
}

/// The bin beside surface `t`.
fn generate_bin(b: &BinFile, t: &TableSpec, rng: &mut ChaCha8Rng, stock: &mut SceneStock) -> Result<BinSpec> {
    let inner = (b.inner_m[0].draw(rng, "bin inner_m")? / 2.0, b.inner_m[1].draw(rng, "bin inner_m")? / 2.0);
    let height = b.height_m.draw(rng, "bin height_m")?;
    if !(0.05..=0.5).contains(&inner.0) || !(0.05..=0.5).contains(&inner.1) || !(0.1..=1.0).contains(&height) {
        return Err(Error::InvalidConfig(format!(
            "the bin must be 0.1 to 1 m across inside and 0.1 to 1 m high, not {:.2} x {:.2} x {height:.2} m",
            2.0 * inner.0,
            2.0 * inner.1
        )));
    }
    let top = t.world_from_top();
    let c = top * Point3::new(t.half_extents_m.x + inner.0 + 0.1, -t.half_extents_m.y + inner.1 + 0.02, 0.0);
    let spec = BinSpec {
        bottom_center_m: Point3::new(c.x, c.y, 0.0),
        inner_half_m: inner,
        height_m: height,
        wall_m: 0.012,
        material: Material::solid([rng.random_range(0.1..0.5), rng.random_range(0.1..0.5), rng.random_range(0.2..0.6)]),
    };
    let (ox, oy) = (inner.0 + spec.wall_m, inner.1 + spec.wall_m);
    stock.places.push(MapPlace {
        name: "bin".into(),
        kind: PlaceKind::Container,
        front_m: [c.x, c.y - inner.1],
        facing_xy: [0.0, -1.0],
        standoff_m: BIN_STANDOFF_M,
        look_at_m: [c.x, c.y, height],
        top_height_m: height,
        footprint_m: vec![[c.x - ox, c.y - oy], [c.x + ox, c.y - oy], [c.x + ox, c.y + oy], [c.x - ox, c.y + oy]],
    });
    Ok(spec)
}

impl MissionScene {
    /// A place of the map by name.
    pub fn place(&self, name: &str) -> Option<&MapPlace> {
        self.places.iter().find(|p| p.name == name)
    }

    /// The names of the loose objects.
    pub fn names_of_objects(&self) -> Vec<String> {
        self.objects.iter().map(|o| o.name.clone()).collect()
    }

    /// The robot's map of this scene, exact: every place where it is, the doors and drawers,
    /// and what is stored where at the start.
    pub fn robot_map(&self) -> Map {
        Map {
            name: self.name.clone(),
            start_place: self.start_place.clone(),
            places: self.places.clone(),
            parts: self.cabinets.iter().zip(&self.cabinet_names).flat_map(|(c, name)| map_parts(c, name)).collect(),
            inventory: self
                .object_places
                .iter()
                .map(|(object, place)| StoredObject { object: object.clone(), place: place.clone() })
                .collect(),
        }
    }

    /// The robot's map of this scene as a prior scan with `error` would have it: each place's
    /// pose off by a seeded draw (its front, look-at point, footprint and the heights of its
    /// doors and drawers moving together), the names, kinds and inventory right. Never the live
    /// state: whether a door is open is for perception to tell.
    pub fn robot_map_with(&self, error: &MapError) -> Map {
        let mut map = self.robot_map();
        if *error == MapError::NONE {
            return map;
        }
        for (k, place) in map.places.iter_mut().enumerate() {
            let mut rng = ChaCha8Rng::seed_from_u64(self.seed ^ 0x6d61_7000_0000_0000 ^ (k as u64));
            let mut draw = |sigma: f64| sigma * gaussian(&mut rng);
            let (dx, dy, dz, yaw) = (
                draw(error.place_sigma_m),
                draw(error.place_sigma_m),
                draw(error.place_sigma_m),
                draw(error.place_sigma_rad),
            );
            let (c, s) = (yaw.cos(), yaw.sin());
            let origin = place.front_m;
            let moved = |p: [f64; 2]| {
                let (x, y) = (p[0] - origin[0], p[1] - origin[1]);
                [origin[0] + c * x - s * y + dx, origin[1] + s * x + c * y + dy]
            };
            let turned = |v: [f64; 2]| [c * v[0] - s * v[1], s * v[0] + c * v[1]];
            place.front_m = moved(place.front_m);
            place.facing_xy = turned(place.facing_xy);
            let look = moved([place.look_at_m[0], place.look_at_m[1]]);
            place.look_at_m = [look[0], look[1], place.look_at_m[2] + dz];
            place.top_height_m += dz;
            place.footprint_m = place.footprint_m.iter().map(|p| moved(*p)).collect();
            for part in map.parts.iter_mut().filter(|p| p.place == place.name) {
                part.bottom_height_m += dz;
                part.top_height_m += dz;
                part.handle_height_m += dz;
            }
        }
        map
    }

    /// Builds the world with a Stretch at the start place's station, arm at home, knowing its
    /// base pose as `odometry` says.
    pub fn build_stretch_with(&self, params: SimParams, odometry: Odometry) -> Result<StretchSimRobot> {
        let mut robot = self.build_stretch(params)?;
        robot.set_odometry(odometry, self.seed);
        Ok(robot)
    }

    /// Builds the world with a Stretch at the start place's station, arm at home; its odometry
    /// exact.
    pub fn build_stretch(&self, params: SimParams) -> Result<StretchSimRobot> {
        let embodiment = Embodiment::stretch3().map_err(|e| Error::InvalidConfig(e.to_string()))?;
        let start = self
            .place(&self.start_place)
            .ok_or_else(|| Error::InvalidConfig(format!("no place {:?}", self.start_place)))?;
        let q = embodiment.home_joints.clone();
        let station = start.world_from_station();
        let camera =
            StretchSimRobot::camera_for(&embodiment, &station, &q).map_err(|e| Error::InvalidConfig(e.to_string()))?;
        let spec = WorldSpec {
            table: self.table.as_ref(),
            floor_material: self.floor_material,
            objects: &self.objects,
            cabinets: &self.cabinets,
            counter: self.counter.as_ref(),
            bin: self.bin.as_ref(),
            world_from_camera_start: camera,
            lighting: self.lighting,
        };
        let world = SimWorld::new(&spec, params);
        Ok(StretchSimRobot::new(world, embodiment, station, q))
    }
}

/// The doors and drawers of a cabinet (the map's place `place`) as a map lists them: how each
/// moves and its heights.
fn map_parts(cabinet: &CabinetSpec, place: &str) -> Vec<MapPart> {
    cabinet
        .parts
        .iter()
        .map(|p| {
            let world_from_part = cabinet.world_from_cabinet * p.cabinet_from_part_closed;
            // The opening's bottom and top: the row of fronts the part closes (the cabinet
            // stands on the floor, so row heights are heights above it).
            let centre_z = p.cabinet_from_part_closed.translation.z;
            let (bottom, top) = cabinet
                .rows
                .iter()
                .copied()
                .find(|(lo, hi)| (*lo..=*hi).contains(&centre_z))
                .unwrap_or((centre_z - p.panel_half_m.z, centre_z + p.panel_half_m.z));
            MapPart {
                name: p.name.clone(),
                place: place.into(),
                kind: if p.joint == PartJoint::Slide { PartKind::Drawer } else { PartKind::Door },
                hinge: match p.joint {
                    PartJoint::Hinge(crate::furniture::HingeSide::Left) => Some(HingeSide::Left),
                    PartJoint::Hinge(crate::furniture::HingeSide::Right) => Some(HingeSide::Right),
                    PartJoint::Slide => None,
                },
                bottom_height_m: bottom,
                top_height_m: top,
                handle_height_m: (world_from_part * p.handle.center_part).z,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_builtin_scenes_parse_and_generate_deterministically() {
        for name in BUILTIN_SCENES {
            let file = SceneFile::builtin(name).unwrap();
            for seed in 0..20 {
                let a = generate_mission_scene(&file, seed).unwrap();
                let b = generate_mission_scene(&file, seed).unwrap();
                assert_eq!(a.names_of_objects(), b.names_of_objects());
                assert_eq!(a.places, b.places);
            }
        }
        let kitchen = generate_mission_scene(&SceneFile::builtin("kitchen").unwrap(), 3).unwrap();
        assert!(kitchen.objects.iter().any(|o| o.name == "yellow bag of coffee beans"));
        assert_eq!(kitchen.cabinets.first().map(|c| c.parts[0].name.as_str()), Some("cabinet door"));
        let clear = generate_mission_scene(&SceneFile::builtin("clear_table").unwrap(), 3).unwrap();
        assert_eq!(clear.objects.len(), 5);
        assert!(clear.bin.is_some());
    }

    #[test]
    fn the_harder_kitchens_have_named_fronts_a_filled_drawer_and_look_alikes() {
        for seed in 0..10 {
            let drawers = generate_mission_scene(&SceneFile::builtin("drawer_kitchen").unwrap(), seed).unwrap();
            let map = drawers.robot_map();
            let top = map.part("top drawer").unwrap();
            assert_eq!(top.place, "drawers");
            assert!(map.part("middle drawer").is_some() && map.part("bottom drawer").is_some());
            // The mug stands in the top drawer's box, under the carcass top with room to spare.
            let mug = drawers.objects.iter().find(|o| o.name == "red mug").unwrap();
            let z = mug.world_from_object.translation.z;
            assert!(z - mug.model.half_extents_m.z > top.bottom_height_m, "seed {seed}");
            assert!(z + mug.model.half_extents_m.z + 0.02 < top.top_height_m, "seed {seed}");
            assert_eq!(map.place("counter").map(|p| p.kind), Some(PlaceKind::Surface));

            let two = generate_mission_scene(&SceneFile::builtin("two_cabinets").unwrap(), seed).unwrap();
            let map = two.robot_map();
            for (door, place, object) in [
                ("left cabinet door", "left cabinet", "red mug"),
                ("right cabinet door", "right cabinet", "green bowl"),
            ] {
                assert_eq!(map.part(door).map(|p| p.place.as_str()), Some(place));
                assert_eq!(map.stored_at(object), Some(place));
            }
            let ids: BTreeSet<u16> = two.cabinets.iter().flat_map(|c| c.parts.iter().map(|p| p.id)).collect();
            assert_eq!(ids.len(), 2, "each door has its own segmentation id");

            let counter = generate_mission_scene(&SceneFile::builtin("counter_bin").unwrap(), seed).unwrap();
            let on = |place: &str| {
                counter
                    .objects
                    .iter()
                    .filter(|o| counter.object_places.iter().any(|(n, p)| *n == o.name && p == place))
                    .collect::<Vec<_>>()
            };
            assert!((5..=8).contains(&on("counter").len()), "seed {seed}");
            // Each look-alike on the table is of a kind on the counter, in another colour.
            for alike in on("table") {
                assert!(on("counter").iter().any(|o| o.model.family == alike.model.family && o.model.color_index != alike.model.color_index));
            }
            assert!(counter.bin.as_ref().unwrap().bottom_center_m.x > counter.counter.as_ref().unwrap().center_xy_m[0]);
        }
    }

    #[test]
    fn mistakes_in_a_scene_file_are_named() {
        // The file is refused as it is read, or it reads and its scene cannot be made.
        let refused = |toml: &str| SceneFile::from_toml(toml).unwrap_err().to_string();
        let unmade =
            |toml: &str| generate_mission_scene(&SceneFile::from_toml(toml).unwrap(), 0).unwrap_err().to_string();
        let e = refused("name = \"x\"\n[table]\nheight_m = \"tall\"\n");
        assert!(e.contains("height_m"), "{e}");
        let e = refused("name = \"x\"\n[table]\nobjects = [\"elephant\"]\n");
        assert!(e.contains("elephant") && e.contains("kinds"), "{e}");
        let e = refused("name = \"x\"\n[bin]\n");
        assert!(e.contains("table"), "{e}");
        let e = refused("name = \"x\"\nstart = \"garage\"\n[table]\n");
        assert!(e.contains("garage"), "{e}");
        let e = refused(&format!("name = \"x\"\n[table]\nobjects = [{}]\n", vec!["\"random\""; 41].join(", ")));
        assert!(e.contains("41 objects") && e.contains("40"), "{e}");
        let e = unmade(
            "name = \"x\"\n[cabinet]\nwidth_m = 0.5\ninside = [\"red mug\", \"blue can\", \"green box\", \"teal box\"]\n",
        );
        assert!(e.contains("no room inside"), "{e}");
        let e = unmade("name = \"x\"\n[table]\n[bin]\ninner_m = [0.01, 0.3]\n");
        assert!(e.contains("bin must be"), "{e}");
        let e = refused("name = \"x\"\n[cabinet]\n[[cabinets]]\nfront_center_m = [1.0, 0.0]\n");
        assert!(e.contains("two places are called \"cabinet\""), "{e}");
        let e = refused("name = \"x\"\n[[cabinets]]\nname = \"c\"\ndoor = false\ndrawers = 0\n");
        assert!(e.contains("neither a door nor drawers"), "{e}");
        let e = refused("name = \"x\"\n[table]\n[bin]\nbeside = \"counter\"\n");
        assert!(e.contains("needs a counter"), "{e}");
        let e = unmade("name = \"x\"\n[table]\nobjects = [\"similar\"]\n");
        assert!(e.contains("copies one placed before it"), "{e}");
        let e = unmade(
            "name = \"x\"\n[[cabinets]]\nname = \"a\"\ndoor = false\n[[cabinets]]\nname = \"b\"\ndoor = false\nfront_center_m = [1.0, 0.0]\n",
        );
        assert!(e.contains("two doors or drawers are called \"drawer\""), "{e}");
        let e = unmade("name = \"x\"\n[table]\nsize_m = [[1.0, 0.5], 0.6]\n");
        assert!(e.contains("size_m"), "{e}");
    }
}
