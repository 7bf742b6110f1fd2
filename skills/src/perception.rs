//! Depth-only object perception around a contact anchor: the supporting plane, the object's
//! visible points, its height and its footprint axes. Everything is in the optical camera frame
//! and uses only the depth image, the intrinsics and the anchor.

use capstan_robots::{CameraIntrinsics, DepthImage, Pixel};
use nalgebra::{Matrix3, Point3, SymmetricEigen, Vector3};

use crate::{Result, SkillError};

/// A plane `normal . p + offset = 0`, normal pointing towards the camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SupportPlane {
    /// Unit normal ("up"), camera frame.
    pub normal: Vector3<f64>,
    /// Plane offset, m.
    pub offset: f64,
}

impl SupportPlane {
    /// Signed height of a point above the plane, m.
    pub fn height(&self, p: &Point3<f64>) -> f64 {
        self.normal.dot(&p.coords) + self.offset
    }

    /// The point projected onto the plane.
    pub fn project(&self, p: &Point3<f64>) -> Point3<f64> {
        p - self.normal * self.height(p)
    }
}

/// What depth perception found around the anchor.
#[derive(Debug, Clone, PartialEq)]
pub struct PerceivedObject {
    /// The surface the object stands on.
    pub plane: SupportPlane,
    /// Number of object pixels found.
    pub pixels: usize,
    /// Height of the highest visible point above the plane, m.
    pub top_height_m: f64,
    /// Centre of the visible footprint, on the plane, camera frame.
    pub footprint_center: Point3<f64>,
    /// The footprint's centre moved along the major axis to the centroid of the area it covers:
    /// where a grasp across the narrow side holds the object's bulk rather than halfway along
    /// what sticks out of it (a mug's handle puts the footprint's centre 1 cm off the body's
    /// axis, and fingers closing there pinch a chord and let the mug swing).
    pub bulk_center: Point3<f64>,
    /// Footprint direction of largest extent (unit, in the plane).
    pub major_axis: Vector3<f64>,
    /// Footprint direction of smallest extent (unit, in the plane).
    pub minor_axis: Vector3<f64>,
    /// Extent along the major axis, m.
    pub major_extent_m: f64,
    /// Extent along the minor axis, m.
    pub minor_extent_m: f64,
    /// A narrow, straight part at the top, like a bottle's neck, when the object has one.
    pub neck: Option<Neck>,
}

/// A narrow top part of an object that widens below it: a bottle's neck over its shoulder. A
/// grasp of the body below it must keep the neck beside the palm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Neck {
    /// Height above the plane of the neck's lower end, where the object starts to widen, m.
    pub bottom_height_m: f64,
    /// Centre of the neck's footprint, on the plane, camera frame.
    pub center: Point3<f64>,
    /// The neck's width (its larger footprint extent), m.
    pub width_m: f64,
    /// Height above the plane where, below the neck, the object has reached nearly its full
    /// width: the top of a bottle's body, under its shoulder, m.
    pub shoulder_bottom_height_m: f64,
}

/// A neck is at most this fraction of the object's width.
const NECK_MAX_WIDTH_FRACTION: f64 = 0.65;
/// A neck is straight over at least this much of the object's top, m: a bottle's neck is 2.5 cm
/// or more; a coffee bag's crimped seal, 1.6 cm, is no neck (the bag is grasped as a box).
const NECK_MIN_LENGTH_M: f64 = 0.022;
/// The top band whose width is the neck's, m.
const NECK_TOP_BAND_M: f64 = 0.01;
/// Wider than the neck by this much, the object has started to widen, m.
const NECK_WIDENING_M: f64 = 0.004;
/// Height step of the search for the widening, m.
const NECK_SCAN_STEP_M: f64 = 0.002;
/// Below its neck, the object's body starts where it is this fraction of its full width.
const BODY_WIDTH_FRACTION: f64 = 0.9;
/// Fewest points the neck's top band must show.
const NECK_MIN_POINTS: usize = 8;

/// Tuning of [`perceive_object`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PerceptionParams {
    /// Half size of the image window searched around the anchor, px (default 80).
    pub window_px: u32,
    /// Points farther than this from the anchor are ignored for the plane, m (default 0.3).
    pub plane_radius_m: f64,
    /// Plane inlier distance, m (default 0.004).
    pub plane_inlier_m: f64,
    /// Height above the plane from which a point belongs to an object, m (default 0.005).
    pub object_min_height_m: f64,
    /// Largest depth jump between neighbouring pixels of one object, m (default 0.02).
    pub max_depth_jump_m: f64,
    /// Largest horizontal distance of an object point from the anchor, m (default 0.1).
    pub object_radius_m: f64,
}

impl Default for PerceptionParams {
    fn default() -> Self {
        Self {
            window_px: 80,
            plane_radius_m: 0.3,
            plane_inlier_m: 0.004,
            object_min_height_m: 0.005,
            max_depth_jump_m: 0.02,
            object_radius_m: 0.1,
        }
    }
}

fn err(reason: &str) -> SkillError {
    SkillError::Policy { policy: "geometric".into(), reason: reason.into() }
}

/// A tiny deterministic generator: perception must not depend on global randomness.
struct XorShift(u64);

impl XorShift {
    fn below(&mut self, n: usize) -> usize {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        #[allow(clippy::cast_possible_truncation)]
        let r = (self.0 % n as u64) as usize;
        r
    }
}

