//! [`Conv2d`]: a 2-D convolution whose backward pass is matrix products, not candle's CPU
//! transposed convolution.
//!
//! candle 0.11 differentiates `conv2d` with `conv_transpose2d`, a direct loop on the CPU, which
//! made a ResNet training step about 9x slower than its forward pass, and it computes the input
//! gradient even for the input image. This layer lowers the convolution to im2col and one
//! matrix product:
//!
//! ```text
//! cols[(ky, kx, c), (n, y, x)] = x_pad[n, c, s*y + ky, s*x + kx]
//! out = W @ cols   (W: (o, k * k * c)),  as (n, o, h_out, w_out)
//! ```
//!
//! On the CPU (f32) the whole convolution is one custom op (`ConvOp`: im2col, gemm, the output
//! written in `(n, o, h, w)` order with the bias) whose backward recomputes the columns and
//! computes `dW = g @ cols^T`, `dx = col2im(W^T @ g)` (skipped for an input without gradient)
//! and `db`, so the columns and their gradient never become graph tensors. Forward and
//! backward run over chunks of images whose columns fit in the cache (the buffers are kept as
//! a thread's spares from call to call; a stride-1 im2col that keeps the width copies a whole
//! shifted plane per kernel offset instead of row by row; on AVX-512 a one-image chunk of a
//! stride-1 convolution that keeps its size multiplies straight from the image instead,
//! `matmul_shifted.rs`, as does the input gradient's product). The chunks run in parallel on
//! rayon's pool when it has several threads, each on one thread: the forward pass's chunks
//! write their own slabs of the output; the backward pass's chunks form at most 16 groups
//! (fixed by the shapes, not by the thread count), each accumulating its own `dW` in the
//! product and writing its images' `dx` (where every group is one chunk, on several threads
//! each chunk's `dx` is a task of its own beside the groups' `dW`: the same products), and the
//! groups' `dW` are added in group order, then transposed to `(o, c, k, k)` in blocks of 16
//! channels, so the numbers are the same on any machine. Every matrix product reads
//! row-major operands (`dW^T = cols @ g^T`, `dcols = W^T @ g` with `W^T` and `g^T` copied
//! transposed), which the gemm crate runs faster than strided, transposed ones (the AVX-512
//! kernel reads `g^T` through strides: it copies its right operand into panels anyway); a stride-1
//! convolution's `dx` is the convolution of `g` with the flipped kernel (no col2im). An input without
//! gradient (the images) takes `WindowedConvOp`, which computes only the outputs whose
//! receptive field reaches each image's non-zero bounding box (the rest is the bias, exactly),
//! over at most 16 groups of images fixed by the batch size (in parallel, `dW` summed in group
//! order). Elsewhere the columns are built from shifted, strided views (`narrow`, `reshape`, `cat`)
//! and differentiated by candle. Parameters are `weight (o, c, k, k)` and optional `bias`, as
//! in candle-nn and torch.

use std::mem::MaybeUninit;
use std::ops::Range;

use candle_core::{CpuStorage, CustomOp2, CustomOp3, DType, Layout, Module, Shape, Tensor};
use candle_nn::VarBuilder;

use crate::error::Result;
use crate::nn::parallel_tasks::{init_slab, map_tasks, parallel_here, planes_per_task, slabs};
use crate::nn::resnet_inference::{matmul, matmul_into, matmul_on_avx512, matmul_uninit, nonzero_window, Window};

/// A square-kernel 2-D convolution with stride and zero padding.
#[derive(Debug, Clone)]
pub struct Conv2d {
    weight: Tensor,
    bias: Option<Tensor>,
    stride: usize,
    padding: usize,
}

impl Conv2d {
    /// Wraps existing parameters: `weight (o, c, k, k)`, `bias (o,)`.
    pub fn from_parts(weight: Tensor, bias: Option<Tensor>, stride: usize, padding: usize) -> Self {
        Self { weight, bias, stride: stride.max(1), padding }
    }

    /// Creates or loads `weight` (and `bias` when `bias` is set) under `vb`, with candle-nn's
    /// initialisation.
    pub fn new(
        c_in: usize,
        c_out: usize,
        k: usize,
        stride: usize,
        padding: usize,
        bias: bool,
        vb: VarBuilder,
    ) -> Result<Self> {
        let cfg = candle_nn::Conv2dConfig { padding, stride, ..Default::default() };
        let conv = if bias {
            candle_nn::conv2d(c_in, c_out, k, cfg, vb)?
        } else {
            candle_nn::conv2d_no_bias(c_in, c_out, k, cfg, vb)?
        };
        Ok(Self::from_parts(conv.weight().clone(), conv.bias().cloned(), stride, padding))
    }

    /// The kernel `(o, c, k, k)`.
    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    /// The bias `(o,)`, when there is one.
    pub fn bias(&self) -> Option<&Tensor> {
        self.bias.as_ref()
    }

    /// Stride and zero padding.
    pub fn stride_padding(&self) -> (usize, usize) {
        (self.stride, self.padding)
    }
}

/// Geometry of one convolution's im2col.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Im2ColGeom {
    pub(crate) n: usize,
    pub(crate) c: usize,
    pub(crate) h: usize,
    pub(crate) w: usize,
    pub(crate) k: usize,
    pub(crate) s: usize,
    pub(crate) p: usize,
    pub(crate) oh: usize,
    pub(crate) ow: usize,
}

/// The outputs `lo..hi` (of `out`) whose input `s * i + kofs - p` lies inside `0..size`, for a
/// kernel offset `kofs`; `(0, 0)` when none does.
fn inside_range(kofs: usize, s: usize, p: usize, size: usize, out: usize) -> (usize, usize) {
    let lo = p.saturating_sub(kofs).div_ceil(s);
    let hi = if size + p > kofs { ((size + p - kofs - 1) / s + 1).min(out) } else { 0 };
    if lo < hi {
        (lo, hi)
    } else {
        (0, 0)
    }
}

impl Im2ColGeom {
    /// Calls `f(row_start, input_start, x_lo, x_hi)` for every output row of every column row
    /// (columns `(k*k*c, n*oh*ow)`, rows `(ky, kx, c)`): the row is entries `row_start..row_start
    /// + ow`; entries `row_start + x` for `x_lo <= x < x_hi` read input `input_start + (x - x_lo)
    /// * s`, the others read padding (zeros). `input_start` is `None` when the whole row does.
    fn for_each_row(&self, mut f: impl FnMut(usize, Option<usize>, usize, usize)) {
        let Self { n, c, h, w, k, s, p, oh, ow } = *self;
        for ky in 0..k {
            for kx in 0..k {
                let (x_lo, x_hi) = inside_range(kx, s, p, w, ow);
                for ci in 0..c {
                    let row = (ky * k + kx) * c + ci;
                    for ni in 0..n {
                        let col0 = (row * n + ni) * oh * ow;
                        let in0 = (ni * c + ci) * h * w;
                        for y in 0..oh {
                            let iy = (s * y + ky).checked_sub(p).filter(|&v| v < h && x_lo < x_hi);
                            let input = iy.map(|iy| in0 + iy * w + s * x_lo + kx - p);
                            f(col0 + y * ow, input, x_lo, x_hi);
                        }
                    }
                }
            }
        }
    }

    fn cols_len(&self) -> usize {
        self.k * self.k * self.c * self.n * self.oh * self.ow
    }
}

pub(crate) fn f32_slice<'a>(storage: &'a CpuStorage, layout: &Layout, op: &str) -> candle_core::Result<&'a [f32]> {
    let CpuStorage::F32(v) = storage else {
        candle_core::bail!("{op}: f32 only");
    };
    let Some((a, b)) = layout.contiguous_offsets() else {
        candle_core::bail!("{op}: contiguous input only");
    };
    Ok(&v[a..b])
}

impl Im2ColGeom {
    /// `x (n, c, h, w)` -> `cols (k*k*c, n*oh*ow)`, rows `(ky, kx, c)`, zeros for padding,
    /// written into `cols` (exactly [`Im2ColGeom::cols_len`] entries; any previous values).
    ///
    /// A stride-1 convolution that keeps the width (`ow == w`, every 3x3 with padding 1 here)
    /// copies each kernel offset's whole block of an image at once: the block is the input
    /// plane shifted by `(ky - p) * w + kx - p` entries, so one copy of its valid rows, then
    /// zeros where a row's shift wrapped into the next (or previous) row and for the rows above
    /// and below the image. The `small` preset's maps are 2 to 16 wide, so this replaces a
    /// library copy (and up to two fills) per output row with one per block.
    fn im2col_into(&self, x: &[f32], cols: &mut [f32]) {
        debug_assert_eq!(cols.len(), self.cols_len());
        let Self { n, c, h, w, k, s, p, oh, ow } = *self;
        if oh * ow <= GATHER_MAX_BLOCK {
            return self.im2col_gather_into(x, cols);
        }
        if s != 1 || ow != w {
            return self.im2col_rows_into(x, cols);
        }
        let block = oh * ow;
        for ky in 0..k {
            let (y_lo, y_hi) = inside_range(ky, 1, p, h, oh);
            for kx in 0..k {
                let (x_lo, x_hi) = inside_range(kx, 1, p, w, ow);
                for ci in 0..c {
                    let row = (ky * k + kx) * c + ci;
                    for ni in 0..n {
                        let dst = &mut cols[(row * n + ni) * block..(row * n + ni + 1) * block];
                        let src = &x[(ni * c + ci) * h * w..(ni * c + ci + 1) * h * w];
                        if x_lo == x_hi || y_lo == y_hi {
                            dst.fill(0.0);
                            continue;
                        }
                        dst[..y_lo * ow].fill(0.0);
                        dst[y_hi * ow..].fill(0.0);
                        // entries j in [y_lo*ow + x_lo, (y_hi-1)*ow + x_hi) read src[j + shift]
                        let (j0, j1) = (y_lo * ow + x_lo, (y_hi - 1) * ow + x_hi);
                        let src0 = (y_lo + ky - p) * w + x_lo + kx - p;
                        dst[j0..j1].copy_from_slice(&src[src0..src0 + (j1 - j0)]);
                        // the columns outside [x_lo, x_hi) of the valid rows read padding:
                        // column by column (a strided loop, not a fill call per row)
                        for xo in (0..x_lo).chain(x_hi..ow) {
                            for v in dst[y_lo * ow + xo..y_hi * ow].iter_mut().step_by(ow) {
                                *v = 0.0;
                            }
                        }
                    }
                }
            }
        }
    }

