//! One block of [`matmul_into`](super::resnet_inference::matmul_into)'s inner dimension on
//! AVX-512, with the bits of the `gemm` crate's AVX2 kernels.
//!
//! `matmul_into` promises every machine the same sums: each entry's products over a block of
//! at most 512 terms accumulated in order by fused multiply-adds from zero, the block's sum
//! written to the output or added to it (`test_support::blocked_fma_matmul`). The `gemm`
//! crate's AVX2 kernels compute exactly that; its AVX-512 kernels do not (they sum some small
//! products in SIMD lanes), so virl leaves them off. This kernel computes the same chain of
//! fused multiply-adds per entry sixteen entries to a register: the width of a register changes
//! which entries run side by side, never the order of one entry's sums, so it rounds as the
//! AVX2 kernels do, and twice as many entries go through each instruction.
//!
//! As in BLIS, `b`'s columns are packed in zero-padded panels of one or two registers (16 or
//! 32 columns; one for a product of at most 16), and one call of the micro-kernel computes a
//! tile of 8 or 12 rows (whichever pads `m` less; 12 on a tie) by those columns over the whole
//! block (at most 512 terms, so the inner dimension is never split further). `a`'s rows are
//! read in place when they are contiguous (a tile's rows, at most 24 KB, stay in L1 across the
//! column panels), else packed in panels of the tile's rows. With several threads the row
//! panels are shared out; a tile's sums do not depend on which thread computes it.
//! `VIRL_MATMUL=gemm` in the environment turns this kernel off (for comparisons).

use std::arch::x86_64::*;
use std::cell::Cell;
use std::sync::OnceLock;

use rayon::prelude::*;

/// Floats in a register. A tile has at most 12 rows of two registers: 24 accumulators of the
/// 32 registers.
pub(super) const LANES: usize = 16;

/// Whether [`block_product`] runs here: the CPU has AVX-512F and `VIRL_MATMUL` is not `gemm`.
pub(crate) fn available() -> bool {
    static ON: OnceLock<bool> = OnceLock::new();
    *ON.get_or_init(|| {
        std::arch::is_x86_feature_detected!("avx512f") && std::env::var("VIRL_MATMUL").map_or(true, |v| v != "gemm")
    })
}

/// Whether a product goes through the kernel: at least 4 rows, 8 columns and 32K multiply-adds.
/// (A threshold set by hand, not tuned: below it packing weighs more against the products.)
pub(crate) fn worth_it(m: usize, n: usize, k: usize) -> bool {
    m >= 4 && n >= 8 && m * n * k >= 1 << 15
}

thread_local! {
    /// A thread's packing buffer, kept from call to call (taken while in use).
    static SPARE: Cell<Vec<f32>> = const { Cell::new(Vec::new()) };
}

/// `c (m, n) = a (m, k) @ b (k, n)`, or `c += a @ b` when `read_c`, `c` row-major with row
/// stride `n`, `a` and `b` as (pointer, row stride, column stride); each entry's `k` products
/// summed in order by fused multiply-adds from zero, then written or added to `c`.
///
/// # Safety
/// [`available`] must hold; `a` and `b` must be valid for reads at every index their strides
/// reach for `(m, k)` and `(k, n)`; `c` valid for `m * n` writes (and reads of initialised
/// values when `read_c`) and aliasing neither.
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn block_product(
    m: usize,
    n: usize,
    k: usize,
    a: (*const f32, usize, usize),
    b: (*const f32, usize, usize),
    c: *mut f32,
    read_c: bool,
    threads: usize,
) {
    let regs = if n <= LANES { 1 } else { 2 };
    let rows = tile_rows(m);
    let in_place = a.2 == 1;
    let (nr, m_panels) = (regs * LANES, m.div_ceil(rows));
    let (a_len, b_len) = (if in_place { 0 } else { m_panels * rows * k }, n.div_ceil(nr) * nr * k);
    // the packing below overwrites all of it: zeroed only where the spare grows
    let mut buf = SPARE.take();
    if buf.len() < a_len + b_len {
        buf.resize(a_len + b_len, 0.0);
    }
    let (pa, pb) = buf[..a_len + b_len].split_at_mut(a_len);
    // SAFETY: the caller's contract on `a` and `b`.
    unsafe {
        pack_b(n, k, nr, b, pb);
        if !in_place {
            pack_a(m, k, rows, a, pa);
        }
    }
    let job = Job { m, n, k, a, pa, pb, c: c as usize, read_c };
    let run: fn(&Job<'_>, usize) = match (rows, regs, in_place) {
        (8, 1, true) => panel::<8, 1, false>,
        (8, 1, false) => panel::<8, 1, true>,
        (8, _, true) => panel::<8, 2, false>,
        (8, _, false) => panel::<8, 2, true>,
        (_, 1, true) => panel::<12, 1, false>,
        (_, 1, false) => panel::<12, 1, true>,
        (_, _, true) => panel::<12, 2, false>,
        (_, _, false) => panel::<12, 2, true>,
    };
    for_each_row_panel(m_panels, threads, |p| run(&job, p));
    SPARE.set(buf);
}

