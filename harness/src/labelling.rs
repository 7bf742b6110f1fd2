//! Hindsight contact labelling, the paper's data pipeline: recorded demonstrations in, a
//! labelled dataset out.
//!
//! For each demonstration:
//! - the contact frame `c`: for Pick and Open, the frame at which the gripper aperture stops
//!   decreasing; for Close, whose gripper need not close, the recording's contact marker (a
//!   `/stage` message with `"event": "contact"`);
//! - `p_c`, the point between the fingers at `c` in the camera frame (a fixed point of the
//!   gripper: where the skill runner freezes its anchor);
//! - for `t < c`, `p_t = A_t⁻¹ A_c p_c` with `A_t` the recorded camera pose in the world; for
//!   `t > c`, `p_c` repeated (what was touched moves with the gripper);
//! - the static-frame filter (a frame is kept once the motion since the last kept one passes
//!   0.3 cm, 0.1 rad or 0.05 aperture), and optionally a horizontally mirrored copy (Open, Close).
//!
//! Where the recording holds the simulator's finger contacts (demonstrations by the privileged
//! experts), every label is compared with the true contact: the mean of the points where the
//! fingers touch the target.
//!
//! The dataset is a folder: `episodes.jsonl` (one line per demonstration, appended as each is
//! written), one folder per demonstration with `frames.jsonl` and its PNG images, and
//! `dataset.json` with the totals, written last.

use std::collections::BTreeMap;
use std::fs::{self, File};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use base64::Engine;
use capstan_robots::policy_frame::point_camera_to_cap;
use capstan_robots::{CameraIntrinsics, Pixel};
use capstan_skills::{CapSkillConfig, CapTask};
use nalgebra::{Isometry3, Matrix3, Point3, Quaternion, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::Serialize;
use serde_json::{Value, json};

use crate::{HarnessError, Result};
use capstan_agent::percentile;
use capstan_agent::recording::{Topic, png_bytes, visit_recording};

/// The paper's static-frame filter: a frame is kept once the motion accumulated since the last
/// kept frame passes any of these.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StaticFilter {
    /// Camera translation, m (paper: 0.3 cm).
    pub translation_m: f64,
    /// Camera rotation, rad (paper: 0.1).
    pub rotation_rad: f64,
    /// Gripper aperture, 0..1 (paper: 0.05).
    pub aperture: f64,
}

impl Default for StaticFilter {
    fn default() -> Self {
        Self { translation_m: 0.003, rotation_rad: 0.1, aperture: 0.05 }
    }
}

/// How demonstrations are labelled.
#[derive(Debug, Clone, PartialEq)]
pub struct LabelConfig {
    /// The point between the fingers in the camera frame, m (default: where the skill runner
    /// freezes the anchor, so that labels and inference agree).
    pub fingertips_camera_m: Point3<f64>,
    /// The static-frame filter; `None` keeps every frame.
    pub static_filter: Option<StaticFilter>,
    /// Also write a horizontally mirrored copy of every Open and Close demonstration.
    pub mirror: bool,
    /// Label only the demonstrations that succeeded.
    pub successful_only: bool,
    /// An aperture drop between frames larger than this counts as closing.
    pub closing_per_frame: f64,
}

impl Default for LabelConfig {
    fn default() -> Self {
        Self {
            fingertips_camera_m: Point3::from(CapSkillConfig::pick().frozen_anchor_camera),
            static_filter: Some(StaticFilter::default()),
            mirror: false,
            successful_only: true,
            closing_per_frame: 0.02,
        }
    }
}

/// The contact frame of a Pick or Open demonstration: the last frame of the first run of
/// closing (the aperture falls by more than `closing_per_frame` into it, and not out of it).
pub fn contact_frame_from_aperture(apertures: &[f64], closing_per_frame: f64) -> Option<usize> {
    let mut closing = false;
    for t in 1..apertures.len() {
        if apertures[t] - apertures[t - 1] < -closing_per_frame {
            closing = true;
        } else if closing {
            return Some(t - 1);
        }
    }
    closing.then(|| apertures.len() - 1)
}

/// The anchor of every frame: `p_t = A_t⁻¹ A_c p_c` before the contact frame `c`, `p_c` from it on.
pub fn propagate_anchor(world_from_camera: &[Isometry3<f64>], contact: usize, p_c: &Point3<f64>) -> Vec<Point3<f64>> {
    let world_point = world_from_camera[contact] * p_c;
    world_from_camera
        .iter()
        .enumerate()
        .map(|(t, a_t)| if t < contact { a_t.inverse_transform_point(&world_point) } else { *p_c })
        .collect()
}

