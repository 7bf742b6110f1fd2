//! VQ-BeT's first phase: the residual VQ-VAE on actions. An MLP encodes each 7-value action to
//! a latent, two residual codebooks quantise it (nearest code, straight-through gradient), an MLP
//! decodes it; the loss is the L1 reconstruction error plus 5 times the commitment error, and
//! the codebooks follow their assignments by exponential moving average (VQ-BeT's vendored
//! `vector_quantize_pytorch`). Codes are seeded from the first batch and a code that falls out of
//! use is re-seeded from the batch's residuals, so that no code stays dead.

use candle_core::{Device, Tensor};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::net::Mlp;
use super::params::ParamStore;
use crate::Result;
use crate::config::{HEAD_PREFIX, HeadConfig};

/// The EMA decay of the codebooks.
const EMA_DECAY: f32 = 0.99;
/// Laplace smoothing of the code counts.
const EMA_EPS: f32 = 1e-5;
/// VQ-BeT's commitment-loss weight.
pub const COMMIT_WEIGHT: f64 = 5.0;
/// A code whose smoothed count per batch falls below this is re-seeded.
const DEAD_CODE_COUNT: f32 = 0.5;

/// One residual layer's codebook and its running statistics (`C x D`, row-major).
#[derive(Debug, Clone)]
struct Codebook {
    embed: Vec<f32>,
    embed_avg: Vec<f32>,
    cluster_size: Vec<f32>,
}

impl Codebook {
    /// Code `c` set to `value`, as if it had been assigned that one vector.
    fn seed(&mut self, c: usize, value: &[f32]) {
        let d = value.len();
        self.embed[c * d..(c + 1) * d].copy_from_slice(value);
        self.embed_avg[c * d..(c + 1) * d].copy_from_slice(value);
        self.cluster_size[c] = 1.0;
    }
}

/// The residual VQ-VAE: its MLPs live in the parameter store, its codebooks here (they are not
/// trained by gradient).
#[derive(Debug)]
pub struct VqVae {
    /// Action -> latent.
    pub encoder: Mlp,
    /// Latent -> action.
    pub decoder: Mlp,
    codebooks: Vec<Codebook>,
    codes: usize,
    latent: usize,
    initialised: bool,
}

/// One phase-1 step's losses.
#[derive(Debug, Clone, Copy, Default)]
pub struct VqLosses {
    /// Mean absolute reconstruction error.
    pub reconstruction: f32,
    /// Commitment error summed over the layers.
    pub commitment: f32,
    /// Codes re-seeded this step.
    pub reseeded: usize,
}

