//! One MCAP file per run, written as it happens.
//!
//! Every message is JSON with a JSON Schema, so that any MCAP reader decodes every channel.
//! Channels whose content has a Foxglove well-known schema use it (field names and layout as
//! Foxglove's JSON schemas, `bytes` as base64): `foxglove.CompressedImage` for the camera image
//! (PNG) and depth (16-bit PNG, millimetres), `foxglove.CameraCalibration`, and
//! `foxglove.FrameTransform` for the camera and base poses. The rest are `capstan.*` schemas:
//! contact anchor, end-effector command, gripper state, planner steps, tool calls and results,
//! verdicts with ground truth, simulator ground truth, episode and stage boundaries, model
//! requests and responses, and the run's summary.
//!
//! Chunks are closed every [`CHUNK_BYTES`] and after every tool call, and each closed chunk is
//! written through to the file: a process killed mid-run leaves a file that MCAP readers read
//! up to the last closed chunk. [`Recorder::finish`] writes the summary section and the index.
//! A failed write stops the recording (what was written stays) and is reported once; it never
//! stops the run.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use capstan_robots::{DepthImage, Observation};
use capstan_skills::StepEvent;
use nalgebra::Isometry3;
use serde_json::{Value, json};

use crate::{AgentError, Result};

/// Target uncompressed chunk size, bytes: a killed run loses at most about this much.
pub const CHUNK_BYTES: u64 = 256 * 1024;

/// The channels of a recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Topic {
    /// Camera image, `foxglove.CompressedImage` (PNG).
    Image,
    /// Depth, `foxglove.CompressedImage` (16-bit PNG, millimetres, 0 = no measurement).
    Depth,
    /// Camera intrinsics, `foxglove.CameraCalibration`.
    Calibration,
    /// Camera and base poses in the world, `foxglove.FrameTransform`.
    Transform,
    /// The contact anchor in the camera frame.
    Anchor,
    /// The end-effector command of a skill step.
    Command,
    /// Gripper aperture, 0 closed, 1 open.
    Gripper,
    /// What the planner decided (a call, or that it is done).
    Planner,
    /// A tool call as it goes to the executor.
    ToolCall,
    /// A tool call's result: success, attempts, reason, message.
    ToolResult,
    /// One verifier verdict with the simulator's truth beside it.
    Verdict,
    /// Simulator ground truth after a call: every object's pose and contact state.
    GroundTruth,
    /// Episode boundaries: start (seed, request) and end (how it ended).
    Episode,
    /// A mission stage, reached or not, and at which call; or, in a demonstration, the step at
    /// which contact was made (`"event": "contact"`).
    Stage,
    /// A model request or response (keys never appear).
    Model,
    /// The run's summary, written last.
    Summary,
}

impl Topic {
    /// Every topic.
    pub const ALL: [Topic; 16] = [
        Topic::Image,
        Topic::Depth,
        Topic::Calibration,
        Topic::Transform,
        Topic::Anchor,
        Topic::Command,
        Topic::Gripper,
        Topic::Planner,
        Topic::ToolCall,
        Topic::ToolResult,
        Topic::Verdict,
        Topic::GroundTruth,
        Topic::Episode,
        Topic::Stage,
        Topic::Model,
        Topic::Summary,
    ];

