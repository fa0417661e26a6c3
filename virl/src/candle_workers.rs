//! [`park_idle_candle_workers`]: let candle's elementwise worker threads sleep as soon as they
//! run out of work instead of spinning, for processes that run the trainer on few cores.
//!
//! candle 0.11 runs an elementwise op of at least 64K entries (an add of two gradients, a
//! ReLU's mask, a scale) on its own pool of `RAYON_NUM_THREADS - 1` threads (`candle-bp-*`),
//! beside the rayon pool that gemm and virl's convolutions use. After each op a worker spins
//! for `CANDLE_BARRIER_POOL_SPIN_LIMIT` rounds (25,000 by default) before it parks. On a
//! 2-core machine that spinning competes with the two rayon threads of the next convolution:
//! a profile of the `small` training step at 2 threads (`perf record`, 30 steps) had the
//! `candle-bp-0` thread on the CPU for 10% of all samples, 9 of them spinning; with the limit
//! at 1, 1% of them. The step's wall time on an otherwise idle machine moved within that
//! machine's noise (6 of 6 paired `small` rounds faster in one run, no difference over 12 in
//! another; virl/README.md): the gain is the CPU left to whatever runs beside the trainer.
//! Waking a parked worker costs a futex call per op, nothing against an op of 64K entries.
//!
//! It changes no result (each entry of an elementwise op is computed alone), and nothing at
//! one thread (there is no worker then). candle reads the variable once, when its pool first
//! starts, so this must run before the first large elementwise op; the binaries call it first
//! thing (the `virl` tool, `examples/encoder_speed.rs`), and the Python extension when it is
//! imported. A value the user set is kept.

/// The environment variable candle's elementwise pool reads its spin limit from.
pub const SPIN_LIMIT_VAR: &str = "CANDLE_BARRIER_POOL_SPIN_LIMIT";

/// candle's own default for [`SPIN_LIMIT_VAR`] (`DEFAULT_BARRIER_POOL_SPIN_LIMIT`).
pub const CANDLE_DEFAULT_SPIN_LIMIT: u32 = 25_000;

/// The spin limit [`park_idle_candle_workers`] sets: park after one round.
pub const PARKED_SPIN_LIMIT: u32 = 1;

/// Sets [`SPIN_LIMIT_VAR`] to [`PARKED_SPIN_LIMIT`] unless it is set already, and returns the
/// limit candle will use (a value it cannot parse means its default, as candle reads it).
///
/// Call it before any other thread reads the environment (first thing in `main`, or when a
/// module is imported): it writes the process environment.
pub fn park_idle_candle_workers() -> u32 {
    match std::env::var(SPIN_LIMIT_VAR) {
        Ok(v) => v.parse().unwrap_or(CANDLE_DEFAULT_SPIN_LIMIT),
        Err(_) => {
            std::env::set_var(SPIN_LIMIT_VAR, PARKED_SPIN_LIMIT.to_string());
            PARKED_SPIN_LIMIT
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sets_the_limit_once_and_keeps_a_users_value() {
        // (the only test of this crate that writes the environment)
        std::env::remove_var(SPIN_LIMIT_VAR);
        assert_eq!(park_idle_candle_workers(), PARKED_SPIN_LIMIT);
        assert_eq!(std::env::var(SPIN_LIMIT_VAR).as_deref(), Ok("1"));
        std::env::set_var(SPIN_LIMIT_VAR, "777");
        assert_eq!(park_idle_candle_workers(), 777);
        assert_eq!(std::env::var(SPIN_LIMIT_VAR).as_deref(), Ok("777"));
        std::env::set_var(SPIN_LIMIT_VAR, "many");
        assert_eq!(park_idle_candle_workers(), CANDLE_DEFAULT_SPIN_LIMIT);
        std::env::remove_var(SPIN_LIMIT_VAR);
    }
}