    /// [`Im2ColGeom::im2col_into`] for maps of at most [`GATHER_MAX_BLOCK`] outputs, any stride:
    /// each kernel offset's source index of every output position (or none, for padding) is
    /// found once, then every channel's and image's block is gathered through it. The `small`
    /// preset's last two stages (4x4 and 2x2 maps) have the most blocks (`k*k*c` per image), and
    /// a copy and up to three fills per block or row cost more there than the values they move.
    fn im2col_gather_into(&self, x: &[f32], cols: &mut [f32]) {
        self.for_each_gather_block(|map, block, plane| {
            let src = &x[plane];
            for (d, &m) in cols[block].iter_mut().zip(map) {
                *d = src.get(m).copied().unwrap_or(0.0);
            }
        });
    }

    /// Calls `f(map, block, plane)` for every kernel offset, channel and image, in the columns'
    /// row order (offsets, then channels, then images): `block` is the range of the columns'
    /// entries for the image's `oh * ow` outputs at that offset and channel, `plane` the range of
    /// the input's entries of that image and channel, and `map` the index within `plane` that
    /// each output reads ([`Im2ColGeom::gather_map`]).
    fn for_each_gather_block(&self, mut f: impl FnMut(&[usize], Range<usize>, Range<usize>)) {
        let Self { n, c, h, w, k, .. } = *self;
        let (block, hw) = (self.oh * self.ow, h * w);
        let mut map = [usize::MAX; GATHER_MAX_BLOCK];
        for ky in 0..k {
            for kx in 0..k {
                let map = self.gather_map(ky, kx, &mut map);
                for ci in 0..c {
                    let row = (ky * k + kx) * c + ci;
                    for ni in 0..n {
                        let at = (row * n + ni) * block;
                        f(map, at..at + block, (ni * c + ci) * hw..(ni * c + ci + 1) * hw);
                    }
                }
            }
        }
    }

    /// The input index (within an image's plane) that each output position reads at kernel
    /// offset `(ky, kx)`, `usize::MAX` (no entry) for padding: the first `oh * ow` of `map`.
    fn gather_map<'m>(&self, ky: usize, kx: usize, map: &'m mut [usize; GATHER_MAX_BLOCK]) -> &'m [usize] {
        let Self { h, w, s, p, ow, .. } = *self;
        let map = &mut map[..self.oh * ow];
        for (j, m) in map.iter_mut().enumerate() {
            let iy = (s * (j / ow) + ky).checked_sub(p).filter(|&v| v < h);
            let ix = (s * (j % ow) + kx).checked_sub(p).filter(|&v| v < w);
            *m = iy.zip(ix).map_or(usize::MAX, |(iy, ix)| iy * w + ix);
        }
        map
    }

    /// [`Im2ColGeom::im2col_into`] output row by output row: any stride and width.
    fn im2col_rows_into(&self, x: &[f32], cols: &mut [f32]) {
        let (s, ow) = (self.s, self.ow);
        self.for_each_row(|r0, input, x_lo, x_hi| {
            let dst = &mut cols[r0..r0 + ow];
            let Some(x0) = input else {
                dst.fill(0.0);
                return;
            };
            // padding reads are zero; every entry is written (the buffer is reused).
            // The edges are a column or two: no call for an empty one.
            if x_lo > 0 {
                dst[..x_lo].fill(0.0);
            }
            if x_hi < ow {
                dst[x_hi..].fill(0.0);
            }
            let dst = &mut dst[x_lo..x_hi];
            if s == 1 {
                dst.copy_from_slice(&x[x0..x0 + dst.len()]);
            } else {
                for (d, v) in dst.iter_mut().zip(x[x0..].iter().step_by(s)) {
                    *d = *v;
                }
            }
        });
    }

    /// The adjoint of [`Im2ColGeom::im2col_into`]: scatter-adds columns onto the input grid
    /// `x (n, c, h, w)`.
    fn col2im_add(&self, cols: &[f32], x: &mut [f32]) {
        if self.oh * self.ow <= GATHER_MAX_BLOCK {
            self.col2im_scatter_add(cols, x)
        } else {
            self.col2im_rows_add(cols, x)
        }
    }

    /// [`Im2ColGeom::col2im_add`] output row by output row: any size.
    fn col2im_rows_add(&self, cols: &[f32], x: &mut [f32]) {
        let s = self.s;
        self.for_each_row(|r0, input, x_lo, x_hi| {
            let Some(x0) = input else { return };
            let len = x_hi - x_lo;
            let src = &cols[r0 + x_lo..r0 + x_hi];
            if s == 1 {
                for (d, v) in x[x0..x0 + len].iter_mut().zip(src) {
                    *d += *v;
                }
            } else {
                for (d, v) in x[x0..].iter_mut().step_by(s).zip(src) {
                    *d += *v;
                }
            }
        });
    }

    /// [`Im2ColGeom::col2im_add`] for maps of at most [`GATHER_MAX_BLOCK`] outputs, through the
    /// index maps of [`Im2ColGeom::im2col_gather_into`]. Each input entry takes at most one
    /// output position per kernel offset, and the offsets come in the same order as the row
    /// path's, so every entry's sum is the same.
    fn col2im_scatter_add(&self, cols: &[f32], x: &mut [f32]) {
        self.for_each_gather_block(|map, block, plane| {
            let dst = &mut x[plane];
            for (&v, &m) in cols[block].iter().zip(map) {
                if let Some(d) = dst.get_mut(m) {
                    *d += v;
                }
            }
        });
    }

    /// Images per chunk: the convolution runs over chunks of images whose columns hold at most
    /// [`CONV_CHUNK_COLS`] entries (at least one image), so its buffers stay in the cache and
    /// are reused from chunk to chunk instead of being allocated (and page-faulted) at the
    /// size of the whole batch. A function of the shapes only: the same sums in the same
    /// order on any machine and thread count.
    fn images_per_chunk(&self) -> usize {
        let per_image = self.k * self.k * self.c * self.oh * self.ow;
        (CONV_CHUNK_COLS / per_image.max(1)).clamp(1, self.n.max(1))
    }

    /// Images per chunk of the backward pass: the forward pass's ([`Im2ColGeom::images_per_chunk`]),
    /// or more where the kernel's gradient outgrows the cache ([`DW_CACHE_FLOATS`]). Each chunk
    /// adds one product into `dW` whose inner dimension is the chunk's output positions; one
    /// image of a small map (the `paper` preset's last stages, 7x7 and 4x4 at 112 px) made that
    /// a rank-49 or rank-16 update reading and writing the whole `dW` (up to 9.4 MB) per image.
    /// Chunks grow towards [`DW_MIN_INNER`] positions, their columns capped at
    /// [`BWD_CHUNK_COLS`]. A function of the shapes only, as the forward pass's; the `small`
    /// preset's kernels (at most 147K entries) keep the forward pass's chunks.
    fn backward_images_per_chunk(&self, o: usize) -> usize {
        let chunk = self.images_per_chunk();
        if self.k * self.k * self.c * o <= DW_CACHE_FLOATS {
            return chunk;
        }
        let per_image = (self.k * self.k * self.c * self.oh * self.ow).max(1);
        let want = DW_MIN_INNER.div_ceil((self.oh * self.ow).max(1));
        chunk.max(want.min(BWD_CHUNK_COLS / per_image)).clamp(1, self.n.max(1))
    }

    /// This geometry restricted to `n` images.
    fn with_images(&self, n: usize) -> Self {
        Self { n, ..*self }
    }
}

/// `out (m, oh*ow) = a (m, k*k*c) @ im2col(x)` for one image `x` of a stride-1 convolution
/// that keeps the size, read straight from the image (`matmul_shifted`: no columns written or
/// packed; the same bits) where that runs here; `None`, nothing written, elsewhere.
fn shifted_product<'o>(
    g: &Im2ColGeom,
    m: usize,
    a: &[f32],
    x: &[f32],
    out: &'o mut [MaybeUninit<f32>],
) -> Option<&'o mut [f32]> {
    #[cfg(target_arch = "x86_64")]
    {
        use crate::nn::matmul_shifted::{matmul_shifted, shifted_here, ShiftedImage};
        let img = ShiftedImage { x, c: g.c, h: g.h, w: g.w, k: g.k, pad: g.p };
        if g.n == 1 && g.s == 1 && (g.oh, g.ow) == (g.h, g.w) && shifted_here(m, &img) {
            return Some(matmul_shifted(m, a, &img, out));
        }
        None
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (g, m, a, x, out);
        None
    }
}

/// `buf` as entries a product writes whole.
fn as_uninit(buf: &mut [f32]) -> &mut [MaybeUninit<f32>] {
    // SAFETY: the same layout; the only writer (a matrix product) writes initialised values,
    // so `buf` stays initialised.
    unsafe { &mut *(buf as *mut [f32] as *mut [MaybeUninit<f32>]) }
}

/// Output positions (`oh * ow`) up to which im2col gathers through an index map
/// ([`Im2ColGeom::im2col_gather_into`]) rather than copying rows or blocks.
const GATHER_MAX_BLOCK: usize = 16;

/// Column entries (floats) one chunk of a training convolution holds (128 KiB). Measured on the
/// `small` preset's training step (`examples/encoder_speed.rs`, 1 thread): chunks of 16K to 64K
/// entries were alike and 1.2x to 1.8x faster than one chunk of the whole batch; 256K and more
/// were slower.
const CONV_CHUNK_COLS: usize = 1 << 15;

/// Kernel gradients up to this many entries (1 MiB) keep the forward pass's chunks in the
/// backward pass ([`Im2ColGeom::backward_images_per_chunk`]).
const DW_CACHE_FLOATS: usize = 1 << 18;

/// Output positions a backward chunk's `dW` product aims for as its inner dimension.
const DW_MIN_INNER: usize = 256;

/// Column entries a backward chunk grown for `dW` holds at most (8 MiB).
const BWD_CHUNK_COLS: usize = 1 << 21;

/// The most groups of chunks a training convolution's backward pass sums `dW` over, each
/// group on one thread (a fixed number, so that the sums do not depend on the thread count).
const DW_GROUPS: usize = 16;

