//! Triangle meshes for rendering, built procedurally.

use nalgebra::{Isometry3, Point3, Vector3};

/// A triangle mesh with per-vertex normals, in its object's frame (z up), metres.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions.
    pub positions: Vec<Point3<f32>>,
    /// Unit vertex normals, one per position.
    pub normals: Vec<Vector3<f32>>,
    /// Vertex indices of each triangle.
    pub triangles: Vec<[u32; 3]>,
}

#[allow(clippy::cast_possible_truncation)]
fn idx(i: usize) -> u32 {
    i as u32
}

impl Mesh {
    /// Appends another mesh placed at `pose`.
    pub fn append(&mut self, other: &Mesh, pose: &Isometry3<f32>) {
        let base = idx(self.positions.len());
        self.positions.extend(other.positions.iter().map(|p| pose * p));
        self.normals.extend(other.normals.iter().map(|n| pose.rotation * n));
        self.triangles.extend(other.triangles.iter().map(|t| [t[0] + base, t[1] + base, t[2] + base]));
    }

    fn push_flat_triangle(&mut self, a: Point3<f32>, b: Point3<f32>, c: Point3<f32>) {
        let n = (b - a).cross(&(c - a));
        let n = if n.norm() > 1e-12 { n.normalize() } else { Vector3::z() };
        let base = idx(self.positions.len());
        self.positions.extend([a, b, c]);
        self.normals.extend([n, n, n]);
        self.triangles.push([base, base + 1, base + 2]);
    }

    /// An axis-aligned box centred at the origin with flat faces.
    pub fn cuboid(half: Vector3<f32>) -> Self {
        let mut m = Self::default();
        let (x, y, z) = (half.x, half.y, half.z);
        let faces: [([f32; 3], [f32; 3], [f32; 3]); 6] = [
            ([1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]),
            ([-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]),
            ([0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]),
            ([0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]),
            ([0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]),
            ([0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]),
        ];
        for (n, a, b) in faces {
            let n = Vector3::from(n);
            let a = Vector3::from(a);
            let b = Vector3::from(b);
            let scale = |v: Vector3<f32>| Vector3::new(v.x * x, v.y * y, v.z * z);
            let c = scale(n);
            let (da, db) = (scale(a), scale(b));
            let corners = [c - da - db, c + da - db, c + da + db, c - da + db];
            let base = idx(m.positions.len());
            m.positions.extend(corners.iter().map(|v| Point3::from(*v)));
            m.normals.extend([n; 4]);
            m.triangles.push([base, base + 1, base + 2]);
            m.triangles.push([base, base + 2, base + 3]);
        }
        m
    }

    /// A surface of revolution about z from a profile of `(radius, z)` points. Each profile
    /// segment gets its own normal, so sharp rims stay sharp; around the axis it is smooth.
    pub fn lathe(profile: &[(f32, f32)], segments: usize) -> Self {
        let mut m = Self::default();
        let segments = segments.max(3);
        for w in profile.windows(2) {
            let ((r0, z0), (r1, z1)) = (w[0], w[1]);
            let (dr, dz) = (r1 - r0, z1 - z0);
            let len = (dr * dr + dz * dz).sqrt();
            if len < 1e-7 {
                continue;
            }
            let (nr, nz) = (dz / len, -dr / len);
            let base = idx(m.positions.len());
            for s in 0..=segments {
                #[allow(clippy::cast_precision_loss)]
                let a = std::f32::consts::TAU * s as f32 / segments as f32;
                let (sa, ca) = a.sin_cos();
                m.positions.push(Point3::new(r0 * ca, r0 * sa, z0));
                m.positions.push(Point3::new(r1 * ca, r1 * sa, z1));
                let n = Vector3::new(nr * ca, nr * sa, nz);
                m.normals.push(n);
                m.normals.push(n);
            }
            for s in 0..idx(segments) {
                let (a0, a1, b0, b1) = (base + 2 * s, base + 2 * s + 1, base + 2 * s + 2, base + 2 * s + 3);
                m.triangles.push([a0, b0, b1]);
                m.triangles.push([a0, b1, a1]);
            }
        }
        m
    }

    /// A closed cylinder about z, centred at the origin.
    pub fn cylinder(radius: f32, half_height: f32, segments: usize) -> Self {
        Self::lathe(&[(0.0, -half_height), (radius, -half_height), (radius, half_height), (0.0, half_height)], segments)
    }

    /// A sphere from `rings` latitude bands.
    pub fn sphere(radius: f32, rings: usize, segments: usize) -> Self {
        Self::capsule(radius, 0.0, rings, segments)
    }

