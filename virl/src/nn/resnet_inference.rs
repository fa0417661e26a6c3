//! [`ResNetInference`]: a [`ResNet`]'s forward pass for inference on the CPU, BatchNorm folded
//! into the convolutions, computing only the part of each feature map that a masked image can
//! change.
//!
//! A VIRL node image is the frame with everything outside one object's box set to zero. In a
//! convolutional network an output position depends only on the input pixels in its receptive
//! field (zero padding at the frame edge is a function of the position alone), so wherever that
//! field misses the non-zero pixels, the output equals the output of an all-zero image at the
//! same position. The engine therefore computes the *background* maps once per input size (the
//! whole network on one zero image: per-channel constants in the interior, other values near
//! the frame edge where padding meets the constant) and, for every node and layer, only the
//! *window* of positions whose receptive field reaches the image's non-zero bounding box:
//!
//! ```text
//! window_out = { y : s*y - p + k - 1 >= lo  and  s*y - p <= hi - 1 }   (per side, clamped)
//! map_out    = background_out outside window_out, conv(map_in) inside it
//! ```
//!
//! Inside the window the convolution reads the node's dense input map (its own window values,
//! the background elsewhere), so the result is the plain forward pass, not an approximation; a
//! residual block's window is the union of its branches' windows, and the global average pool
//! reads the dense last map. The stem's 7x7/2 window of a small debris box covers a few percent
//! of its 32x32 map; deep stages, whose windows cover the map, are computed densely.
//!
//! Each convolution is one im2col over all nodes' windows and one matrix product (the `gemm`
//! crate candle uses) with the folded kernel `W * scale` and bias `shift`
//! (`FrozenBatchNorm2d::scale_shift`), bias, residual and ReLU fused into the write-back.
//! Nodes go through in chunks that bound the column buffer. Nothing here records autograd
//! state: the parameters are copied out of the tensors when the engine is built (rebuild it
//! after the parameters change).

use std::collections::HashMap;
use std::mem::MaybeUninit;
use std::sync::{Arc, Mutex};

use rayon::prelude::*;

use candle_core::Tensor;

use crate::error::{Result, VirlError};
use crate::nn::parallel_tasks::{product_threads, single_threaded};
use crate::nn::{Conv2d, FrozenBatchNorm2d, ResNet};

/// Rows `y0..y1` and columns `x0..x1` of a feature map (empty when either range is empty).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Window {
    pub(crate) y0: usize,
    pub(crate) y1: usize,
    pub(crate) x0: usize,
    pub(crate) x1: usize,
}

impl Window {
    const EMPTY: Self = Self { y0: 0, y1: 0, x0: 0, x1: 0 };

    fn full(h: usize, w: usize) -> Self {
        Self { y0: 0, y1: h, x0: 0, x1: w }
    }

    pub(crate) fn is_empty(&self) -> bool {
        self.y0 >= self.y1 || self.x0 >= self.x1
    }

    pub(crate) fn area(&self) -> usize {
        if self.is_empty() {
            0
        } else {
            (self.y1 - self.y0) * (self.x1 - self.x0)
        }
    }

    fn union(self, o: Self) -> Self {
        match (self.is_empty(), o.is_empty()) {
            (true, _) => o,
            (_, true) => self,
            _ => Self { y0: self.y0.min(o.y0), y1: self.y1.max(o.y1), x0: self.x0.min(o.x0), x1: self.x1.max(o.x1) },
        }
    }

    /// The outputs of a `k x k`, stride `s`, padding `p` sliding window (output map `oh x ow`)
    /// that read at least one input position inside `self`.
    pub(crate) fn through(self, k: usize, s: usize, p: usize, oh: usize, ow: usize) -> Self {
        if self.is_empty() {
            return Self::EMPTY;
        }
        // output y reads inputs s*y - p ..= s*y - p + k - 1
        let side = |lo: usize, hi: usize, out: usize| {
            let a = (lo + p + 1).saturating_sub(k).div_ceil(s);
            let b = ((hi - 1 + p) / s + 1).min(out);
            (a.min(b), b)
        };
        let (y0, y1) = side(self.y0, self.y1, oh);
        let (x0, x1) = side(self.x0, self.x1, ow);
        Self { y0, y1, x0, x1 }
    }
}

/// The bounding box of the non-zero values of one `(c, h, w)` image (empty when all are zero;
/// a NaN counts as non-zero).
pub(crate) fn nonzero_window(image: &[f32], c: usize, h: usize, w: usize) -> Window {
    let mut win = Window::EMPTY;
    for ch in 0..c {
        for y in 0..h {
            let row = &image[(ch * h + y) * w..(ch * h + y + 1) * w];
            let Some(first) = row.iter().position(|&v| v != 0.0) else { continue };
            let last = row.iter().rposition(|&v| v != 0.0).unwrap_or(first);
            win = win.union(Window { y0: y, y1: y + 1, x0: first, x1: last + 1 });
        }
    }
    win
}

/// How a folded kernel's rows are ordered: `(c, ky, kx)` for the stem, which reads the
/// channels-first node images, `(ky, kx, c)` for the blocks, which read channels-last maps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Rows {
    Chw,
    Hwc,
}