/// The frames the static-frame filter keeps (the first always).
pub fn static_frames(world_from_camera: &[Isometry3<f64>], apertures: &[f64], filter: &StaticFilter) -> Vec<usize> {
    let mut kept = Vec::new();
    let (mut moved_m, mut turned_rad, mut gripper) = (0.0, 0.0, 0.0);
    for t in 0..world_from_camera.len() {
        if t > 0 {
            let step = world_from_camera[t - 1].inverse() * world_from_camera[t];
            moved_m += step.translation.vector.norm();
            turned_rad += step.rotation.angle();
            gripper += (apertures[t] - apertures[t - 1]).abs();
        }
        if t == 0 || moved_m > filter.translation_m || turned_rad > filter.rotation_rad || gripper > filter.aperture {
            kept.push(t);
            (moved_m, turned_rad, gripper) = (0.0, 0.0, 0.0);
        }
    }
    kept
}

/// Reflection of the optical camera frame (and of the world) in its y-z plane: what a
/// horizontally flipped image sees.
fn reflection() -> Matrix3<f64> {
    Matrix3::from_diagonal(&Vector3::new(-1.0, 1.0, 1.0))
}

/// A point seen in the mirrored image.
pub fn mirror_point(p: &Point3<f64>) -> Point3<f64> {
    Point3::new(-p.x, p.y, p.z)
}

/// A pose (camera in the world, or a camera-frame motion) in the mirrored world: `S A S`.
pub fn mirror_pose(pose: &Isometry3<f64>) -> Isometry3<f64> {
    let s = reflection();
    let rotation = Rotation3::from_matrix_unchecked(s * pose.rotation.to_rotation_matrix().into_inner() * s);
    Isometry3::from_parts(
        Translation3::from(s * pose.translation.vector),
        UnitQuaternion::from_rotation_matrix(&rotation),
    )
}

/// The intrinsics of the mirrored image (pixel `u` becomes `width - u`).
pub fn mirror_intrinsics(k: &CameraIntrinsics) -> CameraIntrinsics {
    CameraIntrinsics { cx: f64::from(k.width) - k.cx, ..*k }
}

/// Flips rows of `channels` samples of `bytes_per_sample` bytes left to right, in place.
fn flip_rows(data: &mut [u8], width: usize, bytes_per_pixel: usize) {
    for row in data.chunks_exact_mut(width * bytes_per_pixel) {
        for i in 0..width / 2 {
            let j = width - 1 - i;
            for b in 0..bytes_per_pixel {
                row.swap(i * bytes_per_pixel + b, j * bytes_per_pixel + b);
            }
        }
    }
}

/// A PNG flipped left to right (any colour type and bit depth the recorder writes).
fn mirror_png(png_data: &[u8]) -> Result<Vec<u8>> {
    let bad = |e: png::DecodingError| HarnessError::Recording(format!("a recorded image is not a valid PNG: {e}"));
    let mut reader = png::Decoder::new(std::io::Cursor::new(png_data)).read_info().map_err(bad)?;
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).map_err(bad)?;
    buf.truncate(info.buffer_size());
    let bytes_per_pixel = info.line_size / info.width as usize;
    flip_rows(&mut buf, info.width as usize, bytes_per_pixel);
    Ok(png_bytes(info.width, info.height, info.color_type, info.bit_depth, &buf))
}

/// One recorded frame of a demonstration.
#[derive(Debug, Clone, Default)]
struct RecordedFrame {
    step: usize,
    time_s: f64,
    rgb_png: Vec<u8>,
    depth_png: Vec<u8>,
    intrinsics: Option<CameraIntrinsics>,
    world_from_camera: Option<Isometry3<f64>>,
    aperture: Option<f64>,
    /// Where each finger touches the target, world (simulator ground truth, if recorded).
    target_contacts_world: Option<Vec<(u64, Point3<f64>)>>,
}

/// One recorded demonstration (an evaluation episode), as read.
#[derive(Debug, Default)]
struct RecordedDemo {
    frames: Vec<RecordedFrame>,
    /// The frame at which the recording marks contact.
    marker_frame: Option<usize>,
    /// The episode's seed, from its end message (eval and demos recordings have it).
    seed: Option<u64>,
}