/// Rows of a tile for a product of `m` rows: 8 or 12, whichever pads `m` less (12 on a tie).
/// Which rows run together never changes an entry's sums.
pub(super) fn tile_rows(m: usize) -> usize {
    if m.next_multiple_of(8) < m.next_multiple_of(12) {
        8
    } else {
        12
    }
}

/// `run(p)` for every row panel `p < m_panels`: shared out in parallel with several threads
/// and panels (each panel writes its own rows), else in order on this thread.
pub(super) fn for_each_row_panel(m_panels: usize, threads: usize, run: impl Fn(usize) + Sync + Send) {
    if threads > 1 && m_panels > 1 {
        (0..m_panels).into_par_iter().with_min_len(m_panels.div_ceil(4 * threads)).for_each(run);
    } else {
        (0..m_panels).for_each(run);
    }
}

/// One product's operands: `a` in place or packed (`pa`), `b` packed (`pb`), `c`'s address.
struct Job<'a> {
    m: usize,
    n: usize,
    k: usize,
    a: (*const f32, usize, usize),
    pa: &'a [f32],
    pb: &'a [f32],
    c: usize,
    read_c: bool,
}

// SAFETY: `a` is only read, and each row panel writes its own rows of `c`.
unsafe impl Sync for Job<'_> {}

/// Row panel `panel` (`ROWS` rows of `c`) of a product over every column panel of `REGS`
/// registers.
fn panel<const ROWS: usize, const REGS: usize, const PACKED: bool>(job: &Job<'_>, panel: usize) {
    let (m, n, k) = (job.m, job.n, job.k);
    let (r0, h, nr) = (panel * ROWS, (m - panel * ROWS).min(ROWS), REGS * LANES);
    // row `r` of the tile: row `r0 + r` of `a` (the last row again past `m`: computed, not
    // written), or row `r` of the packed panel
    let a_rows: [*const f32; ROWS] = std::array::from_fn(|r| {
        if PACKED {
            job.pa[panel * ROWS * k + r..].as_ptr()
        } else {
            // SAFETY: row `r0 + min(r, h - 1) < m` of `a` (the caller's contract).
            unsafe { job.a.0.add((r0 + r.min(h - 1)) * job.a.1) }
        }
    });
    for (q, b_panel) in job.pb.chunks(nr * k).enumerate() {
        let c0 = q * nr;
        // SAFETY: AVX-512F is present ([`available`]); the tile's rows `r0..r0 + h` and
        // columns `c0..c0 + w` lie inside `c`, which no other panel writes; the row pointers
        // reach `k` columns of `a` or of the packed panel.
        unsafe {
            let out = (job.c as *mut f32).add(r0 * n + c0);
            tile::<ROWS, REGS, PACKED>(k, a_rows, b_panel.as_ptr(), out, n, h, (n - c0).min(nr), job.read_c)
        }
    }
}

