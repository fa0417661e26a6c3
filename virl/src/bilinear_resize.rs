//! [`downsample_bilinear`]: torch's bilinear interpolation with `align_corners=True`, in candle.
//!
//! XIRL's LIFS baseline makes its reconstruction target with
//! `F.interpolate(frames, mode="bilinear", scale_factor=sh / h, recompute_scale_factor=False,
//! align_corners=True)` (`xirl/trainers/lifs.py`, `compute_auxiliary_loss`), and its U-Net decoder
//! upsamples with `nn.Upsample(scale_factor=2, mode="bilinear", align_corners=True)`
//! (`xirl/models.py`, `Upsampling`). Both are this function:
//!
//! ```text
//! src(o) = o * (in - 1) / (out - 1)        (0 when out == 1)
//! i0 = floor(src), i1 = min(i0 + 1, in - 1), l = src - i0
//! out[o] = (1 - l) x[i0] + l x[i1]         along h, then along w
//! ```
//!
//! No antialiasing (torch's default `antialias=False`): downsampling by 2 reads about every other
//! pixel, it does not average blocks. With a scale factor and `recompute_scale_factor=False` torch's
//! output size is `floor(in * factor)`, and with `align_corners=True` the factor then plays no
//! further part, so passing that size here gives torch's result.
//!
//! Each axis is a small dense `(out, in)` interpolation matrix applied with `matmul`, so the result
//! is an ordinary candle graph and gradients flow to `x`.
//!
//! ```
//! use candle_core::{Device, Tensor};
//! use virl::downsample_bilinear;
//! // a 1 x 3 ramp 0, 1, 2 sampled at 2 points keeps its ends (align_corners)
//! let x = Tensor::from_vec(vec![0f32, 1., 2.], (1, 1, 1, 3), &Device::Cpu).unwrap();
//! let y = downsample_bilinear(&x, 1, 2).unwrap();
//! assert_eq!(y.flatten_all().unwrap().to_vec1::<f32>().unwrap(), vec![0.0, 2.0]);
//! ```

use candle_core::Tensor;

use crate::error::{Result, VirlError};

/// The `(out, in)` interpolation matrix of one axis, row-major.
fn axis_matrix(input: usize, output: usize) -> Vec<f64> {
    let scale = if output > 1 { (input - 1) as f64 / (output - 1) as f64 } else { 0.0 };
    let mut m = vec![0.0; output * input];
    for o in 0..output {
        let src = o as f64 * scale;
        let i0 = (src.floor() as usize).min(input - 1);
        let i1 = (i0 + 1).min(input - 1);
        let l = src - i0 as f64;
        m[o * input + i0] += 1.0 - l;
        m[o * input + i1] += l;
    }
    m
}

/// Resizes `x (b, c, h, w)` to `(b, c, out_h, out_w)` by bilinear interpolation with
/// `align_corners=True`, as `torch.nn.functional.interpolate(x, size=(out_h, out_w),
/// mode="bilinear", align_corners=True)` (see the module docs). Works for down- and upsampling;
/// differentiable with respect to `x`.
pub fn downsample_bilinear(x: &Tensor, out_h: usize, out_w: usize) -> Result<Tensor> {
    let (_b, _c, h, w) = x.dims4()?;
    if h == 0 || w == 0 || out_h == 0 || out_w == 0 {
        return Err(VirlError::input(format!(
            "bilinear resize: {h} x {w} -> {out_h} x {out_w}: every size must be positive"
        )));
    }
    let (dev, dtype) = (x.device(), x.dtype());
    let rows = Tensor::from_vec(axis_matrix(h, out_h), (out_h, h), dev)?.to_dtype(dtype)?;
    let cols = Tensor::from_vec(axis_matrix(w, out_w), (out_w, w), dev)?.to_dtype(dtype)?.t()?;
    // (b, c, h, w) x (w, out_w) -> (b, c, h, out_w); (out_h, h) x that -> (b, c, out_h, out_w)
    let along_w = x.contiguous()?.broadcast_matmul(&cols.contiguous()?)?;
    Ok(rows.broadcast_matmul(&along_w)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn the_same_size_is_the_identity() {
        let v: Vec<f32> = (0..2 * 3 * 4 * 5).map(|k| (k as f32 * 0.37).sin()).collect();
        let x = Tensor::from_vec(v.clone(), (2, 3, 4, 5), &Device::Cpu).unwrap();
        let y = downsample_bilinear(&x, 4, 5).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        for (a, b) in y.iter().zip(&v) {
            assert!((a - b).abs() < 1e-6);
        }
    }

    #[test]
    fn every_output_row_of_an_axis_matrix_sums_to_one() {
        for (i, o) in [(112, 56), (7, 3), (4, 8), (5, 1), (1, 4)] {
            let m = axis_matrix(i, o);
            for r in 0..o {
                let s: f64 = m[r * i..(r + 1) * i].iter().sum();
                assert!((s - 1.0).abs() < 1e-12, "{i} -> {o}, row {r}: {s}");
            }
        }
    }

    #[test]
    fn an_empty_size_is_an_error() {
        let x = Tensor::zeros((1, 1, 4, 4), candle_core::DType::F32, &Device::Cpu).unwrap();
        assert!(matches!(downsample_bilinear(&x, 0, 2), Err(VirlError::InvalidInput(_))));
    }
}