/// What happened to the demonstrations of one task.
#[derive(Debug, Clone, Default, Serialize)]
pub struct TaskLabels {
    /// Demonstrations read.
    pub demos: usize,
    /// Demonstrations labelled (mirrored copies not counted).
    pub labelled: usize,
    /// Mirrored copies written.
    pub mirrored: usize,
    /// Demonstrations left out, by reason.
    pub skipped: BTreeMap<String, usize>,
    /// Frames of the labelled demonstrations.
    pub frames: usize,
    /// Frames the static-frame filter kept.
    pub frames_kept: usize,
    /// Label error at the contact frame, one per demonstration with a true contact, m.
    pub contact_error_m: Vec<f64>,
    /// Label error of the kept frames before contact, m.
    pub before_error_m: Vec<f64>,
    /// Label error of the kept frames after contact (while the fingers touch the target), m.
    pub after_error_m: Vec<f64>,
}

/// The result of labelling a set of recordings.
#[derive(Debug, Clone, Default, Serialize)]
pub struct LabelReport {
    /// By task name.
    pub tasks: BTreeMap<String, TaskLabels>,
    /// Recordings that end early, and why (what they held up to there was used).
    pub truncated: Vec<(PathBuf, String)>,
    /// Episodes that were not skill demonstrations (mission trials).
    pub not_demonstrations: usize,
}

/// Median and 95th percentile, mm.
fn summary_mm(errors_m: &[f64]) -> Value {
    match (percentile(errors_m, 0.5), percentile(errors_m, 0.95)) {
        (Some(m), Some(p95)) => json!({"n": errors_m.len(), "median_mm": m * 1e3, "p95_mm": p95 * 1e3}),
        _ => json!({"n": 0}),
    }
}

impl TaskLabels {
    /// Totals and label-error summaries (median and 95th percentile, mm), without the per-frame errors.
    pub fn summary(&self) -> Value {
        let all: Vec<f64> =
            self.before_error_m.iter().chain(&self.contact_error_m).chain(&self.after_error_m).copied().collect();
        json!({"demos": self.demos, "labelled": self.labelled, "mirrored": self.mirrored, "skipped": self.skipped,
               "frames": self.frames, "frames_kept": self.frames_kept,
               "label_error": {"contact": summary_mm(&self.contact_error_m), "before_contact": summary_mm(&self.before_error_m),
                               "after_contact": summary_mm(&self.after_error_m), "all_frames": summary_mm(&all)}})
    }
}

impl LabelReport {
    /// The report as JSON (what `dataset.json` holds besides the configuration).
    pub fn summary(&self) -> Value {
        let tasks: serde_json::Map<String, Value> = self.tasks.iter().map(|(k, v)| (k.clone(), v.summary())).collect();
        let truncated: Vec<Value> =
            self.truncated.iter().map(|(p, why)| json!({"file": p.display().to_string(), "why": why})).collect();
        json!({"tasks": tasks, "truncated": truncated, "not_demonstrations": self.not_demonstrations})
    }
}

/// Fills in what a message on `topic` says about the frame it follows (its depth, calibration,
/// camera pose, aperture, step, and where the fingers touch the target).
fn fill_frame(f: &mut RecordedFrame, topic: Topic, m: &Value) -> Result<()> {
    match topic {
        Topic::Depth => f.depth_png = png_of(m)?,
        Topic::Calibration => f.intrinsics = intrinsics_of(m),
        Topic::Transform if m["child_frame_id"] == "camera" => f.world_from_camera = pose_of(m),
        Topic::Gripper => f.aperture = num(&m["aperture"]),
        Topic::Anchor => f.step = m["step"].as_u64().and_then(|s| usize::try_from(s).ok()).unwrap_or(0),
        Topic::GroundTruth if m["kind"] == "finger_contacts" => {
            let on_target = m["contacts"].as_array().into_iter().flatten().filter(|c| c["on_target"] == true);
            f.target_contacts_world = Some(
                on_target.filter_map(|c| Some((c["finger"].as_u64()?, Point3::from(vec3(&c["point_m"])?)))).collect(),
            );
        }
        _ => {}
    }
    Ok(())
}

fn num(v: &Value) -> Option<f64> {
    v.as_f64()
}

fn vec3(v: &Value) -> Option<Vector3<f64>> {
    Some(Vector3::new(num(&v["x"])?, num(&v["y"])?, num(&v["z"])?))
}

fn pose_of(m: &Value) -> Option<Isometry3<f64>> {
    let t = vec3(&m["translation"])?;
    let r = &m["rotation"];
    let q = Quaternion::new(num(&r["w"])?, num(&r["x"])?, num(&r["y"])?, num(&r["z"])?);
    Some(Isometry3::from_parts(Translation3::from(t), UnitQuaternion::from_quaternion(q)))
}