    /// A capsule about z: two hemispheres joined by a cylinder of half length `half_height`.
    pub fn capsule(radius: f32, half_height: f32, rings: usize, segments: usize) -> Self {
        let rings = rings.max(2);
        let mut profile = Vec::with_capacity(2 * rings + 2);
        for i in 0..=rings {
            #[allow(clippy::cast_precision_loss)]
            let a = -std::f32::consts::FRAC_PI_2 + std::f32::consts::FRAC_PI_2 * i as f32 / rings as f32;
            profile.push((radius * a.cos(), radius * a.sin() - half_height));
        }
        for i in 0..=rings {
            #[allow(clippy::cast_precision_loss)]
            let a = std::f32::consts::FRAC_PI_2 * i as f32 / rings as f32;
            profile.push((radius * a.cos(), radius * a.sin() + half_height));
        }
        Self::lathe(&profile, segments)
    }

    /// The convex hull of a point set, with flat faces.
    pub fn convex_hull(points: &[Point3<f32>]) -> Self {
        let pts: Vec<rapier3d::math::Vector> =
            points.iter().map(|p| rapier3d::math::Vector::new(p.x, p.y, p.z)).collect();
        let (verts, tris) = rapier3d::parry::transformation::convex_hull(&pts);
        let centroid =
            verts.iter().fold(Vector3::zeros(), |acc, v| acc + Vector3::new(v.x, v.y, v.z)) / verts.len().max(1) as f32;
        let mut m = Self::default();
        for t in tris {
            let p = |i: u32| {
                let v = verts[i as usize];
                Point3::new(v.x, v.y, v.z)
            };
            let (a, mut b, mut c) = (p(t[0]), p(t[1]), p(t[2]));
            // Orient outward: the face normal must point away from the centroid.
            if (b - a).cross(&(c - a)).dot(&(a.coords - centroid)) < 0.0 {
                std::mem::swap(&mut b, &mut c);
            }
            m.push_flat_triangle(a, b, c);
        }
        m
    }

    /// A flat rectangle in the xy plane facing +z.
    pub fn quad(half_x: f32, half_y: f32) -> Self {
        let n = Vector3::z();
        Self {
            positions: vec![
                Point3::new(-half_x, -half_y, 0.0),
                Point3::new(half_x, -half_y, 0.0),
                Point3::new(half_x, half_y, 0.0),
                Point3::new(-half_x, half_y, 0.0),
            ],
            normals: vec![n; 4],
            triangles: vec![[0, 1, 2], [0, 2, 3]],
        }
    }

    /// Axis-aligned bounds `(min, max)` of the vertices.
    pub fn bounds(&self) -> (Point3<f32>, Point3<f32>) {
        let mut lo = Point3::new(f32::MAX, f32::MAX, f32::MAX);
        let mut hi = Point3::new(f32::MIN, f32::MIN, f32::MIN);
        for p in &self.positions {
            lo = lo.inf(p);
            hi = hi.sup(p);
        }
        (lo, hi)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cuboid_bounds_and_normals() {
        let m = Mesh::cuboid(Vector3::new(0.1, 0.2, 0.3));
        let (lo, hi) = m.bounds();
        assert!((hi - Point3::new(0.1, 0.2, 0.3)).norm() < 1e-6);
        assert!((lo - Point3::new(-0.1, -0.2, -0.3)).norm() < 1e-6);
        assert_eq!(m.triangles.len(), 12);
        // Every normal points away from the centre.
        for (p, n) in m.positions.iter().zip(&m.normals) {
            assert!(p.coords.dot(n) > 0.0);
        }
    }

    #[test]
    fn lathe_cylinder_is_closed_and_outward() {
        let m = Mesh::cylinder(0.05, 0.1, 16);
        let (lo, hi) = m.bounds();
        assert!((hi.z - 0.1).abs() < 1e-6 && (lo.z + 0.1).abs() < 1e-6);
        for (p, n) in m.positions.iter().zip(&m.normals) {
            assert!(p.coords.dot(n) >= -1e-6);
        }
    }

    #[test]
    fn hull_faces_point_outward() {
        let pts = [
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(0.1, 0.0, 0.0),
            Point3::new(0.0, 0.1, 0.0),
            Point3::new(0.0, 0.0, 0.1),
            Point3::new(0.02, 0.02, 0.02),
        ];
        let m = Mesh::convex_hull(&pts);
        assert_eq!(m.triangles.len(), 4);
        let c = Vector3::new(0.025, 0.025, 0.025);
        for t in &m.triangles {
            let a = m.positions[t[0] as usize];
            assert!(m.normals[t[0] as usize].dot(&(a.coords - c)) > 0.0);
        }
    }
}