thread_local! {
    /// This thread's spare buffers of the training convolution ([`with_scratch`]).
    static CONV_SCRATCH: std::cell::RefCell<Vec<Vec<f32>>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// Spare buffers a thread keeps (a backward pass uses five at once).
const CONV_SCRATCH_KEPT: usize = 8;

/// Runs `f` on `N` buffers of `lens[i]` floats taken from this thread's spares and gives them
/// back: their entries hold whatever an earlier user left there, so every user writes each
/// entry before it reads it (im2col and a product without accumulation do). Allocating the
/// buffers zeroed on every call cost about 9% of the `small` training step's instructions
/// (callgrind), nearly all of it `calloc`'s memset of memory that was overwritten anyway. A
/// spare only grows (a shorter use takes a prefix), and they go back in the order they are
/// taken, so the same sequence of uses finds the same buffers again without refilling them.
fn with_scratch<const N: usize, R>(lens: [usize; N], f: impl FnOnce([&mut [f32]; N]) -> R) -> R {
    let mut bufs: [Vec<f32>; N] = lens.map(|len| {
        let mut v = CONV_SCRATCH.with_borrow_mut(Vec::pop).unwrap_or_default();
        if v.len() < len {
            v.resize(len, 0.0);
        }
        v
    });
    let r = {
        let mut parts = bufs.iter_mut().zip(lens).map(|(b, len)| &mut b[..len]);
        f(std::array::from_fn(|_| parts.next().expect("one buffer per length")))
    };
    CONV_SCRATCH.with_borrow_mut(|pool| {
        for b in bufs.into_iter().rev() {
            if pool.len() < CONV_SCRATCH_KEPT && b.capacity() > 0 {
                pool.push(b);
            }
        }
    });
    r
}

/// `dst (cols, rows) = src (rows, cols)^T`, both row-major, in 16x16 tiles (a row-by-row
/// copy writes every cache line of `dst` once per source row: 1.4% of the `small` training
/// step in a profile).
fn transpose_into(src: &[f32], rows: usize, cols: usize, dst: &mut [f32]) {
    const TILE: usize = 16;
    debug_assert!(src.len() >= rows * cols && dst.len() >= rows * cols);
    for r0 in (0..rows).step_by(TILE) {
        for c0 in (0..cols).step_by(TILE) {
            let c1 = (c0 + TILE).min(cols);
            for r in r0..(r0 + TILE).min(rows) {
                for (j, &v) in (c0..c1).zip(&src[r * cols + c0..r * cols + c1]) {
                    dst[j * rows + r] = v;
                }
            }
        }
    }
}

/// Entries of a rearranged kernel one task of [`kernel_rows`] writes (1 MiB): the `small`
/// preset's kernels (at most 147K entries) stay one task on the calling thread.
const KERNEL_TASK_ENTRIES: usize = 1 << 18;

/// A kernel of `len` entries rearranged into rows of `row_len`: `write_row(r, row)` writes
/// row `r` whole, rows in tasks of about [`KERNEL_TASK_ENTRIES`] (in parallel when there are
/// threads: at the `paper` preset's last stage one rearrangement is 2.4M entries, serial on
/// the calling thread before). Empty for an empty kernel.
fn kernel_rows(
    len: usize,
    row_len: usize,
    write_row: impl Fn(usize, &mut [MaybeUninit<f32>]) + Sync + Send,
) -> Vec<f32> {
    let mut m = Vec::with_capacity(len);
    if len == 0 || row_len == 0 {
        return m;
    }
    let rows_per_task = (KERNEL_TASK_ENTRIES / row_len).max(1);
    map_tasks(slabs(&mut m.spare_capacity_mut()[..len], row_len, rows_per_task), |(r0, slab)| {
        for (r, row) in (r0..).zip(slab.chunks_mut(row_len)) {
            write_row(r, row);
        }
    });
    // SAFETY: the slabs cover the first `len` entries, and `write_row` writes each row whole.
    unsafe { m.set_len(len) };
    m
}

/// Output channels the kernel gradient's final transpose ([`sum_group_grads`]) writes per pass
/// over `dW^T`: 16 floats, one 64-byte cache line of each of its rows. One channel per pass
/// read each line up to 16 times, across the whole of `dW^T` (9.4 MB at the `paper` preset's
/// last stage); blocks of 16 took the transposes of a `paper` step from 71 to 50 ms on a Zen 3
/// (one thread), and 2.4x less time than blocks of 64 on a Zen 5.
const DW_T_BLOCK: usize = 16;

/// The groups' `(dW^T (k*k*c, o), db)` of a convolution's backward pass added in group order
/// (zeros when there is no group), and `dW` in the kernel's layout `(o, c, k, k)`.
fn sum_group_grads(sums: Vec<(Vec<f32>, Vec<f32>)>, o: usize, c: usize, k: usize) -> (Vec<f32>, Vec<f32>) {
    let kk = k * k * c;
    let mut groups = sums.into_iter();
    let Some((mut dw_t, mut db)) = groups.next() else {
        return (vec![0f32; o * kk], vec![0f32; o]);
    };
    let rest: Vec<_> = groups.collect();
    // each entry summed over the groups in group order; ranges of entries in parallel
    map_tasks(slabs(&mut dw_t, 1, 1 << 14), |(i0, slab)| {
        for (dw_g, _) in &rest {
            slab.iter_mut().zip(&dw_g[i0..]).for_each(|(a, b)| *a += b);
        }
    });
    for (_, db_g) in &rest {
        db.iter_mut().zip(db_g).for_each(|(a, b)| *a += b);
    }
    // (k*k*c, o) -> (o, c, k, k), in blocks of DW_T_BLOCK output channels (a cache line of each
    // row of dW^T, read once), blocks in parallel
    let mut dw = Vec::with_capacity(o * kk);
    let rows_per_task = planes_per_task(kk).next_multiple_of(DW_T_BLOCK);
    map_tasks(slabs(&mut dw.spare_capacity_mut()[..o * kk], kk, rows_per_task), |(oc0, slab)| {
        for (b, block) in slab.chunks_mut((kk * DW_T_BLOCK).max(1)).enumerate() {
            let (ob, nb) = (oc0 + b * DW_T_BLOCK, block.len() / kk.max(1));
            for ci in 0..c {
                for t in 0..k * k {
                    let src = &dw_t[(t * c + ci) * o + ob..][..nb];
                    for (j, &v) in src.iter().enumerate() {
                        block[j * kk + ci * k * k + t].write(v);
                    }
                }
            }
        }
    });
    // SAFETY: the slabs cover the first `o * kk` entries, each written once above.
    unsafe { dw.set_len(o * kk) };
    (dw, db)
}

/// Runs `f` on the values of a CPU f32 tensor (made contiguous first).
pub(crate) fn with_values<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> R) -> candle_core::Result<R> {
    let t = t.contiguous()?;
    let (storage, layout) = t.storage_and_layout();
    let candle_core::Storage::Cpu(cpu) = &*storage else { candle_core::bail!("CPU tensors only") };
    Ok(f(f32_slice(cpu, layout, "virl op")?))
}

/// [`with_values`] of three tensors at once: a fused op's arguments in its backward pass.
pub(crate) fn with_values3<R>(
    a: &Tensor,
    b: &Tensor,
    c: &Tensor,
    f: impl FnOnce(&[f32], &[f32], &[f32]) -> R,
) -> candle_core::Result<R> {
    with_values(a, |av| with_values(b, |bv| with_values(c, |cv| f(av, bv, cv))))??
}

/// The whole convolution on the CPU (f32) as one op with arguments `(x, weight[, bias])`:
/// im2col, one matrix product `W (o, k*k*c) @ cols`, written straight into `(n, o, oh, ow)`
/// with the bias. Its backward recomputes the columns from `x` and writes
/// `dW = g @ cols^T`, `dx = col2im(W^T @ g)` (skipped when `x` needs no gradient, as for the
/// input image) and `db = sum g`, so neither the columns nor their gradient (9x the input of
/// a 3x3 convolution) become tensors of the graph.
pub(crate) struct ConvOp(pub(crate) Im2ColGeom);

/// [`ConvOp`] for an input that needs no gradient (the input images): an output position
/// whose receptive field holds only zeros of its image is the bias, so only each image's
/// window (the outputs that reach its non-zero bounding box) is computed, in the forward pass
/// and in `dW` (the columns outside are zero and add nothing). The masked node images of
/// VIRL are mostly zero, which makes the stem's columns a small fraction of the dense ones.
/// The images go in at most [`WINDOWED_GROUPS`] groups of consecutive images (a partition
/// fixed by the batch size), one task each, in parallel when there are threads: a group
/// finds its windows, builds their columns, runs its product and writes its images' slab of
/// the output; in the backward pass each group sums its own `dW` and `db`, and the groups'
/// sums are added in group order, so the numbers do not depend on the thread count.
/// The second field is `Some` when a forward pass should keep its columns for the backward
/// pass (a kernel that trains).
pub(crate) struct WindowedConvOp(pub(crate) Im2ColGeom, pub(crate) Option<KeptColumns>);

/// One group of images' windows (one per image) and their columns `(k*k*c, total area)`.
pub(crate) type GroupColumns = (Vec<Window>, Vec<f32>);

/// A stem forward pass's columns, group by group, held for its backward pass (`None` until
/// the forward pass ran, and again once the backward pass took them).
pub(crate) type KeptColumns = std::sync::Mutex<Option<Vec<GroupColumns>>>;

/// The most column entries (floats, 256 MiB) a [`WindowedConvOp`] keeps from its forward pass
/// for its backward pass; larger ones are gathered again. Keeping them removed a second
/// gather of every window (about 4% of the `small` training step).
const WINDOWED_KEPT_COLS: usize = 1 << 26;

/// The most groups of images a [`WindowedConvOp`] splits its batch into (a fixed number, so
/// that the sums of `dW` do not depend on the thread count). At two threads the stem, run
/// whole on the calling thread, was about a quarter of that thread's serial work in the
/// `small` training step (`perf record`).
const WINDOWED_GROUPS: usize = 16;

impl WindowedConvOp {
    /// Images per group: `n` in at most [`WINDOWED_GROUPS`] groups (at least one image each).
    fn images_per_group(n: usize) -> usize {
        n.div_ceil(n.clamp(1, WINDOWED_GROUPS)).max(1)
    }

