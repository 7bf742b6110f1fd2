//! Training CAP models from labelled demonstrations: VQ-BeT's two phases on candle's autodiff.
//!
//! 1. The residual VQ-VAE on the demonstrations' actions ([`vq`]).
//! 2. The encoder, adapters, GPT and heads with the VQ-VAE frozen: focal loss (gamma 2) on the
//!    first code (weight 5) and on the second code given the true first (weight 0.5), and the L1
//!    offset loss (weight 10) between the action less the decoded predicted codes and the
//!    predicted codes' offsets, over every step of each 3-step window (the authors' `vqbet.py`).
//!
//! AdamW (lr 3e-4, betas 0.9/0.95, decay 1e-4), gradients clipped to norm 1, a linear warm-up
//! then cosine decay; images augmented by a random square crop (90-100% of the side) and colour
//! jitter 0.4; whole demonstrations (with their mirrored copies) held out for validation. Every
//! random draw of step `s` comes from a generator seeded by (seed, phase, s), so a resumed run
//! continues exactly as an uninterrupted one. What is saved is the released layout, loaded by
//! [`crate::CapModel`] like any checkpoint.

mod dataset;
mod im2col;
mod net;
mod norm;
mod optim;
mod params;
mod vq;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use serde_json::{Value, json};

pub use dataset::{Dataset, Demo, Frame, WindowRef, distinct_sources, window_frames, windows_of};
pub use net::{TrainEncoder, TrainHead, argmax_rows, one_hot};
pub use optim::{AdamW, AdamWConfig, scheduled_lr};
pub use params::ParamStore;
pub use vq::VqVae;

use crate::checkpoint::Checkpoint;
use crate::config::{
    BlockKind, EncoderConfig, GptConfig, HEAD_PREFIX, HeadConfig, ModelConfig, ReleasedTask, StageConfig,
};
use crate::preprocess::{Crop, Jitter, prepare_region};
use crate::{LearnedError, Result};

/// Loss weights of the authors' configuration.
const FIRST_CODE_WEIGHT: f64 = 5.0;
const SECOND_CODE_WEIGHT: f64 = 0.5;
const OFFSET_WEIGHT: f64 = 10.0;
const FOCAL_GAMMA: f64 = 2.0;
/// The random crop keeps this much of the image side at least.
const CROP_MIN_SIDE: f32 = 0.9;
/// ColorJitter's 0.4 for brightness, contrast and saturation.
const JITTER: f32 = 0.4;

/// Which model to train.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelSize {
    /// The released sizes: ResNet-50 at 224 px, the GPT of the task's released model.
    Paper,
    /// For a 2-core CPU: a basic-block ResNet with one block per stage (16-128 channels) at
    /// 64 px, a 4-layer GPT of width 128, latent 128.
    Small,
}

/// The model of a size for a task.
pub fn model_config(size: ModelSize, task: ReleasedTask) -> ModelConfig {
    match size {
        ModelSize::Paper => ModelConfig::released(task),
        ModelSize::Small => {
            let stage = |width: usize, stride| StageConfig { blocks: 1, width, out_channels: width, stride };
            let codebook_size = if task == ReleasedTask::Pick { 16 } else { 32 };
            ModelConfig {
                encoder: EncoderConfig {
                    block: BlockKind::Basic,
                    stem_width: 16,
                    stages: vec![stage(16, 1), stage(32, 2), stage(64, 2), stage(128, 2)],
                    image_size: 64,
                },
                head: HeadConfig {
                    feature_dim: 128,
                    gpt: GptConfig { input_dim: 128, width: 128, layers: 4, heads: 4, block_size: 50, output_dim: 128 },
                    codebook_size,
                    groups: 2,
                    latent_dim: 128,
                    action_dim: 7,
                    vqvae_hidden: 128,
                    bin1_hidden: vec![256, 256],
                    bin2_hidden: vec![256],
                    offset_hidden: vec![256, 256],
                    window: 3,
                },
            }
        }
    }
}

