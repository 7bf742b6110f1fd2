//! The sizes of a CAP model, read from a checkpoint's shapes, and the layout they imply.
//!
//! Everything that a shape can say is read from one defining tensor (the encoder's stages from
//! its convolutions, the GPT's width from `wte`, the codebook from `embed`, each MLP's widths from
//! its linears); every other tensor is then checked against those sizes, so that a wrong shape is
//! named where it is, and a missing or extra tensor is an error rather than a random weight.

use serde::Serialize;

use crate::checkpoint::{Checkpoint, CheckpointMeta};
use crate::{LearnedError, Result};

/// The encoder's names inside the `model` dict (the authors' wrapper keeps timm's model at `.model`).
pub const ENCODER_PREFIX: &str = "model.model.";
/// The head's names.
pub const HEAD_PREFIX: &str = "loss_fn.";
/// The released GPT head count.
pub const RELEASED_GPT_HEADS: usize = 8;
/// The released encoder input, px.
pub const RELEASED_IMAGE_SIZE: usize = 224;

/// timm's two residual blocks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum BlockKind {
    /// Two 3x3 convolutions (resnet18/34).
    Basic,
    /// 1x1, 3x3, 1x1 (resnet50 and up); the stride sits on the 3x3.
    Bottleneck,
}

/// One stage of residual blocks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct StageConfig {
    /// Blocks in the stage.
    pub blocks: usize,
    /// Inner width of a block (bottleneck) or its width (basic).
    pub width: usize,
    /// Output channels of each block.
    pub out_channels: usize,
    /// Stride of the first block.
    pub stride: usize,
}

/// A timm ResNet without its classifier.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct EncoderConfig {
    /// The block family.
    pub block: BlockKind,
    /// Channels of the 7x7 stem.
    pub stem_width: usize,
    /// The stages, `layer1` first.
    pub stages: Vec<StageConfig>,
    /// Side of the square input, px.
    pub image_size: usize,
}

impl EncoderConfig {
    /// timm's `resnet50`.
    pub fn resnet50() -> Self {
        let stage = |blocks, width: usize, stride| StageConfig { blocks, width, out_channels: 4 * width, stride };
        Self {
            block: BlockKind::Bottleneck,
            stem_width: 64,
            stages: vec![stage(3, 64, 1), stage(4, 128, 2), stage(6, 256, 2), stage(3, 512, 2)],
            image_size: RELEASED_IMAGE_SIZE,
        }
    }

    /// Length of the pooled feature.
    pub fn feature_dim(&self) -> usize {
        self.stages.last().map_or(self.stem_width, |s| s.out_channels)
    }

    /// Channels into stage `i`.
    pub fn stage_input(&self, i: usize) -> usize {
        if i == 0 { self.stem_width } else { self.stages[i - 1].out_channels }
    }
}

/// The GPT of VQ-BeT (nanoGPT: pre-norm blocks, tanh GELU, a bias-free output projection).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct GptConfig {
    /// Input width (anchor and image halves).
    pub input_dim: usize,
    /// Model width.
    pub width: usize,
    /// Blocks.
    pub layers: usize,
    /// Attention heads.
    pub heads: usize,
    /// Longest sequence (position embeddings).
    pub block_size: usize,
    /// Output width.
    pub output_dim: usize,
}

/// The VQ-BeT head on top of the encoder.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct HeadConfig {
    /// Width of the encoder's feature.
    pub feature_dim: usize,
    /// The GPT.
    pub gpt: GptConfig,
    /// Codes per residual layer.
    pub codebook_size: usize,
    /// Residual layers (2 in the released models).
    pub groups: usize,
    /// Width of a code.
    pub latent_dim: usize,
    /// Action values (7).
    pub action_dim: usize,
    /// Hidden width of the VQ-VAE's MLPs.
    pub vqvae_hidden: usize,
    /// Hidden widths of the first-code MLP.
    pub bin1_hidden: Vec<usize>,
    /// Hidden widths of the second-code MLP.
    pub bin2_hidden: Vec<usize>,
    /// Hidden widths of the offset MLP.
    pub offset_hidden: Vec<usize>,
    /// Observation window (3).
    pub window: usize,
}

