//! A loaded CAP model: the encoder on its engine and the head, and one-window prediction.

use std::path::Path;

use capstan_robots::RgbImage;

use crate::checkpoint::Checkpoint;
use crate::config::ModelConfig;
use crate::encoder::{EncoderEngine, ImageEncoder, build_encoder};
use crate::head::{Head, HeadOutput};
use crate::preprocess::{PreparedImage, prepare};
use crate::{LearnedError, Result};

/// The released models' action width (translation, rotation vector, gripper).
pub const ACTION_DIM: usize = 7;

/// What one window gave, stage by stage (for parity checks and `capstan policy predict`).
#[derive(Debug, Clone, PartialEq)]
pub struct Prediction {
    /// The encoder's feature per window step, oldest first (after padding).
    pub features: Vec<Vec<f32>>,
    /// The head's outputs.
    pub output: HeadOutput,
}

/// A CAP model ready to run.
#[derive(Debug)]
pub struct CapModel {
    config: ModelConfig,
    provenance: std::collections::BTreeMap<String, String>,
    encoder: Box<dyn ImageEncoder>,
    head: Head,
}

impl CapModel {
    /// Loads a `.pt` (released layout) or `.safetensors` checkpoint.
    pub fn load(path: &Path, engine: EncoderEngine) -> Result<Self> {
        Self::from_checkpoint(&Checkpoint::load(path)?, engine)
    }

    /// Builds the model from checkpoint tensors; the layout is checked first.
    pub fn from_checkpoint(ckpt: &Checkpoint, engine: EncoderEngine) -> Result<Self> {
        let config = ModelConfig::from_checkpoint(ckpt)?;
        if config.head.action_dim != ACTION_DIM {
            return Err(LearnedError::Unsupported(format!(
                "actions of {} values; CAP's are {ACTION_DIM} (translation, rotation vector, gripper)",
                config.head.action_dim
            )));
        }
        let encoder = build_encoder(ckpt, &config.encoder, engine)?;
        let head = Head::load(ckpt, &config.head)?;
        Ok(Self { config, provenance: ckpt.provenance.clone(), encoder, head })
    }

    /// The sizes.
    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// How the checkpoint says it was made (empty for released checkpoints).
    pub fn provenance(&self) -> &std::collections::BTreeMap<String, String> {
        &self.provenance
    }

    /// The head.
    pub fn head(&self) -> &Head {
        &self.head
    }

    /// The engine the encoder runs on.
    pub fn engine(&self) -> EncoderEngine {
        self.encoder.engine()
    }

    /// The eval transform for this model's input size.
    pub fn prepare(&self, rgb: &RgbImage) -> Result<PreparedImage> {
        prepare(rgb, self.config.encoder.image_size)
    }

    /// Encoder features of prepared images, one batch.
    pub fn encode_prepared(&self, images: &[&PreparedImage]) -> Result<Vec<Vec<f32>>> {
        let features = self.encoder.encode(images)?;
        if features.iter().flatten().any(|v| !v.is_finite()) {
            return Err(LearnedError::NonFinite { what: "image feature" });
        }
        Ok(features)
    }

    /// Encoder features of frames, one batch.
    pub fn encode(&self, frames: &[&RgbImage]) -> Result<Vec<Vec<f32>>> {
        let prepared = frames.iter().map(|f| self.prepare(f)).collect::<Result<Vec<_>>>()?;
        self.encode_prepared(&prepared.iter().collect::<Vec<_>>())
    }

    /// One policy step without a cache, as the released controller runs it: the history (oldest
    /// first, anchors in CAP's frame) cut to the window, padded by repeating its first entry, every
    /// frame encoded, the head run.
    pub fn predict(&self, history: &[(&RgbImage, [f32; 3])]) -> Result<Prediction> {
        if history.is_empty() {
            return Err(LearnedError::Input("a policy step needs at least one frame".into()));
        }
        let window = pad_window(history, self.config.head.window);
        let features = self.encode(&window.iter().map(|(f, _)| *f).collect::<Vec<_>>())?;
        let obs = features.iter().map(|f| self.head.adapt_feature(f)).collect::<Result<Vec<_>>>()?;
        let anchors: Vec<[f32; 3]> = window.iter().map(|(_, a)| *a).collect();
        let output = self.head.step(&obs, &anchors)?;
        Ok(Prediction { features, output })
    }
}

/// The last `window` entries, the first repeated in front when there are fewer (the authors' rule).
pub fn pad_window<T: Clone>(history: &[T], window: usize) -> Vec<T> {
    let recent = &history[history.len().saturating_sub(window)..];
    let mut out = Vec::with_capacity(window);
    if let Some(first) = recent.first() {
        out.extend(std::iter::repeat_n(first.clone(), window - recent.len()));
    }
    out.extend_from_slice(recent);
    out
}

#[cfg(test)]
mod tests {
    use super::pad_window;

    #[test]
    fn short_history_repeats_its_first_entry_and_long_history_keeps_the_newest() {
        assert_eq!(pad_window(&[7], 3), vec![7, 7, 7]);
        assert_eq!(pad_window(&[1, 2], 3), vec![1, 1, 2]);
        assert_eq!(pad_window(&[1, 2, 3, 4], 3), vec![2, 3, 4]);
    }
}