/// How to train.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrainOptions {
    /// The model.
    pub size: ModelSize,
    /// Seed of the initial weights, the split and every batch.
    pub seed: u64,
    /// Phase 1 (VQ-VAE) steps.
    pub vq_steps: usize,
    /// Phase 1 batch, actions.
    pub vq_batch: usize,
    /// Phase 2 steps.
    pub steps: usize,
    /// Phase 2 batch, windows.
    pub batch: usize,
    /// AdamW settings (the peak learning rate of both phases).
    #[serde(skip)]
    pub adamw: AdamWConfig,
    /// Warm-up steps of each phase, as a fraction of its steps.
    pub warmup_fraction: f64,
    /// Fraction of the demonstrations held out for validation.
    pub val_fraction: f64,
    /// Save a checkpoint every this many phase-2 steps (0: only at the end).
    pub checkpoint_every: usize,
    /// Validate every this many phase-2 steps (0: only at the end).
    pub eval_every: usize,
    /// Random crop and colour jitter.
    pub augment: bool,
    /// Use at most this many demonstrations (a mirrored copy counts with its original).
    pub max_demos: Option<usize>,
}

impl TrainOptions {
    /// The defaults for a size.
    pub fn new(size: ModelSize) -> Self {
        Self {
            size,
            seed: 0,
            vq_steps: 1500,
            vq_batch: 512,
            steps: 4000,
            batch: 32,
            adamw: AdamWConfig::default(),
            warmup_fraction: 0.02,
            val_fraction: 0.1,
            checkpoint_every: 500,
            eval_every: 500,
            augment: true,
            max_demos: None,
        }
    }
}

/// Losses of one phase-2 step or of a validation pass (means over the rows).
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Losses {
    /// Focal loss of the first code.
    pub code1: f32,
    /// Focal loss of the second code (given the true first).
    pub code2: f32,
    /// L1 offset loss.
    pub offset: f32,
    /// The weighted total.
    pub total: f32,
    /// Share of rows whose predicted first code is the true one.
    pub code1_accuracy: f32,
    /// Mean absolute error of the predicted action (all 7 values) on each window's newest step.
    pub action_l1: f32,
    /// Mean absolute error of the gripper value on each window's newest step.
    pub gripper_l1: f32,
}

/// What the trainer reports as it goes.
#[derive(Debug, Clone)]
pub enum TrainEvent {
    /// A phase began: 1 (VQ-VAE) or 2 (policy), with its steps.
    Phase {
        /// 1 or 2.
        phase: u8,
        /// Its steps.
        steps: usize,
    },
    /// A phase-1 step.
    VqStep {
        /// Steps done.
        step: usize,
        /// Reconstruction L1.
        reconstruction: f32,
    },
    /// A phase-2 step.
    Step {
        /// Steps done.
        step: usize,
        /// Its losses.
        losses: Losses,
    },
    /// A validation pass.
    Validation {
        /// After this many phase-2 steps.
        step: usize,
        /// Its losses.
        losses: Losses,
    },
    /// A checkpoint was written.
    Saved(PathBuf),
}

/// The end of a run.
#[derive(Debug, Clone, Serialize)]
pub struct TrainSummary {
    /// The final checkpoint (the released layout), `TASK.safetensors` in the output folder.
    pub model: PathBuf,
    /// Phase-2 steps done in total.
    pub steps: usize,
    /// Whether it stopped early (Ctrl-C); the state is saved and `--resume` continues.
    pub interrupted: bool,
    /// Training and validation demonstrations (originals; mirrored copies go with them).
    pub train_demos: usize,
    /// Held out.
    pub val_demos: usize,
    /// Training windows.
    pub train_windows: usize,
    /// The last VQ-VAE reconstruction L1.
    pub vq_reconstruction: f32,
    /// Codes of the two layers in use over the training actions.
    pub codes_used: [usize; 2],
    /// Mean losses over the last 50 phase-2 steps.
    pub final_train: Losses,
    /// The last validation pass.
    pub final_val: Option<Losses>,
    /// Seconds of this process's training (a resumed run counts its own).
    pub wall_s: f64,
}

/// A generator for one step of one phase.
fn step_rng(seed: u64, phase: u64, step: usize) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed ^ (phase << 56) ^ (step as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15))
}

/// Focal loss (gamma 2) of logits `[N, C]` against classes, mean over rows.
fn focal_loss(logits: &Tensor, targets: &[usize]) -> Result<Tensor> {
    let classes = logits.dim(1)?;
    let log_p = candle_nn::ops::log_softmax(logits, 1)?;
    let log_pt = (log_p * one_hot(targets, classes)?)?.sum(1)?;
    let pt = log_pt.exp()?;
    let weight = (pt.ones_like()? - pt)?.powf(FOCAL_GAMMA)?;
    Ok((weight * log_pt)?.neg()?.mean_all()?)
}

fn scalar(t: &Tensor) -> Result<f32> {
    Ok(t.to_scalar::<f32>()?)
}

