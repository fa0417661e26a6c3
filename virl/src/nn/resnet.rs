//! [`ResNet`]: torchvision's ResNet (BasicBlock variant) with frozen BatchNorm.
//!
//! Parameter names are exactly those of torchvision's `state_dict()`: `conv1.weight`,
//! `bn1.{weight,bias,running_mean,running_var}`, `layer1.0.conv1.weight`,
//! `layer2.0.downsample.0.weight`, `layer2.0.downsample.1.running_var`, ..., `fc.{weight,bias}`
//! (only when [`ResNetConfig::num_classes`] is set). A torchvision ResNet-18 saved with
//! `safetensors.torch.save_file(model.state_dict(), path)` therefore loads unchanged
//! (`num_batches_tracked` is ignored).
//!
//! ```
//! use candle_core::{DType, Device, Module, Tensor};
//! use candle_nn::VarBuilder;
//! use virl::{ResNet, ResNetConfig};
//!
//! let cfg = ResNetConfig { stem_width: 4, widths: vec![4, 8], blocks: vec![1, 1], num_classes: None };
//! let net = ResNet::new(&cfg, VarBuilder::zeros(DType::F32, &Device::Cpu)).unwrap();
//! let x = Tensor::zeros((2, 3, 32, 32), DType::F32, &Device::Cpu).unwrap();
//! assert_eq!(net.forward(&x).unwrap().dims(), &[2, 8]);
//! ```

use candle_core::{Module, Tensor, D};
use candle_nn::VarBuilder;

use serde::{Deserialize, Serialize};

use crate::error::{Result, VirlError};
use crate::nn::conv2d::with_values;
use crate::nn::conv_affine::conv_bn_act;
use crate::nn::linear::{self, Linear};
use crate::nn::parallel_tasks::{init_slab, map_tasks, planes_per_task, slabs};
use crate::nn::stem::stem_forward;
use crate::nn::Conv2d;
use crate::nn::FrozenBatchNorm2d;

/// A ResNet in torchvision's layout (`conv1`, `bn1`, `layer{1..}.{block}.conv1`, ...) built
/// from torchvision's `BasicBlock`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ResNetConfig {
    /// Output channels of the 7x7/2 stem convolution (torchvision: 64).
    pub stem_width: usize,
    /// Output channels of each stage (torchvision ResNet-18: 64, 128, 256, 512).
    pub widths: Vec<usize>,
    /// Basic blocks per stage (ResNet-18: 2, 2, 2, 2).
    pub blocks: Vec<usize>,
    /// Size of the final `fc` layer; `None` omits it and the network returns pooled features.
    pub num_classes: Option<usize>,
}

impl ResNetConfig {
    /// torchvision's ResNet-18 without its classifier.
    pub fn resnet18() -> Self {
        Self { stem_width: 64, widths: vec![64, 128, 256, 512], blocks: vec![2, 2, 2, 2], num_classes: None }
    }

    /// The same layout with one block per stage and the given widths (the CPU presets).
    pub fn narrow(stem_width: usize, widths: Vec<usize>) -> Self {
        let blocks = vec![1; widths.len()];
        Self { stem_width, widths, blocks, num_classes: None }
    }

    /// This network with a linear head of `outputs` features (torchvision's `fc`).
    pub fn with_head(mut self, outputs: usize) -> Self {
        self.num_classes = Some(outputs);
        self
    }

    /// Length of the feature vector the network returns (the last width, or `num_classes`).
    pub fn feature_dim(&self) -> usize {
        match self.num_classes {
            Some(n) => n,
            None => self.widths.last().copied().unwrap_or(self.stem_width),
        }
    }

    /// Checks widths and blocks.
    pub fn validate(&self) -> Result<()> {
        if self.widths.is_empty() || self.widths.len() != self.blocks.len() {
            return Err(VirlError::config(format!(
                "resnet: widths ({}) and blocks ({}) must be non-empty and of equal length",
                self.widths.len(),
                self.blocks.len()
            )));
        }
        if self.stem_width == 0 || self.widths.contains(&0) || self.blocks.contains(&0) {
            return Err(VirlError::config("resnet: widths and blocks must be positive"));
        }
        if self.num_classes == Some(0) {
            return Err(VirlError::config("resnet: num_classes must be positive"));
        }
        Ok(())
    }
}

fn conv(c_in: usize, c_out: usize, k: usize, stride: usize, vb: VarBuilder) -> Result<Conv2d> {
    Conv2d::new(c_in, c_out, k, stride, k / 2, false, vb)
}