    /// Each image's output window and the columns `(k*k*c, total)` of all windows, rows
    /// `(ky, kx, c)`, the windows' positions image after image, row-major: for the `g.n`
    /// images of `x`.
    fn windows_and_cols(g: Im2ColGeom, x: &[f32]) -> GroupColumns {
        let Im2ColGeom { n, c, h, w, k, s, p, oh, ow } = g;
        let plane = c * h * w;
        let windows: Vec<Window> =
            (0..n).map(|i| nonzero_window(&x[i * plane..(i + 1) * plane], c, h, w).through(k, s, p, oh, ow)).collect();
        let total: usize = windows.iter().map(Window::area).sum();
        let mut cols = vec![0f32; k * k * c * total];
        let mut off = 0;
        for (i, win) in windows.iter().enumerate() {
            if win.is_empty() {
                continue;
            }
            let ww = win.x1 - win.x0;
            for ky in 0..k {
                for kx in 0..k {
                    let x_lo = win.x0.max(p.saturating_sub(kx).div_ceil(s));
                    let x_hi = if w + p > kx { win.x1.min((w + p - kx - 1) / s + 1) } else { 0 };
                    if x_lo >= x_hi {
                        continue;
                    }
                    for ci in 0..c {
                        let row = (ky * k + kx) * c + ci;
                        let src_plane = &x[(i * c + ci) * h * w..(i * c + ci + 1) * h * w];
                        let dst = &mut cols[row * total + off..row * total + off + win.area()];
                        for y in win.y0..win.y1 {
                            let Some(iy) = (s * y + ky).checked_sub(p).filter(|&v| v < h) else { continue };
                            let src = &src_plane[iy * w..(iy + 1) * w];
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
        (windows, cols)
    }

    pub(crate) fn fwd(
        &self,
        x: &[f32],
        w: &[f32],
        w_shape: &Shape,
        bias: Option<&[f32]>,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let g = self.0;
        let (o, c, k, _) = w_shape.dims4()?;
        if x.len() != g.n * g.c * g.h * g.w || c != g.c || k != g.k || bias.is_some_and(|b| b.len() != o) {
            candle_core::bail!("conv: input of {} values, kernel {w_shape:?}, expected {g:?}", x.len());
        }
        let (kk, p, plane) = (k * k * c, g.oh * g.ow, g.c * g.h * g.w);
        let w_mat = ConvOp(g).w_mat(w);
        let per_group = Self::images_per_group(g.n);
        let len = g.n * o * p;
        // Each group writes its images' slab of the output whole: the bias (or zero) and then
        // the windows' values; no zeroed allocation first.
        let mut out: Vec<f32> = Vec::with_capacity(len);
        let groups = map_tasks(slabs(&mut out.spare_capacity_mut()[..len], o * p, per_group), |(n0, slab)| {
            let ng = slab.len() / (o * p).max(1);
            // the bias of each entry's channel (its plane's)
            let slab = init_slab(slab, p, |plane_i| bias.map_or(0.0, |b| b[plane_i % o]));
            let (windows, cols) = Self::windows_and_cols(g.with_images(ng), &x[n0 * plane..(n0 + ng) * plane]);
            let total: usize = windows.iter().map(Window::area).sum();
            if total > 0 {
                with_scratch([o * total], |[prod]| {
                    matmul(o, total, kk, (&w_mat, kk, 1), (&cols, total, 1), prod);
                    let mut off = 0;
                    for (i, win) in windows.iter().enumerate() {
                        let ww = win.x1 - win.x0;
                        for oc in 0..o {
                            let b = bias.map_or(0.0, |b| b[oc]);
                            for y in win.y0..win.y1 {
                                let src = &prod
                                    [oc * total + off + (y - win.y0) * ww..oc * total + off + (y - win.y0 + 1) * ww];
                                let at = (i * o + oc) * p + y * g.ow;
                                for (d, v) in slab[at + win.x0..at + win.x1].iter_mut().zip(src) {
                                    *d = v + b;
                                }
                            }
                        }
                        off += win.area();
                    }
                });
            }
            (windows, cols)
        });
        // SAFETY: the slabs cover the first `len` entries, and each task wrote its slab whole.
        unsafe { out.set_len(len) };
        let kept_len: usize = groups.iter().map(|(_, cols)| cols.len()).sum();
        if let Some(kept) = self.1.as_ref().filter(|_| kept_len <= WINDOWED_KEPT_COLS) {
            *kept.lock().map_err(|_| candle_core::Error::Msg("conv: poisoned columns".into()))? = Some(groups);
        }
        Ok((CpuStorage::F32(out), Shape::from((g.n, o, g.oh, g.ow))))
    }

    /// `(dW, db)`: each group's sums (its columns kept by the forward pass, or gathered again),
    /// added in group order.
    pub(crate) fn bwd_all(&self, x: &Tensor, w: &Tensor, grad: &Tensor) -> candle_core::Result<(Tensor, Tensor)> {
        let g = self.0;
        let (o, c, k, _) = w.dims4()?;
        let (kk, p, plane) = (k * k * c, g.oh * g.ow, g.c * g.h * g.w);
        let per_group = Self::images_per_group(g.n);
        let starts: Vec<usize> = (0..g.n).step_by(per_group).collect();
        let kept = self.1.as_ref().and_then(|k| k.lock().ok()?.take()).filter(|kept| kept.len() == starts.len());
        let items: Vec<(usize, Option<GroupColumns>)> = match kept {
            Some(kept) => starts.into_iter().zip(kept.into_iter().map(Some)).collect(),
            None => starts.into_iter().map(|n0| (n0, None)).collect(),
        };
        let sums = with_values(x, |xv| {
            with_values(grad, |gv| {
                map_tasks(items, |(n0, kept)| {
                    let ng = per_group.min(g.n - n0);
                    let (windows, cols) = kept.unwrap_or_else(|| {
                        Self::windows_and_cols(g.with_images(ng), &xv[n0 * plane..(n0 + ng) * plane])
                    });
                    let gv = &gv[n0 * o * p..(n0 + ng) * o * p];
                    let total: usize = windows.iter().map(Window::area).sum();
                    // db over every position of the group's images
                    let mut db = vec![0f32; o];
                    for (plane_g, d) in gv.chunks_exact(p.max(1)).zip((0..o).cycle()) {
                        db[d] += plane_g.iter().sum::<f32>();
                    }
                    let mut dw_t = vec![0f32; kk * o];
                    if total > 0 {
                        with_scratch([o * total, total * o], |[g_win, g_tt]| {
                            // the gradient at the windows' positions, (o, total)
                            let mut off = 0;
                            for (i, win) in windows.iter().enumerate() {
                                let ww = win.x1 - win.x0;
                                for oc in 0..o {
                                    for y in win.y0..win.y1 {
                                        let at = (i * o + oc) * p + y * g.ow;
                                        let dst = oc * total + off + (y - win.y0) * ww;
                                        g_win[dst..dst + ww].copy_from_slice(&gv[at + win.x0..at + win.x1]);
                                    }
                                }
                                off += win.area();
                            }
                            // dW^T (kk, o) = cols (kk, total) @ g_win^T (total, o), both row-major
                            transpose_into(g_win, o, total, g_tt);
                            matmul(kk, o, total, (&cols, total, 1), (g_tt, o, 1), &mut dw_t);
                        });
                    }
                    (dw_t, db)
                })
            })
        })??;
        let (dw, db) = sum_group_grads(sums, o, c, k);
        let dev = x.device();
        Ok((Tensor::from_vec(dw, w.dims(), dev)?, Tensor::from_vec(db, o, dev)?))
    }
}

impl CustomOp2 for WindowedConvOp {
    fn name(&self) -> &'static str {
        "virl-conv2d-windowed"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let name = CustomOp2::name(self);
        self.fwd(f32_slice(s1, l1, name)?, f32_slice(s2, l2, name)?, l2.shape(), None)
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let (dw, _) = self.bwd_all(x, w, grad)?;
        Ok((None, Some(dw)))
    }
}

impl CustomOp3 for WindowedConvOp {
    fn name(&self) -> &'static str {
        "virl-conv2d-windowed-bias"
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
        self.fwd(f32_slice(s1, l1, name)?, f32_slice(s2, l2, name)?, l2.shape(), Some(f32_slice(s3, l3, name)?))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (dw, db) = self.bwd_all(x, w, grad)?;
        Ok((None, Some(dw), Some(db)))
    }
}

impl ConvOp {
    /// The kernel `(o, c, k, k)` as the rows' order: `(o, k*k*c)`.
    fn w_mat(&self, w: &[f32]) -> Vec<f32> {
        let Im2ColGeom { c, k, .. } = self.0;
        kernel_rows(w.len(), k * k * c, |oc, row| {
            for ci in 0..c {
                for t in 0..k * k {
                    row[t * c + ci].write(w[(oc * c + ci) * k * k + t]);
                }
            }
        })
    }

    /// The kernel of a stride-1 convolution's input gradient: `W_flip (c, k*k*o)` with
    /// `W_flip[ci, (ky, kx, oc)] = W[oc, ci, k-1-ky, k-1-kx]` (rows as im2col's, over `o`).
    fn w_flip_mat(&self, w: &[f32], o: usize) -> Vec<f32> {
        let Im2ColGeom { c, k, .. } = self.0;
        let taps = k * k;
        kernel_rows(w.len(), taps * o, |ci, row| {
            for oc in 0..o {
                let of_oc = &w[(oc * c + ci) * taps..(oc * c + ci + 1) * taps];
                // tap (ky, kx) of the flipped kernel is (k-1-ky, k-1-kx), index taps-1-t
                for (t, &v) in of_oc.iter().rev().enumerate() {
                    row[t * o + oc].write(v);
                }
            }
        })
    }

    /// The transpose of [`ConvOp::w_mat`]: `(k*k*c, o)`, row-major.
    fn w_mat_t(&self, w: &[f32], o: usize) -> Vec<f32> {
        let Im2ColGeom { c, k, .. } = self.0;
        kernel_rows(w.len(), o, |r, row| {
            let (t, ci) = (r / c.max(1), r % c.max(1));
            for (oc, d) in row.iter_mut().enumerate() {
                d.write(w[(oc * c + ci) * k * k + t]);
            }
        })
    }

    pub(crate) fn fwd(
        &self,
        x: &[f32],
        w: &[f32],
        w_shape: &Shape,
        bias: Option<&[f32]>,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let g = self.0;
        let (o, c, k, _) = w_shape.dims4()?;
        if x.len() != g.n * g.c * g.h * g.w || c != g.c || k != g.k || bias.is_some_and(|b| b.len() != o) {
            candle_core::bail!("conv: input of {} values, kernel {w_shape:?}, expected {g:?}", x.len());
        }
        let (kk, p, plane) = (g.k * g.k * g.c, g.oh * g.ow, g.c * g.h * g.w);
        let w_mat = self.w_mat(w);
        let chunk = g.images_per_chunk();
        let total = g.n * o * p;
        // Each chunk of images writes its own slab of the output, (nc, o, p), in parallel when
        // there are threads; every entry is written once (no zeroed allocation first).
        let mut out: Vec<f32> = Vec::with_capacity(total);
        map_tasks(slabs(&mut out.spare_capacity_mut()[..total], o * p, chunk), |(n0, slab)| {
            let gc = g.with_images(chunk.min(g.n - n0));
            let np = gc.n * p;
            let xs = &x[n0 * plane..(n0 + gc.n) * plane];
            with_scratch([kk * np, o * np], |[cols, prod]| {
                // (o, nc*oh*ow): straight from the image where it can be, else through columns
                if shifted_product(&gc, o, &w_mat, xs, as_uninit(prod)).is_none() {
                    gc.im2col_into(xs, cols);
                    matmul(o, np, kk, (&w_mat, kk, 1), (cols, np, 1), prod);
                }
                // (o, nc, p) -> (nc, o, p), plus the bias
                let mut dst = slab.iter_mut();
                for ni in 0..gc.n {
                    for oc in 0..o {
                        let b = bias.map_or(0.0, |b| b[oc]);
                        // (the product's row first: `zip` stops on it without taking from `dst`)
                        for (v, d) in prod[oc * np + ni * p..oc * np + (ni + 1) * p].iter().zip(&mut dst) {
                            d.write(v + b);
                        }
                    }
                }
                assert!(dst.next().is_none(), "conv: a chunk's slab is written whole");
            });
        });
        // SAFETY: the slabs cover the first `total` entries, and each was written whole (the
        // assertion above: `gc.n * o * p` writes into a slab of `gc.n * o * p` entries).
        unsafe { out.set_len(total) };
        Ok((CpuStorage::F32(out), Shape::from((g.n, o, g.oh, g.ow))))
    }

    /// `(dx, dW, db)`; `dx` only when `x` tracks gradients, `db` only with a bias. Chunk by
    /// chunk of images (as the forward pass's, or larger where `dW` is large:
    /// [`Im2ColGeom::backward_images_per_chunk`]), in groups of chunks: the columns are recomputed,
    /// the group's `dW += g @ cols^T` and `dx = col2im(W^T @ g)` (or the flipped kernel's
    /// convolution) for the chunk's images; then the groups' `dW` summed in order. Where every
    /// group is a single chunk (few, large chunks, as at the `paper` preset's last stages) and
    /// there are threads, each chunk's `dx` is a task of its own beside the groups' `dW`: the
    /// same products on the same operands (the same bits), in twice as many tasks.
    pub(crate) fn bwd_all(
        &self,
        x: &Tensor,
        w: &Tensor,
        with_bias: bool,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Tensor, Option<Tensor>)> {
        let g = self.0;
        let (o, c, k, _) = w.dims4()?;
        let plane = g.c * g.h * g.w;
        let want_dx = x.track_op();
        // Every operand of the two products is row-major. Read through strides (dW = g @ cols^T,
        // dcols = W_mat^T @ g), each took 2.1x the forward product's time in a profile of the
        // `paper` preset's step (the same multiply-adds), 1.6x-1.8x with the copies.
        // W_mat^T (kk, o):
        // A stride-1 convolution's input gradient is itself a convolution: of the output
        // gradient (padded by k-1-p) with the kernel flipped and its channels swapped, which
        // runs as the forward pass does (im2col, then one product whose inner dimension is
        // k*k*o, written straight into dx) instead of a product over o and col2im's scatter.
        let dx_geom = (want_dx && g.s == 1 && g.p < g.k).then(|| Im2ColGeom {
            n: 0,
            c: o,
            h: g.oh,
            w: g.ow,
            k,
            s: 1,
            p: k - 1 - g.p,
            oh: g.h,
            ow: g.w,
        });
        let w_mat_t = if want_dx && dx_geom.is_none() { with_values(w, |wv| self.w_mat_t(wv, o))? } else { Vec::new() };
        let w_flip = if dx_geom.is_some() { with_values(w, |wv| self.w_flip_mat(wv, o))? } else { Vec::new() };
        let chunk = g.backward_images_per_chunk(o);
        // The chunks in at most DW_GROUPS groups of consecutive chunks, a partition fixed by the
        // shapes: a group's `dW` and `db` accumulate chunk by chunk, the groups' sums are added
        // in group order, and each group writes its images' `dx`. Groups run in parallel when
        // there are threads; the numbers do not depend on how many.
        let n_chunks = g.n.div_ceil(chunk);
        let chunks_per_group = n_chunks.div_ceil(n_chunks.clamp(1, DW_GROUPS)).max(1);
        let group_images = chunks_per_group * chunk;
        // (one chunk per group: `dx` chunk by chunk in tasks of its own)
        let dx_apart = want_dx && chunks_per_group == 1 && n_chunks > 1 && parallel_here();
        // each task writes its own images' slab of `dx` (in parallel; no zeroed allocation here)
        let mut dx: Vec<f32> = Vec::with_capacity(if want_dx { g.n * plane } else { 0 });
        let mut tasks: Vec<BackwardTask> = Vec::new();
        let dx_slabs =
            if want_dx { slabs(&mut dx.spare_capacity_mut()[..g.n * plane], plane, group_images) } else { Vec::new() };
        let mut dx_slabs = dx_slabs.into_iter();
        for g0 in (0..g.n).step_by(group_images) {
            let slab = if dx_apart { None } else { dx_slabs.next().map(|(_, slab)| slab) };
            tasks.push(BackwardTask::Group(g0..(g0 + group_images).min(g.n), slab.unwrap_or(&mut [][..])));
        }
        if dx_apart {
            tasks.extend(dx_slabs.map(|(n0, slab)| BackwardTask::Dx(n0..(n0 + group_images).min(g.n), slab)));
        }
        let results = with_values(x, |xv| {
            with_values(grad, |gv| {
                let pass =
                    BackwardPass { g, o, k, chunk, xv, gv, with_bias, dx_geom, w_flip: &w_flip, w_mat_t: &w_mat_t };
                map_tasks(tasks, |task| pass.run(task))
            })
        })??;
        if want_dx {
            // SAFETY: the tasks' slabs cover the first `g.n * plane` entries, and each chunk
            // wrote its images' slab whole (a product without accumulation, its copy, or zeros
            // and then col2im's sums).
            unsafe { dx.set_len(g.n * plane) };
        }
        let (dw, db) = sum_group_grads(results.into_iter().flatten().collect(), o, c, k);
        let dev = x.device();
        let dx = if want_dx { Some(Tensor::from_vec(dx, (g.n, g.c, g.h, g.w), dev)?) } else { None };
        let db = if with_bias { Some(Tensor::from_vec(db, o, dev)?) } else { None };
        Ok((dx, Tensor::from_vec(dw, w.dims(), dev)?, db))
    }
}

/// One task of a training convolution's backward pass ([`ConvOp::bwd_all`]), over a range of
/// images that starts a chunk: a group's `dW` (and `db`) with its images' slab of `dx` (empty:
/// no `dx` here), or one chunk's `dx` alone.
enum BackwardTask<'d> {
    Group(Range<usize>, &'d mut [MaybeUninit<f32>]),
    Dx(Range<usize>, &'d mut [MaybeUninit<f32>]),
}

/// What the tasks of one training convolution's backward pass read: its geometry and kernel
/// shape `(o, c, k, k)`, the backward chunk size, the input `x (n, c, h, w)` and the output
/// gradient `(n, o, oh, ow)`, and the kernel as `dx` needs it (flipped for a stride-1
/// convolution, whose `dx_geom` is then `Some`, else `W_mat^T`).
struct BackwardPass<'a> {
    g: Im2ColGeom,
    o: usize,
    k: usize,
    chunk: usize,
    xv: &'a [f32],
    gv: &'a [f32],
    with_bias: bool,
    dx_geom: Option<Im2ColGeom>,
    w_flip: &'a [f32],
    w_mat_t: &'a [f32],
}

impl BackwardPass<'_> {
    /// Output positions per image.
    fn p(&self) -> usize {
        self.g.oh * self.g.ow
    }

    /// Entries of the scratch a chunk's `dW` uses: its columns, its gradient as `(o, nc*p)`
    /// (none for one-image chunks, read in place) and that gradient transposed.
    fn dw_lens(&self) -> [usize; 3] {
        let np = self.chunk * self.p();
        [self.k * self.k * self.g.c * np, if self.chunk > 1 { self.o * np } else { 0 }, self.o * np]
    }

    /// Entries of the scratch a chunk's `dx` uses besides its gradient: the flipped kernel's
    /// columns of the gradient and the product `(c, nc*h*w)`, or the columns' gradient.
    fn dx_lens(&self) -> [usize; 2] {
        let (k, hw) = (self.k, self.g.h * self.g.w);
        match self.dx_geom {
            Some(_) => [k * k * self.o * self.chunk * hw, self.g.c * self.chunk * hw],
            None => [k * k * self.g.c * self.chunk * self.p(), 0],
        }
    }

    /// A task's `(dW^T, db)` (none for a task of `dx` alone).
    fn run(&self, task: BackwardTask) -> Option<(Vec<f32>, Vec<f32>)> {
        let plane = self.g.c * self.g.h * self.g.w;
        let [cols_len, g_t_len, g_tt_len] = self.dw_lens();
        let [work_len, prod_len] = self.dx_lens();
        match task {
            BackwardTask::Group(images, dx_group) => {
                let g0 = images.start;
                let mut sums = self.empty_sums();
                // `dx`'s own scratch only where the group writes `dx` (the columns' buffer holds
                // the columns' gradient once `dW` has read it)
                let [work_len, prod_len] = if dx_group.is_empty() { [0, 0] } else { [work_len, prod_len] };
                let lens = [cols_len, g_t_len, g_tt_len, if self.dx_geom.is_some() { work_len } else { 0 }, prod_len];
                with_scratch(lens, |[cols, g_t_buf, g_tt, g_cols, prod]| {
                    for n0 in images.clone().step_by(self.chunk) {
                        let nc = self.chunk.min(images.end - n0);
                        let g_t = self.grad_t(n0, nc, g_t_buf);
                        self.add_dw(n0, nc, g_t, cols, g_tt, &mut sums);
                        let work = if self.dx_geom.is_some() { &mut *g_cols } else { &mut *cols };
                        let dx_chunk: &mut [MaybeUninit<f32>] = if dx_group.is_empty() {
                            &mut [][..]
                        } else {
                            &mut dx_group[(n0 - g0) * plane..(n0 - g0 + nc) * plane]
                        };
                        self.write_dx(n0, nc, g_t, work, prod, dx_chunk);
                    }
                });
                Some(self.finish_sums(sums))
            }
            BackwardTask::Dx(images, slab) => {
                let g_t_len = if self.dx_geom.is_some() { 0 } else { g_t_len };
                with_scratch([work_len, g_t_len, prod_len], |[work, g_t_buf, prod]| {
                    for n0 in images.clone().step_by(self.chunk) {
                        let nc = self.chunk.min(images.end - n0);
                        let g_t: &[f32] = if self.dx_geom.is_some() { &[] } else { self.grad_t(n0, nc, g_t_buf) };
                        let at = (n0 - images.start) * plane;
                        self.write_dx(n0, nc, g_t, work, prod, &mut slab[at..at + nc * plane]);
                    }
                });
                None
            }
        }
    }

    /// A group's running `(dW^T, db)` before its first chunk: `dW^T` empty (its first chunk's
    /// product writes it whole, no zeroed allocation first), `db` zeros.
    fn empty_sums(&self) -> (Vec<f32>, Vec<f32>) {
        let kk = self.k * self.k * self.g.c;
        (Vec::with_capacity(kk * self.o), vec![0f32; if self.with_bias { self.o } else { 0 }])
    }

    /// A group's `(dW^T, db)` after its last chunk.
    fn finish_sums(&self, (mut dw_t, db): (Vec<f32>, Vec<f32>)) -> (Vec<f32>, Vec<f32>) {
        // (a group has at least one chunk, so this only guards the invariant)
        dw_t.resize(self.k * self.k * self.g.c * self.o, 0.0);
        (dw_t, db)
    }

    /// The gradient of images `n0..n0 + nc` as `(o, nc*p)`: one image's gradient already is
    /// (read in place), more are copied into `buf`.
    fn grad_t<'b>(&'b self, n0: usize, nc: usize, buf: &'b mut [f32]) -> &'b [f32] {
        let (o, p, gv) = (self.o, self.p(), self.gv);
        if nc == 1 {
            return &gv[n0 * o * p..(n0 + 1) * o * p];
        }
        let np = nc * p;
        let g_t = &mut buf[..o * np];
        for ni in 0..nc {
            for oc in 0..o {
                let src = &gv[((n0 + ni) * o + oc) * p..((n0 + ni) * o + oc + 1) * p];
                g_t[oc * np + ni * p..oc * np + (ni + 1) * p].copy_from_slice(src);
            }
        }
        g_t
    }

    /// Adds the chunk of images `n0..n0 + nc` (its gradient `g_t (o, nc*p)`) into a group's
    /// `(dW^T (k*k*c, o), db)`: the first chunk's product writes `dW^T`, later ones add to it.
    fn add_dw(
        &self,
        n0: usize,
        nc: usize,
        g_t: &[f32],
        cols: &mut [f32],
        g_tt: &mut [f32],
        (dw_t, db): &mut (Vec<f32>, Vec<f32>),
    ) {
        let (o, p, gv) = (self.o, self.p(), self.gv);
        let (kk, np) = (self.k * self.k * self.g.c, nc * p);
        let plane = self.g.c * self.g.h * self.g.w;
        // (the ResNet's convolutions have no bias: 1.4% of the `small` step summed a gradient
        // nobody used)
        if self.with_bias {
            for ni in 0..nc {
                for (oc, d) in db.iter_mut().enumerate() {
                    *d += gv[((n0 + ni) * o + oc) * p..((n0 + ni) * o + oc + 1) * p].iter().sum::<f32>();
                }
            }
        }
        let cols = &mut cols[..kk * np];
        self.g.with_images(nc).im2col_into(&self.xv[n0 * plane..(n0 + nc) * plane], cols);
        // g^T (np, o): read through strides where the AVX-512 kernel runs the product (it
        // copies its right operand into panels whatever the strides, so a transposed copy first
        // was one pass more: with it, the transpose and product took 1.01x-1.07x the time at the
        // `paper` preset's first chunks of each stage, 1.04x-1.24x at `small`'s, 1 thread), else
        // copied transposed (`gemm` runs row-major operands faster)
        let g_tr = if matmul_on_avx512(kk, o, np) {
            (g_t, 1, np)
        } else {
            let g_tt = &mut g_tt[..np * o];
            transpose_into(g_t, o, np, g_tt);
            (&*g_tt, o, 1)
        };
        // dW^T (kk, o) = (after the first chunk: +=) cols (kk, np) @ g^T (np, o)
        if dw_t.is_empty() {
            matmul_uninit(kk, o, np, (cols, np, 1), g_tr, dw_t.spare_capacity_mut());
            // SAFETY: the product wrote all `kk * o` entries.
            unsafe { dw_t.set_len(kk * o) };
        } else {
            matmul_into(kk, o, np, (cols, np, 1), g_tr, dw_t, true);
        }
    }

    /// Writes `dx` of the chunk of images `n0..n0 + nc` whole into `dx_chunk` (their slab):
    /// for a stride-1 convolution the flipped kernel's convolution of the gradient (through
    /// `work` as its columns and `prod`), else `col2im(W_mat^T @ g_t)` (`work` holding the
    /// columns' gradient). Nothing when `x` needs no gradient (an empty slab).
    fn write_dx(
        &self,
        n0: usize,
        nc: usize,
        g_t: &[f32],
        work: &mut [f32],
        prod: &mut [f32],
        dx_chunk: &mut [MaybeUninit<f32>],
    ) {
        if dx_chunk.is_empty() {
            return;
        }
        let (o, k, c, p) = (self.o, self.k, self.g.c, self.p());
        let (hw, plane) = (self.g.h * self.g.w, self.g.c * self.g.h * self.g.w);
        if let Some(tg) = self.dx_geom {
            // dx (c, nc*h*w) = W_flip (c, k*k*o) @ im2col(g padded by k-1-p)
            let tg = tg.with_images(nc);
            let (kko, nhw) = (k * k * o, nc * hw);
            let gv = &self.gv[n0 * o * p..(n0 + nc) * o * p];
            if shifted_product(&tg, c, self.w_flip, gv, &mut *dx_chunk).is_some() {
                return;
            }
            let g_cols = &mut work[..kko * nhw];
            tg.im2col_into(gv, g_cols);
            if nc == 1 {
                matmul_uninit(c, hw, kko, (self.w_flip, kko, 1), (g_cols, hw, 1), dx_chunk);
            } else {
                let prod = &mut prod[..c * nhw];
                matmul(c, nhw, kko, (self.w_flip, kko, 1), (g_cols, nhw, 1), prod);
                // (c, nc, hw) -> (nc, c, hw)
                for ni in 0..nc {
                    for ci in 0..c {
                        let dst = &mut dx_chunk[(ni * c + ci) * hw..(ni * c + ci + 1) * hw];
                        let src = &prod[ci * nhw + ni * hw..ci * nhw + (ni + 1) * hw];
                        dst.iter_mut().zip(src).for_each(|(d, &v)| {
                            d.write(v);
                        });
                    }
                }
            }
        } else {
            // dcols (kk, np) = W_mat^T (kk, o) @ g_t (o, np), into the work buffer
            let (kk, np) = (k * k * c, nc * p);
            let dcols = &mut work[..kk * np];
            matmul(kk, np, o, (self.w_mat_t, o, 1), (g_t, np, 1), dcols);
            self.g.with_images(nc).col2im_add(dcols, init_slab(dx_chunk, plane, |_| 0.0));
        }
    }
}

impl CustomOp2 for ConvOp {
    fn name(&self) -> &'static str {
        "virl-conv2d"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let name = CustomOp2::name(self);
        self.fwd(f32_slice(s1, l1, name)?, f32_slice(s2, l2, name)?, l2.shape(), None)
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let (dx, dw, _) = self.bwd_all(x, w, false, grad)?;
        Ok((dx, Some(dw)))
    }
}

impl CustomOp3 for ConvOp {
    fn name(&self) -> &'static str {
        "virl-conv2d-bias"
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
        self.fwd(f32_slice(s1, l1, name)?, f32_slice(s2, l2, name)?, l2.shape(), Some(f32_slice(s3, l3, name)?))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (dx, dw, db) = self.bwd_all(x, w, true, grad)?;
        Ok((dx, Some(dw), db))
    }
}

