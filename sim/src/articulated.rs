//! EgoGym Open and Close: seeded cabinet scenes, rewards, success and failure modes.

use nalgebra::{Isometry3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::furniture::{CabinetSpec, PartFilter, generate_cabinet};
use crate::objects::{COLORS, ObjectFamily, sample_object};
use crate::render::{Lighting, Material, Pattern};
use crate::scene::{FIRST_OBJECT_ID, PlacedObject, look_at};
use crate::world::{PartState, SimWorld, WorldSpec};
use crate::{Error, Result};

/// Open succeeds when the part ends at least this far open (fraction of its range). Half the
/// range is a door at 50-57 degrees or a drawer out by 11-22 cm: open enough to reach in, and
/// clearly more than a nudge.
pub const OPEN_SUCCESS_FRACTION: f64 = 0.5;
/// Close succeeds when the part ends within this fraction of closed: a door within 5-6 degrees,
/// a drawer within 1-2 cm, which is closed to the eye and to a verifier.
pub const CLOSE_SUCCESS_FRACTION: f64 = 0.05;
/// Movement (fraction of range) below which a part counts as not moved.
pub const MOVED_FRACTION: f64 = 0.03;

/// Open or Close.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ArticulatedTask {
    /// Open a door or drawer.
    Open,
    /// Close a door or drawer.
    Close,
}

/// How articulated scenes are generated.
#[derive(Debug, Clone, PartialEq)]
pub struct ArticulatedSceneConfig {
    /// Open or Close.
    pub task: ArticulatedTask,
    /// Which kind of part is the target (default any).
    pub filter: PartFilter,
    /// Fewest distractor objects on the cabinet (default 0).
    pub distractors_min: usize,
    /// Most distractor objects on the cabinet (default 2).
    pub distractors_max: usize,
    /// Probability that the task is already done at the start: the target already open for Open,
    /// already closed for Close (default 0).
    pub already_done_probability: f64,
    /// Range of the start position across the view, m (default 0.16).
    pub start_jitter_horizontal_m: f64,
    /// Range of the start height, m (default 0.11).
    pub start_jitter_vertical_m: f64,
}

impl ArticulatedSceneConfig {
    /// Defaults for a task.
    pub fn new(task: ArticulatedTask) -> Self {
        Self {
            task,
            filter: PartFilter::Any,
            distractors_min: 0,
            distractors_max: 2,
            already_done_probability: 0.0,
            start_jitter_horizontal_m: 0.16,
            start_jitter_vertical_m: 0.11,
        }
    }

    /// Largest number of distractors on a cabinet.
    pub const MAX_DISTRACTORS: usize = 3;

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
                "at most {} distractors fit on a cabinet, {} asked",
                Self::MAX_DISTRACTORS,
                self.distractors_max
            )));
        }
        if !(0.0..=1.0).contains(&self.already_done_probability) {
            return Err(Error::InvalidConfig(format!(
                "already-done probability {} outside 0..1",
                self.already_done_probability
            )));
        }
        Ok(())
    }
}

/// A generated Open or Close scene.
#[derive(Debug, Clone)]
pub struct ArticulatedScene {
    /// The seed.
    pub seed: u64,
    /// The task.
    pub task: ArticulatedTask,
    /// The cabinet.
    pub cabinet: CabinetSpec,
    /// Index of the target part in `cabinet.parts`.
    pub target_part: usize,
    /// Distractor objects on the cabinet.
    pub objects: Vec<PlacedObject>,
    /// Floor look.
    pub floor_material: Material,
    /// Start pose of the wrist camera.
    pub world_from_camera_start: Isometry3<f64>,
    /// Lighting.
    pub lighting: Lighting,
}

impl ArticulatedScene {
    /// The view the physics world is built from.
    pub fn world_spec(&self) -> WorldSpec<'_> {
        WorldSpec {
            table: None,
            floor_material: self.floor_material,
            objects: &self.objects,
            cabinets: std::slice::from_ref(&self.cabinet),
            counter: None,
            bin: None,
            world_from_camera_start: self.world_from_camera_start,
            lighting: self.lighting,
        }
    }

    /// The target part.
    pub fn target(&self) -> &crate::furniture::PartSpec {
        &self.cabinet.parts[self.target_part]
    }
}