impl HeadConfig {
    /// Width of each half of a GPT input step (the anchor's and the image's).
    pub fn half_input(&self) -> usize {
        self.gpt.input_dim / 2
    }
}

/// Which released model.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReleasedTask {
    /// Pick: codebook 16, width 512.
    Pick,
    /// Open: codebook 32, width 512.
    Open,
    /// Close: codebook 32, width 256.
    Close,
}

/// A whole CAP model's sizes.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ModelConfig {
    /// The image encoder.
    pub encoder: EncoderConfig,
    /// The head.
    pub head: HeadConfig,
}

impl ModelConfig {
    /// The released sizes of a task's model (CAP_FACTS "Model").
    pub fn released(task: ReleasedTask) -> Self {
        let (codebook_size, width) = match task {
            ReleasedTask::Pick => (16, 512),
            ReleasedTask::Open => (32, 512),
            ReleasedTask::Close => (32, 256),
        };
        Self {
            encoder: EncoderConfig::resnet50(),
            head: HeadConfig {
                feature_dim: 2048,
                gpt: GptConfig { input_dim: 512, width, layers: 8, heads: 8, block_size: 50, output_dim: 256 },
                codebook_size,
                groups: 2,
                latent_dim: 512,
                action_dim: 7,
                vqvae_hidden: 128,
                bin1_hidden: vec![512, 512],
                bin2_hidden: vec![512],
                offset_hidden: vec![1024, 1024],
                window: 3,
            },
        }
    }

    /// Reads the sizes from a checkpoint's shapes (and `meta` for what shapes cannot say), then
    /// checks every tensor against them.
    pub fn from_checkpoint(ckpt: &Checkpoint) -> Result<Self> {
        let encoder = read_encoder(ckpt)?;
        let head = read_head(ckpt, encoder.feature_dim())?;
        let config = Self { encoder, head };
        config.validate()?;
        ckpt.check_layout(&config.layout())?;
        Ok(config)
    }

    /// Internal consistency the shapes do not guarantee.
    pub fn validate(&self) -> Result<()> {
        let g = &self.head.gpt;
        if g.heads == 0 || !g.width.is_multiple_of(g.heads) {
            return Err(LearnedError::Config(format!(
                "{} attention heads do not divide the GPT width {}",
                g.heads, g.width
            )));
        }
        if self.head.window > g.block_size {
            return Err(LearnedError::Config(format!(
                "window {} is longer than the GPT block {}",
                self.head.window, g.block_size
            )));
        }
        if !g.input_dim.is_multiple_of(2) {
            return Err(LearnedError::Config(format!("GPT input {} is not two equal halves", g.input_dim)));
        }
        if self.head.groups != 2 {
            return Err(LearnedError::Unsupported(format!(
                "{} residual VQ layers; the sequential code heads choose exactly 2",
                self.head.groups
            )));
        }
        if self.encoder.image_size < 32 {
            return Err(LearnedError::Config(format!(
                "encoder input {} px is below ResNet's 32",
                self.encoder.image_size
            )));
        }
        Ok(())
    }

    /// The meta values to store beside the tensors.
    pub fn meta(&self) -> CheckpointMeta {
        CheckpointMeta { gpt_heads: Some(self.head.gpt.heads), image_size: Some(self.encoder.image_size) }
    }

    /// Every tensor name and shape this configuration needs, the released layout at released sizes.
    pub fn layout(&self) -> Vec<(String, Vec<usize>)> {
        let mut out = encoder_layout(&self.encoder);
        out.extend(head_layout(&self.head));
        out
    }
}

fn bn_layout(out: &mut Vec<(String, Vec<usize>)>, name: &str, c: usize) {
    for p in ["weight", "bias", "running_mean", "running_var"] {
        out.push((format!("{name}.{p}"), vec![c]));
    }
    out.push((format!("{name}.num_batches_tracked"), vec![]));
}

