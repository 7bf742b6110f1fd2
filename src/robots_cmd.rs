//! `capstan robots`: the built-in embodiments and the kinematics of any robot description, for
//! people setting up or debugging a robot.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use capstan_robots::embodiment::{BUILTIN, Embodiment, SINGULAR_BELOW};
use capstan_robots::kinematics::{Chain, IkParams, solve_ik, urdf_root_and_leaves};
use clap::{Args, Subcommand};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use serde_json::{Value, json};

use crate::cli::parse_positive;

/// `capstan robots ...`.
#[derive(Debug, Subcommand)]
pub(crate) enum RobotsCommand {
    /// The built-in robots: their chains, joint limits, home poses, camera mounts and speed caps.
    List {
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// The pose of a link in the base for joint values.
    Fk {
        #[command(flatten)]
        robot: RobotArgs,
        /// Joint values, comma-separated, in the chain's order (default: the home pose of a
        /// built-in robot, zeros for a URDF).
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
        joints: Vec<f64>,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Joint values that put the link at a pose (x,y,z,qx,qy,qz,qw in the base frame). An
    /// unreachable pose or one only reached at a singularity is an error (exit 1), never clamped.
    Ik {
        #[command(flatten)]
        robot: RobotArgs,
        /// Target pose x,y,z,qx,qy,qz,qw (metres; unit quaternion).
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
        pose: Vec<f64>,
        /// Start of the search (default: the home pose, or the middle of every joint's range).
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
        seed_joints: Vec<f64>,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// IK success rate and solve time over random reachable targets: from a random start (cold)
    /// and from a start near the answer, as when following CAP's small steps (warm).
    IkBench {
        #[command(flatten)]
        robot: RobotArgs,
        /// Number of targets.
        #[arg(long, default_value = "10000", value_parser = parse_positive)]
        targets: usize,
        /// Random seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
}

/// Which robot and which of its links.
#[derive(Debug, Args)]
pub(crate) struct RobotArgs {
    /// A built-in robot (stretch3, fr3, xarm6, ur3e) or the path of a URDF file.
    robot: String,
    /// The chain's base link (default: the robot's base, or the URDF's root).
    #[arg(long)]
    base: Option<String>,
    /// The link to compute (default: the robot's flange or camera mount, or the URDF's only tip).
    #[arg(long)]
    link: Option<String>,
}

/// A chain to work on, and the home pose when the robot is a built-in one.
struct Target {
    name: String,
    chain: Chain,
    home: Option<Vec<f64>>,
}

impl RobotArgs {
    fn resolve(&self) -> Result<Target> {
        if let Ok(e) = Embodiment::builtin(&self.robot) {
            let base = self.base.as_deref().unwrap_or(&e.chain.base_link);
            let link = self.link.as_deref().unwrap_or(&e.chain.tip_link);
            let chain = Chain::from_urdf_str(e.urdf, base, link)?;
            // The home pose applies only to the robot's own chain.
            let home = (chain.joint_names() == e.chain.joint_names()).then(|| e.home_joints.clone());
            return Ok(Target { name: e.name.to_string(), chain, home });
        }
        let path = PathBuf::from(&self.robot);
        if !path.exists() {
            bail!("{:?} is neither a built-in robot ({}) nor a URDF file", self.robot, BUILTIN.join(", "));
        }
        let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
        let (root, leaves) = urdf_root_and_leaves(&text).with_context(|| format!("in {}", path.display()))?;
        let link = match (&self.link, &leaves[..]) {
            (Some(l), _) => l.clone(),
            (None, [only]) => only.clone(),
            (None, _) => bail!("{} has several tips; choose one with --link: {}", path.display(), leaves.join(", ")),
        };
        let chain = Chain::from_urdf_str(&text, self.base.as_deref().unwrap_or(&root), &link)
            .with_context(|| format!("in {}", path.display()))?;
        Ok(Target { name: path.display().to_string(), chain, home: None })
    }
}

fn pose_json(p: &Isometry3<f64>) -> Value {
    let t = p.translation.vector;
    let q = p.rotation.quaternion();
    let (roll, pitch, yaw) = p.rotation.euler_angles();
    json!({ "position": [t.x, t.y, t.z], "quaternion_xyzw": [q.i, q.j, q.k, q.w],
            "rpy_deg": [roll.to_degrees(), pitch.to_degrees(), yaw.to_degrees()] })
}

fn pose_line(p: &Isometry3<f64>) -> String {
    let t = p.translation.vector;
    let q = p.rotation.quaternion();
    let (roll, pitch, yaw) = p.rotation.euler_angles();
    format!(
        "position [{:.6}, {:.6}, {:.6}] m, quaternion xyzw [{:.6}, {:.6}, {:.6}, {:.6}], rpy [{:.2}, {:.2}, {:.2}] deg",
        t.x,
        t.y,
        t.z,
        q.i,
        q.j,
        q.k,
        q.w,
        roll.to_degrees(),
        pitch.to_degrees(),
        yaw.to_degrees()
    )
}

/// Joint values as given, checked against the chain, or a default.
fn joints(c: &Chain, given: &[f64], default: impl FnOnce() -> Vec<f64>) -> Result<Vec<f64>> {
    if given.is_empty() {
        return Ok(default());
    }
    if given.len() != c.dof() {
        bail!("{} joint values given; the chain has {}: {}", given.len(), c.dof(), c.joint_names().join(", "));
    }
    Ok(given.to_vec())
}

fn middle_of_ranges(c: &Chain) -> Vec<f64> {
    c.limits().iter().map(|(lo, hi)| if lo.is_finite() && hi.is_finite() { (lo + hi) / 2.0 } else { 0.0 }).collect()
}

/// Runs a `robots` subcommand.
pub(crate) fn run(command: &RobotsCommand) -> Result<ExitCode> {
    match command {
        RobotsCommand::List { json } => list(*json),
        RobotsCommand::Fk { robot, joints: given, json } => {
            let t = robot.resolve()?;
            let q = joints(&t.chain, given, || t.home.clone().unwrap_or_else(|| vec![0.0; t.chain.dof()]))?;
            let pose = t.chain.forward(&q)?;
            let outside: Vec<&str> = t
                .chain
                .joint_names()
                .into_iter()
                .zip(q.iter().zip(t.chain.limits()))
                .filter(|(_, (v, (lo, hi)))| *v < lo || *v > hi)
                .map(|(n, _)| n)
                .collect();
            if *json {
                let out = json!({ "robot": t.name, "base": t.chain.base_link, "link": t.chain.tip_link,
                                  "joints": t.chain.joint_names(), "q": q, "pose": pose_json(&pose),
                                  "outside_limits": outside });
                println!("{}", serde_json::to_string_pretty(&out)?);
            } else {
                println!("{}: {} in {}", t.name, t.chain.tip_link, t.chain.base_link);
                for (n, v) in t.chain.joint_names().iter().zip(&q) {
                    println!("  {n:32} {v:10.5}");
                }
                println!("  {}", pose_line(&pose));
                if !outside.is_empty() {
                    println!("  warning: outside the joint limits: {}", outside.join(", "));
                }
            }
            Ok(ExitCode::SUCCESS)
        }
        RobotsCommand::Ik { robot, pose, seed_joints, json } => ik(robot, pose, seed_joints, *json),
        RobotsCommand::IkBench { robot, targets, seed, json } => ik_bench(robot, *targets, *seed, *json),
    }
}

fn list(as_json: bool) -> Result<ExitCode> {
    let mut robots = Vec::new();
    for name in BUILTIN {
        let e = Embodiment::builtin(name)?;
        let joints: Vec<Value> = e
            .chain
            .joint_names()
            .iter()
            .zip(e.chain.limits())
            .zip(&e.home_joints)
            .map(|((n, (lo, hi)), home)| {
                json!({"name": n, "lower": lo.is_finite().then_some(lo), "upper": hi.is_finite().then_some(hi), "home": home})
            })
            .collect();
        robots.push(json!({
            "name": e.name, "summary": e.summary, "base": e.chain.base_link, "mount_link": e.chain.tip_link,
            "dof": e.chain.dof(), "joints": joints, "mount_from_camera": pose_json(&e.mount_from_camera),
            "home_camera": pose_json(&e.base_from_camera(&e.home_joints)?),
            "max_speed_m_per_s": e.max_speed_m_per_s, "max_turn_deg_per_s": e.max_turn_rad_per_s.to_degrees(),
        }));
    }
    if as_json {
        println!("{}", serde_json::to_string_pretty(&robots)?);
        return Ok(ExitCode::SUCCESS);
    }
    for r in &robots {
        println!(
            "{}  {} ({} joints, {} -> {})",
            r["name"].as_str().unwrap_or(""),
            r["summary"].as_str().unwrap_or(""),
            r["dof"],
            r["base"].as_str().unwrap_or(""),
            r["mount_link"].as_str().unwrap_or("")
        );
        for j in r["joints"].as_array().into_iter().flatten() {
            let bound = |v: &Value| v.as_f64().map_or_else(|| "free".to_string(), |x| format!("{x:.4}"));
            println!(
                "    {:32} [{:>8}, {:>8}]  home {:8.4}",
                j["name"].as_str().unwrap_or(""),
                bound(&j["lower"]),
                bound(&j["upper"]),
                j["home"].as_f64().unwrap_or(0.0)
            );
        }
        let cam = &r["home_camera"]["position"];
        println!(
            "    camera at home: [{:.3}, {:.3}, {:.3}] m; caps {:.0} mm/s, {:.0} deg/s",
            cam[0].as_f64().unwrap_or(0.0),
            cam[1].as_f64().unwrap_or(0.0),
            cam[2].as_f64().unwrap_or(0.0),
            r["max_speed_m_per_s"].as_f64().unwrap_or(0.0) * 1e3,
            r["max_turn_deg_per_s"].as_f64().unwrap_or(0.0)
        );
    }
    Ok(ExitCode::SUCCESS)
}

fn ik(robot: &RobotArgs, pose: &[f64], seed_joints: &[f64], as_json: bool) -> Result<ExitCode> {
    let t = robot.resolve()?;
    if pose.len() != 7 {
        bail!("--pose takes x,y,z,qx,qy,qz,qw: 7 numbers, {} given", pose.len());
    }
    if let Some(bad) = pose.iter().find(|v| !v.is_finite()) {
        bail!("--pose has {bad}, which is not a finite number");
    }
    let rot = Quaternion::new(pose[6], pose[3], pose[4], pose[5]);
    if (rot.norm() - 1.0).abs() > 1e-3 {
        bail!("the quaternion {:?} is not unit length (norm {:.4})", &pose[3..], rot.norm());
    }
    let target =
        Isometry3::from_parts(Translation3::new(pose[0], pose[1], pose[2]), UnitQuaternion::new_normalize(rot));
    let seed = joints(&t.chain, seed_joints, || t.home.clone().unwrap_or_else(|| middle_of_ranges(&t.chain)))?;
    let solved = solve_ik(&t.chain, &target, &seed, &IkParams::default()).and_then(|q| {
        let sigma = t.chain.min_singular_value(&q)?;
        if sigma < SINGULAR_BELOW && t.chain.dof() >= 6 {
            return Err(capstan_robots::Error::Singular { min_singular_value: sigma });
        }
        Ok(q)
    });
    let (out, code) = match solved {
        Ok(q) => {
            let reached = t.chain.forward(&q)?;
            let out = json!({ "ok": true, "robot": t.name, "joints": t.chain.joint_names(), "q": q,
                              "pose": pose_json(&reached),
                              "min_singular_value": t.chain.min_singular_value(&q)? });
            (out, ExitCode::SUCCESS)
        }
        Err(e) => {
            let kind = match e {
                capstan_robots::Error::Unreachable { .. } => "unreachable",
                capstan_robots::Error::Singular { .. } => "singular",
                _ => "error",
            };
            (json!({ "ok": false, "robot": t.name, "error_kind": kind, "error": e.to_string() }), ExitCode::from(1))
        }
    };
    if as_json {
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else if out["ok"] == true {
        println!("{}: {} at the pose with", t.name, t.chain.tip_link);
        for (n, v) in t.chain.joint_names().iter().zip(out["q"].as_array().into_iter().flatten()) {
            println!("  {n:32} {:10.5}", v.as_f64().unwrap_or(0.0));
        }
    } else {
        println!("{}: {} ({})", t.name, out["error"].as_str().unwrap_or(""), out["error_kind"].as_str().unwrap_or(""));
    }
    Ok(code)
}

fn ik_bench(robot: &RobotArgs, targets: usize, seed: u64, as_json: bool) -> Result<ExitCode> {
    let t = robot.resolve()?;
    let c = &t.chain;
    // A small deterministic generator keeps the benchmark free of extra dependencies.
    let mut state = seed.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
    let mut uniform = || {
        state = state.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
        #[allow(clippy::cast_precision_loss)]
        let u = (state >> 11) as f64 / (1u64 << 53) as f64;
        u
    };
    let limits = c.limits();
    let mut results = Vec::new();
    for warm in [false, true] {
        let mut times_us = Vec::with_capacity(targets);
        let mut ok = 0usize;
        for _ in 0..targets {
            let answer = c.sample_configuration(&mut uniform);
            let goal = c.forward(&answer)?;
            // Warm: a start within 0.05 rad (or 5 mm) of the answer, kept inside the limits.
            let start = if warm {
                answer.iter().zip(&limits).map(|(q, (lo, hi))| (q + 0.1 * (uniform() - 0.5)).clamp(*lo, *hi)).collect()
            } else {
                c.sample_configuration(&mut uniform)
            };
            let t0 = Instant::now();
            let solved = solve_ik(c, &goal, &start, &IkParams::default()).is_ok();
            times_us.push(t0.elapsed().as_secs_f64() * 1e6);
            ok += usize::from(solved);
        }
        let q = |p: f64| capstan_agent::percentile(&times_us, p);
        #[allow(clippy::cast_precision_loss)]
        let rate = ok as f64 / targets as f64;
        results.push(json!({"start": if warm { "warm" } else { "cold" }, "success_rate": rate,
                            "solve_us_p50": q(0.5), "solve_us_p99": q(0.99)}));
    }
    let out = json!({ "robot": t.name, "link": c.tip_link, "targets": targets, "seed": seed, "results": results,
                      "note": "targets are FK of random configurations within the limits, so all are reachable" });
    if as_json {
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        println!("{}: IK to {} on {targets} random reachable targets", t.name, c.tip_link);
        for r in &results {
            println!(
                "  {:4} start: success {:6.2}%, median {:8.1} µs, p99 {:8.1} µs",
                r["start"].as_str().unwrap_or(""),
                r["success_rate"].as_f64().unwrap_or(0.0) * 100.0,
                r["solve_us_p50"].as_f64().unwrap_or(0.0),
                r["solve_us_p99"].as_f64().unwrap_or(0.0)
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}
