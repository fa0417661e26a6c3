//! The product `W @ im2col(x)` of one image of a stride-1 convolution that keeps the map's size
//! (every 3x3 with padding 1 of the ResNet's blocks), with the columns read from the image
//! itself instead of written out first, on AVX-512.
//!
//! Row `(ky, kx, ci)` of such a convolution's columns is plane `ci` of the image shifted by
//! `d = (ky - p) * w + kx - p` entries, with zeros where the shift reaches the padding. So
//! where `matmul_avx512`'s kernel loads 32 columns of a packed panel, [`matmul_shifted`] loads
//! the 32 entries of the plane at `d` past the tile's first position, masked to zero where a
//! position's input lies in the padding (a masked-out lane is not read). No columns are written
//! (im2col) and none copied into panels (the kernel's packing; the two were 15% of the samples
//! of the `paper` preset's training step in a profile, over all the convolutions' products).
//! The training convolution takes it for the forward pass's products and the input gradient's
//! of one-image chunks. The tile, its sums and the blocks of the inner dimension are the packed
//! kernel's, so the bits are [`matmul`]'s of the columns (tested).
//!
//! Its masked loads are unaligned, where the packed panels are not; measured against im2col,
//! packing and the product (a throwaway timing, 1 thread, best of 8 alternating), it took
//! 0.77x the time at the `paper` preset's 28x28 maps (64 channels), 0.90x at 14x14 (128),
//! 0.91x at 7x7 (256), 0.63x-0.73x at `small`'s 8x8 (32) and 1.00x-1.03x at its 16x16 (16).
//!
//! [`matmul`]: super::resnet_inference::matmul

use std::arch::x86_64::*;
use std::cell::Cell;
use std::mem::MaybeUninit;

use crate::nn::matmul_avx512::{for_each_row_panel, store_tile, tile_rows, LANES};
use crate::nn::parallel_tasks::product_threads;
use crate::nn::resnet_inference::matmul_k_blocks;

/// Columns a tile covers: two registers.
const NR: usize = 2 * LANES;

thread_local! {
    /// A thread's tile masks, kept from call to call (taken while in use).
    static SPARE_MASKS: Cell<Vec<[__mmask16; 2]>> = const { Cell::new(Vec::new()) };
}

/// One image `(c, h, w)` of a stride-1 convolution with a `k x k` kernel and padding `pad`
/// that keeps the size (`2 * pad + 1 == k`): its columns `(k*k*c, h*w)`, rows `(ky, kx, ci)`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ShiftedImage<'a> {
    pub(crate) x: &'a [f32],
    pub(crate) c: usize,
    pub(crate) h: usize,
    pub(crate) w: usize,
    pub(crate) k: usize,
    pub(crate) pad: usize,
}

impl ShiftedImage<'_> {
    /// Positions (columns) of the image.
    fn positions(&self) -> usize {
        self.h * self.w
    }

    /// For the tile at positions `pos0..pos0 + 32`, the lanes whose input lies inside the
    /// image at each kernel offset `(ky, kx)` (two masks of 16 lanes each), appended to `out`
    /// offset by offset. Positions go row by row without a division per lane (a division per
    /// lane and offset cost more than the whole product on the `small` preset's 16x16 maps).
    fn push_masks(&self, pos0: usize, out: &mut Vec<[__mmask16; 2]>) {
        let (h, w, k, pad) = (self.h, self.w, self.k, self.pad);
        // each lane's (row, column), or none past the last position
        let mut at = [None; NR];
        let (mut y, mut x) = (pos0 / w, pos0 % w);
        for lane in at.iter_mut() {
            if y < h {
                *lane = Some((y, x));
            }
            x += 1;
            if x == w {
                (x, y) = (0, y + 1);
            }
        }
        for ky in 0..k {
            for kx in 0..k {
                let mut m = [0u16; 2];
                for (j, lane) in at.iter().enumerate() {
                    let inside = lane.is_some_and(|(y, x)| {
                        (y + ky).checked_sub(pad).is_some_and(|v| v < h)
                            && (x + kx).checked_sub(pad).is_some_and(|v| v < w)
                    });
                    m[j / LANES] |= u16::from(inside) << (j % LANES);
                }
                out.push(m);
            }
        }
    }
}

/// Whether [`matmul_shifted`] runs an `(m, k*k*c) @ (k*k*c, h*w)` product here: the AVX-512
/// kernel would run it, the convolution keeps the size at stride 1, and the map has more than
/// one register of positions.
pub(crate) fn shifted_here(m: usize, img: &ShiftedImage<'_>) -> bool {
    let kk = img.k * img.k * img.c;
    2 * img.pad + 1 == img.k
        && img.positions() > LANES
        && img.x.len() == img.c * img.positions()
        && super::resnet_inference::matmul_on_avx512(m, img.positions(), kk)
}

