//! The rerun live view: a [`RecordingTap`] that shows a run in a rerun viewer (spawned, or
//! reached at a URL) and/or saves it as an `.rrd` file.
//!
//! Entities, on the timeline `sim_time` (the recording's clock):
//! - `world`: z up; `world/base` and `world/camera` posed from `/tf`;
//! - `world/camera/image`: the pinhole (optical frame, x right, y down, z forward), the RGB image
//!   and the depth (metres); `world/camera/image/anchor`: the anchor's pixel;
//! - `world/camera/anchor`: the contact anchor in 3D (red while tracked, blue once frozen);
//!   `world/camera/command`: the end-effector command's translation as an arrow;
//! - `world/objects`, `world/contacts`: the simulator's objects after each call and where the
//!   fingers touch things (when the simulator's ground truth is recorded);
//! - `gripper/aperture`: the gripper as a time series;
//! - `log`: tool calls, results, verdicts, planner steps, episodes and stages as a text log.

use std::path::{Path, PathBuf};
use std::time::Duration;

use rerun::{RecordingStream, RecordingStreamBuilder};
use serde_json::Value;

use crate::recording::{RecordingTap, Topic, depth_to_mm};
use crate::{AgentError, Result};

/// Where a live view goes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Viewer {
    /// Start a rerun viewer (the `rerun` program must be on `PATH`), or use the one already
    /// listening on the default port.
    Spawn,
    /// A running viewer's gRPC proxy, for example `rerun+http://127.0.0.1:9876/proxy`.
    Connect(String),
}

impl Viewer {
    /// `spawn`, or a viewer's URL.
    pub fn parse(text: &str) -> Result<Self> {
        if text == "spawn" {
            Ok(Viewer::Spawn)
        } else if text.starts_with("rerun+http://")
            || text.starts_with("rerun+https://")
            || text.starts_with("rerun://")
        {
            Ok(Viewer::Connect(text.to_string()))
        } else {
            Err(AgentError::Recording(format!(
                "--rerun {text}: expected `spawn` or a viewer URL such as rerun+http://127.0.0.1:9876/proxy"
            )))
        }
    }
}

/// How long finishing waits for a viewer to take what is buffered.
const FLUSH_TIMEOUT: Duration = Duration::from_secs(10);

/// How long opening waits for a viewer to accept a connection.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(3);

/// Fails unless something accepts connections at the viewer URL's host and port: rerun's own
/// client would otherwise retry in the background and hold the run's data until the end.
fn check_listening(url: &str) -> Result<()> {
    use std::net::ToSocketAddrs;
    let rest = url.split_once("://").map_or(url, |(_, r)| r);
    let host_port = rest.split('/').next().unwrap_or(rest);
    let host_port = if host_port.contains(':') {
        host_port.to_string()
    } else {
        format!("{host_port}:{}", rerun::DEFAULT_SERVER_PORT)
    };
    let addrs: Vec<_> = host_port.to_socket_addrs().map_err(|e| rerun_error(format!("{url}: {e}")))?.collect();
    if addrs.iter().any(|a| std::net::TcpStream::connect_timeout(a, CONNECT_TIMEOUT).is_ok()) {
        Ok(())
    } else {
        Err(rerun_error(format!("no viewer is listening at {url} (start one with `rerun`, or use --rerun spawn)")))
    }
}

/// The rerun tap.
#[derive(Debug)]
pub struct RerunView {
    rec: RecordingStream,
    rrd: Option<PathBuf>,
    /// The last calibration logged (it is logged again only when it changes).
    pinhole: Option<[f64; 6]>,
    error: Option<String>,
}

fn rerun_error(e: impl std::fmt::Display) -> AgentError {
    AgentError::Recording(format!("rerun: {e}"))
}