fn fit_plane_ransac(
    points: &[Point3<f64>],
    inlier_m: f64,
    accept: &dyn Fn(&SupportPlane) -> bool,
) -> Option<SupportPlane> {
    let plane = best_hypothesis(points, inlier_m, accept, &mut |rng| {
        let (a, b, c) =
            (points[rng.below(points.len())], points[rng.below(points.len())], points[rng.below(points.len())]);
        let n = (b - a).cross(&(c - a)).try_normalize(1e-9)?;
        let n = if n.dot(&(-a.coords)) < 0.0 { -n } else { n };
        Some(SupportPlane { normal: n, offset: -n.dot(&a.coords) })
    })?;
    Some(refine_plane(points, &plane, inlier_m))
}

/// Of 96 hypotheses drawn by `hypothesis` (none when it finds the sample degenerate), the one
/// `accept` takes with the most points within `inlier_m` of it; `None` below 30 points.
fn best_hypothesis(
    points: &[Point3<f64>],
    inlier_m: f64,
    accept: &dyn Fn(&SupportPlane) -> bool,
    hypothesis: &mut dyn FnMut(&mut XorShift) -> Option<SupportPlane>,
) -> Option<SupportPlane> {
    if points.len() < 30 {
        return None;
    }
    let mut rng = XorShift(0x9e37_79b9_7f4a_7c15);
    let mut best: Option<(usize, SupportPlane)> = None;
    for _ in 0..96 {
        let Some(plane) = hypothesis(&mut rng).filter(|p| accept(p)) else { continue };
        let inliers = points.iter().filter(|p| plane.height(p).abs() < inlier_m).count();
        if best.as_ref().is_none_or(|(k, _)| inliers > *k) {
            best = Some((inliers, plane));
        }
    }
    best.map(|(_, plane)| plane)
}

/// The least-squares plane through the inliers of `plane`, its normal on the same side.
fn refine_plane(points: &[Point3<f64>], plane: &SupportPlane, inlier_m: f64) -> SupportPlane {
    let inliers: Vec<&Point3<f64>> = points.iter().filter(|p| plane.height(p).abs() < inlier_m).collect();
    if inliers.len() < 3 {
        return *plane;
    }
    #[allow(clippy::cast_precision_loss)]
    let n_in = inliers.len() as f64;
    let mean = inliers.iter().fold(Vector3::zeros(), |acc, p| acc + p.coords) / n_in;
    let mut cov = Matrix3::zeros();
    for p in &inliers {
        let d = p.coords - mean;
        cov += d * d.transpose();
    }
    let eig = SymmetricEigen::new(cov);
    let (i_min, _) =
        eig.eigenvalues.iter().enumerate().fold((0, f64::MAX), |b, (i, v)| if *v < b.1 { (i, *v) } else { b });
    let mut n = eig.eigenvectors.column(i_min).into_owned();
    if n.dot(&plane.normal) < 0.0 {
        n = -n;
    }
    SupportPlane { normal: n, offset: -n.dot(&mean) }
}

/// The level surface with the most points on it among those `accept` takes: with which way is
/// up known, a support is a height, so every hypothesis is a horizontal plane through one
/// sampled point (a wall seen edge-on, the inside of a drawer's front or an object's side,
/// never wins over the floor for having more points). The winner is refined by least squares
/// unless that tilts it more than [`MAX_SUPPORT_TILT_RAD`] (the points were not one surface).
fn fit_level_plane(
    points: &[Point3<f64>],
    inlier_m: f64,
    up: &Vector3<f64>,
    accept: &dyn Fn(&SupportPlane) -> bool,
) -> Option<SupportPlane> {
    let up = up.try_normalize(1e-9)?;
    let plane = best_hypothesis(points, inlier_m, accept, &mut |rng| {
        let a = points[rng.below(points.len())];
        Some(SupportPlane { normal: up, offset: -up.dot(&a.coords) })
    })?;
    let refined = refine_plane(points, &plane, inlier_m);
    let level = refined.normal.dot(&up).clamp(-1.0, 1.0).acos() <= MAX_SUPPORT_TILT_RAD;
    Some(if level && accept(&refined) { refined } else { plane })
}

/// How far below its support an anchor pointed at an object's foot may lie, m: Pick's depth
/// offset (0.03 m along the ray) and a centimetre.
const ANCHOR_UNDER_SUPPORT_M: f64 = 0.04;

/// Largest tilt of a support from level, rad: what the arm's kinematics can be off by plus a
/// surface that is not quite flat.
const MAX_SUPPORT_TILT_RAD: f64 = 0.1;

/// The depth pixels in a window around an anchor, as camera-frame points.
struct DepthView<'a> {
    depth: &'a DepthImage,
    k: &'a CameraIntrinsics,
    is_self: &'a dyn Fn(u32, u32, f64) -> bool,
    anchor_px: (u32, u32),
    window: (u32, u32, u32, u32),
}

impl<'a> DepthView<'a> {
    fn new(
        depth: &'a DepthImage,
        k: &'a CameraIntrinsics,
        anchor_camera: &Point3<f64>,
        window_px: u32,
        is_self: &'a dyn Fn(u32, u32, f64) -> bool,
    ) -> Result<Self> {
        let px = k.project(anchor_camera).map_err(|_| err("anchor is behind the camera"))?;
        if !k.contains(px) {
            return Err(err("anchor is outside the image"));
        }
        let (au, av) = px.index().ok_or_else(|| err("anchor pixel invalid"))?;
        let (w, h) = (k.width, k.height);
        let window = (
            au.saturating_sub(window_px),
            (au + window_px).min(w - 1),
            av.saturating_sub(window_px),
            (av + window_px).min(h - 1),
        );
        Ok(Self { depth, k, is_self, anchor_px: (au, av), window })
    }