    /// The MCAP topic name.
    pub fn name(self) -> &'static str {
        match self {
            Topic::Image => "/camera/image",
            Topic::Depth => "/camera/depth",
            Topic::Calibration => "/camera/calibration",
            Topic::Transform => "/tf",
            Topic::Anchor => "/contact/anchor",
            Topic::Command => "/command",
            Topic::Gripper => "/gripper",
            Topic::Planner => "/planner",
            Topic::ToolCall => "/tool/call",
            Topic::ToolResult => "/tool/result",
            Topic::Verdict => "/verifier/verdict",
            Topic::GroundTruth => "/sim/ground_truth",
            Topic::Episode => "/episode",
            Topic::Stage => "/stage",
            Topic::Model => "/model",
            Topic::Summary => "/summary",
        }
    }

    /// The schema name.
    pub fn schema_name(self) -> &'static str {
        match self {
            Topic::Image | Topic::Depth => "foxglove.CompressedImage",
            Topic::Calibration => "foxglove.CameraCalibration",
            Topic::Transform => "foxglove.FrameTransform",
            Topic::Anchor => "capstan.ContactAnchor",
            Topic::Command => "capstan.EndEffectorCommand",
            Topic::Gripper => "capstan.GripperState",
            Topic::Planner => "capstan.PlannerStep",
            Topic::ToolCall => "capstan.ToolCall",
            Topic::ToolResult => "capstan.ToolResult",
            Topic::Verdict => "capstan.Verdict",
            Topic::GroundTruth => "capstan.SimGroundTruth",
            Topic::Episode => "capstan.EpisodeBoundary",
            Topic::Stage => "capstan.Stage",
            Topic::Model => "capstan.ModelExchange",
            Topic::Summary => "capstan.RunSummary",
        }
    }

    /// The topic a name belongs to.
    pub fn from_name(name: &str) -> Option<Topic> {
        Topic::ALL.into_iter().find(|t| t.name() == name)
    }

    /// The JSON Schema of the topic's messages.
    pub fn schema(self) -> Value {
        let time = json!({"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}});
        let vec3 = json!({"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}}});
        let object =
            |title: &str, properties: Value| json!({"title": title, "type": "object", "properties": properties});
        match self {
            Topic::Image | Topic::Depth => object(
                "foxglove.CompressedImage",
                json!({"timestamp": time, "frame_id": {"type": "string"},
                       "data": {"type": "string", "contentEncoding": "base64"}, "format": {"type": "string"}}),
            ),
            Topic::Calibration => object(
                "foxglove.CameraCalibration",
                json!({"timestamp": time, "frame_id": {"type": "string"}, "width": {"type": "integer"},
                       "height": {"type": "integer"}, "distortion_model": {"type": "string"},
                       "D": {"type": "array", "items": {"type": "number"}},
                       "K": {"type": "array", "items": {"type": "number"}, "minItems": 9, "maxItems": 9},
                       "R": {"type": "array", "items": {"type": "number"}, "minItems": 9, "maxItems": 9},
                       "P": {"type": "array", "items": {"type": "number"}, "minItems": 12, "maxItems": 12}}),
            ),
            Topic::Transform => object(
                "foxglove.FrameTransform",
                json!({"timestamp": time, "parent_frame_id": {"type": "string"}, "child_frame_id": {"type": "string"},
                       "translation": vec3,
                       "rotation": {"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"},
                                                                       "z": {"type": "number"}, "w": {"type": "number"}}}}),
            ),
            Topic::Anchor => object(
                "capstan.ContactAnchor",
                json!({"timestamp": time, "frame_id": {"type": "string"}, "point_m": vec3,
                       "pixel": {"type": ["object", "null"]}, "frozen": {"type": "boolean"}, "step": {"type": "integer"}}),
            ),
            Topic::Command => object(
                "capstan.EndEffectorCommand",
                json!({"timestamp": time, "frame_id": {"type": "string"}, "translation_m": vec3,
                       "rotation_xyzw": {"type": "array", "items": {"type": "number"}},
                       "gripper": {"type": "number"}, "scripted": {"type": "boolean"}, "step": {"type": "integer"}}),
            ),
            Topic::Gripper => {
                object("capstan.GripperState", json!({"timestamp": time, "aperture": {"type": "number"}}))
            }
            // The rest are records of the agent's own types; their fields are documented where
            // those types are (ToolResult, Judgement, TrialReport, ...).
            _ => json!({"title": self.schema_name(), "type": "object"}),
        }
    }
}

/// A Foxglove timestamp from seconds.
pub fn stamp(time_s: f64) -> Value {
    let t = time_s.max(0.0);
    #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
    let (sec, nsec) = (t.floor() as u64, ((t - t.floor()) * 1e9) as u64);
    json!({"sec": sec, "nsec": nsec})
}

pub use capstan_robots::png_bytes;

/// Depth as a 16-bit PNG in millimetres (0 where there is no measurement).
pub fn depth_png_mm(depth: &DepthImage) -> Vec<u8> {
    let mut mm = Vec::new();
    depth_mm_be(depth.depth_m.as_slice(), &mut mm);
    png_bytes(depth.depth_m.width(), depth.depth_m.height(), png::ColorType::Grayscale, png::BitDepth::Sixteen, &mm)
}

/// A depth in metres as 16-bit millimetres, 0 for no measurement (what the recordings hold).
/// Rounded half away from zero as `f32::round` does, without its library call (it ran for every
/// pixel of every recorded frame).
pub fn depth_to_mm(z_m: f32) -> u16 {
    // Without branches, so that a frame's loop over it vectorises: an invalid depth goes
    // through the arithmetic (NaN and infinity convert to 0 and 65535) and is then dropped.
    let valid = z_m > 0.0 && z_m.is_finite();
    let mm = (z_m * 1000.0).min(65535.0);
    #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
    let whole = mm as u32;
    // Exact: below 2^23 both the whole part and the difference are representable.
    #[allow(clippy::cast_precision_loss)]
    let up = mm - whole as f32 >= 0.5;
    #[allow(clippy::cast_possible_truncation)]
    let rounded = (whole + u32::from(up)) as u16;
    if valid { rounded } else { 0 }
}

/// A `foxglove.CompressedImage` message holding PNG bytes, written out directly: the same bytes
/// as the message built as a JSON value (keys in order), without a copy of the base64 text and
/// a scan of it for characters to escape (base64 has none).
fn compressed_image_json(png: &[u8], time_s: f64) -> String {
    let mut out = String::with_capacity(png.len() * 4 / 3 + 128);
    out.push_str("{\"data\":\"");
    base64::Engine::encode_string(&base64::engine::general_purpose::STANDARD, png, &mut out);
    out.push_str("\",\"format\":\"png\",\"frame_id\":\"camera\",\"timestamp\":");
    out.push_str(&stamp(time_s).to_string());
    out.push('}');
    out
}

/// Depth in millimetres as big-endian 16-bit samples (PNG's order), into `out`.
fn depth_mm_be(depth_m: &[f32], out: &mut Vec<u8>) {
    // Sized first and written in place: a push per pixel kept the loop from being vectorised.
    out.clear();
    out.resize(depth_m.len() * 2, 0);
    for (o, &z) in out.chunks_exact_mut(2).zip(depth_m) {
        o.copy_from_slice(&depth_to_mm(z).to_be_bytes());
    }
}

fn pose_json(parent: &str, child: &str, time_s: f64, pose: &Isometry3<f64>) -> Value {
    let (t, q) = (pose.translation.vector, pose.rotation);
    json!({"timestamp": stamp(time_s), "parent_frame_id": parent, "child_frame_id": child,
           "translation": {"x": t.x, "y": t.y, "z": t.z},
           "rotation": {"x": q.i, "y": q.j, "z": q.k, "w": q.w}})
}

/// Something besides the MCAP file that is shown a recording as it is written: a live viewer
/// (the rerun view). Taps run on the recording thread, so they never slow the run itself.
pub trait RecordingTap: Send {
    /// A message; `time_s` is the recording's clock (simulator time, trials one after another).
    fn message(&mut self, topic: Topic, time_s: f64, message: &Value);
    /// A camera frame: 8-bit RGB, row-major, and depth in metres (0 where nothing was measured).
    fn frame(&mut self, time_s: f64, width: u32, height: u32, rgb: &[u8], depth_m: &[f32]);
    /// Delivers what is still buffered; says why it could not.
    fn finish(&mut self) -> std::result::Result<(), String>;
}

/// Adds what the recording knows beyond the robot: a simulator's ground truth beside the robot's
/// own records. The simulator harness plugs one in (it alone holds a truth handle); a real
/// robot's recording has none. It runs on the caller's thread, in the order messages come.
pub trait Annotator: Send {
    /// Called before `message` on `topic` is written: it may add to the message (the truth
    /// beside a verdict), and it returns messages to write right after it (the scene's truth
    /// after a tool result).
    fn annotate(&mut self, topic: Topic, message: &mut Value) -> Vec<(Topic, Value)>;
    /// Messages to write after a skill step's own (where the fingers truly touch things).
    fn after_step(&mut self, event: &StepEvent<'_>) -> Vec<(Topic, Value)>;
}

/// What the recording thread is asked to do.
enum Job {
    /// Write a JSON message.
    Json { topic: Topic, log_time: u64, publish_time: u64, message: Value },
    /// Encode and write an image (8-bit RGB) and a depth map (metres) taken at `time_s`; the
    /// buffers go back to the recorder for the next frame.
    Images { log_time: u64, publish_time: u64, time_s: f64, width: u32, height: u32, rgb: Vec<u8>, depth_m: Vec<f32> },
    /// Show everything from now on to a tap as well.
    Tap(Box<dyn RecordingTap>),
    /// Close the chunk and write it through.
    Flush,
}

/// The recording thread's side: the MCAP writer (if the recording has a file) and the taps.
struct Sink {
    writer: Option<mcap::Writer<BufWriter<File>>>,
    taps: Vec<Box<dyn RecordingTap>>,
    spare: std::sync::mpsc::SyncSender<(Vec<u8>, Vec<f32>)>,
    /// Depth in millimetres, big-endian, reused for every frame.
    depth_mm: Vec<u8>,
    channels: HashMap<Topic, u16>,
    sequence: u32,
    path: PathBuf,
    error: Option<String>,
}

#[allow(clippy::cast_precision_loss)]
fn seconds(ns: u64) -> f64 {
    ns as f64 * 1e-9
}

impl Sink {
    /// Shows a message to the taps and writes it to the file.
    fn write(&mut self, topic: Topic, log_time: u64, publish_time: u64, message: &Value) {
        for tap in &mut self.taps {
            tap.message(topic, seconds(publish_time), message);
        }
        self.write_file(topic, log_time, publish_time, message);
    }

    /// Writes a message to the MCAP file only.
    fn write_file(&mut self, topic: Topic, log_time: u64, publish_time: u64, message: &Value) {
        if self.writer.is_none() {
            return;
        }
        let data = serde_json::to_vec(message).unwrap_or_default();
        self.write_file_bytes(topic, log_time, publish_time, &data);
    }

    /// Writes a message already encoded as JSON to the MCAP file only.
    fn write_file_bytes(&mut self, topic: Topic, log_time: u64, publish_time: u64, data: &[u8]) {
        let Some(writer) = self.writer.as_mut() else { return };
        let header = mcap::records::MessageHeader {
            channel_id: self.channels[&topic],
            sequence: self.sequence,
            log_time,
            publish_time,
        };
        match writer.write_to_known_channel(&header, data) {
            Ok(()) => self.sequence = self.sequence.wrapping_add(1),
            Err(e) => self.fail(&e.to_string()),
        }
    }

    fn run(&mut self, job: Job) {
        match job {
            Job::Json { topic, log_time, publish_time, message } => self.write(topic, log_time, publish_time, &message),
            Job::Images { log_time, publish_time, time_s, width, height, rgb, depth_m } => {
                for tap in &mut self.taps {
                    tap.frame(seconds(publish_time), width, height, &rgb, &depth_m);
                }
                if self.writer.is_some() {
                    depth_mm_be(&depth_m, &mut self.depth_mm);
                    let rgb_png = png_bytes(width, height, png::ColorType::Rgb, png::BitDepth::Eight, &rgb);
                    let depth_png =
                        png_bytes(width, height, png::ColorType::Grayscale, png::BitDepth::Sixteen, &self.depth_mm);
                    // The taps were shown the frame itself.
                    let image = compressed_image_json(&rgb_png, time_s);
                    self.write_file_bytes(Topic::Image, log_time, publish_time, image.as_bytes());
                    let depth = compressed_image_json(&depth_png, time_s);
                    self.write_file_bytes(Topic::Depth, log_time, publish_time, depth.as_bytes());
                }
                // Reusing frame buffers keeps the run from paying for fresh pages every step.
                let _ = self.spare.try_send((rgb, depth_m));
            }
            Job::Tap(tap) => self.taps.push(tap),
            Job::Flush => {
                if let Some(w) = self.writer.as_mut()
                    && let Err(e) = w.flush()
                {
                    self.fail(&e.to_string());
                }
            }
        }
    }

    fn fail(&mut self, error: &str) {
        if self.error.is_none() {
            self.error = Some(format!("{}: {error}", self.path.display()));
        }
        // Stop writing; dropping the writer still tries to close the file properly.
        self.writer = None;
    }

    fn finish(mut self) -> std::result::Result<(), String> {
        if let Some(mut w) = self.writer.take() {
            let finished = w.finish().map_err(|e| e.to_string()).and_then(|_| {
                let mut inner = w.into_inner();
                inner.flush().map_err(|e| e.to_string())
            });
            if let Err(e) = finished {
                self.fail(&e);
            }
        }
        for tap in &mut self.taps {
            if let Err(e) = tap.finish()
                && self.error.is_none()
            {
                self.error = Some(e);
            }
        }
        self.error.map_or(Ok(()), Err)
    }
}

/// Messages that may wait for the recording thread; past this the run waits for it.
const QUEUE_LEN: usize = 256;
/// Frame buffers kept for reuse.
const SPARE_BUFFERS: usize = 8;

/// Writes one run's MCAP file. Encoding (PNG, base64, JSON) and writing happen on a thread of
/// their own, so a run goes on while its recording is written.
pub struct Recorder {
    jobs: Option<std::sync::mpsc::SyncSender<Job>>,
    spare: std::sync::mpsc::Receiver<(Vec<u8>, Vec<f32>)>,
    thread: Option<std::thread::JoinHandle<std::result::Result<(), String>>>,
    messages: u64,
    path: Option<PathBuf>,
    /// Offset added to simulator time so that trials follow each other in one file, s.
    time_offset_s: f64,
    last_time_s: f64,
    annotator: Option<Box<dyn Annotator>>,
}

impl std::fmt::Debug for Recorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder").field("path", &self.path).field("messages", &self.messages).finish()
    }
}

