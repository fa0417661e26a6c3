//! [`upsample_nearest_2x`]: nearest-neighbour upsampling of `(n, c, h, w)` to `(n, c, 2h, 2w)`
//! as one op on the CPU, with a backward that sums each 2x2 block of the gradient directly.
//!
//! candle 0.11 takes `upsample_nearest2d`'s gradient as a grouped convolution of the gradient
//! with a 2x2 kernel of ones: one `conv2d` per channel, each of which hands its work to rayon's
//! pool, on the thread that runs the backward pass. VIRL's object decoder upsamples twice a
//! step (`small`: 32 and 16 channels, so 48 convolutions a step). Here each entry of the input's
//! gradient is `(((0 + g[2y][2x]) + g[2y][2x+1]) + g[2y+1][2x]) + g[2y+1][2x+1]`, the order in which
//! that convolution sums its four products (multiplying by one is exact), planes in parallel
//! tasks; the values and gradients are candle's to the bit, but for the sign of a zero gradient
//! (tested). Other devices and dtypes run candle's `upsample_nearest2d`.

use candle_core::{CpuStorage, CustomOp1, DType, Layout, Shape, Tensor};

use crate::nn::conv2d::{f32_slice, with_values};
use crate::nn::parallel_tasks::{map_tasks, planes_per_task, slabs};

/// `xs (n, c, h, w)` upsampled to `(n, c, 2h, 2w)`, each value repeated over a 2x2 block.
pub(crate) fn upsample_nearest_2x(xs: &Tensor) -> candle_core::Result<Tensor> {
    let (_, _, h, w) = xs.dims4()?;
    if xs.device().is_cpu() && xs.dtype() == DType::F32 {
        xs.contiguous()?.apply_op1(UpsampleNearest2x)
    } else {
        xs.upsample_nearest2d(2 * h, 2 * w)
    }
}

/// The op of [`upsample_nearest_2x`] on a contiguous CPU f32 tensor.
struct UpsampleNearest2x;

