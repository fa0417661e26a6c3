//! [`keep_freed_heap_memory`]: stop glibc's `malloc` from handing freed heap memory back to the
//! kernel, for processes that run the trainer.
//!
//! A training step allocates and frees tensors of a few to tens of MB (activations, their
//! gradients, candle's gradient sums). glibc trims the top of its heap whenever more than
//! `M_TRIM_THRESHOLD` bytes there are free (by default twice the dynamic mmap threshold), so
//! the next step faults the same pages in again and the kernel zeroes each one: on the `small`
//! preset that was about 137,000 page faults in six steps (37,600 with this setting) and 10-15%
//! of a step's time. Setting
//! the trim threshold to its maximum keeps the freed memory in the heap for the next
//! allocation; the mmap threshold is fixed at glibc's maximum (32 MiB) with it, since setting
//! either turns glibc's dynamic threshold off. Blocks above that threshold would still be
//! mmapped and unmapped at every step (the `paper` preset's activations and im2col columns are
//! 50-150 MB), so `M_MMAP_MAX` is set to 0 as well: the main arena serves them from the heap,
//! which keeps them. On a 2-core Zen 5 that took the `paper` training step at 2 threads from
//! 9.51 to 11.5 frames/s (medians of 5 paired rounds; an unmap in a process of several threads
//! also costs them a TLB shootdown, which may be why 2 threads gained most), with the same
//! peak RSS (about 1 GB). `M_ARENA_MAX` is set to 1 as well: the step runs on a rayon worker
//! ([`crate::on_rayon_worker`]), and a worker's own arena keeps nothing of this: its heaps are
//! 64 MiB regions mapped anew and unmapped whenever they empty, and larger blocks fall back to
//! the main arena only after a failed attempt. The `paper` step at 2 threads faulted about 68K
//! pages with the workers' arenas, 1.0K with the main arena alone (`perf stat -e page-faults`,
//! 1 and 5 steps). Its lock is taken by the workers' few allocations of their own (a task's
//! result, a scratch buffer that grows). It
//! changes no result, only how much freed memory the process keeps (the step's own peak, at
//! most). A no-op outside Linux with glibc; the binaries call it first thing (the `virl` tool,
//! `examples/encoder_speed.rs`). A library that embeds `virl` decides for its own process.

/// Raises glibc's `M_TRIM_THRESHOLD` to its maximum, stops the main arena's mmaps and keeps
/// every thread on the main arena (see the module docs). Returns whether the settings were
/// applied (always `false` off glibc).
pub fn keep_freed_heap_memory() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // Setting either parameter turns glibc's dynamic mmap threshold off, which would leave
        // it at 128 KiB (every larger block mmapped and faulted in anew): so the mmap threshold
        // is set too, to glibc's maximum on 64-bit (32 MiB; blocks above it stay mmapped).
        const MMAP_THRESHOLD_MAX: libc::c_int = 32 << 20;
        // SAFETY: mallopt only changes allocator parameters; it may be called at any time.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD_MAX) == 1
                && libc::mallopt(libc::M_TRIM_THRESHOLD, libc::c_int::MAX) == 1
                && libc::mallopt(libc::M_MMAP_MAX, 0) == 1
                && libc::mallopt(libc::M_ARENA_MAX, 1) == 1
        }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}

#[cfg(test)]
mod tests {
    #[test]
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    fn glibc_accepts_the_setting() {
        assert!(super::keep_freed_heap_memory());
    }
}
