//! [`on_rayon_worker`]: run a training step on one of rayon's worker threads instead of the
//! calling thread.
//!
//! A training step is a sequence of a few hundred operations, each parallel on rayon's pool
//! (the convolutions' chunks, the BatchNorm's planes, candle's products) or serial (candle's
//! gradient store, the graph transformer, the loss). Called from a thread outside the pool, as
//! the `virl` tool's and Python's are, every parallel operation hands its work to the pool,
//! wakes a worker, waits for the last one to finish and is woken in turn: two thread wake-ups
//! per operation, while the workers sleep through the serial parts. On a worker, an operation
//! starts at once on the thread that reaches it and only the others are woken. Even at one
//! thread some of candle's own operations hand their work to the pool (its `conv2d`, which
//! the decoder's upsampling's gradient runs on): the `small` step at 1 thread made about 95
//! context switches a step from the calling thread, 2 from a worker (`perf stat`, 60 steps).
//!
//! Measured on a 2-core Zen 5 by alternating steps on the calling thread and on a worker in one
//! process (`examples/encoder_speed.rs`, both with one malloc arena), the ratio of the medians,
//! a worker's step against the calling thread's:
//! `small` at 2 threads 0.937 and 0.921 (29 and 34 of 40 pairs faster), `paper` at 2 threads
//! 0.946 twice (9 of 12 each), `small` at 1 thread 0.915 and 0.842 (21 and 23 of 30), `paper`
//! at 1 thread 0.997 (4 pairs); two identical steps alternated the same way gave 1.00 to 1.02.
//! With glibc's default allocator settings (a Python process): `small` 0.817, `paper` 0.913
//! at 2 threads.
//!
//! The step's tensors are then allocated on a worker, in one of glibc's secondary arenas, which
//! return a heap to the kernel whenever it empties: the `paper` step faulted 68K pages instead
//! of 3.4K, and a step on a worker was slower than on the calling thread (1.04, 0 of 5 pairs).
//! [`crate::keep_freed_heap_memory`] therefore keeps every thread on the main arena.
//!
//! Results do not change: what a task computes is fixed by the shapes, not by the thread that
//! runs it ([`crate::nn`]'s `parallel_tasks`), and the digests of `examples/encoder_speed.rs`
//! stayed the same at 1 and 2 threads. A worker's stack is smaller than the main thread's
//! (2 MiB by default); the `paper` step, candle's recursive walk of its graph included, ran
//! with 128 KiB.

/// Runs `f` on one of the current rayon pool's workers (the global pool outside any), the
/// calling thread waiting for it; directly when called on a worker already. A panic in `f`
/// reaches the caller.
pub fn on_rayon_worker<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    // `scope` runs its body in place on a worker, and on a worker of the global pool from
    // outside any pool
    rayon::scope(|_| f())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runs_on_a_worker_of_the_current_pool_and_returns_its_value() {
        assert!(rayon::current_thread_index().is_none(), "the test thread is not a worker");
        let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
        let caller = std::thread::current().id();
        // outside any pool: on a worker of the global pool, not the caller
        let (index, thread) = on_rayon_worker(|| (rayon::current_thread_index(), std::thread::current().id()));
        assert!(index.is_some());
        assert_ne!(thread, caller);
        // inside a pool: on that pool's worker, in place
        let got = pool.install(|| {
            let here = std::thread::current().id();
            on_rayon_worker(|| (rayon::current_num_threads(), std::thread::current().id() == here))
        });
        assert_eq!(got, (2, true));
    }

    #[test]
    fn a_panic_reaches_the_caller() {
        let r = std::panic::catch_unwind(|| on_rayon_worker(|| panic!("in the step")));
        assert!(r.is_err());
    }
}
