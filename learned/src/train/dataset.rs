//! The labelled dataset of `capstan label` / `capstan demos`, read for training: per
//! demonstration its kept frames (RGB, the anchor in CAP's frame) and the action from each
//! frame to the next kept one, as CAP's 7 values.

use std::path::{Path, PathBuf};

use capstan_robots::CapAction;
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use serde::Deserialize;
use serde_json::Value;

use crate::{LearnedError, Result};

/// One kept frame.
#[derive(Debug, Clone)]
pub struct Frame {
    /// 8-bit RGB, row-major.
    pub rgb: Vec<u8>,
    /// Image width, px.
    pub width: usize,
    /// Image height, px.
    pub height: usize,
    /// The contact anchor in CAP's frame, m.
    pub anchor_cap: [f32; 3],
    /// The action to the next kept frame (the last frame has none).
    pub action: Option<[f32; 7]>,
}

/// One labelled demonstration.
#[derive(Debug, Clone)]
pub struct Demo {
    /// Its name in the dataset (`rec-00012`, `rec-00012-mirrored`).
    pub name: String,
    /// The demonstration it was made from: a mirrored copy shares its original's, so that the
    /// two land on the same side of the validation split.
    pub source: String,
    /// Whether it is a mirrored copy.
    pub mirrored: bool,
    /// Frames, in time order.
    pub frames: Vec<Frame>,
}

/// A dataset's demonstrations of one task and what its `dataset.json` says.
#[derive(Debug, Clone)]
pub struct Dataset {
    /// The folder.
    pub dir: PathBuf,
    /// The task (`pick`, `open`, `close`).
    pub task: String,
    /// Demonstrations, in the dataset's order.
    pub demos: Vec<Demo>,
    /// `dataset.json` (its sources, seeds and totals), or null.
    pub info: Value,
}

#[derive(Debug, Deserialize)]
struct EpisodeLine {
    name: String,
    task: String,
    #[serde(default)]
    mirrored: bool,
}

#[derive(Debug, Deserialize)]
struct PoseJson {
    rotation_xyzw: [f64; 4],
    translation_m: [f64; 3],
}

#[derive(Debug, Deserialize)]
struct ActionJson {
    camera_from_next_camera: PoseJson,
    gripper: f64,
}

#[derive(Debug, Deserialize)]
struct FrameLine {
    rgb: String,
    anchor_cap_m: [f64; 3],
    action: Option<ActionJson>,
}

fn bad(path: &Path, reason: impl std::fmt::Display) -> LearnedError {
    LearnedError::Input(format!("dataset {}: {reason}", path.display()))
}

/// CAP's action for a labelled camera motion and gripper aperture.
fn cap_action(a: &ActionJson) -> [f32; 7] {
    let [x, y, z, w] = a.camera_from_next_camera.rotation_xyzw;
    let [tx, ty, tz] = a.camera_from_next_camera.translation_m;
    let pose = Isometry3::from_parts(
        Translation3::new(tx, ty, tz),
        UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)),
    );
    let action = CapAction::from_camera_delta(&pose, a.gripper);
    action.0.map(|v| v as f32)
}

fn read_png(path: &Path) -> Result<(Vec<u8>, usize, usize)> {
    let img = crate::read_rgb_png(path)?;
    Ok((img.as_slice().to_vec(), img.width() as usize, img.height() as usize))
}