/// `out (m, h*w) = a (m, k*k*c) @ im2col(img)`, `a` row-major, written whole: the sums of
/// [`matmul`](super::resnet_inference::matmul) of the columns (each block of the inner
/// dimension from zero, the blocks added in turn). Only where [`shifted_here`] holds.
pub(crate) fn matmul_shifted<'o>(
    m: usize,
    a: &[f32],
    img: &ShiftedImage<'_>,
    out: &'o mut [MaybeUninit<f32>],
) -> &'o mut [f32] {
    assert!(shifted_here(m, img), "matmul: no shifted product here");
    let (kk, n) = (img.k * img.k * img.c, img.positions());
    assert!(a.len() >= m * kk && out.len() >= m * n, "matmul: buffers too small");
    let rows = tile_rows(m);
    let (m_panels, n_panels) = (m.div_ceil(rows), n.div_ceil(NR));
    // each tile's masks, kernel offset by kernel offset: `[panel * k*k + (ky * k + kx)]` (in
    // this thread's spare, kept from call to call: a call per image and convolution)
    let mut masks = SPARE_MASKS.take();
    masks.clear();
    for q in 0..n_panels {
        img.push_masks(q * NR, &mut masks);
    }
    let c = out.as_mut_ptr().cast::<f32>() as usize;
    let threads = product_threads();
    for (k0, kb) in matmul_k_blocks(kk) {
        let job = Job { m, kk, k0, kb, a, img: *img, masks: &masks, c, read_c: k0 > 0 };
        let run: fn(&Job<'_>, usize) = if rows == 8 { panel::<8> } else { panel::<12> };
        for_each_row_panel(m_panels, threads, |p| run(&job, p));
    }
    SPARE_MASKS.set(masks);
    // SAFETY: the first block wrote all `m * n` entries (every tile of every row panel).
    unsafe { std::slice::from_raw_parts_mut(out.as_mut_ptr().cast::<f32>(), m * n) }
}

/// One block `k0..k0 + kb` of the inner dimension of a shifted product.
struct Job<'a> {
    m: usize,
    kk: usize,
    k0: usize,
    kb: usize,
    a: &'a [f32],
    img: ShiftedImage<'a>,
    masks: &'a [[__mmask16; 2]],
    c: usize,
    read_c: bool,
}

/// Row panel `panel` (`ROWS` rows of the output) over every tile of positions.
fn panel<const ROWS: usize>(job: &Job<'_>, panel: usize) {
    let (m, n, taps) = (job.m, job.img.positions(), job.img.k * job.img.k);
    let (r0, h) = (panel * ROWS, (m - panel * ROWS).min(ROWS));
    // row `r` of the tile: row `r0 + r` of `a` from column `k0` (the last row again past
    // `m`: computed, not written)
    let a_rows: [&[f32]; ROWS] = std::array::from_fn(|r| {
        let row = r0 + r.min(h - 1);
        &job.a[row * job.kk + job.k0..row * job.kk + job.k0 + job.kb]
    });
    for q in 0..n.div_ceil(NR) {
        let c0 = q * NR;
        // SAFETY: AVX-512F is present (`shifted_here`); the tile's rows `r0..r0 + h` and
        // columns `c0..c0 + w` lie inside the output (`m * n` entries), which no other panel
        // writes; the masks are this tile's.
        unsafe {
            let out = (job.c as *mut f32).add(r0 * n + c0);
            tile::<ROWS>(job, &a_rows, c0, &job.masks[q * taps..(q + 1) * taps], out, h, (n - c0).min(NR));
        }
    }
}