/// A convolution with its BatchNorm folded in: `weight_t (c*k*k, o)`, the transposed kernel
/// `W * scale` with rows in `rows` order, and `bias (o,)`.
#[derive(Debug, Clone)]
struct FoldedConv {
    c_in: usize,
    c_out: usize,
    k: usize,
    s: usize,
    p: usize,
    weight_t: Vec<f32>,
    bias: Vec<f32>,
}

impl FoldedConv {
    fn new(conv: &Conv2d, bn: &FrozenBatchNorm2d, rows: Rows) -> Result<Self> {
        let (o, c, k, k2) = conv.weight().dims4()?;
        if k != k2 {
            return Err(VirlError::config("resnet inference: square kernels only"));
        }
        let (s, p) = conv.stride_padding();
        let (scale, shift) = bn.scale_shift()?;
        let scale = scale.detach().to_vec1::<f32>()?;
        let mut bias = shift.detach().to_vec1::<f32>()?;
        if let Some(b) = conv.bias() {
            // bn(conv(x) + b) = conv(x) * scale + (b * scale + shift)
            for ((v, b), sc) in bias.iter_mut().zip(b.detach().to_vec1::<f32>()?).zip(&scale) {
                *v += b * sc;
            }
        }
        // (o, c, k, k)
        let weight = conv.weight().detach().flatten_all()?.to_vec1::<f32>()?;
        let mut weight_t = vec![0f32; o * c * k * k];
        for oc in 0..o {
            for ci in 0..c {
                for ky in 0..k {
                    for kx in 0..k {
                        let row = match rows {
                            Rows::Chw => (ci * k + ky) * k + kx,
                            Rows::Hwc => (ky * k + kx) * c + ci,
                        };
                        weight_t[row * o + oc] = weight[((oc * c + ci) * k + ky) * k + kx] * scale[oc];
                    }
                }
            }
        }
        Ok(Self { c_in: c, c_out: o, k, s, p, weight_t, bias })
    }

    fn out_hw(&self, h: usize, w: usize) -> (usize, usize) {
        ((h + 2 * self.p - self.k) / self.s + 1, (w + 2 * self.p - self.k) / self.s + 1)
    }

    fn window(&self, win: Window, oh: usize, ow: usize) -> Window {
        win.through(self.k, self.s, self.p, oh, ow)
    }

    /// Column entries per node when its window is the whole output map of an `h x w` input.
    fn full_cols(&self, h: usize, w: usize) -> usize {
        let (oh, ow) = self.out_hw(h, w);
        self.c_in * self.k * self.k * oh * ow
    }

    /// The output maps `(n, oh, ow, o)`: the background `bg (oh, ow, o)` (`None`: zeros, every
    /// window must then be the whole map), to be overwritten inside the windows.
    fn background_out(&self, n: usize, oh: usize, ow: usize, bg: Option<&[f32]>) -> Vec<f32> {
        let plane = oh * ow * self.c_out;
        match bg {
            Some(bg) => {
                let mut out = Vec::with_capacity(n * plane);
                for _ in 0..n {
                    out.extend_from_slice(bg);
                }
                out
            }
            None => vec![0f32; n * plane],
        }
    }

    /// Writes `act(prod + bias [+ residual])` into each node's window of `out` (channels
    /// last); `prod (total, o)` holds the windows' positions node after node, row-major.
    #[allow(clippy::too_many_arguments)]
    fn write_back(
        &self,
        prod: &[f32],
        windows: &[Window],
        out: &mut [f32],
        oh: usize,
        ow: usize,
        residual: Option<&Maps>,
        relu: bool,
    ) {
        let o = self.c_out;
        let mut r = 0;
        for (i, win) in windows.iter().enumerate() {
            for y in win.y0..win.y1 {
                for x in win.x0..win.x1 {
                    let at = ((i * oh + y) * ow + x) * o;
                    let src = &prod[r * o..(r + 1) * o];
                    let dst = &mut out[at..at + o];
                    match residual {
                        Some(res) => {
                            let rv = &res.data[at..at + o];
                            for (((d, v), b), q) in dst.iter_mut().zip(src).zip(&self.bias).zip(rv) {
                                let t = v + b + q;
                                *d = if relu { t.max(0.0) } else { t };
                            }
                        }
                        None => {
                            for ((d, v), b) in dst.iter_mut().zip(src).zip(&self.bias) {
                                let t = v + b;
                                *d = if relu { t.max(0.0) } else { t };
                            }
                        }
                    }
                    r += 1;
                }
            }
        }
    }