impl Dataset {
    /// Reads the demonstrations of `task` from a dataset folder, at most `limit` of them (in the
    /// dataset's order; a mirrored copy counts with its original); `progress` is told of each.
    pub fn load(dir: &Path, task: &str, limit: Option<usize>, progress: &mut dyn FnMut(usize, usize)) -> Result<Self> {
        let episodes_path = dir.join("episodes.jsonl");
        let text = std::fs::read_to_string(&episodes_path).map_err(|e| {
            bad(dir, format!("cannot read episodes.jsonl ({e}); is this a `capstan demos` or `capstan label` folder?"))
        })?;
        let info = std::fs::read_to_string(dir.join("dataset.json"))
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok())
            .unwrap_or(Value::Null);
        let mut lines = Vec::new();
        for (i, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
            let e: EpisodeLine =
                serde_json::from_str(line).map_err(|e| bad(&episodes_path, format!("line {}: {e}", i + 1)))?;
            if e.task == task {
                lines.push(e);
            }
        }
        let source_of = |name: &str| name.strip_suffix("-mirrored").unwrap_or(name).to_owned();
        if let Some(limit) = limit {
            let mut sources: Vec<String> = Vec::new();
            lines.retain(|e| {
                let s = source_of(&e.name);
                if sources.contains(&s) {
                    return true;
                }
                if sources.len() < limit {
                    sources.push(s);
                    true
                } else {
                    false
                }
            });
        }
        if lines.is_empty() {
            return Err(bad(dir, format!("no {task} demonstrations")));
        }
        let mut demos = Vec::with_capacity(lines.len());
        for (i, e) in lines.iter().enumerate() {
            demos.push(Self::read_demo(&dir.join(&e.name), e, source_of(&e.name))?);
            progress(i + 1, lines.len());
        }
        Ok(Self { dir: dir.to_path_buf(), task: task.to_owned(), demos, info })
    }

    fn read_demo(dir: &Path, e: &EpisodeLine, source: String) -> Result<Demo> {
        let path = dir.join("frames.jsonl");
        let text = std::fs::read_to_string(&path).map_err(|err| bad(&path, err))?;
        let mut frames = Vec::new();
        for (i, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
            let f: FrameLine =
                serde_json::from_str(line).map_err(|err| bad(&path, format!("line {}: {err}", i + 1)))?;
            let (rgb, width, height) = read_png(&dir.join(&f.rgb))?;
            let anchor_cap = f.anchor_cap_m.map(|v| v as f32);
            let action = f.action.as_ref().map(cap_action);
            if anchor_cap.iter().chain(action.iter().flatten()).any(|v| !v.is_finite()) {
                return Err(bad(&path, format!("line {}: a non-finite anchor or action", i + 1)));
            }
            frames.push(Frame { rgb, width, height, anchor_cap, action });
        }
        if frames.iter().all(|f| f.action.is_none()) {
            return Err(bad(&path, "no frame has an action (a demonstration needs at least two kept frames)"));
        }
        Ok(Demo { name: e.name.clone(), source, mirrored: e.mirrored, frames })
    }

    /// Number of distinct demonstrations (a mirrored copy counts with its original).
    pub fn sources(&self) -> usize {
        distinct_sources(&self.demos).len()
    }
}

/// The demonstrations' sources, sorted, each once (a mirrored copy shares its original's).
pub fn distinct_sources<'a>(demos: impl IntoIterator<Item = &'a Demo>) -> Vec<&'a str> {
    let mut s: Vec<&str> = demos.into_iter().map(|d| d.source.as_str()).collect();
    s.sort_unstable();
    s.dedup();
    s
}

/// One training sample: a window ending at `frame` of demonstration `demo`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WindowRef {
    /// Index into the dataset's demonstrations.
    pub demo: usize,
    /// The newest frame of the window (one that has an action).
    pub frame: usize,
}

/// The frame indices of the window ending at `frame`, oldest first, a short history padded by
/// repeating its first frame (the authors' rule, as at inference).
pub fn window_frames(frame: usize, window: usize) -> Vec<usize> {
    (0..window).map(|i| (frame + i + 1).saturating_sub(window)).collect()
}

/// Every window whose newest frame has an action, for the given demonstrations.
pub fn windows_of(dataset: &Dataset, demos: &[usize]) -> Vec<WindowRef> {
    demos
        .iter()
        .flat_map(|&d| {
            dataset.demos[d]
                .frames
                .iter()
                .enumerate()
                .filter(|(_, f)| f.action.is_some())
                .map(move |(frame, _)| WindowRef { demo: d, frame })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_pad_the_start_by_repeating_the_first_frame() {
        assert_eq!(window_frames(0, 3), vec![0, 0, 0]);
        assert_eq!(window_frames(1, 3), vec![0, 0, 1]);
        assert_eq!(window_frames(5, 3), vec![3, 4, 5]);
    }

    #[test]
    fn a_pure_forward_motion_is_caps_y_and_the_gripper_passes_through() {
        let a = ActionJson {
            camera_from_next_camera: PoseJson { rotation_xyzw: [0.0, 0.0, 0.0, 1.0], translation_m: [0.0, 0.0, 0.05] },
            gripper: 0.4,
        };
        let v = cap_action(&a);
        assert!((v[1] - 0.05).abs() < 1e-7 && v[0].abs() < 1e-7 && v[2].abs() < 1e-7, "{v:?}");
        assert!((v[6] - 0.4).abs() < 1e-7);
    }
}
