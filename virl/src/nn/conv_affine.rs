//! [`conv_bn_act`]: a training convolution followed by frozen BatchNorm (and ReLU) as one op on
//! the CPU, for the ResNet blocks' first convolution and their downsampling branch.
//!
//! As for the stem ([`crate::nn::stem`]): every op's output is a map candle's gradient store
//! handles (upstream: a zero tensor and a sum on the calling thread; the workspace's patched
//! copy stores its first gradient as it is). [`ConvAffineOp`] keeps the convolution's output for
//! its own backward pass and hands candle only the BatchNorm's, one map less per fused pair. It
//! runs [`ConvOp`] and [`AffineAct`] in the same order as the two ops did, so values and
//! gradients are the same (tested bit for bit). It applies to CPU f32 inputs that need a
//! gradient, without bias; elsewhere the two layers run one after the other.

use std::sync::Mutex;

use candle_core::{CpuStorage, CustomOp3, DType, Layout, Module, Shape, Tensor};

use crate::nn::conv2d::{f32_slice, with_values3, ConvOp, Im2ColGeom};
use crate::nn::frozen_batch_norm::AffineAct;
use crate::nn::{Conv2d, FrozenBatchNorm2d};

/// `bn(conv(xs))`, then ReLU when `relu`: one op when it can be (see the module docs).
pub(crate) fn conv_bn_act(
    conv: &Conv2d,
    bn: &FrozenBatchNorm2d,
    xs: &Tensor,
    relu: bool,
) -> candle_core::Result<Tensor> {
    let fused = xs.device().is_cpu()
        && xs.dtype() == DType::F32
        && conv.weight().dtype() == DType::F32
        && conv.bias().is_none()
        && xs.track_op();
    if !fused {
        return bn.forward_act(&conv.forward(xs)?, None, relu);
    }
    let (scale, shift) = bn.scale_shift()?;
    let ss = Tensor::stack(&[&scale, &shift], 0)?; // (2, o)
    let op = ConvAffineOp { conv: ConvOp(conv.geometry(xs)?), relu, kept: Mutex::new(None) };
    xs.contiguous()?.apply_op3(&conv.weight().contiguous()?, &ss, op)
}

/// `act(conv(x) * ss[0] + ss[1])` with arguments `(x, conv weight, (scale, shift) (2, o))`.
struct ConvAffineOp {
    conv: ConvOp,
    relu: bool,
    /// The convolution's output `(n, o, oh, ow)`, kept by the forward pass for the backward pass.
    kept: Mutex<Option<Vec<f32>>>,
}

impl ConvAffineOp {
    /// `(the convolution's output, the op's output)`.
    fn run(&self, x: &[f32], w: &[f32], w_shape: &Shape, ss: &[f32]) -> candle_core::Result<(Vec<f32>, Vec<f32>)> {
        let (CpuStorage::F32(conv_out), shape) = self.conv.fwd(x, w, w_shape, None)? else {
            candle_core::bail!("conv-affine: the convolution gave no f32 values");
        };
        let (CpuStorage::F32(out), _) = AffineAct { relu: self.relu }.fwd(&conv_out, ss, None, &shape)? else {
            candle_core::bail!("conv-affine: the BatchNorm gave no f32 values");
        };
        Ok((conv_out, out))
    }
}

impl CustomOp3 for ConvAffineOp {
    fn name(&self) -> &'static str {
        "virl-conv-affine-act"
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
        let (conv_out, out) = self.run(x, w, l2.shape(), ss)?;
        *self.kept.lock().map_err(|_| candle_core::Error::Msg("conv-affine: poisoned state".into()))? = Some(conv_out);
        let Im2ColGeom { n, oh, ow, .. } = self.conv.0;
        Ok((CpuStorage::F32(out), Shape::from((n, l2.shape().dims4()?.0, oh, ow))))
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
        let conv_out = match self.kept.lock().ok().and_then(|mut k| k.take()) {
            Some(kept) => kept,
            // a second backward pass of one forward: the forward again
            None => with_values3(x, w, ss, |xv, wv, ssv| self.run(xv, wv, w.shape(), ssv))??.0,
        };
        let conv_out = Tensor::from_vec(conv_out, (n, w.dim(0)?, oh, ow), x.device())?;
        let (g_conv, gss, _) = AffineAct { relu: self.relu }.bwd_all(&conv_out, ss, None, grad)?;
        let (dx, dw, _) = self.conv.bwd_all(x, w, false, &g_conv)?;
        Ok((dx, Some(dw), Some(gss)))
    }
}

#[cfg(test)]
mod tests {
    use candle_core::{DType, Device, Module, Var};
    use candle_nn::{VarBuilder, VarMap};

    use crate::nn::test_support::{move_batch_norm, output_and_gradient_bits};
    use crate::nn::{Conv2d, FrozenBatchNorm2d};

    use super::conv_bn_act;

    #[test]
    fn the_fused_pair_gives_the_two_layers_values_and_gradients_to_the_bit() {
        let dev = &Device::Cpu;
        // a block's first 3x3 (stride 1 and 2, ReLU) and a 1x1 stride-2 downsampling (no ReLU)
        for (n, c, o, k, s, p, h, relu, threads) in
            [(9, 6, 8, 3, 1, 1, 10, true, 1), (13, 4, 6, 3, 2, 1, 9, true, 3), (11, 4, 8, 1, 2, 0, 8, false, 2)]
        {
            let vm = VarMap::new();
            let vb = VarBuilder::from_varmap(&vm, DType::F32, dev);
            let conv = Conv2d::new(c, o, k, s, p, false, vb.pp("conv")).unwrap();
            let bn = FrozenBatchNorm2d::new(o, vb.pp("bn")).unwrap();
            move_batch_norm(&vm, "bn", o, dev);
            let x = Var::randn(0f32, 1f32, (n, c, h, h), dev).unwrap();
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            let run = |fused: bool| {
                pool.install(|| {
                    let y = if fused {
                        conv_bn_act(&conv, &bn, x.as_tensor(), relu).unwrap()
                    } else {
                        bn.forward_act(&conv.forward(x.as_tensor()).unwrap(), None, relu).unwrap()
                    };
                    output_and_gradient_bits(&y, &[&x], &vm)
                })
            };
            let (fused, plain) = (run(true), run(false));
            // a second backward pass of the same forward recomputes what the first one took
            let y = conv_bn_act(&conv, &bn, x.as_tensor(), relu).unwrap();
            let loss = y.sqr().unwrap().sum_all().unwrap();
            let (g1, g2) = (loss.backward().unwrap(), loss.backward().unwrap());
            let bits = |g: &candle_core::backprop::GradStore| {
                g.get(x.as_tensor()).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap()
            };
            assert_eq!(bits(&g1), bits(&g2), "the recomputed backward pass");
            assert!(fused.len() >= 5, "the input, the kernel and the BatchNorm's weight and bias get gradients");
            assert!(fused == plain, "{n}x{c}x{h} k{k} s{s}, relu {relu}, {threads} threads");
        }
    }
}
