//! A software rasteriser for RGB, z-depth and segmentation from the wrist camera.
//!
//! Perspective-correct, z-buffered, two-sided Lambert shading with procedural textures evaluated
//! in each object's own frame (so a texture moves with its object). Shading is deferred until the
//! depth test is done, so that each visible pixel is shaded once, eight at a time. It runs every
//! control step: once its buffers exist it allocates only the three images it hands over.

use capstan_robots::{CameraIntrinsics, DepthConvention, DepthImage, Image, RgbImage, SegmentationImage};
use nalgebra::{Isometry3, Point3, Vector3};

use crate::mesh::Mesh;

/// A procedural surface pattern, in metres of the object's frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pattern {
    /// One colour.
    Solid,
    /// A 3D checkerboard of cell size `cell_m`.
    Checker {
        /// Cell edge length.
        cell_m: f32,
    },
    /// Stripes across `axis` (0 = x, 1 = y, 2 = z) with period `period_m`.
    Stripes {
        /// Stripe period.
        period_m: f32,
        /// The axis the stripes vary along.
        axis: usize,
    },
    /// Value noise of feature size `scale_m`.
    Noise {
        /// Feature size.
        scale_m: f32,
    },
    /// Wood-like rings: stripes along x bent by noise.
    Wood {
        /// Ring period.
        period_m: f32,
    },
}

impl Pattern {
    /// The name of every kind of pattern, in the order of [`kind`](Self::kind)'s variants.
    pub const KINDS: [&'static str; 5] = ["solid", "checker", "stripes", "noise", "wood"];

    /// The pattern's kind, without its sizes: one of [`KINDS`](Self::KINDS).
    pub fn kind(&self) -> &'static str {
        match self {
            Pattern::Solid => Self::KINDS[0],
            Pattern::Checker { .. } => Self::KINDS[1],
            Pattern::Stripes { .. } => Self::KINDS[2],
            Pattern::Noise { .. } => Self::KINDS[3],
            Pattern::Wood { .. } => Self::KINDS[4],
        }
    }
}

/// How a surface looks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Material {
    /// Main colour, linear 0..1.
    pub base: [f32; 3],
    /// Second colour of the pattern.
    pub accent: [f32; 3],
    /// The pattern mixing the two.
    pub pattern: Pattern,
}

impl Material {
    /// A one-colour material.
    pub fn solid(base: [f32; 3]) -> Self {
        Self { base, accent: base, pattern: Pattern::Solid }
    }

    /// The albedo of up to [`LANES`] surface points at once (`p` per axis, in the object's
    /// frame). Each lane does exactly the arithmetic of one point, in loops without branches
    /// that the compiler turns into SIMD instructions.
    fn albedo_lanes(&self, p: &[Lanes; 3]) -> [Lanes; 3] {
        let mut t: Lanes = [0.0; LANES];
        match self.pattern {
            Pattern::Solid => return self.base.map(|c| [c; LANES]),
            Pattern::Checker { cell_m } => {
                let inv = 1.0 / cell_m;
                for l in 0..LANES {
                    let c = floor_i32(p[0][l] * inv) + floor_i32(p[1][l] * inv) + floor_i32(p[2][l] * inv);
                    t[l] = if c & 1 == 1 { 1.0 } else { 0.0 };
                }
            }
            Pattern::Stripes { period_m, axis } => {
                let x = &p[axis.min(2)];
                for l in 0..LANES {
                    let x = x[l] / period_m;
                    #[allow(clippy::cast_precision_loss)]
                    let frac = x - floor_i32(x) as f32;
                    t[l] = if frac < 0.5 { 1.0 } else { 0.0 };
                }
            }
            Pattern::Noise { scale_m } => {
                for l in 0..LANES {
                    t[l] = value_noise(Vector3::new(p[0][l], p[1][l], p[2][l]) / scale_m);
                }
            }
            Pattern::Wood { period_m } => {
                let scale = period_m * 3.0;
                for l in 0..LANES {
                    let n = value_noise(Vector3::new(p[0][l], p[1][l], p[2][l]) / scale);
                    let x = (p[0][l] + 0.6 * period_m * n) / period_m;
                    // A triangle wave: the look of rings without a sine per pixel.
                    #[allow(clippy::cast_precision_loss)]
                    let f = x - floor_i32(x) as f32;
                    t[l] = 1.0 - 2.0 * (f - 0.5).abs();
                }
            }
        }
        let mut out = [[0.0; LANES]; 3];
        for (c, channel) in out.iter_mut().enumerate() {
            let (a, b) = (self.base[c], self.accent[c]);
            for l in 0..LANES {
                channel[l] = a + (b - a) * t[l];
            }
        }
        out
    }
}

