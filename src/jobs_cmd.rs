//! `capstan jobs slurm|kubernetes`: an evaluation split into shards, written as a Slurm array
//! job or a Kubernetes Indexed Job, each task running `eval --shard env/N` and writing its
//! shard's result where `capstan merge` joins them.

use std::process::ExitCode;

use anyhow::{Result, bail};
use clap::{Args, Parser, ValueEnum};

/// Where the shards run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub(crate) enum Engine {
    /// A Slurm array job: a batch script for `sbatch`.
    Slurm,
    /// A Kubernetes Indexed Job: a manifest (JSON) for `kubectl apply -f`.
    Kubernetes,
}

/// `capstan jobs`.
#[derive(Debug, Args)]
pub(crate) struct JobsArgs {
    /// The scheduler to write for.
    #[arg(value_enum)]
    engine: Engine,
    /// Number of shards (array tasks, job completions).
    #[arg(long)]
    shards: usize,
    /// Slurm: the folder the shards write their results into, shared by the nodes. (On
    /// Kubernetes they go to the results volume, mounted at /results.)
    #[arg(long, default_value = "results")]
    out_dir: String,
    /// Kubernetes: the container image with `capstan` on its PATH.
    #[arg(long, default_value = "capstan:latest")]
    image: String,
    /// Kubernetes: the PersistentVolumeClaim the results are written to.
    #[arg(long, default_value = "capstan-results")]
    claim: String,
    /// Worker threads per shard (`eval --jobs`; Slurm asks for as many CPUs per task).
    #[arg(long, default_value_t = 2)]
    jobs: usize,
    /// The evaluation, as `capstan eval` takes it, after `--`: for example
    /// `-- pick --episodes 2000 --seed 1000`.
    #[arg(last = true, required = true, value_name = "EVAL ARGS")]
    eval: Vec<String>,
}

/// Writes the job for `args` to standard output.
pub(crate) fn jobs_command(args: &JobsArgs) -> Result<ExitCode> {
    print!("{}", render(args)?);
    Ok(ExitCode::SUCCESS)
}

/// The job file for `args`, after checking that its evaluation is one `capstan eval` takes.
pub(crate) fn render(args: &JobsArgs) -> Result<String> {
    if !(1..=capstan_harness::shard::MAX_SHARDS).contains(&args.shards) {
        bail!("--shards must be 1 to {}, not {}", capstan_harness::shard::MAX_SHARDS, args.shards);
    }
    if let Some(taken) = args.eval.iter().find(|a| ["--shard", "--json", "--resume", "--jobs"].contains(&a.as_str())) {
        bail!("leave {taken} out of the evaluation's arguments: each shard's task sets it");
    }
    let n = args.shards;
    let mut eval: Vec<String> = vec!["capstan".into(), "eval".into()];
    eval.extend(args.eval.iter().cloned());
    eval.extend(["--jobs".into(), args.jobs.to_string(), "--shard".into(), format!("env/{n}"), "--resume".into()]);
    // The arguments must be an evaluation capstan runs: a typo fails here, not on the cluster.
    let mut check = eval.clone();
    check.extend(["--json".into(), "shard.json".into()]);
    if let Err(e) = crate::cli::Cli::try_parse_from(&check) {
        bail!("not an evaluation `capstan eval` runs: {}", e.render().to_string().trim());
    }
    Ok(match args.engine {
        Engine::Slurm => slurm(args, &eval),
        Engine::Kubernetes => kubernetes(args, &eval),
    })
}

/// A word for a POSIX shell, quoted when it needs to be.
fn shell_word(word: &str) -> String {
    if !word.is_empty() && word.chars().all(|c| c.is_ascii_alphanumeric() || "-_./=:,+%@".contains(c)) {
        word.to_string()
    } else {
        format!("'{}'", word.replace('\'', "'\\''"))
    }
}

fn slurm(args: &JobsArgs, eval: &[String]) -> String {
    let out = shell_word(&args.out_dir);
    let command: Vec<String> = eval.iter().map(|w| shell_word(w)).collect();
    format!(
        "#!/bin/bash\n\
         # capstan: one evaluation in {n} shards, one per array task. Submit with `sbatch FILE`;\n\
         # a task that is requeued resumes its shard from the episodes it had written.\n\
         #SBATCH --job-name=capstan-eval\n\
         #SBATCH --array=0-{last}\n\
         #SBATCH --cpus-per-task={jobs}\n\
         #SBATCH --output={out}/slurm-%A_%a.out\n\
         set -euo pipefail\n\
         mkdir -p {out}\n\
         {command} --json {out}/shard-\"$SLURM_ARRAY_TASK_ID\".json\n\
         # When every task is done:\n\
         #   capstan merge {out}/shard-*.json --json {out}/merged.json\n",
        n = args.shards,
        last = args.shards - 1,
        jobs = args.jobs,
        command = command.join(" "),
    )
}

fn kubernetes(args: &JobsArgs, eval: &[String]) -> String {
    let mut command = eval.to_vec();
    // The job controller sets JOB_COMPLETION_INDEX in each pod; `$(VAR)` in an argument is
    // expanded from the container's environment.
    command.extend(["--json".into(), "/results/shard-$(JOB_COMPLETION_INDEX).json".into()]);
    let job = serde_json::json!({
        "apiVersion": "batch/v1",
        "kind": "Job",
        "metadata": {
            "name": "capstan-eval",
            "annotations": {
                "capstan/merge": "capstan merge /results/shard-*.json --json /results/merged.json"
            }
        },
        "spec": {
            "completionMode": "Indexed",
            "completions": args.shards,
            "parallelism": args.shards,
            // A shard whose pod or node dies is run again, and resumes from its stream.
            "backoffLimitPerIndex": 3,
            "template": {
                "spec": {
                    "restartPolicy": "Never",
                    "containers": [{
                        "name": "eval",
                        "image": args.image,
                        "command": command,
                        "resources": {"requests": {"cpu": args.jobs.to_string()}},
                        "volumeMounts": [{"name": "results", "mountPath": "/results"}]
                    }],
                    "volumes": [{"name": "results", "persistentVolumeClaim": {"claimName": args.claim}}]
                }
            }
        }
    });
    format!("{}\n", serde_json::to_string_pretty(&job).unwrap_or_default())
}
