//! The learned CAP behind the skill runner's `ContactPolicy` contract, with a frame cache.

use std::collections::VecDeque;
use std::hash::{Hash, Hasher};
use std::sync::Arc;

use capstan_robots::CapAction;
use capstan_skills::{ContactPolicy, PolicyFrame, PolicyInput, SkillError};

use crate::model::{CapModel, pad_window};

/// Counts of the frame cache, since the last reset.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CacheStats {
    /// Window frames whose encoding was reused.
    pub hits: u64,
    /// Frames encoded.
    pub misses: u64,
}

/// Encodings of recent frames by content, so that a step encodes only its new frame (the
/// released controller re-encodes the whole window every step).
#[derive(Debug)]
struct FrameCache {
    entries: VecDeque<(u64, Arc<Vec<f32>>)>,
    capacity: usize,
    stats: CacheStats,
}

impl FrameCache {
    fn get(&self, key: u64) -> Option<Arc<Vec<f32>>> {
        self.entries.iter().find(|(k, _)| *k == key).map(|(_, v)| v.clone())
    }

    fn insert(&mut self, key: u64, value: Arc<Vec<f32>>) {
        if self.entries.len() == self.capacity {
            self.entries.pop_front();
        }
        self.entries.push_back((key, value));
    }
}

/// A frame's identity: its capture time and pixels.
fn frame_key(frame: &PolicyFrame) -> u64 {
    let mut h = std::collections::hash_map::DefaultHasher::new();
    frame.timestamp_s.to_bits().hash(&mut h);
    frame.rgb.width().hash(&mut h);
    frame.rgb.height().hash(&mut h);
    frame.rgb.as_slice().hash(&mut h);
    h.finish()
}

/// A learned contact-anchored policy: the shared model and this attempt's frame cache.
#[derive(Debug)]
pub struct CapPolicy {
    model: Arc<CapModel>,
    name: String,
    cache: FrameCache,
    use_cache: bool,
}

impl CapPolicy {
    /// A policy on a loaded model; `name` is for logs ("cap:pick.pt").
    pub fn new(model: Arc<CapModel>, name: impl Into<String>) -> Self {
        let capacity = model.config().head.window + 1;
        Self {
            model,
            name: name.into(),
            cache: FrameCache { entries: VecDeque::with_capacity(capacity), capacity, stats: CacheStats::default() },
            use_cache: true,
        }
    }

    /// Turns the frame cache off (each step re-encodes the window, as the released controller
    /// does); for benchmarks.
    pub fn without_cache(mut self) -> Self {
        self.use_cache = false;
        self
    }

    /// Cache counts since the last reset.
    pub fn cache_stats(&self) -> CacheStats {
        self.cache.stats
    }

    fn failure(&self, reason: impl std::fmt::Display) -> SkillError {
        SkillError::Policy { policy: self.name.clone(), reason: reason.to_string() }
    }
}

impl ContactPolicy for CapPolicy {
    fn name(&self) -> &str {
        &self.name
    }

    fn reset(&mut self) {
        self.cache.entries.clear();
        self.cache.stats = CacheStats::default();
    }

    fn act(&mut self, input: &PolicyInput<'_>) -> capstan_skills::Result<CapAction> {
        let window = pad_window(input.window(), self.model.config().head.window);
        let keys: Vec<u64> = window.iter().map(|f| frame_key(f)).collect();
        let mut obs: Vec<Option<Arc<Vec<f32>>>> =
            keys.iter().map(|k| if self.use_cache { self.cache.get(*k) } else { None }).collect();
        // Encode each distinct missing frame once, in one batch.
        let mut missing: Vec<usize> = Vec::new();
        for (i, o) in obs.iter().enumerate() {
            if o.is_none() && !missing.iter().any(|&j| keys[j] == keys[i]) {
                missing.push(i);
            }
        }
        let prepared = missing.iter().map(|&i| self.model.prepare(&window[i].rgb)).collect::<Result<Vec<_>, _>>();
        let prepared = prepared.map_err(|e| self.failure(e))?;
        let features = self.model.encode_prepared(&prepared.iter().collect::<Vec<_>>()).map_err(|e| self.failure(e))?;
        for (&i, feature) in missing.iter().zip(&features) {
            let adapted = Arc::new(self.model.head().adapt_feature(feature).map_err(|e| self.failure(e))?);
            if self.use_cache {
                self.cache.insert(keys[i], adapted.clone());
            }
            for (j, o) in obs.iter_mut().enumerate() {
                if keys[j] == keys[i] && o.is_none() {
                    *o = Some(adapted.clone());
                }
            }
        }
        self.cache.stats.misses += missing.len() as u64;
        self.cache.stats.hits += (window.len() - missing.len()) as u64;
        let obs: Vec<Vec<f32>> = obs.into_iter().map(|o| o.map(|v| v.as_ref().clone()).unwrap_or_default()).collect();
        let anchors: Vec<[f32; 3]> =
            window.iter().map(|f| [f.anchor_cap.x as f32, f.anchor_cap.y as f32, f.anchor_cap.z as f32]).collect();
        let out = self.model.head().step(&obs, &anchors).map_err(|e| self.failure(e))?;
        let mut action = [0f64; 7];
        action.iter_mut().zip(&out.action).for_each(|(a, v)| *a = f64::from(*v));
        Ok(CapAction(action))
    }
}
