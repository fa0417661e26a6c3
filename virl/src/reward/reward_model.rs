//! [`RewardModel`]: a trained encoder folder of any method, the learned reward as a function of
//! frames and boxes.
//!
//! An encoder folder holds two files, both written atomically:
//!
//! ```text
//! DIR/encoder.safetensors   the Checkpoint (method, config, parameters)
//! DIR/reward.json           method and config again, GoalReward: goal embedding g, scale s,
//!                           form (squared | log_squared), what it was trained on
//! ```
//!
//! Frames of any size are resized to the encoder's input (area averaging, boxes scaled),
//! embedded by the method's [`Model`] in batches of [`RewardModel::BATCH_FRAMES`] and mapped to
//! `r = -||phi - g||^2 / s` (or the log form): the same reward construction for every method.

use std::path::Path;

use candle_core::Device;
use serde::{Deserialize, Serialize};

use crate::atomic_write::write_atomic;
use crate::data::frame_resize::{resize_area, resize_boxes};
use crate::data::ObjectBox;
use crate::error::{Result, VirlError};
use crate::featurize::MissedDetections;
use crate::methods::{FrameRef, MethodConfig, MethodName, Model};
use crate::reward::GoalReward;
use crate::training::Checkpoint;

/// `reward.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RewardFile {
    format: String,
    /// The method and its architecture (the checkpoint's, repeated for readers of this file).
    method: MethodConfig,
    /// Side of the frames the goal was fitted on, as stored (before resizing to the encoder).
    #[serde(default)]
    source_frame_px: Option<usize>,
    /// What the encoder was trained on (embodiments, debris, steps, data).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    trained_on: Option<TrainedOn>,
    #[serde(flatten)]
    reward: GoalReward,
}

/// Where an encoder comes from, recorded in `reward.json` by `virl pretrain`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainedOn {
    /// Embodiment folders of the training videos.
    pub embodiments: Vec<String>,
    /// Debris counts of the training videos (empty: all in the data).
    pub debris: Vec<usize>,
    /// Training videos.
    pub videos: usize,
    /// Optimiser steps.
    pub steps: usize,
    /// The dataset folder.
    pub data: String,
}

/// A loaded encoder and its goal: frames in, rewards out.
pub struct RewardModel {
    checkpoint: Checkpoint,
    model: Box<dyn Model>,
    /// Goal, scale and form.
    pub reward: GoalReward,
    /// Side of the frames the goal was fitted on, before resizing (None: the encoder's input).
    pub source_frame_px: Option<usize>,
    /// What it was trained on, when known.
    pub trained_on: Option<TrainedOn>,
    missed: MissedDetections,
}

impl std::fmt::Debug for RewardModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RewardModel").field("checkpoint", &self.checkpoint).field("reward", &self.reward).finish()
    }
}

impl RewardModel {
    /// The checkpoint's file name inside an encoder folder.
    pub const ENCODER_FILE: &'static str = "encoder.safetensors";
    /// The goal's file name inside an encoder folder.
    pub const REWARD_FILE: &'static str = "reward.json";
    /// The `format` of `reward.json`.
    pub const FORMAT: &'static str = "virl-reward-v2";
    /// Frames embedded per forward pass.
    pub const BATCH_FRAMES: usize = 64;

    /// A reward model from a checkpoint and its fitted goal.
    pub fn new(checkpoint: Checkpoint, reward: GoalReward) -> Result<Self> {
        let e = checkpoint.config.embedding_dim();
        if reward.goal.len() != e {
            return Err(VirlError::input(format!(
                "the goal embedding has {} dims, the encoder's embedding has {e}",
                reward.goal.len()
            )));
        }
        let model = checkpoint.frozen_model()?;
        Ok(Self {
            checkpoint,
            model,
            reward,
            source_frame_px: None,
            trained_on: None,
            missed: MissedDetections::none(),
        })
    }

    /// Loads `dir/encoder.safetensors` and `dir/reward.json`.
    pub fn load(dir: impl AsRef<Path>) -> Result<Self> {
        Self::load_on(dir, &Device::Cpu)
    }

