//! `--policy` for every command that runs skills, and `capstan policy ...`: learned CAP
//! checkpoints (random ones, conversion, one-window prediction, the latency benchmark).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use capstan_harness::eval::{LearnedPolicies, PolicyKind};
use capstan_learned::bench::{BenchReport, Latency, run_bench};
use capstan_learned::{
    CapModel, Checkpoint, EncoderEngine, ModelConfig, ReleasedTask, random_checkpoint, read_window_file,
};
use capstan_skills::CapTask;
use clap::{Args, Subcommand, ValueEnum};

use crate::cli::write_json;

/// The policy that runs Pick, Open and Close.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum PolicyArg {
    /// Unprivileged geometric controllers (anchor, depth and gripper state only).
    Geometric,
    /// Privileged experts (read the target's true pose; validate the physics).
    Expert,
    /// Learned CAPs: one checkpoint, or a folder with `pick`, `open` and `close` ones.
    Cap(PathBuf),
}

/// `geometric`, `expert` or `cap:PATH`.
pub(crate) fn parse_policy(s: &str) -> Result<PolicyArg, String> {
    match s {
        "geometric" => Ok(PolicyArg::Geometric),
        "expert" => Ok(PolicyArg::Expert),
        _ => match s.strip_prefix("cap:") {
            Some("") => Err("cap: needs a checkpoint or a folder of them (cap:PATH)".into()),
            Some(path) => Ok(PolicyArg::Cap(PathBuf::from(path))),
            None => Err(format!("{s:?} is not a policy: geometric, expert or cap:PATH")),
        },
    }
}

/// What a command runs the policy for.
#[derive(Debug, Clone, Copy)]
pub(crate) enum PolicyScope {
    /// One skill (`eval`, `demo`, `bench`): a checkpoint, or the task's one in a folder.
    Task(CapTask),
    /// Every skill (`run`, `mission`): a folder with one checkpoint per task.
    AllTasks,
}

/// `NAME.safetensors` or `NAME.pt` in `dir`, whichever exists first.
fn task_checkpoint(dir: &Path, task: CapTask) -> Result<PathBuf> {
    ["safetensors", "pt", "pth"]
        .iter()
        .map(|ext| dir.join(format!("{}.{ext}", task.name())))
        .find(|p| p.is_file())
        .with_context(|| {
            format!(
                "{} has no {name}.safetensors or {name}.pt: a folder of CAP checkpoints holds one per task (pick, open, close)",
                dir.display(),
                name = task.name()
            )
        })
}

fn load_model(path: &Path) -> Result<CapModel> {
    eprintln!("loading {}", path.display());
    CapModel::load(path, EncoderEngine::default())
        .with_context(|| format!("cannot use {} as a CAP policy", path.display()))
}

/// Turns `--policy` into the harness's policy, loading checkpoints.
pub(crate) fn load_policy(arg: &PolicyArg, scope: PolicyScope) -> Result<PolicyKind> {
    let path = match arg {
        PolicyArg::Geometric => return Ok(PolicyKind::Geometric),
        PolicyArg::Expert => return Ok(PolicyKind::Expert),
        PolicyArg::Cap(path) => path,
    };
    let label = format!("cap:{}", path.display());
    if !path.exists() {
        bail!("{label}: no such file or folder");
    }
    Ok(PolicyKind::Learned(match (scope, path.is_dir()) {
        (PolicyScope::Task(task), true) => {
            LearnedPolicies::per_task(vec![(task, load_model(&task_checkpoint(path, task)?)?)], label)
        }
        (PolicyScope::Task(_), false) => LearnedPolicies::single(load_model(path)?, label),
        (PolicyScope::AllTasks, true) => {
            let tasks = [CapTask::Pick, CapTask::Open, CapTask::Close];
            let models =
                tasks.iter().map(|t| Ok((*t, load_model(&task_checkpoint(path, *t)?)?))).collect::<Result<Vec<_>>>()?;
            LearnedPolicies::per_task(models, label)
        }
        (PolicyScope::AllTasks, false) => bail!(
            "{label}: run and mission use Pick, Open and Close; give a folder with pick, open and close checkpoints"
        ),
    }))
}