    fn point_at(&self, u: u32, v: u32) -> Option<Point3<f64>> {
        let d = self.depth.valid_at(u, v)?;
        if (self.is_self)(u, v, d) {
            return None;
        }
        Some(self.k.deproject(Pixel::new(f64::from(u) + 0.5, f64::from(v) + 0.5), d, self.depth.convention))
    }

    /// Every `stride`-th point of the window that passes `keep`.
    fn samples(&self, stride: usize, keep: &dyn Fn(&Point3<f64>) -> bool) -> Vec<Point3<f64>> {
        let (u0, u1, v0, v1) = self.window;
        let mut out = Vec::new();
        for v in (v0..=v1).step_by(stride) {
            for u in (u0..=u1).step_by(stride) {
                if let Some(p) = self.point_at(u, v).filter(|p| keep(p)) {
                    out.push(p);
                }
            }
        }
        out
    }

    /// Region growing from the member pixels nearest the anchor (within `seed_radius` px), over
    /// 4-neighbours that are members and within `max_jump_m` in depth of their neighbour.
    fn grow(&self, seed_radius: u32, is_member: &dyn Fn(&Point3<f64>) -> bool, max_jump_m: f64) -> Vec<Point3<f64>> {
        let (u0, u1, v0, v1) = self.window;
        let (au, av) = self.anchor_px;
        let ww = u1 - u0 + 1;
        let mut visited = vec![false; (ww * (v1 - v0 + 1)) as usize];
        let idx = |u: u32, v: u32| ((v - v0) * ww + (u - u0)) as usize;
        let mut queue = std::collections::VecDeque::new();
        for r in 0..=seed_radius {
            for v in av.saturating_sub(r).max(v0)..=(av + r).min(v1) {
                for u in au.saturating_sub(r).max(u0)..=(au + r).min(u1) {
                    if visited[idx(u, v)] {
                        continue;
                    }
                    if let Some(p) = self.point_at(u, v).filter(|p| is_member(p)) {
                        visited[idx(u, v)] = true;
                        queue.push_back((u, v, p));
                    }
                }
            }
            if !queue.is_empty() {
                break;
            }
        }
        let mut points = Vec::new();
        while let Some((u, v, p)) = queue.pop_front() {
            points.push(p);
            let neighbours = [(u.wrapping_sub(1), v), (u + 1, v), (u, v.wrapping_sub(1)), (u, v + 1)];
            for (nu, nv) in neighbours {
                if nu < u0 || nu > u1 || nv < v0 || nv > v1 || visited[idx(nu, nv)] {
                    continue;
                }
                if let Some(q) = self.point_at(nu, nv)
                    && is_member(&q)
                    && (q.z - p.z).abs() < max_jump_m
                {
                    visited[idx(nu, nv)] = true;
                    queue.push_back((nu, nv, q));
                }
            }
        }
        points
    }
}

/// Principal axes and extents of points projected onto a plane.
struct Footprint {
    center: Point3<f64>,
    major: Vector3<f64>,
    minor: Vector3<f64>,
    major_extent_m: f64,
    minor_extent_m: f64,
}

impl Footprint {
    fn of(points: &[Point3<f64>], plane: &SupportPlane, origin: &Point3<f64>) -> Self {
        // Plane coordinates with e1 = camera x in the plane.
        let n = plane.normal;
        let e1 = {
            let x = Vector3::x() - n * n.x;
            if x.norm() > 1e-6 { x.normalize() } else { (Vector3::y() - n * n.y).normalize() }
        };
        let e2 = n.cross(&e1);
        let flat: Vec<(f64, f64)> = points
            .iter()
            .map(|p| {
                let q = plane.project(p) - origin;
                (q.dot(&e1), q.dot(&e2))
            })
            .collect();
        #[allow(clippy::cast_precision_loss)]
        let m = flat.len().max(1) as f64;
        let (mx, my) = flat.iter().fold((0.0, 0.0), |(a, b), (x, y)| (a + x / m, b + y / m));
        let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
        for (x, y) in &flat {
            sxx += (x - mx) * (x - mx);
            sxy += (x - mx) * (y - my);
            syy += (y - my) * (y - my);
        }
        let angle = 0.5 * (2.0 * sxy).atan2(sxx - syy);
        let major = e1 * angle.cos() + e2 * angle.sin();
        let minor = n.cross(&major);
        let extent = |axis: &Vector3<f64>| {
            points.iter().fold((f64::MAX, f64::MIN), |(lo, hi), p| {
                let s = (plane.project(p) - origin).dot(axis);
                (lo.min(s), hi.max(s))
            })
        };
        let (a_lo, a_hi) = extent(&major);
        let (b_lo, b_hi) = extent(&minor);
        let center = origin + major * ((a_lo + a_hi) / 2.0) + minor * ((b_lo + b_hi) / 2.0);
        if a_hi - a_lo >= b_hi - b_lo {
            Self { center, major, minor, major_extent_m: a_hi - a_lo, minor_extent_m: b_hi - b_lo }
        } else {
            Self { center, major: minor, minor: major, major_extent_m: b_hi - b_lo, minor_extent_m: a_hi - a_lo }
        }
    }
}

