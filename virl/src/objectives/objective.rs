//! [`Objective`]: a method's pretraining loss, as named weighted terms over sampled clips.
//!
//! ```text
//! L = L_align + w_rec * L_rec
//! ```
//!
//! `L_align` is the method's time-alignment or time-contrastive loss on the `(b, t, e)`
//! embeddings of `b` clips of `t` frames (TCC: VIRL, XIRL, GraphIRL; TCN's time-contrastive
//! loss; LIFS's same-time loss), and `L_rec` the mean squared error of the model's
//! reconstruction against its target (VIRL: the non-agent objects; LIFS: the frame), present only
//! when `w_rec > 0`. The terms' names ([`Objective::term_names`]) are the trainer's log columns.
//! The clip sampler belongs to the objective: TCC takes random sorted frames, TCN a window,
//! LIFS evenly strided frames.

use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};
use virl_rng::SeededRng;

use crate::error::{Result, VirlError};
use crate::methods::Encoded;
use crate::objectives::{sample_tcn_pairs, ClipSampler, LifsConfig, LifsLoss, TccConfig, TccLoss, TcnConfig, TcnLoss};

/// The alignment term and its knobs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "loss", rename_all = "snake_case", deny_unknown_fields)]
pub enum AlignmentLoss {
    /// Temporal cycle-consistency ([`TccLoss`]).
    Tcc(TccConfig),
    /// TCN's single-view time-contrastive loss ([`TcnLoss`]), pairs drawn per clip.
    Tcn(TcnConfig),
    /// LIFS's same-time loss ([`LifsLoss`]).
    Lifs(LifsConfig),
}

impl AlignmentLoss {
    /// The term's name in logs.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Tcc(_) => "tcc",
            Self::Tcn(_) => "tcn",
            Self::Lifs(_) => "lifs",
        }
    }
}

/// What a method optimises during pretraining.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectiveConfig {
    /// Which frames of each video a step sees.
    pub sampler: ClipSampler,
    /// The time-alignment term.
    pub alignment: AlignmentLoss,
    /// Weight of the reconstruction term (the paper's lambda_1; 0: no reconstruction).
    pub reconstruction_weight: f64,
}

impl ObjectiveConfig {
    /// Checks every part for a model with or without a decoder (`method` names it in errors):
    /// a reconstruction term needs one.
    pub fn validate_for(&self, method: &str, has_decoder: bool) -> Result<()> {
        self.validate()?;
        if self.reconstruction_weight > 0.0 && !has_decoder {
            return Err(VirlError::config(format!("{method} has no decoder: reconstruction_weight must be 0")));
        }
        Ok(())
    }

    /// Checks every part.
    pub fn validate(&self) -> Result<()> {
        self.sampler.validate()?;
        match &self.alignment {
            AlignmentLoss::Tcc(c) => c.validate()?,
            AlignmentLoss::Tcn(c) => {
                c.validate()?;
                if self.sampler.frames_per_video < c.min_window() {
                    return Err(VirlError::config(format!(
                        "objective: TCN with neg_radius {} needs clips of at least {} frames, the sampler takes {}",
                        c.neg_radius,
                        c.min_window(),
                        self.sampler.frames_per_video
                    )));
                }
            }
            AlignmentLoss::Lifs(c) => c.validate()?,
        }
        if !(self.reconstruction_weight.is_finite() && self.reconstruction_weight >= 0.0) {
            return Err(VirlError::config("objective: reconstruction_weight must be finite and >= 0"));
        }
        Ok(())
    }
}

/// The sampled frames of a batch of clips: `steps[v]` are the frame indices taken from video `v`
/// of length `seq_lens[v]`; every clip has the same number of frames.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SampledClips {
    /// `(b, t)` frame indices.
    pub steps: Vec<Vec<usize>>,
    /// `(b,)` video lengths in frames.
    pub seq_lens: Vec<usize>,
}

