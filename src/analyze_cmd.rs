//! `capstan analyze`: retry and verifier analytics over recordings and evaluation results, as
//! text, JSON, SVG and PNG charts and a self-contained HTML report.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, Result};
use capstan_agent::analysis::{Analysis, Rate, collect_inputs};
use clap::Args;

use crate::chart::{Bar, BarChart, escape};
use crate::cli::{check_writable, write_json};

/// `capstan analyze`.
#[derive(Debug, Args)]
pub(crate) struct AnalyzeArgs {
    /// Recordings (.mcap), evaluation results (`eval --json` files or their .episodes.jsonl),
    /// mission results (`mission --json` files, read when named), or folders holding
    /// recordings and evaluation results (searched recursively).
    #[arg(required = true)]
    paths: Vec<PathBuf>,
    /// Write the report as a self-contained HTML page with its charts embedded.
    #[arg(long)]
    html: Option<PathBuf>,
    /// Write the report as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Write each chart as an SVG file into this folder.
    #[arg(long, value_name = "DIR")]
    svg: Option<PathBuf>,
    /// Write each chart as a PNG image into this folder.
    #[arg(long, value_name = "DIR")]
    png: Option<PathBuf>,
}

/// Runs `capstan analyze`.
pub(crate) fn analyze(args: &AnalyzeArgs) -> Result<ExitCode> {
    for out in [&args.html, &args.json].into_iter().flatten() {
        check_writable(out)?;
    }
    let started = Instant::now();
    let files = collect_inputs(&args.paths)?;
    if files.is_empty() {
        anyhow::bail!("no recordings or evaluation results under {:?}", args.paths);
    }
    let bar = crate::cli::progress_bar(files.len(), "analyze", "files");
    let analysis = Analysis::of_files(&files, &mut |_| bar.inc(1))?;
    bar.finish_and_clear();
    let seconds = started.elapsed().as_secs_f64();
    say(&text_report(&analysis, seconds));
    let charts = charts(&analysis);
    type Render = fn(&BarChart) -> Vec<u8>;
    let formats: [(&Option<PathBuf>, &str, Render); 2] =
        [(&args.svg, "svg", |c| c.svg().into_bytes()), (&args.png, "png", BarChart::png)];
    for (dir, ext, render) in formats {
        let Some(dir) = dir else { continue };
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        for (name, chart) in &charts {
            let path = dir.join(format!("{name}.{ext}"));
            std::fs::write(&path, render(chart)).with_context(|| format!("cannot write {}", path.display()))?;
        }
        say(&format!("charts: {} {} file(s) in {}\n", charts.len(), ext.to_uppercase(), dir.display()));
    }
    if let Some(p) = &args.json {
        write_json(p, &serde_json::json!({"analysis": analysis, "seconds": seconds}))?;
    }
    if let Some(p) = &args.html {
        write_html(p, &analysis, &charts, seconds)?;
        say(&format!("report: {}\n", p.display()));
    }
    // Nothing could be read: there is no analysis, whatever was written of it.
    if analysis.files.iter().all(|f| f.error.is_some()) {
        anyhow::bail!("none of the {} file(s) could be read", analysis.files.len());
    }
    Ok(ExitCode::SUCCESS)
}

/// Prints to stdout; a closed pipe (`capstan analyze ... | head`) is not an error.
fn say(text: &str) {
    let _ = std::io::Write::write_all(&mut std::io::stdout(), text.as_bytes());
}

fn rate(r: &Rate) -> String {
    format!(
        "{}/{} ({:.1}%, 95% CI {:.1}-{:.1}%)",
        r.successes,
        r.trials,
        100.0 * r.fraction(),
        100.0 * r.ci95.0,
        100.0 * r.ci95.1
    )
}