/// One batch of windows, every step of every window a row.
struct Batch {
    /// `[B * T, S, S, 3]`.
    images: Tensor,
    /// `[B * T, 3]`, CAP's frame.
    anchors: Tensor,
    actions: Vec<[f32; 7]>,
    codes: Vec<[usize; 2]>,
}

/// The trainer: the model, the data, the split and the optimiser state.
#[derive(Debug)]
pub struct Trainer {
    config: ModelConfig,
    options: TrainOptions,
    store: ParamStore,
    encoder: TrainEncoder,
    head: TrainHead,
    vq: VqVae,
    dataset: Dataset,
    train_demos: Vec<usize>,
    val_demos: Vec<usize>,
    train_windows: Vec<WindowRef>,
    val_windows: Vec<WindowRef>,
    /// Phase-1 steps done, phase-2 steps done.
    progress: (usize, usize),
    vq_reconstruction: f32,
    /// Codes of every frame's action, by (demo, frame), once phase 1 is done.
    codes: BTreeMap<(usize, usize), [usize; 2]>,
    decoded: Option<Tensor>,
    adam: Option<AdamW>,
    recent: Vec<Losses>,
    last_val: Option<Losses>,
}

/// Whether AdamW decays a parameter: matrices and kernels, not biases, norms or positions.
fn decays(name: &str, rank: usize) -> bool {
    rank >= 2 && !name.ends_with("wpe.weight")
}

impl Trainer {
    /// A new run on a dataset, the model of `options.size` for `task`.
    pub fn new(dataset: Dataset, task: ReleasedTask, options: TrainOptions) -> Result<Self> {
        Self::with_config(dataset, model_config(options.size, task), options)
    }

    /// A new run of a model of any sizes (tests use tiny ones).
    pub fn with_config(dataset: Dataset, config: ModelConfig, options: TrainOptions) -> Result<Self> {
        config.validate()?;
        if config.head.groups != 2 || config.head.action_dim != 7 {
            return Err(LearnedError::Unsupported("training takes 2 residual codebooks and 7-value actions".into()));
        }
        let mut store = ParamStore::new(options.seed);
        let encoder = TrainEncoder::new(&mut store, &config.encoder)?;
        let head = TrainHead::new(&mut store, &config.head)?;
        let vq = VqVae::new(&mut store, &config.head)?;
        // The split: whole demonstrations (with their mirrored copies), shuffled by the seed.
        let mut sources: Vec<String> = distinct_sources(&dataset.demos).into_iter().map(str::to_owned).collect();
        sources.shuffle(&mut ChaCha8Rng::seed_from_u64(options.seed ^ 0x5151));
        let n_val = if sources.len() < 2 {
            0
        } else {
            ((sources.len() as f64 * options.val_fraction).round() as usize)
                .clamp(usize::from(options.val_fraction > 0.0), sources.len() - 1)
        };
        let val_sources: Vec<&String> = sources[..n_val].iter().collect();
        let (mut train_demos, mut val_demos) = (Vec::new(), Vec::new());
        for (i, d) in dataset.demos.iter().enumerate() {
            if val_sources.contains(&&d.source) { val_demos.push(i) } else { train_demos.push(i) }
        }
        let train_windows = windows_of(&dataset, &train_demos);
        let val_windows = windows_of(&dataset, &val_demos);
        if train_windows.is_empty() {
            return Err(LearnedError::Input("no training windows: the demonstrations have no actions".into()));
        }
        Ok(Self {
            config,
            options,
            store,
            encoder,
            head,
            vq,
            dataset,
            train_demos,
            val_demos,
            train_windows,
            val_windows,
            progress: (0, 0),
            vq_reconstruction: f32::NAN,
            codes: BTreeMap::new(),
            decoded: None,
            adam: None,
            recent: Vec::new(),
            last_val: None,
        })
    }

    /// The model's sizes.
    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// Training and validation demonstrations (originals).
    pub fn split_sizes(&self) -> (usize, usize) {
        let count = |ids: &[usize]| distinct_sources(ids.iter().map(|&i| &self.dataset.demos[i])).len();
        (count(&self.train_demos), count(&self.val_demos))
    }

    fn phase_vars(&self, phase: u8) -> Vec<(String, candle_core::Var)> {
        let vqvae = format!("{HEAD_PREFIX}_vqbet._vqvae_model.");
        self.store.vars.iter().filter(|(n, _)| n.starts_with(&vqvae) == (phase == 1)).cloned().collect()
    }