/// One tile: `ROWS` rows by the 32 positions from `pos0`, over the job's block of the inner
/// dimension, each row's products summed in order by fused multiply-adds from zero (as
/// `matmul_avx512`'s tile), then written or added to `out` (row stride: the positions).
///
/// # Safety
/// AVX-512F present; `out` valid for the `h x w` entries (initialised when the job reads them).
#[target_feature(enable = "avx512f")]
unsafe fn tile<const ROWS: usize>(
    job: &Job<'_>,
    a_rows: &[&[f32]; ROWS],
    pos0: usize,
    masks: &[[__mmask16; 2]],
    out: *mut f32,
    h: usize,
    w: usize,
) {
    let ShiftedImage { x, c, w: width, k, pad, .. } = job.img;
    let hw = job.img.positions();
    let mut acc = [[_mm512_setzero_ps(); 2]; ROWS];
    // the block's terms kernel offset by kernel offset, channel by channel within one
    let (mut t, mut tap, mut ci) = (0, job.k0 / c, job.k0 % c);
    while t < job.kb {
        let run = (c - ci).min(job.kb - t);
        let (ky, kx) = (tap / k, tap % k);
        let [m0, m1] = masks[tap];
        // plane `ci`'s entry at the tile's first position shifted by the kernel offset, then
        // the next plane's: a lane is read only when its mask is set, and then its entry lies
        // inside the plane
        let at = (ci * hw + pos0 + ky * width + kx) as isize - (pad * width + pad) as isize;
        let mut base = x.as_ptr().wrapping_offset(at);
        for tt in t..t + run {
            // SAFETY: every set lane's entry lies inside `x` (the masks); masked-out lanes are
            // not accessed; `tt < kb` is inside each row of `a`.
            unsafe {
                let b0 = _mm512_maskz_loadu_ps(m0, base);
                let b1 = _mm512_maskz_loadu_ps(m1, base.wrapping_add(LANES));
                for (row, ar) in acc.iter_mut().zip(a_rows) {
                    let v = _mm512_set1_ps(*ar.get_unchecked(tt));
                    row[0] = _mm512_fmadd_ps(v, b0, row[0]);
                    row[1] = _mm512_fmadd_ps(v, b1, row[1]);
                }
            }
            base = base.wrapping_add(hw);
        }
        (t, tap, ci) = (t + run, tap + 1, 0);
    }
    // SAFETY: the caller's contract on `out`.
    unsafe { store_tile(&acc, out, hw, h, w, job.read_c) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::resnet_inference::matmul;
    use virl_rng::SeededRng;

    /// im2col's columns of a stride-1, size-keeping convolution, built entry by entry.
    fn columns(img: &ShiftedImage<'_>) -> Vec<f32> {
        let ShiftedImage { x, c, h, w, k, pad } = *img;
        let mut cols = vec![0f32; k * k * c * h * w];
        for ky in 0..k {
            for kx in 0..k {
                for ci in 0..c {
                    for y in 0..h {
                        for xx in 0..w {
                            let (iy, ix) = ((y + ky).checked_sub(pad), (xx + kx).checked_sub(pad));
                            if let (Some(iy), Some(ix)) = (iy, ix) {
                                if iy < h && ix < w {
                                    cols[((ky * k + kx) * c + ci) * h * w + y * w + xx] = x[(ci * h + iy) * w + ix];
                                }
                            }
                        }
                    }
                }
            }
        }
        cols
    }

    /// The shifted product equals `matmul` of the written-out columns to the bit: 8- and
    /// 12-row tiles, partial tiles of rows and positions, one to three blocks of the inner
    /// dimension (a block boundary inside a kernel offset), 3x3 and 5x5 kernels, on one thread
    /// and three.
    #[test]
    fn the_shifted_product_gives_matmul_of_the_columns_to_the_bit() {
        let probe = ShiftedImage { x: &[0.0; 64 * 9], c: 64, h: 3, w: 3, k: 3, pad: 1 };
        if !shifted_here(64, &ShiftedImage { h: 6, w: 6, x: &[0.0; 64 * 36], ..probe }) {
            eprintln!("no AVX-512 product on this CPU: the shifted product is not used here");
            return;
        }
        let mut rng = SeededRng::seed(3);
        for &(m, c, h, w, k) in &[
            (64usize, 64usize, 28usize, 28usize, 3usize),
            (13, 8, 7, 9, 3),
            (24, 60, 5, 6, 3),
            (8, 7, 6, 11, 5),
            (40, 130, 4, 5, 3),
        ] {
            let x: Vec<f32> = (0..c * h * w).map(|_| rng.uniform(-1.0, 1.0)).collect();
            let img = ShiftedImage { x: &x, c, h, w, k, pad: k / 2 };
            let kk = k * k * c;
            let a: Vec<f32> = (0..m * kk).map(|_| rng.uniform(-1.0, 1.0)).collect();
            let cols = columns(&img);
            let mut want = vec![0f32; m * h * w];
            matmul(m, h * w, kk, (&a, kk, 1), (&cols, h * w, 1), &mut want);
            for threads in [1, 3] {
                let mut got = vec![MaybeUninit::new(f32::NAN); m * h * w];
                let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
                let got = pool.install(|| matmul_shifted(m, &a, &img, &mut got).to_vec());
                let differ = got.iter().zip(&want).filter(|(g, w)| g.to_bits() != w.to_bits()).count();
                assert_eq!(differ, 0, "{m} x ({k}x{k}x{c}) x {h}x{w}, {threads} threads: {differ} differ");
            }
        }
    }
}