/// torchvision's `BasicBlock`: two 3x3 convolutions and a residual, with an optional
/// 1x1 strided `downsample` (keys `downsample.0`, `downsample.1`).
#[derive(Debug, Clone)]
pub(crate) struct BasicBlock {
    pub(crate) conv1: Conv2d,
    pub(crate) bn1: FrozenBatchNorm2d,
    pub(crate) conv2: Conv2d,
    pub(crate) bn2: FrozenBatchNorm2d,
    pub(crate) downsample: Option<(Conv2d, FrozenBatchNorm2d)>,
}

impl BasicBlock {
    fn new(c_in: usize, c_out: usize, stride: usize, vb: VarBuilder) -> Result<Self> {
        let downsample = if stride != 1 || c_in != c_out {
            let vbd = vb.pp("downsample");
            let conv = conv(c_in, c_out, 1, stride, vbd.pp("0"))?;
            Some((conv, FrozenBatchNorm2d::new(c_out, vbd.pp("1"))?))
        } else {
            None
        };
        Ok(Self {
            conv1: conv(c_in, c_out, 3, stride, vb.pp("conv1"))?,
            bn1: FrozenBatchNorm2d::new(c_out, vb.pp("bn1"))?,
            conv2: conv(c_out, c_out, 3, 1, vb.pp("conv2"))?,
            bn2: FrozenBatchNorm2d::new(c_out, vb.pp("bn2"))?,
            downsample,
        })
    }
}

impl Module for BasicBlock {
    fn forward(&self, xs: &Tensor) -> candle_core::Result<Tensor> {
        let out = conv_bn_act(&self.conv1, &self.bn1, xs, true)?;
        let identity = match &self.downsample {
            Some((conv, bn)) => conv_bn_act(conv, bn, xs, false)?,
            None => xs.clone(),
        };
        // relu(bn2(conv2(out)) + identity), fused
        self.bn2.forward_act(&self.conv2.forward(&out)?, Some(&identity), true)
    }
}

/// torch's `MaxPool2d(3, 2, 1)` on the CPU: forward and backward in plain loops. The gradient
/// of each output goes to the first maximum of its window in row-major order, as in torch.
/// The forward pass of an input that tracks gradients keeps each output's argmax (as torch's
/// `max_pool2d_with_indices` does), so the backward pass is one scatter instead of a second
/// search of every window.
struct MaxPool3x3S2P1 {
    /// `Some` when the forward pass should keep the argmax for the backward pass.
    argmax: Option<std::sync::Mutex<Vec<u32>>>,
}

/// Output size of the pool along one side.
pub(crate) fn pool_out(size: usize) -> usize {
    size.div_ceil(2)
}

/// Writes every output of a contiguous `(n, c, h, w)` input into `out` (`n*c*oh*ow`) and,
/// when given, the input index of its window's first maximum (row-major; a NaN wins, the
/// last one when several) into `argmax`. A plane without NaN takes [`pool_plane_separable`],
/// the others [`pool_plane_search`]; both give the same values and indices.
pub(crate) fn pool_argmax(x: &[f32], n_c: usize, h: usize, w: usize, out: &mut [f32], argmax: Option<&mut [u32]>) {
    let (oh, ow) = (pool_out(h), pool_out(w));
    if n_c * h * w == 0 {
        return;
    }
    let per_task = planes_per_task(h * w);
    // groups of planes in parallel when there are threads (each plane on its own: the same
    // values and indices on any thread count)
    let mut ams = argmax.map(|am| am[..n_c * oh * ow].chunks_mut(per_task * oh * ow));
    let tasks: Vec<_> = slabs(&mut out[..n_c * oh * ow], oh * ow, per_task)
        .into_iter()
        .map(|(p0, o)| (p0, o, ams.as_mut().and_then(Iterator::next)))
        .collect();
    map_tasks(tasks, |(p0, out, mut argmax)| {
        let mut rows_max = Vec::new();
        for (j, out_p) in out.chunks_exact_mut(oh * ow).enumerate() {
            let base = (p0 + j) * h * w;
            let xp = &x[base..base + h * w];
            let am = argmax.as_deref_mut().map(|am| &mut am[j * oh * ow..(j + 1) * oh * ow]);
            if xp.iter().fold(false, |any, v| any | v.is_nan()) {
                pool_plane_search(xp, h, w, out_p, am, base);
            } else {
                pool_plane_separable(xp, h, w, out_p, am, base, &mut rows_max);
            }
        }
    });
}

/// The larger of `a` and `b`, `a` when they are equal (one `maxss`, no branch): the window's
/// first maximum keeps its place as it does in [`pool_plane_search`].
#[inline(always)]
fn first_max(a: f32, b: f32) -> f32 {
    if b > a {
        b
    } else {
        a
    }
}