fn sq_dist(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

impl VqVae {
    /// The VQ-VAE's MLPs under `loss_fn._vqbet._vqvae_model`, codebooks still unset.
    pub fn new(p: &mut ParamStore, config: &HeadConfig) -> Result<Self> {
        let name = format!("{HEAD_PREFIX}_vqbet._vqvae_model");
        let (a, h, d) = (config.action_dim, config.vqvae_hidden, config.latent_dim);
        let encoder = Mlp::vqvae_part(p, &format!("{name}.encoder"), a, h, d)?;
        let decoder = Mlp::vqvae_part(p, &format!("{name}.decoder"), d, h, a)?;
        let c = config.codebook_size;
        let book = Codebook { embed: vec![0.0; c * d], embed_avg: vec![0.0; c * d], cluster_size: vec![0.0; c] };
        Ok(Self { encoder, decoder, codebooks: vec![book; config.groups], codes: c, latent: d, initialised: false })
    }

    fn nearest(&self, g: usize, x: &[f32]) -> usize {
        let d = self.latent;
        let book = &self.codebooks[g].embed;
        let mut best = (0, f32::INFINITY);
        for c in 0..self.codes {
            let dist = sq_dist(x, &book[c * d..(c + 1) * d]);
            if dist < best.1 {
                best = (c, dist);
            }
        }
        best.0
    }

    /// The codes of latents `[N, D]`, residual layer by layer, and the quantised residual inputs.
    fn quantise(&self, latents: &[f32]) -> (Vec<Vec<usize>>, Vec<Vec<f32>>) {
        let mut residual = latents.to_vec();
        let mut codes = Vec::new();
        let mut inputs = Vec::new();
        for g in 0..self.codebooks.len() {
            inputs.push(residual.clone());
            codes.push(self.quantise_layer(g, &mut residual));
        }
        (codes, inputs)
    }

    /// The nearest code of layer `g` for each row of `residual`, which is left less that code.
    fn quantise_layer(&self, g: usize, residual: &mut [f32]) -> Vec<usize> {
        let d = self.latent;
        residual
            .chunks_exact_mut(d)
            .map(|row| {
                let c = self.nearest(g, row);
                row.iter_mut().zip(&self.codebooks[g].embed[c * d..(c + 1) * d]).for_each(|(x, y)| *x -= y);
                c
            })
            .collect()
    }

    fn codebook_tensor(&self, g: usize) -> Result<Tensor> {
        Ok(Tensor::from_slice(&self.codebooks[g].embed, (self.codes, self.latent), &Device::Cpu)?)
    }

    /// One training step's forward pass and codebook update; the loss to back-propagate into the
    /// MLPs is returned with its parts.
    pub fn step(&mut self, actions: &Tensor, rng: &mut ChaCha8Rng) -> Result<(Tensor, VqLosses)> {
        let z = self.encoder.forward(actions)?;
        let zv: Vec<f32> = z.detach().flatten_all()?.to_vec1()?;
        let d = self.latent;
        let n = zv.len() / d;
        if !self.initialised {
            self.seed_codes(&zv, rng);
        }
        let (codes, inputs) = self.quantise(&zv);
        // Straight through: the decoder sees the quantised latent, the encoder gets its gradient.
        let mut quantised = Tensor::zeros((n, d), candle_core::DType::F32, &Device::Cpu)?;
        let mut commitment = Tensor::zeros((), candle_core::DType::F32, &Device::Cpu)?;
        for (g, layer) in codes.iter().enumerate() {
            let idx = Tensor::from_vec(layer.iter().map(|&c| c as u32).collect::<Vec<_>>(), n, &Device::Cpu)?;
            let q = self.codebook_tensor(g)?.index_select(&idx, 0)?;
            // The residual entering layer g depends on z through the identity.
            let residual_in = (z.clone() - quantised.clone())?;
            commitment = (commitment + (residual_in - &q)?.sqr()?.mean_all()?)?;
            quantised = (quantised + q)?;
        }
        let z_q = (&z + (quantised - &z)?.detach())?;
        let decoded = self.decoder.forward(&z_q)?;
        let reconstruction = (decoded - actions)?.abs()?.mean_all()?;
        let loss = (&reconstruction + (&commitment * COMMIT_WEIGHT)?)?;
        let reseeded = self.update_codebooks(&codes, &inputs, rng);
        let losses =
            VqLosses { reconstruction: reconstruction.to_scalar()?, commitment: commitment.to_scalar()?, reseeded };
        Ok((loss, losses))
    }

    fn seed_codes(&mut self, latents: &[f32], rng: &mut ChaCha8Rng) {
        let d = self.latent;
        let n = latents.len() / d;
        let mut residual = latents.to_vec();
        for g in 0..self.codebooks.len() {
            for c in 0..self.codes {
                let r = rng.random_range(0..n);
                self.codebooks[g].seed(c, &residual[r * d..(r + 1) * d]);
            }
            self.quantise_layer(g, &mut residual);
        }
        self.initialised = true;
    }

    fn update_codebooks(&mut self, codes: &[Vec<usize>], inputs: &[Vec<f32>], rng: &mut ChaCha8Rng) -> usize {
        let d = self.latent;
        let mut reseeded = 0;
        for (g, (layer, x)) in codes.iter().zip(inputs).enumerate() {
            let n = layer.len();
            let mut counts = vec![0f32; self.codes];
            let mut sums = vec![0f32; self.codes * d];
            for (r, &c) in layer.iter().enumerate() {
                counts[c] += 1.0;
                sums[c * d..(c + 1) * d].iter_mut().zip(&x[r * d..(r + 1) * d]).for_each(|(s, v)| *s += v);
            }
            let book = &mut self.codebooks[g];
            for (size, count) in book.cluster_size.iter_mut().zip(&counts) {
                *size = EMA_DECAY * *size + (1.0 - EMA_DECAY) * count;
            }
            for (avg, sum) in book.embed_avg.iter_mut().zip(&sums) {
                *avg = EMA_DECAY * *avg + (1.0 - EMA_DECAY) * sum;
            }
            let total: f32 = book.cluster_size.iter().sum();
            for c in 0..self.codes {
                if book.cluster_size[c] < DEAD_CODE_COUNT {
                    let r = rng.random_range(0..n);
                    book.seed(c, &x[r * d..(r + 1) * d]);
                    reseeded += 1;
                    continue;
                }
                let smoothed = (book.cluster_size[c] + EMA_EPS) / (total + self.codes as f32 * EMA_EPS) * total;
                for k in 0..d {
                    book.embed[c * d + k] = book.embed_avg[c * d + k] / smoothed;
                }
            }
        }
        reseeded
    }

    /// The two codes of each action `[N, 7]`.
    pub fn codes(&self, actions: &Tensor) -> Result<Vec<[usize; 2]>> {
        let z: Vec<f32> = self.encoder.forward(actions)?.flatten_all()?.to_vec1()?;
        let (codes, _) = self.quantise(&z);
        Ok((0..codes[0].len()).map(|r| [codes[0][r], codes[1][r]]).collect())
    }

    /// The decoded action of every code pair, `[C * C, 7]`, row `c1 * C + c2`.
    pub fn decoded_table(&self) -> Result<Tensor> {
        let c = self.codes;
        let (e0, e1) = (self.codebook_tensor(0)?, self.codebook_tensor(1)?);
        let first = e0.unsqueeze(1)?.broadcast_as((c, c, self.latent))?;
        let second = e1.unsqueeze(0)?.broadcast_as((c, c, self.latent))?;
        let latents = (first + second)?.reshape((c * c, self.latent))?;
        self.decoder.forward(&latents)
    }

    /// The codebook tensors under both registrations of the VQ-VAE (`_rvq` and
    /// `_vqbet._vqvae_model`, one module in the authors' code).
    pub fn codebook_buffers(&self) -> Result<Vec<(String, Tensor)>> {
        let (c, d) = (self.codes, self.latent);
        let mut out = Vec::new();
        for g in 0..self.codebooks.len() {
            let b = &self.codebooks[g];
            for name in [format!("{HEAD_PREFIX}_rvq"), format!("{HEAD_PREFIX}_vqbet._vqvae_model")] {
                let cb = format!("{name}.vq_layer.layers.{g}._codebook");
                out.push((format!("{cb}.initted"), Tensor::new(&[1f32], &Device::Cpu)?));
                out.push((format!("{cb}.cluster_size"), Tensor::from_slice(&b.cluster_size, (1, c), &Device::Cpu)?));
                out.push((format!("{cb}.embed_avg"), Tensor::from_slice(&b.embed_avg, (1, c, d), &Device::Cpu)?));
                out.push((format!("{cb}.embed"), Tensor::from_slice(&b.embed, (1, c, d), &Device::Cpu)?));
            }
        }
        Ok(out)
    }

    /// Restores the codebooks from a checkpoint's `_vqbet._vqvae_model` tensors.
    pub fn load_codebooks(&mut self, tensors: &std::collections::BTreeMap<String, Tensor>) -> Result<()> {
        for g in 0..self.codebooks.len() {
            let cb = format!("{HEAD_PREFIX}_vqbet._vqvae_model.vq_layer.layers.{g}._codebook");
            let get = |leaf: &str| -> Result<Vec<f32>> {
                let key = format!("{cb}.{leaf}");
                let t = tensors.get(&key).ok_or_else(|| crate::LearnedError::MissingKey {
                    key: key.clone(),
                    expected: Vec::new(),
                    unexpected: None,
                })?;
                Ok(t.flatten_all()?.to_vec1()?)
            };
            let book =
                Codebook { embed: get("embed")?, embed_avg: get("embed_avg")?, cluster_size: get("cluster_size")? };
            if book.embed.len() != self.codes * self.latent || book.cluster_size.len() != self.codes {
                return Err(crate::LearnedError::Config(format!("codebook {g} has the wrong size")));
            }
            self.codebooks[g] = book;
        }
        self.initialised = true;
        Ok(())
    }
}