/// Generates the Open or Close scene of a seed.
pub fn generate_articulated_scene(seed: u64, config: &ArticulatedSceneConfig) -> Result<ArticulatedScene> {
    config.validate()?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x0a11_ce5e_ed00_0000);
    let (mut cabinet, target_part) = generate_cabinet(&mut rng, config.filter, FIRST_OBJECT_ID + 20);
    let already_done = rng.random_bool(config.already_done_probability);
    let start_fraction = match (config.task, already_done) {
        (ArticulatedTask::Open, false) | (ArticulatedTask::Close, true) => 0.0,
        (ArticulatedTask::Open, true) => rng.random_range(0.6..0.9),
        (ArticulatedTask::Close, false) => rng.random_range(0.35..0.8),
    };
    cabinet.parts[target_part].initial_fraction = start_fraction;
    let floor_material = Material {
        base: [rng.random_range(0.3..0.8), rng.random_range(0.3..0.7), rng.random_range(0.2..0.6)],
        accent: [rng.random_range(0.2..0.6), rng.random_range(0.2..0.6), rng.random_range(0.2..0.6)],
        pattern: Pattern::Checker { cell_m: rng.random_range(0.1..0.4) },
    };
    // Distractors stand on the cabinet's top.
    let top_z = cabinet.base_m + cabinet.height_m;
    let n = rng.random_range(config.distractors_min..=config.distractors_max);
    let mut objects: Vec<PlacedObject> = Vec::new();
    let mut names = std::collections::BTreeSet::new();
    let mut tries = 0;
    while objects.len() < n && tries < 50 {
        tries += 1;
        let family = ObjectFamily::ALL[rng.random_range(0..ObjectFamily::ALL.len())];
        let color = rng.random_range(0..COLORS.len());
        let name = format!("{} {}", COLORS[color].0, family.noun());
        if !names.insert(name.clone()) {
            continue;
        }
        let model = sample_object(family, color, &mut rng);
        let slot = objects.len() as f64;
        let x = -cabinet.width_m / 2.0 + 0.08 + slot * 0.16;
        if x > cabinet.width_m / 2.0 - 0.06 {
            break;
        }
        let y = cabinet.depth_m / 2.0 + rng.random_range(-0.05..0.05);
        let z = top_z + model.half_extents_m.z + 0.002;
        #[allow(clippy::cast_possible_truncation)]
        let id = FIRST_OBJECT_ID + objects.len() as u16;
        objects.push(PlacedObject {
            id,
            name,
            model,
            world_from_object: Isometry3::new(Vector3::new(x, y, z), Vector3::z() * rng.random_range(-3.1..3.1)),
        });
    }
    // Start in front of the target's handle, looking at it, jittered like the paper's 16 x 11 cm.
    let part = &cabinet.parts[target_part];
    let world_from_part = cabinet.world_from_cabinet * part.cabinet_from_part(start_fraction);
    let handle = world_from_part * part.handle.center_part;
    let outward = world_from_part.rotation * -Vector3::y();
    let side = Vector3::z().cross(&outward).normalize();
    let eye = handle
        + outward * rng.random_range(0.34..0.40)
        + Vector3::z() * rng.random_range(0.03..0.08)
        + side * (rng.random_range(-0.5..0.5) * config.start_jitter_horizontal_m)
        + Vector3::z() * (rng.random_range(-0.5..0.5) * config.start_jitter_vertical_m);
    let world_from_camera_start = look_at(&eye, &handle);
    let lighting = room_lighting(&mut rng);
    Ok(ArticulatedScene {
        seed,
        task: config.task,
        cabinet,
        target_part,
        objects,
        floor_material,
        world_from_camera_start,
        lighting,
    })
}

/// Indoor lighting in front of furniture: the light from above and behind the robot, a light
/// background.
pub fn room_lighting(rng: &mut impl Rng) -> Lighting {
    Lighting {
        towards_light_world: nalgebra::Vector3::new(
            rng.random_range(-0.6..0.6f32),
            rng.random_range(-0.9..-0.2f32),
            1.0,
        )
        .normalize(),
        ambient: rng.random_range(0.3..0.45),
        background: [rng.random_range(0.5..0.9), rng.random_range(0.5..0.9), rng.random_range(0.5..0.9)],
    }
}

/// The outcome of an Open episode (first match wins).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum OpenOutcome {
    /// The target was already open when Open was called: nothing to do, not a policy failure.
    AlreadyOpen,
    /// Ended at least half open.
    Success,
    /// Ended at least a tenth open, less than half.
    OpenedPartly,
    /// Held the handle and moved the part, but lost it and the part fell back.
    SlippedOff,
    /// Touched the target's handle or front without moving it.
    TouchedNotOpened,
    /// Touched only another door, drawer or the carcass.
    WrongPart,
    /// Never touched the cabinet.
    NeverReached,
}

