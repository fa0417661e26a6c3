//! [`LifsLoss`]: LIFS's same-time similarity loss, as XIRL's LIFS baseline computes it (its
//! reconstruction term is the [`crate::Objective`]'s, against the target of [`crate::LifsModel`]).
//!
//! For `embs (b, t, e)`, rows `r = (v, k)` of the flattened `(b * t, e)` batch:
//!
//! ```text
//! L_sim = 1 / (b t) * sum_r sum_(r' : k(r') == k(r)) ||e_r - e_r'||^2 / temperature
//! L_rec = mean((recon - bilinear(frames, recon's size))^2)     (the objective's `rec` term)
//! L     = L_sim + 1 * L_rec
//! ```
//!
//! Facts from the reference, `xirl/trainers/lifs.py` (`LIFSTrainer`), `xirl/trainers/base.py`,
//! `xirl/frame_samplers.py` and `base_configs/pretrain.py` / `configs/xmagical/pretraining/lifs.py`
//! of google-research `xirl/`:
//!
//! - The time label `k` is the frame's **position in the sample** (`torch.arange(num_cc_frames)`
//!   repeated over the batch), not its frame index: the `VariableStridedSampler` spreads the same
//!   number of frames evenly over every video, so position `k` is "the same fraction of the way".
//!   No time labels are passed in.
//! - Pairs: every pair of frames at the same position across the whole batch, **both orders and the
//!   self-pair** (distance 0) included; frames at other positions are not used at all (no negative
//!   term, as the LIFS authors did). With one video the loss is 0.
//! - Reduction: the masked `(b t, b t)` distance matrix is summed per row, then averaged over the
//!   `b t` rows: `(distances * mask).sum(dim=-1).mean()`. Distances are
//!   `torch.cdist(x, x).pow(2) / temperature`.
//! - Temperature: 0.1 in the X-MAGICAL LIFS config (the base config's default is 1.0).
//! - Reconstruction: `F.mse_loss(recon, frames_ds)`, a mean over every element, with
//!   `frames_ds = F.interpolate(frames, mode="bilinear", scale_factor=sh / h,
//!   recompute_scale_factor=False, align_corners=True)` ([`downsample_bilinear`]): 112 -> 56 for
//!   XIRL's decoder. The factor comes from the heights and serves both axes; for square frames
//!   that is the reconstruction's own size, which is what this module uses.
//! - Weight: `base.py` adds the auxiliary loss with weight 1 (`total_loss = loss + aux_loss`).
//!
//! ```
//! use candle_core::{Device, Tensor};
//! use virl::{LifsConfig, LifsLoss};
//! // two videos, 2 frames each, 1-d embeddings; positions match at distance 1 and 2
//! let embs = Tensor::from_vec(vec![0f32, 0., 1., 2.], (2, 2, 1), &Device::Cpu).unwrap();
//! let loss = LifsLoss::new(&LifsConfig::default()).forward(&embs).unwrap().to_scalar::<f32>().unwrap();
//! // rows: (0,0)-(1,0) once per row, twice in all: 2 * 1 + 2 * 4 = 10, / 0.1, over 4 rows
//! assert!((loss - 10.0 / 0.1 / 4.0).abs() < 1e-4);
//! ```

use candle_core::{Tensor, D};
use serde::{Deserialize, Serialize};

use crate::error::{Result, VirlError};

/// LIFS's knobs (defaults: XIRL's X-MAGICAL LIFS config).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LifsConfig {
    /// Squared distances are divided by this (X-MAGICAL: 0.1).
    pub temperature: f64,
}

impl Default for LifsConfig {
    fn default() -> Self {
        Self { temperature: 0.1 }
    }
}

impl LifsConfig {
    /// Checks the temperature.
    pub fn validate(&self) -> Result<()> {
        if !(self.temperature.is_finite() && self.temperature > 0.0) {
            return Err(VirlError::config("lifs: temperature must be positive and finite"));
        }
        Ok(())
    }
}

/// The LIFS loss with its configuration.
#[derive(Debug, Clone)]
pub struct LifsLoss {
    cfg: LifsConfig,
}

impl LifsLoss {
    /// A loss with these knobs.
    pub fn new(cfg: &LifsConfig) -> Self {
        Self { cfg: cfg.clone() }
    }

