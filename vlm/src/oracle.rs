use capstan_robots::{Observation, Pixel, PrivilegedSimData, SegmentationImage};

use crate::{Pointer, Result, VlmError};

/// Points at the centre of the named object's visible segmentation. When that centre falls off
/// the object (a mug seen through its handle, a bowl's rim), the visible pixel nearest to it is
/// used, so the point is always on the object.
#[derive(Debug, Default, Clone)]
pub struct OraclePointer;

impl OraclePointer {
    /// The oracle.
    pub fn new() -> Self {
        Self
    }
}

impl Pointer for OraclePointer {
    fn name(&self) -> &str {
        "oracle"
    }

    fn point(&mut self, observation: &Observation, target: &str) -> Result<Pixel> {
        let (sim, id) = ground_truth_id(observation, target)?;
        visible_centre(observation, &sim.segmentation, id)
            .ok_or_else(|| VlmError::NotVisible { name: target.to_string() })
    }
}

/// The simulator ground truth of an observation and the segmentation id of a named target.
pub(crate) fn ground_truth_id<'a>(observation: &'a Observation, target: &str) -> Result<(&'a PrivilegedSimData, u16)> {
    let sim = observation.privileged().ok_or(VlmError::NoGroundTruth)?;
    let id = sim
        .id_named(target)
        .ok_or_else(|| VlmError::UnknownObject { name: target.to_string(), known: sim.names().join(", ") })?;
    Ok((sim, id))
}

/// The centre of an id's visible pixels with valid depth, moved onto the nearest such pixel when
/// the centre itself falls off the object.
pub(crate) fn visible_centre(observation: &Observation, seg: &SegmentationImage, id: u16) -> Option<Pixel> {
    let on = |u: u32, v: u32| seg.at(u, v) == Some(id) && observation.depth.valid_at(u, v).is_some();
    let (mut su, mut sv, mut n) = (0.0f64, 0.0f64, 0u64);
    for v in 0..seg.height() {
        for u in 0..seg.width() {
            if on(u, v) {
                su += f64::from(u) + 0.5;
                sv += f64::from(v) + 0.5;
                n += 1;
            }
        }
    }
    if n == 0 {
        return None;
    }
    #[allow(clippy::cast_precision_loss)]
    let (cu, cv) = (su / n as f64, sv / n as f64);
    let mut best = (f64::MAX, Pixel::new(cu, cv));
    for v in 0..seg.height() {
        for u in 0..seg.width() {
            if on(u, v) {
                let p = Pixel::new(f64::from(u) + 0.5, f64::from(v) + 0.5);
                let d = (p.u - cu).powi(2) + (p.v - cv).powi(2);
                if d < best.0 {
                    best = (d, p);
                }
            }
        }
    }
    Some(best.1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use capstan_robots::{CameraIntrinsics, DepthConvention, DepthImage, Image, PrivilegedObject, PrivilegedSimData};
    use nalgebra::{Isometry3, Point3, Vector3};

    fn observation(mask: impl Fn(u32, u32) -> bool) -> Observation {
        let k = CameraIntrinsics::iphone_resized(40, 30);
        let mut seg = Image::filled(40, 30, 0u16);
        for v in 0..30 {
            for u in 0..40 {
                if mask(u, v) {
                    seg.get_mut(u, v).unwrap()[0] = 12;
                }
            }
        }
        let depth = DepthImage { depth_m: Image::filled(40, 30, 0.5), convention: DepthConvention::ZDepth };
        let obj = PrivilegedObject {
            id: 12,
            name: "red mug".into(),
            world_from_object: Isometry3::identity(),
            half_extents_m: Vector3::new(0.04, 0.03, 0.05),
            grasp_center_object: Point3::origin(),
            grasp_closing_axis_object: Vector3::y(),
            world_aabb_min_m: Point3::new(-0.04, -0.03, 0.0),
            world_aabb_max_m: Point3::new(0.04, 0.03, 0.1),
        };
        Observation::new(Image::filled(40, 30, 0), depth, k, Isometry3::identity(), 1.0, 0.0).with_privileged(
            PrivilegedSimData {
                segmentation: seg,
                objects: vec![obj],
                target_id: Some(12),
                articulations: Vec::new(),
                places: Vec::new(),
                finger_contacts: Vec::new(),
            },
        )
    }

    #[test]
    fn points_at_the_centre_of_a_blob() {
        let obs = observation(|u, v| (10..20).contains(&u) && (4..8).contains(&v));
        let p = OraclePointer::new().point(&obs, "red mug").unwrap();
        assert!((p.u - 14.5).abs() <= 0.5 + 1e-9 && (p.v - 5.5).abs() <= 0.5 + 1e-9, "{p:?}");
    }

    #[test]
    fn ring_centre_snaps_onto_the_object() {
        let obs = observation(|u, v| {
            let (du, dv) = (f64::from(u) - 20.0, f64::from(v) - 15.0);
            let r = (du * du + dv * dv).sqrt();
            (6.0..9.0).contains(&r)
        });
        let p = OraclePointer::new().point(&obs, "red mug").unwrap();
        let (u, v) = p.index().unwrap();
        assert_eq!(obs.privileged().unwrap().segmentation.at(u, v), Some(12));
    }

    #[test]
    fn unknown_and_invisible_objects_are_errors() {
        let obs = observation(|_, _| false);
        assert!(matches!(OraclePointer::new().point(&obs, "red mug"), Err(VlmError::NotVisible { .. })));
        let err = OraclePointer::new().point(&obs, "elephant").unwrap_err();
        assert!(err.to_string().contains("red mug"));
        let plain = obs.without_privileged();
        assert!(matches!(OraclePointer::new().point(&plain, "red mug"), Err(VlmError::NoGroundTruth)));
    }
}
