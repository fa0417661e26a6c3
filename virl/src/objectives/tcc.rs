//! [`TccLoss`]: temporal cycle-consistency, deterministic, as XIRL computes it.
//!
//! For every ordered pair of videos `(i, j)`, `i != j`, and every sampled frame `a` of `i`:
//!
//! ```text
//! sim(x, y)  = -||x - y||^2 / D / temperature
//! v~         = sum_c softmax_c(sim(u_a, v_c)) v_c                 (soft nearest neighbour in j)
//! beta_k     = softmax_k(sim(v~, u_k))                             (cycle back to i)
//! t_pred     = sum_k beta_k s_k,   var = sum_k beta_k (s_k - t_pred)^2
//! regression_mse:     (s_a - t_pred)^2
//! regression_mse_var: (s_a - t_pred)^2 / var + lambda log(var)
//! ```
//!
//! averaged over pairs and frames, where `s_k` is frame `k`'s time: its index in the video,
//! divided by the video's length when `normalize_indices` is set (XIRL's default).
//!
//! ```
//! use candle_core::{Device, Tensor};
//! use virl::{TccConfig, TccLoss};
//! let dev = Device::Cpu;
//! // two identical, well separated trajectories align perfectly: loss ~ 0
//! let e: Vec<f32> = (0..4).map(|k| 10.0 * k as f32).collect();
//! let embs = Tensor::from_vec([e.clone(), e].concat(), (2, 4, 1), &dev).unwrap();
//! let steps = Tensor::from_vec(vec![0f32, 1., 2., 3., 0., 1., 2., 3.], (2, 4), &dev).unwrap();
//! let lens = Tensor::from_vec(vec![4f32, 4.], 2, &dev).unwrap();
//! let loss = TccLoss::new(&TccConfig::default()).forward(&embs, &steps, &lens).unwrap();
//! assert!(loss.to_scalar::<f32>().unwrap() < 1e-6);
//! ```

use candle_core::{Tensor, D};

use serde::{Deserialize, Serialize};

use crate::error::{Result, VirlError};

/// Which TCC regression loss to use (XIRL's names).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TccVariant {
    /// `(t_true - t_pred)^2` (XIRL's X-MAGICAL config).
    RegressionMse,
    /// `(t_true - t_pred)^2 / var + lambda * log(var)` (the paper's section 3.3).
    RegressionMseVar,
}

/// Temporal cycle-consistency loss knobs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TccConfig {
    /// Softmax temperature applied to the similarities.
    pub temperature: f64,
    /// Loss variant.
    pub variant: TccVariant,
    /// Weight of `log(var)` for [`TccVariant::RegressionMseVar`] (XIRL: 0.001).
    pub variance_lambda: f64,
    /// Regress on `frame index / video length` rather than on raw frame indices.
    pub normalize_indices: bool,
}

impl Default for TccConfig {
    fn default() -> Self {
        Self { temperature: 1.0, variant: TccVariant::RegressionMse, variance_lambda: 0.001, normalize_indices: true }
    }
}

impl TccConfig {
    /// Checks the temperature.
    pub fn validate(&self) -> Result<()> {
        if !(self.temperature.is_finite() && self.temperature > 0.0) {
            return Err(VirlError::config("tcc: temperature must be positive and finite"));
        }
        if !self.variance_lambda.is_finite() {
            return Err(VirlError::config("tcc: variance_lambda must be finite"));
        }
        Ok(())
    }
}

/// The TCC loss with its configuration.
#[derive(Debug, Clone)]
pub struct TccLoss {
    cfg: TccConfig,
}

/// `sim[.., a, c] = -||x_a - y_c||^2 / d / temperature`: `(.., t, d)`, `(.., t, d)` -> `(.., t, t)`.
fn scaled_similarity(x: &Tensor, y: &Tensor, temperature: f64) -> Result<Tensor> {
    let rank = x.rank();
    let d = x.dim(D::Minus1)?;
    // (.., t, 1, d) - (.., 1, t, d) -> (.., t, t, d)
    let diff = x.unsqueeze(rank - 1)?.broadcast_sub(&y.unsqueeze(rank - 2)?)?;
    let sq = diff.sqr()?.sum(D::Minus1)?;
    Ok((sq * (-1.0 / (d as f64 * temperature)))?)
}

