//! AdamW with its moments kept where a checkpoint can reach them (candle's keeps them private,
//! and `--resume` must continue bit for bit), gradient-norm clipping, and the cosine schedule
//! with linear warm-up of the authors' configuration.

use std::collections::BTreeMap;

use candle_core::backprop::GradStore;
use candle_core::{Tensor, Var};

use crate::Result;

/// AdamW's settings (the authors' `train_vqbet.yaml`: lr 3e-4, betas 0.9/0.95, decay 1e-4).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdamWConfig {
    /// Peak learning rate.
    pub lr: f64,
    /// First-moment decay.
    pub beta1: f64,
    /// Second-moment decay.
    pub beta2: f64,
    /// Denominator guard.
    pub eps: f64,
    /// Decoupled weight decay, on matrices and kernels only.
    pub weight_decay: f64,
    /// Gradients are scaled down to this total norm.
    pub clip_norm: f64,
}

impl Default for AdamWConfig {
    fn default() -> Self {
        Self { lr: 3e-4, beta1: 0.9, beta2: 0.95, eps: 1e-8, weight_decay: 1e-4, clip_norm: 1.0 }
    }
}

/// The learning rate at `step` of `total`: linear warm-up, then cosine decay to zero.
pub fn scheduled_lr(peak: f64, step: usize, warmup: usize, total: usize) -> f64 {
    if step < warmup {
        return peak * (step + 1) as f64 / warmup as f64;
    }
    let span = total.saturating_sub(warmup).max(1) as f64;
    let progress = ((step - warmup) as f64 / span).min(1.0);
    peak * 0.5 * (1.0 + (std::f64::consts::PI * progress).cos())
}

/// AdamW over named variables.
#[derive(Debug)]
pub struct AdamW {
    config: AdamWConfig,
    vars: Vec<(String, Var, bool)>,
    first: Vec<Tensor>,
    second: Vec<Tensor>,
    /// Steps taken.
    pub steps: usize,
}

/// What one optimiser step saw.
#[derive(Debug, Clone, Copy)]
pub struct StepStats {
    /// The total gradient norm before clipping.
    pub grad_norm: f64,
}

impl AdamW {
    /// Over `vars`; `decay(name, rank)` says which are weight-decayed.
    pub fn new(vars: &[(String, Var)], config: AdamWConfig, decay: impl Fn(&str, usize) -> bool) -> Result<Self> {
        let mut out = Self { config, vars: Vec::new(), first: Vec::new(), second: Vec::new(), steps: 0 };
        for (name, var) in vars {
            out.vars.push((name.clone(), var.clone(), decay(name, var.rank())));
            out.first.push(var.zeros_like()?);
            out.second.push(var.zeros_like()?);
        }
        Ok(out)
    }

    /// One update at learning rate `lr` from the gradients of a loss; variables without a
    /// gradient (not on the loss's path) are left alone.
    pub fn step(&mut self, grads: &GradStore, lr: f64) -> Result<StepStats> {
        let mut sq = 0f64;
        for (_, var, _) in &self.vars {
            if let Some(g) = grads.get(var.as_tensor()) {
                sq += f64::from(g.sqr()?.sum_all()?.to_scalar::<f32>()?);
            }
        }
        let grad_norm = sq.sqrt();
        let scale = if grad_norm > self.config.clip_norm { self.config.clip_norm / (grad_norm + 1e-6) } else { 1.0 };
        self.steps += 1;
        let c = self.config;
        let t = self.steps as i32;
        let (bc1, bc2) = (1.0 - c.beta1.powi(t), 1.0 - c.beta2.powi(t));
        for (i, (_, var, decay)) in self.vars.iter().enumerate() {
            let Some(g) = grads.get(var.as_tensor()) else { continue };
            let g = (g * scale)?;
            let m = ((&self.first[i] * c.beta1)? + (&g * (1.0 - c.beta1))?)?;
            let v = ((&self.second[i] * c.beta2)? + (g.sqr()? * (1.0 - c.beta2))?)?;
            let update = ((&m / bc1)? / ((&v / bc2)?.sqrt()? + c.eps)?)?;
            let theta = var.as_tensor();
            let theta = if *decay { (theta * (1.0 - lr * c.weight_decay))? } else { theta.clone() };
            var.set(&(theta - (update * lr)?)?)?;
            self.first[i] = m;
            self.second[i] = v;
        }
        Ok(StepStats { grad_norm })
    }

    /// The moments by name (`adam.m.NAME`, `adam.v.NAME`), for a checkpoint.
    pub fn state(&self) -> Vec<(String, Tensor)> {
        let mut out = Vec::new();
        for (i, (name, _, _)) in self.vars.iter().enumerate() {
            out.push((format!("adam.m.{name}"), self.first[i].clone()));
            out.push((format!("adam.v.{name}"), self.second[i].clone()));
        }
        out
    }

    /// Restores the moments saved by [`AdamW::state`] and the step count.
    pub fn load_state(&mut self, tensors: &BTreeMap<String, Tensor>, steps: usize) -> Result<()> {
        for (i, (name, _, _)) in self.vars.iter().enumerate() {
            for (prefix, slot) in [("adam.m", &mut self.first[i]), ("adam.v", &mut self.second[i])] {
                let key = format!("{prefix}.{name}");
                let t = tensors.get(&key).ok_or_else(|| crate::LearnedError::MissingKey {
                    key: key.clone(),
                    expected: slot.dims().to_vec(),
                    unexpected: None,
                })?;
                *slot = t.clone();
            }
        }
        self.steps = steps;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn the_schedule_warms_up_then_decays_to_zero() {
        assert!((scheduled_lr(1.0, 0, 10, 100) - 0.1).abs() < 1e-12);
        assert!((scheduled_lr(1.0, 9, 10, 100) - 1.0).abs() < 1e-12);
        assert!((scheduled_lr(1.0, 55, 10, 100) - 0.5).abs() < 1e-9);
        assert!(scheduled_lr(1.0, 100, 10, 100).abs() < 1e-12);
    }

    #[test]
    fn adamw_minimises_a_quadratic_and_clips_large_gradients() {
        let x = Var::from_tensor(&Tensor::new(&[3f32, -2.0], &Device::Cpu).unwrap()).unwrap();
        let config = AdamWConfig { lr: 0.1, weight_decay: 0.0, ..AdamWConfig::default() };
        let mut opt = AdamW::new(&[("x".into(), x.clone())], config, |_, _| false).unwrap();
        let mut first_norm = 0.0;
        for i in 0..300 {
            let loss = (x.as_tensor().sqr().unwrap().sum_all().unwrap() * 100.0).unwrap();
            let stats = opt.step(&loss.backward().unwrap(), 0.1).unwrap();
            if i == 0 {
                first_norm = stats.grad_norm;
            }
        }
        assert!(first_norm > 700.0, "the reported norm is the unclipped one: {first_norm}");
        let v: Vec<f32> = x.as_tensor().to_vec1().unwrap();
        assert!(v.iter().all(|v| v.abs() < 0.05), "{v:?}");
    }
}
