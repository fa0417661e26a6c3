//! [`FrozenBatchNorm2d`]: BatchNorm in evaluation mode, with frozen running statistics.

use std::mem::MaybeUninit;

use candle_core::{CpuStorage, CustomOp2, CustomOp3, DType, Layout, Module, Shape, Tensor};
use candle_nn::{Init, VarBuilder};

use crate::error::Result;
use crate::nn::conv2d::{f32_slice, with_values};
use crate::nn::parallel_tasks::{map_tasks, planes_per_task, slabs};

/// BatchNorm2d as torch computes it in `eval()` mode:
///
/// `y = (x - running_mean) / sqrt(running_var + eps) * weight + bias`
///
/// The running statistics are loaded (keys `running_mean`, `running_var`, as in torch's
/// `state_dict()`) and detached: they never receive gradients and never change, so every frame
/// is normalised the same way whatever else is in the batch. `weight` and `bias` stay trainable,
/// as in torch's `BatchNorm2d` under `eval()` (torchvision's `FrozenBatchNorm2d` freezes them too).
///
/// Why not candle-nn's `BatchNorm` in evaluation mode: its formula is the same, but it reads the
/// running statistics as variables of the `VarMap`, so they would take part in the graph and an
/// optimiser over the VarMap could move them; here they are detached constants. (LIFS's decoder,
/// whose reference trains its BatchNorms on batch statistics, does use candle-nn's.)
#[derive(Debug, Clone)]
pub struct FrozenBatchNorm2d {
    weight: Tensor,
    bias: Tensor,
    running_mean: Tensor,
    running_var: Tensor,
    eps: f64,
}

impl FrozenBatchNorm2d {
    /// torch's default epsilon.
    pub const EPS: f64 = 1e-5;

    /// Loads or creates the four tensors under `vb` (new ones: weight 1, bias 0, mean 0, var 1).
    pub fn new(channels: usize, vb: VarBuilder) -> Result<Self> {
        let weight = vb.get_with_hints(channels, "weight", Init::Const(1.0))?;
        let bias = vb.get_with_hints(channels, "bias", Init::Const(0.0))?;
        let running_mean = vb.get_with_hints(channels, "running_mean", Init::Const(0.0))?.detach();
        let running_var = vb.get_with_hints(channels, "running_var", Init::Const(1.0))?.detach();
        Ok(Self { weight, bias, running_mean, running_var, eps: Self::EPS })
    }
}

impl FrozenBatchNorm2d {
    /// The per-channel `(scale, shift)` with `y = x * scale + shift`, both `(c,)`: what the
    /// inference engine folds into the preceding convolution.
    pub fn scale_shift(&self) -> candle_core::Result<(Tensor, Tensor)> {
        let scale = (&self.weight / (&self.running_var + self.eps)?.sqrt()?)?;
        let shift = (&self.bias - (&self.running_mean * &scale)?)?;
        Ok((scale, shift))
    }
}

impl FrozenBatchNorm2d {
    /// `act(bn(xs) [+ residual])`, with `act` ReLU when `relu`: the BatchNorm, the residual sum
    /// and the ReLU of a ResNet block in one pass on the CPU (f32), with a backward that writes
    /// the input, residual and per-channel gradients in one pass too. Elsewhere the same
    /// composition of candle ops. The gradient of the ReLU at exactly 0 is 1, as candle's.
    pub fn forward_act(&self, xs: &Tensor, residual: Option<&Tensor>, relu: bool) -> candle_core::Result<Tensor> {
        let (scale, shift) = self.scale_shift()?;
        let fused = xs.device().is_cpu()
            && xs.dtype() == DType::F32
            && xs.rank() == 4
            && residual.is_none_or(|r| r.dims() == xs.dims() && r.dtype() == DType::F32);
        if fused {
            let ss = Tensor::stack(&[&scale, &shift], 0)?; // (2, c)
            let op = AffineAct { relu };
            return match residual {
                Some(r) => xs.contiguous()?.apply_op3(&ss, &r.contiguous()?, op),
                None => xs.contiguous()?.apply_op2(&ss, op),
            };
        }
        let c = scale.dim(0)?;
        // (n, c, h, w)
        let mut out = xs.broadcast_mul(&scale.reshape((1, c, 1, 1))?)?.broadcast_add(&shift.reshape((1, c, 1, 1))?)?;
        if let Some(r) = residual {
            out = (out + r)?;
        }
        if relu {
            out = out.relu()?;
        }
        Ok(out)
    }
}