    /// The stem on channels-first images `(3, h, w)`: ReLU(conv) on each node's window, the
    /// background `bg` elsewhere; channels-last output.
    fn forward_images(&self, images: &[&[f32]], h: usize, w: usize, in_windows: &[Window], bg: Option<&[f32]>) -> Maps {
        let Self { c_in: c, c_out: o, k, s, p, .. } = *self;
        let n = images.len();
        let (oh, ow) = self.out_hw(h, w);
        let windows: Vec<Window> = in_windows.iter().map(|win| self.window(*win, oh, ow)).collect();
        let mut out = self.background_out(n, oh, ow, bg);
        let total: usize = windows.iter().map(Window::area).sum();
        if total > 0 {
            let kk = c * k * k;
            // cols_t (c*k*k, total): rows (c, ky, kx), the windows' positions node after node
            let mut cols_t = vec![0f32; kk * total];
            let mut off = 0;
            for (im, win) in images.iter().zip(&windows) {
                if win.is_empty() {
                    continue;
                }
                let ww = win.x1 - win.x0;
                for ci in 0..c {
                    let plane = &im[ci * h * w..(ci + 1) * h * w];
                    for ky in 0..k {
                        for kx in 0..k {
                            let row = (ci * k + ky) * k + kx;
                            // columns with 0 <= s*x + kx - p < w
                            let x_lo = win.x0.max(p.saturating_sub(kx).div_ceil(s));
                            let x_hi = if w + p > kx { win.x1.min((w + p - kx - 1) / s + 1) } else { 0 };
                            if x_lo >= x_hi {
                                continue;
                            }
                            let dst = &mut cols_t[row * total + off..row * total + off + win.area()];
                            for y in win.y0..win.y1 {
                                let Some(iy) = (s * y + ky).checked_sub(p).filter(|&v| v < h) else { continue };
                                let src = &plane[iy * w..(iy + 1) * w];
                                let at = (y - win.y0) * ww;
                                let d = &mut dst[at + x_lo - win.x0..at + x_hi - win.x0];
                                for (dv, sv) in d.iter_mut().zip(src[s * x_lo + kx - p..].iter().step_by(s)) {
                                    *dv = *sv;
                                }
                            }
                        }
                    }
                }
                off += win.area();
            }
            // (total, o) = cols_t^T @ weight_t
            let mut prod = vec![0f32; total * o];
            matmul(total, o, kk, (&cols_t, 1, total), (&self.weight_t, o, 1), &mut prod);
            drop(cols_t);
            self.write_back(&prod, &windows, &mut out, oh, ow, None, true);
        }
        Maps { n, c: o, h: oh, w: ow, data: out, windows }
    }

    /// `act(conv(x) + bias [+ residual])` on channels-last maps, on each node's window
    /// `out_windows[i]`, the background `bg (oh, ow, o)` elsewhere.
    fn forward(
        &self,
        x: &Maps,
        out_windows: &[Window],
        bg: Option<&[f32]>,
        residual: Option<&Maps>,
        relu: bool,
    ) -> Maps {
        let Self { c_in: c, c_out: o, k, s, p, .. } = *self;
        let (n, h, w) = (x.n, x.h, x.w);
        let (oh, ow) = self.out_hw(h, w);
        let mut out = self.background_out(n, oh, ow, bg);
        let total: usize = out_windows.iter().map(Window::area).sum();
        if total > 0 {
            let kk = k * k * c;
            // cols (total, k*k*c): one row per window position, (ky, kx, c) order; a kernel
            // row's in-bounds taps are one contiguous run of the channels-last input
            let mut cols = vec![0f32; total * kk];
            let mut r = 0;
            for (i, win) in out_windows.iter().enumerate() {
                for y in win.y0..win.y1 {
                    for xo in win.x0..win.x1 {
                        let row = &mut cols[r * kk..(r + 1) * kk];
                        r += 1;
                        // taps kx with 0 <= s*xo + kx - p < w
                        let base = s * xo;
                        let kx_lo = p.saturating_sub(base);
                        let kx_hi = if w + p > base { k.min(w + p - base) } else { 0 };
                        if kx_lo >= kx_hi {
                            continue;
                        }
                        let len = (kx_hi - kx_lo) * c;
                        for ky in 0..k {
                            let Some(iy) = (s * y + ky).checked_sub(p).filter(|&v| v < h) else { continue };
                            let src = ((i * h + iy) * w + base + kx_lo - p) * c;
                            let dst = (ky * k + kx_lo) * c;
                            row[dst..dst + len].copy_from_slice(&x.data[src..src + len]);
                        }
                    }
                }
            }
            // (total, o) = cols @ weight_t
            let mut prod = vec![0f32; total * o];
            matmul(total, o, kk, (&cols, kk, 1), (&self.weight_t, o, 1), &mut prod);
            drop(cols);
            self.write_back(&prod, out_windows, &mut out, oh, ow, residual, relu);
        }
        Maps { n, c: o, h: oh, w: ow, data: out, windows: out_windows.to_vec() }
    }
}

/// `c (m, n) = a (m, k) @ b (k, n)`, `c` row-major, `a` and `b` given as (values, row stride,
/// column stride); on candle's thread count. Through the `gemm` crate's AVX2 kernels, or on a
/// CPU with AVX-512F through `matmul_avx512` (products of at least 8 columns and 32K
/// multiply-adds), which sums as they do: the same bits.
pub(crate) fn matmul(
    m: usize,
    n: usize,
    k: usize,
    a: (&[f32], usize, usize),
    b: (&[f32], usize, usize),
    c: &mut [f32],
) {
    matmul_into(m, n, k, a, b, c, false);
}

/// The longest inner dimension handed to one `gemm` call.
///
/// `gemm` splits a product's inner dimension into blocks whose length it derives from the L1
/// cache that CPUID reports (at least 512: 512 on a 32 KiB 8-way L1, 1,024 on a 48 KiB 12-way
/// one), and each block's partial sums are added to the output in turn, so the same product
/// rounds differently on machines with different caches. [`matmul_into`] makes the split
/// itself, by the inner dimension alone, into blocks of at most this length, which `gemm` then
/// never splits again: the same bits on every machine (and the split `gemm` makes on a 32 KiB
/// 8-way L1, so results recorded on such machines stay as they were).
pub(crate) const MATMUL_K_BLOCK: usize = 512;

