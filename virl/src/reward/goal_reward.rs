//! [`GoalReward`]: the learned reward of section 3.4.
//!
//! With `g` the mean embedding of the demonstrations' last frames and `d(I) = ||phi(I) - g||^2`:
//!
//! ```text
//! squared:      r(I) = -d(I) / s,           s = mean over demos of d(first frame)
//! log_squared:  r(I) = -ln(d(I) + 1) / s,   s = mean over demos of ln(d(first frame) + 1)
//! ```
//!
//! so a typical start state scores about -1 and the goal 0. The paper gives the forms and calls
//! `s` a rescaling parameter; choosing it from the first frames, as XIRL does for its distance
//! scale, is ours. Frames should be un-augmented (XIRL computed `g` on augmented frames).
//!
//! ```
//! use candle_core::{Device, Tensor};
//! use virl::{GoalReward, RewardForm};
//! let dev = Device::Cpu;
//! let first = Tensor::from_vec(vec![0f32, 0., 2., 0.], (2, 2), &dev).unwrap();
//! let last = Tensor::from_vec(vec![1f32, 2., 1., 2.], (2, 2), &dev).unwrap();
//! let r = GoalReward::fit(&first, &last, RewardForm::Squared).unwrap();
//! assert_eq!(r.goal, vec![1.0, 2.0]);
//! assert_eq!(r.scale, 5.0); // both first frames are at squared distance 1 + 4
//! let at_goal = r.rewards(&Tensor::from_vec(vec![1f32, 2.], (1, 2), &dev).unwrap()).unwrap();
//! assert_eq!(at_goal, vec![0.0]);
//! ```

use candle_core::Tensor;
use serde::{Deserialize, Serialize};

use crate::error::{Result, VirlError};

/// Which distance-to-reward map to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "envs", derive(clap::ValueEnum), value(rename_all = "snake_case"))]
#[serde(rename_all = "snake_case")]
pub enum RewardForm {
    /// `-||phi - g||^2 / s`.
    Squared,
    /// `-ln(||phi - g||^2 + 1) / s` (the paper's form for its hardest extrapolation).
    #[cfg_attr(feature = "envs", value(alias = "log-squared"))]
    LogSquared,
}

/// Goal embedding, scale and form: all a learned reward needs beside the encoder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GoalReward {
    /// `g`: mean of the demonstrations' last-frame embeddings.
    pub goal: Vec<f32>,
    /// `s`: mean first-frame distance (in the form's units).
    pub scale: f64,
    /// The map from distance to reward.
    pub form: RewardForm,
}

/// `(b, e)` embeddings -> squared distances to `goal` as f64.
fn sq_dists(emb: &Tensor, goal: &[f32]) -> Result<Vec<f64>> {
    let (b, e) = emb.dims2()?;
    if e != goal.len() {
        return Err(VirlError::input(format!("embeddings have {e} dims, the goal has {}", goal.len())));
    }
    let v = emb.to_dtype(candle_core::DType::F32)?.flatten_all()?.to_vec1::<f32>()?;
    Ok((0..b)
        .map(|i| {
            v[i * e..(i + 1) * e]
                .iter()
                .zip(goal)
                .map(|(x, g)| {
                    let d = f64::from(*x) - f64::from(*g);
                    d * d
                })
                .sum()
        })
        .collect())
}

impl RewardForm {
    fn apply(self, d2: f64) -> f64 {
        match self {
            Self::Squared => d2,
            Self::LogSquared => d2.ln_1p(),
        }
    }
}

impl GoalReward {
    /// Fits `g` and `s` from the first- and last-frame embeddings of the demonstrations,
    /// `(k, e)` each.
    pub fn fit(first: &Tensor, last: &Tensor, form: RewardForm) -> Result<Self> {
        let (k, e) = last.dims2()?;
        if k == 0 || first.dims2()?.1 != e || first.dims2()?.0 == 0 {
            return Err(VirlError::input(format!(
                "goal reward: first {:?} and last {:?} embeddings must be non-empty (k, e)",
                first.dims(),
                last.dims()
            )));
        }
        let goal = last.to_dtype(candle_core::DType::F32)?.mean(0)?.to_vec1::<f32>()?;
        let d = sq_dists(first, &goal)?;
        let scale = d.iter().map(|&x| form.apply(x)).sum::<f64>() / d.len() as f64;
        if !(scale.is_finite() && scale > 0.0) {
            return Err(VirlError::input(format!(
                "goal reward: first frames sit at mean distance {scale} from the goal, \
                 need a positive finite scale"
            )));
        }
        Ok(Self { goal, scale, form })
    }

