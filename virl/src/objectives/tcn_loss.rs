//! [`TcnLoss`]: single-view time-contrastive loss (TCN), as XIRL's TCN baseline computes it.
//!
//! For each video `v` of the batch, with `D_v[i, j] = ||e_vi - e_vj||^2 / temperature`:
//!
//! ```text
//! loss = ( sum_(v, i, p) D_v[i, p]  +  sum_(v, i, n) max(margin - D_v[i, n], 0)^2 ) / (b * t)
//! ```
//!
//! where `(i, p)` runs over the anchor/positive pairs and `(i, n)` over the anchor/negative pairs
//! of video `v`. The pairs are drawn outside the loss by [`sample_tcn_pairs`], so the loss itself is
//! deterministic.
//!
//! Facts from the reference, `xirl/trainers/tcn.py` (`TCNTrainer.compute_loss`) and
//! `base_configs/pretrain.py` / `configs/xmagical/pretraining/tcn.py` of google-research `xirl/`:
//!
//! - Knobs: `pos_radius` 1, `neg_radius` 4, `num_pairs` 2, `temperature` 0.1, `margin` 1.0, on a
//!   40-frame contiguous window per video (`WindowSampler`).
//! - Positives: each of the `num_pairs` positives of anchor `i` is `i - pos_radius` or
//!   `i + pos_radius`, picked uniformly and independently (with replacement:
//!   `np.random.choice([-r, r], size=(T, num_pairs))`), so never a frame *strictly* inside the
//!   radius when `pos_radius > 1`, and the same positive may be drawn twice. The index is then
//!   clipped to `0..=t-1`: at the window's ends a positive can be **the anchor itself**
//!   (`D = 0`, no gradient), e.g. anchor 0 drawing `-1`.
//! - Negatives: each of the `num_pairs` negatives of anchor `i` is drawn uniformly with
//!   replacement from the frames `j` with `|j - i| > neg_radius` (`np.random.choice(idxs[allowed],
//!   size=num_pairs)`). If an anchor has no such frame the reference fails (`np.random.choice` on an
//!   empty array raises); here [`sample_tcn_pairs`] returns an error. Every anchor has one exactly when
//!   `t >= 2 * neg_radius + 2` (10 frames for `neg_radius` 4).
//! - Draw order (numpy's global RNG): per video, all `t * num_pairs` positive coin flips
//!   (anchor-major), then the negatives anchor by anchor; videos in batch order.
//! - Distances: `torch.cdist(e, e).pow(2) / temperature` within one video only (no pairs across
//!   videos). Duplicate pairs count twice.
//! - Reduction: the sums over videos, anchors and pairs divided by `b * t` (not by the number of
//!   pairs). The hinge is squared: `clamp(1 - D, min=0).pow(2)`.
//! - Margin: the reference config has `loss.tcn.margin = 1.0` but the trainer never reads it and
//!   hard-codes `1 - D`; [`TcnConfig::margin`] generalises that constant (default 1).
//!
//! ```
//! use candle_core::{Device, Tensor};
//! use virl::{sample_tcn_pairs, TcnConfig, TcnLoss};
//! let cfg = TcnConfig::default();
//! // a deterministic "random" source: always the first choice
//! let pairs = sample_tcn_pairs(&cfg, 10, &mut |_n| 0).unwrap();
//! // far apart frames on a line: only the positive term remains, 2 pairs per anchor at distance 10
//! // (anchor 0's "-1" positive clips to itself)
//! let e: Vec<f32> = (0..10).map(|k| 10.0 * k as f32).collect();
//! let embs = Tensor::from_vec(e, (1, 10, 1), &Device::Cpu).unwrap();
//! let loss = TcnLoss::new(&cfg).forward(&embs, &[pairs]).unwrap().to_scalar::<f32>().unwrap();
//! // 9 anchors x 2 positives x 100 / 0.1, over 10 frames
//! assert!((loss - 9.0 * 2.0 * 1000.0 / 10.0).abs() < 1e-2);
//! ```

use candle_core::{Tensor, D};
use serde::{Deserialize, Serialize};

