//! A linear layer, `y = x W^T + b`, with candle's `Linear` weights (`weight` `(out, in)`, `bias`
//! `(out)`) whose products give the same bits on every machine.
//!
//! candle's products go to `gemm`, which cuts a product's inner dimension into blocks whose
//! length follows the L1 cache that CPUID reports (512 on a 32 KiB 8-way L1, 1,024 on a 48 KiB
//! 12-way one) and adds the blocks' sums in turn, so a product whose inner dimension exceeds 512
//! rounds differently on those machines (virl/README.md, "The same bits on another machine").
//! A linear layer's forward product sums over `in`, its input gradient over `out` and its
//! weight gradient over the rows. Where all three are at most [`MATMUL_K_BLOCK`] (512) this is
//! candle's `Linear` itself, bit for bit; otherwise the rows, the output features and the input
//! features are cut into `ceil(n / 512)` equal blocks, as `matmul_into` cuts its products, and
//! each block's product is one candle product with every dimension summed at most 512 long: the
//! forward pass adds the input blocks' products in order, candle's backward pass adds each
//! block's gradients. The `paper` preset's object decoder (`out` = 6,272) and its linear layers
//! over the full batch's 800 node rows take this path; the `small` preset's layers do not.

use candle_core::{Module, Tensor};
use candle_nn::VarBuilder;

use crate::nn::resnet_inference::{matmul_k_blocks, MATMUL_K_BLOCK};

/// `y = x W^T + b` over the last dimension of `x`, with sums of at most 512 terms per product.
#[derive(Debug, Clone)]
pub(crate) struct Linear {
    inner: candle_nn::Linear,
}

/// A linear layer of `in_dim -> out_dim` with a bias (`weight`, `bias` under `vb`).
pub(crate) fn linear(in_dim: usize, out_dim: usize, vb: VarBuilder) -> candle_core::Result<Linear> {
    Ok(Linear { inner: candle_nn::linear(in_dim, out_dim, vb)? })
}

/// A linear layer of `in_dim -> out_dim` without a bias (`weight` under `vb`).
pub(crate) fn linear_no_bias(in_dim: usize, out_dim: usize, vb: VarBuilder) -> candle_core::Result<Linear> {
    Ok(Linear { inner: candle_nn::linear_no_bias(in_dim, out_dim, vb)? })
}

impl Linear {
    /// `(out, in)`.
    pub(crate) fn weight(&self) -> &Tensor {
        self.inner.weight()
    }

    /// `(out)`, if the layer has one.
    pub(crate) fn bias(&self) -> Option<&Tensor> {
        self.inner.bias()
    }

    /// The product cut into blocks of at most 512 along outputs and inputs, and along rows
    /// when `cut_rows` (a backward pass to come); `x` is `(rows, in)`.
    fn forward_blocked(&self, x: &Tensor, cut_rows: bool) -> candle_core::Result<Tensor> {
        let w = self.inner.weight();
        let (rows, in_dim) = x.dims2()?;
        let out_dim = w.dim(0)?;
        let row_blocks: Vec<(usize, usize)> = if cut_rows { matmul_k_blocks(rows).collect() } else { vec![(0, rows)] };
        let mut row_parts = Vec::new();
        for (r0, rl) in row_blocks {
            let xr = x.narrow(0, r0, rl)?;
            let mut out_parts = Vec::new();
            for (o0, ol) in matmul_k_blocks(out_dim) {
                let wo = w.narrow(0, o0, ol)?;
                let mut y: Option<Tensor> = None;
                for (i0, il) in matmul_k_blocks(in_dim) {
                    let p = xr.narrow(1, i0, il)?.matmul(&wo.narrow(1, i0, il)?.t()?)?;
                    y = Some(match y {
                        None => p,
                        Some(y) => (y + p)?,
                    });
                }
                out_parts.push(y.expect("an inner dimension of at least 1"));
            }
            row_parts.push(if out_parts.len() == 1 {
                out_parts.pop().expect("one part")
            } else {
                Tensor::cat(&out_parts, 1)?
            });
        }
        if row_parts.len() == 1 {
            return Ok(row_parts.pop().expect("one part"));
        }
        Tensor::cat(&row_parts, 0)
    }
}

impl Module for Linear {
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let w = self.inner.weight();
        let (out_dim, in_dim) = w.dims2()?;
        let rows = x.elem_count() / in_dim.max(1);
        // the rows are an inner dimension only of the weight gradient: without a backward pass
        // (the reward path's frozen model) they need no cut
        let cut_rows = (x.track_op() || w.track_op()) && rows > MATMUL_K_BLOCK;
        if !cut_rows && out_dim <= MATMUL_K_BLOCK && in_dim <= MATMUL_K_BLOCK {
            return self.inner.forward(x);
        }
        let dims = x.dims();
        if dims.last() != Some(&in_dim) {
            candle_core::bail!("linear: input {:?}, expected a last dimension of {in_dim}", x.shape());
        }
        let y = self.forward_blocked(&x.contiguous()?.reshape((rows, in_dim))?, cut_rows)?;
        let mut out_shape = dims.to_vec();
        *out_shape.last_mut().expect("a last dimension") = out_dim;
        let y = y.reshape(out_shape)?;
        match self.inner.bias() {
            None => Ok(y),
            Some(b) => y.broadcast_add(b),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device, Var};
    use candle_nn::VarMap;
    use virl_rng::SeededRng;

    use crate::nn::test_support::{bits, blocked_fma_matmul};

