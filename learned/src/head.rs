//! The VQ-BeT head: the anchor and image adapters, the GPT over the window, the sequential code
//! heads, the residual codebooks, the VQ-VAE decoder and the offsets.

use candle_core::{D, Device, Tensor};
use candle_nn::{LayerNorm, Module};
use rayon::prelude::*;

use crate::checkpoint::Checkpoint;
use crate::config::{HEAD_PREFIX, HeadConfig};
use crate::{LearnedError, Result};

/// nanoGPT's LayerNorm epsilon (PyTorch's default).
const LN_EPS: f64 = 1e-5;

/// A linear layer for the head's few rows (a window of 3 steps, or 1): each weight row is read
/// once and dotted with every input row, in parallel over outputs. At these sizes the layer is
/// bound by reading the weights; a general matrix product packs them first and measured slower.
#[derive(Debug)]
struct Linear {
    /// `[out, in]` row-major, PyTorch's layout.
    weight: Vec<f32>,
    bias: Option<Vec<f32>>,
    inputs: usize,
    outputs: usize,
}

fn dot(a: &[f32], b: &[f32]) -> f32 {
    // Eight independent sums so that the compiler vectorises the loop.
    let mut acc = [0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f32 = ca.remainder().iter().zip(cb.remainder()).map(|(x, y)| x * y).sum();
    for (x, y) in ca.zip(cb) {
        for i in 0..8 {
            acc[i] += x[i] * y[i];
        }
    }
    acc.iter().sum::<f32>() + tail
}

impl Linear {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (m, k) = x.dims2()?;
        if k != self.inputs {
            return Err(LearnedError::Input(format!("{k} inputs to a linear layer of {}", self.inputs)));
        }
        let x: Vec<f32> = x.flatten_all()?.to_vec1()?;
        let n = self.outputs;
        // Output-major while computing (one weight row per task), transposed at the end.
        let mut by_output = vec![0f32; n * m];
        by_output.par_chunks_mut(m * 16).enumerate().for_each(|(chunk, out)| {
            for (j, o) in out.chunks_exact_mut(m).enumerate() {
                let row = chunk * 16 + j;
                let w = &self.weight[row * k..(row + 1) * k];
                let b = self.bias.as_ref().map_or(0.0, |b| b[row]);
                for (r, v) in o.iter_mut().enumerate() {
                    *v = dot(&x[r * k..(r + 1) * k], w) + b;
                }
            }
        });
        let mut y = vec![0f32; m * n];
        for (o, vals) in by_output.chunks_exact(m).enumerate() {
            for (r, v) in vals.iter().enumerate() {
                y[r * n + o] = *v;
            }
        }
        Ok(Tensor::from_vec(y, (m, n), &Device::Cpu)?)
    }
}

fn linear(ckpt: &Checkpoint, name: &str, bias: bool) -> Result<Linear> {
    let key = format!("{name}.weight");
    let (outputs, inputs) = ckpt.require(&key)?.dims2()?;
    let weight = ckpt.values(&key)?;
    let bias = if bias { Some(ckpt.values(&format!("{name}.bias"))?) } else { None };
    Ok(Linear { weight, bias, inputs, outputs })
}

fn layer_norm(ckpt: &Checkpoint, name: &str) -> Result<LayerNorm> {
    Ok(LayerNorm::new(
        ckpt.require(&format!("{name}.weight"))?.clone(),
        ckpt.require(&format!("{name}.bias"))?.clone(),
        LN_EPS,
    ))
}

/// Linears with ReLU between them: the authors' MLP (linears at 0, 3, 6, …; dropout is off in
/// eval) and the VQ-VAE's decoder.
#[derive(Debug)]
struct Mlp(Vec<Linear>);

impl Mlp {
    fn load(ckpt: &Checkpoint, name: &str, layers: usize) -> Result<Self> {
        (0..layers).map(|i| linear(ckpt, &format!("{name}.{}", 3 * i), true)).collect::<Result<_>>().map(Self)
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut x = x.clone();
        for (i, l) in self.0.iter().enumerate() {
            x = l.forward(&x)?;
            if i + 1 < self.0.len() {
                x = x.relu()?;
            }
        }
        Ok(x)
    }
}

#[derive(Debug)]
struct GptBlock {
    ln_1: LayerNorm,
    c_attn: Linear,
    attn_proj: Linear,
    ln_2: LayerNorm,
    c_fc: Linear,
    mlp_proj: Linear,
}

