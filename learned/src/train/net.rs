//! The CAP model as a trainable network on candle's autodiff: the ResNet encoder with batch
//! norm in training mode, the adapters, the GPT and the code and offset heads, under the
//! released names so that what it saves is what the runtime ([`crate::CapModel`]) loads.

use std::collections::BTreeMap;

use candle_core::{D, DType, Device, Tensor};

use super::params::ParamStore;
use crate::config::{BlockKind, ENCODER_PREFIX, EncoderConfig, HEAD_PREFIX, HeadConfig};
use crate::{LearnedError, Result};

/// timm's batch-norm epsilon, and PyTorch's momentum for the running statistics.
const BN_EPS: f64 = 1e-5;
const BN_MOMENTUM: f64 = 0.1;
/// nanoGPT's LayerNorm epsilon.
const LN_EPS: f64 = 1e-5;

/// A linear layer `y = x Wᵀ + b`, PyTorch's `[out, in]` weight.
#[derive(Debug, Clone)]
pub struct Linear {
    weight: Tensor,
    bias: Option<Tensor>,
}

impl Linear {
    /// PyTorch's default initialisation, U(±1/√in), or nanoGPT's N(0, 0.02) with a zero bias.
    pub fn new(
        p: &mut ParamStore,
        name: &str,
        inputs: usize,
        outputs: usize,
        bias: bool,
        gpt_init: bool,
    ) -> Result<Self> {
        let bound = 1.0 / (inputs as f32).sqrt();
        let weight = if gpt_init {
            p.normal(format!("{name}.weight"), &[outputs, inputs], 0.02)?
        } else {
            p.uniform(format!("{name}.weight"), &[outputs, inputs], bound)?
        };
        let bias = if !bias {
            None
        } else if gpt_init {
            Some(p.constant(format!("{name}.bias"), &[outputs], 0.0)?)
        } else {
            Some(p.uniform(format!("{name}.bias"), &[outputs], bound)?)
        };
        Ok(Self { weight, bias })
    }

    /// `x` is `[rows, in]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = x.matmul(&self.weight.t()?)?;
        Ok(match &self.bias {
            Some(b) => y.broadcast_add(b)?,
            None => y,
        })
    }
}

/// The authors' MLP: linears at 0, 3, 6, … with ReLU between (dropout off).
#[derive(Debug, Clone)]
pub struct Mlp(Vec<Linear>);

impl Mlp {
    /// `input -> hidden… -> output`.
    pub fn new(p: &mut ParamStore, name: &str, input: usize, hidden: &[usize], output: usize) -> Result<Self> {
        let mut dims = vec![input];
        dims.extend_from_slice(hidden);
        dims.push(output);
        let layers = dims
            .windows(2)
            .enumerate()
            .map(|(i, w)| Linear::new(p, &format!("{name}.{}", 3 * i), w[0], w[1], true, false))
            .collect::<Result<_>>()?;
        Ok(Self(layers))
    }

    /// The VQ-VAE's encoder or decoder (`encoder.0`, `encoder.2`, `fc`).
    pub fn vqvae_part(p: &mut ParamStore, name: &str, input: usize, hidden: usize, output: usize) -> Result<Self> {
        Ok(Self(vec![
            Linear::new(p, &format!("{name}.encoder.0"), input, hidden, true, false)?,
            Linear::new(p, &format!("{name}.encoder.2"), hidden, hidden, true, false)?,
            Linear::new(p, &format!("{name}.fc"), hidden, output, true, false)?,
        ]))
    }

    /// `x` is `[rows, input]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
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

/// Batch norm whose running statistics live in the store's buffers.
#[derive(Debug, Clone)]
struct BatchNorm {
    name: String,
    weight: Tensor,
    bias: Tensor,
}

impl BatchNorm {
    fn new(p: &mut ParamStore, name: &str, c: usize) -> Result<Self> {
        let weight = p.constant(format!("{name}.weight"), &[c], 1.0)?;
        let bias = p.constant(format!("{name}.bias"), &[c], 0.0)?;
        p.constant_buffer(format!("{name}.running_mean"), &[c], 0.0)?;
        p.constant_buffer(format!("{name}.running_var"), &[c], 1.0)?;
        p.buffer(format!("{name}.num_batches_tracked"), Tensor::zeros((), DType::F32, &Device::Cpu)?);
        Ok(Self { name: name.to_owned(), weight, bias })
    }