impl SampledClips {
    /// `(b, t)`, checking that the clips are non-empty, of one length and inside their videos.
    pub fn dims(&self) -> Result<(usize, usize)> {
        let b = self.steps.len();
        let t = self.steps.first().map_or(0, Vec::len);
        if b == 0 || t == 0 || self.seq_lens.len() != b {
            return Err(VirlError::input(format!(
                "clips: {b} step lists and {} lengths (need equal, non-empty)",
                self.seq_lens.len()
            )));
        }
        for (v, (s, &len)) in self.steps.iter().zip(&self.seq_lens).enumerate() {
            if s.len() != t {
                return Err(VirlError::input(format!("clip {v} has {} frames, expected {t}", s.len())));
            }
            if let Some(&k) = s.iter().find(|&&k| k >= len) {
                return Err(VirlError::input(format!("clip {v}: frame {k} is outside its length {len}")));
            }
        }
        Ok((b, t))
    }
}

/// The loss terms of one step: the total to differentiate and each named term (unweighted).
#[derive(Debug, Clone)]
pub struct LossTerms {
    /// `L_align + w_rec * L_rec`.
    pub total: Tensor,
    /// `(name, value)` in [`Objective::term_names`] order.
    pub terms: Vec<(&'static str, Tensor)>,
}

/// A built objective.
#[derive(Debug, Clone)]
pub struct Objective {
    cfg: ObjectiveConfig,
}

impl Objective {
    /// Builds the loss of `cfg`.
    pub fn new(cfg: &ObjectiveConfig) -> Result<Self> {
        cfg.validate()?;
        Ok(Self { cfg: cfg.clone() })
    }

    /// The config.
    pub fn config(&self) -> &ObjectiveConfig {
        &self.cfg
    }

    /// Names of the terms, in log order (`["tcc", "rec"]` for VIRL).
    pub fn term_names(&self) -> Vec<&'static str> {
        let mut names = vec![self.cfg.alignment.name()];
        if self.cfg.reconstruction_weight > 0.0 {
            names.push("rec");
        }
        names
    }

    /// The loss of clips whose frames the model encoded (video-major, `b * t` rows); `rng`
    /// draws whatever the loss samples itself (TCN's pairs).
    pub fn loss(&self, encoded: &Encoded, clips: &SampledClips, rng: &mut SeededRng) -> Result<LossTerms> {
        let (b, t) = clips.dims()?;
        let (n, e) = encoded.embeddings.dims2()?;
        if n != b * t {
            return Err(VirlError::input(format!("{n} embeddings for {b} clips of {t} frames")));
        }
        let emb = encoded.embeddings.reshape((b, t, e))?; // (b, t, e)
        let dev = emb.device();
        let align = match &self.cfg.alignment {
            AlignmentLoss::Tcc(c) => {
                let (steps, lens) = clip_tensors(clips, dev)?;
                TccLoss::new(c).forward(&emb, &steps, &lens)?
            }
            AlignmentLoss::Tcn(c) => {
                let pairs =
                    (0..b).map(|_| sample_tcn_pairs(c, t, &mut |n| rng.below(n))).collect::<Result<Vec<_>>>()?;
                TcnLoss::new(c).forward(&emb, &pairs)?
            }
            AlignmentLoss::Lifs(c) => LifsLoss::new(c).forward(&emb)?,
        };
        let mut terms = vec![(self.cfg.alignment.name(), align.clone())];
        let mut total = align;
        if self.cfg.reconstruction_weight > 0.0 {
            let (pred, target) = encoded.reconstruction.as_ref().ok_or_else(|| {
                VirlError::config("objective: reconstruction_weight > 0 but the model has no decoder")
            })?;
            let rec = (pred - target)?.sqr()?.mean_all()?;
            total = (&total + (&rec * self.cfg.reconstruction_weight)?)?;
            terms.push(("rec", rec));
        }
        Ok(LossTerms { total, terms })
    }
}

/// `(b, t)` frame indices and `(b,)` lengths as f32 tensors.
fn clip_tensors(clips: &SampledClips, dev: &Device) -> Result<(Tensor, Tensor)> {
    let (b, t) = clips.dims()?;
    let steps: Vec<f32> = clips.steps.iter().flatten().map(|&s| s as f32).collect();
    let lens: Vec<f32> = clips.seq_lens.iter().map(|&l| l as f32).collect();
    Ok((Tensor::from_vec(steps, (b, t), dev)?, Tensor::from_vec(lens, b, dev)?))
}