fn intrinsics_of(m: &Value) -> Option<CameraIntrinsics> {
    let k = m["K"].as_array()?;
    let width = u32::try_from(m["width"].as_u64()?).ok()?;
    let height = u32::try_from(m["height"].as_u64()?).ok()?;
    Some(CameraIntrinsics {
        width,
        height,
        fx: num(k.first()?)?,
        fy: num(k.get(4)?)?,
        cx: num(k.get(2)?)?,
        cy: num(k.get(5)?)?,
    })
}

fn png_of(m: &Value) -> Result<Vec<u8>> {
    let data = m["data"].as_str().unwrap_or_default();
    base64::engine::general_purpose::STANDARD
        .decode(data)
        .map_err(|e| HarnessError::Recording(format!("a recorded image is not base64: {e}")))
}

fn json_pose(p: &Isometry3<f64>) -> Value {
    let (t, q) = (p.translation.vector, p.rotation);
    json!({"translation_m": [t.x, t.y, t.z], "rotation_xyzw": [q.i, q.j, q.k, q.w]})
}

fn json_point(p: &Point3<f64>) -> Value {
    json!([p.x, p.y, p.z])
}

/// The mean of some points.
fn mean(points: impl Iterator<Item = Point3<f64>>) -> Option<Point3<f64>> {
    let (sum, n) = points.fold((Vector3::zeros(), 0u32), |(s, n), p| (s + p.coords, n + 1));
    (n > 0).then(|| Point3::from(sum / f64::from(n)))
}

/// The true contact at a frame: midway between where each finger touches the target (where
/// only one finger touches, that finger's contact).
fn true_contact_world(frame: &RecordedFrame) -> Option<Point3<f64>> {
    let contacts = frame.target_contacts_world.as_ref()?;
    let per_finger = [0, 1].map(|k| mean(contacts.iter().filter(|(f, _)| *f == k).map(|(_, p)| *p)));
    mean(per_finger.into_iter().flatten())
}

/// A demonstration's frames with everything labelling needs, or why it cannot be labelled.
struct Complete<'a> {
    frames: &'a [RecordedFrame],
    poses: Vec<Isometry3<f64>>,
    apertures: Vec<f64>,
    intrinsics: Vec<CameraIntrinsics>,
    marker: Option<usize>,
}

fn complete(demo: &RecordedDemo) -> std::result::Result<Complete<'_>, &'static str> {
    // A retried episode holds several attempts (each from step 0): the last one is the demonstration.
    let start = demo.frames.iter().rposition(|f| f.step == 0).unwrap_or(0);
    let frames = &demo.frames[start..];
    if frames.len() < 2 {
        return Err("fewer than two frames");
    }
    let mut out = Complete {
        frames,
        poses: Vec::with_capacity(frames.len()),
        apertures: Vec::with_capacity(frames.len()),
        intrinsics: Vec::with_capacity(frames.len()),
        marker: demo.marker_frame.filter(|&m| m >= start).map(|m| m - start),
    };
    for f in frames {
        match (f.world_from_camera, f.aperture, f.intrinsics, f.rgb_png.is_empty() || f.depth_png.is_empty()) {
            (Some(pose), Some(aperture), Some(k), false) => {
                out.poses.push(pose);
                out.apertures.push(aperture);
                out.intrinsics.push(k);
            }
            _ => return Err("a frame lacks its image, depth, calibration, camera pose or gripper"),
        }
    }
    Ok(out)
}

/// Writes labelled demonstrations into a dataset folder as they are read.
#[derive(Debug)]
pub struct DatasetWriter {
    out: PathBuf,
    config: LabelConfig,
    episodes: BufWriter<File>,
    report: LabelReport,
    sources: Vec<String>,
    /// Fields the caller adds to `dataset.json`, over the writer's own.
    described: BTreeMap<String, Value>,
    /// The name stems given to recordings so far: two recordings with the same file name (every
    /// `capstan demos` keeps `recording.mcap`) must not write their demonstrations over each other.
    stems: std::collections::BTreeSet<String>,
    /// The episode seeds of the labelled demonstrations, for `dataset.json` when the caller does
    /// not describe the seeds itself (`capstan label` over recordings of any origin).
    episode_seeds: std::collections::BTreeSet<u64>,
}

impl DatasetWriter {
    /// Creates the dataset folder. One that already holds a dataset is refused unless
    /// `overwrite`; anything else in it is left alone.
    pub fn create(out: &Path, config: LabelConfig, overwrite: bool) -> Result<Self> {
        let io = |e: std::io::Error| HarnessError::Recording(format!("{}: {e}", out.display()));
        if out.join("episodes.jsonl").exists() && !overwrite {
            return Err(HarnessError::Recording(format!(
                "{} already holds a dataset (pass --overwrite to replace it)",
                out.display()
            )));
        }
        fs::create_dir_all(out).map_err(io)?;
        let episodes = BufWriter::new(File::create(out.join("episodes.jsonl")).map_err(io)?);
        Ok(Self {
            out: out.to_path_buf(),
            config,
            episodes,
            report: LabelReport::default(),
            sources: Vec::new(),
            described: BTreeMap::new(),
            stems: std::collections::BTreeSet::new(),
            episode_seeds: std::collections::BTreeSet::new(),
        })
    }

