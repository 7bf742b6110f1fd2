//! `capstan run` and `capstan mission`: tasks and missions on the simulated Stretch, trial by
//! trial, with a paper-style stage table.

use std::fs::File;
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use capstan_agent::executor::{ReasonCode, ToolResult};
use capstan_harness::components::{Knowledge, PolicyKind};
use capstan_harness::mission::{MissionFile, TrialConfig, TrialReport, run_trial_with};
use capstan_sim::mission::MapError;
use capstan_sim::stretch::Odometry;
use clap::Args;

use crate::model_args::{ModelLimits, PlannerArgs, PointerArgs, VerifierArgs};

use crate::cli::{
    LiveViewArgs, RecordingOutcome, cancel_on_ctrl_c, check_writable, finish_recording, parse_positive,
    report_recording, start_recording, write_json,
};

/// Options shared by `run` and `mission`.
#[derive(Debug, Args)]
pub(crate) struct TrialArgs {
    /// Seed of the first trial; trial k uses seed S + k (scene layout, objects, noise).
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    #[command(flatten)]
    verifier: VerifierArgs,
    /// Attempts per skill call (the paper's retry budget is 10).
    #[arg(long, default_value = "10", value_parser = parse_positive)]
    attempts: usize,
    /// How far the robot's map is off, as a prior scan's would be: each place's pose drawn per
    /// place and seed with these standard deviations, METRES,DEGREES; 0 for an exact map (an
    /// ablation).
    #[arg(long, value_name = "M,DEG|0", default_value = "0.02,2", value_parser = parse_map_error)]
    map_error: MapError,
    /// How the base knows where it is: odometry that drifts (1% of the distance and 0.5 degrees
    /// per metre, seeded), or exactly (an ablation).
    #[arg(long, value_enum, default_value = "drift")]
    odometry: OdometryChoice,
    /// Write every trial (tool calls as executed, verdicts, stage results) as JSON; each trial
    /// is also appended to FILE.trials.jsonl as it finishes.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Record the run as MCAP into FILE (ending in .mcap) or into a timestamped file in DIR
    /// (default: runs/). Camera images, depth, poses, anchors, commands, tool calls and results,
    /// verdicts with ground truth, stages and a summary; readable by any MCAP tool and Foxglove.
    #[arg(long, value_name = "FILE|DIR", default_value = "runs")]
    pub(crate) record: PathBuf,
    /// Do not record.
    #[arg(long)]
    pub(crate) no_record: bool,
    #[command(flatten)]
    pub(crate) live: LiveViewArgs,
    #[command(flatten)]
    planner: PlannerArgs,
    #[command(flatten)]
    pointer: PointerArgs,
    #[command(flatten)]
    limits: ModelLimits,
    #[command(flatten)]
    robot: crate::bridge_cmd::RobotArgs,
    /// Policy for Pick, Open and Close: geometric, expert, or cap:DIR (a folder with pick, open
    /// and close checkpoints, .safetensors or .pt).
    #[arg(long, default_value = "geometric", value_parser = crate::policy_cmd::parse_policy)]
    policy: crate::policy_cmd::PolicyArg,
}

/// How the simulated base knows where it is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum OdometryChoice {
    /// Integrated odometry with drift (1% of the distance, 0.5 degrees per metre).
    Drift,
    /// Exactly.
    Exact,
}

fn parse_map_error(text: &str) -> std::result::Result<MapError, String> {
    MapError::parse(text).map_err(|e| e.to_string())
}

/// `capstan run`.
#[derive(Debug, Args)]
pub(crate) struct RunArgs {
    /// The request, in plain words.
    request: String,
    /// Scene: a built-in one (kitchen, clear_table, drawer_kitchen, two_cabinets, counter_bin) or a scene file (TOML).
    #[arg(long, default_value = "kitchen")]
    scene: String,
    /// Trials, each from its own seed (at most 100,000).
    #[arg(long, default_value = "1", value_parser = crate::cli::parse_trials)]
    trials: usize,
    #[command(flatten)]
    trial: TrialArgs,
}

/// `capstan mission`.
#[derive(Debug, Args)]
pub(crate) struct MissionArgs {
    /// A built-in mission (coffee, clear_table, mug_drawer, set_table, clear_counter) or a mission file (TOML).
    mission: String,
    /// Trials, each from its own seed (at most 100,000).
    #[arg(long, default_value = "10", value_parser = crate::cli::parse_trials)]
    trials: usize,
    #[command(flatten)]
    trial: TrialArgs,
}

impl TrialArgs {
    /// The first option given that only a mission's own planner uses (the planner options and
    /// --json), by its flag: an MCP session is planned by its client.
    pub(crate) fn planner_option_given(&self) -> Option<&'static str> {
        self.planner.first_given().or(self.json.as_ref().map(|_| "--json"))
    }

    /// The executor's settings, every model in them checked (keys, options).
    pub(crate) fn config(&self) -> Result<TrialConfig> {
        let mut config = TrialConfig::default();
        config.executor.retry.max_attempts = self.attempts;
        config.map_error = self.map_error;
        config.odometry = match self.odometry {
            OdometryChoice::Drift => Odometry::DEFAULT_DRIFT,
            OdometryChoice::Exact => Odometry::Exact,
        };
        config.verifier = self.verifier.kind(&self.limits)?;
        config.pointer = self.pointer.kind(&self.limits)?;
        config.robot = self.robot.mission_robot()?;
        config.policy = crate::policy_cmd::load_policy(&self.policy, crate::policy_cmd::PolicyScope::AllTasks)?;
        Ok(config)
    }
}

