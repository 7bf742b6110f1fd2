use crate::camera::DepthConvention;
use crate::{Error, Result};

/// A row-major image with `C` channels of `T` per pixel.
#[derive(Debug, Clone, PartialEq)]
pub struct Image<T, const C: usize> {
    width: u32,
    height: u32,
    data: Vec<T>,
}

impl<T: Copy, const C: usize> Image<T, C> {
    /// An image filled with `value`.
    pub fn filled(width: u32, height: u32, value: T) -> Self {
        Self { width, height, data: vec![value; width as usize * height as usize * C] }
    }

    /// Wraps a buffer; fails if its length is not `width * height * C`.
    pub fn from_vec(width: u32, height: u32, data: Vec<T>) -> Result<Self> {
        let expected = width as usize * height as usize * C;
        if data.len() != expected {
            return Err(Error::ImageSize { expected, actual: data.len(), width, height });
        }
        Ok(Self { width, height, data })
    }

    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// The raw row-major buffer.
    pub fn as_slice(&self) -> &[T] {
        &self.data
    }

    /// The raw row-major buffer, mutably.
    pub fn as_mut_slice(&mut self) -> &mut [T] {
        &mut self.data
    }

    /// The channels of pixel `(u, v)`, or `None` outside the image.
    pub fn get(&self, u: u32, v: u32) -> Option<&[T]> {
        if u < self.width && v < self.height {
            let i = (v as usize * self.width as usize + u as usize) * C;
            Some(&self.data[i..i + C])
        } else {
            None
        }
    }

    /// Mutable channels of pixel `(u, v)`, or `None` outside the image.
    pub fn get_mut(&mut self, u: u32, v: u32) -> Option<&mut [T]> {
        if u < self.width && v < self.height {
            let i = (v as usize * self.width as usize + u as usize) * C;
            Some(&mut self.data[i..i + C])
        } else {
            None
        }
    }
}

impl<T: Copy> Image<T, 1> {
    /// The value of pixel `(u, v)`, or `None` outside the image.
    pub fn at(&self, u: u32, v: u32) -> Option<T> {
        self.get(u, v).map(|c| c[0])
    }
}

/// 8-bit RGB.
pub type RgbImage = Image<u8, 3>;

/// Per-pixel object ids (0 = background); only simulators produce these.
pub type SegmentationImage = Image<u16, 1>;

/// A metric depth image. A value of 0 or a non-finite value marks a hole (no measurement).
#[derive(Debug, Clone, PartialEq)]
pub struct DepthImage {
    /// Depth values in metres.
    pub depth_m: Image<f32, 1>,
    /// What the values measure.
    pub convention: DepthConvention,
}

impl DepthImage {
    /// The depth at `(u, v)` in metres if it is a valid measurement.
    pub fn valid_at(&self, u: u32, v: u32) -> Option<f64> {
        let d = self.depth_m.at(u, v)?;
        (d.is_finite() && d > 0.0).then_some(f64::from(d))
    }
}

/// Encodes an image as PNG in memory (8-bit RGB or grey, or 16-bit grey with big-endian samples).
pub fn png_bytes(width: u32, height: u32, color: png::ColorType, depth: png::BitDepth, data: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, width, height);
        enc.set_color(color);
        enc.set_depth(depth);
        enc.set_compression(png::Compression::Fast);
        // Writing into memory fails only on a size mismatch, which the callers rule out.
        if let Ok(mut w) = enc.write_header() {
            let _ = w.write_image_data(data);
        }
    }
    out
}

/// A colour image as an 8-bit RGB PNG (what a model is shown).
pub fn rgb_png(image: &RgbImage) -> Vec<u8> {
    png_bytes(image.width(), image.height(), png::ColorType::Rgb, png::BitDepth::Eight, image.as_slice())
}
