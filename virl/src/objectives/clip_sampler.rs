//! [`ClipSampler`]: which frames of a video a pretraining step looks at.
//!
//! | kind | frames of a video of length `len` | used by |
//! |---|---|---|
//! | `uniform` | `t` indices uniformly at random without replacement, sorted (with replacement when `len < t`) | TCC: VIRL, XIRL, GraphIRL (XIRL's `UniformSampler`) |
//! | `window` | `t` consecutive indices from a uniformly random start (`len < t`: every frame, the last repeated) | TCN (XIRL's `WindowSampler`; its start is `randrange(len - t)`, which never picks the last window: here every start is possible) |
//! | `strided` | `t` indices spread evenly, `round(k * len / t)` (half to even, as numpy) for `k = 0..t`, at most `len - 1` (`len < t`: repeats) | LIFS (XIRL's `VariableStridedSampler`) |
//!
//! All random numbers come from the caller's [`SeededRng`], so a step's clips depend on its seed alone.
//!
//! ```
//! use virl::{ClipSampler, SamplerKind};
//! use virl_rng::SeededRng;
//! let strided = ClipSampler { kind: SamplerKind::Strided, frames_per_video: 4 };
//! assert_eq!(strided.sample(10, &mut SeededRng::seed(0)), vec![0, 2, 5, 8]); // 2.5 rounds to even
//! let window = ClipSampler { kind: SamplerKind::Window, frames_per_video: 3 };
//! let w = window.sample(10, &mut SeededRng::seed(1));
//! assert!(w[1] == w[0] + 1 && w[2] == w[0] + 2);
//! ```

use serde::{Deserialize, Serialize};
use virl_rng::SeededRng;

use crate::error::{Result, VirlError};

/// How frames are picked from a video.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SamplerKind {
    /// Random frames, sorted.
    Uniform,
    /// A random contiguous window.
    Window,
    /// Evenly spread frames (no randomness).
    Strided,
}

/// A sampler kind and the frames it takes from each video.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClipSampler {
    /// How.
    pub kind: SamplerKind,
    /// Frames per video (XIRL: 40 for TCC and TCN, 15 for LIFS).
    pub frames_per_video: usize,
}

impl ClipSampler {
    /// Checks the frame count.
    pub fn validate(&self) -> Result<()> {
        if self.frames_per_video == 0 {
            return Err(VirlError::config("sampler: frames_per_video must be positive"));
        }
        Ok(())
    }

    /// `frames_per_video` frame indices of a video of `len >= 1` frames, in time order.
    pub fn sample(&self, len: usize, rng: &mut SeededRng) -> Vec<usize> {
        let t = self.frames_per_video;
        match self.kind {
            SamplerKind::Uniform => {
                let mut idx: Vec<usize> =
                    if len >= t { rng.choose_distinct(len, t) } else { (0..t).map(|_| rng.below(len)).collect() };
                idx.sort_unstable();
                idx
            }
            SamplerKind::Window => {
                let start = if len > t { rng.below(len - t + 1) } else { 0 };
                (0..t).map(|k| (start + k).min(len - 1)).collect()
            }
            // numpy's round(arange(0, len, len / t)), which rounds half to even
            SamplerKind::Strided => {
                (0..t).map(|k| ((k * len) as f64 / t as f64).round_ties_even().min((len - 1) as f64) as usize).collect()
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn uniform(t: usize) -> ClipSampler {
        ClipSampler { kind: SamplerKind::Uniform, frames_per_video: t }
    }

    #[test]
    fn uniform_is_sorted_distinct_in_range_and_uniform() {
        let mut rng = SeededRng::seed(3);
        for len in [8usize, 9, 40, 100] {
            let idx = uniform(8).sample(len, &mut rng);
            assert_eq!(idx.len(), 8);
            assert!(idx.windows(2).all(|w| w[0] < w[1]), "{idx:?}");
            assert!(idx.iter().all(|&k| k < len));
        }
        let short = uniform(8).sample(3, &mut rng);
        assert!(short.windows(2).all(|w| w[0] <= w[1]) && short.iter().all(|&k| k < 3));
        // over many draws from 0..10 every index is picked about 8/10 of the time
        let mut counts = [0usize; 10];
        for _ in 0..2000 {
            for k in uniform(8).sample(10, &mut rng) {
                counts[k] += 1;
            }
        }
        assert!(counts.iter().all(|&c| (1500..1700).contains(&c)), "{counts:?}");
    }

    #[test]
    fn windows_are_contiguous_cover_every_start_and_clamp_short_videos() {
        let s = ClipSampler { kind: SamplerKind::Window, frames_per_video: 4 };
        let mut rng = SeededRng::seed(5);
        let mut starts = std::collections::BTreeSet::new();
        for _ in 0..500 {
            let w = s.sample(10, &mut rng);
            assert!(w.windows(2).all(|p| p[1] == p[0] + 1) && w[3] < 10, "{w:?}");
            starts.insert(w[0]);
        }
        assert_eq!(starts.into_iter().collect::<Vec<_>>(), (0..=6).collect::<Vec<_>>());
        assert_eq!(s.sample(2, &mut rng), vec![0, 1, 1, 1]);
    }

    #[test]
    fn strided_spreads_evenly_from_the_first_frame_and_draws_nothing() {
        let s = ClipSampler { kind: SamplerKind::Strided, frames_per_video: 5 };
        let mut rng = SeededRng::seed(0);
        let before = rng.clone();
        assert_eq!(s.sample(50, &mut rng), vec![0, 10, 20, 30, 40]);
        assert_eq!(s.sample(3, &mut rng), vec![0, 1, 1, 2, 2]);
        // the reference's indices for a 100-frame video and 15 frames
        let lifs = ClipSampler { kind: SamplerKind::Strided, frames_per_video: 15 };
        assert_eq!(&lifs.sample(100, &mut rng)[..4], &[0, 7, 13, 20]);
        assert_eq!(lifs.sample(100, &mut rng)[14], 93);
        assert_eq!(rng, before);
    }
}