fn encoder_layout(e: &EncoderConfig) -> Vec<(String, Vec<usize>)> {
    let p = ENCODER_PREFIX;
    let mut out = vec![(format!("{p}conv1.weight"), vec![e.stem_width, 3, 7, 7])];
    bn_layout(&mut out, &format!("{p}bn1"), e.stem_width);
    for (i, s) in e.stages.iter().enumerate() {
        for b in 0..s.blocks {
            let name = format!("{p}layer{}.{b}", i + 1);
            let cin = if b == 0 { e.stage_input(i) } else { s.out_channels };
            match e.block {
                BlockKind::Bottleneck => {
                    out.push((format!("{name}.conv1.weight"), vec![s.width, cin, 1, 1]));
                    bn_layout(&mut out, &format!("{name}.bn1"), s.width);
                    out.push((format!("{name}.conv2.weight"), vec![s.width, s.width, 3, 3]));
                    bn_layout(&mut out, &format!("{name}.bn2"), s.width);
                    out.push((format!("{name}.conv3.weight"), vec![s.out_channels, s.width, 1, 1]));
                    bn_layout(&mut out, &format!("{name}.bn3"), s.out_channels);
                }
                BlockKind::Basic => {
                    out.push((format!("{name}.conv1.weight"), vec![s.out_channels, cin, 3, 3]));
                    bn_layout(&mut out, &format!("{name}.bn1"), s.out_channels);
                    out.push((format!("{name}.conv2.weight"), vec![s.out_channels, s.out_channels, 3, 3]));
                    bn_layout(&mut out, &format!("{name}.bn2"), s.out_channels);
                }
            }
            if b == 0 && (s.stride != 1 || cin != s.out_channels) {
                out.push((format!("{name}.downsample.0.weight"), vec![s.out_channels, cin, 1, 1]));
                bn_layout(&mut out, &format!("{name}.downsample.1"), s.out_channels);
            }
        }
    }
    out
}

fn mlp_layout(out: &mut Vec<(String, Vec<usize>)>, name: &str, input: usize, hidden: &[usize], output: usize) {
    let mut dims = vec![input];
    dims.extend_from_slice(hidden);
    dims.push(output);
    for (i, w) in dims.windows(2).enumerate() {
        out.push((format!("{name}.{}.weight", 3 * i), vec![w[1], w[0]]));
        out.push((format!("{name}.{}.bias", 3 * i), vec![w[1]]));
    }
}

fn vqvae_layout(out: &mut Vec<(String, Vec<usize>)>, name: &str, h: &HeadConfig) {
    for g in 0..h.groups {
        let cb = format!("{name}.vq_layer.layers.{g}._codebook");
        out.push((format!("{cb}.initted"), vec![1]));
        out.push((format!("{cb}.cluster_size"), vec![1, h.codebook_size]));
        out.push((format!("{cb}.embed_avg"), vec![1, h.codebook_size, h.latent_dim]));
        out.push((format!("{cb}.embed"), vec![1, h.codebook_size, h.latent_dim]));
    }
    for (part, input, output) in [("encoder", h.action_dim, h.latent_dim), ("decoder", h.latent_dim, h.action_dim)] {
        let hid = h.vqvae_hidden;
        out.push((format!("{name}.{part}.encoder.0.weight"), vec![hid, input]));
        out.push((format!("{name}.{part}.encoder.0.bias"), vec![hid]));
        out.push((format!("{name}.{part}.encoder.2.weight"), vec![hid, hid]));
        out.push((format!("{name}.{part}.encoder.2.bias"), vec![hid]));
        out.push((format!("{name}.{part}.fc.weight"), vec![output, hid]));
        out.push((format!("{name}.{part}.fc.bias"), vec![output]));
    }
}

