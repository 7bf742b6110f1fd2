//! The bridge's wire format, version 1: what a robot server and its clients exchange, in any
//! language (see `docs/BRIDGE.md`). It needs no zenoh: a driver can be tested against these
//! functions alone.
//!
//! Every message is one frame:
//!
//! ```text
//! "CAPB" | u16 LE version | u32 LE header length H | H bytes of JSON header | blobs
//! ```
//!
//! The header's `blobs` lists the binary parts that follow, in order, each with its name,
//! encoding and byte length (images travel as blobs, never inside the JSON).

use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use crate::camera::{CameraIntrinsics, DepthConvention};
use crate::command::EndEffectorCommand;
use crate::image::{DepthImage, Image};
use crate::observation::Observation;
use crate::{Error, Result};

/// The frame's magic bytes.
pub const MAGIC: &[u8; 4] = b"CAPB";
/// The protocol version this build speaks.
pub const VERSION: u16 = 1;
/// Largest header accepted, bytes.
const MAX_HEADER_BYTES: usize = 1 << 20;

/// How camera images travel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ImageEncoding {
    /// Colour as PNG (lossless), depth and segmentation raw: the same numbers as in process.
    #[default]
    Png,
    /// Everything raw: colour 8-bit RGB, depth f32 little-endian metres, segmentation u16 LE.
    Raw,
    /// Colour as PNG, depth as 16-bit PNG millimetres: smaller, depth rounded to 1 mm.
    PngDepthMm,
}

/// A binary part of a frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BlobInfo {
    /// What it is ("rgb", "depth", "segmentation").
    pub name: String,
    /// How it is encoded ("png", "rgb8", "f32le", "png16_mm", "u16le").
    pub encoding: String,
    /// Its length, bytes.
    pub bytes: usize,
}

/// A decoded frame: the JSON header and the blobs it lists.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// The header.
    pub header: Value,
    /// The blobs, in order, with their descriptions.
    pub blobs: Vec<(BlobInfo, Vec<u8>)>,
}

impl Frame {
    /// A frame of `header` and no blobs.
    pub fn new(header: Value) -> Self {
        Self { header, blobs: Vec::new() }
    }

    /// Adds a blob.
    pub fn with_blob(mut self, name: &str, encoding: &str, data: Vec<u8>) -> Self {
        self.blobs.push((BlobInfo { name: name.into(), encoding: encoding.into(), bytes: data.len() }, data));
        self
    }

    /// The blob named `name`.
    pub fn blob(&self, name: &str) -> Option<(&BlobInfo, &[u8])> {
        self.blobs.iter().find(|(b, _)| b.name == name).map(|(b, d)| (b, d.as_slice()))
    }

    /// The frame's bytes.
    pub fn encode(&self) -> Vec<u8> {
        let mut header = self.header.clone();
        header["blobs"] = json!(self.blobs.iter().map(|(b, _)| b).collect::<Vec<_>>());
        let text = header.to_string();
        let mut out = Vec::with_capacity(10 + text.len() + self.blobs.iter().map(|(b, _)| b.bytes).sum::<usize>());
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&VERSION.to_le_bytes());
        #[allow(clippy::cast_possible_truncation)]
        out.extend_from_slice(&(text.len() as u32).to_le_bytes());
        out.extend_from_slice(text.as_bytes());
        for (_, data) in &self.blobs {
            out.extend_from_slice(data);
        }
        out
    }

    /// Reads a frame; anything malformed is [`Error::Protocol`], never a panic.
    pub fn decode(bytes: &[u8]) -> Result<Self> {
        let bad = |why: String| Error::Protocol(why);
        if bytes.len() < 10 || &bytes[..4] != MAGIC {
            return Err(bad("not a capstan bridge frame (no CAPB magic)".into()));
        }
        let version = u16::from_le_bytes([bytes[4], bytes[5]]);
        if version != VERSION {
            return Err(bad(format!("protocol version {version}; this build speaks {VERSION}")));
        }
        let length = u32::from_le_bytes([bytes[6], bytes[7], bytes[8], bytes[9]]) as usize;
        if length > MAX_HEADER_BYTES || 10 + length > bytes.len() {
            return Err(bad(format!("header of {length} bytes does not fit a frame of {}", bytes.len())));
        }
        let header: Value =
            serde_json::from_slice(&bytes[10..10 + length]).map_err(|e| bad(format!("header is not JSON: {e}")))?;
        if !header.is_object() {
            return Err(bad("header is not a JSON object".into()));
        }
        let infos: Vec<BlobInfo> = match header.get("blobs") {
            None => Vec::new(),
            Some(b) => serde_json::from_value(b.clone()).map_err(|e| bad(format!("bad blob list: {e}")))?,
        };
        let mut at = 10 + length;
        let mut blobs = Vec::with_capacity(infos.len());
        for info in infos {
            let end = at.checked_add(info.bytes).filter(|e| *e <= bytes.len()).ok_or_else(|| {
                bad(format!("blob {:?} of {} bytes runs past the frame's end", info.name, info.bytes))
            })?;
            blobs.push((info, bytes[at..end].to_vec()));
            at = end;
        }
        if at != bytes.len() {
            return Err(bad(format!("{} bytes after the last blob", bytes.len() - at)));
        }
        Ok(Self { header, blobs })
    }
}

