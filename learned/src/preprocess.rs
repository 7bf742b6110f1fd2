//! The authors' eval transform: RGB in [0, 1], squashed to a square bilinearly without
//! antialiasing (PyTorch's `interpolate(..., align_corners=False, antialias=False)`), then ImageNet
//! mean and standard deviation.

use capstan_robots::RgbImage;

use crate::{LearnedError, Result};

/// ImageNet channel means.
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// ImageNet channel standard deviations.
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// A normalised square image, height x width x channel (NHWC without the batch).
#[derive(Debug, Clone, PartialEq)]
pub struct PreparedImage {
    /// Side, px.
    pub size: usize,
    /// `size * size * 3` values, row-major, channels last.
    pub hwc: Vec<f32>,
}

/// Source index and weight of one output pixel along one axis (align_corners = false; PyTorch
/// clamps a negative source to 0), for an output of `out` pixels taken from the source span
/// `[start, start + span)` of an axis `input` pixels long.
fn taps(out: usize, input: usize, start: f32, span: f32) -> Vec<(usize, usize, f32)> {
    let scale = span / out as f32;
    (0..out)
        .map(|d| {
            let src = (start + (d as f32 + 0.5) * scale - 0.5).max(0.0);
            let i0 = (src.floor() as usize).min(input - 1);
            let i1 = (i0 + 1).min(input - 1);
            (i0, i1, src - i0 as f32)
        })
        .collect()
}

/// A square-output crop of the source in source pixels: left, top, width, height.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Crop {
    /// Left edge, px.
    pub x0: f32,
    /// Top edge, px.
    pub y0: f32,
    /// Width, px.
    pub width: f32,
    /// Height, px.
    pub height: f32,
}

/// Colour jitter factors (torchvision's `ColorJitter`), each 1 for no change, applied in this
/// order to RGB in [0, 1] and clamped.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Jitter {
    /// Brightness: every value times this.
    pub brightness: f32,
    /// Contrast: blended with the image's mean grey.
    pub contrast: f32,
    /// Saturation: blended with each pixel's grey.
    pub saturation: f32,
}

/// Resizes and normalises a frame for an encoder with `size`-pixel input.
pub fn prepare(rgb: &RgbImage, size: usize) -> Result<PreparedImage> {
    let (w, h) = (rgb.width() as usize, rgb.height() as usize);
    let full = Crop { x0: 0.0, y0: 0.0, width: w as f32, height: h as f32 };
    prepare_region(rgb.as_slice(), w, h, full, size, None)
}

/// ITU-R 601 grey, as torchvision's `rgb_to_grayscale`.
fn grey(p: &[f32]) -> f32 {
    0.299 * p[0] + 0.587 * p[1] + 0.114 * p[2]
}

/// [`prepare`] of a region of an 8-bit RGB buffer (`width * height * 3`, row-major), with an
/// optional colour jitter before the normalisation: the training-time augmentation. The whole
/// image without jitter is exactly [`prepare`].
pub fn prepare_region(
    src: &[u8],
    width: usize,
    height: usize,
    crop: Crop,
    size: usize,
    jitter: Option<Jitter>,
) -> Result<PreparedImage> {
    let (w, h) = (width, height);
    if w == 0 || h == 0 || src.len() != w * h * 3 {
        return Err(LearnedError::Input(format!("{w}x{h} image with {} bytes", src.len())));
    }
    let xs = taps(size, w, crop.x0, crop.width);
    let ys = taps(size, h, crop.y0, crop.height);
    let mut hwc = vec![0f32; size * size * 3];
    let px = |x: usize, y: usize, c: usize| f32::from(src[(y * w + x) * 3 + c]) / 255.0;
    for (oy, &(y0, y1, ly)) in ys.iter().enumerate() {
        for (ox, &(x0, x1, lx)) in xs.iter().enumerate() {
            for c in 0..3 {
                let top = (1.0 - lx) * px(x0, y0, c) + lx * px(x1, y0, c);
                let bottom = (1.0 - lx) * px(x0, y1, c) + lx * px(x1, y1, c);
                hwc[(oy * size + ox) * 3 + c] = (1.0 - ly) * top + ly * bottom;
            }
        }
    }
    if let Some(j) = jitter {
        hwc.iter_mut().for_each(|v| *v = (*v * j.brightness).clamp(0.0, 1.0));
        let mean_grey = hwc.chunks_exact(3).map(grey).sum::<f32>() / (size * size) as f32;
        hwc.iter_mut().for_each(|v| *v = ((*v - mean_grey) * j.contrast + mean_grey).clamp(0.0, 1.0));
        for p in hwc.chunks_exact_mut(3) {
            let g = grey(p);
            p.iter_mut().for_each(|v| *v = ((*v - g) * j.saturation + g).clamp(0.0, 1.0));
        }
    }
    for p in hwc.chunks_exact_mut(3) {
        for c in 0..3 {
            p[c] = (p[c] - IMAGENET_MEAN[c]) / IMAGENET_STD[c];
        }
    }
    Ok(PreparedImage { size, hwc })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identity_size_keeps_pixels_and_upsampling_interpolates() {
        let img = RgbImage::from_vec(2, 1, vec![0, 0, 0, 255, 255, 255]).unwrap();
        // 2 -> 4 along x: sources -0.25 (clamped to 0), 0.25, 0.75, 1.25 (clamped to the edge).
        let t = taps(4, 2, 0.0, 2.0);
        assert_eq!(t[0], (0, 1, 0.0));
        assert!((t[1].2 - 0.25).abs() < 1e-6 && (t[2].2 - 0.75).abs() < 1e-6);
        assert_eq!((t[3].0, t[3].1), (1, 1));
        let same = prepare(&RgbImage::from_vec(1, 1, vec![255, 0, 128]).unwrap(), 1).unwrap();
        assert!((same.hwc[0] - (1.0 - 0.485) / 0.229).abs() < 1e-6);
        assert!(prepare(&img, 4).is_ok());
    }
}
