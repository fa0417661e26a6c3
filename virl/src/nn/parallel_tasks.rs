//! Tasks of one operation on rayon's pool (candle's threads): the chunks of images of a
//! convolution, the planes of an elementwise pass. A task runs its matrix products on its own
//! thread ([`single_threaded`]): the small products of one chunk parallelise worse than the
//! chunks do. What a task computes never depends on the number of threads (the partition into
//! tasks is fixed by the shapes alone), so results are the same on any machine.

use std::cell::Cell;
use std::mem::MaybeUninit;

use rayon::prelude::*;

thread_local! {
    /// Set while a thread runs one of several tasks in parallel: its products stay on it.
    static IN_TASK: Cell<bool> = const { Cell::new(false) };
}

/// The threads a matrix product may use here: 1 inside a parallel task, else candle's count.
pub(crate) fn product_threads() -> usize {
    if IN_TASK.get() {
        1
    } else {
        candle_core::utils::get_num_threads()
    }
}

/// Runs `f` with this thread's products on this thread alone.
pub(crate) fn single_threaded<R>(f: impl FnOnce() -> R) -> R {
    let before = IN_TASK.replace(true);
    let r = f();
    IN_TASK.set(before);
    r
}

/// Whether [`map_tasks`] would run tasks in parallel here.
pub(crate) fn parallel_here() -> bool {
    !IN_TASK.get() && rayon::current_num_threads() > 1
}

/// Planes of `hw` entries an elementwise task takes: about 32K entries, at least one plane.
pub(crate) fn planes_per_task(hw: usize) -> usize {
    ((1 << 15) / hw.max(1)).max(1)
}

/// `buf` cut into slabs of `per_task` units of `unit` entries (the last one shorter), each
/// with the index of its first unit: the items of [`map_tasks`] over the images or planes of
/// an array.
pub(crate) fn slabs<T>(buf: &mut [T], unit: usize, per_task: usize) -> Vec<(usize, &mut [T])> {
    buf.chunks_mut((unit * per_task).max(1)).enumerate().map(|(i, s)| (i * per_task, s)).collect()
}

/// `slab` in runs of `run` entries (the last one shorter), run `k` set to `value(k)`, as
/// initialised floats: a task's first write to its slab of an output allocated without zeroing
/// (a plane's bias, or zeros).
pub(crate) fn init_slab(slab: &mut [MaybeUninit<f32>], run: usize, mut value: impl FnMut(usize) -> f32) -> &mut [f32] {
    for (k, part) in slab.chunks_mut(run.max(1)).enumerate() {
        let v = value(k);
        for d in part {
            d.write(v);
        }
    }
    // SAFETY: every entry of the slab was written just above.
    unsafe { std::slice::from_raw_parts_mut(slab.as_mut_ptr().cast::<f32>(), slab.len()) }
}

/// `f` of every item, in order of the items: in parallel on rayon's pool when it has several
/// threads (each task [`single_threaded`]), else one after the other.
pub(crate) fn map_tasks<T: Send, R: Send>(items: Vec<T>, f: impl Fn(T) -> R + Sync + Send) -> Vec<R> {
    if items.len() > 1 && parallel_here() {
        items.into_par_iter().map(|it| single_threaded(|| f(it))).collect()
    } else {
        items.into_iter().map(f).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tasks_keep_their_order_and_run_their_products_on_one_thread() {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(3).build().unwrap();
        let got = pool.install(|| map_tasks((0..50).collect(), |i: usize| (i * i, product_threads())));
        assert_eq!(got.iter().map(|r| r.0).collect::<Vec<_>>(), (0..50).map(|i| i * i).collect::<Vec<_>>());
        assert!(got.iter().all(|r| r.1 == 1));
        assert!(!IN_TASK.get(), "the flag is restored");
    }
}
