use nalgebra::{Isometry3, Point3};

use crate::camera::{CameraIntrinsics, Pixel};
use crate::image::DepthImage;
use crate::policy_frame;
use crate::{Error, Result};

/// How a depth value for a pixel was obtained.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthSample {
    /// The depth used, in the image's convention, before any offset, metres.
    pub depth_m: f64,
    /// How many valid pixels the median was taken over.
    pub valid_pixels: usize,
}

/// Deprojects `pixel` using the median of the valid depths in a `(2r+1)^2` window around it, so
/// that a hole or a flying pixel at the exact point does not ruin the anchor. The radius grows
/// (up to `max_radius_px`) until at least one valid value is found. `depth_offset_m` is added to
/// the depth in the image's own convention before deprojection (CAP pushes Pick anchors 3 cm into
/// the object this way).
pub fn deproject_pixel_robust(
    intrinsics: &CameraIntrinsics,
    depth: &DepthImage,
    pixel: Pixel,
    max_radius_px: u32,
    depth_offset_m: f64,
) -> Result<(Point3<f64>, DepthSample)> {
    intrinsics.check_bounds(pixel)?;
    let (cu, cv) = pixel.index().ok_or(Error::PixelOutOfBounds {
        u: pixel.u,
        v: pixel.v,
        width: intrinsics.width,
        height: intrinsics.height,
    })?;
    let mut values = Vec::new();
    for r in 1..=max_radius_px.max(1) {
        values.clear();
        let (u0, u1) = (cu.saturating_sub(r), (cu + r).min(intrinsics.width - 1));
        let (v0, v1) = (cv.saturating_sub(r), (cv + r).min(intrinsics.height - 1));
        for v in v0..=v1 {
            for u in u0..=u1 {
                if let Some(d) = depth.valid_at(u, v) {
                    values.push(d);
                }
            }
        }
        if !values.is_empty() {
            break;
        }
    }
    if values.is_empty() {
        return Err(Error::NoValidDepth { pixel, radius_px: max_radius_px });
    }
    values.sort_by(f64::total_cmp);
    let median = values[values.len() / 2];
    let point = intrinsics.deproject(pixel, median + depth_offset_m, depth.convention);
    Ok((point, DepthSample { depth_m: median, valid_pixels: values.len() }))
}

/// The contact anchor of a skill: a point chosen once and followed as the camera moves.
///
/// While tracking, the anchor in the current camera frame is `p_t = inv(A_t) * A_0 * p0`, with
/// `A_t` the camera pose in the world. Once the gripper closes the anchor is frozen: the object now
/// moves with the gripper, so a world-fixed point would be wrong.
#[derive(Debug, Clone, PartialEq)]
pub struct ContactAnchor {
    world_from_camera_at_selection: Isometry3<f64>,
    point_camera_at_selection: Point3<f64>,
    frozen_point_camera: Option<Point3<f64>>,
}

impl ContactAnchor {
    /// An anchor at `point_camera` (optical camera frame) chosen when the camera was at
    /// `world_from_camera`.
    pub fn new(point_camera: Point3<f64>, world_from_camera: Isometry3<f64>) -> Self {
        Self {
            world_from_camera_at_selection: world_from_camera,
            point_camera_at_selection: point_camera,
            frozen_point_camera: None,
        }
    }

    /// The anchor in the world frame (where it was chosen).
    pub fn point_world(&self) -> Point3<f64> {
        self.world_from_camera_at_selection * self.point_camera_at_selection
    }

    /// The anchor in the optical frame of a camera now at `world_from_camera`.
    pub fn point_camera(&self, world_from_camera: &Isometry3<f64>) -> Point3<f64> {
        match self.frozen_point_camera {
            Some(p) => p,
            None => world_from_camera.inverse_transform_point(&self.point_world()),
        }
    }

    /// The anchor in CAP's policy frame of a camera now at `world_from_camera`.
    pub fn point_cap(&self, world_from_camera: &Isometry3<f64>) -> Point3<f64> {
        policy_frame::point_camera_to_cap(&self.point_camera(world_from_camera))
    }

    /// Freezes the anchor at a fixed camera-frame point (CAP uses the fingertip position).
    pub fn freeze_at(&mut self, point_camera: Point3<f64>) {
        self.frozen_point_camera = Some(point_camera);
    }