impl Module for FrozenBatchNorm2d {
    fn forward(&self, xs: &Tensor) -> candle_core::Result<Tensor> {
        self.forward_act(xs, None, false)
    }
}

/// `act(x * ss[0, c] + ss[1, c] [+ residual])` over `(n, c, h, w)`.
pub(crate) struct AffineAct {
    pub(crate) relu: bool,
}

impl AffineAct {
    pub(crate) fn fwd(
        &self,
        x: &[f32],
        ss: &[f32],
        res: Option<&[f32]>,
        shape: &Shape,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (_, c, h, w) = shape.dims4()?;
        if ss.len() != 2 * c || res.is_some_and(|r| r.len() != x.len()) {
            candle_core::bail!("affine act: {c} channels, {} scale/shift values", ss.len());
        }
        let hw = h * w;
        if x.is_empty() {
            return Ok((CpuStorage::F32(Vec::new()), shape.clone()));
        }
        let relu = self.relu;
        // Written plane by plane (no zeroed allocation first), groups of planes in parallel
        // when there are threads (elementwise: the same values on any thread count).
        let mut y: Vec<f32> = Vec::with_capacity(x.len());
        let per_task = planes_per_task(hw);
        map_tasks(slabs(&mut y.spare_capacity_mut()[..x.len()], hw, per_task), |(p0, slab)| {
            for (j, yp) in slab.chunks_exact_mut(hw).enumerate() {
                let p = p0 + j;
                let (sc, sh) = (ss[p % c], ss[c + p % c]);
                let xp = &x[p * hw..(p + 1) * hw];
                let act = |z: f32| if relu { z.max(0.0) } else { z };
                match res {
                    Some(r) => {
                        for ((d, xv), rv) in yp.iter_mut().zip(xp).zip(&r[p * hw..(p + 1) * hw]) {
                            d.write(act(xv * sc + sh + rv));
                        }
                    }
                    None => {
                        for (d, xv) in yp.iter_mut().zip(xp) {
                            d.write(act(xv * sc + sh));
                        }
                    }
                }
            }
        });
        // SAFETY: the slabs cover the first `x.len()` entries in whole planes (`x.len()` is a
        // multiple of `hw`), and every entry of every plane is written above (`xp` and the
        // residual's plane are as long as the plane).
        unsafe { y.set_len(x.len()) };
        Ok((CpuStorage::F32(y), shape.clone()))
    }

    /// Gradients of `x`, `ss` and the residual (when there is one).
    pub(crate) fn bwd_all(
        &self,
        x: &Tensor,
        ss: &Tensor,
        res: Option<&Tensor>,
        grad: &Tensor,
    ) -> candle_core::Result<(Tensor, Tensor, Option<Tensor>)> {
        let (_, c, h, w) = x.dims4()?;
        let hw = h * w;
        let ssv = with_values(ss, <[f32]>::to_vec)?;
        let res = res.map(Tensor::contiguous).transpose()?;
        // the inputs read in place (no copies); the residual's values when there is one
        let (gx, gss, gres) = with_values(x, |xv| {
            with_values(grad, |g| match &res {
                Some(r) => with_values(r, |rv| self.grads(xv, &ssv, Some(rv), g, c, hw)),
                None => Ok(self.grads(xv, &ssv, None, g, c, hw)),
            })
        })???;
        let dev = x.device();
        Ok((
            Tensor::from_vec(gx, x.dims(), dev)?,
            Tensor::from_vec(gss, (2, c), dev)?,
            gres.map(|g| Tensor::from_vec(g, x.dims(), dev)).transpose()?,
        ))
    }