/// How many pixels are shaded together.
const LANES: usize = 8;

/// One value per pixel shaded together.
type Lanes = [f32; LANES];

/// Rounds to the nearest integer (ties to even) for `|x| < 2^22` by the float-bias trick: adding
/// 1.5 * 2^23 puts the integer in the low mantissa bits. Rust's saturating `as i32` costs several
/// instructions on baseline x86-64 and ran several times per pixel.
#[inline(always)]
#[allow(clippy::cast_possible_wrap)]
fn round_i32(x: f32) -> i32 {
    const BIAS: f32 = 12_582_912.0;
    (x + BIAS).to_bits() as i32 - BIAS.to_bits() as i32
}

/// `floor` for texture coordinates (`|x| < 2^22`); exact except that values within an ulp of an
/// integer may land on either side, which no texture can show.
#[inline(always)]
fn floor_i32(x: f32) -> i32 {
    round_i32(x - 0.5)
}

#[allow(clippy::cast_sign_loss)]
#[inline(always)]
fn hash2(x: i32, y: i32) -> f32 {
    let mut h = (x as u32).wrapping_mul(0x8da6_b343) ^ (y as u32).wrapping_mul(0xd816_3841);
    h ^= h >> 13;
    h = h.wrapping_mul(0x5bd1_e995);
    h ^= h >> 15;
    #[allow(clippy::cast_precision_loss)]
    let v = (h & 0xffff) as f32 / 65535.0;
    v
}

/// Bilinear value noise in `[0, 1]` over a plane slanted through the three axes, so that every
/// face of an object gets variation at half the cost of 3D noise (it runs per pixel).
#[inline(always)]
fn value_noise(p: Vector3<f32>) -> f32 {
    let (u, v) = (p.x + 0.62 * p.z, p.y - 0.47 * p.z);
    let (x, y) = (floor_i32(u), floor_i32(v));
    #[allow(clippy::cast_precision_loss)]
    let (tu, tv) = (u - x as f32, v - y as f32);
    let (su, sv) = (tu * tu * (3.0 - 2.0 * tu), tv * tv * (3.0 - 2.0 * tv));
    let lerp = |a: f32, b: f32, t: f32| a + (b - a) * t;
    let c = |dx, dy| hash2(x + dx, y + dy);
    lerp(lerp(c(0, 0), c(1, 0), su), lerp(c(0, 1), c(1, 1), su), sv)
}

/// One mesh to draw.
#[derive(Debug, Clone, Copy)]
pub struct RenderItem<'a> {
    /// The mesh, in its own frame.
    pub mesh: &'a Mesh,
    /// Where the mesh is.
    pub world_from_mesh: Isometry3<f32>,
    /// Its look.
    pub material: &'a Material,
    /// Segmentation id written for its pixels (0 = background).
    pub segmentation_id: u16,
}

/// Lighting of a scene.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lighting {
    /// Unit direction towards the light, world frame.
    pub towards_light_world: Vector3<f32>,
    /// Ambient term, 0..1.
    pub ambient: f32,
    /// Colour of pixels that hit nothing.
    pub background: [f32; 3],
}

impl Default for Lighting {
    fn default() -> Self {
        Self {
            towards_light_world: Vector3::new(0.3, -0.4, 1.0).normalize(),
            ambient: 0.35,
            background: [0.55, 0.6, 0.68],
        }
    }
}