/// Finds the object the anchor points at, standing on a level surface (`up_camera`: world up in
/// the camera frame). `is_self` marks pixels that show the robot's own gripper at a given
/// depth, which are ignored.
pub fn perceive_object(
    depth: &DepthImage,
    k: &CameraIntrinsics,
    anchor_camera: &Point3<f64>,
    up_camera: &Vector3<f64>,
    params: &PerceptionParams,
    is_self: &dyn Fn(u32, u32, f64) -> bool,
) -> Result<PerceivedObject> {
    let view = DepthView::new(depth, k, anchor_camera, params.window_px, is_self)?;
    let samples = view.samples(3, &|p| (p - anchor_camera).norm() < params.plane_radius_m);
    // The support lies below the anchor, which sits inside the object; an anchor pointed at the
    // object's foot can lie further below it, by up to Pick's depth offset along the ray.
    let below = |slack_m: f64| move |pl: &SupportPlane| pl.height(anchor_camera) >= -slack_m;
    let plane = fit_level_plane(&samples, params.plane_inlier_m, up_camera, &below(0.01))
        .or_else(|| fit_level_plane(&samples, params.plane_inlier_m, up_camera, &below(ANCHOR_UNDER_SUPPORT_M)))
        .ok_or_else(|| err("no support plane found"))?;
    let anchor_on_plane = plane.project(anchor_camera);
    let is_object = |p: &Point3<f64>| {
        plane.height(p) > params.object_min_height_m
            && (plane.project(p) - anchor_on_plane).norm() < params.object_radius_m
    };
    let points = view.grow(8, &is_object, params.max_depth_jump_m);
    if points.len() < 12 {
        return Err(err("no object found at the anchor"));
    }
    let top = points.iter().map(|p| plane.height(p)).fold(f64::MIN, f64::max);
    let fp = Footprint::of(&points, &plane, &anchor_on_plane);
    let neck = find_neck(&points, &plane, &fp, top);
    let bulk_center = fp.center + fp.major * area_centroid_along_m(&points, &plane, &fp);
    Ok(PerceivedObject {
        plane,
        pixels: points.len(),
        top_height_m: top,
        footprint_center: fp.center,
        bulk_center,
        major_axis: fp.major,
        minor_axis: fp.minor,
        major_extent_m: fp.major_extent_m,
        minor_extent_m: fp.minor_extent_m,
        neck,
    })
}

/// Side of the cells of the footprint's area, m.
const AREA_CELL_M: f64 = 0.004;

/// Where along the footprint's major axis (from its centre) the centroid of the area it covers
/// seen from above lies, m: each [`AREA_CELL_M`] cell of the support that a visible point stands
/// over counts once, so that a face seen edge-on (a bag's front from a shelf's front, many pixels
/// over a thin strip) weighs no more than the strip it covers.
fn area_centroid_along_m(points: &[Point3<f64>], plane: &SupportPlane, fp: &Footprint) -> f64 {
    // Ordered, so that the sum (and the episode) is the same from run to run.
    let cells: std::collections::BTreeSet<(i64, i64)> = points
        .iter()
        .map(|p| {
            let q = plane.project(p) - fp.center;
            #[allow(clippy::cast_possible_truncation)]
            let cell =
                ((q.dot(&fp.major) / AREA_CELL_M).floor() as i64, (q.dot(&fp.minor) / AREA_CELL_M).floor() as i64);
            cell
        })
        .collect();
    #[allow(clippy::cast_precision_loss)]
    let mean = cells.iter().map(|(a, _)| (*a as f64 + 0.5) * AREA_CELL_M).sum::<f64>() / cells.len().max(1) as f64;
    mean
}

/// What stands around an object, seen in depth: the points a descending finger could land on.
/// Each is kept as its offset from the object's centre, projected onto the support, and its
/// height above the support. Only what the camera sees is known: what an overhang hides reads as
/// free, but the overhang itself is seen and stands over it.
#[derive(Debug, Clone, Default)]
pub struct Surroundings {
    points: Vec<(Vector3<f64>, f64)>,
}

/// Every this many pixels along each image axis the surroundings are sampled (at 0.3 m a pixel
/// is about 2 mm).
const SURROUNDINGS_STRIDE_PX: usize = 2;

impl Surroundings {
    /// The points of `depth` within `radius_m` of `center` (on `plane`) along the plane, higher
    /// than `min_height_m` above it, leaving out the robot's own gripper (`is_self`).
    pub fn around(
        depth: &DepthImage,
        k: &CameraIntrinsics,
        plane: &SupportPlane,
        center: &Point3<f64>,
        radius_m: f64,
        min_height_m: f64,
        is_self: &dyn Fn(u32, u32, f64) -> bool,
    ) -> Self {
        let mut points = Vec::new();
        for v in (0..k.height).step_by(SURROUNDINGS_STRIDE_PX) {
            for u in (0..k.width).step_by(SURROUNDINGS_STRIDE_PX) {
                let Some(d) = depth.valid_at(u, v) else { continue };
                if is_self(u, v, d) {
                    continue;
                }
                let p = k.deproject(Pixel::new(f64::from(u) + 0.5, f64::from(v) + 0.5), d, depth.convention);
                let h = plane.height(&p);
                let offset = plane.project(&p) - center;
                if h > min_height_m && offset.norm() < radius_m {
                    points.push((offset, h));
                }
            }
        }
        Self { points }
    }

