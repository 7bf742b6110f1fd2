//! `capstan demos` (expert demonstrations recorded and labelled in one step) and `capstan train`
//! (a CAP model trained from them).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use capstan_harness::eval::{EvalConfig, PolicyKind, run_eval_recorded};
use capstan_harness::labelling::{DatasetWriter, LabelConfig};
use capstan_learned::ReleasedTask;
use capstan_learned::train::{Dataset, ModelSize, TrainEvent, TrainOptions, Trainer};
use capstan_skills::CapTask;
use clap::{Args, ValueEnum};

use crate::cli::{
    KindArg, LiveViewArgs, ObjectFilterArgs, Range, TaskArg, cancel_on_ctrl_c, finish_recording, progress_bar,
    start_recording,
};

/// The first demonstration seed: every evaluation this project reports uses seeds from 1000 and
/// tunes on 0-99, so demonstrations from here on never share a scene with an evaluation.
pub(crate) const DEMO_SEED_START: u64 = 100_000;

/// Without a terminal (a log file), the steps between two progress lines.
const LOG_EVERY_STEPS: usize = 100;

/// `capstan demos`.
#[derive(Debug, Args)]
pub(crate) struct DemosArgs {
    /// The skill to demonstrate.
    #[arg(value_enum)]
    task: TaskArg,
    /// Demonstrations to record (failed ones are recorded but not labelled).
    #[arg(long, default_value = "100")]
    episodes: usize,
    /// The dataset folder (created; `capstan train` reads it).
    #[arg(long)]
    out: PathBuf,
    /// Base seed of the scenes (episode i uses a seed derived from it and i, as in `eval`). The
    /// default keeps clear of every evaluation seed.
    #[arg(long, default_value_t = DEMO_SEED_START)]
    seed: u64,
    /// Distractors per scene, MIN-MAX or N (defaults as in `eval`).
    #[arg(long, value_parser = crate::cli::parse_range)]
    distractors: Option<Range>,
    /// Open and close: doors, drawers or both.
    #[arg(long, value_enum, default_value_t = KindArg::Any)]
    kind: KindArg,
    /// Pick: objects held out of (or the only targets of) the demonstrations; the dataset and
    /// every model trained on it record the filter.
    #[command(flatten)]
    objects: ObjectFilterArgs,
    /// Open and close: do not add the mirrored copy of each demonstration.
    #[arg(long)]
    no_mirror: bool,
    /// Worker threads for the simulation; the demonstrations are identical for any value.
    #[arg(long, default_value = "1")]
    jobs: usize,
    /// Keep the MCAP recording the labels were made from (in OUT/recording.mcap).
    #[arg(long)]
    keep_recording: bool,
    /// Replace a dataset already in OUT.
    #[arg(long)]
    overwrite: bool,
}