impl Conv2d {
    /// im2col by shifted views of the stride phases: any device, any dtype, differentiable
    /// by candle's own rules (slower backward than [`Im2Col`]).
    fn cols_by_views(&self, xs: &Tensor, g: Im2ColGeom) -> candle_core::Result<Tensor> {
        let Im2ColGeom { n, c, h, w, k, s, p, oh, ow } = g;
        // Split the padded input into its s x s stride phases, channels before batch:
        // (n, c, hs*s, ws*s) -> (s, s, c, n, hs, ws). One strided copy; afterwards every
        // kernel offset is a plain window of one phase, copied in contiguous rows.
        let hs = (h + 2 * p).div_ceil(s).max((k - 1) / s + oh);
        let ws = (w + 2 * p).div_ceil(s).max((k - 1) / s + ow);
        let phases = xs
            .pad_with_zeros(2, p, hs * s - h - p)?
            .pad_with_zeros(3, p, ws * s - w - p)?
            .reshape((n, c, hs, s, ws, s))?
            .permute((3, 5, 1, 0, 2, 4))?
            .contiguous()?;
        let mut views = Vec::with_capacity(k * k);
        for ky in 0..k {
            for kx in 0..k {
                // (c, n, oh, ow): x_pad[n, c, s*y + ky, s*x + kx]
                let phase = phases.get(ky % s)?.get(kx % s)?;
                views.push(phase.narrow(2, ky / s, oh)?.narrow(3, kx / s, ow)?);
            }
        }
        // (k*k*c, n*oh*ow), rows ordered (ky, kx, c)
        Tensor::cat(&views, 0)?.reshape((k * k * c, n * oh * ow))
    }

