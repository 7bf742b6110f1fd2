use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// A camera pose at `eye` looking at `target`, optical frame (x right, y down), world z up.
pub fn look_at(eye: &Point3<f64>, target: &Point3<f64>) -> Isometry3<f64> {
    let forward = (target - eye).normalize();
    let right = forward.cross(&Vector3::z());
    let right = if right.norm() < 1e-6 { Vector3::x() } else { right.normalize() };
    let down = forward.cross(&right);
    let rot = Rotation3::from_basis_unchecked(&[right, down, forward]);
    Isometry3::from_parts(Translation3::from(eye.coords), UnitQuaternion::from_rotation_matrix(&rot))
}

/// A (sub)pixel position: `u` is the column, `v` the row, both from the top-left corner of the
/// top-left pixel (pixel centres are at `i + 0.5`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pixel {
    /// Column, in pixels.
    pub u: f64,
    /// Row, in pixels.
    pub v: f64,
}

impl Pixel {
    /// A pixel position.
    pub fn new(u: f64, v: f64) -> Self {
        Self { u, v }
    }

    /// The integer pixel that contains this position, if `u, v >= 0`.
    pub fn index(&self) -> Option<(u32, u32)> {
        if self.u >= 0.0 && self.v >= 0.0 && self.u.is_finite() && self.v.is_finite() {
            #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
            Some((self.u.floor() as u32, self.v.floor() as u32))
        } else {
            None
        }
    }
}

/// What a depth value measures.
///
/// Simulators and most RGB-D cameras give z-depth; the iPhone depth used by the public CAP code is
/// treated as distance along the ray. Mixing them up moves the anchor by several centimetres at the
/// image edges, so every depth image says which it holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum DepthConvention {
    /// The z coordinate of the point in the optical camera frame.
    ZDepth,
    /// The Euclidean distance from the optical centre to the point.
    RayDistance,
}

/// Pinhole intrinsics of an undistorted image, in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CameraIntrinsics {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Focal length along u, in pixels.
    pub fx: f64,
    /// Focal length along v, in pixels.
    pub fy: f64,
    /// Principal point column.
    pub cx: f64,
    /// Principal point row.
    pub cy: f64,
}

impl CameraIntrinsics {
    /// The iPhone camera CAP records with (fx = fy = 720, cx = 480, cy = 360 at 960x720) resized to
    /// `width x height` the way CAP resizes it: each axis scaled on its own, so a square output keeps
    /// the phone's 67.4 x 53.1 degree field of view with non-square pixels.
    pub fn iphone_resized(width: u32, height: u32) -> Self {
        let sx = f64::from(width) / 960.0;
        let sy = f64::from(height) / 720.0;
        Self { width, height, fx: 720.0 * sx, fy: 720.0 * sy, cx: 480.0 * sx, cy: 360.0 * sy }
    }

    /// Whether a pixel position lies inside the image.
    pub fn contains(&self, pixel: Pixel) -> bool {
        pixel.u >= 0.0 && pixel.v >= 0.0 && pixel.u < f64::from(self.width) && pixel.v < f64::from(self.height)
    }

    /// Checks that a pixel lies inside the image.
    pub fn check_bounds(&self, pixel: Pixel) -> Result<()> {
        if self.contains(pixel) {
            Ok(())
        } else {
            Err(Error::PixelOutOfBounds { u: pixel.u, v: pixel.v, width: self.width, height: self.height })
        }
    }

    /// Projects a point in the camera frame to a pixel position. The result may lie outside the
    /// image; check it with [`contains`](Self::contains).
    pub fn project(&self, p_camera: &Point3<f64>) -> Result<Pixel> {
        if p_camera.z <= 1e-9 || !p_camera.z.is_finite() {
            return Err(Error::BehindCamera { z_m: p_camera.z });
        }
        Ok(Pixel { u: self.fx * p_camera.x / p_camera.z + self.cx, v: self.fy * p_camera.y / p_camera.z + self.cy })
    }

    /// The ray through a pixel, scaled so that its z component is 1: `K^-1 [u, v, 1]`.
    pub fn ray_z1(&self, pixel: Pixel) -> Vector3<f64> {
        Vector3::new((pixel.u - self.cx) / self.fx, (pixel.v - self.cy) / self.fy, 1.0)
    }

