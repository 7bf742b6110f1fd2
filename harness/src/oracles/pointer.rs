//! The simulator's oracle pointer, the paper's "oracle contact prompt": the centre of the
//! target's visible segmentation, read from the frame's ground truth. It answers only what a VLM
//! would be asked (a pixel for a name; the names in view), but from the simulator's truth.

use capstan_robots::{Observation, Pixel, SegmentationImage};
use capstan_sim::truth::{FrameTruth, TruthHandle};
use capstan_vlm::describe::mark_open;
use capstan_vlm::{Pointer, Result, VlmError};

/// Points at the centre of the named object's visible segmentation. When that centre falls off
/// the object (a mug seen through its handle, a bowl's rim), the visible pixel nearest to it is
/// used, so the point is always on the object.
#[derive(Debug, Clone)]
pub struct OraclePointer {
    truth: TruthHandle,
}

impl OraclePointer {
    /// The oracle of the simulator `truth` reads.
    pub fn new(truth: TruthHandle) -> Self {
        Self { truth }
    }
}

impl Pointer for OraclePointer {
    fn name(&self) -> &str {
        "oracle"
    }

    fn point(&mut self, observation: &Observation, target: &str) -> Result<Pixel> {
        let frame = frame_of(&self.truth, observation)?;
        let id = id_of(&frame, target)?;
        visible_centre(observation, &frame.segmentation, id)
            .ok_or_else(|| VlmError::NotVisible { name: target.to_string() })
    }

    fn describe(&mut self, observation: &Observation) -> Result<Vec<String>> {
        Ok(names_in_view(frame_of(&self.truth, observation)?.as_ref()))
    }
}

/// The truth of `observation`'s frame, as a pointing error when it cannot be had.
pub(crate) fn frame_of(truth: &TruthHandle, observation: &Observation) -> Result<std::sync::Arc<FrameTruth>> {
    truth.frame_of(observation).map_err(|e| VlmError::Oracle(e.to_string()))
}

/// The segmentation id of a named target.
pub(crate) fn id_of(frame: &FrameTruth, target: &str) -> Result<u16> {
    frame
        .id_named(target)
        .ok_or_else(|| VlmError::UnknownObject { name: target.to_string(), known: frame.names().join(", ") })
}

/// A door or drawer open more than this share of its range is reported open: a gap a glance
/// shows.
const SEEN_OPEN_FRACTION: f64 = 0.1;

/// What is in view: the names of the objects, doors, drawers and places whose segments show, in
/// the order of their ids; a door or drawer standing open is marked so.
pub(crate) fn names_in_view(frame: &FrameTruth) -> Vec<String> {
    let ids: std::collections::BTreeSet<u16> = frame.segmentation.as_slice().iter().copied().collect();
    let mut seen = Vec::new();
    for id in ids {
        if let Some(o) = frame.objects.iter().find(|o| o.id == id) {
            seen.push(o.name.clone());
        }
        if let Some(a) = frame.articulations.iter().find(|a| a.id == id) {
            seen.push(if a.fraction > SEEN_OPEN_FRACTION { mark_open(&a.name) } else { a.name.clone() });
        }
        if let Some(pl) = frame.places.iter().find(|pl| pl.id == id) {
            seen.push(pl.name.clone());
        }
    }
    seen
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

/// Test scenes: an observation and the truth of its frame.
#[cfg(test)]
pub(crate) mod fixture {
    use std::sync::Arc;

    use capstan_robots::{CameraIntrinsics, DepthConvention, DepthImage, Image, Observation};
    use capstan_sim::truth::{FixedTruth, FrameObject, FrameTruth, SceneTruth, TruthHandle};
    use nalgebra::{Isometry3, Point3, Vector3};

    /// A `w` x `h` observation at time 1 s whose segmentation has `id` where `mask` says, each id
    /// an object named "object ID"; and the handle to that frame's truth.
    pub fn scene(w: u32, h: u32, ids: &[u16], mask: impl Fn(u16, u32, u32) -> bool) -> (Observation, TruthHandle) {
        let mut seg = Image::filled(w, h, 0u16);
        for v in 0..h {
            for u in 0..w {
                if let Some(id) = ids.iter().find(|id| mask(**id, u, v)) {
                    seg.get_mut(u, v).unwrap()[0] = *id;
                }
            }
        }
        let objects = ids
            .iter()
            .map(|&id| FrameObject {
                id,
                name: format!("object {id}"),
                world_from_object: Isometry3::identity(),
                half_extents_m: Vector3::repeat(0.02),
                grasp_center_object: Point3::origin(),
                grasp_closing_axis_object: Vector3::x(),
                world_aabb_min_m: Point3::origin(),
                world_aabb_max_m: Point3::origin(),
            })
            .collect();
        let depth = DepthImage { depth_m: Image::filled(w, h, 0.5), convention: DepthConvention::ZDepth };
        let k = CameraIntrinsics::iphone_resized(w, h);
        let obs = Observation::new(Image::filled(w, h, 0), depth, k, Isometry3::identity(), 1.0, 1.0);
        let frame = FrameTruth {
            timestamp_s: 1.0,
            world_from_camera: Isometry3::identity(),
            segmentation: seg,
            objects,
            target_id: ids.first().copied(),
            articulations: Vec::new(),
            places: Vec::new(),
            finger_contacts: Vec::new(),
        };
        (obs, TruthHandle::new(FixedTruth { frame: Arc::new(frame), scene: SceneTruth::default() }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn points_at_the_centre_of_a_blob() {
        let (obs, truth) = fixture::scene(40, 30, &[12], |_, u, v| (10..20).contains(&u) && (4..8).contains(&v));
        let p = OraclePointer::new(truth).point(&obs, "object 12").unwrap();
        assert!((p.u - 14.5).abs() <= 0.5 + 1e-9 && (p.v - 5.5).abs() <= 0.5 + 1e-9, "{p:?}");
    }

    #[test]
    fn ring_centre_snaps_onto_the_object() {
        let (obs, truth) = fixture::scene(40, 30, &[12], |_, u, v| {
            let (du, dv) = (f64::from(u) - 20.0, f64::from(v) - 15.0);
            (6.0..9.0).contains(&(du * du + dv * dv).sqrt())
        });
        let p = OraclePointer::new(truth.clone()).point(&obs, "object 12").unwrap();
        let (u, v) = p.index().unwrap();
        assert_eq!(truth.latest_frame().unwrap().segmentation.at(u, v), Some(12));
    }

    #[test]
    fn unknown_invisible_and_stale_targets_are_errors() {
        let (obs, truth) = fixture::scene(40, 30, &[12], |_, _, _| false);
        let mut oracle = OraclePointer::new(truth);
        assert!(matches!(oracle.point(&obs, "object 12"), Err(VlmError::NotVisible { .. })));
        let err = oracle.point(&obs, "elephant").unwrap_err();
        assert!(err.to_string().contains("object 12"));
        let later = Observation { timestamp_s: 2.0, ..obs };
        assert!(matches!(oracle.point(&later, "object 12"), Err(VlmError::Oracle(_))));
    }

    #[test]
    fn it_describes_what_shows() {
        let (obs, truth) =
            fixture::scene(40, 30, &[12, 13, 14], |id, u, _| u32::from(id - 12) * 10 == u || id == 14 && u == 39);
        assert_eq!(OraclePointer::new(truth).describe(&obs).unwrap(), ["object 12", "object 13", "object 14"]);
        let (obs, truth) = fixture::scene(40, 30, &[12], |_, _, _| false);
        assert!(OraclePointer::new(truth).describe(&obs).unwrap().is_empty());
    }
}
