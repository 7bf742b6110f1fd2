//! The image encoder: timm's ResNet in eval mode, batch norm folded into the convolutions, behind
//! a small seam with two engines (`gemm`, channels last; `candle`, candle's own convolution).

use candle_core::{Device, Tensor};
use serde::Serialize;

use crate::checkpoint::Checkpoint;
use crate::config::{BlockKind, ENCODER_PREFIX, EncoderConfig};
use crate::conv::{Activation, GemmConv, global_average, max_pool_3x3_s2};
use crate::preprocess::PreparedImage;
use crate::{LearnedError, Result};

/// timm's batch-norm epsilon.
const BN_EPS: f32 = 1e-5;

/// A convolution with its batch norm folded in, in PyTorch's OIHW layout.
#[derive(Debug, Clone)]
struct FoldedConv {
    cout: usize,
    cin: usize,
    kernel: usize,
    stride: usize,
    pad: usize,
    weight_oihw: Vec<f32>,
    bias: Vec<f32>,
}

impl FoldedConv {
    /// `w * gamma / sqrt(var + eps)` and `beta - mean * gamma / sqrt(var + eps)`.
    fn load(ckpt: &Checkpoint, conv: &str, bn: &str, stride: usize) -> Result<Self> {
        let shape = ckpt.shape(&format!("{conv}.weight"))?;
        let [cout, cin, kernel, _] = shape[..] else {
            return Err(LearnedError::ShapeMismatch {
                key: format!("{conv}.weight"),
                expected: vec![0; 4],
                actual: shape,
            });
        };
        let mut weight_oihw = ckpt.values(&format!("{conv}.weight"))?;
        let gamma = ckpt.values(&format!("{bn}.weight"))?;
        let beta = ckpt.values(&format!("{bn}.bias"))?;
        let mean = ckpt.values(&format!("{bn}.running_mean"))?;
        let var = ckpt.values(&format!("{bn}.running_var"))?;
        let per_out = cin * kernel * kernel;
        let mut bias = Vec::with_capacity(cout);
        for o in 0..cout {
            let scale = gamma[o] / (var[o] + BN_EPS).sqrt();
            weight_oihw[o * per_out..(o + 1) * per_out].iter_mut().for_each(|w| *w *= scale);
            bias.push(beta[o] - mean[o] * scale);
        }
        Ok(Self { cout, cin, kernel, stride, pad: kernel / 2, weight_oihw, bias })
    }

    fn to_gemm(&self) -> GemmConv {
        let (k, cin, cout) = (self.kernel, self.cin, self.cout);
        let mut weight = vec![0f32; k * k * cin * cout];
        for o in 0..cout {
            for ci in 0..cin {
                for ky in 0..k {
                    for kx in 0..k {
                        weight[((ky * k + kx) * cin + ci) * cout + o] =
                            self.weight_oihw[((o * cin + ci) * k + ky) * k + kx];
                    }
                }
            }
        }
        GemmConv { cin, cout, kernel: k, stride: self.stride, pad: self.pad, weight, bias: self.bias.clone() }
    }
}

/// One residual block's folded convolutions, in order, and its shortcut.
#[derive(Debug, Clone)]
struct FoldedBlock {
    convs: Vec<FoldedConv>,
    downsample: Option<FoldedConv>,
}

/// The folded network.
#[derive(Debug, Clone)]
struct FoldedResNet {
    stem: FoldedConv,
    blocks: Vec<FoldedBlock>,
}

impl FoldedResNet {
    fn load(ckpt: &Checkpoint, config: &EncoderConfig) -> Result<Self> {
        let p = ENCODER_PREFIX;
        let stem = FoldedConv::load(ckpt, &format!("{p}conv1"), &format!("{p}bn1"), 2)?;
        let mut blocks = Vec::new();
        for (i, stage) in config.stages.iter().enumerate() {
            for b in 0..stage.blocks {
                let name = format!("{p}layer{}.{b}", i + 1);
                let stride = if b == 0 { stage.stride } else { 1 };
                let conv = |n: usize, s: usize| {
                    FoldedConv::load(ckpt, &format!("{name}.conv{n}"), &format!("{name}.bn{n}"), s)
                };
                // timm puts a bottleneck's stride on its 3x3 and a basic block's on its first conv.
                let convs = match config.block {
                    BlockKind::Bottleneck => vec![conv(1, 1)?, conv(2, stride)?, conv(3, 1)?],
                    BlockKind::Basic => vec![conv(1, stride)?, conv(2, 1)?],
                };
                let downsample = if ckpt.contains(&format!("{name}.downsample.0.weight")) {
                    Some(FoldedConv::load(
                        ckpt,
                        &format!("{name}.downsample.0"),
                        &format!("{name}.downsample.1"),
                        stride,
                    )?)
                } else {
                    None
                };
                blocks.push(FoldedBlock { convs, downsample });
            }
        }
        Ok(Self { stem, blocks })
    }
}

/// Which engine runs the encoder.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum EncoderEngine {
    /// Channels-last im2col on `gemm` (the default: the faster one on CPU).
    #[default]
    Gemm,
    /// candle's `conv2d` (NCHW).
    Candle,
}

impl EncoderEngine {
    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            EncoderEngine::Gemm => "gemm",
            EncoderEngine::Candle => "candle",
        }
    }
}

/// An image encoder: normalised images in, one pooled feature per image out.
pub trait ImageEncoder: Send + Sync + std::fmt::Debug {
    /// The engine's name.
    fn engine(&self) -> EncoderEngine;
    /// Features for a batch of images, in order.
    fn encode(&self, images: &[&PreparedImage]) -> Result<Vec<Vec<f32>>>;
}

