//! `capstan label`: hindsight contact labelling of recorded demonstrations into a dataset.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use capstan_agent::analysis::collect_inputs;
use capstan_harness::labelling::{DatasetWriter, LabelConfig, LabelReport};
use clap::Args;

use crate::cli::write_json;

/// `capstan label`.
#[derive(Debug, Args)]
pub(crate) struct LabelArgs {
    /// Recorded demonstrations (.mcap files from `capstan eval --record`, or folders of them),
    /// then the dataset folder to write (created if missing).
    #[arg(required = true, num_args = 2.., value_name = "IN... OUT")]
    paths: Vec<PathBuf>,
    /// Keep every frame instead of applying the static-frame filter (0.3 cm, 0.1 rad, 0.05
    /// aperture since the last kept frame).
    #[arg(long)]
    no_static_filter: bool,
    /// Also write a horizontally mirrored copy of each Open and Close demonstration.
    #[arg(long)]
    mirror: bool,
    /// Label failed demonstrations too (by default only those that succeeded).
    #[arg(long)]
    include_failed: bool,
    /// Replace a dataset already in OUT.
    #[arg(long)]
    overwrite: bool,
    /// Also write the report (counts and label error) as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
}

/// Runs `capstan label`.
pub(crate) fn label(args: &LabelArgs) -> Result<ExitCode> {
    let (out, inputs) =
        args.paths.split_last().ok_or_else(|| anyhow::anyhow!("give recordings and a dataset folder"))?;
    let files: Vec<PathBuf> =
        collect_inputs(inputs)?.into_iter().filter(|p| p.extension().is_some_and(|e| e == "mcap")).collect();
    if files.is_empty() {
        anyhow::bail!("no recordings (.mcap) under {inputs:?}");
    }
    let mut config =
        LabelConfig { mirror: args.mirror, successful_only: !args.include_failed, ..LabelConfig::default() };
    if args.no_static_filter {
        config.static_filter = None;
    }
    let mut writer = DatasetWriter::create(out, config, args.overwrite)?;
    let bar = crate::cli::progress_bar(files.len(), "label", "files");
    let mut unreadable = Vec::new();
    for file in &files {
        let mut labelled = 0usize;
        if let Err(e) = writer.add_recording(file, &mut |_, ok| labelled += usize::from(ok)) {
            unreadable.push(format!("{}: {e}", file.display()));
        }
        bar.set_message(format!("{labelled} labelled"));
        bar.inc(1);
    }
    bar.finish_and_clear();
    let report = writer.finish()?;
    print!("{}", text_report(&report, out));
    for line in &unreadable {
        eprintln!("could not read {line}");
    }
    if let Some(p) = &args.json {
        write_json(p, &report.summary())?;
    }
    let labelled: usize = report.tasks.values().map(|t| t.labelled).sum();
    Ok(if labelled == 0 || !unreadable.is_empty() { ExitCode::from(1) } else { ExitCode::SUCCESS })
}

fn text_report(report: &LabelReport, out: &std::path::Path) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    for (task, t) in &report.tasks {
        let _ = writeln!(
            s,
            "{task}: {} demonstrations, {} labelled{}; {} frames, {} kept by the static-frame filter ({:.0}%)",
            t.demos,
            t.labelled,
            if t.mirrored > 0 { format!(" (+{} mirrored)", t.mirrored) } else { String::new() },
            t.frames,
            t.frames_kept,
            if t.frames > 0 { 100.0 * t.frames_kept as f64 / t.frames as f64 } else { 0.0 }
        );
        for (why, n) in &t.skipped {
            let _ = writeln!(s, "  skipped {n}: {why}");
        }
        let summary = t.summary();
        for (name, key) in [
            ("at contact", "contact"),
            ("before contact", "before_contact"),
            ("after contact", "after_contact"),
            ("all frames", "all_frames"),
        ] {
            let e = &summary["label_error"][key];
            if let (Some(m), Some(p)) = (e["median_mm"].as_f64(), e["p95_mm"].as_f64()) {
                let _ = writeln!(s, "  label error {name:15} median {m:5.1} mm  p95 {p:5.1} mm  (n = {})", e["n"]);
            }
        }
    }
    if report.not_demonstrations > 0 {
        let _ = writeln!(
            s,
            "{} episode(s) were not skill demonstrations (mission trials) and were left out",
            report.not_demonstrations
        );
    }
    for (path, why) in &report.truncated {
        let _ = writeln!(s, "truncated: {} ({why}); read up to its last whole chunk", path.display());
    }
    let _ = writeln!(s, "dataset: {}", out.display());
    s
}