    fn train_actions(&self) -> Vec<[f32; 7]> {
        self.train_windows.iter().filter_map(|w| self.dataset.demos[w.demo].frames[w.frame].action).collect()
    }

    /// Runs (or continues) both phases; asks `cancelled` between steps.
    pub fn run(
        &mut self,
        out: &Path,
        cancelled: &dyn Fn() -> bool,
        events: &mut dyn FnMut(&TrainEvent),
    ) -> Result<TrainSummary> {
        let started = std::time::Instant::now();
        std::fs::create_dir_all(out).map_err(|e| io(out, e))?;
        let mut interrupted = false;
        if self.progress.0 < self.options.vq_steps {
            interrupted = self.run_vq(cancelled, events)?;
        }
        if !interrupted {
            self.freeze_codes()?;
            interrupted = self.run_policy(out, cancelled, events)?;
        }
        self.save_state(out)?;
        let model = out.join(format!("{}.safetensors", self.dataset.task));
        if !interrupted {
            self.last_val = self.validate()?;
            self.export()?.save_safetensors_with(&model, &self.metadata())?;
            events(&TrainEvent::Saved(model.clone()));
        }
        let (train_demos, val_demos) = self.split_sizes();
        let mut codes_used = [0usize; 2];
        for g in 0..2 {
            let mut used: Vec<usize> = self.codes.values().map(|c| c[g]).collect();
            used.sort_unstable();
            used.dedup();
            codes_used[g] = used.len();
        }
        let summary = TrainSummary {
            model,
            steps: self.progress.1,
            interrupted,
            train_demos,
            val_demos,
            train_windows: self.train_windows.len(),
            vq_reconstruction: self.vq_reconstruction,
            codes_used,
            final_train: mean_losses(&self.recent),
            final_val: self.last_val,
            wall_s: started.elapsed().as_secs_f64(),
        };
        let text = serde_json::to_string_pretty(
            &json!({"summary": summary, "options": self.options, "model": self.config, "dataset": self.dataset_info()}),
        )
        .unwrap_or_default();
        write_atomic(&out.join("train.json"), text.as_bytes())?;
        Ok(summary)
    }

    fn run_vq(&mut self, cancelled: &dyn Fn() -> bool, events: &mut dyn FnMut(&TrainEvent)) -> Result<bool> {
        let total = self.options.vq_steps;
        events(&TrainEvent::Phase { phase: 1, steps: total });
        let actions = self.train_actions();
        let vars = self.phase_vars(1);
        let mut adam = AdamW::new(&vars, self.options.adamw, decays)?;
        let warmup = ((total as f64 * self.options.warmup_fraction) as usize).max(1);
        while self.progress.0 < total {
            if cancelled() {
                return Ok(true);
            }
            let step = self.progress.0;
            let mut rng = step_rng(self.options.seed, 1, step);
            let batch: Vec<f32> =
                (0..self.options.vq_batch).flat_map(|_| actions[rng.random_range(0..actions.len())]).collect();
            let batch = Tensor::from_vec(batch, (self.options.vq_batch, 7), &Device::Cpu)?;
            let (loss, losses) = self.vq.step(&batch, &mut rng)?;
            adam.step(&loss.backward()?, scheduled_lr(self.options.adamw.lr, step, warmup, total))?;
            self.vq_reconstruction = losses.reconstruction;
            self.progress.0 += 1;
            events(&TrainEvent::VqStep { step: self.progress.0, reconstruction: losses.reconstruction });
        }
        Ok(false)
    }

    /// Codes of every action and the decoded table, with the VQ-VAE frozen.
    fn freeze_codes(&mut self) -> Result<()> {
        let mut keys = Vec::new();
        let mut values = Vec::new();
        for (d, demo) in self.dataset.demos.iter().enumerate() {
            for (f, frame) in demo.frames.iter().enumerate() {
                if let Some(a) = frame.action {
                    keys.push((d, f));
                    values.extend_from_slice(&a);
                }
            }
        }
        let actions = Tensor::from_vec(values, (keys.len(), 7), &Device::Cpu)?;
        let codes = self.vq.codes(&actions)?;
        self.codes = keys.into_iter().zip(codes).collect();
        self.decoded = Some(self.vq.decoded_table()?.detach());
        Ok(())
    }