    /// NHWC in; batch statistics (updating the running ones) when training, else the running ones.
    fn forward(&self, x: &Tensor, train: bool, buffers: &mut BTreeMap<String, Tensor>) -> Result<Tensor> {
        let c = x.dim(3)?;
        let key = |s: &str| format!("{}.{s}", self.name);
        let running = |buffers: &BTreeMap<String, Tensor>, s: &str| -> Result<Vec<f32>> {
            Ok(buffers.get(&key(s)).ok_or_else(|| missing(&key(s)))?.to_vec1()?)
        };
        let (mean, var) = if train {
            let values: Vec<f32> = x.flatten_all()?.to_vec1()?;
            let (mean, var) = super::norm::channel_stats(&values, c);
            let n = (values.len() / c) as f32;
            let unbiased = n / (n - 1.0).max(1.0);
            let m = BN_MOMENTUM as f32;
            let rm: Vec<f32> =
                running(buffers, "running_mean")?.iter().zip(&mean).map(|(r, b)| (1.0 - m) * r + m * b).collect();
            let rv: Vec<f32> = running(buffers, "running_var")?
                .iter()
                .zip(&var)
                .map(|(r, b)| (1.0 - m) * r + m * b * unbiased)
                .collect();
            buffers.insert(key("running_mean"), Tensor::from_vec(rm, c, &Device::Cpu)?);
            buffers.insert(key("running_var"), Tensor::from_vec(rv, c, &Device::Cpu)?);
            if let Some(nb) = buffers.get(&key("num_batches_tracked")) {
                let next = (nb + 1.0)?;
                buffers.insert(key("num_batches_tracked"), next);
            }
            (mean, var)
        } else {
            (running(buffers, "running_mean")?, running(buffers, "running_var")?)
        };
        let inv_std = var.iter().map(|v| 1.0 / (v + BN_EPS as f32).sqrt()).collect();
        let op = super::norm::BatchNormOp { mean, inv_std, batch_stats: train };
        super::norm::batch_norm(x, &self.weight, &self.bias, op)
    }
}

fn missing(key: &str) -> LearnedError {
    LearnedError::MissingKey { key: key.to_owned(), expected: Vec::new(), unexpected: None }
}

/// A bias-free convolution followed by its batch norm.
#[derive(Debug, Clone)]
struct ConvBn {
    weight: Tensor,
    stride: usize,
    pad: usize,
    bn: BatchNorm,
}

impl ConvBn {
    /// timm's initialisation: Kaiming normal, fan out, ReLU gain.
    fn new(
        p: &mut ParamStore,
        conv: &str,
        bn: &str,
        cin: usize,
        cout: usize,
        kernel: usize,
        stride: usize,
    ) -> Result<Self> {
        let std = (2.0 / (cout * kernel * kernel) as f32).sqrt();
        let weight = p.normal(format!("{conv}.weight"), &[cout, cin, kernel, kernel], std)?;
        Ok(Self { weight, stride, pad: kernel / 2, bn: BatchNorm::new(p, bn, cout)? })
    }

