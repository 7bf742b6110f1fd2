//! Forward kinematics of the four CAP embodiments against the reference cases in
//! `../shared/reference/robots/fk_cases.json` (poses from an independent parser, cross-checked with
//! pinocchio), to 1e-9 m and 1e-9 rad up to quaternion sign.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::HashMap;
use std::path::PathBuf;

use capstan_robots::kinematics::Chain;
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use serde_json::Value;

/// The reference kinematics: `$CAPSTAN_REFERENCE_DIR`, or `shared/reference/robots` beside the
/// checkout. Missing is a failure under CI (which always has them) and a loud skip elsewhere.
fn reference_dir() -> Option<PathBuf> {
    let dir = std::env::var_os("CAPSTAN_REFERENCE_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/reference/robots"));
    if dir.join("fk_cases.json").exists() {
        return Some(dir);
    }
    assert!(std::env::var_os("CI").is_none(), "reference kinematics missing at {}", dir.display());
    eprintln!("SKIPPED: reference kinematics not found at {}; set CAPSTAN_REFERENCE_DIR", dir.display());
    None
}

fn pose(v: &Value) -> Isometry3<f64> {
    let p: Vec<f64> = v["position"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
    let q: Vec<f64> = v["quaternion_xyzw"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
    Isometry3::from_parts(
        Translation3::new(p[0], p[1], p[2]),
        UnitQuaternion::new_normalize(Quaternion::new(q[3], q[0], q[1], q[2])),
    )
}

/// FK of `link` in `base`, going through the URDF's root when `base` is not an ancestor of `link`.
fn fk(urdf: &str, root: &str, base: &str, link: &str, q: &HashMap<String, f64>) -> Isometry3<f64> {
    let values = |c: &Chain| c.joint_names().iter().map(|n| q.get(*n).copied().unwrap_or(0.0)).collect::<Vec<_>>();
    if let Ok(c) = Chain::from_urdf_str(urdf, base, link) {
        return c.forward(&values(&c)).unwrap();
    }
    let to_base = Chain::from_urdf_str(urdf, root, base).unwrap();
    let to_link = Chain::from_urdf_str(urdf, root, link).unwrap();
    to_base.forward(&values(&to_base)).unwrap().inverse() * to_link.forward(&values(&to_link)).unwrap()
}

#[test]
fn forward_kinematics_matches_the_reference_cases() {
    let Some(dir) = reference_dir() else { return };
    let cases: Value = serde_json::from_str(&std::fs::read_to_string(dir.join("fk_cases.json")).unwrap()).unwrap();
    let mut checked = 0;
    let (mut worst_m, mut worst_rad) = (0.0f64, 0.0f64);
    for (robot, spec) in cases["robots"].as_object().unwrap() {
        let urdf = std::fs::read_to_string(dir.join(spec["urdf"].as_str().unwrap())).unwrap();
        let (root, _) = capstan_robots::kinematics::urdf_root_and_leaves(&urdf).unwrap();
        for case in spec["cases"].as_array().unwrap() {
            let q: HashMap<String, f64> =
                case["q"].as_object().unwrap().iter().map(|(k, v)| (k.clone(), v.as_f64().unwrap())).collect();
            let mut frames = vec![(spec["base_link"].as_str().unwrap(), spec["ee_link"].as_str().unwrap(), case)];
            if let Some(extra) = case["extra_frames"].as_object() {
                for f in extra.values() {
                    frames.push((f["base_link"].as_str().unwrap(), f["link"].as_str().unwrap(), f));
                }
            }
            for (base, link, expected) in frames {
                let got = fk(&urdf, &root, base, link, &q);
                let want = pose(expected);
                let dp = (got.translation.vector - want.translation.vector).norm();
                let dr = got.rotation.angle_to(&want.rotation);
                worst_m = worst_m.max(dp);
                worst_rad = worst_rad.max(dr);
                assert!(dp < 1e-9 && dr < 1e-9, "{robot} {} {base}->{link}: {dp:e} m, {dr:e} rad", case["name"]);
                checked += 1;
            }
        }
    }
    assert!(checked >= 20, "only {checked} frames checked");
    println!("{checked} frames, worst {worst_m:e} m, {worst_rad:e} rad");
}

#[test]
fn stretch_arm_segments_add_up() {
    let Some(dir) = reference_dir() else { return };
    let urdf = std::fs::read_to_string(dir.join("stretch3.urdf")).unwrap();
    let c = Chain::from_urdf_str(&urdf, "virtual_base", "link_grasp_center").unwrap();
    let names = c.joint_names();
    let with_arm = |segments: [f64; 4]| {
        let q: Vec<f64> = names
            .iter()
            .map(|n| match *n {
                "joint_lift" => 0.7,
                "joint_arm_l3" => segments[0],
                "joint_arm_l2" => segments[1],
                "joint_arm_l1" => segments[2],
                "joint_arm_l0" => segments[3],
                _ => 0.0,
            })
            .collect();
        c.forward(&q).unwrap()
    };
    // FK depends only on the sum of the four telescoping segments.
    let a = with_arm([0.1, 0.0, 0.0, 0.0]);
    let b = with_arm([0.025, 0.025, 0.025, 0.025]);
    assert!((a.translation.vector - b.translation.vector).norm() < 1e-12);
    let retracted = with_arm([0.0; 4]);
    let reach: Vector3<f64> = a.translation.vector - retracted.translation.vector;
    assert!((reach.norm() - 0.1).abs() < 1e-12);
}

#[test]
fn the_shipped_descriptions_match_the_reference() {
    use capstan_robots::embodiment::{FR3_URDF, STRETCH3_URDF, UR3E_URDF, XARM6_URDF};
    let Some(dir) = reference_dir() else { return };
    let cases: Value = serde_json::from_str(&std::fs::read_to_string(dir.join("fk_cases.json")).unwrap()).unwrap();
    let shipped = [("stretch3", STRETCH3_URDF), ("fr3", FR3_URDF), ("xarm6", XARM6_URDF), ("ur3e", UR3E_URDF)];
    let (mut worst_m, mut worst_rad) = (0.0f64, 0.0f64);
    for (robot, urdf) in shipped {
        let spec = &cases["robots"][robot];
        let (root, _) = capstan_robots::kinematics::urdf_root_and_leaves(urdf).unwrap();
        let mut checked = 0;
        for case in spec["cases"].as_array().unwrap() {
            let q: HashMap<String, f64> =
                case["q"].as_object().unwrap().iter().map(|(k, v)| (k.clone(), v.as_f64().unwrap())).collect();
            let mut frames = vec![(spec["base_link"].as_str().unwrap(), spec["ee_link"].as_str().unwrap(), case)];
            for (name, f) in case["extra_frames"].as_object().into_iter().flatten() {
                let link = f["link"].as_str().unwrap_or(name);
                // CAP's raised-gripper frame is not part of the Stretch's published description.
                if link != "link_raised_gripper" {
                    frames.push((f["base_link"].as_str().unwrap_or(spec["base_link"].as_str().unwrap()), link, f));
                }
            }
            for (base, link, expected) in frames {
                let got = fk(urdf, &root, base, link, &q);
                let want = pose(expected);
                let dp = (got.translation.vector - want.translation.vector).norm();
                let dr = got.rotation.angle_to(&want.rotation);
                assert!(dp < 1e-9 && dr < 1e-9, "{robot} {} {base}->{link}: {dp:e} m, {dr:e} rad", case["name"]);
                (worst_m, worst_rad) = (worst_m.max(dp), worst_rad.max(dr));
                checked += 1;
            }
        }
        assert!(checked >= 5, "{robot}: only {checked} frames");
        println!("{robot}: {checked} frames");
    }
    println!("shipped descriptions: worst {worst_m:e} m, {worst_rad:e} rad");
}