    /// [`RewardModel::load`] with the parameters on `device`.
    pub fn load_on(dir: impl AsRef<Path>, device: &Device) -> Result<Self> {
        let dir = dir.as_ref();
        if !dir.is_dir() {
            return Err(VirlError::Encoder(format!(
                "{} is not an encoder folder (expected {} and {} in it)",
                dir.display(),
                Self::ENCODER_FILE,
                Self::REWARD_FILE
            )));
        }
        let read = |name: &str| {
            let path = dir.join(name);
            std::fs::read(&path).map_err(|source| VirlError::Io { path, source })
        };
        Self::from_bytes_on(&read(Self::ENCODER_FILE)?, &read(Self::REWARD_FILE)?, dir, device)
    }

    /// [`RewardModel::load`] from the two files' bytes; `origin` (the folder) names them in errors.
    pub fn from_bytes(encoder: &[u8], reward_json: &[u8], origin: &Path) -> Result<Self> {
        Self::from_bytes_on(encoder, reward_json, origin, &Device::Cpu)
    }

    /// [`RewardModel::from_bytes`] with the parameters on `device`.
    pub fn from_bytes_on(encoder: &[u8], reward_json: &[u8], origin: &Path, device: &Device) -> Result<Self> {
        let checkpoint = Checkpoint::from_bytes(encoder, &origin.join(Self::ENCODER_FILE), device)?;
        let path = origin.join(Self::REWARD_FILE);
        let file: RewardFile = serde_json::from_slice(reward_json)
            .map_err(|e| VirlError::Encoder(format!("{}: not a reward file of this version ({e})", path.display())))?;
        if file.method != checkpoint.config {
            return Err(VirlError::Encoder(format!(
                "{}: records a {} model, but {} holds {} with {}",
                path.display(),
                file.method.name(),
                Self::ENCODER_FILE,
                checkpoint.config.name(),
                if file.method.name() == checkpoint.config.name() { "another config" } else { "that method" }
            )));
        }
        if file.format != Self::FORMAT {
            return Err(VirlError::Encoder(format!(
                "{}: format {:?}, expected {:?}",
                path.display(),
                file.format,
                Self::FORMAT
            )));
        }
        if !(file.reward.scale.is_finite() && file.reward.scale > 0.0)
            || file.reward.goal.iter().any(|g| !g.is_finite())
        {
            return Err(VirlError::Encoder(format!(
                "{}: the goal or scale is not finite and positive",
                path.display()
            )));
        }
        let mut model =
            Self::new(checkpoint, file.reward).map_err(|e| VirlError::Encoder(format!("{}: {e}", path.display())))?;
        model.source_frame_px = file.source_frame_px;
        model.trained_on = file.trained_on;
        Ok(model)
    }

    /// [`RewardModel::open`], refusing an encoder of another method than `method` with an
    /// [`VirlError::Encoder`] that names both ([`MethodName::serves_as`]: `Virl` takes either
    /// VIRL graph).
    pub fn open_method(spec: &str, method: MethodName) -> Result<Self> {
        Self::open_method_on(spec, method, &Device::Cpu)
    }

    /// [`RewardModel::open_method`] with the parameters on `device`.
    pub fn open_method_on(spec: &str, method: MethodName, device: &Device) -> Result<Self> {
        let model = Self::open_on(spec, device)?;
        if !model.method().serves_as(method) {
            return Err(VirlError::Encoder(format!(
                "{spec} holds a {} encoder, not {method} (use the learned reward of any method for it)",
                model.method()
            )));
        }
        Ok(model)
    }

    /// The method of the encoder.
    pub fn method(&self) -> MethodName {
        self.checkpoint.config.name()
    }

    /// Opens an encoder by name: `builtin:NAME` (see [`crate::builtin_encoders`]) or a folder.
    pub fn open(spec: &str) -> Result<Self> {
        Self::open_on(spec, &Device::Cpu)
    }

    /// [`RewardModel::open`] with the parameters on `device` (see [`crate::device`]).
    pub fn open_on(spec: &str, device: &Device) -> Result<Self> {
        match spec.strip_prefix("builtin:") {
            #[cfg(feature = "builtin-encoders")]
            Some(name) => crate::builtin_encoders::load_on(name, device),
            #[cfg(not(feature = "builtin-encoders"))]
            Some(name) => Err(VirlError::input(format!(
                "builtin:{name}: this build of virl has no built-in encoders (feature `builtin-encoders`)"
            ))),
            None => Self::load_on(spec, device),
        }
    }

