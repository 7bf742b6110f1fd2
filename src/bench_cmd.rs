//! `capstan bench pick --curves`: what an env step costs as the scene, the image, the embodiment
//! and the number of workers change, and the memory each environment holds.

use std::path::Path;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use capstan_harness::episode_world::{ArmChoice, EpisodeSpec, EpisodeWorld, LocalWorld};
use capstan_harness::eval::{EpisodeResult, EvalConfig, EvalRobot, run_eval};
use capstan_robots::{CameraIntrinsics, EndEffector, EndEffectorCommand, Observe};
use capstan_sim::SimParams;
use capstan_sim::furniture::PartFilter;
use capstan_sim::mission::{SceneFile, generate_mission_scene};
use capstan_skills::{CancelToken, CapTask};
use nalgebra::Isometry3;
use serde::Serialize;

use crate::chart::{Bar, BarChart};

/// Distractor counts of the distractor curve: the Pick table holds at most
/// [`capstan_sim::PickSceneConfig::MAX_DISTRACTORS`] (8) beside its target.
const DISTRACTORS: [usize; 3] = [0, 4, 8];
/// Square image sizes of the image curve, px.
const IMAGE_SIZES: [u32; 2] = [224, 448];
/// Worlds built to measure the memory of one.
const MEMORY_WORLDS: u64 = 16;
/// Scripted Stretch steps per Pick episode asked for: a Pick episode is about 50 env steps.
const STRETCH_STEPS_PER_EPISODE: usize = 50;

/// One measured point of a cost curve.
#[derive(Debug, Clone, Serialize)]
struct CostPoint {
    /// What varies along the curve: distractors, image_px, embodiment or workers.
    curve: &'static str,
    /// Its value at this point.
    setting: String,
    /// Env steps (observe, policy, act) per wall second, all workers together.
    env_steps_per_s: f64,
    /// Wall time of rendering per frame, ms.
    render_ms_per_frame: f64,
    /// Wall time of physics per env step, ms.
    physics_ms_per_env_step: f64,
    /// Env steps measured.
    env_steps: usize,
}

/// Resident memory of an environment, MB: what building [`MEMORY_WORLDS`] of them added.
#[derive(Debug, Clone, Serialize)]
struct MemoryPoint {
    embodiment: &'static str,
    resident_mb_per_env: f64,
}

/// Where the wall time of some episodes went, summed from their results.
pub(crate) struct StepCosts {
    /// Env steps.
    pub(crate) env_steps: usize,
    /// Rendering, s.
    pub(crate) render_s: f64,
    /// Physics, s.
    pub(crate) physics_s: f64,
    /// Rendering per frame, ms.
    pub(crate) render_ms_per_frame: f64,
    /// Physics per env step, ms.
    pub(crate) physics_ms_per_env_step: f64,
    /// Physics per physics substep, µs.
    pub(crate) physics_us_per_substep: f64,
}

impl StepCosts {
    pub(crate) fn of(results: &[EpisodeResult]) -> Self {
        let frames: u64 = results.iter().map(|r| r.frames).sum();
        let physics_steps: u64 = results.iter().map(|r| r.physics_steps).sum();
        let env_steps: usize = results.iter().map(|r| r.steps).sum();
        let render_s: f64 = results.iter().map(|r| r.render_s).sum();
        let physics_s: f64 = results.iter().map(|r| r.physics_s).sum();
        #[allow(clippy::cast_precision_loss)]
        Self {
            env_steps,
            render_s,
            physics_s,
            render_ms_per_frame: 1e3 * render_s / frames.max(1) as f64,
            physics_ms_per_env_step: 1e3 * physics_s / env_steps.max(1) as f64,
            physics_us_per_substep: 1e6 * physics_s / physics_steps.max(1) as f64,
        }
    }
}

/// What one eval run of `config` costs.
fn eval_point(curve: &'static str, setting: String, config: &EvalConfig, cancel: &CancelToken) -> Result<CostPoint> {
    config.validate()?;
    let (results, summary) = run_eval(config, cancel, &|_, _| {})?;
    if summary.interrupted {
        bail!("interrupted");
    }
    let costs = StepCosts::of(&results);
    Ok(CostPoint {
        curve,
        setting,
        env_steps_per_s: summary.env_steps_per_s,
        render_ms_per_frame: costs.render_ms_per_frame,
        physics_ms_per_env_step: costs.physics_ms_per_env_step,
        env_steps: costs.env_steps,
    })
}

