//! The window file of `capstan policy predict`: one policy step's frames given as files, so that
//! any implementation can be compared with capstan's from outside.
//!
//! ```json
//! { "frames": [ { "image": "f0.png", "anchor_cap": [0.01, 0.42, 0.08] },
//!               { "image": "f1.png", "anchor_cap": [0.01, 0.40, 0.07] },
//!               { "image": "f2.png", "anchor_cap": [0.00, 0.38, 0.07] } ] }
//! ```
//!
//! Frames are oldest first; one or two are padded by repeating the first, more than the window
//! keep the newest. `image` is an 8-bit RGB or RGBA PNG, relative to the JSON file; `anchor_cap`
//! is the contact anchor in CAP's frame (x left, y forward, z down), metres.

use std::path::Path;

use capstan_robots::RgbImage;
use serde::Deserialize;

use crate::{LearnedError, Result};

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct FrameEntry {
    image: String,
    anchor_cap: [f32; 3],
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct WindowFile {
    frames: Vec<FrameEntry>,
}

/// Reads an 8-bit RGB or RGBA PNG (alpha dropped).
pub fn read_rgb_png(path: &Path) -> Result<RgbImage> {
    let bad = |reason: String| LearnedError::Input(format!("{}: {reason}", path.display()));
    let bytes = std::fs::read(path).map_err(|e| bad(e.to_string()))?;
    let mut reader = png::Decoder::new(std::io::Cursor::new(bytes)).read_info().map_err(|e| bad(e.to_string()))?;
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).map_err(|e| bad(e.to_string()))?;
    buf.truncate(info.buffer_size());
    if info.bit_depth != png::BitDepth::Eight {
        return Err(bad(format!("{:?}-bit PNG; expected 8-bit", info.bit_depth)));
    }
    let rgb = match info.color_type {
        png::ColorType::Rgb => buf,
        png::ColorType::Rgba => buf.chunks_exact(4).flat_map(|p| [p[0], p[1], p[2]]).collect(),
        other => return Err(bad(format!("{other:?} PNG; expected RGB or RGBA"))),
    };
    RgbImage::from_vec(info.width, info.height, rgb).map_err(|e| bad(e.to_string()))
}

/// The frames and anchors of a window file, oldest first.
pub fn read_window_file(path: &Path) -> Result<Vec<(RgbImage, [f32; 3])>> {
    let text = std::fs::read_to_string(path).map_err(|e| LearnedError::Input(format!("{}: {e}", path.display())))?;
    let file: WindowFile = serde_json::from_str(&text)
        .map_err(|e| LearnedError::Input(format!("{}: not a window file ({e})", path.display())))?;
    if file.frames.is_empty() {
        return Err(LearnedError::Input(format!("{}: no frames", path.display())));
    }
    let dir = path.parent().unwrap_or(Path::new("."));
    file.frames
        .iter()
        .map(|f| {
            if f.anchor_cap.iter().any(|v| !v.is_finite()) {
                return Err(LearnedError::Input(format!("{}: a non-finite anchor", path.display())));
            }
            Ok((read_rgb_png(&dir.join(&f.image))?, f.anchor_cap))
        })
        .collect()
}