impl RerunView {
    /// Opens a view named `what`: to a viewer, into an `.rrd` file, or both.
    pub fn open(what: &str, viewer: Option<&Viewer>, rrd: Option<&Path>) -> Result<Self> {
        let builder = RecordingStreamBuilder::new("capstan").recording_name(what);
        let mut sinks: Vec<Box<dyn rerun::sink::LogSink>> = Vec::new();
        if let Some(path) = rrd {
            if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir).map_err(|e| rerun_error(format!("{}: {e}", dir.display())))?;
            }
            let sink = rerun::sink::FileSink::new(path).map_err(|e| rerun_error(format!("{}: {e}", path.display())))?;
            sinks.push(Box::new(sink));
        }
        let url = match viewer {
            Some(Viewer::Spawn) => {
                let info = rerun::spawn(&rerun::SpawnOptions::default()).map_err(rerun_error)?;
                Some(format!("rerun+http://127.0.0.1:{}/proxy", info.port))
            }
            Some(Viewer::Connect(url)) => Some(url.clone()),
            None => None,
        };
        if let Some(url) = url {
            let uri =
                url.parse::<rerun::external::re_uri::ProxyUri>().map_err(|e| rerun_error(format!("{url}: {e}")))?;
            check_listening(&url)?;
            sinks.push(Box::new(rerun::sink::GrpcSink::new(uri)));
        }
        let rec = builder.set_sinks(sinks).map_err(rerun_error)?;
        rec.log_static("world", &rerun::ViewCoordinates::RIGHT_HAND_Z_UP()).map_err(rerun_error)?;
        Ok(Self { rec, rrd: rrd.map(Path::to_path_buf), pinhole: None, error: None })
    }

    /// The `.rrd` file being written, if any.
    pub fn rrd(&self) -> Option<&Path> {
        self.rrd.as_deref()
    }

    fn keep(&mut self, r: std::result::Result<(), rerun::RecordingStreamError>) {
        if let (Err(e), None) = (r, &self.error) {
            self.error = Some(format!("rerun: {e}"));
        }
    }

    fn text(&mut self, topic: Topic, message: &Value, warn: bool) {
        let level = if warn { rerun::TextLogLevel::WARN } else { rerun::TextLogLevel::INFO };
        let text = format!("{} {}", topic.name(), message);
        let r = self.rec.log("log", &rerun::TextLog::new(text).with_level(level));
        self.keep(r);
    }
}

/// An `{x, y, z}` object as f32s.
fn xyz(v: &Value) -> Option<[f32; 3]> {
    #[allow(clippy::cast_possible_truncation)]
    let get = |k: &str| v[k].as_f64().map(|x| x as f32);
    Some([get("x")?, get("y")?, get("z")?])
}