    /// Reads one recording and labels every demonstration in it; `on_demo` is told of each
    /// (task, whether it was labelled).
    pub fn add_recording(&mut self, path: &Path, on_demo: &mut dyn FnMut(&str, bool)) -> Result<()> {
        self.sources.push(path.display().to_string());
        let file_stem = path.file_stem().map_or_else(|| "recording".into(), |s| s.to_string_lossy().into_owned());
        let stem = (1..)
            .map(|k| if k == 1 { file_stem.clone() } else { format!("{file_stem}-{k}") })
            .find(|s| !self.stems.contains(s))
            .expect("an unused stem exists");
        self.stems.insert(stem.clone());
        let wanted = |t: Topic| {
            matches!(
                t,
                Topic::Episode
                    | Topic::Image
                    | Topic::Depth
                    | Topic::Calibration
                    | Topic::Transform
                    | Topic::Gripper
                    | Topic::Anchor
                    | Topic::GroundTruth
                    | Topic::Stage
            )
        };
        let mut demo: Option<RecordedDemo> = None;
        // The reader's callback speaks the agent's errors.
        let to_agent = |e: HarnessError| capstan_agent::AgentError::Recording(e.to_string());
        let (_, truncated) = visit_recording(path, &wanted, &mut |topic, time_ns, m| {
            #[allow(clippy::cast_precision_loss)]
            let time_s = time_ns as f64 * 1e-9;
            let frame = demo.as_mut().and_then(|d| d.frames.last_mut());
            match topic {
                Topic::Episode if m["event"] == "start" => demo = Some(RecordedDemo::default()),
                Topic::Episode if m["event"] == "end" => {
                    let Some(mut d) = demo.take() else { return Ok(()) };
                    d.seed = m["seed"].as_u64();
                    match m["eval_task"].as_str().and_then(task_named) {
                        Some(task) => {
                            let index = m["index"].as_u64().unwrap_or(0);
                            let success = m["outcome"] == "success";
                            let labelled =
                                self.label(&d, task, &format!("{stem}-{index:05}"), success).map_err(to_agent)?;
                            on_demo(task.name(), labelled);
                        }
                        None => self.report.not_demonstrations += 1,
                    }
                }
                Topic::Image => {
                    if let Some(d) = demo.as_mut() {
                        d.frames.push(RecordedFrame {
                            time_s,
                            rgb_png: png_of(&m).map_err(to_agent)?,
                            ..RecordedFrame::default()
                        });
                    }
                }
                Topic::Depth
                | Topic::Calibration
                | Topic::Transform
                | Topic::Gripper
                | Topic::Anchor
                | Topic::GroundTruth => {
                    if let Some(f) = frame {
                        fill_frame(f, topic, &m).map_err(to_agent)?;
                    }
                }
                Topic::Stage if m["event"] == "contact" => {
                    if let Some(d) = demo.as_mut() {
                        d.marker_frame = d.frames.len().checked_sub(1);
                    }
                }
                _ => {}
            }
            Ok(())
        })?;
        if let Some(why) = truncated {
            self.report.truncated.push((path.to_path_buf(), why));
        }
        self.episodes.flush().map_err(|e| HarnessError::Recording(format!("{}: {e}", self.out.display())))?;
        Ok(())
    }