    /// The same-time term `L_sim`: `embs (b, t, e)`, frames at the same position `0..t` of every
    /// video pulled together -> scalar.
    pub fn forward(&self, embs: &Tensor) -> Result<Tensor> {
        self.cfg.validate()?;
        let (b, t, _e) = embs.dims3()?;
        if b == 0 || t == 0 {
            return Err(VirlError::input(format!("lifs: embs {:?} are empty", embs.dims())));
        }
        // (t, b, e): the frames at each position, then (t, b, b, e) their differences
        let by_time = embs.transpose(0, 1)?.contiguous()?;
        let diff = by_time.unsqueeze(2)?.broadcast_sub(&by_time.unsqueeze(1)?)?;
        let sum = diff.sqr()?.sum(D::Minus1)?.sum_all()?;
        Ok((sum / (self.cfg.temperature * (b * t) as f64))?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    fn embs(b: usize, t: usize, e: usize) -> Tensor {
        let v: Vec<f32> = (0..b * t * e).map(|k| ((k as f32) * 0.731).sin()).collect();
        Tensor::from_vec(v, (b, t, e), &Device::Cpu).unwrap()
    }

    fn scalar(t: Tensor) -> f32 {
        t.to_scalar::<f32>().unwrap()
    }

    #[test]
    fn the_loss_is_twice_the_per_position_spread() {
        // sum over ordered pairs of ||a - b||^2 = 2 b sum ||e - mean||^2 per position
        let (b, t, e) = (3, 4, 2);
        let x = embs(b, t, e);
        let v = x.to_vec3::<f32>().unwrap();
        let val = |i: usize, k: usize, d: usize| f64::from(v[i][k][d]);
        let mut want = 0f64;
        for k in 0..t {
            for d in 0..e {
                let m: f64 = (0..b).map(|i| val(i, k, d)).sum::<f64>() / b as f64;
                want += (0..b).map(|i| (val(i, k, d) - m).powi(2)).sum::<f64>() * 2.0 * b as f64;
            }
        }
        want /= 0.1 * (b * t) as f64;
        let got = scalar(LifsLoss::new(&LifsConfig::default()).forward(&x).unwrap()) as f64;
        assert!((got - want).abs() < 1e-5 * want, "{got} vs {want}");
    }

    #[test]
    fn one_video_or_identical_videos_give_zero() {
        let loss = LifsLoss::new(&LifsConfig::default());
        assert_eq!(scalar(loss.forward(&embs(1, 5, 3)).unwrap()), 0.0);
        let one = embs(1, 5, 3);
        let same = Tensor::cat(&[&one, &one], 0).unwrap();
        assert_eq!(scalar(loss.forward(&same).unwrap()), 0.0);
    }

    #[test]
    fn frames_at_other_positions_do_not_matter() {
        // swapping two positions in every video permutes the groups, leaving the loss unchanged
        let loss = LifsLoss::new(&LifsConfig::default());
        let x = embs(3, 4, 2);
        let idx = Tensor::from_vec(vec![2u32, 0, 1, 3], 4, &Device::Cpu).unwrap();
        let (a, b) =
            (scalar(loss.forward(&x).unwrap()), scalar(loss.forward(&x.index_select(&idx, 1).unwrap()).unwrap()));
        assert!((a - b).abs() < 1e-5 * a, "{a} vs {b}");
    }

    #[test]
    fn bad_shapes_and_configs_are_errors() {
        let loss = LifsLoss::new(&LifsConfig::default());
        assert!(loss.forward(&embs(0, 3, 2)).is_err());
        let bad = LifsLoss::new(&LifsConfig { temperature: -1.0 });
        assert!(matches!(bad.forward(&embs(2, 3, 2)), Err(VirlError::InvalidConfig(_))));
    }

    #[test]
    fn the_config_round_trips_and_rejects_unknown_fields() {
        let cfg = LifsConfig::default();
        let back: LifsConfig = serde_json::from_str(&serde_json::to_string(&cfg).unwrap()).unwrap();
        assert_eq!(back, cfg);
        assert!(serde_json::from_str::<LifsConfig>(r#"{"temperature":0.1,"x":1}"#).is_err());
    }
}