impl RecordingTap for RerunView {
    fn message(&mut self, topic: Topic, time_s: f64, m: &Value) {
        self.rec.set_duration_secs("sim_time", time_s);
        match topic {
            Topic::Calibration => {
                let k = &m["K"];
                let (Some(fx), Some(cx), Some(fy), Some(cy), Some(w), Some(h)) = (
                    k[0].as_f64(),
                    k[2].as_f64(),
                    k[4].as_f64(),
                    k[5].as_f64(),
                    m["width"].as_f64(),
                    m["height"].as_f64(),
                ) else {
                    return;
                };
                let key = [fx, fy, cx, cy, w, h];
                if self.pinhole == Some(key) {
                    return;
                }
                self.pinhole = Some(key);
                #[allow(clippy::cast_possible_truncation)]
                let pinhole =
                    rerun::Pinhole::from_focal_length_and_resolution([fx as f32, fy as f32], [w as f32, h as f32])
                        .with_principal_point([cx as f32, cy as f32]);
                let r = self.rec.log("world/camera/image", &pinhole);
                self.keep(r);
            }
            Topic::Transform => {
                let (Some(t), Some(q)) = (xyz(&m["translation"]), xyz(&m["rotation"])) else { return };
                #[allow(clippy::cast_possible_truncation)]
                let w = m["rotation"]["w"].as_f64().unwrap_or(1.0) as f32;
                let child = m["child_frame_id"].as_str().unwrap_or("camera");
                let entity = if child == "base" { "world/base" } else { "world/camera" };
                let rotation = rerun::Quaternion::from_xyzw([q[0], q[1], q[2], w]);
                let r = self.rec.log(entity, &rerun::Transform3D::from_translation_rotation(t, rotation));
                self.keep(r);
            }
            Topic::Anchor => {
                let Some(p) = xyz(&m["point_m"]) else { return };
                let colour = if m["frozen"] == true {
                    rerun::Color::from_rgb(40, 90, 255)
                } else {
                    rerun::Color::from_rgb(255, 40, 40)
                };
                let r = self
                    .rec
                    .log("world/camera/anchor", &rerun::Points3D::new([p]).with_colors([colour]).with_radii([0.01]));
                self.keep(r);
                #[allow(clippy::cast_possible_truncation)]
                let pixel = m["pixel"]["u"].as_f64().zip(m["pixel"]["v"].as_f64()).map(|(u, v)| [u as f32, v as f32]);
                let r = match pixel {
                    Some(px) => self.rec.log(
                        "world/camera/image/anchor",
                        &rerun::Points2D::new([px]).with_colors([colour]).with_radii([3.0]),
                    ),
                    None => self.rec.log("world/camera/image/anchor", &rerun::Clear::flat()),
                };
                self.keep(r);
            }
            Topic::Command => {
                let Some(d) = xyz(&m["translation_m"]) else { return };
                let r = self.rec.log("world/camera/command", &rerun::Arrows3D::from_vectors([d]));
                self.keep(r);
            }
            Topic::Gripper => {
                if let Some(a) = m["aperture"].as_f64() {
                    let r = self.rec.log("gripper/aperture", &rerun::Scalars::single(a));
                    self.keep(r);
                }
            }
            Topic::GroundTruth if m["kind"] == "finger_contacts" => {
                let points: Vec<[f32; 3]> =
                    m["contacts"].as_array().into_iter().flatten().filter_map(|c| xyz(&c["point_m"])).collect();
                let r = self.rec.log("world/contacts", &rerun::Points3D::new(points).with_radii([0.004]));
                self.keep(r);
            }
            Topic::GroundTruth => {
                let objects = m["objects"].as_array().cloned().unwrap_or_default();
                let (mut centres, mut labels) = (Vec::new(), Vec::new());
                for o in &objects {
                    #[allow(clippy::cast_possible_truncation)]
                    let p = o["position_m"].as_array().and_then(|a| {
                        let g = |i: usize| a.get(i).and_then(Value::as_f64).map(|x| x as f32);
                        Some([g(0)?, g(1)?, g(2)?])
                    });
                    if let Some(p) = p {
                        centres.push(p);
                        labels.push(o["name"].as_str().unwrap_or("?").to_string());
                    }
                }
                let r = self
                    .rec
                    .log("world/objects", &rerun::Points3D::new(centres).with_labels(labels).with_radii([0.02]));
                self.keep(r);
                self.text(topic, m, false);
            }
            Topic::ToolResult => {
                let failed = m["success"] == false;
                self.text(topic, m, failed);
            }
            Topic::Verdict => {
                let wrong = m["wrong"] == true;
                self.text(topic, m, wrong);
            }
            Topic::ToolCall | Topic::Planner | Topic::Episode | Topic::Stage | Topic::Model | Topic::Summary => {
                self.text(topic, m, false);
            }
            // The frames themselves come through `frame`.
            Topic::Image | Topic::Depth => {}
        }
    }

    fn frame(&mut self, time_s: f64, width: u32, height: u32, rgb: &[u8], depth_m: &[f32]) {
        self.rec.set_duration_secs("sim_time", time_s);
        let r = self.rec.log("world/camera/image", &rerun::Image::from_rgb24(rgb.to_vec(), [width, height]));
        self.keep(r);
        // Millimetres in 16 bits: half the size of metres in f32, and what the MCAP file holds.
        let mm: Vec<u8> = depth_m.iter().map(|&z| depth_to_mm(z)).flat_map(u16::to_le_bytes).collect();
        let depth = rerun::DepthImage::from_gray16(mm, [width, height]).with_meter(1000.0);
        let r = self.rec.log("world/camera/image/depth", &depth);
        self.keep(r);
    }