    /// How far the nearest point higher than `above_m` stands from the rectangle on the support
    /// centred `offset` from the object's centre, `half_along_m` either way along the unit
    /// `along` and `half_across_m` either way across it (in the plane): 0 when one stands inside
    /// it, infinite when none is seen.
    pub fn clearance_m(
        &self,
        offset: &Vector3<f64>,
        along: &Vector3<f64>,
        across: &Vector3<f64>,
        (half_along_m, half_across_m): (f64, f64),
        above_m: f64,
    ) -> f64 {
        self.points
            .iter()
            .filter(|(_, h)| *h > above_m)
            .map(|(p, _)| {
                let d = p - offset;
                let out_along = (d.dot(along).abs() - half_along_m).max(0.0);
                let out_across = (d.dot(across).abs() - half_across_m).max(0.0);
                out_along.hypot(out_across)
            })
            .fold(f64::INFINITY, f64::min)
    }
}

/// The object's neck: from its top down, the object stays at most [`NECK_MAX_WIDTH_FRACTION`] of
/// its width and no more than [`NECK_WIDENING_M`] wider than its top band for at least
/// [`NECK_MIN_LENGTH_M`], and then widens. Widths are footprint extents of everything above a
/// height, which a view from above (that does not see a neck's sides) measures as well as one
/// from the side. A sphere or a convex blob narrows towards its top but not straight, a box or a
/// can does not narrow: neither has a neck.
fn find_neck(points: &[Point3<f64>], plane: &SupportPlane, fp: &Footprint, top_m: f64) -> Option<Neck> {
    // (height, major coordinate, minor coordinate) of each point.
    let flat: Vec<(f64, f64, f64)> = points
        .iter()
        .map(|p| {
            let q = plane.project(p) - fp.center;
            (plane.height(p), q.dot(&fp.major), q.dot(&fp.minor))
        })
        .collect();
    // The footprint box (major lo, hi, minor lo, hi) of the points above `h`.
    let box_above = |h: f64| {
        let mut n = 0usize;
        let mut b = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for &(z, s, t) in &flat {
            if z >= h {
                n += 1;
                b = (b.0.min(s), b.1.max(s), b.2.min(t), b.3.max(t));
            }
        }
        (n >= NECK_MIN_POINTS).then_some(b)
    };
    let width = |b: (f64, f64, f64, f64)| (b.1 - b.0).max(b.3 - b.2);
    let full_width = fp.major_extent_m.max(fp.minor_extent_m);
    let band = box_above(top_m - NECK_TOP_BAND_M)?;
    let neck_width = width(band);
    if neck_width > NECK_MAX_WIDTH_FRACTION * full_width {
        return None;
    }
    let mut bottom = top_m - NECK_TOP_BAND_M;
    let mut neck_box = band;
    loop {
        let below = bottom - NECK_SCAN_STEP_M;
        if below <= 0.0 {
            // Narrow down to the support: a post, not a neck.
            return None;
        }
        let b = box_above(below)?;
        if width(b) > neck_width + NECK_WIDENING_M {
            break;
        }
        (bottom, neck_box) = (below, b);
    }
    if top_m - bottom < NECK_MIN_LENGTH_M {
        return None;
    }
    let mut shoulder_bottom = bottom;
    while shoulder_bottom > NECK_SCAN_STEP_M
        && box_above(shoulder_bottom).is_none_or(|b| width(b) < BODY_WIDTH_FRACTION * full_width)
    {
        shoulder_bottom -= NECK_SCAN_STEP_M;
    }
    let center =
        fp.center + fp.major * ((neck_box.0 + neck_box.1) / 2.0) + fp.minor * ((neck_box.2 + neck_box.3) / 2.0);
    Some(Neck { bottom_height_m: bottom, center, width_m: width(neck_box), shoulder_bottom_height_m: shoulder_bottom })
}

/// A handle found in depth: the front it stands on and its grip.
#[derive(Debug, Clone, PartialEq)]
pub struct PerceivedHandle {
    /// The front (door or drawer face) behind the handle, normal towards the camera.
    pub front: SupportPlane,
    /// Centre of the grip, camera frame.
    pub grip_center: Point3<f64>,
    /// The grip's long direction in the front plane (unit).
    pub long_axis: Vector3<f64>,
    /// The direction across the grip in the front plane, along which fingers close (unit).
    pub closing_axis: Vector3<f64>,
    /// Extent along the long axis, m.
    pub length_m: f64,
    /// How far the grip stands out of the front, m.
    pub standoff_m: f64,
}

/// Largest distance of a handle's front face from the front, m.
const HANDLE_MAX_PROTRUSION_M: f64 = 0.07;
/// Smallest height above the front for a point to belong to the handle, m.
const HANDLE_MIN_HEIGHT_M: f64 = 0.008;

