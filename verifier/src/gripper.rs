//! The verifier a robot has without any model: what its gripper and its own arm motion say.
//!
//! - Pick: something is between the fingers after they closed and after the lift (the aperture
//!   stays above what closing on nothing leaves).
//! - Drop: the hand is open afterwards, and depth around the release point rose where the object
//!   landed (the frame the place was found in against the frame after the release); with no frame
//!   from before, depth at the release point shows something standing on the support there.
//! - Open: the fingers held the handle (aperture above closed) while the hand moved out, away from
//!   where the handle was grasped, towards where the robot stands.
//! - Close: the hand came to the closed front where the robot's map has it; with no map, it
//!   pushed in past where the handle was first touched.
//!
//! It sees only the evidence (frames, the arm's poses and the gripper at every step) and the
//! check's geometry (the anchor, the release point, the closed front from the robot's map). Its
//! mistakes are measured against the simulator by the harness like any verifier's.

use std::collections::BTreeMap;

use capstan_robots::{Observation, Pixel};
use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::{Check, Evidence, Judgement, Result, Verdict, Verifier};

/// The gripper-state verifier's thresholds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GripperThresholds {
    /// Pick: the least aperture that means something is between the fingers (closing on nothing
    /// leaves about 0), 0..1 (default 0.05).
    pub held_aperture: f64,
    /// Drop: the least aperture of an open hand (default 0.8).
    pub open_aperture: f64,
    /// Open: how far out the hand must have moved while holding the handle, m (default 0.15,
    /// tuned on evaluation seed 0: a door pulled less did not end half open).
    pub pulled_m: f64,
    /// Close, with no map of the part: how far in past the first touch the hand must have
    /// pushed, m (default 0.03).
    pub pushed_m: f64,
    /// Close, with the part's front from the robot's map: how near the closed front the grasp
    /// point must have come, m (default 0.12, tuned on coffee seeds 0-99: the hand came within
    /// 0.10 m of the front in 70 of the 77 closes that closed the door and stopped 0.18 m or more
    /// out of it in 78 of the 85 that did not).
    pub closed_front_m: f64,
    /// Drop: how much depth around the release point must rise from before the release to
    /// after, m (default 0.02).
    pub risen_m: f64,
    /// Drop, judged from the frame after alone: how much higher than the support the release
    /// point must look, m (default 0.01, tuned on mission seeds 0-88: a bag of coffee beans lying
    /// flat stands 2 cm, a bare table 0).
    pub standing_m: f64,
    /// Drop: how far around the release point depth is compared before and after, m (default
    /// 0.12: a bin's half width, where an object that lands in it rolls to).
    pub landing_radius_m: f64,
    /// Drop: in how many 2 cm cells around the release point depth must rise (default 3).
    pub landed_cells: usize,
    /// The grasp point between the finger pads in the camera frame, m (default the CAP
    /// gripper's: 4 cm down, 17.5 cm forward).
    pub grasp_point_camera_m: [f64; 3],
}

impl Default for GripperThresholds {
    fn default() -> Self {
        Self {
            held_aperture: 0.05,
            open_aperture: 0.8,
            pulled_m: 0.15,
            pushed_m: 0.03,
            closed_front_m: 0.12,
            risen_m: 0.02,
            standing_m: 0.01,
            landing_radius_m: 0.12,
            landed_cells: 3,
            grasp_point_camera_m: [0.0, 0.04, 0.175],
        }
    }
}

/// Judges from the gripper and the arm's own motion.
#[derive(Debug, Clone, Default)]
pub struct GripperVerifier {
    thresholds: GripperThresholds,
}

impl GripperVerifier {
    /// A verifier with `thresholds`.
    pub fn new(thresholds: GripperThresholds) -> Self {
        Self { thresholds }
    }

    fn grasp_point(&self, world_from_camera: &nalgebra::Isometry3<f64>) -> Point3<f64> {
        world_from_camera * Point3::from(self.thresholds.grasp_point_camera_m)
    }

    /// Pick: the aperture when the fingers had closed, and at the end.
    fn pick(&self, evidence: &Evidence<'_>) -> (Verdict, String) {
        let t = self.thresholds.held_aperture;
        let closed: Vec<f64> =
            evidence.steps.iter().filter(|s| s.gripper_command < 0.5).map(|s| s.gripper_aperture).collect();
        let last = evidence.after.gripper_aperture;
        match closed.first() {
            None => (Verdict::Fail, "the gripper never closed".into()),
            Some(&first) if first > t && last > t => (
                Verdict::Pass,
                format!("something between the fingers: aperture {first:.2} when closed, {last:.2} after the lift"),
            ),
            Some(&first) => {
                (Verdict::Fail, format!("the fingers closed on nothing: aperture {first:.2}, then {last:.2}"))
            }
        }
    }