/// `b (k, n)` into panels of `nr` columns, each `k` rows of `nr` floats (zeros past `n`).
///
/// # Safety
/// `b` valid for reads at every index its strides reach for `(k, n)`.
unsafe fn pack_b(n: usize, k: usize, nr: usize, b: (*const f32, usize, usize), out: &mut [f32]) {
    let (p, rs, cs) = b;
    for (q, panel) in out.chunks_mut(nr * k).enumerate() {
        let (c0, w) = (q * nr, (n - q * nr).min(nr));
        for (t, row) in panel.chunks_mut(nr).enumerate() {
            // SAFETY: row `t < k`, columns `c0..c0 + w` within `n` (the caller's contract).
            unsafe {
                let src = p.add(t * rs + c0 * cs);
                if cs == 1 {
                    std::ptr::copy_nonoverlapping(src, row.as_mut_ptr(), w);
                } else {
                    for (j, d) in row[..w].iter_mut().enumerate() {
                        *d = *src.add(j * cs);
                    }
                }
            }
            row[w..].fill(0.0);
        }
    }
}

/// `a (m, k)` into panels of `rows` rows, each `k` columns of `rows` floats (zeros past `m`).
///
/// # Safety
/// `a` valid for reads at every index its strides reach for `(m, k)`.
unsafe fn pack_a(m: usize, k: usize, rows: usize, a: (*const f32, usize, usize), out: &mut [f32]) {
    let (p, rs, cs) = a;
    for (panel_i, panel) in out.chunks_mut(rows * k).enumerate() {
        let (r0, h) = (panel_i * rows, (m - panel_i * rows).min(rows));
        for (t, col) in panel.chunks_mut(rows).enumerate() {
            // SAFETY: rows `r0..r0 + h` within `m`, column `t < k`.
            unsafe {
                if rs == 1 {
                    std::ptr::copy_nonoverlapping(p.add(r0 + t * cs), col.as_mut_ptr(), h);
                } else {
                    for (r, d) in col[..h].iter_mut().enumerate() {
                        *d = *p.add((r0 + r) * rs + t * cs);
                    }
                }
            }
            col[h..].fill(0.0);
        }
    }
}

/// One tile of `ROWS` rows and `REGS` registers of columns over `k` terms: row `r` of `a` at
/// `a_rows[r]`, its columns `ROWS` floats apart when `PACKED`, else 1; `b` a packed column
/// panel (`REGS * 16` floats a row); the first `h` rows and `w` columns written to `c` (row
/// stride `ldc`), added when `read_c`.
///
/// # Safety
/// AVX-512F present; each row pointer valid for `k` columns, `b` for
/// `k * REGS * 16` floats; `c` valid for the `h x w` entries (initialised when `read_c`).
#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
unsafe fn tile<const ROWS: usize, const REGS: usize, const PACKED: bool>(
    k: usize,
    a_rows: [*const f32; ROWS],
    b: *const f32,
    c: *mut f32,
    ldc: usize,
    h: usize,
    w: usize,
    read_c: bool,
) {
    let acs = if PACKED { ROWS } else { 1 };
    let mut acc = [[_mm512_setzero_ps(); REGS]; ROWS];
    for t in 0..k {
        // SAFETY: `t < k` (the rows' and the panel's lengths).
        unsafe {
            let bt = b.add(t * REGS * LANES);
            let bv: [__m512; REGS] = std::array::from_fn(|j| _mm512_loadu_ps(bt.add(j * LANES)));
            for (row, &ar) in acc.iter_mut().zip(&a_rows) {
                let x = _mm512_set1_ps(*ar.add(t * acs));
                for (acc, &bj) in row.iter_mut().zip(&bv) {
                    *acc = _mm512_fmadd_ps(x, bj, *acc);
                }
            }
        }
    }
    // SAFETY: the caller's contract on `c`.
    unsafe { store_tile(&acc, c, ldc, h, w, read_c) }
}