/// One plane `(h, w)` window by window in row-major order: `v > best || v.is_nan()`, torch's
/// rule (and its handling of NaN).
fn pool_plane_search(xp: &[f32], h: usize, w: usize, out: &mut [f32], mut argmax: Option<&mut [u32]>, base: usize) {
    let (oh, ow) = (pool_out(h), pool_out(w));
    for oy in 0..oh {
        let (r_lo, r_hi) = ((2 * oy).saturating_sub(1), (2 * oy + 2).min(h));
        for ox in 0..ow {
            let (c_lo, c_hi) = ((2 * ox).saturating_sub(1), (2 * ox + 2).min(w));
            let (mut bi, mut bv) = (r_lo * w + c_lo, f32::NEG_INFINITY);
            for r in r_lo..r_hi {
                for (j, &v) in xp[r * w + c_lo..r * w + c_hi].iter().enumerate() {
                    if v > bv || v.is_nan() {
                        (bi, bv) = (r * w + c_lo + j, v);
                    }
                }
            }
            out[oy * ow + ox] = bv;
            if let Some(am) = argmax.as_deref_mut() {
                am[oy * ow + ox] = (base + bi) as u32;
            }
        }
    }
}

/// One NaN-free plane in two passes of [`first_max`]: each input row's maximum over the
/// three columns of every window (`rows_max`, `(h, ow)`), then over a window's three rows,
/// which runs along whole output rows (vectorised). The value is the window's first maximum
/// in row-major order. Its index, when asked for, rides along: each row's first maximum
/// column from the first pass, then the first row (a later row only when strictly greater)
/// from the second, which is the window's first entry equal to the maximum. A window search
/// per output with a branch per entry (ties everywhere after a ReLU) was 6% of the `small`
/// training step; a second search for the index after the values, 4.8% on 1 thread.
fn pool_plane_separable(
    xp: &[f32],
    h: usize,
    w: usize,
    out: &mut [f32],
    mut argmax: Option<&mut [u32]>,
    base: usize,
    rows_max: &mut Vec<(f32, u32)>,
) {
    let (oh, ow) = (pool_out(h), pool_out(w));
    rows_max.clear();
    // the larger of two (value, index) pairs, the first on a tie (as `first_max`)
    let first = |a: (f32, u32), b: (f32, u32)| if b.0 > a.0 { b } else { a };
    for (r, row) in xp.chunks_exact(w).enumerate() {
        let at = |c: usize| (row[c], (base + r * w + c) as u32);
        // window 0: columns 0..min(2, w); window ox >= 1: 2ox-1, 2ox and 2ox+1 when < w
        rows_max.push(if w > 1 { first(at(0), at(1)) } else { at(0) });
        for ox in 1..ow {
            let m = first(at(2 * ox - 1), at(2 * ox));
            rows_max.push(if 2 * ox + 1 < w { first(m, at(2 * ox + 1)) } else { m });
        }
    }
    for oy in 0..oh {
        let (r_lo, r_hi) = ((2 * oy).saturating_sub(1), (2 * oy + 2).min(h));
        let o = &mut out[oy * ow..(oy + 1) * ow];
        match argmax.as_deref_mut() {
            None => {
                for (ov, &(rv, _)) in o.iter_mut().zip(&rows_max[r_lo * ow..(r_lo + 1) * ow]) {
                    *ov = rv;
                }
                for r in r_lo + 1..r_hi {
                    for (ov, &(rv, _)) in o.iter_mut().zip(&rows_max[r * ow..(r + 1) * ow]) {
                        *ov = first_max(*ov, rv);
                    }
                }
            }
            Some(am) => {
                let a = &mut am[oy * ow..(oy + 1) * ow];
                for ((ov, av), &(rv, ri)) in o.iter_mut().zip(a.iter_mut()).zip(&rows_max[r_lo * ow..(r_lo + 1) * ow]) {
                    (*ov, *av) = (rv, ri);
                }
                for r in r_lo + 1..r_hi {
                    for ((ov, av), &rm) in o.iter_mut().zip(a.iter_mut()).zip(&rows_max[r * ow..(r + 1) * ow]) {
                        (*ov, *av) = first((*ov, *av), rm);
                    }
                }
            }
        }
    }
}