    /// Images `[B * T, S, S, 3]`, anchors `[B * T, 3]`, actions and codes of each window step.
    fn batch(&self, windows: &[WindowRef], rng: Option<&mut ChaCha8Rng>) -> Result<Batch> {
        let size = self.config.encoder.image_size;
        let t = self.config.head.window;
        let mut pixels = Vec::with_capacity(windows.len() * t * size * size * 3);
        let (mut anchors, mut actions, mut codes) = (Vec::new(), Vec::new(), Vec::new());
        let mut rng = rng;
        for w in windows {
            let demo = &self.dataset.demos[w.demo];
            // One crop and one jitter per window: a camera does not change between three frames.
            let aug = rng.as_deref_mut().map(|r| {
                let side: f32 = r.random_range(CROP_MIN_SIDE..=1.0);
                let (ox, oy): (f32, f32) = (r.random_range(0.0..=1.0 - side), r.random_range(0.0..=1.0 - side));
                let mut f = || r.random_range(1.0 - JITTER..=1.0 + JITTER);
                (side, ox, oy, Jitter { brightness: f(), contrast: f(), saturation: f() })
            });
            for f in window_frames(w.frame, t) {
                let frame = &demo.frames[f];
                let (fw, fh) = (frame.width as f32, frame.height as f32);
                let (crop, jitter) = match aug {
                    Some((side, ox, oy, j)) => {
                        (Crop { x0: ox * fw, y0: oy * fh, width: side * fw, height: side * fh }, Some(j))
                    }
                    None => (Crop { x0: 0.0, y0: 0.0, width: fw, height: fh }, None),
                };
                pixels.extend(prepare_region(&frame.rgb, frame.width, frame.height, crop, size, jitter)?.hwc);
                anchors.extend_from_slice(&frame.anchor_cap);
                let action = frame.action.unwrap_or_else(|| demo.frames[w.frame].action.unwrap_or([0.0; 7]));
                actions.push(action);
                let key = if frame.action.is_some() { (w.demo, f) } else { (w.demo, w.frame) };
                codes.push(self.codes.get(&key).copied().unwrap_or([0, 0]));
            }
        }
        let n = windows.len() * t;
        let images = Tensor::from_vec(pixels, (n, size, size, 3), &Device::Cpu)?;
        let anchors = Tensor::from_vec(anchors, (n, 3), &Device::Cpu)?;
        Ok(Batch { images, anchors, actions, codes })
    }

    /// The losses of a batch (and the tensor to back-propagate when training).
    fn losses(&mut self, windows: &[WindowRef], train: bool, rng: Option<&mut ChaCha8Rng>) -> Result<(Tensor, Losses)> {
        let Batch { images, anchors, actions, codes } = self.batch(windows, rng)?;
        let b = windows.len();
        let t = self.config.head.window;
        let features = self.encoder.forward(&images, train, &mut self.store.buffers)?;
        let out = self.head.forward(&features, &anchors, b)?;
        let c = self.config.head.codebook_size;
        let a = self.config.head.action_dim;
        let (true1, true2): (Vec<usize>, Vec<usize>) = codes.iter().map(|c| (c[0], c[1])).unzip();
        let code1 = focal_loss(&out.logits1, &true1)?;
        let code2 = focal_loss(&self.head.logits2(&out.gpt_output, &true1)?, &true2)?;
        // The offsets of the codes the model itself would choose (argmax, as at inference).
        let pred1 = argmax_rows(&out.logits1)?;
        let pred2 = argmax_rows(&self.head.logits2(&out.gpt_output.detach(), &pred1)?)?;
        let n = b * t;
        let mut mask = vec![0f32; n * 2 * c * a];
        for r in 0..n {
            for (g, code) in [pred1[r], pred2[r]].into_iter().enumerate() {
                let start = r * 2 * c * a + (g * c + code) * a;
                mask[start..start + a].iter_mut().for_each(|m| *m = 1.0);
            }
        }
        let mask = Tensor::from_vec(mask, (n, 2 * c * a), &Device::Cpu)?;
        let chosen = (out.offsets * mask)?.reshape((n, 2 * c, a))?.sum(1)?;
        let decoded_table = self.decoded.as_ref().ok_or_else(|| LearnedError::Config("phase 1 has not run".into()))?;
        let idx: Vec<u32> = (0..n).map(|r| (pred1[r] * c + pred2[r]) as u32).collect();
        let decoded = decoded_table.index_select(&Tensor::from_vec(idx, n, &Device::Cpu)?, 0)?;
        let target = Tensor::from_vec(actions.iter().flatten().copied().collect::<Vec<f32>>(), (n, a), &Device::Cpu)?;
        let offset = (&target - &decoded)?.sub(&chosen)?.abs()?.mean_all()?;
        let total = ((&code1 * FIRST_CODE_WEIGHT)? + (&code2 * SECOND_CODE_WEIGHT)? + (&offset * OFFSET_WEIGHT)?)?;
        // Metrics on each window's newest step.
        let predicted: Vec<Vec<f32>> = (decoded + chosen)?.detach().to_vec2()?;
        let newest: Vec<usize> = (0..b).map(|w| w * t + t - 1).collect();
        let action_l1 = newest
            .iter()
            .map(|&r| predicted[r].iter().zip(&actions[r]).map(|(p, q)| (p - q).abs()).sum::<f32>() / a as f32)
            .sum::<f32>()
            / b as f32;
        let gripper_l1 =
            newest.iter().map(|&r| (predicted[r][a - 1] - actions[r][a - 1]).abs()).sum::<f32>() / b as f32;
        let code1_accuracy = (0..n).filter(|&r| pred1[r] == true1[r]).count() as f32 / n as f32;
        let losses = Losses {
            code1: scalar(&code1)?,
            code2: scalar(&code2)?,
            offset: scalar(&offset)?,
            total: scalar(&total)?,
            code1_accuracy,
            action_l1,
            gripper_l1,
        };
        Ok((total, losses))
    }

