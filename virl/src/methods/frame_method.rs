//! XIRL and TCN: a ResNet with a linear head over the whole frame ([`FrameMethodConfig`]).
//!
//! Featurizer: [`frame_tensor`] (the frame in `[0, 1]`, no detections). Encoder: a ResNet in
//! torchvision's layout whose `fc` is XIRL's `Linear(512, 32)` embedding head (`encoder.resnet.*`).
//! Objective: XIRL's TCC on 40 uniformly sampled frames, or TCN's time-contrastive loss on a
//! 40-frame window (`../shared/reference/baselines.md`). The reference trains with data
//! augmentation; here no method is augmented (VIRL uses none), so all see the same pixels.
//!
//! | preset  | input  | ResNet widths (blocks)   | embedding | frames per video |
//! |---------|--------|--------------------------|-----------|------------------|
//! | `paper` | 112 px | 64/128/256/512 (2,2,2,2) | 32        | 40               |
//! | `small` | 64 px  | 16/32/64/128 (1,1,1,1)   | 32        | 8 (TCN: 12)      |
//! | `tiny`  | 32 px  | 4/8/8/16 (1,1,1,1)       | 8         | 4 (TCN: 10)      |

use candle_core::{Device, Module, Tensor};
use candle_nn::VarBuilder;
use serde::{Deserialize, Serialize};

use crate::error::{Result, VirlError};
use crate::featurize::{frame_tensor, MissedDetections};
use crate::methods::{Encoded, FrameRef, MethodConfig, Model, Preset};
use crate::nn::{ResNet, ResNetConfig};
use crate::objectives::ObjectiveConfig;

/// A whole-frame ResNet encoder and its objective.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrameMethodConfig {
    /// Side of the square input frames in pixels.
    pub image_size_px: usize,
    /// The network; its `num_classes` is the embedding size (the linear head).
    pub resnet: ResNetConfig,
    /// The pretraining objective.
    pub objective: ObjectiveConfig,
}

impl FrameMethodConfig {
    /// The ResNet of a preset with an embedding head of `embedding_dim`, at its input size.
    pub fn preset_network(preset: Preset) -> (usize, ResNetConfig) {
        match preset {
            Preset::Paper => (112, ResNetConfig::resnet18().with_head(32)),
            Preset::Small => (64, ResNetConfig::narrow(16, vec![16, 32, 64, 128]).with_head(32)),
            Preset::Tiny => (32, ResNetConfig::narrow(4, vec![4, 8, 8, 16]).with_head(8)),
        }
    }

    /// Checks the parts.
    pub fn validate(&self) -> Result<()> {
        if self.image_size_px < 8 {
            return Err(VirlError::config("image_size_px must be at least 8"));
        }
        self.resnet.validate()?;
        if self.resnet.num_classes.is_none() {
            return Err(VirlError::config("a frame method's resnet needs num_classes (the embedding head)"));
        }
        self.objective.validate_for("XIRL and TCN", false)
    }
}

/// The network of XIRL or TCN.
#[derive(Debug, Clone)]
pub struct FrameModel {
    config: MethodConfig,
    resnet: ResNet,
    image_size_px: usize,
    device: Device,
}

impl FrameModel {
    /// Builds the network of `cfg` (tagged XIRL or TCN) over `vb`.
    pub fn new(config: MethodConfig, cfg: &FrameMethodConfig, vb: VarBuilder) -> Result<Self> {
        cfg.validate()?;
        Ok(Self {
            config,
            resnet: ResNet::new(&cfg.resnet, vb.pp("encoder").pp("resnet"))?,
            image_size_px: cfg.image_size_px,
            device: vb.device().clone(),
        })
    }
}

impl Model for FrameModel {
    fn config(&self) -> &MethodConfig {
        &self.config
    }

    fn embed(&self, frames: &[FrameRef<'_>], _missed: &mut MissedDetections) -> Result<Tensor> {
        let x = frame_tensor(frames, self.image_size_px, &self.device)?; // (n, 3, s, s)
        Ok(self.resnet.forward(&x)?) // (n, e)
    }

    fn encode(&self, frames: &[FrameRef<'_>], missed: &mut MissedDetections) -> Result<Encoded> {
        Ok(Encoded { embeddings: self.embed(frames, missed)?, reconstruction: None })
    }
}