impl Recorder {
    /// Creates the file (and its folder) and registers every channel. `metadata` (the command
    /// line, the version, the seed) goes into an MCAP metadata record named `capstan`.
    pub fn create(path: &Path, metadata: &BTreeMap<String, String>) -> Result<Self> {
        let io = |e: std::io::Error| AgentError::Recording(format!("{}: {e}", path.display()));
        let mc = |e: mcap::McapError| AgentError::Recording(format!("{}: {e}", path.display()));
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(io)?;
        }
        let file = File::create(path).map_err(io)?;
        let mut writer = mcap::WriteOptions::new()
            .profile("")
            .compression(None)
            .chunk_size(Some(CHUNK_BYTES))
            .create(BufWriter::new(file))
            .map_err(mc)?;
        let mut channels = HashMap::new();
        for topic in Topic::ALL {
            let schema = serde_json::to_vec(&topic.schema()).unwrap_or_default();
            let schema_id = writer.add_schema(topic.schema_name(), "jsonschema", &schema).map_err(mc)?;
            let id = writer.add_channel(schema_id, topic.name(), "json", &BTreeMap::new()).map_err(mc)?;
            channels.insert(topic, id);
        }
        writer
            .write_metadata(&mcap::records::Metadata { name: "capstan".into(), metadata: metadata.clone() })
            .map_err(mc)?;
        writer.flush().map_err(mc)?;
        Self::start(Some(writer), channels, Some(path.to_path_buf()))
    }

    /// A recording without a file, for taps only (a live view with `--no-record`).
    pub fn live_only() -> Result<Self> {
        Self::start(None, HashMap::new(), None)
    }

    /// Starts the recording thread.
    fn start(
        writer: Option<mcap::Writer<BufWriter<File>>>,
        channels: HashMap<Topic, u16>,
        path: Option<PathBuf>,
    ) -> Result<Self> {
        let (spare_tx, spare) = std::sync::mpsc::sync_channel::<(Vec<u8>, Vec<f32>)>(SPARE_BUFFERS);
        let mut sink = Sink {
            writer,
            taps: Vec::new(),
            spare: spare_tx,
            depth_mm: Vec::new(),
            channels,
            sequence: 0,
            path: path.clone().unwrap_or_default(),
            error: None,
        };
        let (jobs, queue) = std::sync::mpsc::sync_channel::<Job>(QUEUE_LEN);
        let thread = std::thread::Builder::new()
            .name("capstan-recorder".into())
            .spawn(move || {
                for job in queue {
                    sink.run(job);
                }
                sink.finish()
            })
            .map_err(|e| AgentError::Recording(format!("cannot start the recording thread: {e}")))?;
        Ok(Self {
            jobs: Some(jobs),
            spare,
            thread: Some(thread),
            messages: 0,
            path,
            time_offset_s: 0.0,
            last_time_s: 0.0,
            annotator: None,
        })
    }

    /// Shows everything recorded from now on to `tap` as well.
    pub fn add_tap(&mut self, tap: Box<dyn RecordingTap>) {
        self.send(Job::Tap(tap), 0);
    }

    /// The file being written, if the recording has one.
    pub fn path(&self) -> Option<&Path> {
        self.path.as_deref()
    }

    /// Messages handed to the recording so far.
    pub fn messages(&self) -> u64 {
        self.messages
    }

    /// Starts a new trial's clock: its simulator time counts on from the end of the last one.
    pub fn start_trial(&mut self) {
        self.time_offset_s = self.last_time_s;
    }

    /// Adds `annotator`'s records to everything recorded from now on (or stops).
    pub fn set_annotator(&mut self, annotator: Option<Box<dyn Annotator>>) {
        self.annotator = annotator;
    }

    /// Log and publish times for simulator time `time_s` within the current trial, ns.
    fn times(&mut self, time_s: f64) -> (u64, u64) {
        let t = (self.time_offset_s + time_s.max(0.0)).max(self.last_time_s);
        self.last_time_s = t;
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
        let publish_time = (t * 1e9) as u64;
        #[allow(clippy::cast_possible_truncation)]
        let log_time = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64);
        (log_time, publish_time)
    }

    fn send(&mut self, job: Job, messages: u64) {
        // A recording thread that stopped (a write failed) reports why at `finish`.
        if let Some(jobs) = &self.jobs
            && jobs.send(job).is_ok()
        {
            self.messages += messages;
        }
    }

    /// Writes one message, with what the annotator adds; `time_s` is simulator time within the
    /// current trial.
    pub fn log(&mut self, topic: Topic, time_s: f64, mut message: Value) {
        let extra = match self.annotator.as_mut() {
            Some(a) => a.annotate(topic, &mut message),
            None => Vec::new(),
        };
        self.write(topic, time_s, message);
        for (topic, message) in extra {
            self.write(topic, time_s, message);
        }
    }

    fn write(&mut self, topic: Topic, time_s: f64, message: Value) {
        let (log_time, publish_time) = self.times(time_s);
        self.send(Job::Json { topic, log_time, publish_time, message }, 1);
    }

    /// Records one skill step: the image, depth and calibration it acted on, the camera pose,
    /// the anchor, the command and the gripper.
    pub fn log_step(&mut self, event: &StepEvent<'_>) {
        let obs = event.observation;
        let t = obs.timestamp_s;
        self.log_observation(obs);
        let a = event.anchor_camera;
        self.log(
            Topic::Anchor,
            t,
            json!({"timestamp": stamp(t), "frame_id": "camera", "point_m": {"x": a.x, "y": a.y, "z": a.z},
                    "pixel": event.anchor_pixel.map(|p| json!({"u": p.u, "v": p.v})),
                    "frozen": event.anchor_frozen, "step": event.step}),
        );
        let delta = event.command.camera_from_target_camera;
        let (d, q) = (delta.translation.vector, delta.rotation);
        self.log(
            Topic::Command,
            t,
            json!({"timestamp": stamp(t), "frame_id": "camera", "translation_m": {"x": d.x, "y": d.y, "z": d.z},
                    "rotation_xyzw": [q.i, q.j, q.k, q.w], "gripper": event.command.gripper,
                    "scripted": event.scripted, "step": event.step}),
        );
        let extra = match self.annotator.as_mut() {
            Some(a) => a.after_step(event),
            None => Vec::new(),
        };
        for (topic, message) in extra {
            self.write(topic, t, message);
        }
    }

    /// Records what an observation carries: image, depth, calibration, camera pose, gripper.
    pub fn log_observation(&mut self, obs: &Observation) {
        let t = obs.timestamp_s;
        let (log_time, publish_time) = self.times(t);
        let (mut rgb, mut depth_m) = self.spare.try_recv().unwrap_or_default();
        rgb.clear();
        rgb.extend_from_slice(obs.rgb.as_slice());
        depth_m.clear();
        depth_m.extend_from_slice(obs.depth.depth_m.as_slice());
        let (width, height) = (obs.rgb.width(), obs.rgb.height());
        self.send(Job::Images { log_time, publish_time, time_s: t, width, height, rgb, depth_m }, 2);
        let k = &obs.intrinsics;
        self.log(
            Topic::Calibration,
            t,
            json!({"timestamp": stamp(t), "frame_id": "camera", "width": k.width, "height": k.height,
                    "distortion_model": "", "D": [],
                    "K": [k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0],
                    "R": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                    "P": [k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0]}),
        );
        self.log_camera(t, &obs.world_from_camera);
        self.log(Topic::Gripper, t, json!({"timestamp": stamp(t), "aperture": obs.gripper_aperture}));
    }

    /// Records the camera pose.
    pub fn log_camera(&mut self, time_s: f64, world_from_camera: &Isometry3<f64>) {
        self.log(Topic::Transform, time_s, pose_json("world", "camera", time_s, world_from_camera));
    }

    /// Records the base pose.
    pub fn log_base(&mut self, time_s: f64, world_from_base: &Isometry3<f64>) {
        self.log(Topic::Transform, time_s, pose_json("world", "base", time_s, world_from_base));
    }

    /// Closes the current chunk and writes it through to the file (once the recording thread
    /// gets to it).
    pub fn flush(&mut self) {
        self.send(Job::Flush, 0);
    }

    /// Writes the summary message, waits for everything queued, writes the summary section and
    /// the index, closes the file (returned, if there is one) and finishes the taps.
    pub fn finish(mut self, summary: &Value) -> Result<Option<PathBuf>> {
        let t = self.last_time_s - self.time_offset_s;
        self.log(Topic::Summary, t, summary.clone());
        self.close().map_err(AgentError::Recording)?;
        Ok(self.path.clone())
    }

    fn close(&mut self) -> std::result::Result<(), String> {
        drop(self.jobs.take());
        match self.thread.take().map(std::thread::JoinHandle::join) {
            Some(Ok(result)) => result,
            Some(Err(_)) => Err("the recording thread panicked".to_string()),
            None => Ok(()),
        }
    }
}