    /// Deprojects a pixel with a depth value measured in `convention` to a point in the camera frame.
    pub fn deproject(&self, pixel: Pixel, depth_m: f64, convention: DepthConvention) -> Point3<f64> {
        let ray = self.ray_z1(pixel);
        let z = match convention {
            DepthConvention::ZDepth => depth_m,
            DepthConvention::RayDistance => depth_m / ray.norm(),
        };
        Point3::from(ray * z)
    }

    /// The depth of a camera-frame point in `convention`.
    pub fn depth_of(p_camera: &Point3<f64>, convention: DepthConvention) -> f64 {
        match convention {
            DepthConvention::ZDepth => p_camera.z,
            DepthConvention::RayDistance => p_camera.coords.norm(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn intrinsics() -> impl Strategy<Value = CameraIntrinsics> {
        (16u32..1024, 16u32..1024, 50.0f64..2000.0, 50.0f64..2000.0).prop_map(|(w, h, fx, fy)| CameraIntrinsics {
            width: w,
            height: h,
            fx,
            fy,
            cx: f64::from(w) / 2.0,
            cy: f64::from(h) / 2.0,
        })
    }

    #[test]
    fn iphone_224_keeps_field_of_view() {
        let k = CameraIntrinsics::iphone_resized(224, 224);
        let vfov = 2.0 * (112.0 / k.fy).atan();
        let hfov = 2.0 * (112.0 / k.fx).atan();
        assert!((vfov.to_degrees() - 53.13).abs() < 0.01);
        assert!((hfov.to_degrees() - 67.38).abs() < 0.01);
    }

    #[test]
    fn bounds_are_half_open() {
        let k = CameraIntrinsics::iphone_resized(224, 224);
        assert!(k.contains(Pixel::new(0.0, 0.0)));
        assert!(k.contains(Pixel::new(223.99, 223.99)));
        assert!(!k.contains(Pixel::new(224.0, 10.0)));
        assert!(!k.contains(Pixel::new(10.0, -0.01)));
        assert!(matches!(k.check_bounds(Pixel::new(-1.0, 3.0)), Err(Error::PixelOutOfBounds { .. })));
    }

    #[test]
    fn behind_camera_is_an_error() {
        let k = CameraIntrinsics::iphone_resized(224, 224);
        assert!(k.project(&Point3::new(0.1, 0.0, -0.5)).is_err());
    }

    proptest! {
        #[test]
        fn project_deproject_round_trip(k in intrinsics(), u in 0.0f64..1.0, v in 0.0f64..1.0,
                                        depth in 0.05f64..10.0, ray in any::<bool>()) {
            let convention = if ray { DepthConvention::RayDistance } else { DepthConvention::ZDepth };
            let px = Pixel::new(u * f64::from(k.width), v * f64::from(k.height));
            let p = k.deproject(px, depth, convention);
            let back = k.project(&p).unwrap();
            prop_assert!((back.u - px.u).abs() < 1e-6 && (back.v - px.v).abs() < 1e-6);
            prop_assert!((CameraIntrinsics::depth_of(&p, convention) - depth).abs() < 1e-9);
        }

        #[test]
        fn ray_depth_is_never_less_than_z_depth(k in intrinsics(), u in 0.0f64..1.0, v in 0.0f64..1.0,
                                                depth in 0.05f64..10.0) {
            let px = Pixel::new(u * f64::from(k.width), v * f64::from(k.height));
            let z = k.deproject(px, depth, DepthConvention::ZDepth);
            let r = k.deproject(px, depth, DepthConvention::RayDistance);
            prop_assert!(r.z <= z.z + 1e-12);
        }

        #[test]
        fn deproject_project_round_trip(k in intrinsics(), x in -1.0f64..1.0, y in -1.0f64..1.0,
                                        z in 0.05f64..5.0) {
            let p = Point3::new(x, y, z);
            let px = k.project(&p).unwrap();
            let back = k.deproject(px, z, DepthConvention::ZDepth);
            prop_assert!((back - p).norm() < 1e-9);
        }
    }
}