/// The blocks of an inner dimension `k` that [`matmul_into`] hands to `gemm`: `ceil(k / 512)`
/// blocks of equal length (the last shorter), as `(start, len)`.
pub(crate) fn matmul_k_blocks(k: usize) -> impl Iterator<Item = (usize, usize)> {
    let blocks = k.div_ceil(MATMUL_K_BLOCK).max(1);
    let len = k.div_ceil(blocks);
    (0..blocks).map(move |b| (b * len, len.min(k - b * len)))
}

/// [`matmul`], adding the product to `c` (`c += a @ b`) when `accumulate` is set.
pub(crate) fn matmul_into(
    m: usize,
    n: usize,
    k: usize,
    a: (&[f32], usize, usize),
    b: (&[f32], usize, usize),
    c: &mut [f32],
    accumulate: bool,
) {
    assert!(c.len() >= m * n, "matmul: buffers too small");
    // SAFETY: `c` holds `m * n` initialised entries and is borrowed mutably (no alias).
    unsafe { matmul_raw(m, n, k, a, b, c.as_mut_ptr(), accumulate) }
}

/// [`matmul`] into entries not yet initialised (an output allocated without zeroing), which it
/// writes whole; returns them initialised.
pub(crate) fn matmul_uninit<'c>(
    m: usize,
    n: usize,
    k: usize,
    a: (&[f32], usize, usize),
    b: (&[f32], usize, usize),
    c: &'c mut [MaybeUninit<f32>],
) -> &'c mut [f32] {
    assert!(c.len() >= m * n, "matmul: buffers too small");
    // SAFETY: `c` has room for `m * n` entries and is borrowed mutably; without accumulation
    // the first block of the inner dimension writes every one of them without reading any
    // (gemm reads its output only when told to), and later blocks read what it wrote.
    unsafe {
        matmul_raw(m, n, k, a, b, c.as_mut_ptr().cast::<f32>(), false);
        std::slice::from_raw_parts_mut(c.as_mut_ptr().cast::<f32>(), m * n)
    }
}

/// Whether [`matmul`] runs a product `(m, k) @ (k, n)` on the AVX-512 kernel here (which
/// copies its right operand into panels, whatever its strides) rather than through `gemm`.
pub(crate) fn matmul_on_avx512(m: usize, n: usize, k: usize) -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        super::matmul_avx512::available() && super::matmul_avx512::worth_it(m, n, k.min(MATMUL_K_BLOCK))
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (m, n, k);
        false
    }
}

/// The product of [`matmul_into`] written to `c` (row-major, `m * n` entries).
///
/// # Safety
/// `c` must be valid for writes of `m * n` entries, not alias `a` or `b`, and hold initialised
/// values when `accumulate` is set.
unsafe fn matmul_raw(
    m: usize,
    n: usize,
    k: usize,
    a: (&[f32], usize, usize),
    b: (&[f32], usize, usize),
    c: *mut f32,
    accumulate: bool,
) {
    let last = |rows: usize, cols: usize, rs: usize, cs: usize| (rows - 1) * rs + (cols - 1) * cs + 1;
    assert!(m > 0 && n > 0 && k > 0, "matmul: empty");
    assert!(a.0.len() >= last(m, k, a.1, a.2) && b.0.len() >= last(k, n, b.1, b.2), "matmul: buffers too small");
    let threads = product_threads();
    let parallelism = if threads > 1 { gemm::Parallelism::Rayon(threads) } else { gemm::Parallelism::None };
    #[cfg(target_arch = "x86_64")]
    let avx512 = matmul_on_avx512(m, n, k);
    for (k0, kb) in matmul_k_blocks(k) {
        let read_c = accumulate || k0 > 0;
        #[cfg(target_arch = "x86_64")]
        if avx512 {
            // SAFETY: as for `gemm` below (the same operands and output); AVX-512F is present.
            unsafe {
                super::matmul_avx512::block_product(
                    m,
                    n,
                    kb,
                    (a.0.as_ptr().add(k0 * a.2), a.1, a.2),
                    (b.0.as_ptr().add(k0 * b.1), b.1, b.2),
                    c,
                    read_c,
                    threads,
                )
            };
            continue;
        }
        // SAFETY: every index the strides reach lies inside its buffer (checked above; block
        // `k0..k0 + kb` starts at column `k0` of `a` and row `k0` of `b`); `c` is read only
        // when accumulating or after the first block, within its `m * n` entries (the caller's
        // contract), and does not alias `a` or `b`.
        unsafe {
            gemm::gemm(
                m,
                n,
                kb,
                c,
                1,
                n as isize,
                read_c,
                a.0.as_ptr().add(k0 * a.2),
                a.2 as isize,
                a.1 as isize,
                b.0.as_ptr().add(k0 * b.1),
                b.2 as isize,
                b.1 as isize,
                if read_c { 1.0 } else { 0.0 },
                1.0,
                false,
                false,
                false,
                parallelism,
            );
        }
    }
}

