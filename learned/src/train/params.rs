//! Named trainable tensors and buffers, under the released checkpoint names, with seeded
//! initialisation.

use std::collections::BTreeMap;

use candle_core::{DType, Device, Tensor, Var};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::Result;

/// The parameters (trained by the optimiser) and buffers (batch-norm statistics, codebooks,
/// masks: updated by the forward pass or fixed) of a model, by full checkpoint name.
#[derive(Debug)]
pub struct ParamStore {
    /// Trained tensors, in creation order (the optimiser's order).
    pub vars: Vec<(String, Var)>,
    /// Everything else the checkpoint holds.
    pub buffers: BTreeMap<String, Tensor>,
    rng: ChaCha8Rng,
}

/// A standard normal draw (Box-Muller).
pub fn normal(rng: &mut ChaCha8Rng) -> f32 {
    let u1: f32 = rng.random_range(f32::EPSILON..1.0);
    let u2: f32 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

impl ParamStore {
    /// An empty store whose initial values come from `seed`.
    pub fn new(seed: u64) -> Self {
        Self { vars: Vec::new(), buffers: BTreeMap::new(), rng: ChaCha8Rng::seed_from_u64(seed) }
    }

    fn add(&mut self, name: String, values: Vec<f32>, shape: &[usize]) -> Result<Tensor> {
        let var = Var::from_tensor(&Tensor::from_vec(values, shape, &Device::Cpu)?)?;
        let t = var.as_tensor().clone();
        self.vars.push((name, var));
        Ok(t)
    }

    /// A parameter drawn from N(0, std²).
    pub fn normal(&mut self, name: String, shape: &[usize], std: f32) -> Result<Tensor> {
        let n = shape.iter().product();
        let values = (0..n).map(|_| std * normal(&mut self.rng)).collect();
        self.add(name, values, shape)
    }

    /// A parameter drawn from U(-bound, bound).
    pub fn uniform(&mut self, name: String, shape: &[usize], bound: f32) -> Result<Tensor> {
        let n = shape.iter().product();
        let values = (0..n).map(|_| self.rng.random_range(-bound..=bound)).collect();
        self.add(name, values, shape)
    }

    /// A parameter filled with one value.
    pub fn constant(&mut self, name: String, shape: &[usize], value: f32) -> Result<Tensor> {
        let n = shape.iter().product();
        self.add(name, vec![value; n], shape)
    }

    /// A buffer.
    pub fn buffer(&mut self, name: String, tensor: Tensor) {
        self.buffers.insert(name, tensor);
    }

    /// A buffer filled with one value.
    pub fn constant_buffer(&mut self, name: String, shape: &[usize], value: f32) -> Result<()> {
        let t = Tensor::full(value, shape, &Device::Cpu)?.to_dtype(DType::F32)?;
        self.buffers.insert(name, t);
        Ok(())
    }

    /// The current value of a buffer.
    pub fn get_buffer(&self, name: &str) -> Option<&Tensor> {
        self.buffers.get(name)
    }

    /// Every tensor, trained or not, by name (what a checkpoint holds).
    pub fn tensors(&self) -> Vec<(String, Tensor)> {
        let mut out: Vec<(String, Tensor)> =
            self.vars.iter().map(|(n, v)| (n.clone(), v.as_tensor().detach())).collect();
        out.extend(self.buffers.iter().map(|(n, t)| (n.clone(), t.clone())));
        out
    }

    /// Overwrites parameters and buffers from named tensors (a resumed run); every name this
    /// store holds must be given, with its shape.
    pub fn load(&mut self, tensors: &BTreeMap<String, Tensor>) -> Result<()> {
        for (name, var) in &self.vars {
            var.set(saved(tensors, name, var.dims())?)?;
        }
        for (name, buffer) in &mut self.buffers {
            *buffer = saved(tensors, name, buffer.dims())?.clone();
        }
        Ok(())
    }
}

/// The saved tensor of a name, which must have the shape `dims`.
fn saved<'a>(tensors: &'a BTreeMap<String, Tensor>, name: &str, dims: &[usize]) -> Result<&'a Tensor> {
    let t = tensors.get(name).ok_or_else(|| crate::LearnedError::MissingKey {
        key: name.to_owned(),
        expected: dims.to_vec(),
        unexpected: None,
    })?;
    if t.dims() != dims {
        return Err(crate::LearnedError::ShapeMismatch {
            key: name.to_owned(),
            expected: dims.to_vec(),
            actual: t.dims().to_vec(),
        });
    }
    Ok(t)
}