    /// The side at which a simulator should render frames for this reward: the stored size of
    /// the frames its goal was fitted on (they are resized to the encoder's input like those).
    pub fn render_size_px(&self) -> usize {
        self.source_frame_px.unwrap_or_else(|| self.image_size_px())
    }

    /// Writes the folder (each file atomically).
    pub fn save(&self, dir: impl AsRef<Path>) -> Result<()> {
        let dir = dir.as_ref();
        std::fs::create_dir_all(dir).map_err(|source| VirlError::Io { path: dir.to_path_buf(), source })?;
        self.checkpoint.save(dir.join(Self::ENCODER_FILE))?;
        let file = RewardFile {
            format: Self::FORMAT.into(),
            method: self.checkpoint.config.clone(),
            source_frame_px: self.source_frame_px,
            trained_on: self.trained_on.clone(),
            reward: self.reward.clone(),
        };
        let json = serde_json::to_vec_pretty(&file).map_err(|e| VirlError::input(e.to_string()))?;
        write_atomic(&dir.join(Self::REWARD_FILE), &json)
    }

    /// The encoder's checkpoint.
    pub fn checkpoint(&self) -> &Checkpoint {
        &self.checkpoint
    }

    /// Side of the encoder's input frames.
    pub fn image_size_px(&self) -> usize {
        self.checkpoint.config.image_size_px()
    }

    /// Missed-detection injection at inference (paper A.5): each object's crop is zeroed with
    /// probability `p`, drawn from a PCG seeded with `seed`.
    pub fn set_missed_detection(&mut self, p: f64, seed: u64) -> Result<()> {
        self.missed = MissedDetections::new(p, seed)?;
        Ok(())
    }

    /// Embeddings `(n, embedding_dim)` of `n` frames `u8 (n, h, w, 3)` with their boxes (in the
    /// frames' pixels), as rows.
    pub fn embed(&mut self, frames: &[u8], h: usize, w: usize, boxes: &[Vec<ObjectBox>]) -> Result<Vec<Vec<f32>>> {
        let n = boxes.len();
        let frame_bytes = h * w * 3;
        if frame_bytes == 0 || frames.len() != n * frame_bytes {
            return Err(VirlError::input(format!(
                "{} frame bytes for {n} box lists of {h} x {w} x 3 frames",
                frames.len()
            )));
        }
        let s = self.image_size_px();
        let mut out = Vec::with_capacity(n);
        for start in (0..n).step_by(Self::BATCH_FRAMES) {
            let end = (start + Self::BATCH_FRAMES).min(n);
            let resized: Vec<(Vec<u8>, Vec<ObjectBox>)> = if (h, w) == (s, s) {
                Vec::new()
            } else {
                (start..end)
                    .map(|k| {
                        let frame = &frames[k * frame_bytes..(k + 1) * frame_bytes];
                        Ok((resize_area(frame, h, w, s, s)?, resize_boxes(&boxes[k], h, w, s, s)))
                    })
                    .collect::<Result<_>>()?
            };
            let refs: Vec<FrameRef<'_>> = if resized.is_empty() {
                (start..end)
                    .map(|k| FrameRef { rgb_hw3: &frames[k * frame_bytes..(k + 1) * frame_bytes], boxes: &boxes[k] })
                    .collect()
            } else {
                resized.iter().map(|(f, b)| FrameRef { rgb_hw3: f, boxes: b }).collect()
            };
            out.extend(self.model.embed(&refs, &mut self.missed)?.to_vec2::<f32>()?);
        }
        Ok(out)
    }

    /// Rewards of `n` frames (see [`RewardModel::embed`]).
    pub fn rewards(&mut self, frames: &[u8], h: usize, w: usize, boxes: &[Vec<ObjectBox>]) -> Result<Vec<f32>> {
        let emb = self.embed(frames, h, w, boxes)?;
        Ok(self.rewards_of(&emb))
    }

    /// Rewards of embeddings from [`RewardModel::embed`].
    pub fn rewards_of(&self, embeddings: &[Vec<f32>]) -> Vec<f32> {
        embeddings.iter().map(|e| self.reward.reward_of(e)).collect()
    }
}
