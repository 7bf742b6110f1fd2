//! PNG output of observation images.

use std::path::Path;

use anyhow::{Context, Result};
use capstan_robots::{DepthImage, Pixel, RgbImage, SegmentationImage};

fn write_png(
    path: &Path,
    width: u32,
    height: u32,
    color: png::ColorType,
    depth: png::BitDepth,
    data: &[u8],
) -> Result<()> {
    write_file(path, &capstan_agent::recording::png_bytes(width, height, color, depth, data))
}

fn write_file(path: &Path, bytes: &[u8]) -> Result<()> {
    std::fs::write(path, bytes).with_context(|| format!("cannot write {}", path.display()))
}

/// Writes an RGB image, with the anchor drawn as a ring and cross (red while tracking, blue once frozen).
pub fn write_rgb_with_anchor(path: &Path, rgb: &RgbImage, anchor: Option<Pixel>, frozen: bool) -> Result<()> {
    let mut img = rgb.clone();
    if let Some(a) = anchor {
        let color = if frozen { [40, 90, 255] } else { [255, 30, 30] };
        let (w, h) = (i64::from(img.width()), i64::from(img.height()));
        #[allow(clippy::cast_possible_truncation)]
        let (cu, cv) = (a.u.floor() as i64, a.v.floor() as i64);
        for dv in -7i64..=7 {
            for du in -7i64..=7 {
                let r2 = du * du + dv * dv;
                let on_ring = (20..=42).contains(&r2);
                let on_cross = (du == 0 || dv == 0) && r2 <= 9;
                let (u, v) = (cu + du, cv + dv);
                if (on_ring || on_cross) && u >= 0 && v >= 0 && u < w && v < h {
                    #[allow(clippy::cast_sign_loss, clippy::cast_possible_truncation)]
                    if let Some(px) = img.get_mut(u as u32, v as u32) {
                        px.copy_from_slice(&color);
                    }
                }
            }
        }
    }
    write_png(path, img.width(), img.height(), png::ColorType::Rgb, png::BitDepth::Eight, img.as_slice())
}

/// Writes depth twice: an 8-bit picture for people (near = bright, holes black) and a 16-bit
/// image in millimetres for tools.
pub fn write_depth(picture: &Path, millimetres: &Path, depth: &DepthImage) -> Result<()> {
    let d = depth.depth_m.as_slice();
    let (near, far) = (0.1f32, 1.2f32);
    #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
    let gray: Vec<u8> = d
        .iter()
        .map(|&z| {
            if z > 0.0 && z.is_finite() {
                (255.0 * (1.0 - ((z - near) / (far - near)).clamp(0.0, 1.0))) as u8
            } else {
                0
            }
        })
        .collect();
    let (w, h) = (depth.depth_m.width(), depth.depth_m.height());
    write_png(picture, w, h, png::ColorType::Grayscale, png::BitDepth::Eight, &gray)?;
    write_file(millimetres, &capstan_agent::recording::depth_png_mm(depth))
}

/// Writes a segmentation image with a fixed colour per id.
pub fn write_segmentation(path: &Path, seg: &SegmentationImage) -> Result<()> {
    let rgb: Vec<u8> = seg
        .as_slice()
        .iter()
        .flat_map(|&id| {
            if id == 0 {
                [0, 0, 0]
            } else {
                let h = u32::from(id).wrapping_mul(2_654_435_761);
                [(h >> 24) as u8 | 0x40, (h >> 16) as u8 | 0x40, (h >> 8) as u8 | 0x40]
            }
        })
        .collect();
    write_png(path, seg.width(), seg.height(), png::ColorType::Rgb, png::BitDepth::Eight, &rgb)
}