    /// `(d x, d (scale, shift), d residual)` from the values of `x (n, c, hw)`, `ss (2, c)`,
    /// the residual and the output gradient `g`.
    pub(crate) fn grads(
        &self,
        xv: &[f32],
        ssv: &[f32],
        rv: Option<&[f32]>,
        g: &[f32],
        c: usize,
        hw: usize,
    ) -> (Vec<f32>, Vec<f32>, Option<Vec<f32>>) {
        // Written plane by plane (no zeroed allocations first), groups of planes in parallel
        // when there are threads; each plane's `(sum m x, sum m)` is added into `d scale` and
        // `d shift` in plane order afterwards, so the sums do not depend on the thread count.
        let len = xv.len();
        if len == 0 {
            return (Vec::new(), vec![0f32; 2 * c], rv.map(|_| Vec::new()));
        }
        let mut gx: Vec<f32> = Vec::with_capacity(len);
        let mut gres: Option<Vec<f32>> = rv.map(|_| Vec::with_capacity(len));
        let per_task = planes_per_task(hw);
        let mut gres_slabs = gres.as_mut().map(|gr| gr.spare_capacity_mut()[..len].chunks_mut(per_task * hw));
        let tasks: Vec<_> = slabs(&mut gx.spare_capacity_mut()[..len], hw, per_task)
            .into_iter()
            .map(|(p0, s)| (p0, s, gres_slabs.as_mut().and_then(Iterator::next)))
            .collect();
        let relu = self.relu;
        let moments: Vec<Vec<(f32, f32)>> = map_tasks(tasks, |(p0, gx_slab, mut gres_slab)| {
            let mut out = Vec::with_capacity(gx_slab.len() / hw);
            for (j, gxp) in gx_slab.chunks_exact_mut(hw).enumerate() {
                let p = p0 + j;
                let ch = p % c;
                let span = p * hw..(p + 1) * hw;
                let gres_p = gres_slab.as_deref_mut().map(|s| &mut s[j * hw..(j + 1) * hw]);
                let r = rv.map(|r| &r[span.clone()]);
                out.push(plane_grads(relu, &xv[span.clone()], r, &g[span], ssv[ch], ssv[c + ch], gxp, gres_p));
            }
            out
        });
        // SAFETY: the slabs cover the first `len` entries in whole planes, and `plane_grads`
        // writes every entry of its plane of `gx` and of the residual's gradient.
        unsafe {
            gx.set_len(len);
            if let Some(gr) = gres.as_mut() {
                gr.set_len(len);
            }
        }
        let (mut d_scale, mut d_shift) = (vec![0f64; c], vec![0f64; c]);
        for (p, (acc_s, acc_b)) in moments.into_iter().flatten().enumerate() {
            d_scale[p % c] += f64::from(acc_s);
            d_shift[p % c] += f64::from(acc_b);
        }
        let gss: Vec<f32> = d_scale.iter().chain(&d_shift).map(|&v| v as f32).collect();
        (gx, gss, gres)
    }
}

/// One plane's backward pass: `m`, the gradient through the ReLU (candle's: 1 where the input
/// is >= 0), into `gres` (the residual's gradient) when there is one and as `m * scale` into
/// `gx`; returns `(sum m x, sum m)`. One pass over the plane ([`moments_pass`]).
#[allow(clippy::too_many_arguments)]
fn plane_grads(
    relu: bool,
    xp: &[f32],
    rp: Option<&[f32]>,
    gp: &[f32],
    scale: f32,
    shift: f32,
    gx: &mut [MaybeUninit<f32>],
    gres: Option<&mut [MaybeUninit<f32>]>,
) -> (f32, f32) {
    let len = gx.len();
    assert!(xp.len() == len && gp.len() == len && rp.is_none_or(|r| r.len() == len));
    assert!(gres.as_ref().is_none_or(|r| r.len() == len));
    // one loop per case, without a branch on the options inside
    let gres = gres.unwrap_or(&mut []);
    match (relu, rp) {
        (true, Some(r)) => moments_pass::<RELU_RES>(xp, r, gp, scale, shift, gx, gres),
        (true, None) => moments_pass::<RELU>(xp, &[], gp, scale, shift, gx, gres),
        (false, _) => moments_pass::<IDENTITY>(xp, &[], gp, scale, shift, gx, gres),
    }
}