    /// Labels one demonstration and writes it (and its mirrored copy); returns whether it was labelled.
    fn label(&mut self, recorded: &RecordedDemo, task: CapTask, name: &str, success: bool) -> Result<bool> {
        let stats = self.report.tasks.entry(task.name().to_string()).or_default();
        stats.demos += 1;
        let skip = |stats: &mut TaskLabels, why: &str| {
            *stats.skipped.entry(why.to_string()).or_default() += 1;
            Ok(false)
        };
        if self.config.successful_only && !success {
            return skip(stats, "did not succeed");
        }
        let demo = match complete(recorded) {
            Ok(d) => d,
            Err(why) => return skip(stats, why),
        };
        let contact = match task {
            CapTask::Pick | CapTask::Open => {
                contact_frame_from_aperture(&demo.apertures, self.config.closing_per_frame)
            }
            CapTask::Close => demo.marker,
        };
        let Some(contact) = contact else {
            return skip(stats, if task == CapTask::Close { "no contact marker" } else { "the gripper never closed" });
        };
        let p_c = self.config.fingertips_camera_m;
        let anchors = propagate_anchor(&demo.poses, contact, &p_c);
        let mut kept: Vec<usize> = match &self.config.static_filter {
            Some(f) => static_frames(&demo.poses, &demo.apertures, f),
            None => (0..demo.frames.len()).collect(),
        };
        // The contact frame carries the label itself: it is always kept.
        if let Err(at) = kept.binary_search(&contact) {
            kept.insert(at, contact);
        }
        // The true contact at the contact frame (or just after, if the physics registers it a
        // frame late), in the world.
        let true_at_contact =
            (contact..demo.frames.len().min(contact + 3)).find_map(|t| true_contact_world(&demo.frames[t]));
        stats.labelled += 1;
        stats.frames += demo.frames.len();
        stats.frames_kept += kept.len();
        let mut errors = Vec::with_capacity(kept.len());
        for &t in &kept {
            let truth_world = if t <= contact { true_at_contact } else { true_contact_world(&demo.frames[t]) };
            errors.push(truth_world.map(|x| {
                (
                    demo.poses[t].inverse_transform_point(&x),
                    (anchors[t] - demo.poses[t].inverse_transform_point(&x)).norm(),
                )
            }));
        }
        if let Some(x) = true_at_contact {
            stats.contact_error_m.push((demo.poses[contact] * p_c - x).norm());
        }
        for (&t, e) in kept.iter().zip(&errors) {
            if let Some((_, err)) = e {
                match t.cmp(&contact) {
                    std::cmp::Ordering::Less => stats.before_error_m.push(*err),
                    std::cmp::Ordering::Greater => stats.after_error_m.push(*err),
                    std::cmp::Ordering::Equal => {}
                }
            }
        }
        let labels =
            Labelled { demo: &demo, seed: recorded.seed, contact, anchors: &anchors, kept: &kept, truth: &errors };
        if let Some(seed) = recorded.seed {
            self.episode_seeds.insert(seed);
        }
        self.write_demo(&labels, task, name, false)?;
        if self.config.mirror && task != CapTask::Pick {
            self.write_demo(&labels, task, &format!("{name}-mirrored"), true)?;
            if let Some(s) = self.report.tasks.get_mut(task.name()) {
                s.mirrored += 1;
            }
        }
        Ok(true)
    }