    /// Open and Close: the hand's path relative to where the handle was first touched, along the
    /// horizontal direction from there out to where the arm started.
    fn articulated(&self, check: &Check, evidence: &Evidence<'_>) -> (Verdict, String) {
        let (Some(anchor), Some(first)) = (check.anchor_world_m.map(Point3::from), evidence.steps.first()) else {
            return (Verdict::Uncertain, "no contact point or no arm motion to judge by".into());
        };
        let start = self.grasp_point(&first.world_from_camera);
        let out = Vector3::new(start.x - anchor.x, start.y - anchor.y, 0.0);
        let Some(out) = out.try_normalize(1e-6) else {
            return (Verdict::Uncertain, "the arm started at the handle: no direction to judge by".into());
        };
        let along = |p: Point3<f64>| (p - anchor).dot(&out);
        if check.skill == "open" {
            let held: Vec<f64> = evidence
                .steps
                .iter()
                .filter(|s| s.gripper_command < 0.5 && s.gripper_aperture > self.thresholds.held_aperture / 2.0)
                .map(|s| along(self.grasp_point(&s.world_from_camera)))
                .collect();
            let (Some(a), Some(b)) = (held.first(), held.last()) else {
                return (Verdict::Fail, "the fingers never held the handle".into());
            };
            let pulled = b - a;
            if pulled >= self.thresholds.pulled_m {
                (Verdict::Pass, format!("pulled the handle {pulled:.2} m out while holding it"))
            } else {
                (Verdict::Fail, format!("the handle moved only {pulled:.2} m out while held"))
            }
        } else {
            if let Some(front) = check.front {
                // The map knows where the closed front is: the hand must have come to it.
                let nearest = evidence
                    .steps
                    .iter()
                    .map(|s| front.out_m(&self.grasp_point(&s.world_from_camera)))
                    .fold(f64::INFINITY, f64::min);
                return if nearest <= self.thresholds.closed_front_m {
                    (Verdict::Pass, format!("the hand came to {nearest:.3} m out of the closed front"))
                } else {
                    (Verdict::Fail, format!("the hand stopped {nearest:.3} m out of the closed front"))
                };
            }
            let deepest = evidence
                .steps
                .iter()
                .map(|s| -along(self.grasp_point(&s.world_from_camera)))
                .fold(f64::NEG_INFINITY, f64::max);
            if deepest >= self.thresholds.pushed_m {
                (Verdict::Pass, format!("pushed {deepest:.2} m in past the first touch"))
            } else {
                (Verdict::Fail, format!("pushed only {deepest:.2} m in past the first touch"))
            }
        }
    }

    /// Drop: the hand open, and something standing on the support at the release point.
    fn drop(&self, check: &Check, evidence: &Evidence<'_>) -> (Verdict, String) {
        let after = evidence.after;
        if after.gripper_aperture < self.thresholds.open_aperture {
            return (Verdict::Fail, format!("the hand is not open (aperture {:.2})", after.gripper_aperture));
        }
        let Some(point) = check.point_world_m.map(Point3::from) else {
            return (Verdict::Uncertain, "no release point to look at".into());
        };
        if let Some(before) = evidence.before {
            let radius = self.thresholds.landing_radius_m;
            let (was, now) = (place_heights(before, &point, radius), place_heights(after, &point, radius));
            let compared: Vec<f64> = now.iter().filter_map(|(cell, z)| was.get(cell).map(|w| z - w)).collect();
            if compared.len() >= MIN_COMPARED_CELLS {
                let rose = compared.iter().filter(|dz| **dz >= self.thresholds.risen_m).count();
                let said = format!("depth around the release point rose in {rose} of {} cells", compared.len());
                return if rose >= self.thresholds.landed_cells {
                    (Verdict::Pass, format!("the hand is open and {said}"))
                } else {
                    (Verdict::Fail, format!("the hand is open, but {said}"))
                };
            }
        }
        let k = &after.intrinsics;
        let Some(px) = k.project(&(after.world_from_camera.inverse() * point)).ok().filter(|p| k.contains(*p)) else {
            return (Verdict::Uncertain, "the release point is out of view".into());
        };
        let heights = |radius: i64| -> Vec<f64> {
            let mut z = Vec::new();
            for dv in -radius..=radius {
                for du in -radius..=radius {
                    #[allow(clippy::cast_precision_loss)]
                    let q = Pixel::new(px.u + du as f64, px.v + dv as f64);
                    let Some((u, v)) = q.index().filter(|_| k.contains(q)) else { continue };
                    let Some(d) = after.depth.valid_at(u, v) else { continue };
                    z.push((after.world_from_camera * k.deproject(q, d, after.depth.convention)).z);
                }
            }
            z.sort_by(f64::total_cmp);
            z
        };
        let quantile = |z: &[f64], q: f64| {
            #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss, clippy::cast_precision_loss)]
            z.get(((z.len() as f64 - 1.0) * q).round() as usize).copied()
        };
        let (near, wide) = (heights(6), heights(30));
        match (quantile(&near, 0.75), quantile(&wide, 0.1)) {
            (Some(top), Some(support)) if top - support >= self.thresholds.standing_m => (
                Verdict::Pass,
                format!("the hand is open and something stands {:.3} m high at the release point", top - support),
            ),
            (Some(top), Some(support)) => (
                Verdict::Fail,
                format!("nothing stands at the release point ({:.3} m above the support)", top - support),
            ),
            _ => (Verdict::Uncertain, "no depth at the release point".into()),
        }
    }
}