    fn run_policy(
        &mut self,
        out: &Path,
        cancelled: &dyn Fn() -> bool,
        events: &mut dyn FnMut(&TrainEvent),
    ) -> Result<bool> {
        let total = self.options.steps;
        events(&TrainEvent::Phase { phase: 2, steps: total });
        if self.adam.is_none() {
            let vars = self.phase_vars(2);
            self.adam = Some(AdamW::new(&vars, self.options.adamw, decays)?);
        }
        let warmup = ((total as f64 * self.options.warmup_fraction) as usize).max(1);
        let mut log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(out.join("losses.jsonl"))
            .map_err(|e| io(out, e))?;
        while self.progress.1 < total {
            if cancelled() {
                return Ok(true);
            }
            let step = self.progress.1;
            let mut rng = step_rng(self.options.seed, 2, step);
            let windows: Vec<WindowRef> = (0..self.options.batch)
                .map(|_| self.train_windows[rng.random_range(0..self.train_windows.len())])
                .collect();
            let augment = self.options.augment;
            let (loss, losses) = self.losses(&windows, true, augment.then_some(&mut rng))?;
            if !losses.total.is_finite() {
                return Err(LearnedError::NonFinite { what: "training loss" });
            }
            let lr = scheduled_lr(self.options.adamw.lr, step, warmup, total);
            let grads = loss.backward()?;
            if let Some(adam) = self.adam.as_mut() {
                adam.step(&grads, lr)?;
            }
            self.progress.1 += 1;
            self.recent.push(losses);
            if self.recent.len() > 50 {
                self.recent.remove(0);
            }
            events(&TrainEvent::Step { step: self.progress.1, losses });
            let done = self.progress.1;
            let line = json!({"step": done, "lr": lr, "train": losses});
            let _ = std::io::Write::write_all(&mut log, format!("{line}\n").as_bytes());
            let every = |n: usize| n > 0 && done.is_multiple_of(n) && done < total;
            if every(self.options.eval_every)
                && let Some(v) = self.validate()?
            {
                self.last_val = Some(v);
                events(&TrainEvent::Validation { step: done, losses: v });
                let line = json!({"step": done, "val": v});
                let _ = std::io::Write::write_all(&mut log, format!("{line}\n").as_bytes());
            }
            if every(self.options.checkpoint_every) {
                let dir = out.join("checkpoints");
                std::fs::create_dir_all(&dir).map_err(|e| io(&dir, e))?;
                let path = dir.join(format!("{}-step{done:06}.safetensors", self.dataset.task));
                self.export()?.save_safetensors_with(&path, &self.metadata())?;
                self.save_state(out)?;
                events(&TrainEvent::Saved(path));
            }
        }
        Ok(false)
    }

