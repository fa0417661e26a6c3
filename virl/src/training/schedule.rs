//! [`TrainSchedule`]: how a pretraining run optimises, apart from what the model is.
//!
//! The architecture ([`crate::MethodConfig`]) identifies a model and travels with its
//! checkpoint; the schedule belongs to the run: it is stored in the run's state file, so a
//! resumed run must use the same one, but an encoder folder does not depend on it.
//!
//! | preset | batch | Adam lr | weight decay | steps |
//! |---|---|---|---|---|
//! | `paper` | 4 videos | 1e-5 | 1e-4 | 4,000 (LIFS 8,000) |
//! | `small` | 4 videos | 1e-4 | 1e-4 | 1,000 |
//! | `tiny` | 2 videos | 1e-3 | 0 | 10 |
//!
//! `paper` is XIRL's X-MAGICAL pretraining (`../shared/reference/baselines.md`); `small` trades a
//! higher learning rate for fewer steps on a CPU.

use serde::{Deserialize, Serialize};

use crate::error::{Result, VirlError};
use crate::methods::{MethodName, Preset};

/// Batch, optimiser and length of a pretraining run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainSchedule {
    /// Videos per batch (distinct while there are enough).
    pub batch_videos: usize,
    /// Adam learning rate.
    pub learning_rate: f64,
    /// Adam's coupled L2 weight decay (torch's `Adam(weight_decay=...)`).
    pub weight_decay: f64,
    /// Optimiser steps of a run (a resumed run stops at the same total).
    pub steps: usize,
    /// Probability that each object is dropped while training (missed-detection injection).
    pub missed_detection_p: f64,
}

impl TrainSchedule {
    /// The schedule of a method's preset.
    pub fn preset(method: MethodName, preset: Preset) -> Self {
        // XIRL's LIFS config doubles the iterations
        let paper_steps = if method == MethodName::Lifs { 8000 } else { 4000 };
        match preset {
            Preset::Paper => Self {
                batch_videos: 4,
                learning_rate: 1e-5,
                weight_decay: 1e-4,
                steps: paper_steps,
                missed_detection_p: 0.0,
            },
            Preset::Small => {
                Self { batch_videos: 4, learning_rate: 1e-4, weight_decay: 1e-4, steps: 1000, missed_detection_p: 0.0 }
            }
            Preset::Tiny => {
                Self { batch_videos: 2, learning_rate: 1e-3, weight_decay: 0.0, steps: 10, missed_detection_p: 0.0 }
            }
        }
    }

    /// Checks the values.
    pub fn validate(&self) -> Result<()> {
        if self.batch_videos < 2 {
            return Err(VirlError::config("schedule: batch_videos must be at least 2 (the losses compare videos)"));
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return Err(VirlError::config("schedule: learning_rate must be positive and finite"));
        }
        if !(self.weight_decay.is_finite() && self.weight_decay >= 0.0) {
            return Err(VirlError::config("schedule: weight_decay must be finite and >= 0"));
        }
        if !(0.0..=1.0).contains(&self.missed_detection_p) {
            return Err(VirlError::config("schedule: missed_detection_p must be in [0, 1]"));
        }
        Ok(())
    }
}