/// Drop: the fewest cells seen both before and after the release that a change of depth is
/// judged on; fewer, and the place is judged from the frame after alone.
const MIN_COMPARED_CELLS: usize = 10;
/// Depth nearer than this is the gripper and what it holds, not the place, m.
const HELD_RANGE_M: f64 = 0.3;
/// The side of a cell of [`place_heights`], m.
const CELL_M: f64 = 0.02;

/// The highest point seen in each 2 cm cell (world x, y) within `radius_m` of `point`, leaving
/// out the gripper and what it holds.
fn place_heights(seen: &Observation, point: &Point3<f64>, radius_m: f64) -> BTreeMap<(i64, i64), f64> {
    let mut cells = BTreeMap::new();
    for seen_point in seen.depth_points(1).filter(|p| p.depth_m > HELD_RANGE_M) {
        let p = seen_point.world_m;
        if (p.xy() - point.xy()).norm() > radius_m {
            continue;
        }
        #[allow(clippy::cast_possible_truncation)]
        let cell = ((p.x / CELL_M).floor() as i64, (p.y / CELL_M).floor() as i64);
        let z = cells.entry(cell).or_insert(f64::NEG_INFINITY);
        *z = p.z.max(*z);
    }
    cells
}

impl Verifier for GripperVerifier {
    fn name(&self) -> &str {
        "gripper"
    }

    fn verify(&mut self, check: &Check, evidence: &Evidence<'_>) -> Result<Judgement> {
        let (verdict, rationale) = match check.skill.as_str() {
            "pick" => self.pick(evidence),
            "open" | "close" => self.articulated(check, evidence),
            "drop" => self.drop(check, evidence),
            other => (Verdict::Uncertain, format!("the gripper says nothing about {other}")),
        };
        let confidence = if verdict == Verdict::Uncertain { 0.0 } else { 0.7 };
        Ok(Judgement { verdict, confidence, rationale, raw: None })
    }
}

/// Passes only what every verifier passes, asking them in order and stopping at the first that
/// does not (a cheap check first spares a model's call).
pub struct AllOf {
    verifiers: Vec<Box<dyn Verifier>>,
    name: String,
}

impl std::fmt::Debug for AllOf {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AllOf").field("name", &self.name).finish()
    }
}

impl AllOf {
    /// All of `verifiers`, in order.
    pub fn new(verifiers: Vec<Box<dyn Verifier>>) -> Self {
        let name = verifiers.iter().map(|v| v.name()).collect::<Vec<_>>().join("+");
        Self { verifiers, name }
    }
}

impl Verifier for AllOf {
    fn name(&self) -> &str {
        &self.name
    }

    fn verify(&mut self, check: &Check, evidence: &Evidence<'_>) -> Result<Judgement> {
        let mut reasons = Vec::new();
        let mut last = None;
        for v in &mut self.verifiers {
            let j = v.verify(check, evidence)?;
            reasons.push(format!("{}: {}", v.name(), j.rationale));
            let stop = j.verdict != Verdict::Pass;
            last = Some(j);
            if stop {
                break;
            }
        }
        let mut j = last.unwrap_or_else(|| Judgement::not_run("no verifier to ask"));
        j.rationale = reasons.join("; ");
        Ok(j)
    }