/// Runs `capstan demos`.
pub(crate) fn demos(args: &DemosArgs) -> Result<ExitCode> {
    let task: CapTask = args.task.into();
    if args.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    if args.seed < DEMO_SEED_START {
        eprintln!("warning: seed {} is below {DEMO_SEED_START}; its scenes may be ones an evaluation uses", args.seed);
    }
    let range = crate::cli::distractor_range(task, args.distractors)?;
    if args.out.join("episodes.jsonl").exists() && !args.overwrite {
        bail!("{} already holds a dataset (pass --overwrite to replace it)", args.out.display());
    }
    std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create {}", args.out.display()))?;
    let config = EvalConfig {
        episodes: args.episodes,
        seed: args.seed,
        distractors_min: range.min,
        distractors_max: range.max,
        part_filter: args.kind.into(),
        policy: PolicyKind::Expert,
        jobs: args.jobs,
        objects: args.objects.filter()?,
        ..EvalConfig::new(task)
    };
    config.validate()?;
    let recording = args.out.join("recording.mcap");
    let details = [("task", task.name().to_string()), ("seed", args.seed.to_string())];
    let recorder =
        start_recording(Some(&recording), &format!("demos-{}", task.name()), &details, &LiveViewArgs::default())?
            .map(std::sync::Mutex::new);
    let cancel = cancel_on_ctrl_c();
    let bar = progress_bar(args.episodes, "record", "demonstrations");
    let (_, summary) =
        run_eval_recorded(&config, &cancel, &|done, _| bar.set_position(done as u64), recorder.as_ref())?;
    bar.finish_and_clear();
    if let Some(r) = recorder {
        let r = r.into_inner().map_err(|_| anyhow::anyhow!("the recording was poisoned"))?;
        if let Err(warning) = finish_recording(r, &serde_json::to_value(&summary)?, &LiveViewArgs::default()) {
            eprintln!("{warning}");
        }
    }
    let label = LabelConfig {
        mirror: task != CapTask::Pick && !args.no_mirror,
        successful_only: true,
        ..LabelConfig::default()
    };
    let mut writer = DatasetWriter::create(&args.out, label, true)?;
    writer.add_recording(&recording, &mut |_, _| {})?;
    // The seeds go into the dataset, and from there into every model trained on it.
    let mut seeds = serde_json::json!({"base": args.seed, "episodes": summary.episodes,
        "rule": "episode i of base b uses capstan_harness::eval::episode_seed(b, i), as `capstan eval --seed b` does",
        "distractors": [range.min, range.max], "kind": format!("{:?}", args.kind).to_lowercase()});
    if let Some(o) = &summary.objects {
        // The kept indices are the first that pass the filter, as in `eval` with the same options.
        seeds["objects"] = o.clone();
    }
    writer.describe("seeds", seeds);
    let mut source = format!("capstan demos {} --seed {} --episodes {}", task.name(), args.seed, args.episodes);
    if !config.objects.is_empty() {
        source.push_str(&format!(" (objects: {})", config.objects.describe_text()));
    }
    writer.describe("sources", serde_json::json!([source]));
    let report = writer.finish()?;
    if !args.keep_recording {
        std::fs::remove_file(&recording).with_context(|| format!("cannot remove {}", recording.display()))?;
    }
    let t = report.tasks.get(task.name());
    let (labelled, mirrored) = t.map_or((0, 0), |t| (t.labelled, t.mirrored));
    println!(
        "{}: {} of {} demonstrations succeeded and were labelled{}; seeds from base {} ({} episodes)",
        task.name(),
        labelled,
        summary.episodes,
        if mirrored > 0 { format!(" (+{mirrored} mirrored)") } else { String::new() },
        args.seed,
        summary.episodes
    );
    println!("dataset: {}", args.out.display());
    if summary.interrupted {
        println!("interrupted: the dataset holds the demonstrations recorded so far");
        return Ok(ExitCode::from(130));
    }
    Ok(if labelled == 0 { ExitCode::from(1) } else { ExitCode::SUCCESS })
}

/// The model sizes of `capstan train`.
#[derive(Debug, Clone, Copy, ValueEnum)]
enum SizeArg {
    /// ResNet-18-like basic blocks, one per stage (16-128 channels) at 64 px; a 4-layer GPT of
    /// width 128. Trains on a 2-core CPU.
    Small,
    /// The released sizes: ResNet-50 at 224 px and the task's released GPT (a GPU's work).
    Paper,
}

/// `capstan train`.
#[derive(Debug, Args)]
pub(crate) struct TrainArgs {
    /// The dataset folder (from `capstan demos` or `capstan label`).
    dataset: PathBuf,
    /// The skill to train (the dataset's demonstrations of it are used).
    #[arg(long, value_enum)]
    task: TaskArg,
    /// The output folder: TASK.safetensors (the model, loadable with --policy cap:OUT),
    /// train.json (the summary), losses.jsonl, checkpoints/ and state.safetensors (for --resume).
    #[arg(long)]
    out: PathBuf,
    /// Model size.
    #[arg(long, value_enum, default_value_t = SizeArg::Small)]
    config: SizeArg,
    /// Policy (phase 2) steps.
    #[arg(long, default_value = "4000")]
    steps: usize,
    /// VQ-VAE (phase 1) steps.
    #[arg(long, default_value = "1500")]
    vq_steps: usize,
    /// Windows per policy step.
    #[arg(long, default_value = "32")]
    batch: usize,
    /// Peak learning rate (AdamW, cosine schedule with 2% warm-up).
    #[arg(long, default_value = "3e-4")]
    lr: f64,
    /// Seed of the weights, the validation split and every batch.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Use at most this many demonstrations (a mirrored copy counts with its original).
    #[arg(long)]
    demos: Option<usize>,
    /// Fraction of the demonstrations held out for validation.
    #[arg(long, default_value = "0.1")]
    val_fraction: f64,
    /// Save a checkpoint (and the resumable state) every N policy steps.
    #[arg(long, default_value = "500")]
    checkpoint_every: usize,
    /// Validate every N policy steps.
    #[arg(long, default_value = "500")]
    eval_every: usize,
    /// No random crop or colour jitter.
    #[arg(long)]
    no_augment: bool,
    /// Continue the run saved in OUT (the same options; --steps, --checkpoint-every and
    /// --eval-every may change).
    #[arg(long)]
    resume: bool,
}

fn released_task(task: CapTask) -> ReleasedTask {
    match task {
        CapTask::Pick => ReleasedTask::Pick,
        CapTask::Open => ReleasedTask::Open,
        CapTask::Close => ReleasedTask::Close,
    }
}

