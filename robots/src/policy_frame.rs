//! CAP's policy frame and its conversion to and from the optical camera frame.
//!
//! CAP's policy sees anchors and emits deltas in a frame with x = left, y = forward (the optical
//! axis) and z = down, i.e. `(-X, Z, Y)` of the optical frame (X right, Y down, Z forward). The
//! change of basis is a proper rotation, so poses convert by conjugation.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, UnitQuaternion, Vector3};

/// The rotation taking optical camera coordinates to CAP policy coordinates.
pub fn cap_from_camera() -> UnitQuaternion<f64> {
    #[rustfmt::skip]
    let m = Matrix3::new(
        -1.0, 0.0, 0.0,
         0.0, 0.0, 1.0,
         0.0, 1.0, 0.0,
    );
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m))
}

/// A point in the optical camera frame, in CAP's policy frame.
pub fn point_camera_to_cap(p_camera: &Point3<f64>) -> Point3<f64> {
    Point3::new(-p_camera.x, p_camera.z, p_camera.y)
}

/// A point in CAP's policy frame, in the optical camera frame.
pub fn point_cap_to_camera(p_cap: &Point3<f64>) -> Point3<f64> {
    Point3::new(-p_cap.x, p_cap.z, p_cap.y)
}

/// A vector (direction, displacement) in the optical frame, in CAP's frame.
pub fn vector_camera_to_cap(v: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(-v.x, v.z, v.y)
}

/// A relative pose expressed in the optical frame, expressed in CAP's frame: `C * T * C^-1`.
pub fn isometry_camera_to_cap(delta_camera: &Isometry3<f64>) -> Isometry3<f64> {
    let c = Isometry3::from_parts(nalgebra::Translation3::identity(), cap_from_camera());
    c * delta_camera * c.inverse()
}

/// A relative pose expressed in CAP's frame, expressed in the optical frame: `C^-1 * T * C`.
pub fn isometry_cap_to_camera(delta_cap: &Isometry3<f64>) -> Isometry3<f64> {
    let c = Isometry3::from_parts(nalgebra::Translation3::identity(), cap_from_camera());
    c.inverse() * delta_cap * c
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::CapAction;
    use proptest::prelude::*;

    fn vec3(r: f64) -> impl Strategy<Value = Vector3<f64>> {
        (-r..r, -r..r, -r..r).prop_map(|(x, y, z)| Vector3::new(x, y, z))
    }

    fn isometry() -> impl Strategy<Value = Isometry3<f64>> {
        (vec3(1.0), vec3(3.0)).prop_map(|(t, r)| Isometry3::new(t, r))
    }

    #[test]
    fn axes_match_cap_convention() {
        // Optical +x (right) is CAP -x (left); optical +z (forward) is CAP +y; optical +y (down) is CAP +z.
        let r = cap_from_camera();
        assert!((r * Vector3::x() - Vector3::new(-1.0, 0.0, 0.0)).norm() < 1e-12);
        assert!((r * Vector3::z() - Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-12);
        assert!((r * Vector3::y() - Vector3::new(0.0, 0.0, 1.0)).norm() < 1e-12);
        let p = Point3::new(0.1, 0.2, 0.3);
        assert_eq!(point_camera_to_cap(&p), Point3::new(-0.1, 0.3, 0.2));
    }

    #[test]
    fn forward_motion_is_cap_plus_y() {
        let forward = Isometry3::translation(0.0, 0.0, 0.05);
        let a = CapAction::from_camera_delta(&forward, 1.0);
        assert!((a.0[1] - 0.05).abs() < 1e-12 && a.0[0].abs() < 1e-12 && a.0[2].abs() < 1e-12);
    }

    proptest! {
        #[test]
        fn point_round_trip(p in vec3(5.0)) {
            let p = Point3::from(p);
            prop_assert!((point_cap_to_camera(&point_camera_to_cap(&p)) - p).norm() < 1e-12);
            prop_assert!((cap_from_camera() * p - point_camera_to_cap(&p)).norm() < 1e-12);
        }

        #[test]
        fn isometry_round_trip(t in isometry()) {
            let back = isometry_cap_to_camera(&isometry_camera_to_cap(&t));
            prop_assert!((back.translation.vector - t.translation.vector).norm() < 1e-9);
            prop_assert!(back.rotation.angle_to(&t.rotation) < 1e-9);
        }

        #[test]
        fn conversion_commutes_with_applying_the_delta(t in isometry(), p in vec3(2.0)) {
            // Moving a point with the delta then converting equals converting both first.
            let p = Point3::from(p);
            let lhs = point_camera_to_cap(&(t * p));
            let rhs = isometry_camera_to_cap(&t) * point_camera_to_cap(&p);
            prop_assert!((lhs - rhs).norm() < 1e-9);
        }

        #[test]
        fn cap_action_round_trip(t in (vec3(0.2), vec3(1.5)).prop_map(|(t, r)| Isometry3::new(t, r)),
                                 g in 0.0f64..1.0) {
            let a = CapAction::from_camera_delta(&t, g);
            let back = a.camera_delta();
            prop_assert!((back.translation.vector - t.translation.vector).norm() < 1e-9);
            prop_assert!(back.rotation.angle_to(&t.rotation) < 1e-9);
            prop_assert!((a.gripper() - g).abs() < 1e-15);
        }
    }
}