    /// The geometry of this convolution on `xs (n, c, h, w)`; an error when the shapes do not fit.
    pub(crate) fn geometry(&self, xs: &Tensor) -> candle_core::Result<Im2ColGeom> {
        // (n, c, h, w), kernel (o, c, k, k)
        let (n, c, h, w) = xs.dims4()?;
        let (_, c_k, k, k2) = self.weight.dims4()?;
        if c != c_k || k != k2 {
            candle_core::bail!("conv2d: input has {c} channels, kernel {:?}", self.weight.dims());
        }
        let (s, p) = (self.stride, self.padding);
        if h + 2 * p < k || w + 2 * p < k {
            candle_core::bail!("conv2d: input {h}x{w} smaller than kernel {k} with padding {p}");
        }
        let (oh, ow) = ((h + 2 * p - k) / s + 1, (w + 2 * p - k) / s + 1);
        Ok(Im2ColGeom { n, c, h, w, k, s, p, oh, ow })
    }

    fn forward_with(&self, xs: &Tensor, use_views: bool) -> candle_core::Result<Tensor> {
        let g = self.geometry(xs)?;
        let Im2ColGeom { n, c, k, oh, ow, .. } = g;
        let o = self.weight.dim(0)?;
        let fused = !use_views && xs.device().is_cpu() && xs.dtype() == DType::F32 && self.weight.dtype() == DType::F32;
        if fused {
            let (x, w) = (xs.contiguous()?, self.weight.contiguous()?);
            // an input without gradient (the images): only the windows its non-zeros reach
            let windowed = !xs.track_op();
            // the windows' columns kept for a backward pass (a kernel that trains)
            let keep = || self.weight.track_op().then(|| std::sync::Mutex::new(None));
            return match (&self.bias, windowed) {
                (Some(b), false) => x.apply_op3(&w, &b.contiguous()?, ConvOp(g)),
                (None, false) => x.apply_op2(&w, ConvOp(g)),
                (Some(b), true) => x.apply_op3(&w, &b.contiguous()?, WindowedConvOp(g, keep())),
                (None, true) => x.apply_op2(&w, WindowedConvOp(g, keep())),
            };
        }
        let cols = self.cols_by_views(xs, g)?;
        // the kernel to match the rows: (o, k*k*c)
        let w_mat = self.weight.permute((0, 2, 3, 1))?.reshape((o, k * k * c))?;
        let out = w_mat.matmul(&cols)?; // (o, n*oh*ow)
        let out = match &self.bias {
            Some(b) => out.broadcast_add(&b.reshape((o, 1))?)?,
            None => out,
        };
        out.reshape((o, n, oh, ow))?.permute((1, 0, 2, 3))?.contiguous()
    }
}