/// Runs `capstan train`.
pub(crate) fn train(args: &TrainArgs) -> Result<ExitCode> {
    let task: CapTask = args.task.into();
    if !(0.0..1.0).contains(&args.val_fraction) {
        bail!("--val-fraction must be in [0, 1)");
    }
    if args.batch == 0 || args.steps == 0 {
        bail!("--batch and --steps must be at least 1");
    }
    if args.out.join("state.safetensors").exists() && !args.resume {
        bail!("{} holds a run already: pass --resume to continue it, or another --out", args.out.display());
    }
    let size = match args.config {
        SizeArg::Small => ModelSize::Small,
        SizeArg::Paper => ModelSize::Paper,
    };
    let options = TrainOptions {
        seed: args.seed,
        vq_steps: args.vq_steps,
        steps: args.steps,
        batch: args.batch,
        adamw: capstan_learned::train::AdamWConfig { lr: args.lr, ..Default::default() },
        val_fraction: args.val_fraction,
        checkpoint_every: args.checkpoint_every,
        eval_every: args.eval_every,
        augment: !args.no_augment,
        max_demos: args.demos,
        ..TrainOptions::new(size)
    };
    let bar = progress_bar(0, "load", "demonstrations");
    let dataset = Dataset::load(&args.dataset, task.name(), args.demos, &mut |done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    })?;
    bar.finish_and_clear();
    if let Some(n) = args.demos
        && dataset.sources() < n
    {
        eprintln!(
            "warning: the dataset has {} {} demonstrations, fewer than --demos {n}",
            dataset.sources(),
            task.name()
        );
    }
    let mut trainer = Trainer::new(dataset, released_task(task), options)?;
    if args.resume {
        trainer.resume(&args.out)?;
    }
    let (n_train, n_val) = trainer.split_sizes();
    println!("{}: {n_train} training and {n_val} validation demonstrations", task.name());
    let cancel = cancel_on_ctrl_c();
    let bar = progress_bar(args.vq_steps, "vq-vae", "steps");
    // Without a terminal the bar is hidden: a log gets a line every 100 steps instead.
    let say = |line: String| if bar.is_hidden() { println!("{line}") } else { bar.println(line) };
    let mut events = |e: &TrainEvent| match e {
        TrainEvent::Phase { phase, steps } => {
            bar.set_prefix(if *phase == 1 { "vq-vae" } else { "policy" });
            bar.set_length(*steps as u64);
            bar.set_position(0);
        }
        TrainEvent::VqStep { step, reconstruction } => {
            bar.set_position(*step as u64);
            bar.set_message(format!("recon {reconstruction:.4}"));
            if bar.is_hidden() && step % LOG_EVERY_STEPS == 0 {
                println!("vq-vae step {step}: reconstruction L1 {reconstruction:.4}");
            }
        }
        TrainEvent::Step { step, losses } => {
            bar.set_position(*step as u64);
            let line = format!(
                "loss {:.3} code1 {:.3} offset {:.4} action {:.4}",
                losses.total, losses.code1, losses.offset, losses.action_l1
            );
            if bar.is_hidden() && step % LOG_EVERY_STEPS == 0 {
                println!("policy step {step}: {line}");
            }
            bar.set_message(line);
        }
        TrainEvent::Validation { step, losses } => say(format!(
            "step {step}: validation loss {:.3}, first code {:.0}% right, action L1 {:.4}, gripper L1 {:.3}",
            losses.total,
            100.0 * losses.code1_accuracy,
            losses.action_l1,
            losses.gripper_l1
        )),
        TrainEvent::Saved(path) => say(format!("saved {}", path.display())),
    };
    let summary = trainer.run(&args.out, &|| cancel.is_cancelled(), &mut events)?;
    bar.finish_and_clear();
    let t = &summary.final_train;
    println!(
        "{} steps in {:.0} s; VQ-VAE reconstruction L1 {:.4}, codes in use {}/{}",
        summary.steps, summary.wall_s, summary.vq_reconstruction, summary.codes_used[0], summary.codes_used[1]
    );
    println!(
        "train (last 50 steps): loss {:.3}, first code {:.0}% right, action L1 {:.4}, gripper L1 {:.3}",
        t.total,
        100.0 * t.code1_accuracy,
        t.action_l1,
        t.gripper_l1
    );
    if let Some(v) = &summary.final_val {
        println!(
            "validation: loss {:.3}, first code {:.0}% right, action L1 {:.4}, gripper L1 {:.3}",
            v.total,
            100.0 * v.code1_accuracy,
            v.action_l1,
            v.gripper_l1
        );
    }
    if summary.interrupted {
        println!("interrupted: the state is in {}; --resume continues", args.out.display());
        return Ok(ExitCode::from(130));
    }
    println!("model: {}", summary.model.display());
    Ok(ExitCode::SUCCESS)
}