/// The images of one render.
#[derive(Debug, Clone)]
pub struct Frame {
    /// Colour.
    pub rgb: RgbImage,
    /// Z-depth in metres, 0 where nothing was hit.
    pub depth: DepthImage,
    /// Segmentation ids.
    pub segmentation: SegmentationImage,
}

/// A vertex after transformation: camera-frame position plus attributes for shading.
#[derive(Debug, Clone, Copy)]
struct ClipVertex {
    cam: Point3<f32>,
    local: Point3<f32>,
    /// Diffuse light at the vertex (Gouraud shading: lighting per vertex, texture per pixel).
    light: f32,
}

impl ClipVertex {
    fn lerp(&self, o: &Self, t: f32) -> Self {
        Self {
            cam: self.cam + (o.cam - self.cam) * t,
            local: self.local + (o.local - self.local) * t,
            light: self.light + (o.light - self.light) * t,
        }
    }
}

/// Reusable rasteriser state, so that a render allocates only the images it returns.
#[derive(Debug, Default)]
pub struct Renderer {
    cam_vertices: Vec<Point3<f32>>,
    gbuffer: Vec<[f32; 4]>,
    surface: Vec<u16>,
}

/// The buffers one render draws into, row-major. Shading is deferred: the depth test stores the
/// nearest surface's point and light per pixel, and each visible pixel is shaded once at the
/// end, [`LANES`] neighbours of one surface together.
struct Target<'a> {
    /// Z-depth, m; infinite where nothing was hit yet.
    zbuffer: Vec<f32>,
    seg: Vec<u16>,
    /// Which item's surface a pixel shows: its index plus one, 0 for none.
    surface: &'a mut [u16],
    /// The visible point in its object's frame and its diffuse light, divided through by z.
    gbuffer: &'a mut [[f32; 4]],
}

const NEAR_M: f32 = 0.01;

impl Renderer {
    /// A renderer; buffers are sized on first use.
    pub fn new() -> Self {
        Self::default()
    }