    fn write_demo(&mut self, l: &Labelled<'_>, task: CapTask, name: &str, mirrored: bool) -> Result<()> {
        let dir = self.out.join(name);
        let io = |e: std::io::Error| HarnessError::Recording(format!("{}: {e}", dir.display()));
        fs::create_dir_all(&dir).map_err(io)?;
        let mut frames = BufWriter::new(File::create(dir.join("frames.jsonl")).map_err(io)?);
        let (d, pose_m, point_m) = (
            l.demo,
            |p: &Isometry3<f64>| if mirrored { mirror_pose(p) } else { *p },
            |p: &Point3<f64>| if mirrored { mirror_point(p) } else { *p },
        );
        for (i, (&t, truth)) in l.kept.iter().zip(l.truth).enumerate() {
            let f = &d.frames[t];
            let (rgb_name, depth_name) = (format!("rgb_{i:04}.png"), format!("depth_{i:04}.png"));
            let (rgb, depth) = if mirrored {
                (mirror_png(&f.rgb_png)?, mirror_png(&f.depth_png)?)
            } else {
                (f.rgb_png.clone(), f.depth_png.clone())
            };
            fs::write(dir.join(&rgb_name), rgb).map_err(io)?;
            fs::write(dir.join(&depth_name), depth).map_err(io)?;
            let k = if mirrored { mirror_intrinsics(&d.intrinsics[t]) } else { d.intrinsics[t] };
            let anchor = point_m(&l.anchors[t]);
            let pixel = k.project(&anchor).ok().filter(|p: &Pixel| k.contains(*p)).map(|p| json!([p.u, p.v]));
            let action = l.kept.get(i + 1).map(|&next| {
                json!({"camera_from_next_camera": json_pose(&pose_m(&(d.poses[t].inverse() * d.poses[next]))),
                       "gripper": d.apertures[next]})
            });
            let phase = match t.cmp(&l.contact) {
                std::cmp::Ordering::Less => "approach",
                std::cmp::Ordering::Equal => "contact",
                std::cmp::Ordering::Greater => "after_contact",
            };
            let line = json!({"frame": i, "source_step": f.step, "time_s": f.time_s, "rgb": rgb_name, "depth": depth_name,
                "depth_unit": "mm", "intrinsics": {"width": k.width, "height": k.height, "fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy},
                "world_from_camera": json_pose(&pose_m(&d.poses[t])), "gripper_aperture": d.apertures[t], "phase": phase,
                "anchor_camera_m": json_point(&anchor), "anchor_cap_m": json_point(&point_camera_to_cap(&anchor)),
                "anchor_pixel": pixel, "action": action,
                "true_contact_camera_m": truth.map(|(p, _)| json_point(&point_m(&p))),
                "label_error_m": truth.map(|(_, e)| e)});
            writeln!(frames, "{line}").map_err(io)?;
        }
        frames.flush().map_err(io)?;
        let line = json!({"name": name, "task": task.name(), "seed": l.seed, "frames": l.kept.len(), "source_frames": d.frames.len(),
                          "contact_frame": l.kept.iter().position(|&t| t == l.contact), "mirrored": mirrored});
        writeln!(self.episodes, "{line}")
            .map_err(|e| HarnessError::Recording(format!("{}: {e}", self.out.display())))?;
        Ok(())
    }

    /// Sets a field of `dataset.json` (how the demonstrations were made: their seeds, the
    /// command), written by [`DatasetWriter::finish`] over the writer's own.
    pub fn describe(&mut self, key: &str, value: Value) {
        self.described.insert(key.to_owned(), value);
    }

    /// Writes `dataset.json` (configuration, sources, totals) and returns the report.
    pub fn finish(mut self) -> Result<LabelReport> {
        let io = |e: std::io::Error| HarnessError::Recording(format!("{}: {e}", self.out.display()));
        self.episodes.flush().map_err(io)?;
        let c = &self.config;
        let filter = c
            .static_filter
            .map(|f| json!({"translation_m": f.translation_m, "rotation_rad": f.rotation_rad, "aperture": f.aperture}));
        let mut dataset = self.report.summary();
        dataset["format"] = "capstan.contact_labels".into();
        dataset["version"] = 1.into();
        dataset["sources"] = json!(self.sources);
        dataset["config"] = json!({"fingertips_camera_m": json_point(&c.fingertips_camera_m), "static_filter": filter,
                                   "mirror": c.mirror, "successful_only": c.successful_only,
                                   "closing_per_frame": c.closing_per_frame});
        if !self.episode_seeds.is_empty() {
            // Which scenes the demonstrations come from, so that an evaluation can be checked
            // to use none of them; `capstan demos` describes its seeds by their rule instead.
            dataset["seeds"] = json!({
                "episodes": self.episode_seeds,
                "rule": "the seed of every labelled demonstration's episode, from its recording (also on its line of episodes.jsonl)",
            });
        }
        for (key, value) in &self.described {
            dataset[key] = value.clone();
        }
        let text = serde_json::to_string_pretty(&dataset).unwrap_or_default();
        fs::write(self.out.join("dataset.json"), text).map_err(io)?;
        Ok(self.report)
    }
}

/// A demonstration with its labels, ready to write.
struct Labelled<'a> {
    demo: &'a Complete<'a>,
    /// The episode's seed, when its recording says it.
    seed: Option<u64>,
    contact: usize,
    anchors: &'a [Point3<f64>],
    kept: &'a [usize],
    /// Per kept frame: the true contact in the camera frame and the label's distance from it.
    truth: &'a [Option<(Point3<f64>, f64)>],
}