/// What the head computed for one window.
#[derive(Debug, Clone, PartialEq)]
pub struct HeadOutput {
    /// The GPT's output per window step, oldest first.
    pub gpt_output: Vec<Vec<f32>>,
    /// The chosen first and second codes.
    pub codes: [usize; 2],
    /// The action: delta translation (m), axis-angle rotation (rad), gripper in [0, 1], CAP's frame.
    pub action: Vec<f32>,
}

/// The head's weights, ready to run.
#[derive(Debug)]
pub struct Head {
    config: HeadConfig,
    obs_adapter: Linear,
    goal_adapter: Linear,
    wte: Linear,
    wpe: Tensor,
    blocks: Vec<GptBlock>,
    ln_f: LayerNorm,
    lm_head: Linear,
    bin1: Mlp,
    bin2: Mlp,
    offset: Mlp,
    /// `groups` codebooks of `codebook_size x latent_dim`.
    codebooks: Vec<Tensor>,
    /// The VQ-VAE decoder (latent -> hidden -> hidden -> action, ReLU between).
    decoder: Mlp,
}

impl Head {
    /// The head from a checkpoint whose layout was checked against `config`.
    pub fn load(ckpt: &Checkpoint, config: &HeadConfig) -> Result<Self> {
        let p = HEAD_PREFIX;
        let gpt = format!("{p}_vqbet._gpt_model");
        let vq = format!("{p}_vqbet._map_to_cbet_preds");
        // The VQ-VAE is one module registered twice; the forward pass uses `_vqbet._vqvae_model`.
        let vqvae = format!("{p}_vqbet._vqvae_model");
        let blocks = (0..config.gpt.layers)
            .map(|l| {
                let b = format!("{gpt}.transformer.h.{l}");
                Ok(GptBlock {
                    ln_1: layer_norm(ckpt, &format!("{b}.ln_1"))?,
                    c_attn: linear(ckpt, &format!("{b}.attn.c_attn"), true)?,
                    attn_proj: linear(ckpt, &format!("{b}.attn.c_proj"), true)?,
                    ln_2: layer_norm(ckpt, &format!("{b}.ln_2"))?,
                    c_fc: linear(ckpt, &format!("{b}.mlp.c_fc"), true)?,
                    mlp_proj: linear(ckpt, &format!("{b}.mlp.c_proj"), true)?,
                })
            })
            .collect::<Result<_>>()?;
        let codebooks = (0..config.groups)
            .map(|g| Ok(ckpt.require(&format!("{vqvae}.vq_layer.layers.{g}._codebook.embed"))?.squeeze(0)?))
            .collect::<Result<_>>()?;
        let decoder = ["encoder.0", "encoder.2", "fc"]
            .iter()
            .map(|n| linear(ckpt, &format!("{vqvae}.decoder.{n}"), true))
            .collect::<Result<_>>()
            .map(Mlp)?;
        Ok(Self {
            config: config.clone(),
            obs_adapter: linear(ckpt, &format!("{p}_obs_adapter"), false)?,
            goal_adapter: linear(ckpt, &format!("{p}_goal_adapter.linear"), false)?,
            wte: linear(ckpt, &format!("{gpt}.transformer.wte"), true)?,
            wpe: ckpt.require(&format!("{gpt}.transformer.wpe.weight"))?.clone(),
            blocks,
            ln_f: layer_norm(ckpt, &format!("{gpt}.transformer.ln_f"))?,
            lm_head: linear(ckpt, &format!("{gpt}.lm_head"), false)?,
            bin1: Mlp::load(ckpt, &format!("{vq}_bin1"), config.bin1_hidden.len() + 1)?,
            bin2: Mlp::load(ckpt, &format!("{vq}_bin2"), config.bin2_hidden.len() + 1)?,
            offset: Mlp::load(ckpt, &format!("{vq}_offset"), config.offset_hidden.len() + 1)?,
            codebooks,
            decoder,
        })
    }

    /// The sizes.
    pub fn config(&self) -> &HeadConfig {
        &self.config
    }

    /// The image half of a GPT input step from an encoder feature (what the frame cache keeps).
    pub fn adapt_feature(&self, feature: &[f32]) -> Result<Vec<f32>> {
        if feature.len() != self.config.feature_dim {
            return Err(LearnedError::Input(format!(
                "feature of {} values, expected {}",
                feature.len(),
                self.config.feature_dim
            )));
        }
        let x = Tensor::from_slice(feature, (1, feature.len()), &Device::Cpu)?;
        Ok(self.obs_adapter.forward(&x)?.squeeze(0)?.to_vec1()?)
    }

