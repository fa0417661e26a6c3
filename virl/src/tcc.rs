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

use crate::config::{TccConfig, TccVariant};
use crate::error::{Result, VirlError};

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
    let diff = x
        .unsqueeze(rank - 1)?
        .broadcast_sub(&y.unsqueeze(rank - 2)?)?;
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
        let (e_i_b, e_j_b) = (
            e_i.broadcast_as((b, b, t, embs.dim(2)?))?,
            e_j.broadcast_as((b, b, t, embs.dim(2)?))?,
        );
        let sim_12 = scaled_similarity(&e_i_b, &e_j_b, temp)?;
        // (b, b, t, d): soft nearest neighbours of u_i's frames among u_j's
        let alpha = candle_nn::ops::softmax(&sim_12, D::Minus1)?;
        let nn = alpha.matmul(&e_j_b.contiguous()?)?;
        // (b, b, t, t): cycle back, [i, j, a, k] = sim(nn_ija, u_ik)
        let logits = scaled_similarity(&nn, &e_i_b, temp)?;

        // keep ordered pairs i != j, i-major like XIRL: (p, t, t)
        let pairs: Vec<u32> = (0..b)
            .flat_map(|i| {
                (0..b)
                    .filter(move |&j| j != i)
                    .map(move |j| (i * b + j) as u32)
            })
            .collect();
        let p = pairs.len();
        let pair_idx = Tensor::from_vec(pairs.clone(), p, embs.device())?;
        let logits = logits.reshape((b * b, t, t))?.index_select(&pair_idx, 0)?;

        // (b, t) times, then (p, t): the times of each pair's first video i
        let times = if self.cfg.normalize_indices {
            steps.broadcast_div(&seq_lens.unsqueeze(1)?)?
        } else {
            steps.clone()
        };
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
                let dev = times
                    .unsqueeze(1)?
                    .broadcast_sub(&pred.unsqueeze(2)?)?
                    .sqr()?;
                let var = (dev * &beta)?.sum(D::Minus1)?; // (p, t)
                let log_var = var.log()?;
                let lam = self.cfg.variance_lambda;
                ((sq_err * log_var.neg()?.exp()?)? + (log_var * lam)?)?.mean_all()?
            }
        };
        Ok(loss)
    }
}