/// `capstan run "<request>"`.
pub(crate) fn run(args: &RunArgs) -> Result<ExitCode> {
    let mission = MissionFile {
        name: "request".into(),
        description: args.request.clone(),
        scene: args.scene.clone(),
        robot: "stretch3".into(),
        request: Some(args.request.clone()),
        script: Vec::new(),
        stages: Vec::new(),
        dir: None,
    };
    let show_calls = args.trials == 1;
    let TrialsOutcome { reports, recorded, failure, knowledge } =
        run_trials(&mission, args.trials, &args.trial, show_calls)?;
    // Nothing ran: the error alone says why.
    if !reports.is_empty() || failure.is_none() {
        let done = reports.iter().filter(|r| r.episode.planner_success == Some(true)).count();
        println!();
        println!("{done}/{} trial(s) did every step ({}); {}", reports.len(), args.request, knowledge.line());
    }
    finish(&reports, args.trials, recorded, failure)
}

/// `capstan mission FILE`.
pub(crate) fn mission(args: &MissionArgs) -> Result<ExitCode> {
    let mission = MissionFile::load(&args.mission)?;
    println!("mission {}: {}", mission.name, mission.description);
    let TrialsOutcome { reports, recorded, failure, knowledge } =
        run_trials(&mission, args.trials, &args.trial, false)?;
    if !reports.is_empty() || failure.is_none() {
        print_stage_table(&mission, &reports, &args.trial, &knowledge);
    }
    finish(&reports, args.trials, recorded, failure)
}

/// Says where the recording is; then the error that stopped the trials, if one did.
fn finish(
    reports: &[TrialReport],
    asked: usize,
    recorded: Option<RecordingOutcome>,
    failure: Option<anyhow::Error>,
) -> Result<ExitCode> {
    if let Some(r) = &recorded {
        report_recording(r);
    }
    if let Some(e) = failure {
        return Err(e.context(format!("stopped after {} of {asked} trial(s)", reports.len())));
    }
    Ok(if reports.len() < asked { ExitCode::from(130) } else { ExitCode::SUCCESS })
}

fn print_call(r: &ToolResult) {
    let status = if r.success { "ok" } else { "FAILED" };
    let reason = r.reason.map(|c| format!(" [{}]", reason_name(c))).unwrap_or_default();
    println!("  {} {} -> {status}{reason}, {} attempt(s): {}", r.tool, r.arguments, r.attempts, r.message);
}

/// A reason code as it is written in JSON (`not_visible`).
fn reason_name(code: ReasonCode) -> String {
    serde_json::to_value(code).ok().and_then(|v| v.as_str().map(str::to_string)).unwrap_or_default()
}

/// What a run of trials gave.
struct TrialsOutcome {
    /// The reports of the trials that finished.
    reports: Vec<TrialReport>,
    /// Where the recording is.
    recorded: Option<RecordingOutcome>,
    /// The error that stopped the rest (a robot server gone), if one did.
    failure: Option<anyhow::Error>,
    /// What the figures were obtained with.
    knowledge: Knowledge,
}

