//! Which Pick scenes an evaluation or a demonstration run keeps, by the families and textures of
//! their objects: how a policy is trained without some objects and evaluated on them.
//!
//! The filter never changes a scene. It keeps or skips whole episode indices, so that episode `i`
//! of a base seed is the same scene with or without it, and a kept episode's seed is still
//! `episode_seed(base, i)`.

use capstan_sim::objects::{OBJECT_PATTERN_KINDS, ObjectFamily};
use capstan_sim::render::Pattern;
use capstan_sim::{PickScene, PickSceneConfig, generate_pick_scene};
use serde_json::{Value, json};

use crate::{HarnessError, Result};

/// Most episode indices scanned per episode wanted before a filter is declared too narrow.
const MAX_SCANNED_PER_EPISODE: usize = 200;

/// A filter on Pick scenes by their objects' families and textures (empty: every scene).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ObjectFilter {
    /// Keep only scenes whose target is of one of these families (empty: any family).
    pub target_families: Vec<ObjectFamily>,
    /// Keep only scenes whose target has one of these textures (empty: any texture).
    pub target_textures: Vec<&'static str>,
    /// Skip scenes in which any object, target or distractor, is of one of these families.
    pub without_families: Vec<ObjectFamily>,
    /// Skip scenes in which any object has one of these textures.
    pub without_textures: Vec<&'static str>,
}

/// Families by name ("mug", "cylinder" or its noun "can", ...), with a clear error for an unknown one.
pub fn parse_families(names: &[String]) -> Result<Vec<ObjectFamily>> {
    names
        .iter()
        .map(|n| {
            ObjectFamily::from_name(n).filter(|f| *f != ObjectFamily::Bag).ok_or_else(|| {
                let known: Vec<&str> = ObjectFamily::ALL.iter().map(|f| f.name()).collect();
                HarnessError::InvalidConfig(format!("no object family {n:?}; the families are {}", known.join(", ")))
            })
        })
        .collect()
}

/// Object textures by name, with a clear error for an unknown one.
pub fn parse_textures(names: &[String]) -> Result<Vec<&'static str>> {
    names
        .iter()
        .map(|n| {
            let n = n.trim().to_ascii_lowercase();
            OBJECT_PATTERN_KINDS.iter().copied().find(|t| *t == n).ok_or_else(|| {
                HarnessError::InvalidConfig(format!(
                    "no object texture {n:?}; the textures are {}",
                    OBJECT_PATTERN_KINDS.join(", ")
                ))
            })
        })
        .collect()
}

fn names(families: &[ObjectFamily]) -> Vec<&'static str> {
    families.iter().map(|f| f.name()).collect()
}

impl ObjectFilter {
    /// Whether it keeps every scene.
    pub fn is_empty(&self) -> bool {
        self.target_families.is_empty()
            && self.target_textures.is_empty()
            && self.without_families.is_empty()
            && self.without_textures.is_empty()
    }

    /// Refuses a filter that can keep nothing: a target family or texture that is also left out.
    pub fn validate(&self) -> Result<()> {
        if !self.target_families.is_empty() && self.target_families.iter().all(|f| self.without_families.contains(f)) {
            return Err(HarnessError::InvalidConfig("every target family is also left out of the scenes".into()));
        }
        if !self.target_textures.is_empty() && self.target_textures.iter().all(|t| self.without_textures.contains(t)) {
            return Err(HarnessError::InvalidConfig("every target texture is also left out of the scenes".into()));
        }
        Ok(())
    }

    /// Whether `scene` passes.
    pub fn keeps(&self, scene: &PickScene) -> bool {
        let target = &scene.target().model;
        let texture = |m: &capstan_sim::objects::ObjectModel| Pattern::kind(&m.material.pattern);
        (self.target_families.is_empty() || self.target_families.contains(&target.family))
            && (self.target_textures.is_empty() || self.target_textures.contains(&texture(target)))
            && scene.objects.iter().all(|o| {
                !self.without_families.contains(&o.model.family) && !self.without_textures.contains(&texture(&o.model))
            })
    }