impl Module for Conv2d {
    fn forward(&self, xs: &Tensor) -> candle_core::Result<Tensor> {
        self.forward_with(xs, false)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        (a - b).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap()
    }

    /// The loss `sum(out * r)` is linear in the input, so a unit step in one input entry changes
    /// it by exactly that entry's gradient.
    fn check_input_gradient_by_differences(conv: &Conv2d, x: &Tensor) {
        let x = Var::from_tensor(x).unwrap();
        let out = conv.forward(x.as_tensor()).unwrap();
        let r = Tensor::randn(0f32, 1f32, out.dims(), x.device()).unwrap();
        let loss = |t: &Tensor| (conv.forward(t).unwrap() * &r).unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap();
        let grad = (out * &r).unwrap().sum_all().unwrap().backward().unwrap();
        let g = grad.get(&x).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let base = loss(x.as_tensor());
        let flat = x.as_tensor().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        for i in (0..flat.len()).step_by(flat.len() / 23 + 1).chain([flat.len() - 1]) {
            let mut bumped = flat.clone();
            bumped[i] += 1.0;
            let t = Tensor::from_vec(bumped, x.dims(), x.device()).unwrap();
            let d = loss(&t) - base;
            assert!((d - g[i]).abs() < 1e-3 * g[i].abs().max(1.0), "entry {i}: {d} vs {}", g[i]);
        }
    }

    /// `(n, c, h, w, k, s, p)` of maps of at most 16 outputs (the index-map paths): 2x2 and 4x4
    /// outputs at stride 1 and 2, a non-square input, a strided 1x1 kernel.
    const SMALL_MAPS: [(usize, usize, usize, usize, usize, usize, usize); 5] = [
        (3, 4, 2, 2, 3, 1, 1),
        (2, 3, 4, 4, 3, 1, 1),
        (2, 2, 4, 4, 3, 2, 1),
        (2, 3, 8, 7, 3, 2, 1),
        (2, 2, 3, 3, 1, 2, 0),
    ];

    /// The geometry of `n` images `(c, h, w)` through a `k x k` kernel at stride `s`, padding `p`.
    fn geometry((n, c, h, w, k, s, p): (usize, usize, usize, usize, usize, usize, usize)) -> Im2ColGeom {
        let (oh, ow) = ((h + 2 * p - k) / s + 1, (w + 2 * p - k) / s + 1);
        Im2ColGeom { n, c, h, w, k, s, p, oh, ow }
    }