/// Channels-last per-node feature maps `(n, h, w, c)` and each node's window (outside it:
/// the background).
#[derive(Debug, Clone)]
struct Maps {
    n: usize,
    c: usize,
    h: usize,
    w: usize,
    data: Vec<f32>,
    windows: Vec<Window>,
}

/// `MaxPool2d(3, 2, 1)` on each node's window, the background `bg` elsewhere (channels last).
fn max_pool(x: &Maps, bg: Option<&[f32]>) -> Maps {
    let (n, c, h, w) = (x.n, x.c, x.h, x.w);
    let (oh, ow) = (h.div_ceil(2), w.div_ceil(2));
    let windows: Vec<Window> = x.windows.iter().map(|win| win.through(3, 2, 1, oh, ow)).collect();
    let plane_out = oh * ow * c;
    let mut out = match bg {
        Some(bg) => bg.repeat(n),
        None => vec![0f32; n * plane_out],
    };
    for (i, win) in windows.iter().enumerate() {
        for oy in win.y0..win.y1 {
            let rows = (2 * oy).saturating_sub(1)..(2 * oy + 2).min(h);
            for ox in win.x0..win.x1 {
                let cols = (2 * ox).saturating_sub(1)..(2 * ox + 2).min(w);
                let at = ((i * oh + oy) * ow + ox) * c;
                let dst = &mut out[at..at + c];
                dst.fill(f32::NEG_INFINITY);
                for r in rows.clone() {
                    for col in cols.clone() {
                        let src = ((i * h + r) * w + col) * c;
                        for (d, v) in dst.iter_mut().zip(&x.data[src..src + c]) {
                            if *v > *d || v.is_nan() {
                                *d = *v;
                            }
                        }
                    }
                }
            }
        }
    }
    Maps { n, c, h: oh, w: ow, data: out, windows }
}

#[derive(Debug, Clone)]
struct FoldedBlock {
    conv1: FoldedConv,
    conv2: FoldedConv,
    downsample: Option<FoldedConv>,
}

/// One block's background maps: conv1 output, downsample output (if any), block output.
type BlockBackground = (Vec<f32>, Option<Vec<f32>>, Vec<f32>);

/// Every layer's output for an all-zero input image, `(h, w, c)` each.
#[derive(Debug)]
struct Background {
    stem: Vec<f32>,
    pool: Vec<f32>,
    blocks: Vec<BlockBackground>,
}

/// A [`ResNet`]'s inference forward on the CPU: folded BatchNorm, masked-window convolutions
/// (module docs). Equal to [`ResNet`]'s forward within float rounding.
#[derive(Debug)]
pub struct ResNetInference {
    stem: FoldedConv,
    blocks: Vec<FoldedBlock>,
    /// `fc`: weight `(classes, c)` row-major and bias.
    fc: Option<(Vec<f32>, Vec<f32>)>,
    feature_dim: usize,
    backgrounds: Mutex<HashMap<(usize, usize), Arc<Background>>>,
}

/// Column entries (floats) one chunk of nodes may hold in its largest im2col buffer.
const CHUNK_COLS: usize = 16 << 20;

impl ResNetInference {
    /// Copies and folds the parameters of `net` (their values now: rebuild after training).
    pub fn new(net: &ResNet) -> Result<Self> {
        let stem = FoldedConv::new(&net.conv1, &net.bn1, Rows::Chw)?;
        let mut blocks = Vec::new();
        for block in net.layers.iter().flatten() {
            blocks.push(FoldedBlock {
                conv1: FoldedConv::new(&block.conv1, &block.bn1, Rows::Hwc)?,
                conv2: FoldedConv::new(&block.conv2, &block.bn2, Rows::Hwc)?,
                downsample: block.downsample.as_ref().map(|(c, b)| FoldedConv::new(c, b, Rows::Hwc)).transpose()?,
            });
        }
        let last_c = blocks.last().map_or(stem.c_out, |b| b.conv2.c_out);
        let fc = match &net.fc {
            Some(fc) => {
                let w = fc.weight().detach().flatten_all()?.to_vec1::<f32>()?;
                let b = match fc.bias() {
                    Some(b) => b.detach().to_vec1::<f32>()?,
                    None => vec![0.0; w.len() / last_c],
                };
                Some((w, b))
            }
            None => None,
        };
        let feature_dim = fc.as_ref().map_or(last_c, |(_, b)| b.len());
        Ok(Self { stem, blocks, fc, feature_dim, backgrounds: Mutex::new(HashMap::new()) })
    }

    /// A copy of the folded parameters (backgrounds are recomputed on first use).
    pub fn clone_of(other: &Self) -> Self {
        Self {
            stem: other.stem.clone(),
            blocks: other.blocks.clone(),
            fc: other.fc.clone(),
            feature_dim: other.feature_dim,
            backgrounds: Mutex::new(HashMap::new()),
        }
    }

    /// Length of a node's feature vector.
    pub fn feature_dim(&self) -> usize {
        self.feature_dim
    }

    fn background(&self, h: usize, w: usize) -> Arc<Background> {
        let mut cache = self.backgrounds.lock().unwrap_or_else(|e| e.into_inner());
        cache
            .entry((h, w))
            .or_insert_with(|| {
                let zero = vec![0f32; 3 * h * w];
                let mut bg = Background { stem: Vec::new(), pool: Vec::new(), blocks: Vec::new() };
                self.run(&[&zero], h, w, &[Window::full(h, w)], None, Some(&mut bg));
                Arc::new(bg)
            })
            .clone()
    }

