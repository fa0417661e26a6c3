//! [`pretrain`] (feature `envs`): one pretraining run from a dataset folder, the whole job of
//! `virl pretrain` (the Python package runs this same code): choose the training embodiments,
//! load the videos, fit the method to them, train (resuming the folder's run), fit the reward.

use std::path::PathBuf;
use std::time::Instant;

use serde::{Deserialize, Serialize};
use serde_json::{json, Value};
use virl_envs::Embodiment;

use crate::data::{load_videos, name_key, VideoFilter};
use crate::error::{Result, VirlError};
use crate::methods::{MethodConfig, MethodName, Preset};
use crate::reward::{RewardForm, TrainedOn};
use crate::training::{PretrainOptions, Pretrainer, StepLog, TrainSchedule};

/// One pretraining run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PretrainSpec {
    /// Dataset folder (`{split}/{embodiment}/{video}/*.png`, as `virl demos` writes).
    pub data: PathBuf,
    /// Output folder (encoder.safetensors, reward.json, train_log.csv, train_state.safetensors).
    pub out: PathBuf,
    /// The method.
    pub method: MethodName,
    /// Its size preset (model and schedule).
    pub preset: Preset,
    /// An architecture instead of the preset's (must be of `method`).
    #[serde(default)]
    pub config: Option<MethodConfig>,
    /// Training embodiments (empty: every embodiment folder of the train split but `holdout`).
    #[serde(default)]
    pub embodiments: Vec<String>,
    /// The embodiment left out of training (the reward is for it).
    #[serde(default)]
    pub holdout: Option<String>,
    /// Debris counts to train on (empty: all).
    #[serde(default)]
    pub debris: Vec<usize>,
    /// Optimiser steps (none: the preset's).
    #[serde(default)]
    pub steps: Option<usize>,
    /// Missed-detection probability during training (none: the preset's, 0).
    #[serde(default)]
    pub missed_detection_p: Option<f64>,
    /// Seed of initialisation and sampling.
    #[serde(default)]
    pub seed: u64,
    /// Validation Kendall's tau every this many steps.
    #[serde(default = "hundred")]
    pub eval_every: usize,
    /// Write the resumable state every this many steps.
    #[serde(default = "fifty")]
    pub checkpoint_every: usize,
    /// Videos per embodiment used for validation.
    #[serde(default = "four")]
    pub valid_videos: usize,
    /// Form of the fitted reward.
    #[serde(default = "squared")]
    pub reward_form: RewardForm,
    /// torchvision ResNet weights (safetensors state_dict) to start a ResNet from.
    #[serde(default)]
    pub init_resnet: Option<PathBuf>,
    /// Device to train on: `cpu` (default), `cuda`, `cuda:N`, `metal` ([`crate::device`]).
    #[serde(default = "crate::default_device_name")]
    pub device: String,
}

fn hundred() -> usize {
    100
}
fn fifty() -> usize {
    50
}
fn four() -> usize {
    4
}
fn squared() -> RewardForm {
    RewardForm::Squared
}

impl PretrainSpec {
    /// A spec with the defaults of `virl pretrain`.
    pub fn new(data: impl Into<PathBuf>, out: impl Into<PathBuf>, method: MethodName, preset: Preset) -> Self {
        Self {
            data: data.into(),
            out: out.into(),
            method,
            preset,
            config: None,
            embodiments: Vec::new(),
            holdout: None,
            debris: Vec::new(),
            steps: None,
            missed_detection_p: None,
            seed: 0,
            eval_every: hundred(),
            checkpoint_every: fifty(),
            valid_videos: four(),
            reward_form: RewardForm::Squared,
            init_resnet: None,
            device: crate::default_device_name(),
        }
    }

    /// The architecture and schedule this spec trains.
    pub fn resolve(&self) -> Result<(MethodConfig, TrainSchedule)> {
        let config = match &self.config {
            Some(c) if c.name() != self.method => {
                return Err(VirlError::config(format!(
                    "the config is of method {}, the run of {}",
                    c.name(),
                    self.method
                )))
            }
            Some(c) => c.clone(),
            None => MethodConfig::preset(self.method, self.preset),
        };
        config.validate()?;
        let mut schedule = TrainSchedule::preset(self.method, self.preset);
        if let Some(s) = self.steps {
            schedule.steps = s;
        }
        if let Some(p) = self.missed_detection_p {
            schedule.missed_detection_p = p;
        }
        schedule.validate()?;
        Ok((config, schedule))
    }

