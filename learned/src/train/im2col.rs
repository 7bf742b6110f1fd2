//! Convolution for training as im2col (a custom op whose backward pass is col2im) followed by
//! candle's matrix product, channels last. candle's own `conv2d` computes the kernel's
//! gradient as a convolution with the whole image as its kernel, which on a CPU took ten times the
//! forward pass; here both gradients are matrix products.

use candle_core::{CpuStorage, CustomOp1, Layout, Shape, Tensor};
use rayon::prelude::*;

use crate::Result;

/// The patches of an NHWC image batch: `[N, H, W, C]` to `[N * Ho * Wo, k * k * C]`, columns
/// ordered (ky, kx, c), zeros outside the image.
#[derive(Debug, Clone, Copy)]
struct Im2Col {
    n: usize,
    h: usize,
    w: usize,
    c: usize,
    kernel: usize,
    stride: usize,
    pad: usize,
}

impl Im2Col {
    fn out_hw(&self) -> (usize, usize) {
        let out = |x: usize| (x + 2 * self.pad - self.kernel) / self.stride + 1;
        (out(self.h), out(self.w))
    }

    /// The source offset of tap (ky, kx) of output pixel (oy, ox) in image `img`, if inside.
    fn source(&self, img: usize, oy: usize, ox: usize, ky: usize, kx: usize) -> Option<usize> {
        let iy = (oy * self.stride + ky).checked_sub(self.pad).filter(|&y| y < self.h)?;
        let ix = (ox * self.stride + kx).checked_sub(self.pad).filter(|&x| x < self.w)?;
        Some(((img * self.h + iy) * self.w + ix) * self.c)
    }

    fn forward(&self, src: &[f32]) -> Vec<f32> {
        let (ho, wo) = self.out_hw();
        let (k, c) = (self.kernel, self.c);
        let row = k * k * c;
        let mut out = vec![0f32; self.n * ho * wo * row];
        out.par_chunks_mut(row).enumerate().for_each(|(r, dst)| {
            let (img, oy, ox) = (r / (ho * wo), (r / wo) % ho, r % wo);
            for ky in 0..k {
                for kx in 0..k {
                    if let Some(s) = self.source(img, oy, ox, ky, kx) {
                        let d = (ky * k + kx) * c;
                        dst[d..d + c].copy_from_slice(&src[s..s + c]);
                    }
                }
            }
        });
        out
    }

    /// The gradient of the image from the gradient of the patches (scatter-add), in parallel over
    /// images.
    fn backward(&self, grad: &[f32]) -> Vec<f32> {
        let (ho, wo) = self.out_hw();
        let (k, c) = (self.kernel, self.c);
        let row = k * k * c;
        let per_image = self.h * self.w * c;
        let mut out = vec![0f32; self.n * per_image];
        out.par_chunks_mut(per_image).enumerate().for_each(|(img, dst)| {
            for oy in 0..ho {
                for ox in 0..wo {
                    let g = &grad[((img * ho + oy) * wo + ox) * row..][..row];
                    for ky in 0..k {
                        for kx in 0..k {
                            if let Some(s) = self.source(0, oy, ox, ky, kx) {
                                let from = &g[(ky * k + kx) * c..][..c];
                                dst[s..s + c].iter_mut().zip(from).for_each(|(d, v)| *d += v);
                            }
                        }
                    }
                }
            }
        });
        out
    }
}

impl CustomOp1 for Im2Col {
    fn name(&self) -> &'static str {
        "capstan-im2col"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let CpuStorage::F32(data) = storage else {
            candle_core::bail!("im2col takes f32");
        };
        let src = match layout.contiguous_offsets() {
            Some((a, b)) => &data[a..b],
            None => candle_core::bail!("im2col takes a contiguous input"),
        };
        let (ho, wo) = self.out_hw();
        let out = self.forward(src);
        Ok((CpuStorage::F32(out), Shape::from((self.n * ho * wo, self.kernel * self.kernel * self.c))))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> candle_core::Result<Option<Tensor>> {
        let grad: Vec<f32> = grad_res.flatten_all()?.to_vec1()?;
        let dx = self.backward(&grad);
        Ok(Some(Tensor::from_vec(dx, arg.shape(), arg.device())?))
    }
}

