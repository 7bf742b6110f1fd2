//! Latency of the full-size model with random weights: the encoder on one frame and on a 3-frame
//! window, the head, and a policy step with and without the frame cache (`capstan policy bench`).

use std::sync::Arc;
use std::time::Instant;

use capstan_robots::{CameraIntrinsics, DepthConvention, DepthImage, Image, RgbImage};
use capstan_skills::{ContactPolicy, PolicyFrame, PolicyInput};
use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::config::{ModelConfig, ReleasedTask};
use crate::encoder::EncoderEngine;
use crate::model::CapModel;
use crate::policy::CapPolicy;
use crate::random::random_checkpoint;
use crate::{LearnedError, Result};

/// Percentiles of repeated timings, ms.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Latency {
    /// Median.
    pub p50_ms: f64,
    /// 99th percentile (the slowest of fewer than 100 runs).
    pub p99_ms: f64,
}

impl Latency {
    /// The percentiles of timings in ms; `None` for no timings.
    pub fn of_ms(mut ms: Vec<f64>) -> Option<Self> {
        if ms.is_empty() {
            return None;
        }
        ms.sort_by(f64::total_cmp);
        let at = |q: f64| ms[((ms.len() as f64 * q) as usize).min(ms.len() - 1)];
        Some(Self { p50_ms: at(0.5), p99_ms: at(0.99) })
    }

    fn of(ms: Vec<f64>) -> Result<Self> {
        Self::of_ms(ms).ok_or_else(|| LearnedError::Input("no timings".into()))
    }
}

/// What `capstan policy bench` measured.
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    /// The encoder engine.
    pub engine: EncoderEngine,
    /// Worker threads (rayon's pool).
    pub threads: usize,
    /// Timed repetitions per figure.
    pub reps: usize,
    /// Encoder on one frame.
    pub encoder_1_frame: Latency,
    /// Encoder on the 3-frame window in one batch.
    pub encoder_3_frames: Latency,
    /// The head (adapters, GPT, codes, decoder, offsets) on a window of features.
    pub head: Latency,
    /// A policy step with the frame cache: one new frame encoded.
    pub step_cached: Latency,
    /// A policy step re-encoding the window, as the released controller does.
    pub step_uncached: Latency,
    /// Peak resident memory of the process, MiB (Linux; 0 where unknown).
    pub peak_rss_mib: f64,
}

fn time(reps: usize, mut f: impl FnMut() -> Result<()>) -> Result<Latency> {
    f()?; // warm-up
    let mut ms = Vec::with_capacity(reps);
    for _ in 0..reps {
        let t = Instant::now();
        f()?;
        ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    Latency::of(ms)
}

/// Peak resident set size, MiB, from `/proc/self/status`.
pub fn peak_rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines().find(|l| l.starts_with("VmHWM:")).and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        })
        .map_or(0.0, |kib| kib / 1024.0)
}

/// A camera frame as the robot sends it to the released controller (256x256 RGB).
fn frame(rng: &mut ChaCha8Rng, t: f64) -> Result<PolicyFrame> {
    let side = 256;
    let rgb: Vec<u8> = (0..side * side * 3).map(|_| rng.random()).collect();
    let rgb = RgbImage::from_vec(side, side, rgb).map_err(|e| LearnedError::Input(e.to_string()))?;
    Ok(PolicyFrame {
        rgb,
        depth: DepthImage { depth_m: Image::filled(side, side, 1.0), convention: DepthConvention::ZDepth },
        intrinsics: CameraIntrinsics { width: side, height: side, fx: 200.0, fy: 200.0, cx: 128.0, cy: 128.0 },
        gripper_aperture: 1.0,
        anchor_cap: Point3::new(0.0, 0.4, 0.05),
        up_camera: Vector3::new(0.0, -0.5, -0.75_f64.sqrt()),
        timestamp_s: t,
    })
}

/// Runs the benchmark on a random full-size model of `task`'s sizes.
pub fn run_bench(
    task: ReleasedTask,
    engine: EncoderEngine,
    reps: usize,
    on_progress: &dyn Fn(&str),
) -> Result<BenchReport> {
    let reps = reps.max(1);
    on_progress("building a random full-size model");
    let config = ModelConfig::released(task);
    let model = Arc::new(CapModel::from_checkpoint(&random_checkpoint(&config, 0)?, engine)?);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let frames = (0..3).map(|i| frame(&mut rng, f64::from(i))).collect::<Result<Vec<_>>>()?;
    let prepared = frames.iter().map(|f| model.prepare(&f.rgb)).collect::<Result<Vec<_>>>()?;

    on_progress("encoder, one frame");
    let encoder_1_frame = time(reps, || model.encode_prepared(&[&prepared[0]]).map(drop))?;
    on_progress("encoder, three frames");
    let encoder_3_frames = time(reps, || model.encode_prepared(&prepared.iter().collect::<Vec<_>>()).map(drop))?;
    let features = model.encode_prepared(&prepared.iter().collect::<Vec<_>>())?;
    let obs = features.iter().map(|f| model.head().adapt_feature(f)).collect::<Result<Vec<_>>>()?;
    let anchors = [[0.0, 0.4, 0.05]; 3];
    on_progress("head");
    let head = time(reps, || model.head().step(&obs, &anchors).map(drop))?;

    // A stream of new frames: each step's window is the two previous frames and a new one.
    let mut step = |policy: &mut CapPolicy, label: &str| -> Result<Latency> {
        on_progress(label);
        let mut stream: Vec<PolicyFrame> = frames.clone();
        let mut ms = Vec::with_capacity(reps);
        for i in 0..=reps {
            stream.remove(0);
            stream.push(frame(&mut rng, 3.0 + i as f64)?);
            let window: Vec<&PolicyFrame> = stream.iter().collect();
            let start = Instant::now();
            policy.act(&PolicyInput::new(&window, i)).map_err(|e| LearnedError::Input(e.to_string()))?;
            if i > 0 {
                ms.push(start.elapsed().as_secs_f64() * 1e3);
            }
        }
        Latency::of(ms)
    };
    let step_cached = step(&mut CapPolicy::new(model.clone(), "bench"), "policy step, frame cache")?;
    let step_uncached = step(&mut CapPolicy::new(model.clone(), "bench").without_cache(), "policy step, no cache")?;
    Ok(BenchReport {
        engine,
        threads: rayon::current_num_threads(),
        reps,
        encoder_1_frame,
        encoder_3_frames,
        head,
        step_cached,
        step_uncached,
        peak_rss_mib: peak_rss_mib(),
    })
}