/// The outcome of a Close episode (first match wins).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum CloseOutcome {
    /// The target was already closed when Close was called: nothing to do, not a policy failure.
    AlreadyClosed,
    /// Ended within 5% of closed.
    Success,
    /// Closed by at least a tenth of the range, but not fully.
    ClosedPartly,
    /// Ended more open than it started.
    OpenedFurther,
    /// Touched the target without closing it.
    TouchedNotClosed,
    /// Touched only another door, drawer or the carcass.
    WrongPart,
    /// Never touched the cabinet.
    NeverReached,
}

macro_rules! labels {
    ($t:ty { $($v:ident => $l:literal),* $(,)? }) => {
        impl $t {
            /// Every outcome, in classification order.
            pub const ALL: &'static [$t] = &[$(<$t>::$v),*];
            /// The label used in tables and JSON.
            pub fn label(self) -> &'static str {
                match self { $(<$t>::$v => $l),* }
            }
        }
    };
}

labels!(OpenOutcome {
    AlreadyOpen => "already_open",
    Success => "success",
    OpenedPartly => "opened_partly",
    SlippedOff => "slipped_off",
    TouchedNotOpened => "touched_not_opened",
    WrongPart => "wrong_part",
    NeverReached => "never_reached",
});

labels!(CloseOutcome {
    AlreadyClosed => "already_closed",
    Success => "success",
    ClosedPartly => "closed_partly",
    OpenedFurther => "opened_further",
    TouchedNotClosed => "touched_not_closed",
    WrongPart => "wrong_part",
    NeverReached => "never_reached",
});

/// What the Open and Close classifiers look at.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ArticulatedFacts {
    /// Opening at the start (fraction of range).
    pub initial_fraction: f64,
    /// Opening at the end.
    pub final_fraction: f64,
    /// Largest opening.
    pub max_fraction: f64,
    /// Smallest opening.
    pub min_fraction: f64,
    /// A finger touched the target's handle.
    pub touched_handle: bool,
    /// A finger touched the target's front or box.
    pub touched_front: bool,
    /// A finger touched another part or the carcass.
    pub touched_other: bool,
    /// "door" or "drawer".
    pub kind: &'static str,
    /// A door's hinge side.
    pub hinge_side: Option<crate::furniture::HingeSide>,
}

/// Open's ordered decision tree.
pub fn classify_open(f: &ArticulatedFacts) -> OpenOutcome {
    let touched_target = f.touched_handle || f.touched_front;
    if f.initial_fraction >= OPEN_SUCCESS_FRACTION {
        OpenOutcome::AlreadyOpen
    } else if f.final_fraction >= OPEN_SUCCESS_FRACTION {
        OpenOutcome::Success
    } else if f.final_fraction >= 0.1 {
        OpenOutcome::OpenedPartly
    } else if f.touched_handle && f.max_fraction - f.initial_fraction >= MOVED_FRACTION {
        OpenOutcome::SlippedOff
    } else if touched_target {
        OpenOutcome::TouchedNotOpened
    } else if f.touched_other {
        OpenOutcome::WrongPart
    } else {
        OpenOutcome::NeverReached
    }
}

/// Close's ordered decision tree.
pub fn classify_close(f: &ArticulatedFacts) -> CloseOutcome {
    let touched_target = f.touched_handle || f.touched_front;
    if f.initial_fraction <= CLOSE_SUCCESS_FRACTION {
        CloseOutcome::AlreadyClosed
    } else if f.final_fraction <= CLOSE_SUCCESS_FRACTION {
        CloseOutcome::Success
    } else if f.final_fraction <= f.initial_fraction - 0.1 {
        CloseOutcome::ClosedPartly
    } else if f.final_fraction >= f.initial_fraction + MOVED_FRACTION {
        CloseOutcome::OpenedFurther
    } else if touched_target {
        CloseOutcome::TouchedNotClosed
    } else if f.touched_other {
        CloseOutcome::WrongPart
    } else {
        CloseOutcome::NeverReached
    }
}

/// Collects the facts about the part named `target` from the world.
pub fn articulated_facts(world: &SimWorld, target: &str) -> Option<ArticulatedFacts> {
    let states = world.part_states();
    let t: &PartState = states.iter().find(|s| s.name == target)?;
    let touched_other =
        world.touched_carcass() || states.iter().any(|s| s.name != target && (s.touched_front || s.touched_handle));
    Some(ArticulatedFacts {
        initial_fraction: t.initial_fraction,
        final_fraction: t.fraction,
        max_fraction: t.max_fraction,
        min_fraction: t.min_fraction,
        touched_handle: t.touched_handle,
        touched_front: t.touched_front,
        touched_other,
        kind: t.joint.kind_name(),
        hinge_side: match t.joint {
            crate::furniture::PartJoint::Hinge(side) => Some(side),
            crate::furniture::PartJoint::Slide => None,
        },
    })
}