    /// Validation losses over the held-out windows (at most 512), no augmentation, batch norm
    /// on its running statistics; `None` without held-out demonstrations.
    pub fn validate(&mut self) -> Result<Option<Losses>> {
        if self.val_windows.is_empty() || self.decoded.is_none() {
            return Ok(None);
        }
        let take = self.val_windows.len().min(512);
        let windows: Vec<WindowRef> =
            self.val_windows.iter().step_by((self.val_windows.len() / take).max(1)).take(take).copied().collect();
        let mut all = Vec::new();
        for chunk in windows.chunks(32) {
            let (_, l) = self.losses(chunk, false, None)?;
            all.push((l, chunk.len()));
        }
        let n: usize = all.iter().map(|(_, k)| k).sum();
        let mut m = Losses::default();
        for (l, k) in &all {
            let w = *k as f32 / n as f32;
            m.code1 += w * l.code1;
            m.code2 += w * l.code2;
            m.offset += w * l.offset;
            m.total += w * l.total;
            m.code1_accuracy += w * l.code1_accuracy;
            m.action_l1 += w * l.action_l1;
            m.gripper_l1 += w * l.gripper_l1;
        }
        Ok(Some(m))
    }

    /// The model in the released layout.
    pub fn export(&self) -> Result<Checkpoint> {
        let mut tensors: BTreeMap<String, Tensor> = self.store.tensors().into_iter().collect();
        // The VQ-VAE is one module registered twice: its MLPs under `_rvq` too.
        let vqvae = format!("{HEAD_PREFIX}_vqbet._vqvae_model.");
        let copies: Vec<(String, Tensor)> = tensors
            .iter()
            .filter_map(|(k, t)| k.strip_prefix(&vqvae).map(|rest| (format!("{HEAD_PREFIX}_rvq.{rest}"), t.clone())))
            .collect();
        tensors.extend(copies);
        tensors.extend(self.vq.codebook_buffers()?);
        let ckpt = Checkpoint::from_tensors(tensors, self.config.meta())?;
        ckpt.check_layout(&self.config.layout())?;
        Ok(ckpt)
    }

    /// What a saved model records of its making.
    fn metadata(&self) -> Vec<(String, String)> {
        vec![
            ("trained_by".into(), "capstan train".into()),
            ("task".into(), self.dataset.task.clone()),
            ("model_size".into(), format!("{:?}", self.options.size).to_lowercase()),
            ("seed".into(), self.options.seed.to_string()),
            ("steps".into(), self.progress.1.to_string()),
            // A checkpoint saved on the way is at `steps` of a schedule planned for this many.
            ("planned_steps".into(), self.options.steps.to_string()),
            ("vq_steps".into(), self.progress.0.to_string()),
            ("train_demos".into(), self.split_sizes().0.to_string()),
            ("dataset".into(), self.dataset_info().to_string()),
        ]
    }

    fn dataset_info(&self) -> Value {
        json!({"path": self.dataset.dir.display().to_string(), "demos": self.dataset.sources(),
               "seeds": self.dataset.info.get("seeds").cloned().unwrap_or(Value::Null),
               "sources": self.dataset.info.get("sources").cloned().unwrap_or(Value::Null)})
    }

    /// Writes `state.safetensors`: the model, the optimiser's moments and the step counts.
    fn save_state(&self, out: &Path) -> Result<()> {
        let mut tensors: Vec<(String, Tensor)> = self.store.tensors();
        tensors.extend(self.vq.codebook_buffers()?);
        if let Some(adam) = &self.adam {
            tensors.extend(adam.state());
        }
        let mut meta = std::collections::HashMap::new();
        meta.insert("vq_steps_done".to_owned(), self.progress.0.to_string());
        meta.insert("steps_done".to_owned(), self.progress.1.to_string());
        meta.insert("options".to_owned(), serde_json::to_string(&self.options).unwrap_or_default());
        meta.insert("vq_reconstruction".to_owned(), self.vq_reconstruction.to_string());
        let tmp = out.join("state.safetensors.partial");
        safetensors::serialize_to_file(tensors.iter().map(|(k, v)| (k.as_str(), v)), Some(meta), &tmp)
            .map_err(|e| io(&tmp, std::io::Error::other(e)))?;
        std::fs::rename(&tmp, out.join("state.safetensors")).map_err(|e| io(out, e))
    }