impl Drop for Recorder {
    /// A recorder dropped without [`Recorder::finish`] (an error ended the run) still closes
    /// its file properly.
    fn drop(&mut self) {
        let _ = self.close();
    }
}

/// A recording read back.
#[derive(Debug, Clone, Default)]
pub struct ReadBack {
    /// The messages of the wanted topics, in file order: topic, publish time (ns), message.
    pub messages: Vec<(Topic, u64, Value)>,
    /// Messages read on every channel (wanted or not), by topic name.
    pub counts: BTreeMap<String, u64>,
    /// Why the file ends early (a run killed mid-way), if it does; everything before that point
    /// was read.
    pub truncated: Option<String>,
    /// The `capstan` metadata record (see [`recording_metadata`]).
    pub metadata: BTreeMap<String, String>,
}

impl ReadBack {
    /// The messages of one topic.
    pub fn of(&self, topic: Topic) -> impl Iterator<Item = &Value> {
        self.messages.iter().filter(move |(t, _, _)| *t == topic).map(|(_, _, m)| m)
    }
}

/// Reads a recording, keeping the JSON of the topics `wanted` says yes to. A file cut short (no
/// summary, a chunk half written) is read up to the last whole chunk and reported as truncated;
/// a file that is not MCAP at all is an error.
pub fn read_recording(path: &Path, wanted: &dyn Fn(Topic) -> bool) -> Result<ReadBack> {
    let bytes = read_mcap_bytes(path)?;
    let mut messages = Vec::new();
    let (counts, truncated) = visit_bytes(path, &bytes, wanted, &mut |topic, time, value| {
        messages.push((topic, time, value));
        Ok(())
    })?;
    Ok(ReadBack { messages, counts, truncated, metadata: capstan_metadata(&bytes) })
}