/// The plain-text report.
fn text_report(a: &Analysis, seconds: f64) -> String {
    let mut s = String::new();
    let episodes: usize = a.files.iter().map(|f| f.episodes).sum();
    let _ = writeln!(s, "{} file(s), {episodes} trial(s) and episode(s), read in {seconds:.2} s", a.files.len());
    for f in &a.files {
        if let Some(why) = &f.truncated {
            let _ = writeln!(s, "  truncated: {} ({why})", f.path.display());
        }
        if let Some(why) = &f.error {
            let _ = writeln!(s, "  unreadable, left out: {why}");
        }
    }
    for (name, m) in &a.missions {
        let _ = writeln!(s, "\nmission {name}: overall {}", rate(&m.overall));
        for (stage, r) in &m.stages {
            let _ = writeln!(s, "  {stage:24} {}", rate(r));
        }
        let _ = writeln!(s, "  failed trials after a false positive: {}", m.failed_after_false_positive);
    }
    for c in a.success_against_false_positives() {
        let (mission, fnr) = (&c.mission, c.false_negative_rate);
        let _ = writeln!(s, "\nmission {mission}: success against the verifier's false-positive rate (fn {fnr})");
        for (fp, r) in &c.points {
            let _ = writeln!(s, "  fp {fp:<5}  {}", rate(r));
        }
    }
    let mut task = "";
    for p in &a.learning {
        if p.task != task {
            task = &p.task;
            let _ =
                writeln!(s, "\nlearning curve {task}: single-try success by training demonstrations and policy steps");
        }
        let _ = writeln!(s, "  {:5} demonstrations, {}: {}", p.demos, steps_label(p), rate(&p.success));
    }
    for (task, e) in &a.evals {
        let _ = writeln!(s, "\neval {task}: {}", rate(&e.success));
        let by: Vec<String> =
            e.by_distractors.iter().map(|(d, r)| format!("{d}: {}/{}", r.successes, r.trials)).collect();
        let _ = writeln!(s, "  by distractors  {}", by.join("  "));
        let modes: Vec<String> = e.outcomes.iter().map(|(o, n)| format!("{o} {n}")).collect();
        let _ = writeln!(s, "  outcomes  {}", modes.join(", "));
    }
    let _ = writeln!(
        s,
        "\nskill      calls  success  attempts (calls per count)            failure modes          sim s/call"
    );
    for (tool, k) in &a.skills {
        let hist: Vec<String> = k.attempts.iter().map(|(n, c)| format!("{n}:{c}")).collect();
        let modes: Vec<String> = k.failure_modes.iter().map(|(m, n)| format!("{m} {n}")).collect();
        let per_call =
            if k.timed_calls == 0 { "-".into() } else { format!("{:.1}", k.sim_seconds / k.timed_calls as f64) };
        let _ = writeln!(
            s,
            "{tool:9} {:6}  {:6.1}%  {:36}  {:22} {per_call}",
            k.success.trials,
            100.0 * k.success.fraction(),
            hist.join(" "),
            modes.join(", ")
        );
    }
    let v = &a.verifier;
    let _ = writeln!(s, "\nverifier vs ground truth    truth pass  truth fail");
    let _ = writeln!(s, "  said pass               {:10}  {:10}  (false positives)", v.true_pass, v.false_pass);
    let _ = writeln!(
        s,
        "  said fail               {:10}  {:10}  (false negatives: {})",
        v.false_fail, v.true_fail, v.false_fail
    );
    if v.uncertain > 0 {
        let _ = writeln!(s, "  said uncertain: {} (retried as failures)", v.uncertain);
    }
    if v.unknown > 0 {
        let _ = writeln!(s, "  without ground truth: {}", v.unknown);
    }
    if a.verifier_by_skill.len() > 1 {
        let _ = writeln!(s, "  by skill (said pass/truth pass, pass/fail, fail/pass, fail/fail, uncertain; accuracy):");
        for (skill, c) in &a.verifier_by_skill {
            let judged = c.true_pass + c.false_pass + c.false_fail + c.true_fail;
            #[allow(clippy::cast_precision_loss)]
            let accuracy = if judged == 0 { 0.0 } else { 100.0 * (c.true_pass + c.true_fail) as f64 / judged as f64 };
            let _ = writeln!(
                s,
                "    {skill:10} TP {:5}  FP {:5}  FN {:5}  TN {:5}  uncertain {:4}  {accuracy:.1}%",
                c.true_pass, c.false_pass, c.false_fail, c.true_fail, c.uncertain
            );
        }
    }
    for (role, m) in &a.models {
        let _ = writeln!(s, "model calls, {role}: {} ({} failed), {} tokens", m.calls, m.failed, m.tokens);
    }
    s
}

/// A horizontal bar chart, one bar per (label, fraction, annotation).
fn bar_chart(title: &str, bars: &[(String, f64, String)]) -> BarChart {
    BarChart {
        title: title.to_string(),
        bars: bars
            .iter()
            .map(|(label, fraction, note)| Bar { label: label.clone(), fraction: *fraction, note: note.clone() })
            .collect(),
    }
}