    fn forward(&self, x: &Tensor, train: bool, buffers: &mut BTreeMap<String, Tensor>) -> Result<Tensor> {
        let y = super::im2col::conv2d_nhwc(x, &self.weight, self.stride, self.pad)?;
        self.bn.forward(&y, train, buffers)
    }
}

#[derive(Debug, Clone)]
struct Block {
    convs: Vec<ConvBn>,
    downsample: Option<ConvBn>,
}

/// timm's ResNet without its classifier, trainable.
#[derive(Debug, Clone)]
pub struct TrainEncoder {
    stem: ConvBn,
    blocks: Vec<Block>,
}

impl TrainEncoder {
    /// The encoder of `config`, initialised from the store's seed.
    pub fn new(p: &mut ParamStore, config: &EncoderConfig) -> Result<Self> {
        let pre = ENCODER_PREFIX;
        let stem = ConvBn::new(p, &format!("{pre}conv1"), &format!("{pre}bn1"), 3, config.stem_width, 7, 2)?;
        let mut blocks = Vec::new();
        for (i, s) in config.stages.iter().enumerate() {
            for b in 0..s.blocks {
                let name = format!("{pre}layer{}.{b}", i + 1);
                let cin = if b == 0 { config.stage_input(i) } else { s.out_channels };
                let stride = if b == 0 { s.stride } else { 1 };
                let c = |p: &mut ParamStore, k: usize, ci: usize, co: usize, kernel: usize, st: usize| {
                    ConvBn::new(p, &format!("{name}.conv{k}"), &format!("{name}.bn{k}"), ci, co, kernel, st)
                };
                let convs = match config.block {
                    BlockKind::Basic => {
                        vec![c(p, 1, cin, s.out_channels, 3, stride)?, c(p, 2, s.out_channels, s.out_channels, 3, 1)?]
                    }
                    BlockKind::Bottleneck => vec![
                        c(p, 1, cin, s.width, 1, 1)?,
                        c(p, 2, s.width, s.width, 3, stride)?,
                        c(p, 3, s.width, s.out_channels, 1, 1)?,
                    ],
                };
                let downsample = if b == 0 && (s.stride != 1 || cin != s.out_channels) {
                    Some(ConvBn::new(
                        p,
                        &format!("{name}.downsample.0"),
                        &format!("{name}.downsample.1"),
                        cin,
                        s.out_channels,
                        1,
                        stride,
                    )?)
                } else {
                    None
                };
                blocks.push(Block { convs, downsample });
            }
        }
        Ok(Self { stem, blocks })
    }

    /// Pooled features `[N, F]` of normalised images `[N, H, W, 3]` (channels last, as
    /// [`crate::PreparedImage`] holds them).
    pub fn forward(&self, x: &Tensor, train: bool, buffers: &mut BTreeMap<String, Tensor>) -> Result<Tensor> {
        let x = self.stem.forward(x, train, buffers)?.relu()?;
        let mut x = max_pool_3x3_s2(&x)?;
        for block in &self.blocks {
            let mut y = x.clone();
            for (i, conv) in block.convs.iter().enumerate() {
                y = conv.forward(&y, train, buffers)?;
                if i + 1 < block.convs.len() {
                    y = y.relu()?;
                }
            }
            let shortcut = match &block.downsample {
                Some(d) => d.forward(&x, train, buffers)?,
                None => x,
            };
            x = (y + shortcut)?.relu()?;
        }
        Ok(x.mean((1, 2))?)
    }
}

/// timm's stem pooling (3x3, stride 2, padding 1) as maxima of strided views, which candle can
/// differentiate (its own max-pool backward needs the kernel equal to the stride). The input
/// follows a ReLU, so zero padding is the same as -inf padding.
fn max_pool_3x3_s2(x: &Tensor) -> Result<Tensor> {
    // Along `dim` (of size n): out[o] = max(p[2o], p[2o + 1], p[2o + 2]) over the padded p.
    let pool = |x: &Tensor, dim: usize| -> Result<Tensor> {
        let n = x.dim(dim)?;
        let out = (n + 2 - 3) / 2 + 1;
        let p = x.pad_with_zeros(dim, 1, 2 * out + 2 - n - 1)?;
        let tap = |k: usize| -> Result<Tensor> {
            let mut shape = p.dims().to_vec();
            shape[dim] = out;
            shape.insert(dim + 1, 2);
            Ok(p.narrow(dim, k, 2 * out)?.reshape(shape)?.narrow(dim + 1, 0, 1)?.squeeze(dim + 1)?)
        };
        Ok(tap(0)?.maximum(&tap(1)?)?.maximum(&tap(2)?)?)
    };
    pool(&pool(x, 1)?, 2)
}

#[derive(Debug, Clone)]
struct LayerNorm {
    weight: Tensor,
    bias: Tensor,
}

impl LayerNorm {
    fn new(p: &mut ParamStore, name: &str, c: usize) -> Result<Self> {
        Ok(Self {
            weight: p.constant(format!("{name}.weight"), &[c], 1.0)?,
            bias: p.constant(format!("{name}.bias"), &[c], 0.0)?,
        })
    }