    /// The network on `images` with their windows; with `bg`, outside each window the maps
    /// are the background; with `record`, every layer's output is stored there (the
    /// background pass: one image, full windows).
    fn run(
        &self,
        images: &[&[f32]],
        h: usize,
        w: usize,
        windows: &[Window],
        bg: Option<&Background>,
        mut record: Option<&mut Background>,
    ) -> Maps {
        let mut m = self.stem.forward_images(images, h, w, windows, bg.map(|b| b.stem.as_slice()));
        if let Some(r) = record.as_deref_mut() {
            r.stem = m.data.clone();
        }
        m = max_pool(&m, bg.map(|b| b.pool.as_slice()));
        if let Some(r) = record.as_deref_mut() {
            r.pool = m.data.clone();
        }
        for (bi, block) in self.blocks.iter().enumerate() {
            let bgb = bg.map(|b| &b.blocks[bi]);
            let (oh, ow) = block.conv1.out_hw(m.h, m.w);
            let w1: Vec<Window> = m.windows.iter().map(|w| block.conv1.window(*w, oh, ow)).collect();
            let h1 = block.conv1.forward(&m, &w1, bgb.map(|b| b.0.as_slice()), None, true);
            let identity = match &block.downsample {
                Some(ds) => {
                    let wd: Vec<Window> = m.windows.iter().map(|w| ds.window(*w, oh, ow)).collect();
                    let bgd = bgb.and_then(|b| b.1.as_deref());
                    Some(ds.forward(&m, &wd, bgd, None, false))
                }
                None => None,
            };
            let id = identity.as_ref().unwrap_or(&m);
            let w2: Vec<Window> =
                h1.windows.iter().zip(&id.windows).map(|(w, wi)| block.conv2.window(*w, oh, ow).union(*wi)).collect();
            let out = block.conv2.forward(&h1, &w2, bgb.map(|b| b.2.as_slice()), Some(id), true);
            if let Some(r) = record.as_deref_mut() {
                r.blocks.push((h1.data.clone(), identity.as_ref().map(|d| d.data.clone()), out.data.clone()));
            }
            m = out;
        }
        m
    }

    /// Features `(n, feature_dim)` (row-major) of `n` images `(3, h, w)` each.
    pub fn forward(&self, images: &[&[f32]], h: usize, w: usize) -> Result<Vec<f32>> {
        if h + 2 * self.stem.p < self.stem.k || w + 2 * self.stem.p < self.stem.k {
            return Err(VirlError::input(format!("resnet: input {h}x{w} is smaller than its stem kernel")));
        }
        if let Some(bad) = images.iter().find(|im| im.len() != 3 * h * w) {
            return Err(VirlError::input(format!("resnet: an image has {} values, expected 3x{h}x{w}", bad.len())));
        }
        let bg = self.background(h, w);
        let mut per_node = self.stem.full_cols(h, w);
        let (mut bh, mut bw) = (self.stem.out_hw(h, w).0.div_ceil(2), self.stem.out_hw(h, w).1.div_ceil(2));
        for b in &self.blocks {
            per_node = per_node.max(b.conv1.full_cols(bh, bw));
            (bh, bw) = b.conv1.out_hw(bh, bw);
            per_node = per_node.max(b.conv2.full_cols(bh, bw));
        }
        let mut chunk = (CHUNK_COLS / per_node.max(1)).max(1);
        // with several threads, one chunk per thread at least (each on one thread: the small
        // products of one node chunk parallelise worse than the chunks do)
        let threads = candle_core::utils::get_num_threads();
        if threads > 1 {
            chunk = chunk.min(images.len().div_ceil(threads)).max(1);
        }
        let one = |part: &[&[f32]]| {
            let windows: Vec<Window> = part.iter().map(|im| nonzero_window(im, 3, h, w)).collect();
            let last = self.run(part, h, w, &windows, Some(&bg), None);
            let mut feats = Vec::with_capacity(part.len() * self.feature_dim);
            self.head(&last, &mut feats);
            feats
        };
        let parts: Vec<&[&[f32]]> = images.chunks(chunk).collect();
        let feats: Vec<Vec<f32>> = if threads > 1 && parts.len() > 1 {
            parts.par_iter().map(|part| single_threaded(|| one(part))).collect()
        } else {
            parts.iter().map(|part| one(part)).collect()
        };
        Ok(feats.concat())
    }

    /// Global average pool (and `fc`) of the last maps (channels last), appended to `out`.
    fn head(&self, m: &Maps, out: &mut Vec<f32>) {
        let c = m.c;
        for i in 0..m.n {
            // mean over columns, then over rows, as the plain forward does
            let mut pooled = vec![0f32; c];
            for y in 0..m.h {
                let mut row = vec![0f32; c];
                for x in 0..m.w {
                    let at = ((i * m.h + y) * m.w + x) * c;
                    for (r, v) in row.iter_mut().zip(&m.data[at..at + c]) {
                        *r += v;
                    }
                }
                for (p, r) in pooled.iter_mut().zip(&row) {
                    *p += r / m.w as f32;
                }
            }
            pooled.iter_mut().for_each(|p| *p /= m.h as f32);
            match &self.fc {
                Some((wt, b)) => {
                    for (row, bias) in wt.chunks_exact(c).zip(b) {
                        out.push(row.iter().zip(&pooled).map(|(a, x)| a * x).sum::<f32>() + bias);
                    }
                }
                None => out.extend_from_slice(&pooled),
            }
        }
    }

