//! [`interpolate_bilinear`]: torch's `F.interpolate(x, size=(h, w), mode="bilinear")` on
//! `(n, c, h, w)` tensors, differentiable.
//!
//! candle 0.11 has `upsample_bilinear2d` but no backward for it, so this resizes one axis at a
//! time with two `index_select`s and a weighted sum, which candle differentiates (the gradient
//! of `index_select` is an `index_add`). Along an axis of `n_in` samples resized to `n_out`,
//! output `i` reads source position `src(i)`, clamped into the input, and mixes its two
//! neighbours `floor(src)` and `floor(src) + 1` with weights `1 - frac(src)` and `frac(src)`:
//!
//! ```text
//! align_corners = true:  src(i) = i * (n_in - 1) / (n_out - 1)       (0 when n_out = 1)
//! align_corners = false: src(i) = max(0, (i + 0.5) * n_in / n_out - 0.5)
//! ```
//!
//! as torch's `area_pixel_compute_source_index` (the weights are computed in f32, as torch
//! does for f32 input). With `align_corners = false`, torch called with a `scale_factor` and
//! `recompute_scale_factor=False` uses `1 / scale_factor` instead of `n_in / n_out`; only the
//! size form is provided here. With `align_corners = true` the two forms agree, so XIRL's LIFS
//! target (`F.interpolate(frames, scale_factor=sh / h, mode="bilinear", align_corners=True,
//! recompute_scale_factor=False)`) is `interpolate_bilinear(frames, (sh, sh), true)`.
//! No antialiasing: a downsampling samples, it does not average.
//!
//! ```
//! use candle_core::{Device, Tensor};
//! use virl::interpolate_bilinear;
//!
//! // (1, 1, 1, 2) -> (1, 1, 1, 3): the corners stay, the middle is their mean
//! let x = Tensor::new(&[[[[0f32, 2.0]]]], &Device::Cpu)?;
//! let y = interpolate_bilinear(&x, (1, 3), true)?;
//! assert_eq!(y.flatten_all()?.to_vec1::<f32>()?, vec![0.0, 1.0, 2.0]);
//! # Ok::<(), virl::VirlError>(())
//! ```

use candle_core::{DType, Tensor};

use crate::error::{Result, VirlError};

/// The two source indices and their weights for each output index along one axis.
struct AxisTaps {
    lo: Vec<u32>,
    hi: Vec<u32>,
    w_lo: Vec<f32>,
    w_hi: Vec<f32>,
}

fn axis_taps(n_in: usize, n_out: usize, align_corners: bool) -> AxisTaps {
    let mut taps = AxisTaps {
        lo: Vec::with_capacity(n_out),
        hi: Vec::with_capacity(n_out),
        w_lo: Vec::with_capacity(n_out),
        w_hi: Vec::with_capacity(n_out),
    };
    let scale = if align_corners {
        if n_out > 1 {
            (n_in - 1) as f32 / (n_out - 1) as f32
        } else {
            0.0
        }
    } else {
        n_in as f32 / n_out as f32
    };
    for i in 0..n_out {
        let src = if align_corners { scale * i as f32 } else { (scale * (i as f32 + 0.5) - 0.5).max(0.0) };
        let lo = (src as usize).min(n_in - 1);
        let hi = (lo + 1).min(n_in - 1);
        let frac = if lo < n_in - 1 { src - lo as f32 } else { 0.0 };
        taps.lo.push(lo as u32);
        taps.hi.push(hi as u32);
        taps.w_lo.push(1.0 - frac);
        taps.w_hi.push(frac);
    }
    taps
}

/// Resizes axis `dim` (2: rows, 3: columns) of `(n, c, h, w)` to `n_out` samples.
fn resize_axis(xs: &Tensor, dim: usize, n_out: usize, align_corners: bool) -> Result<Tensor> {
    let n_in = xs.dim(dim)?;
    if n_in == n_out {
        // both conventions map i -> i exactly
        return Ok(xs.clone());
    }
    let taps = axis_taps(n_in, n_out, align_corners);
    let dev = xs.device();
    // weights broadcast along the resized axis: (n_out, 1) for rows, (n_out,) for columns
    let w_shape: Vec<usize> = if dim == 2 { vec![n_out, 1] } else { vec![n_out] };
    let weight = |w: Vec<f32>| Tensor::from_vec(w, w_shape.as_slice(), dev)?.to_dtype(xs.dtype());
    let lo = xs.index_select(&Tensor::new(taps.lo.as_slice(), dev)?, dim)?;
    let hi = xs.index_select(&Tensor::new(taps.hi.as_slice(), dev)?, dim)?;
    Ok((lo.broadcast_mul(&weight(taps.w_lo)?)? + hi.broadcast_mul(&weight(taps.w_hi)?)?)?)
}

/// Bilinear resize of `xs (n, c, h, w)` to `(n, c, out_h, out_w)`, as torch's
/// `F.interpolate(xs, size=out_hw, mode="bilinear", align_corners=align_corners)`.
///
/// Works on any device and float dtype; gradients flow to `xs`.
pub fn interpolate_bilinear(xs: &Tensor, out_hw: (usize, usize), align_corners: bool) -> Result<Tensor> {
    let (_, _, h, w) = xs.dims4()?;
    let (out_h, out_w) = out_hw;
    if h == 0 || w == 0 || out_h == 0 || out_w == 0 {
        return Err(VirlError::input(format!("bilinear interpolation from {h}x{w} to {out_h}x{out_w}")));
    }
    if !matches!(xs.dtype(), DType::F16 | DType::BF16 | DType::F32 | DType::F64) {
        return Err(VirlError::input(format!("bilinear interpolation of a {:?} tensor", xs.dtype())));
    }
    let ys = resize_axis(xs, 2, out_h, align_corners)?;
    resize_axis(&ys, 3, out_w, align_corners)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    #[test]
    fn doubling_with_aligned_corners_keeps_the_corners_and_interpolates_between() {
        let x = Tensor::new(&[[[[0f32, 3.0], [6.0, 9.0]]]], &Device::Cpu).unwrap();
        let y = interpolate_bilinear(&x, (4, 4), true).unwrap();
        let v = y.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        // rows and columns at 0, 1/3, 2/3, 1 of the way
        let want = [0., 1., 2., 3., 2., 3., 4., 5., 4., 5., 6., 7., 6., 7., 8., 9.];
        for (g, w) in v.iter().zip(want) {
            assert!((g - w).abs() < 1e-5, "{v:?}");
        }
    }

    #[test]
    fn gradient_of_a_sum_spreads_each_output_weight_onto_the_inputs() {
        // every output's weights sum to 1, so the input gradients of sum(y) sum to the output count
        for align in [true, false] {
            let x = Var::rand(0f32, 1f32, (2, 3, 5, 4), &Device::Cpu).unwrap();
            let y = interpolate_bilinear(x.as_tensor(), (7, 9), align).unwrap();
            let g = y.sum_all().unwrap().backward().unwrap();
            let total = g.get(&x).unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap();
            assert!((total - (2 * 3 * 7 * 9) as f32).abs() < 1e-3, "{align}: {total}");
        }
    }

    #[test]
    fn empty_sizes_are_input_errors() {
        let x = Tensor::zeros((1, 1, 2, 2), DType::F32, &Device::Cpu).unwrap();
        assert!(matches!(interpolate_bilinear(&x, (0, 3), true), Err(VirlError::InvalidInput(_))));
    }
}
