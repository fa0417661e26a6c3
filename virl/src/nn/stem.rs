//! [`stem_forward`]: a ResNet's stem (the 7x7/2 convolution of the input images, frozen
//! BatchNorm, ReLU and the 3x3/2 max pool) as one op on the CPU.
//!
//! Each op of candle's graph costs its backward pass a zero tensor of its output's size and a
//! sum into it (upstream candle's gradient store, on the calling thread; the workspace's patched
//! copy stores a first gradient as it is, vendor/README.md, but still holds every map of the
//! graph until its gradient is used). The stem's convolution and
//! BatchNorm outputs are the largest maps of the network (four times the pool's output each):
//! in the `small` training step (160 node images of 64 px) 2.6M entries each, 40% of every
//! entry the gradient store handled. As one op, [`StemOp`], the stem keeps its convolution's
//! output and the pool's argmax for its backward pass instead, and hands candle only the pool's
//! output. The op runs the same kernels in the same order as the three ops did
//! ([`WindowedConvOp`], [`AffineAct`], the pool's argmax and scatter), so values and gradients
//! are the same (tested bit for bit against the unfused path). It applies where the stem's
//! convolution does run windowed (CPU f32 images that need no gradient, no bias); elsewhere the
//! three layers run one after the other.

use std::sync::Mutex;

use candle_core::{CpuStorage, CustomOp3, DType, Layout, Module, Shape, Tensor};

use crate::nn::conv2d::{f32_slice, with_values, with_values3, Im2ColGeom, WindowedConvOp};
use crate::nn::frozen_batch_norm::AffineAct;
use crate::nn::resnet::{max_pool_3x3_s2_p1, pool_argmax, pool_out, pool_scatter};
use crate::nn::{Conv2d, FrozenBatchNorm2d};

/// `max_pool(relu(bn(conv(xs))))`, the stem of [`crate::nn::ResNet`]: one op when it can be (see
/// the module docs), else the three layers.
pub(crate) fn stem_forward(conv: &Conv2d, bn: &FrozenBatchNorm2d, xs: &Tensor) -> candle_core::Result<Tensor> {
    let fused = xs.device().is_cpu()
        && xs.dtype() == DType::F32
        && conv.weight().dtype() == DType::F32
        && conv.bias().is_none()
        && !xs.track_op();
    if fused {
        let g = conv.geometry(xs)?;
        let o = conv.weight().dim(0)?;
        // u32 argmax indices: maps of fewer than 2^32 values
        if g.n * o * g.oh * g.ow <= u32::MAX as usize {
            let (scale, shift) = bn.scale_shift()?;
            let ss = Tensor::stack(&[&scale, &shift], 0)?; // (2, o)
                                                           // what the backward pass needs, kept when a parameter trains
            let trains = conv.weight().track_op() || ss.track_op();
            let op = StemOp {
                conv: WindowedConvOp(g, trains.then(|| Mutex::new(None))),
                kept: trains.then(|| Mutex::new(None)),
            };
            return xs.contiguous()?.apply_op3(&conv.weight().contiguous()?, &ss, op);
        }
    }
    max_pool_3x3_s2_p1(&bn.forward_act(&conv.forward(xs)?, None, true)?)
}

/// The stem as one op with arguments `(images, conv weight, BatchNorm (scale, shift) (2, o))`.
struct StemOp {
    /// The windowed convolution (which keeps its columns when a parameter trains).
    conv: WindowedConvOp,
    /// The convolution's output `(n, o, oh, ow)` and the pool's argmax, kept by the forward
    /// pass for the backward pass when a parameter trains.
    kept: Option<Mutex<Option<StemKept>>>,
}

/// The convolution's output and the pool's argmax of one forward pass.
type StemKept = (Vec<f32>, Vec<u32>);

impl StemOp {
    /// `(the convolution's output, the pooled output, the pool's argmax)` of the images `x`;
    /// the argmax empty unless `with_argmax`.
    fn run(
        &self,
        x: &[f32],
        w: &[f32],
        w_shape: &Shape,
        ss: &[f32],
        with_argmax: bool,
    ) -> candle_core::Result<(Vec<f32>, Vec<f32>, Vec<u32>)> {
        let Im2ColGeom { n, oh, ow, .. } = self.conv.0;
        let o = w_shape.dims4()?.0;
        let (CpuStorage::F32(conv_out), conv_shape) = self.conv.fwd(x, w, w_shape, None)? else {
            candle_core::bail!("stem: the convolution gave no f32 values");
        };
        let (CpuStorage::F32(act), _) = AffineAct { relu: true }.fwd(&conv_out, ss, None, &conv_shape)? else {
            candle_core::bail!("stem: the BatchNorm gave no f32 values");
        };
        let len = n * o * pool_out(oh) * pool_out(ow);
        let (mut out, mut argmax) = (vec![0f32; len], vec![0u32; if with_argmax { len } else { 0 }]);
        pool_argmax(&act, n * o, oh, ow, &mut out, with_argmax.then_some(&mut argmax[..]));
        Ok((conv_out, out, argmax))
    }
}