/// The `capstan` metadata record of a recording (the command's settings: mission, seeds,
/// pointer, verifier, map error, odometry, planner, robot, policy); empty if it has none. Written
/// when the file is created, so a recording cut short still has it.
pub fn recording_metadata(path: &Path) -> Result<BTreeMap<String, String>> {
    Ok(capstan_metadata(&read_mcap_bytes(path)?))
}

fn capstan_metadata(bytes: &[u8]) -> BTreeMap<String, String> {
    let Ok(records) = mcap::read::LinearReader::new_with_options(bytes, mcap::read::Options::IgnoreEndMagic.into())
    else {
        return BTreeMap::new();
    };
    for record in records {
        match record {
            Ok(mcap::records::Record::Metadata(m)) if m.name == "capstan" => return m.metadata,
            Ok(_) => {}
            Err(_) => break,
        }
    }
    BTreeMap::new()
}

/// The file's bytes, if it starts as an MCAP file does.
fn read_mcap_bytes(path: &Path) -> Result<Vec<u8>> {
    let bytes = std::fs::read(path).map_err(|e| AgentError::Recording(format!("{}: {e}", path.display())))?;
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(AgentError::Recording(format!(
            "{}: not an MCAP file (no MCAP magic at the start)",
            path.display()
        )));
    }
    Ok(bytes)
}