/// Patch buffers are kept under this many values (16 MB): larger ones are fresh pages from the
/// system on every step, and faulting them in cost more than the products.
const MAX_PATCH_VALUES: usize = 4 << 20;

/// A bias-free convolution of an NHWC batch `x` with PyTorch's OIHW `weight`, NHWC out; a large
/// batch is taken a few images at a time.
pub fn conv2d_nhwc(x: &Tensor, weight: &Tensor, stride: usize, pad: usize) -> Result<Tensor> {
    let (n, h, w, c) = x.dims4()?;
    let (o, _, kernel, _) = weight.dims4()?;
    let (ho, wo) = Im2Col { n: 1, h, w, c, kernel, stride, pad }.out_hw();
    // OIHW to O x (ky, kx, c), the patches' column order.
    let w_rows = weight.permute((0, 2, 3, 1))?.reshape((o, kernel * kernel * c))?.t()?;
    let per_image = ho * wo * kernel * kernel * c;
    let chunk = (MAX_PATCH_VALUES / per_image.max(1)).clamp(1, n);
    let x = x.contiguous()?;
    let mut parts = Vec::with_capacity(n.div_ceil(chunk));
    for start in (0..n).step_by(chunk) {
        let m = chunk.min(n - start);
        let op = Im2Col { n: m, h, w, c, kernel, stride, pad };
        let cols = x.narrow(0, start, m)?.contiguous()?.apply_op1(op)?;
        parts.push(cols.matmul(&w_rows)?.reshape((m, ho, wo, o))?);
    }
    Ok(if parts.len() == 1 { parts.remove(0) } else { Tensor::cat(&parts, 0)? })
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    fn close(a: &Tensor, b: &Tensor) -> f32 {
        let d: Vec<f32> = (a - b).unwrap().abs().unwrap().flatten_all().unwrap().to_vec1().unwrap();
        d.into_iter().fold(0.0, f32::max)
    }

    #[test]
    fn matches_candles_convolution_and_its_gradients() {
        let dev = Device::Cpu;
        for (kernel, stride, pad, size) in [(3, 1, 1, 7), (3, 2, 1, 8), (7, 2, 3, 9), (1, 2, 0, 6)] {
            let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, (2, 3, size, size), &dev).unwrap()).unwrap();
            let w = Var::from_tensor(&Tensor::randn(0f32, 1.0, (4, 3, kernel, kernel), &dev).unwrap()).unwrap();
            let reference = x.as_tensor().conv2d(w.as_tensor(), pad, stride, 1, 1).unwrap();
            let nhwc = x.as_tensor().permute((0, 2, 3, 1)).unwrap();
            let ours = conv2d_nhwc(&nhwc, w.as_tensor(), stride, pad).unwrap().permute((0, 3, 1, 2)).unwrap();
            assert!(close(&reference, &ours) < 1e-4, "forward k{kernel} s{stride}");
            // The same loss through both: a weighted sum, so every output has its own gradient.
            let weights = Tensor::randn(0f32, 1.0, reference.shape(), &dev).unwrap();
            let g_ref = (reference * &weights).unwrap().sum_all().unwrap().backward().unwrap();
            let g_ours = (ours * &weights).unwrap().sum_all().unwrap().backward().unwrap();
            for v in [&x, &w] {
                let (a, b) = (g_ref.get(v.as_tensor()).unwrap(), g_ours.get(v.as_tensor()).unwrap());
                assert!(close(a, b) < 1e-3, "gradient k{kernel} s{stride}: {}", close(a, b));
            }
        }
    }
}