    /// [`ResNetInference::forward`] of a `(n, 3, h, w)` f32 tensor, as an `(n, feature_dim)`
    /// tensor on the CPU.
    pub fn forward_tensor(&self, images: &Tensor) -> Result<Tensor> {
        let (n, c, h, w) = images.dims4()?;
        if c != 3 {
            return Err(VirlError::input(format!("resnet: {c} input channels, expected 3")));
        }
        let flat = images.flatten_all()?.to_vec1::<f32>()?;
        let refs: Vec<&[f32]> = flat.chunks_exact(3 * h * w).collect();
        let feats = self.forward(&refs, h, w)?;
        Ok(Tensor::from_vec(feats, (n, self.feature_dim), &candle_core::Device::Cpu)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::ResNetConfig;
    use candle_core::{DType, Device, Module};
    use candle_nn::{VarBuilder, VarMap};
    use virl_rng::SeededRng;

    /// A ResNet of `cfg` with random weights and random BatchNorm statistics and affine parts.
    fn random_resnet(cfg: &ResNetConfig, seed: u64) -> ResNet {
        let varmap = VarMap::new();
        let net = ResNet::new(cfg, VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu)).unwrap();
        let mut rng = SeededRng::seed(seed);
        let data = varmap.data().lock().unwrap();
        let mut names: Vec<&String> = data.keys().collect();
        names.sort();
        for name in names {
            let var = &data[name];
            let n = var.elem_count();
            let values: Vec<f32> = if name.ends_with("running_var") {
                (0..n).map(|_| (0.5 + rng.unit_f64()) as f32).collect()
            } else if var.rank() >= 2 {
                let fan_in: usize = var.dims()[1..].iter().product();
                let std = (2.0 / fan_in as f64).sqrt();
                (0..n).map(|_| (std * rng.standard_normal()) as f32).collect()
            } else {
                (0..n).map(|_| (0.3 * rng.standard_normal()) as f32).collect()
            };
            var.set(&Tensor::from_vec(values, var.dims(), &Device::Cpu).unwrap()).unwrap();
        }
        net
    }

    /// A random `(3, h, w)` image, zero outside rows `r0..r1`, columns `c0..c1`.
    fn masked_image(
        rng: &mut SeededRng,
        h: usize,
        w: usize,
        (r0, r1, c0, c1): (usize, usize, usize, usize),
    ) -> Vec<f32> {
        let mut im = vec![0f32; 3 * h * w];
        for ch in 0..3 {
            for r in r0..r1 {
                for c in c0..c1 {
                    im[(ch * h + r) * w + c] = rng.unit_f64() as f32;
                }
            }
        }
        im
    }

    fn check(cfg: &ResNetConfig, h: usize, w: usize, seed: u64) {
        let net = random_resnet(cfg, seed);
        let engine = ResNetInference::new(&net).unwrap();
        let mut rng = SeededRng::seed(seed + 100);
        // boxes: tiny, at each edge and corner, full frame, empty, one pixel, and random ones
        let mut boxes = vec![
            (0, h, 0, w),
            (0, 0, 0, 0),
            (0, 1, 0, 1),
            (h - 1, h, w - 1, w),
            (0, 3, 0, w),
            (h - 4, h, 2, 9.min(w)),
            (3, 8.min(h), w - 2, w),
            (h / 2, h / 2 + 1, w / 2, w / 2 + 1),
            (1, h - 1, 1, w - 1),
        ];
        for _ in 0..12 {
            let r0 = rng.below(h);
            let c0 = rng.below(w);
            let r1 = r0 + 1 + rng.below(h - r0);
            let c1 = c0 + 1 + rng.below(w - c0);
            boxes.push((r0, r1, c0, c1));
        }
        let images: Vec<Vec<f32>> = boxes.iter().map(|&b| masked_image(&mut rng, h, w, b)).collect();
        let refs: Vec<&[f32]> = images.iter().map(Vec::as_slice).collect();
        let got = engine.forward(&refs, h, w).unwrap();
        let flat: Vec<f32> = images.concat();
        let x = Tensor::from_vec(flat, (images.len(), 3, h, w), &Device::Cpu).unwrap();
        let want = net.forward(&x).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert_eq!(got.len(), want.len());
        let scale = want.iter().fold(1f32, |m, v| m.max(v.abs()));
        for (i, (a, b)) in got.iter().zip(&want).enumerate() {
            let node = i / engine.feature_dim();
            assert!(
                (a - b).abs() <= 1e-5 * scale,
                "{h}x{w} node {node} box {:?}: {a} vs {b} (scale {scale})",
                boxes[node]
            );
        }
        // a changed box really changes the features (the test could fail)
        assert!(got[..engine.feature_dim()] != got[engine.feature_dim()..2 * engine.feature_dim()]);
    }

    #[test]
    fn window_through_matches_the_brute_force_definition() {
        for (k, s, p) in [(7, 2, 3), (3, 2, 1), (3, 1, 1), (1, 2, 0), (1, 1, 0)] {
            for size in [1usize, 2, 5, 8, 13] {
                if size + 2 * p < k {
                    continue;
                }
                let out = (size + 2 * p - k) / s + 1;
                for lo in 0..size {
                    for hi in lo + 1..=size {
                        let win = Window { y0: lo, y1: hi, x0: 0, x1: 1 }.through(k, s, p, out, out);
                        let want: Vec<usize> = (0..out)
                            .filter(|&y| {
                                (0..k).any(|t| (s * y + t).checked_sub(p).is_some_and(|i| (lo..hi).contains(&i)))
                            })
                            .collect();
                        let got: Vec<usize> = (win.y0..win.y1).collect();
                        assert_eq!(got, want, "k {k} s {s} p {p} size {size} rows {lo}..{hi}");
                    }
                }
            }
        }
    }

    #[test]
    fn windowed_forward_equals_the_plain_resnet_on_masked_images() {
        // the small preset's network at 64 px, and odd / non-square sizes where stride-2 maps
        // round up and padding meets the background on every side
        check(&ResNetConfig::narrow(16, vec![16, 32, 64, 128]), 64, 64, 1);
        check(&ResNetConfig::narrow(4, vec![4, 8, 8]), 37, 37, 2);
        check(&ResNetConfig::narrow(4, vec![6, 8]), 29, 40, 3);
        // two blocks per stage (the paper layout), and a classifier head
        let cfg = ResNetConfig { stem_width: 8, widths: vec![8, 12], blocks: vec![2, 2], num_classes: Some(5) };
        check(&cfg, 33, 33, 4);
    }

    #[test]
    fn background_is_the_network_of_a_zero_image() {
        let cfg = ResNetConfig::narrow(4, vec![4, 8]);
        let net = random_resnet(&cfg, 7);
        let engine = ResNetInference::new(&net).unwrap();
        let zero = vec![0f32; 3 * 20 * 20];
        let got = engine.forward(&[&zero], 20, 20).unwrap();
        let want = net.forward(&Tensor::zeros((1, 3, 20, 20), DType::F32, &Device::Cpu).unwrap()).unwrap();
        let want = want.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        for (a, b) in got.iter().zip(&want) {
            assert!((a - b).abs() <= 1e-5 * (1.0 + b.abs()), "{a} vs {b}");
        }
    }
}

#[cfg(test)]
mod matmul_tests {
    use super::*;
    use crate::nn::test_support::blocked_fma_matmul as reference;
    use virl_rng::SeededRng;