/// Message counts by topic name, and why the file ends early (if it does).
pub type Visited = (BTreeMap<String, u64>, Option<String>);

/// [`read_recording`] one message at a time: `visit` gets each wanted message (topic, publish
/// time in ns, JSON) in file order, without the whole recording held as JSON. An error from
/// `visit` stops the reading and is returned.
pub fn visit_recording(
    path: &Path,
    wanted: &dyn Fn(Topic) -> bool,
    visit: &mut dyn FnMut(Topic, u64, Value) -> Result<()>,
) -> Result<Visited> {
    visit_bytes(path, &read_mcap_bytes(path)?, wanted, visit)
}

fn visit_bytes(
    path: &Path,
    bytes: &[u8],
    wanted: &dyn Fn(Topic) -> bool,
    visit: &mut dyn FnMut(Topic, u64, Value) -> Result<()>,
) -> Result<Visited> {
    let stream = mcap::MessageStream::new_with_options(bytes, mcap::read::Options::IgnoreEndMagic.into())
        .map_err(|e| AgentError::Recording(format!("{}: not an MCAP file: {e}", path.display())))?;
    let mut counts = BTreeMap::new();
    let mut truncated = None;
    for message in stream {
        let message = match message {
            Ok(m) => m,
            Err(e) => {
                truncated = Some(e.to_string());
                break;
            }
        };
        *counts.entry(message.channel.topic.clone()).or_default() += 1;
        let Some(topic) = Topic::from_name(&message.channel.topic).filter(|t| wanted(*t)) else { continue };
        match serde_json::from_slice(&message.data) {
            Ok(value) => visit(topic, message.publish_time, value)?,
            Err(e) => {
                return Err(AgentError::Recording(format!(
                    "{}: a {} message is not JSON: {e}",
                    path.display(),
                    topic.name()
                )));
            }
        }
    }
    if truncated.is_none() && mcap::read::footer(bytes).is_err() {
        truncated = Some("the file ends before its summary (the run did not finish)".into());
    }
    Ok((counts, truncated))
}