/// Builds an encoder on the chosen engine from a checkpoint.
pub fn build_encoder(
    ckpt: &Checkpoint,
    config: &EncoderConfig,
    engine: EncoderEngine,
) -> Result<Box<dyn ImageEncoder>> {
    let net = FoldedResNet::load(ckpt, config)?;
    Ok(match engine {
        EncoderEngine::Gemm => Box::new(GemmEncoder::new(&net)),
        EncoderEngine::Candle => Box::new(CandleEncoder::new(&net)?),
    })
}

fn batch_size(images: &[&PreparedImage]) -> Result<usize> {
    let size = images.first().map_or(0, |i| i.size);
    if images.iter().any(|i| i.size != size) {
        return Err(LearnedError::Input("images of different sizes in one batch".into()));
    }
    Ok(size)
}

#[derive(Debug)]
struct GemmBlock {
    convs: Vec<GemmConv>,
    downsample: Option<GemmConv>,
}

/// The channels-last engine.
#[derive(Debug)]
pub struct GemmEncoder {
    stem: GemmConv,
    blocks: Vec<GemmBlock>,
}

impl GemmEncoder {
    fn new(net: &FoldedResNet) -> Self {
        Self {
            stem: net.stem.to_gemm(),
            blocks: net
                .blocks
                .iter()
                .map(|b| GemmBlock {
                    convs: b.convs.iter().map(FoldedConv::to_gemm).collect(),
                    downsample: b.downsample.as_ref().map(FoldedConv::to_gemm),
                })
                .collect(),
        }
    }
}

impl ImageEncoder for GemmEncoder {
    fn engine(&self) -> EncoderEngine {
        EncoderEngine::Gemm
    }

    fn encode(&self, images: &[&PreparedImage]) -> Result<Vec<Vec<f32>>> {
        let size = batch_size(images)?;
        if images.is_empty() {
            return Ok(Vec::new());
        }
        let data = images.iter().flat_map(|i| i.hwc.iter().copied()).collect();
        let x = Activation { n: images.len(), h: size, w: size, c: 3, data };
        let mut x = max_pool_3x3_s2(&self.stem.forward(&x, None, true));
        for block in &self.blocks {
            let shortcut = block.downsample.as_ref().map(|d| d.forward(&x, None, false));
            let last = block.convs.len() - 1;
            let mut y = block.convs[0].forward(&x, None, true);
            for conv in &block.convs[1..last] {
                y = conv.forward(&y, None, true);
            }
            y = block.convs[last].forward(&y, Some(shortcut.as_ref().unwrap_or(&x)), true);
            x = y;
        }
        Ok(global_average(&x))
    }
}

#[derive(Debug)]
struct CandleConv {
    weight: Tensor,
    bias: Tensor,
    stride: usize,
    pad: usize,
}

impl CandleConv {
    fn new(c: &FoldedConv) -> Result<Self> {
        Ok(Self {
            weight: Tensor::from_vec(c.weight_oihw.clone(), (c.cout, c.cin, c.kernel, c.kernel), &Device::Cpu)?,
            bias: Tensor::from_vec(c.bias.clone(), (1, c.cout, 1, 1), &Device::Cpu)?,
            stride: c.stride,
            pad: c.pad,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        Ok(x.conv2d(&self.weight, self.pad, self.stride, 1, 1)?.broadcast_add(&self.bias)?)
    }
}

#[derive(Debug)]
struct CandleBlock {
    convs: Vec<CandleConv>,
    downsample: Option<CandleConv>,
}

/// The candle engine.
#[derive(Debug)]
pub struct CandleEncoder {
    stem: CandleConv,
    blocks: Vec<CandleBlock>,
}

impl CandleEncoder {
    fn new(net: &FoldedResNet) -> Result<Self> {
        let blocks = net
            .blocks
            .iter()
            .map(|b| {
                Ok(CandleBlock {
                    convs: b.convs.iter().map(CandleConv::new).collect::<Result<_>>()?,
                    downsample: b.downsample.as_ref().map(CandleConv::new).transpose()?,
                })
            })
            .collect::<Result<_>>()?;
        Ok(Self { stem: CandleConv::new(&net.stem)?, blocks })
    }
}

impl ImageEncoder for CandleEncoder {
    fn engine(&self) -> EncoderEngine {
        EncoderEngine::Candle
    }

    fn encode(&self, images: &[&PreparedImage]) -> Result<Vec<Vec<f32>>> {
        let size = batch_size(images)?;
        if images.is_empty() {
            return Ok(Vec::new());
        }
        let data: Vec<f32> = images.iter().flat_map(|i| i.hwc.iter().copied()).collect();
        let x =
            Tensor::from_vec(data, (images.len(), size, size, 3), &Device::Cpu)?.permute((0, 3, 1, 2))?.contiguous()?;
        let x = self.stem.forward(&x)?.relu()?;
        // Zero padding equals -inf padding here: the input follows a ReLU.
        let mut x = x.pad_with_zeros(2, 1, 1)?.pad_with_zeros(3, 1, 1)?.max_pool2d_with_stride(3, 2)?;
        for block in &self.blocks {
            let shortcut = match &block.downsample {
                Some(d) => d.forward(&x)?,
                None => x.clone(),
            };
            let last = block.convs.len() - 1;
            let mut y = block.convs[0].forward(&x)?.relu()?;
            for conv in &block.convs[1..last] {
                y = conv.forward(&y)?.relu()?;
            }
            x = (block.convs[last].forward(&y)? + shortcut)?.relu()?;
        }
        let pooled = x.mean((2, 3))?;
        Ok(pooled.to_vec2::<f32>()?)
    }
}