use crate::error::{Result, VirlError};

/// TCN's knobs (defaults: XIRL's X-MAGICAL TCN config).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TcnConfig {
    /// A positive is the anchor's index plus or minus exactly this (clipped to the window).
    pub pos_radius: usize,
    /// A negative is farther than this from its anchor: `|j - i| > neg_radius`.
    pub neg_radius: usize,
    /// Positives and negatives drawn per anchor (each with replacement).
    pub num_pairs: usize,
    /// Squared distances are divided by this.
    pub temperature: f64,
    /// The hinge on negatives: `max(margin - D, 0)^2` (the reference hard-codes 1).
    pub margin: f64,
}

impl Default for TcnConfig {
    fn default() -> Self {
        Self { pos_radius: 1, neg_radius: 4, num_pairs: 2, temperature: 0.1, margin: 1.0 }
    }
}

impl TcnConfig {
    /// Checks the radii, the pair count, the temperature and the margin.
    pub fn validate(&self) -> Result<()> {
        if self.pos_radius == 0 {
            return Err(VirlError::config("tcn: pos_radius must be at least 1 (0 pairs each anchor with itself)"));
        }
        if self.num_pairs == 0 {
            return Err(VirlError::config("tcn: num_pairs must be at least 1"));
        }
        if !(self.temperature.is_finite() && self.temperature > 0.0) {
            return Err(VirlError::config("tcn: temperature must be positive and finite"));
        }
        if !(self.margin.is_finite() && self.margin >= 0.0) {
            return Err(VirlError::config("tcn: margin must be finite and non-negative"));
        }
        Ok(())
    }

    /// The shortest window in which every anchor has a negative: `2 * neg_radius + 2` frames.
    pub fn min_window(&self) -> usize {
        2 * self.neg_radius + 2
    }
}

/// One video's anchor/positive and anchor/negative pairs, as frame indices into its window.
///
/// Layout: `positives[i * num_pairs + k] = [i, p]` is the `k`-th positive `p` of anchor `i`
/// (anchor-major, every anchor `0..t` in order), and `negatives` likewise. [`TcnLoss::forward`]
/// only needs each entry to be an `[anchor, other]` pair inside `0..t`, so hand-made pair lists
/// of any length work too.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TcnPairs {
    /// Frames in the window the indices refer to.
    pub t: usize,
    /// `[anchor, positive]` pairs.
    pub positives: Vec<[usize; 2]>,
    /// `[anchor, negative]` pairs.
    pub negatives: Vec<[usize; 2]>,
}

/// Draws one video's pairs for a `t`-frame window, as XIRL's TCN trainer draws them (see the
/// module docs): first the `t * num_pairs` positive coin flips, anchor-major (`draw(2)`: 0 is
/// `-pos_radius`, 1 is `+pos_radius`, clipped to the window), then per anchor `num_pairs`
/// negatives, `draw(n)` indexing the `n` allowed frames in increasing order.
///
/// `draw(n)` must return a uniform integer in `0..n`. Errors on a bad config, on a window shorter
/// than [`TcnConfig::min_window`] (some anchor would have no negative), and on a draw out of range.
pub fn sample_tcn_pairs(cfg: &TcnConfig, t: usize, draw: &mut dyn FnMut(usize) -> usize) -> Result<TcnPairs> {
    cfg.validate()?;
    if t < cfg.min_window() {
        return Err(VirlError::input(format!(
            "tcn: a {t}-frame window has anchors with no negative (|j - i| > {}): it needs at least {} frames",
            cfg.neg_radius,
            cfg.min_window()
        )));
    }
    let mut pick = |n: usize| -> Result<usize> {
        let v = draw(n);
        if v >= n {
            return Err(VirlError::input(format!("tcn: draw({n}) returned {v}, outside 0..{n}")));
        }
        Ok(v)
    };
    let (r, p) = (cfg.pos_radius, cfg.num_pairs);
    let mut positives = Vec::with_capacity(t * p);
    for i in 0..t {
        for _ in 0..p {
            let j = if pick(2)? == 0 { i.saturating_sub(r) } else { (i + r).min(t - 1) };
            positives.push([i, j]);
        }
    }
    let mut negatives = Vec::with_capacity(t * p);
    for i in 0..t {
        let allowed: Vec<usize> = (0..t).filter(|&j| j.abs_diff(i) > cfg.neg_radius).collect();
        for _ in 0..p {
            negatives.push([i, allowed[pick(allowed.len())?]]);
        }
    }
    Ok(TcnPairs { t, positives, negatives })
}