/// Writes (adds, when `read_c`) the first `h` rows and `w` columns of a tile's sums to `c`
/// (row stride `ldc`).
///
/// # Safety
/// AVX-512F present; `c` valid for the `h x w` entries (initialised when `read_c`).
#[target_feature(enable = "avx512f")]
#[inline]
pub(super) unsafe fn store_tile<const ROWS: usize, const REGS: usize>(
    acc: &[[__m512; REGS]; ROWS],
    c: *mut f32,
    ldc: usize,
    h: usize,
    w: usize,
    read_c: bool,
) {
    let bits = |n: usize| if n >= LANES { 0xffffu16 } else { (1u16 << n) - 1 };
    for (r, row) in acc.iter().take(h).enumerate() {
        for (j, &v) in row.iter().enumerate() {
            let mask: __mmask16 = bits(w.saturating_sub(j * LANES));
            // SAFETY: row `r < h`; the mask covers columns `< w` only (none for a register
            // past `w`, whose address is then only formed, never accessed).
            unsafe {
                let p = c.wrapping_add(r * ldc + j * LANES);
                let v = if read_c { _mm512_add_ps(_mm512_maskz_loadu_ps(mask, p), v) } else { v };
                _mm512_mask_storeu_ps(p, mask, v);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::test_support::blocked_fma_matmul as reference;
    use virl_rng::SeededRng;

    /// The kernel's sums are `blocked_fma_matmul`'s to the bit (one block of at most 512
    /// terms), for every edge of the tiles, both tile widths (one register of columns up to
    /// 16), both layouts of `a`, strided `b`, and with or without adding to `c`; on one thread
    /// and three. Skipped (and says so) without AVX-512F.
    #[test]
    fn a_block_sums_as_blocked_fma_matmul_to_the_bit() {
        if !std::arch::is_x86_feature_detected!("avx512f") {
            eprintln!("no AVX-512F on this CPU: the AVX-512 product is not run here");
            return;
        }
        let mut rng = SeededRng::seed(11);
        for &(m, n, k, accumulate, a_transposed, b_transposed) in &[
            (1usize, 1usize, 1usize, false, false, false),
            (12, 32, 64, false, false, false),
            (13, 33, 7, true, false, false),
            (11, 31, 512, false, true, false),
            (64, 784, 288, false, false, false),
            (25, 70, 300, true, false, true),
            (576, 64, 49, true, true, false),
            (100, 17, 511, false, true, true),
            (40, 16, 300, true, false, false),
            (7, 9, 64, false, true, true),
            (512, 16, 288, false, false, false),
            (16, 256, 144, false, false, false),
            (40, 100, 33, true, true, false),
            (64, 40, 90, false, true, false),
        ] {
            let a: Vec<f32> = (0..m * k).map(|_| rng.uniform(-0.5, 0.5)).collect();
            let b: Vec<f32> = (0..k * n).map(|_| rng.uniform(-0.5, 0.5)).collect();
            let c0: Vec<f32> = (0..m * n).map(|_| rng.uniform(-1.0, 1.0)).collect();
            let (ars, acs) = if a_transposed { (1, m) } else { (k, 1) };
            // the reference reads `b` row-major: give it the same matrix
            let b_rm: Vec<f32> =
                if b_transposed { (0..k * n).map(|i| b[(i % n) * k + i / n]).collect() } else { b.clone() };
            let (brs, bcs) = if b_transposed { (1, k) } else { (n, 1) };
            let mut want = c0.clone();
            reference(m, n, k, (&a, ars, acs), &b_rm, &mut want, accumulate);
            for threads in [1, 3] {
                let mut got = c0.clone();
                rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap().install(|| unsafe {
                    block_product(
                        m,
                        n,
                        k,
                        (a.as_ptr(), ars, acs),
                        (b.as_ptr(), brs, bcs),
                        got.as_mut_ptr(),
                        accumulate,
                        threads,
                    )
                });
                let differ = got.iter().zip(&want).filter(|(g, w)| g.to_bits() != w.to_bits()).count();
                assert_eq!(differ, 0, "{m}x{n}x{k} (accumulate {accumulate}, {threads} threads): {differ} differ");
            }
        }
    }
}