/// Finds the handle the anchor points at and the front it is mounted on. The handle must show
/// within `search_px` pixels of the anchor (a few for a pointed handle, more when looking for a
/// handle that slipped out of the fingers).
pub fn perceive_handle(
    depth: &DepthImage,
    k: &CameraIntrinsics,
    anchor_camera: &Point3<f64>,
    search_px: u32,
    is_self: &dyn Fn(u32, u32, f64) -> bool,
) -> Result<PerceivedHandle> {
    let view = DepthView::new(depth, k, anchor_camera, 90, is_self)?;
    let samples = view.samples(3, &|p| (p - anchor_camera).norm() < 0.25);
    // The front lies just behind the handle: the anchor (on the grip) stands out of it by a
    // handle's standoff, not by a whole open door's swing.
    let accept = |pl: &SupportPlane| (-0.03..HANDLE_MAX_PROTRUSION_M).contains(&pl.height(anchor_camera));
    let front = fit_plane_ransac(&samples, 0.004, &accept).ok_or_else(|| err("no front found behind the handle"))?;
    let anchor_on_front = front.project(anchor_camera);
    let is_handle = |p: &Point3<f64>| {
        let h = front.height(p);
        h > HANDLE_MIN_HEIGHT_M
            && h < HANDLE_MAX_PROTRUSION_M + 0.02
            && (front.project(p) - anchor_on_front).norm() < 0.15
    };
    let points = view.grow(search_px, &is_handle, 0.015);
    if points.len() < 8 {
        return Err(err("no handle found at the anchor"));
    }
    let top = points.iter().map(|p| front.height(p)).fold(f64::MIN, f64::max);
    let fp = Footprint::of(&points, &front, &anchor_on_front);
    // A round knob has no long axis: close the fingers across the camera's x instead.
    let (long_axis, closing_axis) = if fp.major_extent_m < 1.6 * fp.minor_extent_m {
        let n = front.normal;
        let x = Vector3::x() - n * n.x;
        let x = if x.norm() > 1e-6 { x.normalize() } else { fp.minor };
        (n.cross(&x), x)
    } else {
        (fp.major, fp.minor)
    };
    // The visible face of the grip is its top; its centre is about half a grip thickness deeper.
    let standoff = (top - 0.007).max(HANDLE_MIN_HEIGHT_M);
    Ok(PerceivedHandle {
        front,
        grip_center: fp.center + front.normal * standoff,
        long_axis,
        closing_axis,
        length_m: fp.major_extent_m,
        standoff_m: standoff,
    })
}

