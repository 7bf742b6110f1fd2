//! Batch norm over channels-last activations as one custom op with its analytic backward pass.
//! Built from candle's elementwise operations it took a third of a training step: each is a
//! separate single-threaded pass that allocates its result.

use candle_core::{CpuStorage, CustomOp3, Layout, Shape, Tensor};
use rayon::prelude::*;

use crate::Result;

/// Rows per parallel chunk of the statistics: fixed, so that the sums (and so every result) do
/// not depend on the number of threads.
const ROWS_PER_CHUNK: usize = 1024;

/// Two per-channel sums of `term(a, b, channel)` over the `[rows, c]` values of `a` and `b`, taken
/// in fixed chunks of rows and combined in order.
fn channel_sums(
    a: &[f32],
    b: &[f32],
    c: usize,
    term: impl Fn(f32, f32, usize) -> (f64, f64) + Sync,
) -> (Vec<f64>, Vec<f64>) {
    let partial: Vec<(Vec<f64>, Vec<f64>)> = a
        .par_chunks(ROWS_PER_CHUNK * c)
        .zip(b.par_chunks(ROWS_PER_CHUNK * c))
        .map(|(ac, bc)| {
            let (mut s1, mut s2) = (vec![0f64; c], vec![0f64; c]);
            for (ar, br) in ac.chunks_exact(c).zip(bc.chunks_exact(c)) {
                for k in 0..c {
                    let (t1, t2) = term(ar[k], br[k], k);
                    s1[k] += t1;
                    s2[k] += t2;
                }
            }
            (s1, s2)
        })
        .collect();
    let (mut s1, mut s2) = (vec![0f64; c], vec![0f64; c]);
    for (p1, p2) in partial {
        s1.iter_mut().zip(p1).for_each(|(x, y)| *x += y);
        s2.iter_mut().zip(p2).for_each(|(x, y)| *x += y);
    }
    (s1, s2)
}

/// Per-channel mean and biased variance of `[rows, c]` values.
pub fn channel_stats(x: &[f32], c: usize) -> (Vec<f32>, Vec<f32>) {
    let rows = x.len() / c;
    let (s, sq) = channel_sums(x, x, c, |v, _, _| (f64::from(v), f64::from(v) * f64::from(v)));
    let n = rows.max(1) as f64;
    let mean: Vec<f64> = s.iter().map(|v| v / n).collect();
    let var: Vec<f32> = sq.iter().zip(&mean).map(|(q, m)| (q / n - m * m).max(0.0) as f32).collect();
    (mean.into_iter().map(|m| m as f32).collect(), var)
}

/// `y = gamma * (x - mean) * inv_std + beta` per channel (the last dimension).
#[derive(Debug, Clone)]
pub struct BatchNormOp {
    /// Per-channel mean used.
    pub mean: Vec<f32>,
    /// Per-channel `1 / sqrt(var + eps)`.
    pub inv_std: Vec<f32>,
    /// Whether `mean` and `inv_std` are this batch's statistics (so they carry gradient), not
    /// the running ones.
    pub batch_stats: bool,
}

fn contiguous<'a>(s: &'a CpuStorage, l: &Layout) -> candle_core::Result<&'a [f32]> {
    let CpuStorage::F32(d) = s else { candle_core::bail!("batch norm takes f32") };
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&d[a..b]),
        None => candle_core::bail!("batch norm takes contiguous tensors"),
    }
}

