//! [`MissedDetections`]: the paper's detection-failure ablation (appendix A.5), for any method.
//!
//! Each object of each frame is dropped independently with probability `p`; the draws come from
//! the workspace's portable PCG ([`virl_rng::SeededRng`]), one uniform per object in box order,
//! and none at all when `p = 0` (so a run without the ablation draws nothing). What "dropped"
//! means is the featurizer's: VIRL zeroes the object's masked frame and its edges, GraphIRL zeroes
//! its box row; a method that sees whole frames uses no detections and ignores the draws.
//!
//! ```
//! use virl::MissedDetections;
//! let mut all = MissedDetections::none();
//! assert_eq!(all.draw(3), vec![true, true, true]);
//! let mut half = MissedDetections::new(0.5, 7).unwrap();
//! let kept = (0..1000).map(|_| half.draw(1)[0]).filter(|&d| d).count();
//! assert!((430..570).contains(&kept));
//! ```

use virl_rng::SeededRng;

use crate::error::{Result, VirlError};

/// Which objects of a frame the detector "found".
#[derive(Debug, Clone)]
pub struct MissedDetections {
    p: f64,
    rng: SeededRng,
}

impl MissedDetections {
    /// Every object is detected.
    pub fn none() -> Self {
        Self { p: 0.0, rng: SeededRng::seed(0) }
    }

    /// Each object is missed with probability `p` in `[0, 1]`, drawn from a stream seeded with `seed`.
    pub fn new(p: f64, seed: u64) -> Result<Self> {
        if !(0.0..=1.0).contains(&p) {
            return Err(VirlError::input(format!("missed_detection_p must be in [0, 1], got {p}")));
        }
        Ok(Self { p, rng: SeededRng::seed(seed) })
    }

    /// The miss probability.
    pub fn p(&self) -> f64 {
        self.p
    }

    /// `detected` flags for a frame of `n` objects (all true when `p = 0`, without drawing).
    pub fn draw(&mut self, n: usize) -> Vec<bool> {
        if self.p == 0.0 {
            return vec![true; n];
        }
        (0..n).map(|_| self.rng.unit_f64() >= self.p).collect()
    }
}