    /// Renders the items from a camera at `world_from_camera` (optical frame).
    ///
    /// # Panics
    /// With more than 65,535 items (their index is kept in 16 bits per pixel).
    pub fn render(
        &mut self,
        intrinsics: &CameraIntrinsics,
        world_from_camera: &Isometry3<f32>,
        items: &[RenderItem<'_>],
        lighting: &Lighting,
    ) -> Frame {
        let (w, h) = (intrinsics.width as usize, intrinsics.height as usize);
        let n = w * h;
        self.surface.clear();
        self.surface.resize(n, 0);
        self.gbuffer.resize(n, [0.0; 4]);
        let mut target = Target {
            zbuffer: vec![f32::INFINITY; n],
            seg: vec![0; n],
            surface: &mut self.surface,
            gbuffer: &mut self.gbuffer,
        };
        let camera_from_world = world_from_camera.inverse();
        for (i, item) in items.iter().enumerate() {
            let surface_id = u16::try_from(i + 1).expect("fewer than 65,536 items to draw");
            draw(&mut self.cam_vertices, &mut target, intrinsics, &camera_from_world, item, lighting, surface_id);
        }
        let mut rgb = to_srgb8(lighting.background).repeat(n);
        shade_visible(&mut rgb, target.surface, target.gbuffer, items);
        // The z-buffer becomes the depth image in place: 0 where nothing was hit.
        let mut depth = target.zbuffer;
        for z in &mut depth {
            if !z.is_finite() {
                *z = 0.0;
            }
        }
        #[allow(clippy::cast_possible_truncation)]
        let (wu, hu) = (w as u32, h as u32);
        Frame {
            rgb: Image::from_vec(wu, hu, rgb).expect("buffer sized to the image"),
            depth: DepthImage {
                depth_m: Image::from_vec(wu, hu, depth).expect("buffer sized to the image"),
                convention: DepthConvention::ZDepth,
            },
            segmentation: Image::from_vec(wu, hu, target.seg).expect("buffer sized to the image"),
        }
    }
}

/// Ambient plus Lambert light for a unit vertex normal, `towards_light` in the mesh frame.
fn vertex_light(normal: &Vector3<f32>, towards_light: &Vector3<f32>, ambient: f32) -> f32 {
    ambient + (1.0 - ambient) * normal.dot(towards_light).max(0.0)
}

fn draw(
    cam_vertices: &mut Vec<Point3<f32>>,
    target: &mut Target<'_>,
    k: &CameraIntrinsics,
    camera_from_world: &Isometry3<f32>,
    item: &RenderItem<'_>,
    lighting: &Lighting,
    surface_id: u16,
) {
    let camera_from_mesh = camera_from_world * item.world_from_mesh;
    let mesh_from_world = item.world_from_mesh.inverse();
    let light_local = mesh_from_world.rotation * lighting.towards_light_world;
    cam_vertices.clear();
    cam_vertices.extend(item.mesh.positions.iter().map(|p| camera_from_mesh * p));
    let seg_id = item.segmentation_id;
    for tri in &item.mesh.triangles {
        let v = tri.map(|i| ClipVertex {
            cam: cam_vertices[i as usize],
            local: item.mesh.positions[i as usize],
            light: vertex_light(&item.mesh.normals[i as usize], &light_local, lighting.ambient),
        });
        if v.iter().all(|x| x.cam.z < NEAR_M) {
            continue;
        }
        // Every mesh is wound with its visible side outward (open meshes such as a mug's
        // inside have their own inward-facing triangles), so back faces can be culled.
        let face = (v[1].cam - v[0].cam).cross(&(v[2].cam - v[0].cam));
        if face.dot(&v[0].cam.coords) >= 0.0 {
            continue;
        }
        if v.iter().all(|x| x.cam.z >= NEAR_M) {
            raster(target, k, &v, seg_id, surface_id);
            continue;
        }
        // Clip against the near plane (Sutherland-Hodgman with one plane), then fan.
        let mut poly = [v[0]; 4];
        let mut count = 0;
        for i in 0..3 {
            let (a, b) = (v[i], v[(i + 1) % 3]);
            let (ina, inb) = (a.cam.z >= NEAR_M, b.cam.z >= NEAR_M);
            if ina {
                poly[count] = a;
                count += 1;
            }
            if ina != inb {
                let t = (NEAR_M - a.cam.z) / (b.cam.z - a.cam.z);
                poly[count] = a.lerp(&b, t);
                count += 1;
            }
        }
        for i in 1..count.saturating_sub(1) {
            raster(target, k, &[poly[0], poly[i], poly[i + 1]], seg_id, surface_id);
        }
    }
}

#[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss, clippy::cast_precision_loss)]
fn raster(target: &mut Target<'_>, k: &CameraIntrinsics, v: &[ClipVertex; 3], seg_id: u16, surface_id: u16) {
    let (fx, fy, cx, cy) = (k.fx as f32, k.fy as f32, k.cx as f32, k.cy as f32);
    let sx = v.map(|x| fx * x.cam.x / x.cam.z + cx);
    let sy = v.map(|x| fy * x.cam.y / x.cam.z + cy);
    let area = (sx[1] - sx[0]) * (sy[2] - sy[0]) - (sx[2] - sx[0]) * (sy[1] - sy[0]);
    if area.abs() < 1e-9 {
        return;
    }
    let (w, h) = (k.width as usize, k.height as usize);
    let minx = sx.iter().copied().fold(f32::MAX, f32::min).floor().max(0.0) as usize;
    let maxx = (sx.iter().copied().fold(f32::MIN, f32::max).ceil().min(w as f32)) as usize;
    let miny = sy.iter().copied().fold(f32::MAX, f32::min).floor().max(0.0) as usize;
    let maxy = (sy.iter().copied().fold(f32::MIN, f32::max).ceil().min(h as f32)) as usize;
    if minx >= maxx || miny >= maxy {
        return;
    }
    let inv_area = 1.0 / area;
    let iz = v.map(|x| 1.0 / x.cam.z);
    // Per vertex: 1/z, then local position and light divided by z (perspective-correct).
    let attr: [[f32; 5]; 3] = std::array::from_fn(|k| {
        let (q, l) = (v[k].local, v[k].light);
        [iz[k], q.x * iz[k], q.y * iz[k], q.z * iz[k], l * iz[k]]
    });
    // Barycentrics are affine in the pixel position: step them instead of recomputing.
    let (db0_dx, db0_dy) = ((sy[1] - sy[2]) * inv_area, (sx[2] - sx[1]) * inv_area);
    let (db1_dx, db1_dy) = ((sy[2] - sy[0]) * inv_area, (sx[0] - sx[2]) * inv_area);
    let x0 = minx as f32 + 0.5;
    let y0 = miny as f32 + 0.5;
    let b0_origin = ((sx[1] - x0) * (sy[2] - y0) - (sx[2] - x0) * (sy[1] - y0)) * inv_area;
    let b1_origin = ((sx[2] - x0) * (sy[0] - y0) - (sx[0] - x0) * (sy[2] - y0)) * inv_area;
    let db2_dx = -(db0_dx + db1_dx);
    let span = (maxx - minx) as f32;
    for (row, py) in (miny..maxy).enumerate() {
        let r = row as f32;
        let row_b0 = b0_origin + r * db0_dy;
        let row_b1 = b1_origin + r * db1_dy;
        // The covered pixels of a row form one interval: intersect the three half-lines
        // where each barycentric is non-negative, widened by a pixel; the exact test below
        // decides the borders. This skips the empty part of huge (clipped) triangles.
        let (mut lo, mut hi) = (0.0f32, span);
        for (b, db) in [(row_b0, db0_dx), (row_b1, db1_dx), (1.0 - row_b0 - row_b1, db2_dx)] {
            if db > 1e-12 {
                lo = lo.max(-b / db - 1.0);
            } else if db < -1e-12 {
                hi = hi.min(-b / db + 1.0);
            } else if b < 0.0 {
                hi = -1.0;
            }
        }
        if hi < lo {
            continue;
        }
        let k_lo = lo.max(0.0) as usize;
        let k_hi = (hi.min(span) as usize + 1).min(maxx - minx);
        let mut b0 = row_b0 + k_lo as f32 * db0_dx;
        let mut b1 = row_b1 + k_lo as f32 * db1_dx;
        // 1/z and attribute/z are affine in screen space too: step them along the row.
        let at = |b0: f32, b1: f32| -> [f32; 5] {
            let b2 = 1.0 - b0 - b1;
            std::array::from_fn(|j| b0 * attr[0][j] + b1 * attr[1][j] + b2 * attr[2][j])
        };
        let mut a = at(b0, b1);
        let a_next = at(b0 + db0_dx, b1 + db1_dx);
        let da: [f32; 5] = std::array::from_fn(|j| a_next[j] - a[j]);
        let (start, end) = (py * w + minx + k_lo, py * w + minx + k_hi);
        if row_hidden(&target.zbuffer[start..end], a[0], da[0]) {
            continue;
        }
        let zrow = &mut target.zbuffer[start..end];
        let srow = &mut target.seg[start..end];
        let surface_row = &mut target.surface[start..end];
        let gbuffer_row = &mut target.gbuffer[start..end];
        for (((zp, sp), surface), g) in
            zrow.iter_mut().zip(srow.iter_mut()).zip(surface_row.iter_mut()).zip(gbuffer_row.iter_mut())
        {
            let (c0, c1) = (b0, b1);
            let cur = a;
            b0 += db0_dx;
            b1 += db1_dx;
            for j in 0..5 {
                a[j] += da[j];
            }
            if c0 < 0.0 || c1 < 0.0 || 1.0 - c0 - c1 < 0.0 {
                continue;
            }
            let z = 1.0 / cur[0];
            if z >= *zp {
                continue;
            }
            *zp = z;
            *sp = seg_id;
            *surface = surface_id;
            *g = [cur[1] * z, cur[2] * z, cur[3] * z, cur[4] * z];
        }
    }
}

/// Whether everything already drawn in a row's span is nearer than the triangle anywhere on it,
/// so that the depth test would reject every pixel: 1/z is affine along the row, so the
/// triangle is nearest at one end of the span, `inverse_z` being 1/z at its first pixel and
/// `d_inverse_z` its step. The margin of 0.1% covers the rounding of the stepped 1/z many
/// times over; skipping such a row writes nothing the test would have written. Short spans are
/// not worth the look.
fn row_hidden(zrow: &[f32], inverse_z: f32, d_inverse_z: f32) -> bool {
    const SHORTEST_PX: usize = 16;
    if zrow.len() < SHORTEST_PX {
        return false;
    }
    #[allow(clippy::cast_precision_loss)]
    let at_end = inverse_z + (zrow.len() - 1) as f32 * d_inverse_z;
    let nearest_m = 1.0 / inverse_z.max(at_end);
    let farthest_drawn_m = zrow.iter().fold(0.0f32, |m, &z| if z > m { z } else { m });
    farthest_drawn_m < nearest_m * (1.0 - 1e-3)
}

/// Shades every pixel that shows a surface, in runs of up to [`LANES`] neighbouring pixels of
/// one surface (so of one material).
fn shade_visible(rgb: &mut [u8], surface: &[u16], gbuffer: &[[f32; 4]], items: &[RenderItem<'_>]) {
    let gamma: &GammaTable = &GAMMA;
    let n = surface.len();
    let mut i = 0;
    while i < n {
        let s = surface[i];
        if s == 0 {
            i += 1;
            continue;
        }
        let mut j = i + 1;
        while j < n && j - i < LANES && surface[j] == s {
            j += 1;
        }
        shade_run(items[usize::from(s) - 1].material, gamma, &gbuffer[i..j], &mut rgb[3 * i..3 * j]);
        i = j;
    }
}

/// Shades up to [`LANES`] pixels of one material: `g` their G-buffer entries, `rgb` their colour.
fn shade_run(material: &Material, gamma: &GammaTable, g: &[[f32; 4]], rgb: &mut [u8]) {
    let mut p = [[0.0; LANES]; 3];
    let mut light = [0.0; LANES];
    for (l, e) in g.iter().enumerate() {
        (p[0][l], p[1][l], p[2][l], light[l]) = (e[0], e[1], e[2], e[3]);
    }
    let albedo = material.albedo_lanes(&p);
    let mut index = [[0usize; LANES]; 3];
    for (channel, albedo) in index.iter_mut().zip(&albedo) {
        for l in 0..LANES {
            channel[l] = GammaTable::index(albedo[l] * light[l]);
        }
    }
    for (l, px) in rgb.chunks_exact_mut(3).enumerate() {
        px.copy_from_slice(&index.map(|c| gamma.0[c[l]]));
    }
}

#[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
fn to_srgb8(c: [f32; 3]) -> [u8; 3] {
    let g = |x: f32| (x.clamp(0.0, 1.0).sqrt() * 255.0 + 0.5) as u8;
    [g(c[0]), g(c[1]), g(c[2])]
}

/// A square-root gamma table: three square roots per pixel were a large part of the frame.
#[derive(Debug)]
struct GammaTable([u8; GAMMA_STEPS + 1]);

const GAMMA_STEPS: usize = 4096;

/// Built once; each draw call dereferences it once, not per pixel.
static GAMMA: std::sync::LazyLock<GammaTable> = std::sync::LazyLock::new(GammaTable::default);

impl Default for GammaTable {
    fn default() -> Self {
        let mut t = [0u8; GAMMA_STEPS + 1];
        for (i, v) in t.iter_mut().enumerate() {
            #[allow(clippy::cast_precision_loss)]
            let x = i as f32 / GAMMA_STEPS as f32;
            *v = to_srgb8([x, 0.0, 0.0])[0];
        }
        Self(t)
    }
}

impl GammaTable {
    /// The table entry of a linear value.
    #[inline]
    #[allow(clippy::cast_sign_loss, clippy::cast_precision_loss)]
    fn index(x: f32) -> usize {
        round_i32(x.clamp(0.0, 1.0) * GAMMA_STEPS as f32) as usize
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn look_down(height: f32) -> Isometry3<f32> {
        // Optical z along world -z, optical x along world x.
        let rot = nalgebra::UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f32::consts::PI);
        Isometry3::from_parts(nalgebra::Translation3::new(0.0, 0.0, height), rot)
    }

    #[test]
    fn depth_of_a_plane_is_exact_and_segmentation_is_set() {
        let k = CameraIntrinsics::iphone_resized(64, 64);
        let quad = Mesh::quad(5.0, 5.0);
        let mat = Material::solid([0.5, 0.5, 0.5]);
        let items =
            [RenderItem { mesh: &quad, world_from_mesh: Isometry3::identity(), material: &mat, segmentation_id: 7 }];
        let frame = Renderer::new().render(&k, &look_down(0.8), &items, &Lighting::default());
        for v in 0..64 {
            for u in 0..64 {
                let d = frame.depth.valid_at(u, v).unwrap();
                assert!((d - 0.8).abs() < 1e-4, "depth {d} at {u},{v}");
                assert_eq!(frame.segmentation.at(u, v), Some(7));
            }
        }
    }

    #[test]
    fn nearer_object_occludes_and_projects_where_expected() {
        let k = CameraIntrinsics::iphone_resized(128, 128);
        let floor = Mesh::quad(5.0, 5.0);
        let cube = Mesh::cuboid(Vector3::new(0.05, 0.05, 0.05));
        let mat = Material::solid([0.8, 0.2, 0.2]);
        let pose = Isometry3::translation(0.1, 0.0, 0.05);
        let items = [
            RenderItem { mesh: &floor, world_from_mesh: Isometry3::identity(), material: &mat, segmentation_id: 1 },
            RenderItem { mesh: &cube, world_from_mesh: pose, material: &mat, segmentation_id: 2 },
        ];
        let cam = look_down(0.6);
        let frame = Renderer::new().render(&k, &cam, &items, &Lighting::default());
        // The top face centre at world (0.1, 0, 0.1) is 0.5 m from the camera.
        let p_cam = cam.inverse() * Point3::new(0.1f32, 0.0, 0.1);
        let px = k.project(&Point3::new(f64::from(p_cam.x), f64::from(p_cam.y), f64::from(p_cam.z))).unwrap();
        let (u, v) = px.index().unwrap();
        assert_eq!(frame.segmentation.at(u, v), Some(2));
        assert!((frame.depth.valid_at(u, v).unwrap() - 0.5).abs() < 1e-3);
        assert_eq!(frame.segmentation.at(2, 2), Some(1));
    }

    #[test]
    fn geometry_behind_the_camera_is_clipped() {
        let k = CameraIntrinsics::iphone_resized(32, 32);
        let quad = Mesh::quad(5.0, 5.0);
        let mat = Material::solid([0.5, 0.5, 0.5]);
        // Camera looking along world +x at height 0.3: the floor spans behind and in front of it.
        let rot = nalgebra::UnitQuaternion::face_towards(&Vector3::x(), &-Vector3::z());
        let cam = Isometry3::from_parts(nalgebra::Translation3::new(0.0, 0.0, 0.3), rot);
        let items =
            [RenderItem { mesh: &quad, world_from_mesh: Isometry3::identity(), material: &mat, segmentation_id: 1 }];
        let frame = Renderer::new().render(&k, &cam, &items, &Lighting::default());
        // Bottom rows see the floor, top rows see the background.
        assert_eq!(frame.segmentation.at(16, 31), Some(1));
        assert_eq!(frame.segmentation.at(16, 0), Some(0));
        assert!(frame.depth.valid_at(16, 0).is_none());
    }
}