    fn take_exchanges(&mut self) -> Vec<serde_json::Value> {
        self.verifiers.iter_mut().flat_map(|v| v.take_exchanges()).collect()
    }
}

#[cfg(test)]
mod tests {
    use capstan_robots::{CameraIntrinsics, DepthConvention, DepthImage, Image, Observation, look_at};
    use nalgebra::Isometry3;

    use super::*;
    use crate::{PartFront, StepState};

    fn obs(aperture: f64) -> Observation {
        let depth = DepthImage { depth_m: Image::filled(8, 8, 1.0), convention: DepthConvention::ZDepth };
        Observation::new(
            Image::filled(8, 8, 0),
            depth,
            CameraIntrinsics::iphone_resized(8, 8),
            Isometry3::identity(),
            aperture,
            0.0,
        )
    }

    fn step(x: f64, aperture: f64, command: f64) -> StepState {
        // The grasp point at (x, 0, 0.5): the camera 17.5 cm behind it along world x.
        let camera = look_at(&Point3::new(x - 0.175, 0.0, 0.54), &Point3::new(x + 1.0, 0.0, 0.54));
        StepState { world_from_camera: camera, gripper_aperture: aperture, gripper_command: command }
    }

    fn judge(check: &Check, steps: &[StepState], after: &Observation) -> Verdict {
        let evidence = Evidence { before: None, during: None, after, steps };
        GripperVerifier::default().verify(check, &evidence).unwrap().verdict
    }

    fn judge_change(check: &Check, before: Option<&Observation>, after: &Observation) -> Verdict {
        let evidence = Evidence { before, during: None, after, steps: &[] };
        GripperVerifier::default().verify(check, &evidence).unwrap().verdict
    }

    #[test]
    fn a_pick_passes_only_with_something_between_the_fingers() {
        let check = Check::new("pick", "red mug");
        let closed_on_mug = [step(0.0, 1.0, 1.0), step(0.0, 0.4, 0.0)];
        assert_eq!(judge(&check, &closed_on_mug, &obs(0.4)), Verdict::Pass);
        let closed_on_nothing = [step(0.0, 1.0, 1.0), step(0.0, 0.01, 0.0)];
        assert_eq!(judge(&check, &closed_on_nothing, &obs(0.0)), Verdict::Fail);
        assert_eq!(judge(&check, &[step(0.0, 1.0, 1.0)], &obs(1.0)), Verdict::Fail, "never closed");
    }

    #[test]
    fn open_and_close_are_judged_by_the_hand_path_from_the_handle() {
        // The handle at x = 0.3; the arm started at x = 0 (out is -x).
        let mut open = Check::new("open", "top drawer");
        open.anchor_world_m = Some([0.3, 0.0, 0.5]);
        let pulled = [step(0.0, 1.0, 1.0), step(0.3, 0.3, 0.1), step(0.2, 0.3, 0.1), step(0.1, 0.3, 0.1)];
        assert_eq!(judge(&open, &pulled, &obs(1.0)), Verdict::Pass);
        let slipped = [step(0.0, 1.0, 1.0), step(0.3, 0.0, 0.1), step(0.1, 0.0, 0.1)];
        assert_eq!(judge(&open, &slipped, &obs(1.0)), Verdict::Fail, "closed on nothing");
        let nudged = [step(0.0, 1.0, 1.0), step(0.3, 0.3, 0.1), step(0.25, 0.3, 0.1)];
        assert_eq!(judge(&open, &nudged, &obs(1.0)), Verdict::Fail, "pulled 5 cm");
        let mut close = Check::new("close", "top drawer");
        close.anchor_world_m = Some([0.3, 0.0, 0.5]);
        let pushed = [step(0.0, 1.0, 1.0), step(0.3, 0.6, 0.35), step(0.38, 0.6, 0.35)];
        assert_eq!(judge(&close, &pushed, &obs(1.0)), Verdict::Pass);
        let touched = [step(0.0, 1.0, 1.0), step(0.29, 0.6, 0.35)];
        assert_eq!(judge(&close, &touched, &obs(1.0)), Verdict::Fail);
        assert_eq!(judge(&Check::new("close", "door"), &pushed, &obs(1.0)), Verdict::Uncertain, "no anchor");
        // With the closed front from the map at x = 0.45 (outward -x): the hand must come to it.
        close.front = Some(PartFront { point_world_m: [0.45, 0.0, 0.0], outward_world: [-1.0, 0.0, 0.0] });
        assert_eq!(judge(&close, &pushed, &obs(1.0)), Verdict::Pass, "7 cm out of it");
        let short = [step(0.0, 1.0, 1.0), step(0.3, 0.6, 0.35), step(0.32, 0.6, 0.35)];
        assert_eq!(judge(&close, &short, &obs(1.0)), Verdict::Fail, "13 cm out of it");
        // An already closed door is touched at the front: closed, though nothing moved.
        let at_front = [step(0.0, 1.0, 1.0), step(0.4, 0.6, 0.35)];
        close.anchor_world_m = Some([0.42, 0.0, 0.5]);
        assert_eq!(judge(&close, &at_front, &obs(1.0)), Verdict::Pass, "closed already");
    }