    fn finish(&mut self) -> std::result::Result<(), String> {
        match self.rec.flush_with_timeout(FLUSH_TIMEOUT) {
            // Closing the stream writes the `.rrd` file's footer.
            Ok(()) => self.rec.disconnect(),
            Err(e) => {
                self.error.get_or_insert(format!("rerun: {e}"));
                // A viewer that went away leaves rerun's sending thread blocked, and closing
                // or dropping the stream would wait for it for ever: the stream is left for
                // the end of the process instead.
                std::mem::forget(self.rec.clone());
            }
        }
        self.error.take().map_or(Ok(()), Err)
    }
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use serde_json::json;

    use super::*;

    /// Rows per entity path in an `.rrd` file, decoded with rerun's own decoder.
    fn rows_by_entity(path: &Path) -> BTreeMap<String, usize> {
        use rerun::external::re_log_encoding::DecoderApp;
        let file = std::io::BufReader::new(std::fs::File::open(path).unwrap());
        let mut rows = BTreeMap::new();
        for msg in DecoderApp::decode_lazy(file) {
            if let rerun::log::LogMsg::ArrowMsg(_, arrow) = msg.unwrap() {
                let chunk = rerun::log::Chunk::from_arrow_msg(&arrow).unwrap();
                *rows.entry(chunk.entity_path().to_string()).or_default() += chunk.num_rows();
            }
        }
        rows
    }

    #[test]
    fn a_step_shows_up_on_its_entities_in_the_rrd() {
        let dir = std::env::temp_dir().join(format!("capstan-live-view-{}", std::process::id()));
        let path = dir.join("view.rrd");
        let mut view = RerunView::open("test", None, Some(&path)).unwrap();
        for step in 0..3u8 {
            let t = f64::from(step) * 0.1;
            let (w, h) = (8, 6);
            view.frame(t, w, h, &[step; 8 * 6 * 3], &[0.5; 8 * 6]);
            let k = json!({"width": w, "height": h, "K": [6.0, 0.0, 4.0, 0.0, 6.0, 3.0, 0.0, 0.0, 1.0]});
            view.message(Topic::Calibration, t, &k);
            let pose = json!({"child_frame_id": "camera", "translation": {"x": 0.1, "y": 0.0, "z": 1.0},
                              "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}});
            view.message(Topic::Transform, t, &pose);
            let anchor =
                json!({"point_m": {"x": 0.0, "y": 0.04, "z": 0.3}, "pixel": {"u": 4.0, "v": 3.5}, "frozen": step == 2});
            view.message(Topic::Anchor, t, &anchor);
            view.message(Topic::Command, t, &json!({"translation_m": {"x": 0.0, "y": 0.0, "z": 0.01}}));
            view.message(Topic::Gripper, t, &json!({"aperture": 1.0 - f64::from(step) * 0.3}));
        }
        view.message(Topic::ToolResult, 0.3, &json!({"tool": "pick", "success": false}));
        view.finish().unwrap();
        let rows = rows_by_entity(&path);
        for (entity, n) in [
            ("/world/camera/image", 3 + 1),
            ("/world/camera/image/depth", 3),
            ("/world/camera", 3),
            ("/world/camera/anchor", 3),
            ("/world/camera/image/anchor", 3),
            ("/world/camera/command", 3),
            ("/gripper/aperture", 3),
            ("/log", 1),
        ] {
            assert_eq!(rows.get(entity), Some(&n), "{entity} in {rows:?}");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_viewer_is_spawn_or_a_rerun_url() {
        assert_eq!(Viewer::parse("spawn").unwrap(), Viewer::Spawn);
        let url = "rerun+http://127.0.0.1:9876/proxy";
        assert_eq!(Viewer::parse(url).unwrap(), Viewer::Connect(url.into()));
        assert!(Viewer::parse("http://127.0.0.1:9876").is_err());
    }
}