    fn in_pool<R: Send>(threads: usize, f: impl FnOnce() -> R + Send) -> R {
        rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap().install(f)
    }

    /// The bits of a product do not depend on the machine's caches: on a machine whose L1 lets
    /// `gemm` take blocks of 1,024 (a 48 KiB 12-way L1: AMD Zen 5, Intel since Ice Lake) a
    /// product with 512 < k <= 1,024 summed in one block would fail this, as it did before
    /// `matmul_into` made the split itself. Inner dimensions of the ResNets' products: 576 and
    /// 1,152 (3x3 kernels over 64 and 128 channels), 2,000 (a `dW` over output positions).
    #[test]
    fn products_sum_their_inner_dimension_in_fixed_blocks_of_at_most_512() {
        let mut rng = SeededRng::seed(3);
        for &(m, n, k, accumulate, transposed) in &[
            (16usize, 64usize, 300usize, false, false),
            (64, 48, 576, false, false),
            (128, 28, 1152, false, false),
            (128, 256, 1152, true, false),
            (40, 33, 2000, true, true),
            (147, 16, 922, false, true),
        ] {
            let a: Vec<f32> = (0..m * k).map(|_| rng.uniform(-0.5, 0.5)).collect();
            let b: Vec<f32> = (0..k * n).map(|_| rng.uniform(-0.5, 0.5)).collect();
            let c0: Vec<f32> = (0..m * n).map(|_| rng.uniform(-1.0, 1.0)).collect();
            // `a` as (m, k): row-major, or the transpose of a row-major (k, m)
            let (rs, cs) = if transposed { (1, m) } else { (k, 1) };
            let mut want = c0.clone();
            reference(m, n, k, (&a, rs, cs), &b, &mut want, accumulate);
            for threads in [1, 3] {
                let mut got = c0.clone();
                in_pool(threads, || matmul_into(m, n, k, (&a, rs, cs), (&b, n, 1), &mut got, accumulate));
                let differ = got.iter().zip(&want).filter(|(g, w)| g.to_bits() != w.to_bits()).count();
                assert_eq!(
                    differ, 0,
                    "{m}x{n}x{k} (accumulate {accumulate}, {threads} threads): {differ} entries differ"
                );
            }
        }
    }

    #[test]
    fn k_blocks_cover_the_inner_dimension_in_order() {
        assert_eq!(matmul_k_blocks(1).collect::<Vec<_>>(), vec![(0, 1)]);
        assert_eq!(matmul_k_blocks(512).collect::<Vec<_>>(), vec![(0, 512)]);
        assert_eq!(matmul_k_blocks(576).collect::<Vec<_>>(), vec![(0, 288), (288, 288)]);
        assert_eq!(matmul_k_blocks(1153).collect::<Vec<_>>(), vec![(0, 385), (385, 385), (770, 383)]);
    }
}