    /// The first `wanted` episode indices whose scenes pass, `seed_of(i)` giving episode `i`'s
    /// seed; an error if too few pass within a scan of 200 indices per episode wanted.
    pub fn select(
        &self,
        wanted: usize,
        scene_config: &PickSceneConfig,
        seed_of: impl Fn(usize) -> u64,
    ) -> Result<Selection> {
        if self.is_empty() {
            return Ok(Selection { indices: (0..wanted).collect(), scanned: wanted });
        }
        self.validate()?;
        let limit = wanted.saturating_mul(MAX_SCANNED_PER_EPISODE);
        let mut indices = Vec::with_capacity(wanted);
        let mut scanned = 0;
        while indices.len() < wanted && scanned < limit {
            let scene = generate_pick_scene(seed_of(scanned), scene_config)?;
            if self.keeps(&scene) {
                indices.push(scanned);
            }
            scanned += 1;
        }
        if indices.len() < wanted {
            return Err(HarnessError::InvalidConfig(format!(
                "only {} of the first {scanned} scenes pass the object filter ({}); {wanted} were asked for",
                indices.len(),
                self.describe_text()
            )));
        }
        Ok(Selection { indices, scanned })
    }

    /// The filter as JSON, for summaries, datasets and the checkpoints made from them.
    pub fn describe(&self) -> Value {
        json!({
            "description": self.describe_text(),
            "target_families": names(&self.target_families),
            "target_textures": self.target_textures,
            "without_families": names(&self.without_families),
            "without_textures": self.without_textures,
        })
    }

    /// The filter in words ("target mug; without checker").
    pub fn describe_text(&self) -> String {
        let mut parts = Vec::new();
        let targets: Vec<&str> = names(&self.target_families).into_iter().chain(self.target_textures.clone()).collect();
        if !targets.is_empty() {
            parts.push(format!("target {}", targets.join(" or ")));
        }
        let without: Vec<&str> =
            names(&self.without_families).into_iter().chain(self.without_textures.clone()).collect();
        if !without.is_empty() {
            parts.push(format!("without {}", without.join(", ")));
        }
        if parts.is_empty() { "every scene".into() } else { parts.join("; ") }
    }
}

/// The episode indices a filter kept, and how many it looked at.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Selection {
    /// Kept episode indices, ascending.
    pub indices: Vec<usize>,
    /// Indices scanned (0 to `scanned - 1`).
    pub scanned: usize,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::episode_seed;

    fn mugs_without_checker() -> ObjectFilter {
        ObjectFilter {
            target_families: vec![ObjectFamily::Mug],
            without_textures: vec!["checker"],
            ..ObjectFilter::default()
        }
    }

    #[test]
    fn a_selection_keeps_exactly_the_scenes_that_pass_and_no_others() {
        let config = PickSceneConfig::default();
        let filter = mugs_without_checker();
        let sel = filter.select(20, &config, |i| episode_seed(1000, i)).unwrap();
        assert_eq!(sel.indices.len(), 20);
        for i in 0..sel.scanned {
            let scene = generate_pick_scene(episode_seed(1000, i), &config).unwrap();
            let kept = sel.indices.contains(&i);
            assert_eq!(kept, filter.keeps(&scene), "index {i}");
            if kept {
                assert_eq!(scene.target().model.family, ObjectFamily::Mug);
                assert!(scene.objects.iter().all(|o| o.model.material.pattern.kind() != "checker"));
            }
        }
        // Mugs are one family in eight: the scan had to pass over others.
        assert!(sel.scanned > 40, "scanned {}", sel.scanned);
    }

    #[test]
    fn an_empty_filter_keeps_the_first_indices() {
        let sel = ObjectFilter::default().select(5, &PickSceneConfig::default(), |i| i as u64).unwrap();
        assert_eq!(sel, Selection { indices: vec![0, 1, 2, 3, 4], scanned: 5 });
    }

    #[test]
    fn names_parse_and_unknown_ones_are_refused_with_the_list() {
        let f = parse_families(&["Mug".into(), "can".into(), "irregular".into()]).unwrap();
        assert_eq!(f, vec![ObjectFamily::Mug, ObjectFamily::Cylinder, ObjectFamily::Irregular]);
        let e = parse_families(&["teapot".into()]).unwrap_err().to_string();
        assert!(e.contains("teapot") && e.contains("bottle"), "{e}");
        assert_eq!(parse_textures(&["CHECKER".into()]).unwrap(), vec!["checker"]);
        assert!(parse_textures(&["wood".into()]).unwrap_err().to_string().contains("stripes"));
    }

    #[test]
    fn a_filter_that_keeps_nothing_is_refused() {
        let f = ObjectFilter {
            target_families: vec![ObjectFamily::Mug],
            without_families: vec![ObjectFamily::Mug],
            ..ObjectFilter::default()
        };
        assert!(f.select(1, &PickSceneConfig::default(), |i| i as u64).is_err());
        assert_eq!(mugs_without_checker().describe_text(), "target mug; without checker");
    }
}