/// The front plane in view near `point` (camera frame), which must lie between `min_behind_m` and
/// `max_behind_m` behind the point, ignoring the robot's own pixels and anything standing out of
/// the front (a held handle).
pub fn perceive_front(
    depth: &DepthImage,
    k: &CameraIntrinsics,
    point: &Point3<f64>,
    min_behind_m: f64,
    max_behind_m: f64,
    is_self: &dyn Fn(u32, u32, f64) -> bool,
) -> Result<SupportPlane> {
    let view = DepthView::new(depth, k, point, 110, is_self)?;
    let samples = view.samples(3, &|p| (p - point).norm() < 0.3);
    let accept = |pl: &SupportPlane| (min_behind_m..max_behind_m).contains(&pl.height(point));
    fit_plane_ransac(&samples, 0.004, &accept).ok_or_else(|| err("no front in view"))
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use capstan_robots::{DepthConvention, Image};

    /// Renders the z-depth of a floor at distance `d` with a box of half size `hb` and height
    /// `hz` under the image centre, seen straight down.
    fn synthetic(k: &CameraIntrinsics, d: f64, hb: (f64, f64), hz: f64) -> DepthImage {
        let mut img = Image::filled(k.width, k.height, 0.0f32);
        for v in 0..k.height {
            for u in 0..k.width {
                let ray = k.ray_z1(Pixel::new(f64::from(u) + 0.5, f64::from(v) + 0.5));
                let top = d - hz;
                let p = ray * top;
                let z = if p.x.abs() < hb.0 && p.y.abs() < hb.1 { top } else { d };
                #[allow(clippy::cast_possible_truncation)]
                {
                    img.get_mut(u, v).unwrap()[0] = z as f32;
                }
            }
        }
        DepthImage { depth_m: img, convention: DepthConvention::ZDepth }
    }

    #[test]
    fn finds_plane_height_and_axes_of_a_box() {
        let k = CameraIntrinsics::iphone_resized(224, 224);
        let depth = synthetic(&k, 0.5, (0.02, 0.05), 0.04);
        let anchor = Point3::new(0.0, 0.0, 0.48);
        let obj = perceive_object(&depth, &k, &anchor, &-Vector3::z(), &PerceptionParams::default(), &|_, _, _| false)
            .unwrap();
        assert!((obj.plane.normal - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-3);
        assert!((obj.top_height_m - 0.04).abs() < 2e-3, "top {}", obj.top_height_m);
        // The box is long along camera y and narrow along x.
        assert!(obj.minor_axis.x.abs() > 0.99, "minor {:?}", obj.minor_axis);
        assert!((obj.minor_extent_m - 0.04).abs() < 0.006, "minor extent {}", obj.minor_extent_m);
        assert!((obj.major_extent_m - 0.10).abs() < 0.01, "major extent {}", obj.major_extent_m);
        assert!(obj.footprint_center.x.abs() < 0.004 && obj.footprint_center.y.abs() < 0.004);
    }

    /// World boxes (min and max corners) a camera at `eye` looking at `target` sees: z-depth,
    /// and the camera's pose.
    pub(crate) fn render_boxes(
        k: &CameraIntrinsics,
        eye: Point3<f64>,
        target: Point3<f64>,
        boxes: &[([f64; 3], [f64; 3])],
    ) -> (DepthImage, nalgebra::Isometry3<f64>) {
        let z = (target - eye).normalize();
        let x = z.cross(&Vector3::z()).normalize();
        let y = z.cross(&x);
        let rotation = nalgebra::Rotation3::from_basis_unchecked(&[x, y, z]);
        let world_from_camera = nalgebra::Isometry3::from_parts(
            nalgebra::Translation3::from(eye.coords),
            nalgebra::UnitQuaternion::from_rotation_matrix(&rotation),
        );
        let mut img = Image::filled(k.width, k.height, 0.0f32);
        for v in 0..k.height {
            for u in 0..k.width {
                // Along a ray of unit camera z, the ray parameter is the z-depth.
                let ray = world_from_camera.rotation * k.ray_z1(Pixel::new(f64::from(u) + 0.5, f64::from(v) + 0.5));
                let hit = boxes
                    .iter()
                    .filter_map(|(lo, hi)| {
                        let (mut t0, mut t1) = (0.0f64, f64::MAX);
                        for i in 0..3 {
                            let (a, b) = ((lo[i] - eye[i]) / ray[i], (hi[i] - eye[i]) / ray[i]);
                            t0 = t0.max(a.min(b));
                            t1 = t1.min(a.max(b));
                        }
                        (t0 <= t1).then_some(t0)
                    })
                    .fold(f64::MAX, f64::min);
                #[allow(clippy::cast_possible_truncation)]
                if hit < f64::MAX {
                    img.get_mut(u, v).unwrap()[0] = hit as f32;
                }
            }
        }
        (DepthImage { depth_m: img, convention: DepthConvention::ZDepth }, world_from_camera)
    }

    /// What [`perceive_object`] finds among `boxes` (as for [`render_boxes`]) seen from `eye`
    /// looking at `target`, anchored at the world point `anchor`: the object, the depth image and
    /// the camera's pose.
    pub(crate) fn perceive_seen(
        boxes: &[([f64; 3], [f64; 3])],
        eye: Point3<f64>,
        target: Point3<f64>,
        anchor: Point3<f64>,
    ) -> (PerceivedObject, DepthImage, nalgebra::Isometry3<f64>) {
        let k = CameraIntrinsics::iphone_resized(224, 224);
        let (depth, world_from_camera) = render_boxes(&k, eye, target, boxes);
        let camera_from_world = world_from_camera.inverse();
        let up = camera_from_world.rotation * Vector3::z();
        let obj = perceive_object(
            &depth,
            &k,
            &(camera_from_world * anchor),
            &up,
            &PerceptionParams::default(),
            &|_, _, _| false,
        )
        .unwrap();
        (obj, depth, world_from_camera)
    }

    #[test]
    fn the_bulk_is_a_mugs_body_not_its_handle_nor_a_bags_front_face() {
        // A 6 cm body with a 2.2 cm handle along x: the footprint's centre lies towards the
        // handle (as much as the view shows of it), the bulk's near the body's axis.
        let boxes = [
            ([-0.3, -0.3, -0.02], [0.3, 0.3, 0.0]),
            ([-0.03, -0.03, 0.0], [0.03, 0.03, 0.09]),
            ([0.03, -0.004, 0.03], [0.052, 0.004, 0.085]),
        ];
        let (obj, _, world_from_camera) = perceive_seen(
            &boxes,
            Point3::new(0.0, -0.2, 0.42),
            Point3::new(0.0, 0.0, 0.04),
            Point3::new(0.0, 0.0, 0.07),
        );
        let (footprint, bulk) = (world_from_camera * obj.footprint_center, world_from_camera * obj.bulk_center);
        assert!(footprint.x > 0.004, "footprint centre {footprint:?}");
        assert!(bulk.x.abs() < 0.6 * footprint.x, "bulk centre {bulk:?}, footprint centre {footprint:?}");
        // A bag-like box 12 cm deep seen from in front, nearly level: its front face shows many
        // pixels over a thin strip of the floor, and the bulk stays at the box's centre.
        let boxes = [([-0.3, -0.3, -0.02], [0.3, 0.3, 0.0]), ([-0.04, -0.06, 0.0], [0.04, 0.06, 0.12])];
        let (obj, _, world_from_camera) = perceive_seen(
            &boxes,
            Point3::new(0.0, -0.4, 0.25),
            Point3::new(0.0, 0.0, 0.08),
            Point3::new(0.0, -0.03, 0.08),
        );
        let bulk = world_from_camera * obj.bulk_center;
        assert!(bulk.y.abs() < 0.01, "bag's bulk centre {bulk:?}");
    }

    #[test]
    fn the_support_is_the_level_floor_of_a_drawer_not_its_walls() {
        // A mug-sized box (8 x 8 x 10 cm) in a drawer whose back and sides stand a few
        // centimetres from it: seen from in front and above, the back wall's face shows far
        // more points than the floor, and a fit that does not know up takes it for the support.
        let k = CameraIntrinsics::iphone_resized(224, 224);
        let boxes = [
            ([-0.3, -0.3, -0.02], [0.3, 0.3, 0.0]),
            ([-0.04, -0.04, 0.0], [0.04, 0.04, 0.1]),
            ([-0.3, 0.06, 0.0], [0.3, 0.08, 0.14]),
            ([-0.08, -0.3, 0.0], [-0.06, 0.08, 0.14]),
            ([0.06, -0.3, 0.0], [0.08, 0.08, 0.14]),
        ];
        let (depth, world_from_camera) =
            render_boxes(&k, Point3::new(0.0, -0.2, 0.4), Point3::new(0.0, 0.0, 0.05), &boxes);
        let camera_from_world = world_from_camera.inverse();
        let up = camera_from_world.rotation * Vector3::z();
        let centre = camera_from_world * Point3::new(0.0, 0.0, 0.0);
        // The anchor sits 3 cm behind the pointed surface along the ray, as Pick deprojects it:
        // pointed at the top, and at the foot of the front face (below the floor then).
        for pointed in [Point3::new(0.0, 0.0, 0.1), Point3::new(0.0, -0.04, 0.01)] {
            let p = camera_from_world * pointed;
            let anchor = p + p.coords.normalize() * 0.03;
            let obj = perceive_object(&depth, &k, &anchor, &up, &PerceptionParams::default(), &|_, _, _| false)
                .unwrap_or_else(|e| panic!("pointed at {pointed:?}: {e}"));
            assert!(obj.plane.normal.angle(&up) < 0.02, "pointed at {pointed:?}: normal {:?}", obj.plane.normal);
            assert!(
                obj.plane.height(&centre).abs() < 0.004,
                "pointed at {pointed:?}: floor off by {}",
                obj.plane.height(&centre)
            );
            assert!((obj.top_height_m - 0.1).abs() < 0.01, "pointed at {pointed:?}: top {}", obj.top_height_m);
        }
    }

    /// A bottle-like stack of boxes (body, shoulder, neck) and two look-alikes without a neck, on
    /// a floor, each seen from above and from the side: (name, boxes, whether it has a neck).
    #[allow(clippy::type_complexity)]
    fn necked_and_unnecked() -> Vec<(&'static str, Vec<([f64; 3], [f64; 3])>, bool)> {
        let floor = ([-0.4, -0.4, -0.02], [0.4, 0.4, 0.0]);
        vec![
            (
                "bottle",
                vec![
                    floor,
                    ([-0.028, -0.028, 0.0], [0.028, 0.028, 0.10]),
                    ([-0.019, -0.019, 0.10], [0.019, 0.019, 0.125]),
                    ([-0.012, -0.012, 0.125], [0.012, 0.012, 0.155]),
                ],
                true,
            ),
            ("tall box", vec![floor, ([-0.028, -0.028, 0.0], [0.028, 0.028, 0.155])], false),
            (
                "bag with its seal",
                vec![
                    floor,
                    ([-0.03, -0.06, 0.0], [0.03, 0.06, 0.144]),
                    ([-0.015, -0.057, 0.144], [0.015, 0.057, 0.16]),
                ],
                false,
            ),
        ]
    }

    #[test]
    fn a_bottles_neck_is_found_above_its_shoulder_and_a_box_or_a_bags_seal_is_no_neck() {
        let k = CameraIntrinsics::iphone_resized(224, 224);
        for (name, boxes, necked) in necked_and_unnecked() {
            // From the pre-grasp (the camera 4 cm beside the grasp point, 22 cm over the top)
            // and from a station in front.
            for eye in [Point3::new(0.0, -0.04, 0.38), Point3::new(0.0, -0.3, 0.45)] {
                let (depth, world_from_camera) = render_boxes(&k, eye, Point3::new(0.0, 0.0, 0.08), &boxes);
                let camera_from_world = world_from_camera.inverse();
                let up = camera_from_world.rotation * Vector3::z();
                let anchor = camera_from_world * Point3::new(0.0, 0.0, 0.08);
                let obj = perceive_object(&depth, &k, &anchor, &up, &PerceptionParams::default(), &|_, _, _| false)
                    .unwrap_or_else(|e| panic!("{name} from {eye:?}: {e}"));
                match (obj.neck, necked) {
                    (Some(neck), true) => {
                        assert!(
                            (neck.bottom_height_m - 0.125).abs() < 0.004,
                            "{name} from {eye:?}: neck ends at {}",
                            neck.bottom_height_m
                        );
                        let centre = world_from_camera * neck.center;
                        assert!(centre.x.abs() < 0.004 && centre.y.abs() < 0.004, "{name} from {eye:?}: {centre:?}");
                        assert!((neck.width_m - 0.024).abs() < 0.005, "{name} from {eye:?}: {}", neck.width_m);
                        assert!(
                            (neck.shoulder_bottom_height_m - 0.10).abs() < 0.004,
                            "{name} from {eye:?}: body from {}",
                            neck.shoulder_bottom_height_m
                        );
                    }
                    (None, false) => {}
                    (neck, _) => panic!("{name} from {eye:?}: neck {neck:?}"),
                }
            }
        }
    }

    #[test]
    fn reports_missing_object_and_offscreen_anchor() {
        let k = CameraIntrinsics::iphone_resized(224, 224);
        let flat = synthetic(&k, 0.5, (0.0, 0.0), 0.0);
        let anchor = Point3::new(0.0, 0.0, 0.5);
        assert!(
            perceive_object(&flat, &k, &anchor, &-Vector3::z(), &PerceptionParams::default(), &|_, _, _| false)
                .is_err()
        );
        let off = Point3::new(2.0, 0.0, 0.5);
        assert!(
            perceive_object(&flat, &k, &off, &-Vector3::z(), &PerceptionParams::default(), &|_, _, _| false).is_err()
        );
    }
}