    /// The training embodiments: `embodiments`, or every embodiment folder of the train split but
    /// `holdout`, in the simulator's order.
    pub fn embodiment_names(&self) -> Result<Vec<String>> {
        let holdout = self.holdout.as_deref().map(name_key);
        if let Some(h) = &self.holdout {
            if !Embodiment::ALL.iter().any(|e| name_key(e.name()) == name_key(h))
                && !self.data.join("train").join(h).is_dir()
            {
                return Err(VirlError::input(format!(
                    "holdout {h:?} is neither an embodiment nor a folder of the train split"
                )));
            }
        }
        let chosen: Vec<String> = if self.embodiments.is_empty() {
            let dir = self.data.join("train");
            let mut names: Vec<String> = std::fs::read_dir(&dir)
                .map_err(|e| VirlError::Dataset(format!("{}: {e}", dir.display())))?
                .filter_map(|e| e.ok())
                .filter(|e| e.path().is_dir())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| !n.starts_with('.'))
                .collect();
            names.sort_by_key(|n| {
                let at = Embodiment::ALL.iter().position(|e| name_key(e.name()) == name_key(n));
                (at.unwrap_or(usize::MAX), n.clone())
            });
            names.into_iter().filter(|n| Some(name_key(n)) != holdout).collect()
        } else {
            self.embodiments.clone()
        };
        if let Some(h) = &holdout {
            if chosen.iter().any(|n| &name_key(n) == h) {
                return Err(VirlError::input(format!("holdout {h} is also a training embodiment")));
            }
        }
        if chosen.is_empty() {
            return Err(VirlError::input("no training embodiments left"));
        }
        Ok(chosen)
    }
}

/// Runs (or resumes) the pretraining of `spec`, calling `progress(log, total_steps)` after every
/// step and `status(line)` with what it loads; returns a JSON summary.
pub fn pretrain(
    spec: &PretrainSpec,
    progress: &mut dyn FnMut(&StepLog, usize),
    status: &mut dyn FnMut(&str),
) -> Result<Value> {
    let (mut config, schedule) = spec.resolve()?;
    let embodiments = spec.embodiment_names()?;
    let _lock = crate::FolderLock::acquire(&spec.out, "pretraining run")?;
    let size = config.image_size_px();
    let t0 = Instant::now();
    let filter = VideoFilter {
        split: "train".into(),
        embodiments: embodiments.clone(),
        debris: spec.debris.clone(),
        max_per_embodiment: None,
    };
    let train = load_videos(&spec.data, &filter, size)?;
    let valid_filter =
        VideoFilter { split: "valid".into(), max_per_embodiment: Some(spec.valid_videos), ..filter.clone() };
    let valid = if spec.data.join("valid").is_dir() && spec.valid_videos > 0 {
        load_videos(&spec.data, &valid_filter, size)?
    } else {
        Vec::new()
    };
    config.fit_to_videos(&train)?;
    let load_s = t0.elapsed().as_secs_f64();
    status(&format!(
        "loaded {} training and {} validation videos of {} at {size} px in {load_s:.1} s",
        train.len(),
        valid.len(),
        embodiments.join(", ")
    ));
    let data = std::fs::canonicalize(&spec.data).unwrap_or(spec.data.clone());
    let tag = format!("{}|{}|{:?}", data.display(), embodiments.join(","), spec.debris);
    let device = crate::device(&spec.device)?;
    let init = spec.init_resnet.as_deref();
    let mut trainer = Pretrainer::start_on(&device, &spec.out, &config, &schedule, spec.seed, &tag, init)?;
    let resumed_at = trainer.step();
    let opts = PretrainOptions {
        eval_every: spec.eval_every,
        checkpoint_every: spec.checkpoint_every,
        reward_form: spec.reward_form,
        eval_stride: 3,
        trained_on: Some(TrainedOn {
            embodiments: embodiments.clone(),
            debris: spec.debris.clone(),
            videos: train.len(),
            steps: schedule.steps,
            data: spec.data.display().to_string(),
        }),
    };
    let (mut last_tau, mut last_loss) = (None, f64::NAN);
    let t1 = Instant::now();
    let model = trainer.run(&train, &valid, &opts, &mut |log| {
        last_loss = log.loss;
        if log.valid_kendall_tau.is_some() {
            last_tau = log.valid_kendall_tau;
        }
        progress(log, schedule.steps);
    })?;
    Ok(json!({
        "out": spec.out.display().to_string(),
        "method": spec.method,
        "preset": spec.preset,
        "embodiments": embodiments,
        "debris": spec.debris,
        "train_videos": train.len(),
        "valid_videos": valid.len(),
        "steps": schedule.steps,
        "resumed_at": resumed_at,
        "final_loss": last_loss,
        "valid_kendall_tau": last_tau,
        "reward_scale": model.reward.scale,
        "load_seconds": load_s,
        "train_seconds": t1.elapsed().as_secs_f64(),
    }))
}