/// The Stretch of the mission kitchen, driven by a scripted sweep of the wrist (observe, then a
/// 1 cm step forward or back): the env step of a mobile manipulator, with no policy in it.
fn stretch_point(steps: usize, seed: u64) -> Result<CostPoint> {
    let scene = generate_mission_scene(&SceneFile::builtin("kitchen")?, seed)?;
    let mut robot = scene.build_stretch(SimParams::default())?;
    let before = robot.world().timing();
    let t0 = Instant::now();
    for i in 0..steps {
        robot.observe().context("the Stretch's observation")?;
        let dz = if (i / 10) % 2 == 0 { 0.01 } else { -0.01 };
        let command =
            EndEffectorCommand { camera_from_target_camera: Isometry3::translation(0.0, 0.0, dz), gripper: 1.0 };
        robot.command_end_effector(&command).context("the Stretch's scripted sweep")?;
    }
    let wall_s = t0.elapsed().as_secs_f64().max(1e-9);
    let after = robot.world().timing();
    #[allow(clippy::cast_precision_loss)]
    let per_step = |d: std::time::Duration| 1e3 * d.as_secs_f64() / steps.max(1) as f64;
    #[allow(clippy::cast_precision_loss)]
    let render_ms_per_frame =
        1e3 * (after.render - before.render).as_secs_f64() / (after.frames - before.frames).max(1) as f64;
    #[allow(clippy::cast_precision_loss)]
    Ok(CostPoint {
        curve: "embodiment",
        setting: "stretch".into(),
        env_steps_per_s: steps as f64 / wall_s,
        render_ms_per_frame,
        physics_ms_per_env_step: per_step(after.physics - before.physics),
        env_steps: steps,
    })
}

/// This process's resident memory, kB (Linux; `None` elsewhere).
fn resident_kb() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// The memory [`MEMORY_WORLDS`] environments built by `build` add, per environment, MB. The
/// worlds are kept in `keep` until every embodiment is measured, so that no measurement reuses
/// memory another one freed.
fn memory_point<T: 'static>(
    embodiment: &'static str,
    keep: &mut Vec<Box<dyn std::any::Any>>,
    build: impl Fn(u64) -> Result<T>,
) -> Result<Option<MemoryPoint>> {
    let Some(before) = resident_kb() else { return Ok(None) };
    for seed in 0..MEMORY_WORLDS {
        keep.push(Box::new(build(seed)?));
    }
    let after = resident_kb().unwrap_or(before);
    #[allow(clippy::cast_precision_loss)]
    let resident_mb_per_env = after.saturating_sub(before) as f64 / 1024.0 / MEMORY_WORLDS as f64;
    Ok(Some(MemoryPoint { embodiment, resident_mb_per_env }))
}

/// A Pick world with four distractors, after its first observation (the renderer's buffers
/// exist from then on).
fn local_world(seed: u64, arm: Option<&ArmChoice>) -> Result<LocalWorld> {
    let spec = EpisodeSpec {
        task: CapTask::Pick,
        seed,
        distractors_min: 4,
        distractors_max: 4,
        part_filter: PartFilter::Any,
        already_done_probability: 0.0,
    };
    let (_, mut world) = LocalWorld::start_on(&spec, SimParams::default(), arm)?;
    world.robot().observe()?;
    Ok(world)
}

fn fr3() -> ArmChoice {
    ArmChoice { name: "fr3".into(), speed_caps: true }
}

