//! `capstan robots`: kinematics of a URDF for people debugging a robot set-up.

use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Result, bail};
use capstan_robots::kinematics::{Chain, IkParams, solve_ik};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};

use crate::cli::{ChainArgs, RobotsCommand};

fn chain(args: &ChainArgs) -> Result<Chain> {
    Ok(Chain::from_urdf_file(&args.urdf, &args.base, &args.link)?)
}

fn pose_json(p: &Isometry3<f64>) -> serde_json::Value {
    let t = p.translation.vector;
    let q = p.rotation.quaternion();
    serde_json::json!({ "position": [t.x, t.y, t.z], "quaternion_xyzw": [q.i, q.j, q.k, q.w] })
}

fn joints_or_middle(c: &Chain, given: &[f64]) -> Result<Vec<f64>> {
    if given.is_empty() {
        return Ok(c
            .limits()
            .iter()
            .map(|(lo, hi)| if lo.is_finite() && hi.is_finite() { (lo + hi) / 2.0 } else { 0.0 })
            .collect());
    }
    if given.len() != c.dof() {
        bail!("{} joint values given; the chain has {}: {}", given.len(), c.dof(), c.joint_names().join(", "));
    }
    Ok(given.to_vec())
}

/// Runs a `robots` subcommand.
pub fn run(command: &RobotsCommand) -> Result<ExitCode> {
    match command {
        RobotsCommand::Fk { chain: args, joints } => {
            let c = chain(args)?;
            let q = if joints.is_empty() { vec![0.0; c.dof()] } else { joints_or_middle(&c, joints)? };
            let out = serde_json::json!({ "joints": c.joint_names(), "q": q, "pose": pose_json(&c.forward(&q)?) });
            println!("{}", serde_json::to_string_pretty(&out)?);
            Ok(ExitCode::SUCCESS)
        }
        RobotsCommand::Ik { chain: args, pose, seed_joints } => {
            let c = chain(args)?;
            if pose.len() != 7 {
                bail!("--pose takes x,y,z,qx,qy,qz,qw: 7 numbers, {} given", pose.len());
            }
            let rot = Quaternion::new(pose[6], pose[3], pose[4], pose[5]);
            if (rot.norm() - 1.0).abs() > 1e-3 {
                bail!("the quaternion {:?} is not unit length (norm {:.4})", &pose[3..], rot.norm());
            }
            let target =
                Isometry3::from_parts(Translation3::new(pose[0], pose[1], pose[2]), UnitQuaternion::new_normalize(rot));
            let seed = joints_or_middle(&c, seed_joints)?;
            match solve_ik(&c, &target, &seed, &IkParams::default()) {
                Ok(q) => {
                    let out =
                        serde_json::json!({ "joints": c.joint_names(), "q": q, "pose": pose_json(&c.forward(&q)?) });
                    println!("{}", serde_json::to_string_pretty(&out)?);
                    Ok(ExitCode::SUCCESS)
                }
                Err(e) => {
                    println!("{}", serde_json::json!({ "error": e.to_string() }));
                    Ok(ExitCode::from(1))
                }
            }
        }
        RobotsCommand::IkBench { chain: args, targets, seed } => {
            let c = chain(args)?;
            // A small deterministic generator keeps the benchmark free of extra dependencies.
            let mut state = seed.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
            let mut uniform = || {
                state = state.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
                #[allow(clippy::cast_precision_loss)]
                let u = (state >> 11) as f64 / (1u64 << 53) as f64;
                u
            };
            let mut sample = || c.sample_configuration(&mut uniform);
            let mut times_us = Vec::with_capacity(*targets);
            let mut ok = 0usize;
            for _ in 0..*targets {
                let target = c.forward(&sample())?;
                let start = sample();
                let t0 = Instant::now();
                let solved = solve_ik(&c, &target, &start, &IkParams::default()).is_ok();
                times_us.push(t0.elapsed().as_secs_f64() * 1e6);
                ok += usize::from(solved);
            }
            times_us.sort_by(f64::total_cmp);
            let pct = |p: f64| {
                #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss, clippy::cast_precision_loss)]
                let i = ((times_us.len() - 1) as f64 * p).round() as usize;
                times_us[i]
            };
            #[allow(clippy::cast_precision_loss)]
            let out = serde_json::json!({
                "targets": targets,
                "success_rate": ok as f64 / *targets as f64,
                "solve_us_p50": pct(0.5),
                "solve_us_p99": pct(0.99),
                "note": "cold start from a random configuration, with the default restarts",
            });
            println!("{}", serde_json::to_string_pretty(&out)?);
            Ok(ExitCode::SUCCESS)
        }
    }
}