/// A pose on the wire: translation in metres and a unit quaternion, x y z w.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseMsg {
    /// Translation, m.
    pub translation_m: [f64; 3],
    /// Rotation quaternion `[x, y, z, w]`.
    pub rotation_xyzw: [f64; 4],
}

impl PoseMsg {
    /// The pose of an isometry.
    pub fn from_isometry(p: &nalgebra::Isometry3<f64>) -> Self {
        let t = p.translation.vector;
        let q = p.rotation.quaternion();
        Self { translation_m: [t.x, t.y, t.z], rotation_xyzw: [q.i, q.j, q.k, q.w] }
    }

    /// The isometry. A quaternion more than 1e-6 from unit length is refused; one within it is
    /// taken as it is.
    pub fn to_isometry(&self) -> Result<nalgebra::Isometry3<f64>> {
        let [x, y, z, w] = self.rotation_xyzw;
        let q = nalgebra::Quaternion::new(w, x, y, z);
        if !(q.norm() - 1.0).abs().lt(&1e-6) || self.translation_m.iter().any(|v| !v.is_finite()) {
            return Err(Error::Protocol(format!("not a pose: {self:?}")));
        }
        let [tx, ty, tz] = self.translation_m;
        // Taken as it is, not normalised: poses then cross the bridge bit for bit, as they are in
        // process, where quaternions from the f32 physics carry rounding of this order.
        let rotation = nalgebra::UnitQuaternion::new_unchecked(q);
        Ok(nalgebra::Isometry3::from_parts(nalgebra::Translation3::new(tx, ty, tz), rotation))
    }
}

/// What a client asks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "op", rename_all = "snake_case")]
pub enum Request {
    /// The current observation.
    Observe {
        /// How its images should travel.
        #[serde(default)]
        images: ImageEncoding,
    },
    /// Move the camera by a relative pose and set the gripper (one CAP step).
    Command {
        /// The target camera pose in the current camera frame.
        camera_from_target_camera: PoseMsg,
        /// Absolute gripper command, 0 = closed, 1 = open.
        gripper: f64,
    },
    /// Set the gripper only.
    Gripper {
        /// Absolute gripper command, 0 = closed, 1 = open.
        aperture: f64,
    },
    /// Go to the home pose.
    Home,
    /// Stop moving now.
    Stop,
    /// The server's state (e-stop, hold, counters).
    State,
    /// Press the e-stop: every motion is refused until `release`.
    Estop,
    /// Release the e-stop.
    Release,
    /// Set the camera pose (world frame) that `home` returns to. Refused as `unreachable` when
    /// the arm cannot reach it from where the base stands; the result is the pose homing now goes
    /// to (a mobile manipulator's request, for missions).
    SetStartPose {
        /// The camera pose in the world frame.
        world_from_camera: PoseMsg,
    },
    /// The camera pose `home` returns to now.
    StartPose,
    /// One control step of base motion (about 0.27 s): drive `forward_m` along the heading while
    /// turning by `turn_rad`; the arm keeps its joints.
    Base {
        /// Distance along the heading, m.
        forward_m: f64,
        /// Turn about the vertical, rad (counter-clockwise seen from above).
        turn_rad: f64,
    },
    /// Where the base stands: its frame in the world (x forward, z up).
    BasePose,
    /// The client is done moving the robot for now (it plans, points or judges next): the robot
    /// is at rest until the next motion request, and the watchdog and the client-lost hold stand
    /// down until then.
    Rest,
    /// A backend's own request (a simulator's episode reset or ground truth).
    Ext {
        /// Its name.
        name: String,
        /// Its arguments.
        #[serde(default)]
        body: Value,
    },
}