/// Runs every curve on `base` (a Pick evaluation of the geometric policy or another), prints
/// the table, and writes the JSON and the chart when asked.
pub(crate) fn cost_curves(base: &EvalConfig, json: Option<&Path>, chart: Option<&Path>) -> Result<ExitCode> {
    if base.task != CapTask::Pick {
        bail!(
            "the cost curves are measured on pick (its scene takes 0-8 distractors); run `capstan bench pick --curves`"
        );
    }
    if !matches!(base.robot, EvalRobot::Sim) {
        bail!("--curves compares the embodiments itself; leave --robot out");
    }
    // Memory first: later, the allocator would hand out what the runs freed, and the resident
    // size would not grow.
    let mut keep = Vec::new();
    let memory: Vec<MemoryPoint> = [
        memory_point("floating", &mut keep, |s| local_world(s, None))?,
        memory_point("fr3", &mut keep, |s| local_world(s, Some(&fr3())))?,
        memory_point("stretch", &mut keep, |s| {
            let mut robot =
                generate_mission_scene(&SceneFile::builtin("kitchen")?, s)?.build_stretch(SimParams::default())?;
            robot.observe()?;
            Ok(robot)
        })?,
    ]
    .into_iter()
    .flatten()
    .collect();
    drop(keep);
    let cancel = crate::cli::cancel_on_ctrl_c();
    let one = EvalConfig { jobs: 1, ..base.clone() };
    let mut configs: Vec<(&'static str, String, EvalConfig)> = Vec::new();
    for n in DISTRACTORS {
        configs.push((
            "distractors",
            n.to_string(),
            EvalConfig { distractors_min: n, distractors_max: n, ..one.clone() },
        ));
    }
    for px in IMAGE_SIZES {
        let sim = SimParams { intrinsics: CameraIntrinsics::iphone_resized(px, px), ..one.sim.clone() };
        configs.push(("image_px", px.to_string(), EvalConfig { sim, ..one.clone() }));
    }
    configs.push(("embodiment", "floating".into(), one.clone()));
    configs.push(("embodiment", "fr3".into(), EvalConfig { robot: EvalRobot::Arm(fr3()), ..one.clone() }));
    for workers in [1, 2] {
        configs.push(("workers", workers.to_string(), EvalConfig { jobs: workers, ..one.clone() }));
    }
    let bar = crate::cli::progress_bar(configs.len() + 1, "cost curves", "points");
    let mut points = Vec::new();
    for (curve, setting, config) in &configs {
        points.push(eval_point(curve, setting.clone(), config, &cancel)?);
        bar.inc(1);
        if cancel.is_cancelled() {
            bail!("interrupted");
        }
    }
    // After fr3, so that the embodiment rows read floating, fr3, stretch.
    let at = points.iter().rposition(|p| p.curve == "embodiment").map_or(points.len(), |i| i + 1);
    points.insert(at, stretch_point(base.episodes * STRETCH_STEPS_PER_EPISODE, base.seed)?);
    bar.finish_and_clear();
    print_table(&points, &memory);
    let machine = machine();
    if let Some(p) = json {
        let value = serde_json::json!({
            "task": "pick",
            "policy": base.policy.name(),
            "episodes_per_point": base.episodes,
            "seed": base.seed,
            "machine": machine,
            "points": points,
            "memory": memory,
        });
        crate::cli::write_json(p, &value)?;
        println!("wrote {}", p.display());
    }
    if let Some(p) = chart {
        write_chart(p, &points, &machine)?;
        println!("wrote {}", p.display());
    }
    Ok(ExitCode::SUCCESS)
}

fn print_table(points: &[CostPoint], memory: &[MemoryPoint]) {
    println!(
        "{:<12} {:>9} {:>12} {:>16} {:>16} {:>10}",
        "curve", "setting", "env steps/s", "render ms/frame", "physics ms/step", "env steps"
    );
    for p in points {
        println!(
            "{:<12} {:>9} {:>12.1} {:>16.3} {:>16.3} {:>10}",
            p.curve, p.setting, p.env_steps_per_s, p.render_ms_per_frame, p.physics_ms_per_env_step, p.env_steps
        );
    }
    for m in memory {
        println!("memory per environment, {}: {:.1} MB resident", m.embodiment, m.resident_mb_per_env);
    }
}

/// The CPU model and core count, so that a figure says where it came from.
fn machine() -> String {
    let model = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(str::trim)
                .map(String::from)
        })
        .unwrap_or_else(|| std::env::consts::ARCH.to_string());
    let cores = std::thread::available_parallelism().map_or(1, std::num::NonZero::get);
    format!("{model}, {cores} cores")
}

/// Refuses a chart file that is neither `.svg` nor `.png`, before anything is measured.
pub(crate) fn check_chart_path(path: &Path) -> Result<()> {
    match path.extension().and_then(|e| e.to_str()) {
        Some("svg" | "png") => Ok(()),
        _ => bail!("--chart takes a .svg or a .png file, not {}", path.display()),
    }
}

fn write_chart(path: &Path, points: &[CostPoint], machine: &str) -> Result<()> {
    let most = points.iter().map(|p| p.env_steps_per_s).fold(1e-9, f64::max);
    let chart = BarChart {
        title: format!("pick env steps/s, one worker unless stated ({machine})"),
        bars: points
            .iter()
            .map(|p| Bar {
                label: format!("{} {}", p.curve.replace('_', " "), p.setting),
                fraction: p.env_steps_per_s / most,
                note: format!("{:.0}/s", p.env_steps_per_s),
            })
            .collect(),
    };
    check_chart_path(path)?;
    let bytes = if path.extension().is_some_and(|e| e == "svg") { chart.svg().into_bytes() } else { chart.png() };
    std::fs::write(path, bytes).with_context(|| format!("cannot write {}", path.display()))
}