    /// Whether the anchor is frozen.
    pub fn is_frozen(&self) -> bool {
        self.frozen_point_camera.is_some()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::DepthConvention;
    use crate::image::Image;
    use nalgebra::Vector3;
    use proptest::prelude::*;

    fn flat_depth(k: &CameraIntrinsics, d: f32) -> DepthImage {
        DepthImage { depth_m: Image::filled(k.width, k.height, d), convention: DepthConvention::ZDepth }
    }

    fn pose() -> impl Strategy<Value = Isometry3<f64>> {
        ((-2.0f64..2.0, -2.0f64..2.0, -2.0f64..2.0), (-3.0f64..3.0, -3.0f64..3.0, -3.0f64..3.0))
            .prop_map(|((x, y, z), (a, b, c))| Isometry3::new(Vector3::new(x, y, z), Vector3::new(a, b, c)))
    }

    #[test]
    fn robust_deprojection_fills_holes() {
        let k = CameraIntrinsics::iphone_resized(64, 48);
        let mut depth = flat_depth(&k, 0.5);
        for v in 20..27 {
            for u in 30..37 {
                depth.depth_m.get_mut(u, v).unwrap()[0] = 0.0;
            }
        }
        let (p, s) = deproject_pixel_robust(&k, &depth, Pixel::new(33.5, 23.5), 6, 0.0).unwrap();
        assert!((p.z - 0.5).abs() < 1e-6);
        assert!(s.valid_pixels > 0);
        // With too small a window the hole is reported, not papered over.
        let err = deproject_pixel_robust(&k, &depth, Pixel::new(33.5, 23.5), 2, 0.0);
        assert!(matches!(err, Err(Error::NoValidDepth { .. })));
    }

    #[test]
    fn robust_deprojection_ignores_a_flying_pixel() {
        let k = CameraIntrinsics::iphone_resized(64, 48);
        let mut depth = flat_depth(&k, 0.8);
        depth.depth_m.get_mut(10, 10).unwrap()[0] = 5.0;
        let (p, _) = deproject_pixel_robust(&k, &depth, Pixel::new(10.5, 10.5), 1, 0.0).unwrap();
        assert!((p.z - 0.8).abs() < 1e-6);
    }

    #[test]
    fn offset_pushes_the_anchor_along_the_ray() {
        let k = CameraIntrinsics::iphone_resized(64, 48);
        let depth = flat_depth(&k, 0.5);
        let (p, _) = deproject_pixel_robust(&k, &depth, Pixel::new(32.0, 24.0), 1, 0.03).unwrap();
        assert!((p.z - 0.53).abs() < 1e-6);
    }

    #[test]
    fn out_of_bounds_pixel_is_rejected() {
        let k = CameraIntrinsics::iphone_resized(64, 48);
        let depth = flat_depth(&k, 0.5);
        assert!(deproject_pixel_robust(&k, &depth, Pixel::new(64.0, 2.0), 1, 0.0).is_err());
    }

    #[test]
    fn frozen_anchor_ignores_motion() {
        let mut a = ContactAnchor::new(Point3::new(0.0, 0.1, 0.5), Isometry3::identity());
        a.freeze_at(Point3::new(0.0, 0.04, 0.18));
        let moved = Isometry3::translation(0.3, -0.2, 0.1);
        assert_eq!(a.point_camera(&moved), Point3::new(0.0, 0.04, 0.18));
        assert!(a.is_frozen());
    }

    proptest! {
        #[test]
        fn world_fixed_anchor_stays_fixed(a0 in pose(), at in pose(),
                                          p in (-0.5f64..0.5, -0.5f64..0.5, 0.1f64..2.0)) {
            let p0 = Point3::new(p.0, p.1, p.2);
            let anchor = ContactAnchor::new(p0, a0);
            let world = a0 * p0;
            // Seen from any camera pose, the tracked point maps back to the same world point.
            let pt = anchor.point_camera(&at);
            prop_assert!(((at * pt) - world).norm() < 1e-9);
            // And at the selection pose it is p0 itself.
            prop_assert!((anchor.point_camera(&a0) - p0).norm() < 1e-9);
        }

        #[test]
        fn tracking_matches_the_paper_formula(a0 in pose(), at in pose(),
                                              p in (-0.5f64..0.5, -0.5f64..0.5, 0.1f64..2.0)) {
            let p0 = Point3::new(p.0, p.1, p.2);
            let anchor = ContactAnchor::new(p0, a0);
            let expected = at.inverse() * a0 * p0;
            prop_assert!((anchor.point_camera(&at) - expected).norm() < 1e-9);
            let cap = anchor.point_cap(&at);
            prop_assert!((policy_frame::point_cap_to_camera(&cap) - expected).norm() < 1e-9);
        }

        #[test]
        fn deprojected_anchor_projects_back(u in 2.0f64..60.0, v in 2.0f64..44.0, d in 0.1f32..3.0) {
            let k = CameraIntrinsics::iphone_resized(64, 48);
            let depth = flat_depth(&k, d);
            let px = Pixel::new(u, v);
            let (p, _) = deproject_pixel_robust(&k, &depth, px, 2, 0.0).unwrap();
            let back = k.project(&p).unwrap();
            prop_assert!((back.u - u).abs() < 1e-6 && (back.v - v).abs() < 1e-6);
        }
    }
}