    /// Over the last dimension, from primitive operations (candle's fused layer norm has no
    /// backward pass).
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mean = x.mean_keepdim(D::Minus1)?;
        let centred = x.broadcast_sub(&mean)?;
        let var = centred.sqr()?.mean_keepdim(D::Minus1)?;
        let normed = centred.broadcast_div(&(var + LN_EPS)?.sqrt()?)?;
        Ok(normed.broadcast_mul(&self.weight)?.broadcast_add(&self.bias)?)
    }
}

#[derive(Debug, Clone)]
struct GptBlock {
    ln_1: LayerNorm,
    c_attn: Linear,
    attn_proj: Linear,
    ln_2: LayerNorm,
    c_fc: Linear,
    mlp_proj: Linear,
}

/// The VQ-BeT head before the codebooks: adapters, GPT, code and offset MLPs.
#[derive(Debug, Clone)]
pub struct TrainHead {
    config: HeadConfig,
    obs_adapter: Linear,
    goal_adapter: Linear,
    wte: Linear,
    wpe: Tensor,
    blocks: Vec<GptBlock>,
    ln_f: LayerNorm,
    lm_head: Linear,
    /// First-code MLP.
    pub bin1: Mlp,
    /// Second-code MLP (GPT output and the first code one-hot).
    pub bin2: Mlp,
    /// Offset MLP.
    pub offset: Mlp,
}

/// What the head computed for a batch of windows, every step of every window (`N = B * T` rows).
#[derive(Debug)]
pub struct HeadForward {
    /// GPT output, `[N, out]`.
    pub gpt_output: Tensor,
    /// First-code logits, `[N, C]`.
    pub logits1: Tensor,
    /// Offsets, `[N, G * C * A]`, laid out (group, code, value).
    pub offsets: Tensor,
}

impl TrainHead {
    /// The head of `config`; its `_obs_mask_token` and causal masks go in as buffers.
    pub fn new(p: &mut ParamStore, config: &HeadConfig) -> Result<Self> {
        let pre = HEAD_PREFIX;
        let half = config.half_input();
        let g = &config.gpt;
        p.constant_buffer(format!("{pre}_obs_mask_token"), &[half], 1.0)?;
        let obs_adapter = Linear::new(p, &format!("{pre}_obs_adapter"), config.feature_dim, half, false, false)?;
        let goal_adapter = Linear::new(p, &format!("{pre}_goal_adapter.linear"), 3, half, false, false)?;
        let gpt = format!("{pre}_vqbet._gpt_model");
        let wte = Linear::new(p, &format!("{gpt}.transformer.wte"), g.input_dim, g.width, true, true)?;
        let wpe = p.normal(format!("{gpt}.transformer.wpe.weight"), &[g.block_size, g.width], 0.02)?;
        let b = g.block_size;
        let causal: Vec<f32> = (0..b * b).map(|i| if i % b <= i / b { 1.0 } else { 0.0 }).collect();
        let mut blocks = Vec::new();
        for l in 0..g.layers {
            let n = format!("{gpt}.transformer.h.{l}");
            p.buffer(format!("{n}.attn.bias"), Tensor::from_vec(causal.clone(), (1, 1, b, b), &Device::Cpu)?);
            blocks.push(GptBlock {
                ln_1: LayerNorm::new(p, &format!("{n}.ln_1"), g.width)?,
                c_attn: Linear::new(p, &format!("{n}.attn.c_attn"), g.width, 3 * g.width, true, true)?,
                attn_proj: Linear::new(p, &format!("{n}.attn.c_proj"), g.width, g.width, true, true)?,
                ln_2: LayerNorm::new(p, &format!("{n}.ln_2"), g.width)?,
                c_fc: Linear::new(p, &format!("{n}.mlp.c_fc"), g.width, 4 * g.width, true, true)?,
                mlp_proj: Linear::new(p, &format!("{n}.mlp.c_proj"), 4 * g.width, g.width, true, true)?,
            });
        }
        let ln_f = LayerNorm::new(p, &format!("{gpt}.transformer.ln_f"), g.width)?;
        let lm_head = Linear::new(p, &format!("{gpt}.lm_head"), g.width, g.output_dim, false, true)?;
        let vq = format!("{pre}_vqbet._map_to_cbet_preds");
        let c = config.codebook_size;
        let bin1 = Mlp::new(p, &format!("{vq}_bin1"), g.output_dim, &config.bin1_hidden, c)?;
        let bin2 = Mlp::new(p, &format!("{vq}_bin2"), g.output_dim + c, &config.bin2_hidden, c)?;
        let offset = Mlp::new(
            p,
            &format!("{vq}_offset"),
            g.output_dim,
            &config.offset_hidden,
            config.groups * c * config.action_dim,
        )?;
        Ok(Self {
            config: config.clone(),
            obs_adapter,
            goal_adapter,
            wte,
            wpe,
            blocks,
            ln_f,
            lm_head,
            bin1,
            bin2,
            offset,
        })
    }