    #[test]
    fn a_drop_needs_an_open_hand_and_something_at_the_release_point() {
        // Looking straight down from 1 m at a floor (depth 1 m) with a 5 cm box at the centre.
        let k = CameraIntrinsics::iphone_resized(64, 64);
        let pose = look_at(&Point3::new(0.0, 0.0, 1.0), &Point3::new(0.0, 0.001, 0.0));
        let mut depth = Image::filled(64, 64, 1.0f32);
        for v in 26..38 {
            for u in 26..38 {
                depth.get_mut(u, v).unwrap()[0] = 0.95;
            }
        }
        let seen = |aperture: f64, depth: Image<f32, 1>| {
            let d = DepthImage { depth_m: depth, convention: DepthConvention::ZDepth };
            Observation::new(Image::filled(64, 64, 0), d, k, pose, aperture, 0.0)
        };
        let mut check = Check::drop("red mug", "table", false);
        check.point_world_m = Some([0.0, 0.0, 0.0]);
        assert_eq!(judge(&check, &[], &seen(1.0, depth.clone())), Verdict::Pass);
        assert_eq!(judge(&check, &[], &seen(0.3, depth)), Verdict::Fail, "still holding");
        assert_eq!(judge(&check, &[], &seen(1.0, Image::filled(64, 64, 1.0))), Verdict::Fail, "nothing landed there");
        check.point_world_m = Some([5.0, 0.0, 0.0]);
        assert_eq!(judge(&check, &[], &seen(1.0, Image::filled(64, 64, 1.0))), Verdict::Uncertain, "out of view");
    }

    #[test]
    fn a_drop_seen_before_and_after_is_judged_by_where_depth_rose() {
        // Looking straight down from 1 m at a floor; the release point 1 m below the camera.
        let k = CameraIntrinsics::iphone_resized(64, 64);
        let pose = look_at(&Point3::new(0.0, 0.0, 1.0), &Point3::new(0.0, 0.001, 0.0));
        let floor = Image::filled(64, 64, 1.0f32);
        let mut landed = floor.clone();
        for v in 26..38 {
            for u in 26..38 {
                landed.get_mut(u, v).unwrap()[0] = 0.95;
            }
        }
        let seen = |depth: &Image<f32, 1>| {
            let d = DepthImage { depth_m: depth.clone(), convention: DepthConvention::ZDepth };
            Observation::new(Image::filled(64, 64, 0), d, k, pose, 1.0, 0.0)
        };
        let mut check = Check::drop("red mug", "bin", true);
        check.point_world_m = Some([0.0, 0.0, 0.0]);
        assert_eq!(judge_change(&check, Some(&seen(&floor)), &seen(&landed)), Verdict::Pass);
        assert_eq!(judge_change(&check, Some(&seen(&floor)), &seen(&floor)), Verdict::Fail, "nothing landed");
        // Something already there, nothing new: the frame after alone would have passed it.
        assert_eq!(judge_change(&check, Some(&seen(&landed)), &seen(&landed)), Verdict::Fail, "nothing new");
        assert_eq!(judge_change(&check, None, &seen(&landed)), Verdict::Pass);
    }

    #[test]
    fn all_of_stops_at_the_first_no() {
        let mut both = AllOf::new(vec![Box::new(GripperVerifier::default()), Box::new(GripperVerifier::default())]);
        assert_eq!(both.name(), "gripper+gripper");
        let check = Check::new("pick", "red mug");
        let steps = [step(0.0, 0.01, 0.0)];
        let after = obs(0.0);
        let j = both.verify(&check, &Evidence { before: None, during: None, after: &after, steps: &steps }).unwrap();
        assert_eq!(j.verdict, Verdict::Fail);
        assert_eq!(j.rationale.matches("gripper:").count(), 1, "{}", j.rationale);
    }
}
