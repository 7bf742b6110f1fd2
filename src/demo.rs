//! `capstan demo`: one episode written out as frames.

use std::path::Path;
use std::process::ExitCode;

use anyhow::{Context, Result};
use capstan_harness::eval::{EvalConfig, run_episode};
use capstan_skills::CancelToken;

use crate::images::{write_depth, write_rgb_with_anchor, write_segmentation};

/// Runs episode `episode` of `config` (any task) and writes `rgb_NNN.png` (anchor drawn), `depth_NNN.png`,
/// `depth_mm_NNN.png`, `seg_NNN.png` and `episode.json` into `out`.
pub fn demo(config: &EvalConfig, episode: usize, out: &Path) -> Result<ExitCode> {
    config.validate()?;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut write_error: Option<anyhow::Error> = None;
    let mut frames = 0usize;
    let cancel = CancelToken::new();
    let result = run_episode(episode, config, &cancel, &mut |ev, truth| {
        if write_error.is_some() {
            return;
        }
        let n = ev.step;
        let r = (|| -> Result<()> {
            let obs = ev.observation;
            write_rgb_with_anchor(&out.join(format!("rgb_{n:03}.png")), &obs.rgb, ev.anchor_pixel, ev.anchor_frozen)?;
            write_depth(&out.join(format!("depth_{n:03}.png")), &out.join(format!("depth_mm_{n:03}.png")), &obs.depth)?;
            // The segmentation is the simulator's truth of the frame, drawn for people.
            if let Ok(frame) = truth.frame_of(obs) {
                write_segmentation(&out.join(format!("seg_{n:03}.png")), &frame.segmentation)?;
            }
            Ok(())
        })();
        match r {
            Ok(()) => frames += 1,
            Err(e) => write_error = Some(e),
        }
    })?;
    if let Some(e) = write_error {
        return Err(e);
    }
    let json = serde_json::to_string_pretty(&result)?;
    std::fs::write(out.join("episode.json"), json).with_context(|| format!("cannot write {}", out.display()))?;
    let measure = match (result.max_lift_m, result.initial_fraction, result.final_fraction) {
        (Some(lift), _, _) => format!("max lift {lift:.3} m"),
        (_, Some(a), Some(b)) => format!("opening {:.0}% -> {:.0}%", 100.0 * a, 100.0 * b),
        _ => String::new(),
    };
    println!(
        "{} episode {} (seed {}): target {:?}{}, outcome {}, {measure}, {} steps",
        config.task.name(),
        result.index,
        result.seed,
        result.target,
        result.kind.as_deref().map(|k| format!(" ({k})")).unwrap_or_default(),
        result.outcome.label(),
        result.steps
    );
    if let Some(e) = &result.error {
        println!("episode ended early: {e}");
    }
    println!("wrote {frames} frames to {}", out.display());
    Ok(ExitCode::SUCCESS)
}