    /// Continues from `state.safetensors` in `out`: the weights, codebooks, optimiser and steps.
    /// The options must match the saved run's but for the policy steps and the intervals.
    pub fn resume(&mut self, out: &Path) -> Result<()> {
        let path = out.join("state.safetensors");
        let bytes = std::fs::read(&path).map_err(|e| io(&path, e))?;
        let (_, header) = safetensors::SafeTensors::read_metadata(&bytes)
            .map_err(|e| LearnedError::Read { path: path.display().to_string(), reason: e.to_string() })?;
        let meta = header.metadata().clone().unwrap_or_default();
        let count = |k: &str| meta.get(k).and_then(|v| v.parse::<usize>().ok()).unwrap_or(0);
        if let Some(saved) = meta.get("options").and_then(|o| serde_json::from_str::<Value>(o).ok()) {
            let mut mine = serde_json::to_value(&self.options).unwrap_or(Value::Null);
            let mut theirs = saved;
            for k in ["steps", "checkpoint_every", "eval_every"] {
                mine[k] = Value::Null;
                theirs[k] = Value::Null;
            }
            if mine != theirs {
                return Err(LearnedError::Config(format!(
                    "--resume with other options than the saved run's: saved {theirs}, now {mine}"
                )));
            }
        }
        let tensors: BTreeMap<String, Tensor> = candle_core::safetensors::load_buffer(&bytes, &Device::Cpu)
            .map_err(|e| LearnedError::Read { path: path.display().to_string(), reason: e.to_string() })?
            .into_iter()
            .collect();
        // Phase 1 (a minute or two) keeps no optimiser state: a run stopped in it starts again
        // from its seed, which is what an uninterrupted run does.
        if count("vq_steps_done") < self.options.vq_steps {
            return Ok(());
        }
        self.store.load(&tensors)?;
        self.progress = (count("vq_steps_done"), count("steps_done"));
        self.vq_reconstruction = meta.get("vq_reconstruction").and_then(|v| v.parse().ok()).unwrap_or(f32::NAN);
        self.vq.load_codebooks(&tensors)?;
        if tensors.keys().any(|k| k.starts_with("adam.")) {
            let vars = self.phase_vars(2);
            let mut adam = AdamW::new(&vars, self.options.adamw, decays)?;
            adam.load_state(&tensors, self.progress.1)?;
            self.adam = Some(adam);
        }
        Ok(())
    }

    /// The model's action for a window of raw frames (oldest first) with the eval transform, as the
    /// runtime computes it; for parity checks.
    pub fn predict(&mut self, frames: &[(&capstan_robots::RgbImage, [f32; 3])]) -> Result<Vec<f32>> {
        let size = self.config.encoder.image_size;
        let window = crate::model::pad_window(frames, self.config.head.window);
        let mut pixels = Vec::new();
        let mut anchors = Vec::new();
        for (img, a) in &window {
            pixels.extend(crate::prepare(img, size)?.hwc);
            anchors.extend_from_slice(a);
        }
        let t = window.len();
        let images = Tensor::from_vec(pixels, (t, size, size, 3), &Device::Cpu)?;
        let anchors = Tensor::from_vec(anchors, (t, 3), &Device::Cpu)?;
        let features = self.encoder.forward(&images, false, &mut self.store.buffers)?;
        let out = self.head.forward(&features, &anchors, 1)?;
        let last = t - 1;
        let c = self.config.head.codebook_size;
        let a = self.config.head.action_dim;
        let p1 = argmax_rows(&out.logits1)?[last];
        let p2 = argmax_rows(&self.head.logits2(&out.gpt_output, &[p1; 3][..t])?)?[last];
        let offsets: Vec<Vec<f32>> = out.offsets.to_vec2()?;
        let decoded_table = self.decoded.clone().map_or_else(|| self.vq.decoded_table(), Ok)?;
        let decoded: Vec<f32> = decoded_table.get(p1 * c + p2)?.to_vec1()?;
        Ok((0..a).map(|j| decoded[j] + offsets[last][p1 * a + j] + offsets[last][(c + p2) * a + j]).collect())
    }
}

fn mean_losses(all: &[Losses]) -> Losses {
    let n = all.len().max(1) as f32;
    let mut m = Losses::default();
    for l in all {
        m.code1 += l.code1 / n;
        m.code2 += l.code2 / n;
        m.offset += l.offset / n;
        m.total += l.total / n;
        m.code1_accuracy += l.code1_accuracy / n;
        m.action_l1 += l.action_l1 / n;
        m.gripper_l1 += l.gripper_l1 / n;
    }
    m
}

fn io(path: &Path, e: std::io::Error) -> LearnedError {
    LearnedError::Io { path: path.display().to_string(), source: e }
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension("partial");
    std::fs::write(&tmp, bytes).map_err(|e| io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| io(path, e))
}
