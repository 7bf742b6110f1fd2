//! Conversions at the boundary between our nalgebra f64 types and rapier's glam f32 types, and a
//! standard normal draw for the simulator's seeded error models.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use rapier3d::math::{Pose, Rotation, Vector};

/// nalgebra f32 pose to rapier pose.
pub fn to_rapier_pose(p: &Isometry3<f32>) -> Pose {
    let q = p.rotation.quaternion();
    let t = p.translation.vector;
    Pose::from_parts(Vector::new(t.x, t.y, t.z), Rotation::from_xyzw(q.i, q.j, q.k, q.w))
}

/// nalgebra f64 pose to rapier pose.
#[allow(clippy::cast_possible_truncation)]
pub fn to_rapier_pose64(p: &Isometry3<f64>) -> Pose {
    to_rapier_pose(&p.cast::<f32>())
}

/// rapier pose to nalgebra f64 pose.
pub fn from_rapier_pose(p: &Pose) -> Isometry3<f64> {
    let q = p.rotation;
    let t = p.translation;
    Isometry3::from_parts(
        Translation3::new(f64::from(t.x), f64::from(t.y), f64::from(t.z)),
        UnitQuaternion::new_normalize(Quaternion::new(f64::from(q.w), f64::from(q.x), f64::from(q.y), f64::from(q.z))),
    )
}

/// nalgebra vector to rapier vector.
#[allow(clippy::cast_possible_truncation)]
pub fn to_rapier_vec(v: &Vector3<f64>) -> Vector {
    Vector::new(v.x as f32, v.y as f32, v.z as f32)
}

/// rapier vector to nalgebra vector.
pub fn from_rapier_vec(v: Vector) -> Vector3<f64> {
    Vector3::new(f64::from(v.x), f64::from(v.y), f64::from(v.z))
}

/// A standard normal draw (Box-Muller; `1 - u` keeps the logarithm finite).
pub fn gaussian(rng: &mut impl rand::Rng) -> f64 {
    let u: f64 = 1.0 - rng.random::<f64>();
    let v: f64 = rng.random::<f64>();
    (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pose_round_trip() {
        let p = Isometry3::new(Vector3::new(0.1, -0.2, 0.3), Vector3::new(0.4, 0.5, -0.6));
        let back = from_rapier_pose(&to_rapier_pose64(&p));
        assert!((back.translation.vector - p.translation.vector).norm() < 1e-6);
        assert!(back.rotation.angle_to(&p.rotation) < 1e-5);
        // Rapier applies the pose the same way nalgebra does.
        let r = to_rapier_pose64(&p);
        let x = r * Vector::new(0.05, 0.0, 0.0);
        let y = p * nalgebra::Point3::new(0.05, 0.0, 0.0);
        assert!((from_rapier_vec(x) - y.coords).norm() < 1e-5);
    }
}