impl CustomOp3 for BatchNormOp {
    fn name(&self) -> &'static str {
        "capstan-batch-norm"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (x, gamma, beta) = (contiguous(s1, l1)?, contiguous(s2, l2)?, contiguous(s3, l3)?);
        let c = gamma.len();
        let mut y = vec![0f32; x.len()];
        y.par_chunks_mut(ROWS_PER_CHUNK * c).zip(x.par_chunks(ROWS_PER_CHUNK * c)).for_each(|(yo, xi)| {
            for (yr, xr) in yo.chunks_exact_mut(c).zip(xi.chunks_exact(c)) {
                for k in 0..c {
                    yr[k] = gamma[k] * (xr[k] - self.mean[k]) * self.inv_std[k] + beta[k];
                }
            }
        });
        Ok((CpuStorage::F32(y), l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        gamma: &Tensor,
        _beta: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let c = self.mean.len();
        let xv: Vec<f32> = x.flatten_all()?.to_vec1()?;
        let gv: Vec<f32> = grad.flatten_all()?.to_vec1()?;
        let gamma_v: Vec<f32> = gamma.to_vec1()?;
        let xhat = |v: f32, k: usize| (v - self.mean[k]) * self.inv_std[k];
        // d beta = sum dy, d gamma = sum dy * xhat, per channel.
        let (db, dg) = channel_sums(&xv, &gv, c, |x, g, k| (f64::from(g), f64::from(g * xhat(x, k))));
        let n = (xv.len() / c).max(1) as f64;
        let (mean_db, mean_dg): (Vec<f32>, Vec<f32>) =
            db.iter().zip(&dg).map(|(b, g)| ((b / n) as f32, (g / n) as f32)).unzip();
        let mut dx = vec![0f32; xv.len()];
        dx.par_chunks_mut(ROWS_PER_CHUNK * c)
            .zip(xv.par_chunks(ROWS_PER_CHUNK * c))
            .zip(gv.par_chunks(ROWS_PER_CHUNK * c))
            .for_each(|((dxc, xc), gc)| {
                for ((dr, xr), gr) in dxc.chunks_exact_mut(c).zip(xc.chunks_exact(c)).zip(gc.chunks_exact(c)) {
                    for k in 0..c {
                        let scale = gamma_v[k] * self.inv_std[k];
                        dr[k] = if self.batch_stats {
                            scale * (gr[k] - mean_db[k] - xhat(xr[k], k) * mean_dg[k])
                        } else {
                            scale * gr[k]
                        };
                    }
                }
            });
        let dev = x.device();
        let to = |v: Vec<f64>| Tensor::from_vec(v.into_iter().map(|x| x as f32).collect::<Vec<f32>>(), c, dev);
        Ok((Some(Tensor::from_vec(dx, x.shape(), dev)?), Some(to(dg)?), Some(to(db)?)))
    }
}

/// Applies the op to a contiguous channels-last `x`.
pub fn batch_norm(x: &Tensor, gamma: &Tensor, beta: &Tensor, op: BatchNormOp) -> Result<Tensor> {
    Ok(x.contiguous()?.apply_op3(gamma, beta, op)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    #[test]
    fn the_fused_batch_norm_has_the_composed_ones_values_and_gradients() {
        let dev = Device::Cpu;
        let x = Var::from_tensor(&Tensor::randn(0.5f32, 2.0, (3, 5, 4, 6), &dev).unwrap()).unwrap();
        let gamma = Var::from_tensor(&Tensor::randn(1f32, 0.2, 6, &dev).unwrap()).unwrap();
        let beta = Var::from_tensor(&Tensor::randn(0f32, 0.2, 6, &dev).unwrap()).unwrap();
        let eps = 1e-5;
        // The composition of candle operations, as a reference.
        let mean = x.as_tensor().mean_keepdim((0, 1, 2)).unwrap();
        let centred = x.as_tensor().broadcast_sub(&mean).unwrap();
        let var = centred.sqr().unwrap().mean_keepdim((0, 1, 2)).unwrap();
        let reference = centred
            .broadcast_div(&(var + eps).unwrap().sqrt().unwrap())
            .unwrap()
            .broadcast_mul(gamma.as_tensor())
            .unwrap()
            .broadcast_add(beta.as_tensor())
            .unwrap();
        let xv: Vec<f32> = x.as_tensor().flatten_all().unwrap().to_vec1().unwrap();
        let (m, v) = channel_stats(&xv, 6);
        let op = BatchNormOp {
            mean: m,
            inv_std: v.iter().map(|v| 1.0 / (v + eps as f32).sqrt()).collect(),
            batch_stats: true,
        };
        let ours = batch_norm(x.as_tensor(), gamma.as_tensor(), beta.as_tensor(), op).unwrap();
        let worst = |a: &Tensor, b: &Tensor| -> f32 {
            let d: Vec<f32> = (a - b).unwrap().abs().unwrap().flatten_all().unwrap().to_vec1().unwrap();
            d.into_iter().fold(0.0, f32::max)
        };
        assert!(worst(&reference, &ours) < 1e-4);
        let w = Tensor::randn(0f32, 1.0, reference.shape(), &dev).unwrap();
        let g_ref = (reference * &w).unwrap().sum_all().unwrap().backward().unwrap();
        let g_ours = (ours * &w).unwrap().sum_all().unwrap().backward().unwrap();
        for v in [&x, &gamma, &beta] {
            let (a, b) = (g_ref.get(v.as_tensor()).unwrap(), g_ours.get(v.as_tensor()).unwrap());
            assert!(worst(a, b) < 1e-3, "{}", worst(a, b));
        }
    }
}