/// Runs the trials. A trial that cannot run stops the rest, but what finished is still written:
/// the JSON, the recording's summary.
fn run_trials(mission: &MissionFile, trials: usize, args: &TrialArgs, show_calls: bool) -> Result<TrialsOutcome> {
    let mut jsonl = match &args.json {
        Some(p) => {
            check_writable(p)?;
            let lines = p.with_extension("trials.jsonl");
            Some(File::create(&lines).with_context(|| format!("cannot write {}", lines.display()))?)
        }
        None => None,
    };
    // Every model is checked (its key, its options) before anything runs or is recorded.
    let config = args.config()?;
    let knowledge = config.knowledge();
    // The default (the unprivileged geometric skills) goes without saying; anything else is said,
    // the experts as what they are.
    match &config.policy {
        PolicyKind::Geometric => {}
        PolicyKind::Expert => {
            println!("policy: expert (privileged: reads the simulator's truth; not a robot's figure)")
        }
        other => println!("policy: {}", other.name()),
    }
    let factory = args.planner.factory(&args.limits)?;
    let mut recorder = start_recording(
        (!args.no_record).then_some(args.record.as_path()),
        &mission.name,
        &[
            ("mission", mission.name.clone()),
            ("first_seed", args.seed.to_string()),
            ("trials", trials.to_string()),
            ("pointer", knowledge.pointer.clone()),
            ("verifier", knowledge.verifier.clone()),
            ("map_error", knowledge.map_error.clone()),
            ("odometry", knowledge.odometry.clone()),
            ("planner", args.planner.label()),
            ("robot", args.robot.label().to_string()),
            ("policy", config.policy.name()),
        ],
        &args.live,
    )?;
    let cancel = cancel_on_ctrl_c();
    let bar = (!show_calls).then(|| crate::cli::progress_bar(trials, &mission.name, "trials"));
    let mut reports = Vec::new();
    let mut failure = None;
    for k in 0..trials {
        if cancel.is_cancelled() {
            break;
        }
        let seed = args.seed + k as u64;
        if show_calls {
            println!("trial {} (seed {seed}):", k + 1);
        }
        let mut show = |r: &ToolResult| {
            if show_calls {
                print_call(r);
            }
        };
        let report = match run_trial_with(mission, seed, &config, &cancel, &mut recorder, &mut show, factory.as_deref())
        {
            Ok(r) => r,
            Err(e) => {
                failure = Some(anyhow::Error::new(e).context(format!("trial {} (seed {seed})", k + 1)));
                break;
            }
        };
        if let Some(f) = jsonl.as_mut() {
            writeln!(f, "{}", serde_json::to_string(&report)?)?;
            f.flush()?;
        }
        if let Some(b) = &bar {
            b.inc(1);
        }
        let interrupted = report.episode.end == capstan_agent::episode::EpisodeEnd::Cancelled;
        reports.push(report);
        if interrupted {
            break;
        }
    }
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    if let Some(p) = &args.json {
        write_json(p, &serde_json::json!({ "mission": mission, "knowledge": knowledge, "trials": reports }))?;
    }
    let mut recorded = None;
    if let Some(r) = recorder {
        let summary = serde_json::json!({
            "mission": mission.name, "knowledge": knowledge, "trials": reports.len(), "asked": trials,
            "successes": reports.iter().filter(|r| r.success).count(),
            "stages": mission.stages.iter().enumerate().map(|(i, s)| serde_json::json!({
                "name": s.name, "reached": reports.iter().filter(|r| r.stages[i].reached).count()})).collect::<Vec<_>>(),
            "false_positives": reports.iter().map(|r| r.false_positives).sum::<usize>(),
            "false_negatives": reports.iter().map(|r| r.false_negatives).sum::<usize>(),
        });
        recorded = Some(finish_recording(r, &summary, &args.live));
    }
    if let Some(l) = config.policy.step_latency() {
        println!(
            "{} step: p50 {:.1} ms, p99 {:.1} ms over {} steps (wall clock, this machine)",
            config.policy.name(),
            l.p50_ms,
            l.p99_ms,
            l.steps
        );
    }
    Ok(TrialsOutcome { reports, recorded, failure, knowledge })
}

fn print_stage_table(mission: &MissionFile, reports: &[TrialReport], args: &TrialArgs, knowledge: &Knowledge) {
    let n = reports.len();
    println!();
    println!(
        "{n} trial(s), seeds {}..{}, up to {} attempts per call; {}",
        args.seed,
        args.seed + n.saturating_sub(1) as u64,
        args.attempts,
        knowledge.line()
    );
    let width = mission.stages.iter().map(|s| s.name.len()).max().unwrap_or(5).max(7);
    println!("{:width$}  {:>7}  {:>13}", "stage", "reached", "mean attempts");
    for (i, stage) in mission.stages.iter().enumerate() {
        let reached: Vec<&capstan_harness::mission::StageOutcome> =
            reports.iter().map(|r| &r.stages[i]).filter(|s| s.reached).collect();
        let attempts: Vec<usize> = reached.iter().filter_map(|s| s.attempts).collect();
        let mean = if attempts.is_empty() {
            "-".to_string()
        } else {
            format!("{:.1}", attempts.iter().sum::<usize>() as f64 / attempts.len() as f64)
        };
        println!("{:width$}  {:>7}  {:>13}", stage.name, format!("{}/{n}", reached.len()), mean);
    }
    let ok = reports.iter().filter(|r| r.success).count();
    println!("{:width$}  {:>7}", "overall", format!("{ok}/{n}"));
    let fp: usize = reports.iter().map(|r| r.false_positives).sum();
    let fneg: usize = reports.iter().map(|r| r.false_negatives).sum();
    let from_fp = reports.iter().filter(|r| !r.success && r.failed_from_false_positive).count();
    println!(
        "verifier mistakes: {fp} false positive(s), {fneg} false negative(s); failed trials after a false positive: {from_fp}"
    );
    let mut reasons: std::collections::BTreeMap<String, usize> = std::collections::BTreeMap::new();
    for r in reports {
        for c in r.episode.calls.iter().filter(|c| !c.success) {
            let code = c.reason.map(reason_name).unwrap_or_default();
            *reasons.entry(format!("{} {code}", c.tool)).or_default() += 1;
        }
    }
    if !reasons.is_empty() {
        let list: Vec<String> = reasons.iter().map(|(k, v)| format!("{k}: {v}")).collect();
        println!("failed calls: {}", list.join(", "));
    }
}