    fn attention(&self, block: &GptBlock, x: &Tensor, mask: &Tensor) -> Result<Tensor> {
        let (t, c) = x.dims2()?;
        let heads = self.config.gpt.heads;
        let hs = c / heads;
        let qkv = block.c_attn.forward(x)?;
        let split = |i: usize| -> Result<Tensor> {
            Ok(qkv.narrow(1, i * c, c)?.reshape((t, heads, hs))?.transpose(0, 1)?.contiguous()?)
        };
        let (q, k, v) = (split(0)?, split(1)?, split(2)?);
        let att = (q.matmul(&k.t()?)? / (hs as f64).sqrt())?.broadcast_add(mask)?;
        let att = candle_nn::ops::softmax_last_dim(&att)?;
        let y = att.matmul(&v)?.transpose(0, 1)?.reshape((t, c))?;
        block.attn_proj.forward(&y)
    }

    /// The GPT over a window of (image half, anchor) steps, oldest first.
    pub fn gpt(&self, obs: &[Vec<f32>], anchors: &[[f32; 3]]) -> Result<Tensor> {
        let t = obs.len();
        if t == 0 || t != anchors.len() || t > self.config.gpt.block_size {
            return Err(LearnedError::Input(format!("{t} window steps for {} anchors", anchors.len())));
        }
        let half = self.config.half_input();
        let obs_flat: Vec<f32> = obs.iter().flatten().copied().collect();
        if obs_flat.len() != t * half {
            return Err(LearnedError::Input(format!("image halves of the wrong width (expected {half})")));
        }
        let obs = Tensor::from_vec(obs_flat, (t, half), &Device::Cpu)?;
        let anchors = Tensor::from_vec(anchors.iter().flatten().copied().collect::<Vec<f32>>(), (t, 3), &Device::Cpu)?;
        // The authors concatenate the goal (anchor) first, then the image.
        let input = Tensor::cat(&[self.goal_adapter.forward(&anchors)?, obs], 1)?;
        let mut x = self.wte.forward(&input)?.broadcast_add(&self.wpe.narrow(0, 0, t)?)?;
        let mask: Vec<f32> = (0..t * t).map(|i| if i % t > i / t { f32::NEG_INFINITY } else { 0.0 }).collect();
        let mask = Tensor::from_vec(mask, (t, t), &Device::Cpu)?;
        for block in &self.blocks {
            x = (&x + self.attention(block, &block.ln_1.forward(&x)?, &mask)?)?;
            let m = block.mlp_proj.forward(&block.c_fc.forward(&block.ln_2.forward(&x)?)?.gelu()?)?;
            x = (x + m)?;
        }
        self.lm_head.forward(&self.ln_f.forward(&x)?)
    }

    /// The action for the newest step of a full window: codes by argmax (the released
    /// temperature 1e-6), decode(sum of the codes) plus their offsets.
    pub fn step(&self, obs: &[Vec<f32>], anchors: &[[f32; 3]]) -> Result<HeadOutput> {
        let out = self.gpt(obs, anchors)?;
        let t = out.dim(0)?;
        let last = out.narrow(0, t - 1, 1)?;
        let c = self.config.codebook_size;
        let code1 = argmax(&self.bin1.forward(&last)?.squeeze(0)?.to_vec1()?)?;
        let mut one_hot = vec![0f32; c];
        one_hot[code1] = 1.0;
        let with_code = Tensor::cat(&[last.clone(), Tensor::from_vec(one_hot, (1, c), &Device::Cpu)?], D::Minus1)?;
        let code2 = argmax(&self.bin2.forward(&with_code)?.squeeze(0)?.to_vec1()?)?;
        let a = self.config.action_dim;
        let offsets: Vec<f32> = self.offset.forward(&last)?.squeeze(0)?.to_vec1()?;
        let latent = (self.codebooks[0].get(code1)? + self.codebooks[1].get(code2)?)?.unsqueeze(0)?;
        let decoded: Vec<f32> = self.decoder.forward(&latent)?.squeeze(0)?.to_vec1()?;
        // Offsets are laid out (group, code, value).
        let action: Vec<f32> =
            (0..a).map(|j| decoded[j] + offsets[code1 * a + j] + offsets[(c + code2) * a + j]).collect();
        if action.iter().any(|v| !v.is_finite()) {
            return Err(LearnedError::NonFinite { what: "action" });
        }
        Ok(HeadOutput { gpt_output: out.to_vec2()?, codes: [code1, code2], action })
    }
}

/// The first index of the largest value (PyTorch's argmax); a NaN is an error.
fn argmax(values: &[f32]) -> Result<usize> {
    if values.iter().any(|v| v.is_nan()) {
        return Err(LearnedError::NonFinite { what: "code logit" });
    }
    let mut best = 0;
    for (i, v) in values.iter().enumerate() {
        if *v > values[best] {
            best = i;
        }
    }
    Ok(best)
}