impl CustomOp3 for StemOp {
    fn name(&self) -> &'static str {
        "virl-resnet-stem"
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
        let name = self.name();
        let (x, w, ss) = (f32_slice(s1, l1, name)?, f32_slice(s2, l2, name)?, f32_slice(s3, l3, name)?);
        let Im2ColGeom { n, oh, ow, .. } = self.conv.0;
        let o = l2.shape().dims4()?.0;
        let (conv_out, out, argmax) = self.run(x, w, l2.shape(), ss, self.kept.is_some())?;
        if let Some(kept) = &self.kept {
            *kept.lock().map_err(|_| candle_core::Error::Msg("stem: poisoned state".into()))? =
                Some((conv_out, argmax));
        }
        Ok((CpuStorage::F32(out), Shape::from((n, o, pool_out(oh), pool_out(ow)))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        ss: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let Im2ColGeom { n, oh, ow, .. } = self.conv.0;
        let o = w.dim(0)?;
        let kept = self.kept.as_ref().and_then(|k| k.lock().ok()?.take());
        let (conv_out, argmax) = match kept {
            Some(kept) => kept,
            // nothing kept (a forward pass without a training parameter): the forward again
            None => {
                let (conv_out, _, argmax) =
                    with_values3(x, w, ss, |xv, wv, ssv| self.run(xv, wv, w.shape(), ssv, true))??;
                (conv_out, argmax)
            }
        };
        // the pool's, the BatchNorm's and ReLU's, then the convolution's backward passes
        let dev = x.device();
        let g_act = with_values(grad, |g| pool_scatter(&argmax, g, n * o, oh, ow))?;
        let g_act = Tensor::from_vec(g_act, (n, o, oh, ow), dev)?;
        let conv_out = Tensor::from_vec(conv_out, (n, o, oh, ow), dev)?;
        let (g_conv, gss, _) = AffineAct { relu: true }.bwd_all(&conv_out, ss, None, &g_act)?;
        let (dw, _) = self.conv.bwd_all(x, w, &g_conv)?;
        Ok((None, Some(dw), Some(gss)))
    }
}

#[cfg(test)]
mod tests {
    use candle_core::{DType, Device, Module, Tensor, Var};
    use candle_nn::{VarBuilder, VarMap};

    use crate::nn::resnet::max_pool_3x3_s2_p1;
    use crate::nn::test_support::{move_batch_norm, output_and_gradient_bits};
    use crate::nn::{Conv2d, FrozenBatchNorm2d};

    use super::stem_forward;

    #[test]
    fn the_fused_stem_gives_the_three_layers_values_and_gradients_to_the_bit() {
        let dev = &Device::Cpu;
        // masked images (zero outside a box), odd and even sizes, 1 and 3 threads
        for (n, h, w, threads) in [(7, 20, 17, 1), (19, 16, 16, 3)] {
            let mut xv =
                Tensor::rand(0.1f32, 1.0, (n, 3, h, w), dev).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
            for i in 0..n {
                let (r0, c0) = (i % h, (5 * i) % w);
                let (r1, c1) = ((r0 + 2 + i % 9).min(h), (c0 + 1 + i % 6).min(w));
                for ci in 0..3 {
                    for r in 0..h {
                        for c in 0..w {
                            if !((r0..r1).contains(&r) && (c0..c1).contains(&c)) {
                                xv[((i * 3 + ci) * h + r) * w + c] = 0.0;
                            }
                        }
                    }
                }
            }
            let x = Tensor::from_vec(xv, (n, 3, h, w), dev).unwrap();
            let vm = VarMap::new();
            let vb = VarBuilder::from_varmap(&vm, DType::F32, dev);
            let conv = Conv2d::new(3, 8, 7, 2, 3, false, vb.pp("conv1")).unwrap();
            let bn = FrozenBatchNorm2d::new(8, vb.pp("bn1")).unwrap();
            // a BatchNorm that is not the identity: weight, bias and statistics moved
            move_batch_norm(&vm, "bn1", 8, dev);
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            let run = |fused: bool| {
                pool.install(|| {
                    let y = if fused {
                        stem_forward(&conv, &bn, &x).unwrap()
                    } else {
                        max_pool_3x3_s2_p1(&bn.forward_act(&conv.forward(&x).unwrap(), None, true).unwrap()).unwrap()
                    };
                    output_and_gradient_bits(&y, &[], &vm)
                })
            };
            let (fused, plain) = (run(true), run(false));
            assert_eq!(fused.len(), plain.len(), "the same parameters get gradients");
            assert!(fused.len() >= 3, "the kernel and the BatchNorm's weight and bias get gradients");
            assert!(fused == plain, "{n}x{h}x{w}, {threads} threads");
        }
    }

    #[test]
    fn an_input_that_needs_a_gradient_takes_the_three_layers() {
        let dev = &Device::Cpu;
        let vm = VarMap::new();
        let vb = VarBuilder::from_varmap(&vm, DType::F32, dev);
        let conv = Conv2d::new(3, 4, 7, 2, 3, false, vb.pp("conv1")).unwrap();
        let bn = FrozenBatchNorm2d::new(4, vb.pp("bn1")).unwrap();
        let x = Var::randn(0f32, 1f32, (2, 3, 12, 12), dev).unwrap();
        let y = stem_forward(&conv, &bn, x.as_tensor()).unwrap();
        assert_eq!(y.dims(), &[2, 4, 3, 3]);
        let grads = y.sum_all().unwrap().backward().unwrap();
        assert!(grads.get(&x).is_some(), "the input's gradient is computed");
    }
}