impl Request {
    /// The request as a frame with id `id`.
    pub fn to_frame(&self, id: u64) -> Frame {
        let mut header = serde_json::to_value(self).unwrap_or_else(|_| json!({}));
        header["id"] = id.into();
        Frame::new(header)
    }

    /// The request in a frame, and its id.
    pub fn from_frame(frame: &Frame) -> Result<(u64, Self)> {
        let id = frame.header["id"].as_u64().ok_or_else(|| Error::Protocol("request without an id".into()))?;
        let mut header = frame.header.clone();
        if let Some(h) = header.as_object_mut() {
            h.remove("id");
            h.remove("blobs");
        }
        let request = serde_json::from_value(header).map_err(|e| Error::Protocol(format!("bad request: {e}")))?;
        Ok((id, request))
    }

    /// Whether it moves the robot (and so is refused under an e-stop).
    pub fn moves(&self) -> bool {
        matches!(self, Request::Command { .. } | Request::Gripper { .. } | Request::Base { .. } | Request::Home)
    }

    /// Whether it moves the robot from where it is held (refused while held; homing lifts a hold).
    pub fn moves_on(&self) -> bool {
        self.moves() && !matches!(self, Request::Home)
    }
}

/// Why a request failed, as a client can branch on it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ErrorKind {
    /// The frame or request could not be read.
    Malformed,
    /// The e-stop is pressed, or the robot is held; home it (after releasing the e-stop).
    Stopped,
    /// The command breaks a limit.
    InvalidCommand,
    /// The arm cannot reach the commanded pose.
    Unreachable,
    /// The backend has no such extension request.
    Unsupported,
    /// The robot or simulator failed.
    Backend,
}

/// An error reply's header for request `id`.
pub fn error_frame(id: u64, kind: ErrorKind, message: &str) -> Frame {
    Frame::new(json!({"id": id, "ok": false, "error": {"kind": kind, "message": message}}))
}

/// The error reply for request `id` that failed with `e`: its kind and message, and for an
/// unreachable pose the IK's remaining errors (`position_error_m`, `rotation_error_rad`) or the
/// singularity (`min_singular_value`), so that a client gets the same typed error as in process.
pub fn error_reply(id: u64, e: &Error) -> Frame {
    let mut frame = error_frame(id, error_kind(e), &e.to_string());
    match e {
        Error::Unreachable { position_error_m, rotation_error_rad } => {
            frame.header["error"]["position_error_m"] = json!(position_error_m);
            frame.header["error"]["rotation_error_rad"] = json!(rotation_error_rad);
        }
        Error::Singular { min_singular_value } => {
            frame.header["error"]["min_singular_value"] = json!(min_singular_value);
        }
        _ => {}
    }
    frame
}

/// The error kind of a robot error.
pub fn error_kind(e: &Error) -> ErrorKind {
    match e {
        Error::Stopped => ErrorKind::Stopped,
        Error::InvalidCommand { .. } => ErrorKind::InvalidCommand,
        Error::Unreachable { .. } | Error::Singular { .. } => ErrorKind::Unreachable,
        Error::Protocol(_) => ErrorKind::Malformed,
        _ => ErrorKind::Backend,
    }
}

/// The robot error a reply's error stands for.
pub fn error_from_reply(header: &Value) -> Error {
    let message = header["error"]["message"].as_str().unwrap_or("the robot server gave no reason").to_string();
    match serde_json::from_value::<ErrorKind>(header["error"]["kind"].clone()) {
        Ok(ErrorKind::Stopped) => Error::Stopped,
        Ok(ErrorKind::InvalidCommand) => Error::InvalidCommand { reason: message },
        Ok(ErrorKind::Unreachable) => {
            let detail = |k: &str| header["error"][k].as_f64();
            match (detail("position_error_m"), detail("rotation_error_rad"), detail("min_singular_value")) {
                (Some(position_error_m), Some(rotation_error_rad), _) => {
                    Error::Unreachable { position_error_m, rotation_error_rad }
                }
                (_, _, Some(min_singular_value)) => Error::Singular { min_singular_value },
                _ => Error::Backend(format!("unreachable: {message}")),
            }
        }
        Ok(ErrorKind::Malformed) => Error::Protocol(format!("the server could not read the request: {message}")),
        _ => Error::Backend(message),
    }
}

fn rgb_blob(o: &Observation, images: ImageEncoding) -> (&'static str, Vec<u8>) {
    match images {
        ImageEncoding::Raw => ("rgb8", o.rgb.as_slice().to_vec()),
        ImageEncoding::Png | ImageEncoding::PngDepthMm => ("png", crate::image::rgb_png(&o.rgb)),
    }
}