impl TccLoss {
    /// A loss with these knobs.
    pub fn new(cfg: &TccConfig) -> Self {
        Self { cfg: cfg.clone() }
    }

    /// `embs (b, t, d)`, `steps (b, t)` frame indices, `seq_lens (b,)` video lengths
    /// (all f32), `b >= 2` -> scalar loss.
    pub fn forward(&self, embs: &Tensor, steps: &Tensor, seq_lens: &Tensor) -> Result<Tensor> {
        self.cfg.validate()?;
        let (b, t, _d) = embs.dims3()?;
        if b < 2 || t == 0 || steps.dims() != [b, t] || seq_lens.dims() != [b] {
            return Err(VirlError::input(format!(
                "tcc: embs {:?} (need >= 2 videos), steps {:?}, seq_lens {:?} do not fit",
                embs.dims(),
                steps.dims(),
                seq_lens.dims()
            )));
        }
        let temp = self.cfg.temperature;
        // (b, b, t, t): [i, j, a, c] = sim(u_ia, u_jc)
        let e_i = embs.unsqueeze(1)?; // (b, 1, t, d)
        let e_j = embs.unsqueeze(0)?; // (1, b, t, d)
        let (e_i_b, e_j_b) = (e_i.broadcast_as((b, b, t, embs.dim(2)?))?, e_j.broadcast_as((b, b, t, embs.dim(2)?))?);
        let sim_12 = scaled_similarity(&e_i_b, &e_j_b, temp)?;
        // (b, b, t, d): soft nearest neighbours of u_i's frames among u_j's
        let alpha = candle_nn::ops::softmax(&sim_12, D::Minus1)?;
        let nn = alpha.matmul(&e_j_b.contiguous()?)?;
        // (b, b, t, t): cycle back, [i, j, a, k] = sim(nn_ija, u_ik)
        let logits = scaled_similarity(&nn, &e_i_b, temp)?;

        // keep ordered pairs i != j, i-major like XIRL: (p, t, t)
        let pairs: Vec<u32> =
            (0..b).flat_map(|i| (0..b).filter(move |&j| j != i).map(move |j| (i * b + j) as u32)).collect();
        let p = pairs.len();
        let pair_idx = Tensor::from_vec(pairs.clone(), p, embs.device())?;
        let logits = logits.reshape((b * b, t, t))?.index_select(&pair_idx, 0)?;

        // (b, t) times, then (p, t): the times of each pair's first video i
        let times =
            if self.cfg.normalize_indices { steps.broadcast_div(&seq_lens.unsqueeze(1)?)? } else { steps.clone() };
        let first: Vec<u32> = pairs.iter().map(|&q| q / b as u32).collect();
        let first = Tensor::from_vec(first, p, embs.device())?;
        let times = times.index_select(&first, 0)?; // (p, t)

        let beta = candle_nn::ops::softmax(&logits, D::Minus1)?; // (p, t, t)
        let pred = beta.matmul(&times.unsqueeze(2)?)?.squeeze(2)?; // (p, t)
        let sq_err = (&times - &pred)?.sqr()?;
        let loss = match self.cfg.variant {
            TccVariant::RegressionMse => sq_err.mean_all()?,
            TccVariant::RegressionMseVar => {
                // (p, t, t): (s_k - t_pred_a)^2
                let dev = times.unsqueeze(1)?.broadcast_sub(&pred.unsqueeze(2)?)?.sqr()?;
                let var = (dev * &beta)?.sum(D::Minus1)?; // (p, t)
                let log_var = var.log()?;
                let lam = self.cfg.variance_lambda;
                ((sq_err * log_var.neg()?.exp()?)? + (log_var * lam)?)?.mean_all()?
            }
        };
        Ok(loss)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::objectives::TccVariant;
    use candle_core::Device;

    fn inputs(b: usize, t: usize, d: usize, seed: u32) -> (Tensor, Tensor, Tensor) {
        let dev = &Device::Cpu;
        let v: Vec<f32> = (0..b * t * d)
            .map(|i| (((i as u32).wrapping_mul(2654435761).wrapping_add(seed) >> 8) % 1000) as f32 / 250.0 - 2.0)
            .collect();
        let steps: Vec<f32> = (0..b).flat_map(|_| (0..t).map(|k| (2 * k) as f32)).collect();
        let lens: Vec<f32> = (0..b).map(|v| (2 * t + v) as f32).collect();
        (
            Tensor::from_vec(v, (b, t, d), dev).unwrap(),
            Tensor::from_vec(steps, (b, t), dev).unwrap(),
            Tensor::from_vec(lens, b, dev).unwrap(),
        )
    }

    fn value(loss: &TccLoss, e: &Tensor, s: &Tensor, l: &Tensor) -> f32 {
        loss.forward(e, s, l).unwrap().to_scalar::<f32>().unwrap()
    }

    #[test]
    fn the_loss_ignores_a_common_translation_of_all_embeddings() {
        // sim depends on differences only
        for variant in [TccVariant::RegressionMse, TccVariant::RegressionMseVar] {
            let loss = TccLoss::new(&TccConfig { variant, ..TccConfig::default() });
            let (e, s, l) = inputs(3, 5, 4, 1);
            let shifted = (&e + 3.5).unwrap();
            let (a, b) = (value(&loss, &e, &s, &l), value(&loss, &shifted, &s, &l));
            assert!((a - b).abs() < 1e-5 * a.abs().max(1.0), "{variant:?}: {a} vs {b}");
        }
    }

    #[test]
    fn swapping_videos_with_their_times_leaves_the_loss_unchanged() {
        // the loss averages over all ordered pairs, so the video order does not matter
        let loss = TccLoss::new(&TccConfig::default());
        let (e, s, l) = inputs(3, 4, 2, 9);
        let idx = Tensor::from_vec(vec![2u32, 0, 1], 3, &Device::Cpu).unwrap();
        let p = |t: &Tensor| t.index_select(&idx, 0).unwrap();
        let (a, b) = (value(&loss, &e, &s, &l), value(&loss, &p(&e), &p(&s), &p(&l)));
        assert!((a - b).abs() < 1e-6, "{a} vs {b}");
    }

    #[test]
    fn collapsed_embeddings_predict_the_mean_time_by_hand() {
        // all embeddings equal: beta is uniform, t_pred = mean time, loss = the times' variance
        let dev = &Device::Cpu;
        let e = Tensor::ones((2, 6, 3), candle_core::DType::F32, dev).unwrap();
        let s = Tensor::from_vec((0..12).map(|k| (k % 6) as f32).collect(), (2, 6), dev).unwrap();
        let l = Tensor::from_vec(vec![6f32, 6.], 2, dev).unwrap();
        let mse = TccLoss::new(&TccConfig::default());
        // times k / 6, mean 2.5 / 6: mean over k of ((k - 2.5) / 6)^2 = (17.5 / 6) / 36
        let want = 17.5 / 6.0 / 36.0;
        assert!((value(&mse, &e, &s, &l) - want).abs() < 1e-6);
        // regression_mse_var: var = that same variance v for every frame, so the loss is
        // mean(se) / v + lambda ln v = 1 + lambda ln v
        let var = TccLoss::new(&TccConfig { variant: TccVariant::RegressionMseVar, ..TccConfig::default() });
        let want_var = 1.0 + 0.001 * want.ln();
        assert!((value(&var, &e, &s, &l) - want_var).abs() < 1e-5);
        // without normalisation the times are raw indices: variance 17.5 / 6
        let raw = TccLoss::new(&TccConfig { normalize_indices: false, ..TccConfig::default() });
        assert!((value(&raw, &e, &s, &l) - 17.5 / 6.0).abs() < 1e-5);
    }

    #[test]
    fn fewer_than_two_videos_or_mismatched_shapes_are_errors() {
        let loss = TccLoss::new(&TccConfig::default());
        let (e, s, l) = inputs(1, 4, 2, 0);
        assert!(matches!(loss.forward(&e, &s, &l), Err(VirlError::InvalidInput(_))));
        let (e, s, _) = inputs(2, 4, 2, 0);
        let (_, _, l3) = inputs(3, 4, 2, 0);
        assert!(matches!(loss.forward(&e, &s, &l3), Err(VirlError::InvalidInput(_))));
    }
}