/// "4000 steps", or "2000 of 4000 steps" for a checkpoint saved on the way.
fn steps_label(p: &capstan_agent::analysis::LearningPoint) -> String {
    if p.planned_steps > p.steps {
        format!("{} of {} steps", p.steps, p.planned_steps)
    } else {
        format!("{} steps", p.steps)
    }
}

/// The charts, by file name: stage success per mission, attempts per skill, success against
/// distractors per evaluated task, and the verifier's confusion matrix.
fn charts(a: &Analysis) -> Vec<(String, BarChart)> {
    let mut out = Vec::new();
    let bar = |label: &str, r: &Rate| (label.to_string(), r.fraction(), format!("{}/{}", r.successes, r.trials));
    for (name, m) in &a.missions {
        let mut bars: Vec<(String, f64, String)> = m.stages.iter().map(|(s, r)| bar(s, r)).collect();
        bars.push(bar("overall", &m.overall));
        out.push((format!("mission-{name}-stages"), bar_chart(&format!("{name}: stages reached"), &bars)));
    }
    for c in a.success_against_false_positives() {
        let (mission, fnr) = (&c.mission, c.false_negative_rate);
        let bars: Vec<(String, f64, String)> = c.points.iter().map(|(fp, r)| bar(&format!("fp {fp}"), r)).collect();
        out.push((
            format!("mission-{mission}-success-vs-fp-fn{fnr}"),
            bar_chart(&format!("{mission}: success against the verifier's false-positive rate (fn {fnr})"), &bars),
        ));
    }
    for (tool, k) in &a.skills {
        let total = k.success.trials.max(1) as f64;
        let bars: Vec<(String, f64, String)> =
            k.attempts.iter().map(|(n, c)| (format!("{n} attempt(s)"), *c as f64 / total, c.to_string())).collect();
        out.push((format!("attempts-{tool}"), bar_chart(&format!("{tool}: attempts per call"), &bars)));
    }
    let mut tasks: Vec<&str> = a.learning.iter().map(|p| p.task.as_str()).collect();
    tasks.dedup();
    for task in tasks {
        let bars: Vec<(String, f64, String)> = a
            .learning
            .iter()
            .filter(|p| p.task == task)
            .map(|p| bar(&format!("{} demos, {}", p.demos, steps_label(p)), &p.success))
            .collect();
        out.push((
            format!("learning-{task}"),
            bar_chart(&format!("{task}: success against demonstrations and training steps"), &bars),
        ));
    }
    for (task, e) in &a.evals {
        let bars: Vec<(String, f64, String)> =
            e.by_distractors.iter().map(|(d, r)| bar(&format!("{d} distractor(s)"), r)).collect();
        out.push((format!("eval-{task}-distractors"), bar_chart(&format!("{task}: success by distractors"), &bars)));
    }
    let v = &a.verifier;
    let judged = (v.true_pass + v.false_pass + v.false_fail + v.true_fail).max(1) as f64;
    let cells = [
        ("said pass, truth pass", v.true_pass),
        ("said pass, truth fail (FP)", v.false_pass),
        ("said fail, truth pass (FN)", v.false_fail),
        ("said fail, truth fail", v.true_fail),
    ];
    let bars: Vec<(String, f64, String)> =
        cells.iter().map(|(l, n)| ((*l).to_string(), *n as f64 / judged, n.to_string())).collect();
    out.push(("verifier-confusion".into(), bar_chart("verifier against ground truth", &bars)));
    out
}

fn write_html(path: &Path, a: &Analysis, charts: &[(String, BarChart)], seconds: f64) -> Result<()> {
    let mut html = String::from(
        "<!doctype html><html><head><meta charset=\"utf-8\"><title>capstan analysis</title>\
         <style>body{font-family:sans-serif;max-width:960px;margin:2em auto}pre{background:#f6f6f6;padding:1em}</style>\
         </head><body><h1>capstan analysis</h1>",
    );
    let _ = write!(html, "<pre>{}</pre>", escape(&text_report(a, seconds)));
    for (name, chart) in charts {
        let _ = write!(html, "<h3>{}</h3>{}", escape(name), chart.svg());
    }
    html.push_str("</body></html>\n");
    std::fs::write(path, html).with_context(|| format!("cannot write {}", path.display()))
}