impl candle_core::CustomOp1 for MaxPool3x3S2P1 {
    fn name(&self) -> &'static str {
        "virl-max-pool-3x3-s2-p1"
    }

    fn cpu_fwd(
        &self,
        storage: &candle_core::CpuStorage,
        layout: &candle_core::Layout,
    ) -> candle_core::Result<(candle_core::CpuStorage, candle_core::Shape)> {
        let candle_core::CpuStorage::F32(v) = storage else {
            candle_core::bail!("max pool: f32 only");
        };
        let Some((a, b)) = layout.contiguous_offsets() else {
            candle_core::bail!("max pool: contiguous input only");
        };
        let (n, c, h, w) = layout.shape().dims4()?;
        let len = n * c * pool_out(h) * pool_out(w);
        let mut out = vec![0f32; len];
        let mut argmax = self.argmax.as_ref().map(|_| vec![0u32; len]);
        pool_argmax(&v[a..b], n * c, h, w, &mut out, argmax.as_deref_mut());
        if let (Some(kept), Some(argmax)) = (&self.argmax, argmax) {
            *kept.lock().map_err(|_| candle_core::Error::Msg("max pool: poisoned argmax".into()))? = argmax;
        }
        let shape = candle_core::Shape::from((n, c, pool_out(h), pool_out(w)));
        Ok((candle_core::CpuStorage::F32(out), shape))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad: &Tensor) -> candle_core::Result<Option<Tensor>> {
        let (n, c, h, w) = arg.dims4()?;
        let out_len = n * c * pool_out(h) * pool_out(w);
        let kept = self.argmax.as_ref().and_then(|m| m.lock().ok());
        let searched: Vec<u32>;
        let argmax: &[u32] = match kept.as_deref().filter(|am| am.len() == out_len) {
            Some(am) => am,
            // no argmax kept (a forward pass that tracked no gradient): search the windows again
            None => {
                let mut am = vec![0u32; out_len];
                with_values(arg, |x| pool_argmax(x, n * c, h, w, &mut vec![0f32; out_len], Some(&mut am)))?;
                searched = am;
                &searched
            }
        };
        let gx = with_values(grad, |g| pool_scatter(argmax, g, n * c, h, w))?;
        Ok(Some(Tensor::from_vec(gx, (n, c, h, w), arg.device())?))
    }
}

/// The pool's input gradient `(n_c, h, w)`: each output's gradient `g` added at its window's
/// first maximum `argmax` (torch's rule). Each plane's outputs scatter into that plane, groups
/// of planes in parallel.
pub(crate) fn pool_scatter(argmax: &[u32], g: &[f32], n_c: usize, h: usize, w: usize) -> Vec<f32> {
    let (hw, ohw) = (h * w, pool_out(h) * pool_out(w));
    // each task zeroes its own planes (a zeroed allocation was one serial memset of the whole
    // map: the stem's is 10 MB at the `small` preset)
    let mut gx = Vec::with_capacity(n_c * hw);
    map_tasks(slabs(&mut gx.spare_capacity_mut()[..n_c * hw], hw, planes_per_task(hw)), |(p0, slab)| {
        let outs = p0 * ohw..(p0 * ohw + slab.len() / hw * ohw);
        let slab = init_slab(slab, hw, |_| 0.0);
        for (&i, &gv) in argmax[outs.clone()].iter().zip(&g[outs]) {
            slab[i as usize - p0 * hw] += gv;
        }
    });
    // SAFETY: the slabs cover the first `n_c * hw` entries, each zeroed whole by its task.
    unsafe { gx.set_len(n_c * hw) };
    gx
}

/// Max pooling with a 3x3 window, stride 2 and padding 1 (torch's `MaxPool2d(3, 2, 1)`).
///
/// candle 0.11 has no backward for a pool whose kernel differs from its stride, and its
/// 2x2/2 backward scales the gradient by the window's coverage (1/4 for a unique maximum), so
/// four shifted 2x2/2 pools give the right values but gradients 4x too small. On the CPU
/// (f32) this is a custom op with torch's backward (all of a window's gradient to its first
/// maximum); elsewhere the elementwise maximum of the nine stride-2 shifted views of the
/// padded input, differentiated by candle (ties split the gradient evenly).
pub(crate) fn max_pool_3x3_s2_p1(xs: &Tensor) -> candle_core::Result<Tensor> {
    // u32 argmax indices: inputs of fewer than 2^32 values (16 GiB of f32)
    if xs.device().is_cpu() && xs.dtype() == candle_core::DType::F32 && xs.elem_count() <= u32::MAX as usize {
        let argmax = xs.track_op().then(|| std::sync::Mutex::new(Vec::new()));
        xs.contiguous()?.apply_op1(MaxPool3x3S2P1 { argmax })
    } else {
        max_pool_by_views(xs)
    }
}