/// EgoGym's Open reward (fraction opened) or Close reward (residual to closed, `1 - fraction`).
pub fn articulated_reward(task: ArticulatedTask, facts: &ArticulatedFacts) -> f64 {
    match task {
        ArticulatedTask::Open => facts.final_fraction,
        ArticulatedTask::Close => 1.0 - facts.final_fraction,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn facts(initial: f64, fin: f64) -> ArticulatedFacts {
        ArticulatedFacts {
            initial_fraction: initial,
            final_fraction: fin,
            max_fraction: initial.max(fin),
            min_fraction: initial.min(fin),
            touched_handle: false,
            touched_front: false,
            touched_other: false,
            kind: "door",
            hinge_side: Some(crate::furniture::HingeSide::Left),
        }
    }

    #[test]
    fn open_tree_order() {
        assert_eq!(classify_open(&facts(0.7, 0.7)), OpenOutcome::AlreadyOpen);
        assert_eq!(classify_open(&facts(0.0, 0.55)), OpenOutcome::Success);
        assert_eq!(classify_open(&facts(0.0, 0.2)), OpenOutcome::OpenedPartly);
        let slipped = ArticulatedFacts { max_fraction: 0.06, touched_handle: true, ..facts(0.0, 0.01) };
        assert_eq!(classify_open(&slipped), OpenOutcome::SlippedOff);
        assert_eq!(
            classify_open(&ArticulatedFacts { touched_front: true, ..facts(0.0, 0.0) }),
            OpenOutcome::TouchedNotOpened
        );
        assert_eq!(classify_open(&ArticulatedFacts { touched_other: true, ..facts(0.0, 0.0) }), OpenOutcome::WrongPart);
        assert_eq!(classify_open(&facts(0.0, 0.0)), OpenOutcome::NeverReached);
    }

    #[test]
    fn close_tree_order() {
        assert_eq!(classify_close(&facts(0.0, 0.3)), CloseOutcome::AlreadyClosed);
        assert_eq!(classify_close(&facts(0.6, 0.04)), CloseOutcome::Success);
        assert_eq!(classify_close(&facts(0.6, 0.3)), CloseOutcome::ClosedPartly);
        assert_eq!(classify_close(&facts(0.5, 0.7)), CloseOutcome::OpenedFurther);
        assert_eq!(
            classify_close(&ArticulatedFacts { touched_handle: true, ..facts(0.5, 0.5) }),
            CloseOutcome::TouchedNotClosed
        );
        assert_eq!(
            classify_close(&ArticulatedFacts { touched_other: true, ..facts(0.5, 0.5) }),
            CloseOutcome::WrongPart
        );
        assert_eq!(classify_close(&facts(0.5, 0.5)), CloseOutcome::NeverReached);
    }

    #[test]
    fn scenes_start_where_the_task_says() {
        for seed in 0..30 {
            let open = generate_articulated_scene(seed, &ArticulatedSceneConfig::new(ArticulatedTask::Open)).unwrap();
            assert_eq!(open.target().initial_fraction, 0.0);
            let close = generate_articulated_scene(seed, &ArticulatedSceneConfig::new(ArticulatedTask::Close)).unwrap();
            assert!(close.target().initial_fraction >= 0.35);
            let done = ArticulatedSceneConfig {
                already_done_probability: 1.0,
                ..ArticulatedSceneConfig::new(ArticulatedTask::Open)
            };
            assert!(
                generate_articulated_scene(seed, &done).unwrap().target().initial_fraction >= OPEN_SUCCESS_FRACTION
            );
        }
    }

    #[test]
    fn a_world_reports_the_start_opening() {
        for (seed, task) in [(1, ArticulatedTask::Close), (2, ArticulatedTask::Close), (3, ArticulatedTask::Open)] {
            let scene = generate_articulated_scene(seed, &ArticulatedSceneConfig::new(task)).unwrap();
            let world = SimWorld::new(&scene.world_spec(), crate::SimParams::default());
            let facts = articulated_facts(&world, &scene.target().name).unwrap();
            assert!(
                (facts.initial_fraction - scene.target().initial_fraction).abs() < 0.02,
                "seed {seed}: world says {} scene says {}",
                facts.initial_fraction,
                scene.target().initial_fraction
            );
            // Every other part starts closed and stays so while nothing touches it.
            for s in world.part_states().iter().filter(|s| s.name != scene.target().name) {
                assert!(s.fraction < 0.01, "{} at {}", s.name, s.fraction);
            }
        }
    }
}