/// `capstan policy ...`.
#[derive(Debug, Subcommand)]
pub(crate) enum PolicyCommand {
    /// Write a checkpoint with seeded random weights at a released model's sizes (or the small
    /// test configuration), as safetensors.
    Random(RandomArgs),
    /// Convert a checkpoint (a released `.pt`, or safetensors) to safetensors, checking every
    /// tensor against the sizes read from the others.
    Convert {
        /// The checkpoint to read.
        input: PathBuf,
        /// The safetensors file to write.
        output: PathBuf,
    },
    /// Print a checkpoint's sizes (encoder stages, GPT, codebook, heads) as JSON, then, for a
    /// model from `capstan train`, how it was made (task, size, seed, steps, demonstrations, the
    /// dataset's seeds).
    Inspect {
        /// The checkpoint.
        path: PathBuf,
    },
    /// The chosen codes and the action for one window given as files (a JSON of PNG frames and
    /// their anchors in CAP's frame; docs/learned_policies.md), to compare any implementation
    /// with capstan's.
    Predict(PredictArgs),
    /// Per-step latency of the full-size model with random weights: encoder (one frame, the
    /// 3-frame window), head, a policy step with and without the frame cache, peak memory;
    /// with PyTorch in the same run when `--torch-python` is given.
    Bench(PolicyBenchArgs),
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum TaskSizes {
    /// Pick: codebook 16, GPT width 512.
    Pick,
    /// Open: codebook 32, width 512.
    Open,
    /// Close: codebook 32, width 256.
    Close,
}

impl From<TaskSizes> for ReleasedTask {
    fn from(t: TaskSizes) -> Self {
        match t {
            TaskSizes::Pick => ReleasedTask::Pick,
            TaskSizes::Open => ReleasedTask::Open,
            TaskSizes::Close => ReleasedTask::Close,
        }
    }
}

#[derive(Debug, Args)]
pub(crate) struct RandomArgs {
    /// Whose sizes.
    #[arg(long, value_enum, default_value_t = TaskSizes::Pick)]
    task: TaskSizes,
    /// Seed of the weights.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// The safetensors file to write.
    #[arg(long)]
    out: PathBuf,
}

#[derive(Debug, Args)]
pub(crate) struct PredictArgs {
    /// The checkpoint (.pt or .safetensors).
    #[arg(long)]
    weights: PathBuf,
    /// The window file (JSON: `frames`, each `image` (a PNG path) and `anchor_cap` [x, y, z] m).
    #[arg(long)]
    input: PathBuf,
    /// Where to write codes, action and the stage outputs as JSON (also printed).
    #[arg(long)]
    json: Option<PathBuf>,
    /// Encoder engine.
    #[arg(long, value_enum, default_value_t = EngineArg::Gemm)]
    engine: EngineArg,
}

#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq)]
enum EngineArg {
    /// Channels-last im2col on `gemm` (the default).
    Gemm,
    /// candle's conv2d.
    Candle,
}

impl From<EngineArg> for EncoderEngine {
    fn from(e: EngineArg) -> Self {
        match e {
            EngineArg::Gemm => EncoderEngine::Gemm,
            EngineArg::Candle => EncoderEngine::Candle,
        }
    }
}

#[derive(Debug, Args)]
pub(crate) struct PolicyBenchArgs {
    /// Whose sizes.
    #[arg(long, value_enum, default_value_t = TaskSizes::Pick)]
    task: TaskSizes,
    /// Timed repetitions per figure.
    #[arg(long, default_value = "20", value_parser = crate::cli::parse_positive)]
    reps: usize,
    /// Encoder engines to measure (repeat for several).
    #[arg(long, value_enum, default_values_t = [EngineArg::Gemm, EngineArg::Candle])]
    engine: Vec<EngineArg>,
    /// A Python with torch and timm: time the authors' model on the same shapes in the same run
    /// (tools/reference_policy.py) and print the ratios.
    #[arg(long)]
    torch_python: Option<PathBuf>,
    /// Also write the figures as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
}

/// `capstan policy ...`.
pub(crate) fn policy(command: &PolicyCommand) -> Result<ExitCode> {
    match command {
        PolicyCommand::Random(a) => {
            let config = ModelConfig::released(a.task.into());
            let ckpt = random_checkpoint(&config, a.seed)?;
            ckpt.save_safetensors(&a.out).with_context(|| format!("cannot write {}", a.out.display()))?;
            println!(
                "wrote {} ({} tensors, {:?} sizes, seed {})",
                a.out.display(),
                ckpt.layout().len(),
                a.task,
                a.seed
            );
        }
        PolicyCommand::Convert { input, output } => {
            let ckpt = Checkpoint::load(input).with_context(|| format!("cannot read {}", input.display()))?;
            let config = ModelConfig::from_checkpoint(&ckpt)
                .with_context(|| format!("{} is not a CAP checkpoint", input.display()))?;
            let mut out = ckpt.clone();
            out.meta = config.meta();
            out.save_safetensors(output).with_context(|| format!("cannot write {}", output.display()))?;
            println!("wrote {} ({} tensors checked)", output.display(), ckpt.layout().len());
        }
        PolicyCommand::Inspect { path } => {
            let ckpt = Checkpoint::load(path).with_context(|| format!("cannot read {}", path.display()))?;
            let config = ModelConfig::from_checkpoint(&ckpt)?;
            println!("{}", serde_json::to_string_pretty(&config)?);
            // A model from `capstan train` says how it was made.
            for (key, value) in &ckpt.provenance {
                println!("{key}: {value}");
            }
        }
        PolicyCommand::Predict(a) => predict(a)?,
        PolicyCommand::Bench(a) => bench(a)?,
    }
    Ok(ExitCode::SUCCESS)
}

fn predict(a: &PredictArgs) -> Result<()> {
    if let Some(p) = &a.json {
        crate::cli::check_writable(p)?;
    }
    let model =
        CapModel::load(&a.weights, a.engine.into()).with_context(|| format!("cannot load {}", a.weights.display()))?;
    let frames = read_window_file(&a.input)?;
    let history: Vec<_> = frames.iter().map(|(img, anchor)| (img, *anchor)).collect();
    let p = model.predict(&history)?;
    let last = |rows: &Vec<Vec<f32>>| rows.last().cloned().unwrap_or_default();
    let out = serde_json::json!({
        "weights": a.weights.display().to_string(),
        "engine": model.engine().name(),
        "window_frames": frames.len(),
        "codes": p.output.codes,
        "action": p.output.action,
        "action_fields": ["dx_m", "dy_m", "dz_m", "rx_rad", "ry_rad", "rz_rad", "gripper"],
        "frame": "CAP (x left, y forward, z down)",
        "features": p.features,
        "gpt_output_last": last(&p.output.gpt_output),
    });
    println!(
        "codes {:?}  action {:?}",
        p.output.codes,
        p.output.action.iter().map(|v| format!("{v:.6}")).collect::<Vec<_>>()
    );
    if let Some(path) = &a.json {
        write_json(path, &out)?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

fn ratio(a: f64, b: f64) -> f64 {
    if b > 0.0 { a / b } else { f64::NAN }
}

fn bench(a: &PolicyBenchArgs) -> Result<()> {
    if let Some(p) = &a.json {
        crate::cli::check_writable(p)?;
    }
    let mut reports: Vec<BenchReport> = Vec::new();
    for engine in &a.engine {
        let report = run_bench(a.task.into(), (*engine).into(), a.reps, &|stage| eprintln!("[{:?}] {stage}", engine))?;
        reports.push(report);
    }
    let torch = match &a.torch_python {
        Some(py) => Some(torch_bench(py, a.reps)?),
        None => None,
    };
    println!("CAP {:?} sizes, random weights, {} threads, {} reps; ms", a.task, rayon_threads(&reports), a.reps);
    println!("{:<28} {:>9} {:>9}", "", "p50", "p99");
    let row = |name: &str, l: &Latency| println!("{name:<28} {:>9.1} {:>9.1}", l.p50_ms, l.p99_ms);
    for r in &reports {
        let e = r.engine.name();
        row(&format!("{e}: encoder, 1 frame"), &r.encoder_1_frame);
        row(&format!("{e}: encoder, 3 frames"), &r.encoder_3_frames);
        row(&format!("{e}: head"), &r.head);
        row(&format!("{e}: step, frame cache"), &r.step_cached);
        row(&format!("{e}: step, no cache"), &r.step_uncached);
        println!("{:<28} {:>9.0} MiB peak resident (process so far)", format!("{e}: memory"), r.peak_rss_mib);
    }
    let mut ratios = serde_json::Map::new();
    if let Some(t) = &torch {
        let p50 = |k: &str| t[k]["p50_ms"].as_f64().unwrap_or(f64::NAN);
        let (t1, t3, th) = (p50("encoder_1_frame"), p50("encoder_3_frames"), p50("head"));
        println!("{:<28} {:>9.1}", "pytorch: encoder, 1 frame", t1);
        println!("{:<28} {:>9.1}", "pytorch: encoder, 3 frames", t3);
        println!("{:<28} {:>9.1}", "pytorch: head", th);
        println!(
            "{:<28} {:>9.1}   (3 frames + head, as the released controller runs)",
            "pytorch: released step",
            t3 + th
        );
        println!("{:<28} {:>9.1}   (1 frame + head)", "pytorch: step if cached", t1 + th);
        for r in &reports {
            let e = r.engine.name();
            let released = ratio(t3 + th, r.step_cached.p50_ms);
            let cached = ratio(r.step_cached.p50_ms, t1 + th);
            println!(
                "{e}: {released:.2}x faster than the released step; {cached:.2}x PyTorch's time with the same cache; encoder {:.2}x, head {:.2}x PyTorch's",
                ratio(r.encoder_1_frame.p50_ms, t1),
                ratio(r.head.p50_ms, th)
            );
            ratios.insert(
                e.to_owned(),
                serde_json::json!({
                    "speedup_vs_released_step": released,
                    "cached_step_vs_pytorch_cached": cached,
                    "encoder_vs_pytorch": ratio(r.encoder_1_frame.p50_ms, t1),
                    "head_vs_pytorch": ratio(r.head.p50_ms, th),
                }),
            );
        }
    }
    if let Some(p) = &a.json {
        write_json(p, &serde_json::json!({"capstan": reports, "pytorch": torch, "ratios": ratios}))?;
    }
    Ok(())
}

fn rayon_threads(reports: &[BenchReport]) -> usize {
    reports.first().map_or(0, |r| r.threads)
}

/// The reference script, carried in the binary so that `--torch-python` works from anywhere.
const REFERENCE_SCRIPT: &str = include_str!("../tools/reference_policy.py");

fn torch_bench(python: &Path, reps: usize) -> Result<serde_json::Value> {
    let script = std::env::temp_dir().join(format!("capstan-reference-policy-{}.py", std::process::id()));
    std::fs::write(&script, REFERENCE_SCRIPT).with_context(|| format!("cannot write {}", script.display()))?;
    eprintln!("[pytorch] timing the same shapes with {}", python.display());
    let out = std::process::Command::new(python)
        .arg(&script)
        .args(["bench", "--reps", &reps.to_string()])
        .output()
        .with_context(|| format!("cannot run {}", python.display()));
    std::fs::remove_file(&script).ok();
    let out = out?;
    if !out.status.success() {
        bail!("the PyTorch benchmark failed: {}", String::from_utf8_lossy(&out.stderr).lines().last().unwrap_or(""));
    }
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line = stdout.lines().rev().find(|l| l.starts_with('{')).context("the PyTorch benchmark printed no JSON")?;
    Ok(serde_json::from_str(line)?)
}