/// The device-independent form of [`max_pool_3x3_s2_p1`].
fn max_pool_by_views(xs: &Tensor) -> candle_core::Result<Tensor> {
    // (n, c, h, w)
    let (n, c, h, w) = xs.dims4()?;
    let (out_h, out_w) = (pool_out(h), pool_out(w));
    // Pad with -inf: one row/column before, enough after for 2 * out + 2 rows/columns.
    let (hp, wp) = (2 * out_h + 2, 2 * out_w + 2);
    let neg = |hh: usize, ww: usize| Tensor::full(f32::NEG_INFINITY, (n, c, hh, ww), xs.device())?.to_dtype(xs.dtype());
    let xs = Tensor::cat(&[&neg(1, w)?, xs, &neg(hp - h - 1, w)?], 2)?;
    let xs = Tensor::cat(&[&neg(hp, 1)?, &xs, &neg(hp, wp - w - 1)?], 3)?;
    let mut out: Option<Tensor> = None;
    for dy in 0..3 {
        // (n, c, out_h, wp): padded rows dy, dy + 2, ...
        let rows = xs.narrow(2, dy, 2 * out_h)?.reshape((n, c, out_h, 2, wp))?.narrow(3, 0, 1)?.squeeze(3)?;
        for dx in 0..3 {
            // (n, c, out_h, out_w): padded columns dx, dx + 2, ...
            let view = rows.narrow(3, dx, 2 * out_w)?.reshape((n, c, out_h, out_w, 2))?.narrow(4, 0, 1)?.squeeze(4)?;
            out = Some(match out {
                None => view,
                Some(acc) => acc.maximum(&view)?,
            });
        }
    }
    out.ok_or_else(|| candle_core::Error::Msg("unreachable: empty pool".into()))
}

/// A ResNet of basic blocks (two 3x3 convolutions and a residual) in torchvision's layout, BatchNorm frozen (eval mode).
///
/// Input `(n, 3, h, w)` (XIRL feeds pixels scaled to `[0, 1]`, no mean/std); output
/// `(n, feature_dim)`: global-average-pooled features, or `fc` logits when configured.
#[derive(Debug, Clone)]
pub struct ResNet {
    pub(crate) conv1: Conv2d,
    pub(crate) bn1: FrozenBatchNorm2d,
    pub(crate) layers: Vec<Vec<BasicBlock>>,
    pub(crate) fc: Option<Linear>,
}

impl ResNet {
    /// Builds the network, parameters under `vb` with torchvision's names.
    pub fn new(cfg: &ResNetConfig, vb: VarBuilder) -> Result<Self> {
        cfg.validate()?;
        let conv1 = conv(3, cfg.stem_width, 7, 2, vb.pp("conv1"))?;
        let bn1 = FrozenBatchNorm2d::new(cfg.stem_width, vb.pp("bn1"))?;
        let mut c_in = cfg.stem_width;
        let mut layers = Vec::with_capacity(cfg.widths.len());
        for (i, (&width, &blocks)) in cfg.widths.iter().zip(&cfg.blocks).enumerate() {
            let vbl = vb.pp(format!("layer{}", i + 1));
            let stride = if i == 0 { 1 } else { 2 };
            let mut layer = Vec::with_capacity(blocks);
            for b in 0..blocks {
                let s = if b == 0 { stride } else { 1 };
                layer.push(BasicBlock::new(c_in, width, s, vbl.pp(b))?);
                c_in = width;
            }
            layers.push(layer);
        }
        let fc = match cfg.num_classes {
            Some(n) => Some(linear::linear(c_in, n, vb.pp("fc"))?),
            None => None,
        };
        Ok(Self { conv1, bn1, layers, fc })
    }

    /// The stem: `(n, 3, h, w)` -> conv 7x7/2, BN, ReLU -> `(n, c0, h/2, w/2)` -> max pool 3x3/2
    /// -> `(n, c0, h/4, w/4)` (sizes rounded up).
    fn stem(&self, xs: &Tensor) -> candle_core::Result<Tensor> {
        stem_forward(&self.conv1, &self.bn1, xs)
    }

    /// Global average pool and optional `fc` of the last stage's output: `(n, c, h', w')` ->
    /// `(n, feature_dim)`. `head(forward_stages(x).last())` equals `forward(x)`.
    pub fn head(&self, last_stage: &Tensor) -> Result<Tensor> {
        // (n, c, h', w') -> (n, c)
        let xs = last_stage.mean(D::Minus1)?.mean(D::Minus1)?;
        Ok(match &self.fc {
            Some(fc) => fc.forward(&xs)?,
            None => xs,
        })
    }