fn head_layout(h: &HeadConfig) -> Vec<(String, Vec<usize>)> {
    let p = HEAD_PREFIX;
    let half = h.half_input();
    let g = &h.gpt;
    let mut out = vec![
        (format!("{p}_obs_mask_token"), vec![half]),
        (format!("{p}_obs_adapter.weight"), vec![half, h.feature_dim]),
        (format!("{p}_goal_adapter.linear.weight"), vec![half, 3]),
    ];
    vqvae_layout(&mut out, &format!("{p}_rvq"), h);
    vqvae_layout(&mut out, &format!("{p}_vqbet._vqvae_model"), h);
    let gpt = format!("{p}_vqbet._gpt_model");
    out.push((format!("{gpt}.transformer.wte.weight"), vec![g.width, g.input_dim]));
    out.push((format!("{gpt}.transformer.wte.bias"), vec![g.width]));
    out.push((format!("{gpt}.transformer.wpe.weight"), vec![g.block_size, g.width]));
    for l in 0..g.layers {
        let b = format!("{gpt}.transformer.h.{l}");
        for (name, shape) in [
            ("ln_1.weight", vec![g.width]),
            ("ln_1.bias", vec![g.width]),
            ("attn.bias", vec![1, 1, g.block_size, g.block_size]),
            ("attn.c_attn.weight", vec![3 * g.width, g.width]),
            ("attn.c_attn.bias", vec![3 * g.width]),
            ("attn.c_proj.weight", vec![g.width, g.width]),
            ("attn.c_proj.bias", vec![g.width]),
            ("ln_2.weight", vec![g.width]),
            ("ln_2.bias", vec![g.width]),
            ("mlp.c_fc.weight", vec![4 * g.width, g.width]),
            ("mlp.c_fc.bias", vec![4 * g.width]),
            ("mlp.c_proj.weight", vec![g.width, 4 * g.width]),
            ("mlp.c_proj.bias", vec![g.width]),
        ] {
            out.push((format!("{b}.{name}"), shape));
        }
    }
    out.push((format!("{gpt}.transformer.ln_f.weight"), vec![g.width]));
    out.push((format!("{gpt}.transformer.ln_f.bias"), vec![g.width]));
    out.push((format!("{gpt}.lm_head.weight"), vec![g.output_dim, g.width]));
    let c = h.codebook_size;
    let vq = format!("{p}_vqbet._map_to_cbet_preds");
    mlp_layout(&mut out, &format!("{vq}_bin1"), g.output_dim, &h.bin1_hidden, c);
    mlp_layout(&mut out, &format!("{vq}_bin2"), g.output_dim + c, &h.bin2_hidden, c);
    mlp_layout(&mut out, &format!("{vq}_offset"), g.output_dim, &h.offset_hidden, h.groups * c * h.action_dim);
    out
}

fn dim(shape: &[usize], i: usize, key: &str) -> Result<usize> {
    shape.get(i).copied().ok_or_else(|| LearnedError::ShapeMismatch {
        key: key.to_owned(),
        expected: vec![0; i + 1],
        actual: shape.to_vec(),
    })
}

fn read_encoder(ckpt: &Checkpoint) -> Result<EncoderConfig> {
    let p = ENCODER_PREFIX;
    if !ckpt.contains(&format!("{p}conv1.weight")) && ckpt.contains(&format!("{p}conv1.0.weight")) {
        return Err(LearnedError::Unsupported(
            "a deep-stem ResNet (timm's resnet*d, `conv1.0`); capstan runs the plain 7x7 stem".into(),
        ));
    }
    let stem_key = format!("{p}conv1.weight");
    let stem_width = dim(&ckpt.shape(&stem_key)?, 0, &stem_key)?;
    let block =
        if ckpt.contains(&format!("{p}layer1.0.conv3.weight")) { BlockKind::Bottleneck } else { BlockKind::Basic };
    let mut stages = Vec::new();
    for i in 1.. {
        let first = format!("{p}layer{i}.0.conv1.weight");
        if !ckpt.contains(&first) {
            break;
        }
        let blocks = (0..).take_while(|b| ckpt.contains(&format!("{p}layer{i}.{b}.conv1.weight"))).count();
        let (width, out_channels) = match block {
            BlockKind::Bottleneck => {
                let c3 = format!("{p}layer{i}.0.conv3.weight");
                (dim(&ckpt.shape(&first)?, 0, &first)?, dim(&ckpt.shape(&c3)?, 0, &c3)?)
            }
            BlockKind::Basic => {
                let w = dim(&ckpt.shape(&first)?, 0, &first)?;
                (w, w)
            }
        };
        stages.push(StageConfig { blocks, width, out_channels, stride: if i == 1 { 1 } else { 2 } });
    }
    if stages.is_empty() {
        return Err(LearnedError::MissingKey {
            key: format!("{p}layer1.0.conv1.weight"),
            expected: Vec::new(),
            unexpected: None,
        });
    }
    let image_size = ckpt.meta.image_size.unwrap_or(RELEASED_IMAGE_SIZE);
    Ok(EncoderConfig { block, stem_width, stages, image_size })
}