impl CustomOp1 for UpsampleNearest2x {
    fn name(&self) -> &'static str {
        "virl-upsample-nearest-2x"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let x = f32_slice(storage, layout, self.name())?;
        let (n, c, h, w) = layout.shape().dims4()?;
        let (hw, out_plane) = (h * w, 4 * h * w);
        let total = n * c * out_plane;
        let mut out: Vec<f32> = Vec::with_capacity(total);
        let per_task = planes_per_task(out_plane);
        map_tasks(slabs(&mut out.spare_capacity_mut()[..total], out_plane, per_task), |(p0, slab)| {
            for (p, plane) in (p0..).zip(slab.chunks_mut(out_plane.max(1))) {
                let src = &x[p * hw..(p + 1) * hw];
                for (y, row) in src.chunks(w.max(1)).enumerate() {
                    // output rows 2y and 2y + 1, each value twice
                    let (top, bottom) = plane[4 * y * w..4 * (y + 1) * w].split_at_mut(2 * w);
                    for ((t, b), &v) in top.chunks_mut(2).zip(bottom.chunks_mut(2)).zip(row) {
                        for d in t.iter_mut().chain(b.iter_mut()) {
                            d.write(v);
                        }
                    }
                }
            }
        });
        // SAFETY: the slabs cover the first `total` entries, and every output row is written.
        unsafe { out.set_len(total) };
        Ok((CpuStorage::F32(out), Shape::from((n, c, 2 * h, 2 * w))))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad: &Tensor) -> candle_core::Result<Option<Tensor>> {
        let (n, c, h, w) = arg.dims4()?;
        let (hw, total) = (h * w, n * c * h * w);
        let mut dx: Vec<f32> = Vec::with_capacity(total);
        with_values(grad, |g| {
            map_tasks(slabs(&mut dx.spare_capacity_mut()[..total], hw, planes_per_task(4 * hw)), |(p0, slab)| {
                for (p, plane) in (p0..).zip(slab.chunks_mut(hw.max(1))) {
                    let gp = &g[p * 4 * hw..(p + 1) * 4 * hw];
                    for (y, row) in plane.chunks_mut(w.max(1)).enumerate() {
                        let (top, bottom) = gp[4 * y * w..4 * (y + 1) * w].split_at(2 * w);
                        for (x, d) in row.iter_mut().enumerate() {
                            let sum = 0.0 + top[2 * x] + top[2 * x + 1] + bottom[2 * x] + bottom[2 * x + 1];
                            d.write(sum);
                        }
                    }
                }
            })
        })?;
        // SAFETY: the slabs cover the first `total` entries, each written once above.
        unsafe { dx.set_len(total) };
        Ok(Some(Tensor::from_vec(dx, (n, c, h, w), arg.device())?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::test_support::bits;
    use candle_core::{Device, Var};

    /// The values and the gradient of `sum(upsample(x) * r)` for fixed weights `r`, through
    /// `up`.
    fn value_and_grad(x: &Var, r: &Tensor, up: impl Fn(&Tensor) -> Tensor) -> (Vec<u32>, Vec<u32>) {
        let y = up(x.as_tensor());
        let grads = (&y * r).unwrap().sum_all().unwrap().backward().unwrap();
        (bits(&y), bits(grads.get(x.as_tensor()).unwrap()))
    }

    #[test]
    fn values_and_gradients_are_candles_to_the_bit() {
        let dev = Device::Cpu;
        for (n, c, h, w) in [(2, 3, 4, 4), (1, 5, 3, 7), (3, 2, 1, 1), (4, 40, 7, 7)] {
            let x = Var::randn(0f32, 1.0, (n, c, h, w), &dev).unwrap();
            // weights per 2x2 block of the output: four -0 or mixed signed zeros, or values of
            // mixed magnitudes, whose sum depends on its order. The zeros reach both paths as
            // they are (the workspace's candle-core stores a first gradient as it is:
            // vendor/README.md), and candle's own path sums four -0 to -0 at some shapes (4x4)
            // and to +0 at others (1x1): the sign of a zero is compared folded, every other bit
            // as it is
            let (oh, ow) = (2 * h, 2 * w);
            let mut r = vec![0f32; n * c * oh * ow];
            for (i, v) in r.iter_mut().enumerate() {
                let (p, y, x) = (i / (oh * ow), i / ow % oh, i % ow);
                let block = (p * h + y / 2) * w + x / 2;
                let corner = 2 * (y % 2) + x % 2;
                *v = match block % 5 {
                    0 => -0.0,
                    1 => [0.0, -0.0, -0.0, 0.0][corner],
                    _ => {
                        let u = ((i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 40) as f32 / (1u64 << 24) as f32;
                        (u - 0.5) * [1.0, 3.0e4, 7.0e-3, 1.0e8][(block + corner) % 4]
                    }
                };
            }
            let r = Tensor::from_vec(r, (n, c, 2 * h, 2 * w), &dev).unwrap();
            let ours = value_and_grad(&x, &r, |t| upsample_nearest_2x(t).unwrap());
            let candles = value_and_grad(&x, &r, |t| t.upsample_nearest2d(2 * h, 2 * w).unwrap());
            let fold = |(v, g): (Vec<u32>, Vec<u32>)| {
                let unsigned_zero = |b: u32| if b == (-0f32).to_bits() { 0 } else { b };
                (v, g.into_iter().map(unsigned_zero).collect::<Vec<_>>())
            };
            assert_eq!(fold(ours), fold(candles), "{n}x{c}x{h}x{w}");
        }
    }

    #[test]
    fn each_value_fills_its_block_and_the_gradient_sums_it() {
        let dev = Device::Cpu;
        let x = Var::from_vec(vec![1f32, 2.0, 3.0, 4.0, 5.0, 6.0], (1, 1, 2, 3), &dev).unwrap();
        let y = upsample_nearest_2x(x.as_tensor()).unwrap();
        assert_eq!(
            y.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            [1., 1., 2., 2., 3., 3., 1., 1., 2., 2., 3., 3., 4., 4., 5., 5., 6., 6., 4., 4., 5., 5., 6., 6.]
        );
        let r = Tensor::arange(0f32, 24.0, &dev).unwrap().reshape((1, 1, 4, 6)).unwrap();
        let g = (y * r).unwrap().sum_all().unwrap().backward().unwrap();
        // block (0, 0) holds r = 0, 1, 6, 7
        let want = [14f32, 22.0, 30.0, 62.0, 70.0, 78.0];
        assert_eq!(g.get(x.as_tensor()).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap(), want);
        // an empty batch (candle's own path panics on one)
        let e = Var::zeros((0, 2, 3, 3), DType::F32, &dev).unwrap();
        let y = upsample_nearest_2x(e.as_tensor()).unwrap();
        assert_eq!(y.dims(), &[0, 2, 6, 6]);
        let g = y.sum_all().unwrap().backward().unwrap();
        assert_eq!(g.get(e.as_tensor()).unwrap().dims(), &[0, 2, 3, 3]);
    }
}