/// [`moments_pass`]'s `m`: the gradient where `x * scale + shift + residual >= 0`, zero elsewhere.
const RELU_RES: u8 = 0;
/// [`moments_pass`]'s `m`: the gradient where `x * scale + shift >= 0`, zero elsewhere.
const RELU: u8 = 1;
/// [`moments_pass`]'s `m`: the gradient itself (no ReLU).
const IDENTITY: u8 = 2;

/// Writes `m` (as `M` says, from `x`, the residual `r` and the gradient `g`) into `gres` unless
/// it is empty and `m * scale` into `gx`, and returns `(sum m x, sum m)`. The sums run in eight
/// interleaved lanes (entry `i` into lane `i % 8`, then the lanes in turn: a fixed order),
/// which the compiler vectorises; one running sum per plane was a chain of dependent additions,
/// 3.6% of the `small` training step. One pass reads each input once and writes each output
/// once (three passes, `m` written, copied and then scaled, were 6.2% of the `small` step on
/// 1 thread); the values and sums are those of the three passes.
#[inline(always)]
fn moments_pass<const M: u8>(
    x: &[f32],
    r: &[f32],
    g: &[f32],
    scale: f32,
    shift: f32,
    gx: &mut [MaybeUninit<f32>],
    gres: &mut [MaybeUninit<f32>],
) -> (f32, f32) {
    const LANES: usize = 8;
    let (len, with_res) = (gx.len(), !gres.is_empty());
    let m_at = |xi: f32, ri: f32, gi: f32| match M {
        RELU_RES if xi * scale + shift + ri < 0.0 => 0.0,
        RELU if xi * scale + shift < 0.0 => 0.0,
        _ => gi,
    };
    let (mut sx, mut s1) = ([0f32; LANES], [0f32; LANES]);
    let full = len - len % LANES;
    for i0 in (0..full).step_by(LANES) {
        let xs: &[f32; LANES] = x[i0..i0 + LANES].try_into().expect("eight lanes");
        let gs: &[f32; LANES] = g[i0..i0 + LANES].try_into().expect("eight lanes");
        let rs: &[f32; LANES] =
            if M == RELU_RES { r[i0..i0 + LANES].try_into().expect("eight lanes") } else { &[0.0; LANES] };
        let gxs: &mut [MaybeUninit<f32>; LANES] = (&mut gx[i0..i0 + LANES]).try_into().expect("eight lanes");
        let mut ms = [0f32; LANES];
        for k in 0..LANES {
            let m = m_at(xs[k], rs[k], gs[k]);
            sx[k] += m * xs[k];
            s1[k] += m;
            gxs[k].write(m * scale);
            ms[k] = m;
        }
        if with_res {
            for (d, &m) in gres[i0..i0 + LANES].iter_mut().zip(&ms) {
                d.write(m);
            }
        }
    }
    // the tail (the whole plane of a map smaller than 3x3) in lanes too
    for (k, i) in (full..len).enumerate() {
        let m = m_at(x[i], if M == RELU_RES { r[i] } else { 0.0 }, g[i]);
        sx[k] += m * x[i];
        s1[k] += m;
        gx[i].write(m * scale);
        if with_res {
            gres[i].write(m);
        }
    }
    (sx.iter().sum(), s1.iter().sum())
}

impl CustomOp2 for AffineAct {
    fn name(&self) -> &'static str {
        "virl-affine-act"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let name = CustomOp2::name(self);
        self.fwd(f32_slice(s1, l1, name)?, f32_slice(s2, l2, name)?, None, l1.shape())
    }

    fn bwd(
        &self,
        x: &Tensor,
        ss: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let (gx, gss, _) = self.bwd_all(x, ss, None, grad)?;
        Ok((Some(gx), Some(gss)))
    }
}