    /// The sizes.
    pub fn config(&self) -> &HeadConfig {
        &self.config
    }

    /// Encoder features `[B * T, F]` (window steps oldest first) and anchors `[B * T, 3]` in.
    pub fn forward(&self, features: &Tensor, anchors: &Tensor, batch: usize) -> Result<HeadForward> {
        let t = self.config.window;
        let g = &self.config.gpt;
        // The authors concatenate the goal (anchor) first, then the image.
        let input = Tensor::cat(&[self.goal_adapter.forward(anchors)?, self.obs_adapter.forward(features)?], 1)?;
        let pos = self.wpe.narrow(0, 0, t)?.repeat((batch, 1))?;
        let mut x = (self.wte.forward(&input)? + pos)?;
        let mask: Vec<f32> = (0..t * t).map(|i| if i % t > i / t { f32::NEG_INFINITY } else { 0.0 }).collect();
        let mask = Tensor::from_vec(mask, (t, t), &Device::Cpu)?;
        let (c, heads) = (g.width, g.heads);
        let hs = c / heads;
        for block in &self.blocks {
            let qkv = block.c_attn.forward(&block.ln_1.forward(&x)?)?.reshape((batch, t, 3, heads, hs))?;
            let part =
                |i: usize| -> Result<Tensor> { Ok(qkv.narrow(2, i, 1)?.squeeze(2)?.transpose(1, 2)?.contiguous()?) };
            let (q, k, v) = (part(0)?, part(1)?, part(2)?);
            let att = (q.matmul(&k.t()?)? / (hs as f64).sqrt())?.broadcast_add(&mask)?;
            let att = candle_nn::ops::softmax(&att, D::Minus1)?;
            let y = att.matmul(&v)?.transpose(1, 2)?.reshape((batch * t, c))?;
            x = (&x + block.attn_proj.forward(&y)?)?;
            let m = block.mlp_proj.forward(&block.c_fc.forward(&block.ln_2.forward(&x)?)?.gelu()?)?;
            x = (x + m)?;
        }
        let gpt_output = self.lm_head.forward(&self.ln_f.forward(&x)?)?;
        let logits1 = self.bin1.forward(&gpt_output)?;
        let offsets = self.offset.forward(&gpt_output)?;
        Ok(HeadForward { gpt_output, logits1, offsets })
    }

    /// Second-code logits given first codes (one per row).
    pub fn logits2(&self, gpt_output: &Tensor, first_codes: &[usize]) -> Result<Tensor> {
        let one_hot = one_hot(first_codes, self.config.codebook_size)?;
        self.bin2.forward(&Tensor::cat(&[gpt_output.clone(), one_hot], 1)?)
    }
}

/// `[N, classes]` one-hot rows.
pub fn one_hot(indices: &[usize], classes: usize) -> Result<Tensor> {
    let mut v = vec![0f32; indices.len() * classes];
    for (r, &i) in indices.iter().enumerate() {
        v[r * classes + i] = 1.0;
    }
    Ok(Tensor::from_vec(v, (indices.len(), classes), &Device::Cpu)?)
}

/// The first index of the largest value of each row (PyTorch's argmax).
pub fn argmax_rows(t: &Tensor) -> Result<Vec<usize>> {
    let rows: Vec<Vec<f32>> = t.to_vec2()?;
    Ok(rows
        .iter()
        .map(|r| {
            let mut best = 0;
            for (i, v) in r.iter().enumerate() {
                if *v > r[best] {
                    best = i;
                }
            }
            best
        })
        .collect())
}