fn depth_blob(o: &Observation, images: ImageEncoding) -> (&'static str, Vec<u8>) {
    let d = &o.depth.depth_m;
    match images {
        ImageEncoding::PngDepthMm => {
            let mm: Vec<u8> = d
                .as_slice()
                .iter()
                .flat_map(|z| {
                    #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
                    let v = if *z > 0.0 && z.is_finite() { (z * 1000.0).round().min(65535.0) as u16 } else { 0 };
                    v.to_be_bytes()
                })
                .collect();
            (
                "png16_mm",
                crate::image::png_bytes(d.width(), d.height(), png::ColorType::Grayscale, png::BitDepth::Sixteen, &mm),
            )
        }
        _ => ("f32le", d.as_slice().iter().flat_map(|z| z.to_le_bytes()).collect()),
    }
}

/// An observation as a reply (or a published frame) for request `id`.
pub fn observation_frame(id: u64, o: &Observation, images: ImageEncoding) -> Frame {
    let header = json!({
        "id": id, "ok": true, "kind": "observation",
        "intrinsics": o.intrinsics, "depth_convention": o.depth.convention,
        "world_from_camera": PoseMsg::from_isometry(&o.world_from_camera),
        "gripper_aperture": o.gripper_aperture, "timestamp_s": o.timestamp_s,
    });
    let (rgb_encoding, rgb) = rgb_blob(o, images);
    let (depth_encoding, depth) = depth_blob(o, images);
    Frame::new(header).with_blob("rgb", rgb_encoding, rgb).with_blob("depth", depth_encoding, depth)
}

fn decode_png(data: &[u8]) -> Result<(png::OutputInfo, Vec<u8>)> {
    let bad = |e: String| Error::Protocol(format!("bad PNG: {e}"));
    let mut reader = png::Decoder::new(std::io::Cursor::new(data)).read_info().map_err(|e| bad(e.to_string()))?;
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).map_err(|e| bad(e.to_string()))?;
    buf.truncate(info.buffer_size());
    Ok((info, buf))
}

/// The observation in a frame (a reply to `observe`, or a published one).
pub fn observation_from_frame(frame: &Frame) -> Result<Observation> {
    let h = &frame.header;
    let field = |name: &str| -> Result<Value> {
        h.get(name).cloned().ok_or_else(|| Error::Protocol(format!("observation without {name:?}")))
    };
    let intrinsics: CameraIntrinsics =
        serde_json::from_value(field("intrinsics")?).map_err(|e| Error::Protocol(format!("bad intrinsics: {e}")))?;
    let convention: DepthConvention = serde_json::from_value(field("depth_convention")?)
        .map_err(|e| Error::Protocol(format!("bad depth convention: {e}")))?;
    let pose: PoseMsg = serde_json::from_value(field("world_from_camera")?)
        .map_err(|e| Error::Protocol(format!("bad camera pose: {e}")))?;
    let number = |name: &str| h[name].as_f64().ok_or_else(|| Error::Protocol(format!("observation without {name:?}")));
    let (w, hgt) = (intrinsics.width, intrinsics.height);
    let pixels = w as usize * hgt as usize;
    let (rgb_info, rgb_data) = frame.blob("rgb").ok_or_else(|| Error::Protocol("observation without rgb".into()))?;
    let rgb = match rgb_info.encoding.as_str() {
        "rgb8" => rgb_data.to_vec(),
        "png" => {
            let (info, data) = decode_png(rgb_data)?;
            if info.color_type != png::ColorType::Rgb || info.width != w || info.height != hgt {
                return Err(Error::Protocol(format!(
                    "rgb PNG is {:?} {}x{}, not RGB {w}x{hgt}",
                    info.color_type, info.width, info.height
                )));
            }
            data
        }
        other => return Err(Error::Protocol(format!("unknown rgb encoding {other:?}"))),
    };
    let (depth_info, depth_data) =
        frame.blob("depth").ok_or_else(|| Error::Protocol("observation without depth".into()))?;
    let depth: Vec<f32> = match depth_info.encoding.as_str() {
        "f32le" => depth_data.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect(),
        "png16_mm" => {
            let (_, data) = decode_png(depth_data)?;
            data.chunks_exact(2).map(|c| f32::from(u16::from_be_bytes([c[0], c[1]])) / 1000.0).collect()
        }
        other => return Err(Error::Protocol(format!("unknown depth encoding {other:?}"))),
    };
    if rgb.len() != pixels * 3 || depth.len() != pixels {
        return Err(Error::Protocol(format!("images do not match the {w}x{hgt} intrinsics")));
    }
    Ok(Observation::new(
        Image::from_vec(w, hgt, rgb)?,
        DepthImage { depth_m: Image::from_vec(w, hgt, depth)?, convention },
        intrinsics,
        pose.to_isometry()?,
        number("gripper_aperture")?,
        number("timestamp_s")?,
    ))
}