/// Hidden widths of an MLP in the authors' layout (linears at 0, 3, 6, …), and its output width.
fn read_mlp(ckpt: &Checkpoint, name: &str) -> Result<(Vec<usize>, usize)> {
    let mut outs = Vec::new();
    for i in 0.. {
        let key = format!("{name}.{}.weight", 3 * i);
        if !ckpt.contains(&key) {
            break;
        }
        outs.push(dim(&ckpt.shape(&key)?, 0, &key)?);
    }
    let Some(last) = outs.pop() else {
        return Err(LearnedError::MissingKey {
            key: format!("{name}.0.weight"),
            expected: Vec::new(),
            unexpected: None,
        });
    };
    Ok((outs, last))
}

fn read_head(ckpt: &Checkpoint, feature_dim: usize) -> Result<HeadConfig> {
    let p = HEAD_PREFIX;
    let vq = format!("{p}_vqbet._map_to_cbet_preds");
    if ckpt.contains(&format!("{vq}_bin.0.weight")) {
        return Err(LearnedError::Unsupported(
            "a joint code head (`_map_to_cbet_preds_bin`, sequentially_select: false); the released CAPs \
             choose codes sequentially (`_bin1`, `_bin2`), which is what capstan runs"
                .into(),
        ));
    }
    let gpt = format!("{p}_vqbet._gpt_model");
    let wte_key = format!("{gpt}.transformer.wte.weight");
    let wte = ckpt.shape(&wte_key)?;
    let wpe_key = format!("{gpt}.transformer.wpe.weight");
    let lm_key = format!("{gpt}.lm_head.weight");
    let layers = (0..).take_while(|l| ckpt.contains(&format!("{gpt}.transformer.h.{l}.ln_1.weight"))).count();
    let gpt = GptConfig {
        input_dim: dim(&wte, 1, &wte_key)?,
        width: dim(&wte, 0, &wte_key)?,
        layers,
        heads: ckpt.meta.gpt_heads.unwrap_or(RELEASED_GPT_HEADS),
        block_size: dim(&ckpt.shape(&wpe_key)?, 0, &wpe_key)?,
        output_dim: dim(&ckpt.shape(&lm_key)?, 0, &lm_key)?,
    };
    let embed_key = format!("{p}_vqbet._vqvae_model.vq_layer.layers.0._codebook.embed");
    let embed = ckpt.shape(&embed_key)?;
    let groups = (0..)
        .take_while(|g| ckpt.contains(&format!("{p}_vqbet._vqvae_model.vq_layer.layers.{g}._codebook.embed")))
        .count();
    let dec_key = format!("{p}_vqbet._vqvae_model.decoder.fc.weight");
    let dec = ckpt.shape(&dec_key)?;
    let (bin1_hidden, codebook_size) = read_mlp(ckpt, &format!("{vq}_bin1"))?;
    let (bin2_hidden, _) = read_mlp(ckpt, &format!("{vq}_bin2"))?;
    let (offset_hidden, _) = read_mlp(ckpt, &format!("{vq}_offset"))?;
    Ok(HeadConfig {
        feature_dim,
        gpt,
        codebook_size,
        groups,
        latent_dim: dim(&embed, 2, &embed_key)?,
        action_dim: dim(&dec, 0, &dec_key)?,
        vqvae_hidden: dim(&dec, 1, &dec_key)?,
        bin1_hidden,
        bin2_hidden,
        offset_hidden,
        window: 3,
    })
}