    /// The reward of one embedding (its length must be the goal's).
    pub fn reward_of(&self, emb: &[f32]) -> f32 {
        let d2: f64 = emb
            .iter()
            .zip(&self.goal)
            .map(|(x, g)| {
                let d = f64::from(*x) - f64::from(*g);
                d * d
            })
            .sum();
        self.reward_of_sq_dist(d2)
    }

    fn reward_of_sq_dist(&self, d2: f64) -> f32 {
        (-self.form.apply(d2) / self.scale) as f32
    }

    /// Rewards of `(b, e)` embeddings, `(b,)`.
    pub fn rewards(&self, emb: &Tensor) -> Result<Vec<f32>> {
        Ok(sq_dists(emb, &self.goal)?.into_iter().map(|d2| self.reward_of_sq_dist(d2)).collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    fn t(v: Vec<f32>, rows: usize) -> Tensor {
        let cols = v.len() / rows;
        Tensor::from_vec(v, (rows, cols), &Device::Cpu).unwrap()
    }

    #[test]
    fn squared_form_by_hand() {
        // last frames (2, 0) and (0, 2) -> g = (1, 1)
        // first frames (4, 5) -> d2 = 9 + 16 = 25 and (1, 1) -> 0: s = 12.5
        let r = GoalReward::fit(&t(vec![4., 5., 1., 1.], 2), &t(vec![2., 0., 0., 2.], 2), RewardForm::Squared).unwrap();
        assert_eq!(r.goal, vec![1.0, 1.0]);
        assert_eq!(r.scale, 12.5);
        // (4, 5): -25 / 12.5 = -2; (1, 2): -1 / 12.5 = -0.08; goal: 0
        let got = r.rewards(&t(vec![4., 5., 1., 2., 1., 1.], 3)).unwrap();
        assert_eq!(got, vec![-2.0, -0.08, 0.0]);
    }

    #[test]
    fn log_form_by_hand() {
        // g = (0, 0); first frames at d2 = 3 and e - 1 (so ln(d2 + 1) = ln 4 and 1)
        let e1 = (std::f32::consts::E - 1.0).sqrt();
        let r = GoalReward::fit(
            &t(vec![1., 2f32.sqrt(), e1, 0.], 2),
            &t(vec![1., -1., -1., 1.], 2),
            RewardForm::LogSquared,
        )
        .unwrap();
        let s = (4f64.ln() + 1.0) / 2.0;
        assert!((r.scale - s).abs() < 1e-6, "{} vs {s}", r.scale);
        let got = r.rewards(&t(vec![0., 0., 3., 0.], 2)).unwrap();
        assert_eq!(got[0], 0.0);
        let want = -(10f64.ln() / s) as f32; // d2 = 9
        assert!((got[1] - want).abs() < 1e-6, "{} vs {want}", got[1]);
    }

    #[test]
    fn a_typical_start_state_scores_minus_one() {
        let first = t(vec![3., 0., 0., 4., -3., 0.], 3);
        let last = t(vec![0., 0., 0., 0., 0., 0.], 3);
        for form in [RewardForm::Squared, RewardForm::LogSquared] {
            let r = GoalReward::fit(&first, &last, form).unwrap();
            let mean: f32 = r.rewards(&first).unwrap().iter().sum::<f32>() / 3.0;
            assert!((mean + 1.0).abs() < 1e-6, "{form:?}: {mean}");
        }
    }

    #[test]
    fn degenerate_inputs_are_errors() {
        let same = t(vec![1., 2.], 1);
        assert!(matches!(GoalReward::fit(&same, &same, RewardForm::Squared), Err(VirlError::InvalidInput(_))));
        let r = GoalReward::fit(&t(vec![0., 0.], 1), &same, RewardForm::Squared).unwrap();
        assert!(matches!(r.rewards(&t(vec![1., 2., 3.], 1)), Err(VirlError::InvalidInput(_))));
        assert!(matches!(
            GoalReward::fit(&t(vec![0., 0., 0.], 1), &same, RewardForm::Squared),
            Err(VirlError::InvalidInput(_))
        ));
    }

    #[test]
    fn serialises_as_plain_json() {
        let r = GoalReward { goal: vec![0.5, -1.0], scale: 2.0, form: RewardForm::LogSquared };
        let s = serde_json::to_string(&r).unwrap();
        assert_eq!(s, r#"{"goal":[0.5,-1.0],"scale":2.0,"form":"log_squared"}"#);
        assert_eq!(serde_json::from_str::<GoalReward>(&s).unwrap(), r);
    }
}