    /// The intermediate feature maps, for decoders with skip connections: element 0 is the stem
    /// output (after the max pool) `(n, stem_width, h/4, w/4)`, element `k >= 1` is stage `k`'s
    /// output (torchvision's `layer{k}`) `(n, widths[k-1], h/2^(k+1), w/2^(k+1))` (each stride-2
    /// stage rounds up: 112 px gives 28, 28, 14, 7, 4 for ResNet-18). `forward` is
    /// [`ResNet::head`] of the last element.
    pub fn forward_stages(&self, xs: &Tensor) -> Result<Vec<Tensor>> {
        let mut out = Vec::with_capacity(self.layers.len() + 1);
        let mut xs = self.stem(xs)?;
        out.push(xs.clone());
        for layer in &self.layers {
            for block in layer {
                xs = block.forward(&xs)?;
            }
            out.push(xs.clone());
        }
        Ok(out)
    }
}

impl Module for ResNet {
    fn forward(&self, xs: &Tensor) -> candle_core::Result<Tensor> {
        // (n, 3, h, w) -> (n, c0, h/4, w/4)
        let mut xs = self.stem(xs)?;
        for layer in &self.layers {
            for block in layer {
                xs = block.forward(&xs)?;
            }
        }
        // (n, c, h', w') -> (n, c)
        let xs = xs.mean(D::Minus1)?.mean(D::Minus1)?;
        match &self.fc {
            Some(fc) => fc.forward(&xs),
            None => Ok(xs),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device, Var};

    /// Reference: the 3x3 window maximum computed pixel by pixel, torch's semantics.
    fn naive_pool(x: &[f32], h: usize, w: usize) -> Vec<f32> {
        let (oh, ow) = ((h - 1) / 2 + 1, (w - 1) / 2 + 1);
        let mut out = vec![f32::NEG_INFINITY; oh * ow];
        for oy in 0..oh {
            for ox in 0..ow {
                for ky in 0..3 {
                    for kx in 0..3 {
                        let (iy, ix) = ((2 * oy + ky) as isize - 1, (2 * ox + kx) as isize - 1);
                        if iy >= 0 && ix >= 0 && (iy as usize) < h && (ix as usize) < w {
                            let v = x[iy as usize * w + ix as usize];
                            out[oy * ow + ox] = out[oy * ow + ox].max(v);
                        }
                    }
                }
            }
        }
        out
    }

    #[test]
    fn stem_pool_matches_a_naive_3x3_stride_2_pool_for_even_and_odd_sizes() {
        for (h, w) in [(8, 8), (7, 9), (5, 6), (1, 1), (2, 3)] {
            let data: Vec<f32> = (0..h * w).map(|i| ((i * 37 % 23) as f32) - 11.0).collect();
            let x = Tensor::from_vec(data.clone(), (1, 1, h, w), &Device::Cpu).unwrap();
            for got in [max_pool_3x3_s2_p1(&x).unwrap(), max_pool_by_views(&x).unwrap()] {
                let (oh, ow) = ((h - 1) / 2 + 1, (w - 1) / 2 + 1);
                assert_eq!(got.dims(), &[1, 1, oh, ow], "{h}x{w}");
                let got = got.flatten_all().unwrap().to_vec1::<f32>().unwrap();
                assert_eq!(got, naive_pool(&data, h, w), "{h}x{w}");
            }
        }
    }

    #[test]
    fn gradient_flows_through_the_stem_pool_to_each_window_max_and_accumulates() {
        // 4x4 input with distinct values: every output's gradient lands on its window's argmax.
        let data: Vec<f32> = vec![
            1., 9., 2., 3., //
            4., 5., 6., 7., //
            8., 0., 10., 11., //
            12., 13., 14., 15.,
        ];
        let x = Var::from_vec(data, (1, 1, 4, 4), &Device::Cpu).unwrap();
        for pool in [max_pool_3x3_s2_p1, max_pool_by_views] {
            let y = pool(x.as_tensor()).unwrap();
            // windows (rows, cols) (-1..1, -1..1) -> 9, (-1..1, 1..3) -> 9 again, (1..3, -1..1) -> 13,
            // (1..3, 1..3) -> 15
            assert_eq!(y.flatten_all().unwrap().to_vec1::<f32>().unwrap(), vec![9., 9., 13., 15.]);
            let grads = y.sum_all().unwrap().backward().unwrap();
            let g = grads.get(&x).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
            // the 9 wins two windows, so its gradient accumulates to 2
            let mut want = vec![0f32; 16];
            want[1] = 2.0;
            want[13] = 1.0;
            want[15] = 1.0;
            assert_eq!(g, want);
        }
    }

    #[test]
    fn separable_pool_gives_the_window_search_values_and_indices_to_the_bit() {
        // values from a small set (ties everywhere, both zeros, -inf) over odd and even sizes
        let set = [0.0f32, -0.0, 1.0, 2.0, f32::NEG_INFINITY, -3.0];
        let mut state = 12345u64;
        for (h, w) in [(1, 1), (1, 4), (3, 1), (2, 2), (5, 7), (8, 8), (9, 6), (16, 16), (32, 33)] {
            for _ in 0..20 {
                let xp: Vec<f32> = (0..h * w)
                    .map(|_| {
                        state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                        set[(state >> 33) as usize % set.len()]
                    })
                    .collect();
                let len = pool_out(h) * pool_out(w);
                let (mut v1, mut v2) = (vec![9f32; len], vec![9f32; len]);
                let (mut i1, mut i2) = (vec![0u32; len], vec![0u32; len]);
                pool_plane_search(&xp, h, w, &mut v1, Some(&mut i1), 7);
                pool_plane_separable(&xp, h, w, &mut v2, Some(&mut i2), 7, &mut Vec::new());
                let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&v1), bits(&v2), "{h}x{w} {xp:?}");
                assert_eq!(i1, i2, "{h}x{w} {xp:?}");
            }
        }
    }

    #[test]
    fn a_nan_wins_its_window_as_in_torch() {
        // the NaN plane takes the window search: NaN out, its index; the other plane is plain
        let mut data = vec![1f32; 2 * 16];
        data[5] = f32::NAN;
        data[16 + 10] = 4.0;
        let x = Var::from_vec(data, (1, 2, 4, 4), &Device::Cpu).unwrap();
        let y = max_pool_3x3_s2_p1(x.as_tensor()).unwrap();
        let v = y.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        // windows of (1, 1): all four reach row 1, column 1
        assert!(v[..4].iter().all(|v| v.is_nan()), "{v:?}");
        assert_eq!(&v[4..], &[1.0, 1.0, 1.0, 4.0]);
        let g = y.sum_all().unwrap().backward().unwrap();
        let g = g.get(&x).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert_eq!(g[5], 4.0);
        assert_eq!(g[16 + 10], 1.0);
        assert_eq!(g.iter().sum::<f32>(), 8.0);
    }

    #[test]
    fn tied_maxima_get_the_whole_gradient_once_like_torch() {
        // all-zero input (a ReLU output): torch sends each window's gradient to its first
        // element; the custom op must do the same, and the gradient must sum to the outputs
        let x = Var::zeros((1, 1, 4, 4), DType::F32, &Device::Cpu).unwrap();
        let y = max_pool_3x3_s2_p1(x.as_tensor()).unwrap();
        let g = y.sum_all().unwrap().backward().unwrap();
        let g = g.get(&x).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        // windows start at (0,0), (0,1), (1,0), (1,1)
        let mut want = vec![0f32; 16];
        want[0] = 1.0;
        want[1] = 1.0;
        want[4] = 1.0;
        want[5] = 1.0;
        assert_eq!(g, want);
    }

    #[test]
    fn gradient_reaches_the_stem_conv_through_the_whole_network() {
        let cfg = ResNetConfig { stem_width: 4, widths: vec![4, 8], blocks: vec![1, 1], num_classes: Some(3) };
        let varmap = candle_nn::VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let net = ResNet::new(&cfg, vb).unwrap();
        let x = Tensor::rand(0f32, 1f32, (2, 3, 16, 16), &Device::Cpu).unwrap();
        let loss = net.forward(&x).unwrap().sqr().unwrap().sum_all().unwrap();
        let grads = loss.backward().unwrap();
        let data = varmap.data().lock().unwrap();
        let conv1 = data.get("conv1.weight").unwrap();
        let g = grads.get(conv1).expect("conv1 gets a gradient");
        assert!(g.abs().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap() > 0.0);
        // frozen statistics get none
        assert!(grads.get(data.get("bn1.running_mean").unwrap()).is_none());
        assert!(grads.get(data.get("bn1.running_var").unwrap()).is_none());
        assert!(grads.get(data.get("bn1.weight").unwrap()).is_some());
    }

    #[test]
    fn an_empty_batch_goes_through_forward_and_backward() {
        let cfg = ResNetConfig { stem_width: 4, widths: vec![4, 8], blocks: vec![1, 1], num_classes: Some(3) };
        let varmap = candle_nn::VarMap::new();
        let net = ResNet::new(&cfg, VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu)).unwrap();
        let x = Var::zeros((0, 3, 32, 32), DType::F32, &Device::Cpu).unwrap();
        let out = net.forward(x.as_tensor()).unwrap();
        assert_eq!(out.dims(), &[0, 3]);
        let grads = out.sum_all().unwrap().backward().unwrap();
        let data = varmap.data().lock().unwrap();
        let g = grads.get(data.get("layer1.0.conv1.weight").unwrap()).unwrap();
        assert_eq!(g.abs().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap(), 0.0);
    }

    #[test]
    fn a_training_step_gives_the_same_bits_on_any_thread_count() {
        // masked images (the stem's windowed path), several tasks in every pass: pool and
        // affine planes in two groups, the first stage's convolutions in chunks of three images
        let cfg = ResNetConfig { stem_width: 4, widths: vec![4, 8], blocks: vec![1, 1], num_classes: Some(3) };
        let varmap = candle_nn::VarMap::new();
        let net = ResNet::new(&cfg, VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu)).unwrap();
        let (n, size) = (12, 64);
        let mut data = Tensor::rand(0f32, 1f32, (n, 3, size, size), &Device::Cpu)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        for (i, v) in data.iter_mut().enumerate() {
            let (img, y, x) = (i / (3 * size * size), (i / size) % size, i % size);
            let (y0, x0) = (3 * img, 50 - 2 * img);
            if !(y0..y0 + 12).contains(&y) || !(x0..x0 + 9).contains(&x) {
                *v = 0.0;
            }
        }
        let x = Tensor::from_vec(data, (n, 3, size, size), &Device::Cpu).unwrap();
        let r = Tensor::rand(-1f32, 1f32, (n, 3), &Device::Cpu).unwrap();
        let vars = varmap.all_vars();
        let run = |threads: usize| -> Vec<Vec<u32>> {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                let out = net.forward(&x).unwrap();
                let grads = (&out * &r).unwrap().sum_all().unwrap().backward().unwrap();
                let bits = |t: &Tensor| {
                    t.flatten_all().unwrap().to_vec1::<f32>().unwrap().iter().map(|v| v.to_bits()).collect()
                };
                let mut got = vec![bits(&out)];
                got.extend(vars.iter().filter_map(|v| grads.get(v)).map(bits));
                got
            })
        };
        let one = run(1);
        assert!(one.len() > 10, "gradients of the trained parameters: {}", one.len() - 1);
        for threads in [2, 3] {
            assert!(run(threads) == one, "{threads} threads");
        }
    }

    #[test]
    fn head_of_the_last_stage_is_forward_and_stages_have_the_documented_shapes() {
        let cfg = ResNetConfig { stem_width: 4, widths: vec![4, 8, 12], blocks: vec![1, 1, 1], num_classes: Some(5) };
        let varmap = candle_nn::VarMap::new();
        let net = ResNet::new(&cfg, VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu)).unwrap();
        let x = Tensor::rand(0f32, 1f32, (2, 3, 36, 36), &Device::Cpu).unwrap();
        let stages = net.forward_stages(&x).unwrap();
        let dims: Vec<Vec<usize>> = stages.iter().map(|t| t.dims().to_vec()).collect();
        assert_eq!(dims, vec![vec![2, 4, 9, 9], vec![2, 4, 9, 9], vec![2, 8, 5, 5], vec![2, 12, 3, 3]]);
        let got = net.head(stages.last().unwrap()).unwrap();
        let want = net.forward(&x).unwrap();
        let err = (got - want).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
        assert_eq!(err, 0.0);
    }

    #[test]
    fn parameter_names_follow_torchvision() {
        let varmap = candle_nn::VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let mut cfg = ResNetConfig::resnet18();
        cfg.num_classes = Some(1000);
        ResNet::new(&cfg, vb).unwrap();
        let data = varmap.data().lock().unwrap();
        // torchvision's resnet18 state_dict has 122 tensors with 20 num_batches_tracked.
        assert_eq!(data.len(), 102);
        for key in [
            "conv1.weight",
            "bn1.running_var",
            "layer1.0.conv1.weight",
            "layer1.1.bn2.bias",
            "layer2.0.downsample.0.weight",
            "layer4.0.downsample.1.running_mean",
            "layer4.1.conv2.weight",
            "fc.weight",
            "fc.bias",
        ] {
            assert!(data.contains_key(key), "{key}");
        }
        assert!(!data.contains_key("layer1.0.downsample.0.weight"));
        assert_eq!(data["layer3.0.conv1.weight"].dims(), &[256, 128, 3, 3]);
    }
}