/// The TCN loss with its configuration.
#[derive(Debug, Clone)]
pub struct TcnLoss {
    cfg: TcnConfig,
}

impl TcnLoss {
    /// A loss with these knobs.
    pub fn new(cfg: &TcnConfig) -> Self {
        Self { cfg: cfg.clone() }
    }

    /// `embs (b, t, e)` and one [`TcnPairs`] per video, in batch order -> scalar loss.
    ///
    /// Errors on a bad config, a pair list per video that does not match `b`, a pair list made for
    /// another window length, or an index outside `0..t`.
    pub fn forward(&self, embs: &Tensor, pairs: &[TcnPairs]) -> Result<Tensor> {
        self.cfg.validate()?;
        let (b, t, _e) = embs.dims3()?;
        if b == 0 || t == 0 || pairs.len() != b {
            return Err(VirlError::input(format!(
                "tcn: embs {:?} need one pair list per video, got {} lists",
                embs.dims(),
                pairs.len()
            )));
        }
        // flat (b * t) row indices of every pair's two ends
        let flat = |which: fn(&TcnPairs) -> &Vec<[usize; 2]>| -> Result<(Vec<u32>, Vec<u32>)> {
            let (mut a, mut o) = (Vec::new(), Vec::new());
            for (v, pv) in pairs.iter().enumerate() {
                if pv.t != t {
                    return Err(VirlError::input(format!("tcn: video {v}'s pairs are for {} frames, not {t}", pv.t)));
                }
                for &[i, j] in which(pv) {
                    if i >= t || j >= t {
                        return Err(VirlError::input(format!("tcn: video {v} pair [{i}, {j}] outside 0..{t}")));
                    }
                    a.push((v * t + i) as u32);
                    o.push((v * t + j) as u32);
                }
            }
            Ok((a, o))
        };
        let pos = flat(|p| &p.positives)?;
        let neg = flat(|p| &p.negatives)?;
        let rows = embs.flatten_to(1)?; // (b * t, e)
        let temp = self.cfg.temperature;
        // D over a list of pairs: (n,)
        let scaled_dist = |(a, o): (Vec<u32>, Vec<u32>)| -> Result<Option<Tensor>> {
            if a.is_empty() {
                return Ok(None);
            }
            let n = a.len();
            let ia = Tensor::from_vec(a, n, embs.device())?;
            let io = Tensor::from_vec(o, n, embs.device())?;
            let diff = (rows.index_select(&ia, 0)? - rows.index_select(&io, 0)?)?; // (n, e)
            Ok(Some((diff.sqr()?.sum(D::Minus1)? / temp)?))
        };
        let mut total = Tensor::zeros((), embs.dtype(), embs.device())?;
        if let Some(d) = scaled_dist(pos)? {
            total = (total + d.sum_all()?)?;
        }
        if let Some(d) = scaled_dist(neg)? {
            let hinge = d.affine(-1.0, self.cfg.margin)?.relu()?.sqr()?;
            total = (total + hinge.sum_all()?)?;
        }
        Ok((total / (b * t) as f64)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    /// A deterministic pseudo-random `draw`: a linear congruential sequence, reduced mod `n`.
    fn lcg(seed: u64) -> impl FnMut(usize) -> usize {
        let mut s = seed;
        move |n| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((s >> 33) % n as u64) as usize
        }
    }

    #[test]
    fn positives_are_exactly_pos_radius_away_or_the_clipped_anchor_itself() {
        for pos_radius in [1, 2, 3] {
            let cfg = TcnConfig { pos_radius, ..TcnConfig::default() };
            let t = 14;
            let pairs = sample_tcn_pairs(&cfg, t, &mut lcg(pos_radius as u64)).unwrap();
            assert_eq!(pairs.positives.len(), t * cfg.num_pairs);
            for (k, &[i, j]) in pairs.positives.iter().enumerate() {
                assert_eq!(i, k / cfg.num_pairs, "anchor-major layout");
                let unclipped_below = i < pos_radius;
                let unclipped_above = i + pos_radius > t - 1;
                let ok = j.abs_diff(i) == pos_radius || (unclipped_below && j == 0) || (unclipped_above && j == t - 1);
                assert!(ok, "pos_radius {pos_radius}: anchor {i} got positive {j}");
            }
        }
    }

    #[test]
    fn a_clipped_positive_at_the_window_ends_is_the_anchor() {
        let cfg = TcnConfig::default();
        // draw(2) = 0 everywhere: every positive is i - 1, so anchor 0 pairs with itself
        let low = sample_tcn_pairs(&cfg, 10, &mut |_| 0).unwrap();
        assert_eq!(low.positives[0], [0, 0]);
        assert_eq!(low.positives[2], [1, 0]);
        // draw = n - 1 everywhere: every positive is i + 1, so the last anchor pairs with itself
        let high = sample_tcn_pairs(&cfg, 10, &mut |n| n - 1).unwrap();
        assert_eq!(high.positives[9 * 2], [9, 9]);
        assert_eq!(high.positives[0], [0, 1]);
    }

    #[test]
    fn negatives_are_beyond_neg_radius_and_cover_both_sides() {
        let cfg = TcnConfig::default();
        let t = 40;
        let pairs = sample_tcn_pairs(&cfg, t, &mut lcg(7)).unwrap();
        assert_eq!(pairs.negatives.len(), t * cfg.num_pairs);
        for (k, &[i, j]) in pairs.negatives.iter().enumerate() {
            assert_eq!(i, k / cfg.num_pairs);
            assert!(j < t && j.abs_diff(i) > cfg.neg_radius, "anchor {i} got negative {j}");
        }
        // draw(n) = 0 picks the smallest allowed frame, draw(n) = n - 1 the largest
        let first = sample_tcn_pairs(&cfg, t, &mut |_| 0).unwrap();
        assert_eq!(first.negatives[0], [0, 5]);
        assert_eq!(first.negatives[2 * 20], [20, 0]);
        let last = sample_tcn_pairs(&cfg, t, &mut |n| n - 1).unwrap();
        assert_eq!(last.negatives[2 * 20], [20, 39]);
        assert_eq!(last.negatives[2 * 39], [39, 34]);
    }

    #[test]
    fn the_draws_come_positives_first_then_negatives_anchor_by_anchor() {
        let cfg = TcnConfig::default();
        let mut asked = Vec::new();
        sample_tcn_pairs(&cfg, 10, &mut |n| {
            asked.push(n);
            0
        })
        .unwrap();
        // 10 anchors x 2 coin flips, then 2 draws per anchor among its allowed frames
        let mut want = vec![2; 20];
        for i in 0..10usize {
            let n = (0..10usize).filter(|&j| j.abs_diff(i) > 4).count();
            want.extend([n, n]);
        }
        assert_eq!(asked, want);
    }

    #[test]
    fn the_same_draws_give_the_same_pairs() {
        let cfg = TcnConfig::default();
        let a = sample_tcn_pairs(&cfg, 40, &mut lcg(3)).unwrap();
        let b = sample_tcn_pairs(&cfg, 40, &mut lcg(3)).unwrap();
        assert_eq!(a, b);
        let c = sample_tcn_pairs(&cfg, 40, &mut lcg(4)).unwrap();
        assert_ne!(a, c);
    }

    #[test]
    fn a_window_too_short_for_negatives_is_an_error() {
        let cfg = TcnConfig::default();
        assert_eq!(cfg.min_window(), 10);
        assert!(matches!(sample_tcn_pairs(&cfg, 9, &mut |_| 0), Err(VirlError::InvalidInput(_))));
        assert!(matches!(sample_tcn_pairs(&cfg, 0, &mut |_| 0), Err(VirlError::InvalidInput(_))));
        assert!(sample_tcn_pairs(&cfg, 10, &mut |_| 0).is_ok());
        let near = TcnConfig { neg_radius: 0, ..TcnConfig::default() };
        assert!(sample_tcn_pairs(&near, 2, &mut |_| 0).is_ok());
        assert!(sample_tcn_pairs(&near, 1, &mut |_| 0).is_err());
    }

    #[test]
    fn a_draw_out_of_range_or_a_bad_config_is_an_error() {
        let cfg = TcnConfig::default();
        assert!(matches!(sample_tcn_pairs(&cfg, 12, &mut |n| n), Err(VirlError::InvalidInput(_))));
        for bad in [
            TcnConfig { pos_radius: 0, ..TcnConfig::default() },
            TcnConfig { num_pairs: 0, ..TcnConfig::default() },
            TcnConfig { temperature: 0.0, ..TcnConfig::default() },
            TcnConfig { margin: f64::NAN, ..TcnConfig::default() },
        ] {
            assert!(matches!(sample_tcn_pairs(&bad, 12, &mut |_| 0), Err(VirlError::InvalidConfig(_))), "{bad:?}");
        }
    }

    #[test]
    fn the_loss_by_hand_on_two_frames_apart() {
        // one video, 10 frames; anchor 0 with one positive (frame 1) and one negative (frame 9)
        let dev = &Device::Cpu;
        let mut e = vec![0f32; 10];
        e[1] = 0.1; // D(0, 1) = 0.01 / 0.1 = 0.1
        e[9] = 0.2; // D(0, 9) = 0.04 / 0.1 = 0.4: hinge (1 - 0.4)^2 = 0.36
        let embs = Tensor::from_vec(e, (1, 10, 1), dev).unwrap();
        let pairs = TcnPairs { t: 10, positives: vec![[0, 1]], negatives: vec![[0, 9]] };
        let loss = TcnLoss::new(&TcnConfig::default()).forward(&embs, &[pairs]).unwrap();
        let got = loss.to_scalar::<f32>().unwrap();
        assert!((got - (0.1 + 0.36) / 10.0).abs() < 1e-6, "{got}");
    }

    #[test]
    fn mismatched_pairs_are_errors() {
        let dev = &Device::Cpu;
        let embs = Tensor::zeros((2, 10, 3), candle_core::DType::F32, dev).unwrap();
        let loss = TcnLoss::new(&TcnConfig::default());
        let p = sample_tcn_pairs(&TcnConfig::default(), 10, &mut |_| 0).unwrap();
        assert!(loss.forward(&embs, &[p.clone(), p.clone()]).is_ok());
        assert!(matches!(loss.forward(&embs, std::slice::from_ref(&p)), Err(VirlError::InvalidInput(_))));
        let other = sample_tcn_pairs(&TcnConfig::default(), 11, &mut |_| 0).unwrap();
        assert!(matches!(loss.forward(&embs, &[p.clone(), other]), Err(VirlError::InvalidInput(_))));
        let bad = TcnPairs { t: 10, positives: vec![[0, 10]], negatives: vec![] };
        assert!(matches!(loss.forward(&embs, &[p, bad]), Err(VirlError::InvalidInput(_))));
    }

    #[test]
    fn the_config_round_trips_and_rejects_unknown_fields() {
        let cfg = TcnConfig::default();
        let back: TcnConfig = serde_json::from_str(&serde_json::to_string(&cfg).unwrap()).unwrap();
        assert_eq!(back, cfg);
        let extra = r#"{"pos_radius":1,"neg_radius":4,"num_pairs":2,"temperature":0.1,"margin":1.0,"radius":2}"#;
        assert!(serde_json::from_str::<TcnConfig>(extra).is_err());
        assert!(serde_json::from_str::<TcnConfig>(&extra.replace(r#","radius":2"#, "")).is_ok());
    }
}