impl CustomOp3 for AffineAct {
    fn name(&self) -> &'static str {
        "virl-affine-add-act"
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
        let name = CustomOp3::name(self);
        self.fwd(f32_slice(s1, l1, name)?, f32_slice(s2, l2, name)?, Some(f32_slice(s3, l3, name)?), l1.shape())
    }

    fn bwd(
        &self,
        x: &Tensor,
        ss: &Tensor,
        residual: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (gx, gss, gr) = self.bwd_all(x, ss, Some(residual), grad)?;
        Ok((Some(gx), Some(gss), gr))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        (a - b).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap()
    }

    /// The fused op against the plain composition of candle ops (the non-CPU path), values
    /// and gradients of the input, the residual and the affine parameters, with exact zeros
    /// before the ReLU (whose gradient there is 1).
    #[test]
    fn fused_affine_residual_relu_matches_candle_ops_in_values_and_gradients() {
        let dev = &Device::Cpu;
        let (n, c, h, w) = (3, 4, 5, 6);
        let weight = Var::randn(1f32, 0.3, c, dev).unwrap();
        let bias = Var::from_vec(vec![0.0f32, 0.5, -0.3, 0.1], c, dev).unwrap();
        let mean = Tensor::from_vec(vec![0.0f32, 0.2, -0.1, 0.3], c, dev).unwrap();
        let var = Tensor::from_vec(vec![1.0f32, 0.5, 2.0, 0.8], c, dev).unwrap();
        let bn = FrozenBatchNorm2d {
            weight: weight.as_tensor().clone(),
            bias: bias.as_tensor().clone(),
            running_mean: mean,
            running_var: var,
            eps: FrozenBatchNorm2d::EPS,
        };
        // channel 0: mean 0 and bias 0, and zero inputs there: the pre-activation is exactly 0
        let mut xv: Vec<f32> =
            Tensor::randn(0f32, 1.0, (n, c, h, w), dev).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        for p in (0..n * c).filter(|p| p % c == 0) {
            xv[p * h * w..p * h * w + 7].fill(0.0);
        }
        let x = Var::from_vec(xv, (n, c, h, w), dev).unwrap();
        let mut rv: Vec<f32> =
            Tensor::randn(0f32, 1.0, (n, c, h, w), dev).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        for p in (0..n * c).filter(|p| p % c == 0) {
            rv[p * h * w..p * h * w + 7].fill(0.0);
        }
        let r = Var::from_vec(rv, (n, c, h, w), dev).unwrap();
        let g = Tensor::randn(0f32, 1.0, (n, c, h, w), dev).unwrap();
        for (residual, relu) in [(false, false), (false, true), (true, true), (true, false)] {
            let res = residual.then(|| r.as_tensor());
            let fused = bn.forward_act(x.as_tensor(), res, relu).unwrap();
            // the composition, as off the CPU
            let (scale, shift) = bn.scale_shift().unwrap();
            let mut plain = x
                .as_tensor()
                .broadcast_mul(&scale.reshape((1, c, 1, 1)).unwrap())
                .unwrap()
                .broadcast_add(&shift.reshape((1, c, 1, 1)).unwrap())
                .unwrap();
            if let Some(r) = res {
                plain = (plain + r).unwrap();
            }
            if relu {
                plain = plain.relu().unwrap();
            }
            // (a float's rounding, relative to the values' size: an absolute bound would fail on
            // the rare draw whose values reach 8, where one rounding step is 9.5e-7)
            let size = plain.abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap().max(1.0);
            assert!(max_diff(&fused, &plain) < 1e-6 * size, "values {residual} {relu}");
            let gf = (fused * &g).unwrap().sum_all().unwrap().backward().unwrap();
            let gp = (plain * &g).unwrap().sum_all().unwrap().backward().unwrap();
            let mut vars = vec![&x, &weight, &bias];
            if residual {
                vars.push(&r);
            }
            for v in vars {
                let (a, b) = (gf.get(v).unwrap(), gp.get(v).unwrap());
                let scale = b.abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap().max(1.0);
                assert!(max_diff(a, b) <= 1e-5 * scale, "gradient {residual} {relu}: {}", max_diff(a, b));
            }
        }
    }
}