/// Where a `--record FILE|DIR` option writes: the file itself if it ends in `.mcap`, else a
/// timestamped file in that folder.
pub fn recording_path(record: &Path, what: &str) -> PathBuf {
    if record.extension().is_some_and(|e| e == "mcap") { record.to_path_buf() } else { timestamped_path(record, what) }
}

/// A timestamped file name for a run in `dir`, with the process id against clashes:
/// `runs/2026-12-14T18-34-09Z-coffee-4242.mcap`.
pub fn timestamped_path(dir: &Path, what: &str) -> PathBuf {
    let secs = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs());
    let (days, rem) = (secs / 86_400, secs % 86_400);
    let (y, m, d) = civil_from_days(days);
    let name: String =
        what.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '_' { c } else { '-' }).collect();
    dir.join(format!(
        "{y:04}-{m:02}-{d:02}T{:02}-{:02}-{:02}Z-{name}-{}.mcap",
        rem / 3600,
        (rem / 60) % 60,
        rem % 60,
        std::process::id()
    ))
}

/// Days since 1970-01-01 to a (year, month, day) in the proleptic Gregorian calendar
/// (Howard Hinnant's algorithm).
fn civil_from_days(days: u64) -> (i64, u32, u32) {
    #[allow(clippy::cast_possible_wrap)]
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let y = yoe + era * 400 + i64::from(m <= 2);
    (y, m, d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dates_from_days() {
        assert_eq!(civil_from_days(0), (1970, 1, 1));
        // 2026-12-14 is day 20_801.
        assert_eq!(civil_from_days(20_801), (2026, 12, 14));
        assert_eq!(civil_from_days(11_016), (2000, 2, 29));
    }

    #[test]
    fn depth_in_millimetres_rounds_as_f32_round_does() {
        let reference = |z: f32| -> u16 {
            #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
            if z > 0.0 && z.is_finite() { (z * 1000.0).round().min(65535.0) as u16 } else { 0 }
        };
        let mut z = 1e-5f32;
        while z < 70.0 {
            assert_eq!(depth_to_mm(z), reference(z), "{z}");
            // Halves of a millimetre and their neighbours, then a coarse sweep.
            let half = (z * 1000.0).floor() / 1000.0 + 0.0005;
            for h in [f32::from_bits(half.to_bits() - 1), half, f32::from_bits(half.to_bits() + 1)] {
                assert_eq!(depth_to_mm(h), reference(h), "{h}");
            }
            z *= 1.000_7;
        }
        for z in [0.0, -1.0, f32::NAN, f32::INFINITY, 65.5349, 65.5355, 1e9] {
            assert_eq!(depth_to_mm(z), reference(z), "{z}");
        }
    }

    #[test]
    fn an_image_message_is_the_json_value_it_stands_for() {
        let png = png_bytes(3, 2, png::ColorType::Rgb, png::BitDepth::Eight, &[7; 18]);
        let b64 = base64::Engine::encode(&base64::engine::general_purpose::STANDARD, &png);
        let value = json!({"timestamp": stamp(12.25), "frame_id": "camera", "format": "png", "data": b64});
        assert_eq!(compressed_image_json(&png, 12.25).into_bytes(), serde_json::to_vec(&value).unwrap());
    }
}
