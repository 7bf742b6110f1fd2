//! Checkpoints with random weights at any configuration, for benchmarks and end-to-end runs
//! (`capstan policy random`). The values are shaped like a trained network's: unit-variance
//! activations, sane batch-norm statistics, a causal mask where the layout keeps one.

use candle_core::{Device, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::Result;
use crate::checkpoint::Checkpoint;
use crate::config::ModelConfig;

fn normal(rng: &mut ChaCha8Rng) -> f32 {
    // Box-Muller; rand's distributions crate is not otherwise needed.
    let u1: f32 = rng.random_range(f32::EPSILON..1.0);
    let u2: f32 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

fn values(name: &str, shape: &[usize], rng: &mut ChaCha8Rng) -> Vec<f32> {
    let n: usize = shape.iter().product();
    let leaf = name.rsplit('.').next().unwrap_or(name);
    let is_norm =
        name.contains(".bn") || name.contains("downsample.1") || name.contains(".ln_") || name.contains("ln_f");
    match leaf {
        "running_var" => (0..n).map(|_| rng.random_range(0.5..1.5)).collect(),
        "running_mean" => (0..n).map(|_| 0.1 * normal(rng)).collect(),
        "num_batches_tracked" | "cluster_size" => vec![0.0; n],
        "initted" | "_obs_mask_token" => vec![1.0; n],
        "embed" | "embed_avg" => (0..n).map(|_| normal(rng)).collect(),
        // The causal mask buffer: lower-triangular ones.
        "bias" if shape.len() == 4 => {
            let b = shape[3];
            (0..n).map(|i| if (i % b) <= (i / b) % b { 1.0 } else { 0.0 }).collect()
        }
        "weight" if is_norm => (0..n).map(|_| rng.random_range(0.5..1.5)).collect(),
        _ if shape.len() <= 1 => (0..n).map(|_| 0.02 * normal(rng)).collect(),
        _ => {
            let fan_in: usize = shape[1..].iter().product();
            let scale = 1.0 / (fan_in as f32).sqrt();
            (0..n).map(|_| scale * normal(rng)).collect()
        }
    }
}

/// A checkpoint of `config`'s layout with seeded random values.
pub fn random_checkpoint(config: &ModelConfig, seed: u64) -> Result<Checkpoint> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let tensors = config
        .layout()
        .into_iter()
        .map(|(name, shape)| {
            let v = values(&name, &shape, &mut rng);
            Ok((name, Tensor::from_vec(v, shape, &Device::Cpu)?))
        })
        .collect::<Result<Vec<_>>>()?;
    Checkpoint::from_tensors(tensors, config.meta())
}