    #[test]
    fn small_maps_scatter_the_columns_as_the_row_path_does_to_the_bit() {
        // col2im's index-map path (at most 16 outputs) against its row path, on sums of
        // several kernel offsets per input entry (random values, so any reordering shows)
        let mut rng = virl_rng::SeededRng::seed(3);
        for dims in SMALL_MAPS {
            let g = geometry(dims);
            let Im2ColGeom { n, c, h, w, oh, ow, .. } = g;
            assert!(oh * ow <= GATHER_MAX_BLOCK);
            let cols: Vec<f32> = (0..g.cols_len()).map(|_| rng.uniform(-1.0, 1.0)).collect();
            let start: Vec<f32> = (0..n * c * h * w).map(|_| rng.uniform(-1.0, 1.0)).collect();
            let (mut by_map, mut by_rows) = (start.clone(), start);
            g.col2im_add(&cols, &mut by_map);
            g.col2im_rows_add(&cols, &mut by_rows);
            let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&by_map), bits(&by_rows), "{g:?}");
        }
    }

    #[test]
    fn im2col_writes_every_entry_as_a_direct_gather_does() {
        // the block copy (stride 1, width kept, more than 16 outputs), the row path (the others
        // of more than 16) and the gather (at most 16, any stride), against the definition
        for (n, c, h, w, k, s, p) in [
            (2, 3, 5, 6, 3, 1, 1),
            (1, 3, 6, 6, 5, 1, 2),
            (2, 2, 9, 9, 3, 1, 1),
            (1, 2, 4, 5, 3, 1, 2),
            (1, 2, 11, 9, 3, 2, 1),
            (2, 2, 4, 6, 3, 1, 0),
            (1, 2, 1, 1, 3, 1, 1),
            (2, 2, 4, 3, 1, 1, 0),
            (2, 2, 5, 4, 3, 1, 0),
            (2, 3, 7, 6, 3, 2, 1),
            (1, 1, 2, 7, 3, 1, 1),
        ]
        .into_iter()
        .chain(SMALL_MAPS)
        {
            let g = geometry((n, c, h, w, k, s, p));
            let Im2ColGeom { oh, ow, .. } = g;
            let x: Vec<f32> = (0..n * c * h * w).map(|i| i as f32 + 1.0).collect();
            let mut cols = vec![f32::NAN; g.cols_len()];
            g.im2col_into(&x, &mut cols);
            for ky in 0..k {
                for kx in 0..k {
                    for ci in 0..c {
                        for ni in 0..n {
                            for y in 0..oh {
                                for xo in 0..ow {
                                    let (iy, ix) =
                                        ((s * y + ky) as isize - p as isize, (s * xo + kx) as isize - p as isize);
                                    let inside = (0..h as isize).contains(&iy) && (0..w as isize).contains(&ix);
                                    let want = if inside {
                                        x[((ni * c + ci) * h + iy as usize) * w + ix as usize]
                                    } else {
                                        0.0
                                    };
                                    let row = (ky * k + kx) * c + ci;
                                    let got = cols[((row * n + ni) * oh + y) * ow + xo];
                                    assert_eq!(got, want, "{:?} at ky {ky} kx {kx} c {ci} n {ni} y {y} x {xo}", g);
                                }
                            }
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn windowed_op_on_masked_inputs_matches_the_view_path_in_values_and_kernel_gradients() {
        let dev = &Device::Cpu;
        for (c, o, k, s, p, h, w, bias) in
            [(3, 4, 7, 2, 3, 13, 10, false), (3, 5, 3, 1, 1, 9, 9, true), (2, 3, 1, 2, 0, 7, 6, true)]
        {
            // images zero outside a box: at a corner, one pixel, the whole image, nothing
            let boxes =
                [(0, 3, 0, 4), (h / 2, h / 2 + 1, w / 2, w / 2 + 1), (0, h, 0, w), (0, 0, 0, 0), (h - 2, h, 1, w)];
            let noise = Tensor::rand(0.1f32, 1.0, (boxes.len(), c, h, w), dev).unwrap().flatten_all().unwrap();
            let mut xv = noise.to_vec1::<f32>().unwrap();
            for (i, &(r0, r1, c0, c1)) in boxes.iter().enumerate() {
                for ci in 0..c {
                    for r in 0..h {
                        for col in 0..w {
                            if !((r0..r1).contains(&r) && (c0..c1).contains(&col)) {
                                xv[((i * c + ci) * h + r) * w + col] = 0.0;
                            }
                        }
                    }
                }
            }
            let x = Tensor::from_vec(xv, (boxes.len(), c, h, w), dev).unwrap(); // no gradient
            let wt = Var::randn(0f32, 1f32, (o, c, k, k), dev).unwrap();
            let b = Var::randn(0f32, 1f32, o, dev).unwrap();
            let conv = Conv2d::from_parts(wt.as_tensor().clone(), bias.then(|| b.as_tensor().clone()), s, p);
            let got = conv.forward_with(&x, false).unwrap();
            let want = conv.forward_with(&x, true).unwrap();
            assert!(max_diff(&got, &want) < 1e-5, "forward {c} {o} {k} {s} {p}");
            let r = Tensor::randn(0f32, 1f32, got.dims(), dev).unwrap();
            let ga = (got * &r).unwrap().sum_all().unwrap().backward().unwrap();
            let gb = (want * &r).unwrap().sum_all().unwrap().backward().unwrap();
            let mut vars = vec![&wt];
            if bias {
                vars.push(&b);
            }
            for v in vars {
                let (a, want) = (ga.get(v).unwrap(), gb.get(v).unwrap());
                let scale = want.abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap().max(1.0);
                assert!(max_diff(a, want) <= 1e-5 * scale, "gradient {c} {o} {k} {s} {p}: {}", max_diff(a, want));
            }
        }
    }

    #[test]
    fn windowed_op_gives_the_same_bits_on_any_thread_count_and_with_its_columns_gathered_again() {
        let dev = &Device::Cpu;
        // 37 masked images in 13 groups of three and one of one, boxes of every size
        let (n, c, o, k, s, p, h, w) = (37, 3, 4, 7, 2, 3, 20, 17);
        let mut xv =
            Tensor::rand(0.1f32, 1.0, (n, c, h, w), dev).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        for i in 0..n {
            let (r0, c0) = (i % h, (3 * i) % w);
            let (r1, c1) = ((r0 + i % 7).min(h), (c0 + i % 5 + 1).min(w));
            for ci in 0..c {
                for r in 0..h {
                    for col in 0..w {
                        if !((r0..r1).contains(&r) && (c0..c1).contains(&col)) {
                            xv[((i * c + ci) * h + r) * w + col] = 0.0;
                        }
                    }
                }
            }
        }
        let x = Tensor::from_vec(xv, (n, c, h, w), dev).unwrap();
        let wt = Var::randn(0f32, 1f32, (o, c, k, k), dev).unwrap();
        let b = Var::randn(0f32, 1f32, o, dev).unwrap();
        let (oh, ow) = ((h + 2 * p - k) / s + 1, (w + 2 * p - k) / s + 1);
        let g = Im2ColGeom { n, c, h, w, k, s, p, oh, ow };
        let r = Tensor::randn(0f32, 1f32, (n, o, oh, ow), dev).unwrap();
        let bits = |t: &Tensor| -> Vec<u32> {
            t.flatten_all().unwrap().to_vec1::<f32>().unwrap().iter().map(|v| v.to_bits()).collect()
        };
        // (output, dW, db) with the forward pass's columns kept or gathered again
        let run = |threads: usize, keep: bool| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                let kept = keep.then(|| std::sync::Mutex::new(None));
                let y = x.apply_op3(wt.as_tensor(), b.as_tensor(), WindowedConvOp(g, kept)).unwrap();
                let grads = (&y * &r).unwrap().sum_all().unwrap().backward().unwrap();
                [bits(&y), bits(grads.get(&wt).unwrap()), bits(grads.get(&b).unwrap())]
            })
        };
        let one = run(1, true);
        assert!(run(1, false) == one, "columns gathered again");
        for threads in [2, 3] {
            assert!(run(threads, true) == one, "{threads} threads");
            assert!(run(threads, false) == one, "{threads} threads, columns gathered again");
        }
        // and the values of the dense convolution
        let conv = Conv2d::from_parts(wt.as_tensor().clone(), Some(b.as_tensor().clone()), s, p);
        let y = x.apply_op3(wt.as_tensor(), b.as_tensor(), WindowedConvOp(g, None)).unwrap();
        assert!(max_diff(&y, &conv.forward_with(&x, true).unwrap()) < 1e-4);
    }

    #[test]
    fn training_conv_gives_the_same_bits_on_any_thread_count_and_matches_the_view_path() {
        let dev = &Device::Cpu;
        // 40 one-image chunks in 14 groups (13 of three chunks, one of one), with a bias; a
        // stride-2 convolution (col2im's input gradient) in chunks of several images; a kernel
        // gradient larger than DW_CACHE_FLOATS on 4x4 maps, whose backward pass takes chunks
        // of 16 images (16 and 5) where the forward pass takes one. The second and the last
        // have one chunk per group, so on several threads their `dx` runs in tasks apart from
        // `dW` (on one thread in the groups' tasks): the same bits either way. 21 output
        // channels end `dW`'s transpose on a part block (`DW_T_BLOCK`).
        for (n, c, o, k, s, p, h, w, bias) in [
            (40, 16, 8, 3, 1, 1, 16, 16, true),
            (37, 8, 4, 3, 2, 1, 16, 16, false),
            (3, 4, 21, 3, 1, 1, 6, 7, true),
            (21, 176, 176, 3, 1, 1, 4, 4, false),
        ] {
            let x = Var::randn(0f32, 1f32, (n, c, h, w), dev).unwrap();
            let wt = Var::randn(0f32, 1f32, (o, c, k, k), dev).unwrap();
            let b = bias.then(|| Var::randn(0f32, 1f32, o, dev).unwrap());
            let conv = Conv2d::from_parts(wt.as_tensor().clone(), b.as_ref().map(|b| b.as_tensor().clone()), s, p);
            let (oh, ow) = ((h + 2 * p - k) / s + 1, (w + 2 * p - k) / s + 1);
            let geom = Im2ColGeom { n, c, h, w, k, s, p, oh, ow };
            let grown = geom.backward_images_per_chunk(o) > geom.images_per_chunk();
            assert_eq!(grown, c == 176, "backward chunks {} of {n}", geom.backward_images_per_chunk(o));
            let r = Tensor::randn(0f32, 1f32, (n, o, oh, ow), dev).unwrap();
            let bits = |t: &Tensor| -> Vec<u32> {
                t.flatten_all().unwrap().to_vec1::<f32>().unwrap().iter().map(|v| v.to_bits()).collect()
            };
            let vars: Vec<&Var> = [Some(&x), Some(&wt), b.as_ref()].into_iter().flatten().collect();
            let run = |threads: usize| {
                let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
                pool.install(|| {
                    let y = conv.forward_with(x.as_tensor(), false).unwrap();
                    let grads = (&y * &r).unwrap().sum_all().unwrap().backward().unwrap();
                    let mut got = vec![bits(&y)];
                    got.extend(vars.iter().map(|v| bits(grads.get(v).unwrap())));
                    got
                })
            };
            let one = run(1);
            for threads in [2, 3] {
                assert!(run(threads) == one, "{n}x{c}x{h}x{w} k{k} s{s}: {threads} threads");
            }
            // the values and gradients of the view path (candle's own ops)
            let y = conv.forward_with(x.as_tensor(), false).unwrap();
            let v = conv.forward_with(x.as_tensor(), true).unwrap();
            // relative to the largest value: candle's own product splits the inner dimension
            // (1,584 for 176 channels) by the machine's L1, virl's in blocks of at most 512
            // (`MATMUL_K_BLOCK`)
            let scale = v.abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
            assert!(max_diff(&y, &v) < 4e-6 * scale.max(1.0), "{n}x{c} k{k} s{s}: {} of {scale}", max_diff(&y, &v));
            let gy = (&y * &r).unwrap().sum_all().unwrap().backward().unwrap();
            let gv = (&v * &r).unwrap().sum_all().unwrap().backward().unwrap();
            for var in &vars {
                let scale = gv.get(var).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
                assert!(
                    max_diff(gy.get(var).unwrap(), gv.get(var).unwrap()) < 1e-5 * scale.max(1.0),
                    "{n}x{c} k{k} s{s}"
                );
            }
        }
    }

    #[test]
    fn an_empty_batch_gives_an_empty_output_and_a_zero_kernel_gradient() {
        let dev = &Device::Cpu;
        let x = Var::zeros((0, 3, 8, 8), DType::F32, dev).unwrap();
        let wt = Var::randn(0f32, 1f32, (4, 3, 3, 3), dev).unwrap();
        let conv = Conv2d::from_parts(wt.as_tensor().clone(), None, 1, 1);
        let y = conv.forward_with(x.as_tensor(), false).unwrap();
        assert_eq!(y.dims(), &[0, 4, 8, 8]);
        let grads = y.sum_all().unwrap().backward().unwrap();
        let gw = grads.get(&wt).unwrap().abs().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap();
        assert_eq!(gw, 0.0);
    }

    #[test]
    fn custom_op_and_view_paths_agree_in_values_and_gradients() {
        let dev = &Device::Cpu;
        // the last two shapes need several chunks of images (three chunks of one image; a
        // chunk of three and one of two), the others fit in one
        for (n, c, o, k, s, p, h, w) in [
            (2, 3, 4, 7, 2, 3, 13, 10),
            (2, 4, 5, 3, 1, 1, 6, 7),
            (2, 2, 3, 1, 2, 0, 5, 4),
            (3, 8, 4, 3, 1, 1, 16, 16),
            (5, 16, 3, 3, 2, 1, 17, 15),
        ] {
            let (oh, ow) = ((h + 2 * p - k) / s + 1, (w + 2 * p - k) / s + 1);
            let chunk = Im2ColGeom { n, c, h, w, k, s, p, oh, ow }.images_per_chunk();
            assert_eq!(chunk < n, c >= 8, "images per chunk {chunk} of {n}");
            let x = Var::randn(0f32, 1f32, (n, c, h, w), dev).unwrap();
            let wt = Var::randn(0f32, 1f32, (o, c, k, k), dev).unwrap();
            let conv = Conv2d::from_parts(wt.as_tensor().clone(), None, s, p);
            let a = conv.forward_with(x.as_tensor(), false).unwrap();
            let b = conv.forward_with(x.as_tensor(), true).unwrap();
            assert!(max_diff(&a, &b) < 1e-5);
            let r = Tensor::randn(0f32, 1f32, a.dims(), dev).unwrap();
            let ga = (a * &r).unwrap().sum_all().unwrap().backward().unwrap();
            let gb = (b * &r).unwrap().sum_all().unwrap().backward().unwrap();
            // the two paths sum the kernel gradient over images and positions in different
            // orders, so they differ by float rounding relative to its size (it reaches ~100 for
            // 768 terms: an absolute 1e-4 failed about one run in fifty); a wrong gradient is off
            // by its own size
            for v in [&x, &wt] {
                let scale = gb.get(v).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
                let diff = max_diff(ga.get(v).unwrap(), gb.get(v).unwrap());
                assert!(diff < 1e-5 * scale.max(1.0), "{n}x{c} k{k} s{s}: {diff} of {scale}");
            }
        }
    }

    #[test]
    fn matches_candle_conv2d_values_and_gradients() {
        let dev = &Device::Cpu;
        for (c, o, k, s, p, h, w) in
            [(3, 4, 7, 2, 3, 13, 10), (4, 5, 3, 1, 1, 6, 7), (2, 3, 3, 2, 1, 7, 7), (3, 2, 1, 2, 0, 5, 6)]
        {
            let x = Var::randn(0f32, 1f32, (2, c, h, w), dev).unwrap();
            let wt = Var::randn(0f32, 1f32, (o, c, k, k), dev).unwrap();
            let b = Var::randn(0f32, 1f32, o, dev).unwrap();
            let ours = Conv2d::from_parts(wt.as_tensor().clone(), Some(b.as_tensor().clone()), s, p);
            let got = ours.forward(x.as_tensor()).unwrap();
            let want = x
                .as_tensor()
                .conv2d(wt.as_tensor(), p, s, 1, 1)
                .unwrap()
                .broadcast_add(&b.as_tensor().reshape((1, o, 1, 1)).unwrap())
                .unwrap();
            assert_eq!(got.dims(), want.dims());
            assert!(max_diff(&got, &want) < 1e-4, "forward {c} {o} {k} {s} {p}");
            if h != w {
                check_input_gradient_by_differences(&ours, x.as_tensor());
                // candle's own conv2d backward derives the output padding from the height
                // only and fails on this shape: forward parity only
                continue;
            }
            // a loss that weights outputs unevenly, so every gradient entry is exercised
            let weights = Tensor::randn(0f32, 1f32, want.dims(), dev).unwrap();
            let g_ours = (got * &weights).unwrap().sum_all().unwrap().backward().unwrap();
            let g_want = (want * &weights).unwrap().sum_all().unwrap().backward().unwrap();
            for v in [&x, &wt, &b] {
                let d = max_diff(g_ours.get(v).unwrap(), g_want.get(v).unwrap());
                assert!(d < 1e-3, "gradient {c} {o} {k} {s} {p}: {d}");
            }
        }
    }
}