/// The task of a name ("pick", "open", "close").
pub(crate) fn task_named(name: &str) -> Option<CapTask> {
    [CapTask::Pick, CapTask::Open, CapTask::Close].into_iter().find(|t| t.name() == name)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(x: f64, y: f64, z: f64, yaw: f64) -> Isometry3<f64> {
        Isometry3::new(Vector3::new(x, y, z), Vector3::new(0.1, 0.2, yaw))
    }

    #[test]
    fn contact_is_where_the_aperture_stops_decreasing() {
        assert_eq!(contact_frame_from_aperture(&[1.0, 1.0, 0.7, 0.45, 0.44, 0.46], 0.02), Some(3));
        // Closing to the end of the recording, and never closing (a finger brushing the
        // object moves the aperture a little).
        assert_eq!(contact_frame_from_aperture(&[1.0, 0.8, 0.5], 0.02), Some(2));
        assert_eq!(contact_frame_from_aperture(&[1.0, 0.992, 1.0, 1.0], 0.02), None);
        // Opening first (an Open demonstration reaching for a handle) is not closing.
        assert_eq!(contact_frame_from_aperture(&[0.5, 1.0, 1.0, 0.35, 0.35], 0.02), Some(3));
    }

    #[test]
    fn propagated_anchors_are_one_world_point_before_contact_and_fixed_after() {
        let poses: Vec<_> =
            (0..6).map(|i| pose(0.1 * f64::from(i), 0.02 * f64::from(i), 0.5, 0.1 * f64::from(i))).collect();
        let p_c = Point3::new(0.0, 0.04, 0.175);
        let anchors = propagate_anchor(&poses, 3, &p_c);
        let world = poses[3] * p_c;
        for t in 0..3 {
            assert!((poses[t] * anchors[t] - world).norm() < 1e-12, "frame {t}");
            assert!((anchors[t] - p_c).norm() > 0.01, "frame {t} moved, so its anchor differs");
        }
        assert!(anchors[3..].iter().all(|a| *a == p_c));
    }

    #[test]
    fn the_static_filter_drops_frames_that_barely_move() {
        // 0.8 mm steps: every fourth frame passes 3 mm; a gripper change is kept at once.
        let poses: Vec<_> = (0..10).map(|i| pose(0.0008 * f64::from(i), 0.0, 0.0, 0.0)).collect();
        let mut apertures = vec![1.0; 10];
        assert_eq!(static_frames(&poses, &apertures, &StaticFilter::default()), vec![0, 4, 8]);
        apertures[6] = 0.9;
        apertures[7] = 0.9;
        apertures[8] = 0.9;
        apertures[9] = 0.9;
        assert_eq!(static_frames(&poses, &apertures, &StaticFilter::default()), vec![0, 4, 6]);
        // Turning alone: 0.04 rad a frame passes 0.1 rad every third frame.
        let turning: Vec<_> = (0..7).map(|i| pose(0.0, 0.0, 0.0, 0.04 * f64::from(i))).collect();
        let kept = static_frames(&turning, &[1.0; 7], &StaticFilter::default());
        assert_eq!(kept, vec![0, 3, 6]);
    }

    #[test]
    fn mirroring_is_consistent_between_images_points_and_poses() {
        let k = CameraIntrinsics { width: 64, height: 48, fx: 40.0, fy: 42.0, cx: 30.0, cy: 25.0 };
        let p = Point3::new(0.05, -0.02, 0.4);
        let u = k.project(&p).unwrap().u;
        let mk = mirror_intrinsics(&k);
        let mu = mk.project(&mirror_point(&p)).unwrap().u;
        assert!((mu - (64.0 - u)).abs() < 1e-9, "{u} mirrors to {mu}");
        // A camera motion and the point it moves: mirroring commutes with applying the motion.
        let motion = pose(0.03, -0.01, 0.02, 0.3);
        let a = mirror_pose(&motion) * mirror_point(&p);
        let b = mirror_point(&(motion * p));
        assert!((a - b).norm() < 1e-12);
        // Mirroring twice is the identity; a turn to the left becomes a turn to the right.
        let twice = mirror_pose(&mirror_pose(&motion));
        assert!((twice.translation.vector - motion.translation.vector).norm() < 1e-12);
        assert!(twice.rotation.angle_to(&motion.rotation) < 1e-12);
        let yaw_left = Isometry3::new(Vector3::zeros(), Vector3::new(0.0, 0.2, 0.0));
        assert!((mirror_pose(&yaw_left).rotation.scaled_axis().y + 0.2).abs() < 1e-12);
    }

    #[test]
    fn mirrored_pngs_are_flipped_left_to_right() {
        let rgb: Vec<u8> = (0..2 * 3 * 3).map(|i| u8::try_from(i).unwrap()).collect();
        let flipped = mirror_png(&png_bytes(3, 2, png::ColorType::Rgb, png::BitDepth::Eight, &rgb)).unwrap();
        let mut reader = png::Decoder::new(std::io::Cursor::new(flipped)).read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size()];
        reader.next_frame(&mut buf).unwrap();
        assert_eq!(&buf[..9], &[6, 7, 8, 3, 4, 5, 0, 1, 2]);
        let depth: Vec<u8> = vec![0, 1, 0, 2, 0, 3, 1, 0];
        let flipped = mirror_png(&png_bytes(2, 2, png::ColorType::Grayscale, png::BitDepth::Sixteen, &depth)).unwrap();
        let mut reader = png::Decoder::new(std::io::Cursor::new(flipped)).read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size()];
        reader.next_frame(&mut buf).unwrap();
        assert_eq!(buf, vec![0, 2, 0, 1, 1, 0, 0, 3]);
    }
}
