//! Split evaluations: `eval --shard K/N` and `--resume` read and continue a run's episode
//! stream, and `capstan merge` joins the shards' results.

use std::fs::File;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use capstan_harness::eval::{EpisodeResult, EvalConfig};
use capstan_harness::shard::{ShardResult, episode_from_json, merge};
use clap::Args;

/// `capstan merge`.
#[derive(Debug, Args)]
pub(crate) struct MergeArgs {
    /// The `--json` results of every shard of one evaluation (`eval --shard K/N --json F`), in
    /// any order.
    #[arg(required = true)]
    shards: Vec<PathBuf>,
    /// Write the merged result here: the summary and every episode, as one `eval --json` of
    /// all the episodes would.
    #[arg(long)]
    json: PathBuf,
}

/// Joins shard results into one and writes it.
pub(crate) fn merge_command(args: &MergeArgs) -> Result<ExitCode> {
    crate::cli::check_writable(&args.json)?;
    let shards = args
        .shards
        .iter()
        .map(|p| {
            let text = std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))?;
            let value = serde_json::from_str(&text).with_context(|| format!("{} is not JSON", p.display()))?;
            ShardResult::from_json(value).with_context(|| p.display().to_string())
        })
        .collect::<Result<Vec<_>>>()?;
    let count = shards.len();
    let (mut summary, episodes) = merge(shards)?;
    summary["episodes_detail"] = serde_json::to_value(&episodes)?;
    crate::cli::write_json(&args.json, &summary)?;
    let ci = &summary["ci95"];
    println!(
        "{}: {count} shards, {} episodes, success {:.1}% (95% CI {:.1}-{:.1}%)",
        summary["task"].as_str().unwrap_or("?"),
        episodes.len(),
        100.0 * summary["success_rate"].as_f64().unwrap_or(0.0),
        100.0 * ci[0].as_f64().unwrap_or(0.0),
        100.0 * ci[1].as_f64().unwrap_or(0.0),
    );
    println!("wrote {}", args.json.display());
    Ok(ExitCode::SUCCESS)
}

/// The stream of episodes `eval --json F` appends to as they finish.
pub(crate) fn stream_path(json: &Path) -> PathBuf {
    json.with_extension("episodes.jsonl")
}

/// The episodes an interrupted run of `config` left in its stream at `path`, checked to be this
/// run's: of its task and seeds, and among `ours`, the episode indices its shard and scene
/// selection give (ascending). A last line cut short by the crash is dropped and the file cut
/// back to the whole lines before it, so that appending goes on cleanly.
pub(crate) fn resumed_episodes(path: &Path, config: &EvalConfig, ours: &[usize]) -> Result<Vec<EpisodeResult>> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            eprintln!("nothing to resume: {} does not exist; starting from the first episode", path.display());
            return Ok(Vec::new());
        }
        Err(e) => return Err(e).with_context(|| format!("cannot read {}", path.display())),
    };
    let mut episodes: Vec<EpisodeResult> = Vec::new();
    let mut seen = std::collections::BTreeSet::new();
    let mut whole_bytes = 0;
    let lines: Vec<&str> = text.split_inclusive('\n').collect();
    for (n, line) in lines.iter().enumerate() {
        let last = n + 1 == lines.len();
        let value: serde_json::Value = match serde_json::from_str(line.trim_end()) {
            Ok(v) if line.ends_with('\n') => v,
            // Cut short by the crash: written in part, or not ended.
            _ if last => {
                eprintln!("{}: dropped its last line, cut short", path.display());
                break;
            }
            Ok(v) => v,
            Err(e) => bail!("{} line {}: not an episode: {e}", path.display(), n + 1),
        };
        let e = episode_from_json(value, config.task, config.seed)
            .with_context(|| format!("{} line {} is not of this evaluation", path.display(), n + 1))?;
        if ours.binary_search(&e.index).is_err() {
            bail!(
                "{} line {}: episode {} is not one of this run's (another shard, episode count or scene filter?)",
                path.display(),
                n + 1,
                e.index
            );
        }
        if !seen.insert(e.index) {
            bail!("{} line {}: episode {} comes twice", path.display(), n + 1, e.index);
        }
        episodes.push(e);
        whole_bytes += line.len();
    }
    if whole_bytes < text.len() {
        let mut f =
            File::options().write(true).open(path).with_context(|| format!("cannot write {}", path.display()))?;
        f.set_len(whole_bytes as u64)?;
        f.flush()?;
    }
    episodes.sort_by_key(|e| e.index);
    Ok(episodes)
}