    fn random(rng: &mut SeededRng, n: usize) -> Vec<f32> {
        (0..n).map(|_| rng.uniform(-0.5, 0.5)).collect()
    }

    /// `a (m, k) @ b (k, n)`, both row-major, summed as [`blocked_fma_matmul`] sums.
    fn reference(a: &[f32], b: &[f32], m: usize, k: usize, n: usize) -> Vec<f32> {
        let mut c = vec![0f32; m * n];
        blocked_fma_matmul(m, n, k, (a, k, 1), b, &mut c, false);
        c
    }

    fn transpose(a: &[f32], m: usize, n: usize) -> Vec<f32> {
        (0..n * m).map(|i| a[(i % m) * n + i / m]).collect()
    }

    /// A layer of `in_dim -> out_dim` with the given weight and no bias.
    fn layer(w: &[f32], in_dim: usize, out_dim: usize, dev: &Device) -> (Linear, Var) {
        let varmap = VarMap::new();
        let l = linear_no_bias(in_dim, out_dim, VarBuilder::from_varmap(&varmap, DType::F32, dev)).unwrap();
        let var = varmap.all_vars().pop().unwrap();
        var.set(&Tensor::from_slice(w, (out_dim, in_dim), dev).unwrap()).unwrap();
        (l, var)
    }

    /// Every sum of the blocked layer has at most 512 terms, cut as the reference cuts them:
    /// the output, the input gradient and the weight gradient equal the reference to the bit
    /// (each dimension here splits in two, so the order of candle's gradient sums does not
    /// matter). Summed whole, or cut by a 48 KiB 12-way L1 (one block of up to 1,024), they
    /// would not.
    #[test]
    fn blocked_products_sum_at_most_512_terms_on_any_machine() {
        let dev = &Device::Cpu;
        let (rows, in_dim, out_dim) = (600, 700, 640);
        let mut rng = SeededRng::seed(11);
        let (xv, wv, gv) =
            (random(&mut rng, rows * in_dim), random(&mut rng, out_dim * in_dim), random(&mut rng, rows * out_dim));
        let (l, w) = layer(&wv, in_dim, out_dim, dev);
        let x = Var::from_slice(&xv, (rows, in_dim), dev).unwrap();
        let g = Tensor::from_slice(&gv, (rows, out_dim), dev).unwrap();
        let y = l.forward(x.as_tensor()).unwrap();
        let grads = (&y * &g).unwrap().sum_all().unwrap().backward().unwrap();
        let want_y = reference(&xv, &transpose(&wv, out_dim, in_dim), rows, in_dim, out_dim);
        let want_dx = reference(&gv, &wv, rows, out_dim, in_dim);
        let want_dw = reference(&transpose(&gv, rows, out_dim), &xv, out_dim, rows, in_dim);
        let as_bits = |v: &[f32]| v.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert!(bits(&y) == as_bits(&want_y), "output");
        assert!(bits(grads.get(&x).unwrap()) == as_bits(&want_dx), "input gradient");
        assert!(bits(grads.get(&w).unwrap()) == as_bits(&want_dw), "weight gradient");
    }

    /// Below 512 in every dimension the layer is candle's `Linear`, bit for bit; above, with a
    /// bias and a batch dimension, its values and gradients are candle's to rounding.
    #[test]
    fn matches_candles_linear() {
        let dev = &Device::Cpu;
        for (lead, in_dim, out_dim) in [(vec![3, 40], 64, 32), (vec![4, 200], 96, 80), (vec![2, 300], 520, 700)] {
            let varmap = VarMap::new();
            let vb = VarBuilder::from_varmap(&varmap, DType::F32, dev);
            let ours = linear(in_dim, out_dim, vb.pp("l")).unwrap();
            let theirs = candle_nn::Linear::new(ours.weight().clone(), ours.bias().cloned());
            let mut shape = lead.clone();
            shape.push(in_dim);
            let x = Var::randn(0f32, 1f32, shape, dev).unwrap();
            let (a, b) = (ours.forward(x.as_tensor()).unwrap(), theirs.forward(x.as_tensor()).unwrap());
            assert_eq!(a.dims(), b.dims());
            let r = Tensor::randn(0f32, 1f32, a.dims(), dev).unwrap();
            let ga = (&a * &r).unwrap().sum_all().unwrap().backward().unwrap();
            let gb = (&b * &r).unwrap().sum_all().unwrap().backward().unwrap();
            let mut pairs = vec![(a.clone(), b.clone())];
            for var in varmap.all_vars().iter().chain([&x]) {
                pairs.push((ga.get(var).unwrap().clone(), gb.get(var).unwrap().clone()));
            }
            let rows: usize = lead.iter().product();
            for (p, q) in pairs {
                if rows <= 512 && in_dim <= 512 && out_dim <= 512 {
                    assert!(bits(&p) == bits(&q), "{lead:?} {in_dim} -> {out_dim}: not candle's bits");
                } else {
                    let scale = q.abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap().max(1.0);
                    let diff = (&p - &q).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
                    assert!(diff < 1e-5 * scale, "{lead:?} {in_dim} -> {out_dim}: {diff} of {scale}");
                }
            }
        }
    }

    #[test]
    fn a_wrong_input_width_is_an_error() {
        let dev = &Device::Cpu;
        let (l, _) = layer(&vec![0.0; 600 * 4], 4, 600, dev);
        assert!(l.forward(&Tensor::zeros((2, 5), DType::F32, dev).unwrap()).is_err());
        assert_eq!(l.forward(&Tensor::zeros((2, 4), DType::F32, dev).unwrap()).unwrap().dims(), &[2, 600]);
    }
}