/// The command of a `command` request.
pub fn command_of(camera_from_target_camera: &PoseMsg, gripper: f64) -> Result<EndEffectorCommand> {
    Ok(EndEffectorCommand { camera_from_target_camera: camera_from_target_camera.to_isometry()?, gripper })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, Vector3};

    fn observation() -> Observation {
        let (w, h) = (5, 3);
        let rgb = Image::from_vec(w, h, (0..w * h * 3).map(|i| (i * 7 % 256) as u8).collect()).unwrap();
        let depth = Image::from_vec(w, h, (0..w * h).map(|i| 0.3 + i as f32 * 0.0123).collect()).unwrap();
        Observation::new(
            rgb,
            DepthImage { depth_m: depth, convention: DepthConvention::ZDepth },
            CameraIntrinsics::iphone_resized(w, h),
            Isometry3::new(Vector3::new(0.1, -0.2, 0.9), Vector3::new(0.3, 0.1, -0.7)),
            0.42,
            12.25,
        )
    }

    #[test]
    fn observations_travel_exactly_in_png_and_raw() {
        let o = observation();
        for images in [ImageEncoding::Png, ImageEncoding::Raw] {
            let bytes = observation_frame(7, &o, images).encode();
            let back = observation_from_frame(&Frame::decode(&bytes).unwrap()).unwrap();
            assert_eq!(back.rgb, o.rgb, "{images:?}");
            assert_eq!(back.depth, o.depth, "{images:?}");
            assert_eq!(back.world_from_camera, o.world_from_camera);
            assert_eq!((back.gripper_aperture, back.timestamp_s), (0.42, 12.25));
            assert_eq!(back, o);
        }
        // Millimetre depth is within half a millimetre.
        let bytes = observation_frame(7, &o, ImageEncoding::PngDepthMm).encode();
        let back = observation_from_frame(&Frame::decode(&bytes).unwrap()).unwrap();
        let worst = back
            .depth
            .depth_m
            .as_slice()
            .iter()
            .zip(o.depth.depth_m.as_slice())
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f32::max);
        assert!(worst <= 0.0005 + 1e-6, "{worst}");
    }

    #[test]
    fn requests_round_trip_and_garbage_is_a_protocol_error() {
        let pose = PoseMsg::from_isometry(&Isometry3::translation(0.01, 0.0, 0.02));
        for r in [
            Request::Observe { images: ImageEncoding::Raw },
            Request::Command { camera_from_target_camera: pose, gripper: 0.5 },
            Request::Home,
            Request::Ext { name: "reset".into(), body: json!({"seed": 3}) },
        ] {
            let bytes = r.to_frame(99).encode();
            assert_eq!(Request::from_frame(&Frame::decode(&bytes).unwrap()).unwrap(), (99, r));
        }
        let good = Request::Home.to_frame(1).encode();
        let mut wrong_version = good.clone();
        wrong_version[4] = 9;
        let mut long_blob = Frame::new(json!({"id": 1, "op": "home"})).with_blob("x", "raw", vec![1, 2]).encode();
        long_blob.truncate(long_blob.len() - 1);
        let cases: Vec<Vec<u8>> = vec![
            Vec::new(),
            b"hello".to_vec(),
            b"CAPB\x01\x00\xff\xff\xff\xff".to_vec(),
            wrong_version,
            long_blob,
            [&good[..], b"trailing"].concat(),
            [&b"CAPB\x01\x00\x02\x00\x00\x00"[..], b"[]"].concat(),
        ];
        for bytes in cases {
            assert!(matches!(Frame::decode(&bytes), Err(Error::Protocol(_))), "{bytes:?}");
        }
        for header in [json!({"op": "home"}), json!({"id": 1, "op": "fly"}), json!({"id": 1, "op": "gripper"})] {
            assert!(Request::from_frame(&Frame::new(header.clone())).is_err(), "{header}");
        }
        let not_unit = PoseMsg { translation_m: [0.0; 3], rotation_xyzw: [0.0, 0.0, 0.0, 2.0] };
        assert!(not_unit.to_isometry().is_err());
    }
}
