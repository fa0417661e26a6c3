//! LIFS: [`LifsMethodConfig`] and its [`Model`], a ResNet with a linear head and a U-Net decoder
//! over the ResNet's stages.
//!
//! Featurizer: [`frame_tensor`] (the whole frame). Encoder: a ResNet in torchvision's layout
//! whose `fc` is the `Linear(512, 32)` embedding head (`encoder.resnet.*`). Decoder:
//! [`UNetDecoder`] on the pooled last stage and the stage outputs (`decoder.*`), reconstructing
//! the frame at a quarter of its side (28 px for 112). Objective: the same-time loss
//! ([`crate::LifsLoss`]) on 15 evenly strided frames plus the reconstruction error against the
//! frame resized bilinearly (`align_corners = true`, as the reference), weight 1.
//!
//! | preset  | input  | ResNet widths (blocks)   | embedding | frames per video | reconstruction |
//! |---------|--------|--------------------------|-----------|------------------|----------------|
//! | `paper` | 112 px | 64/128/256/512 (2,2,2,2) | 32        | 15               | 28 px          |
//! | `small` | 64 px  | 16/32/64/128 (1,1,1,1)   | 32        | 8                | 16 px          |
//! | `tiny`  | 32 px  | 4/8/8/16 (1,1,1,1)       | 8         | 4                | 8 px           |

use candle_core::{Device, Tensor};
use candle_nn::VarBuilder;
use serde::{Deserialize, Serialize};

use crate::error::{Result, VirlError};
use crate::featurize::{frame_tensor, MissedDetections};
use crate::methods::{Encoded, FrameRef, MethodConfig, Model};
use crate::nn::{interpolate_bilinear, ResNet, ResNetConfig, UNetDecoder, UNetDecoderConfig};
use crate::objectives::ObjectiveConfig;

/// LIFS's network and objective.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LifsMethodConfig {
    /// Side of the square input frames in pixels.
    pub image_size_px: usize,
    /// The network; its `num_classes` is the embedding size (the linear head).
    pub resnet: ResNetConfig,
    /// The U-Net decoder over the ResNet's stages.
    pub decoder: UNetDecoderConfig,
    /// The pretraining objective (same-time loss + reconstruction).
    pub objective: ObjectiveConfig,
}

impl LifsMethodConfig {
    /// Checks the parts.
    pub fn validate(&self) -> Result<()> {
        if self.image_size_px < 8 {
            return Err(VirlError::config("image_size_px must be at least 8"));
        }
        self.resnet.validate()?;
        if self.resnet.num_classes.is_none() {
            return Err(VirlError::config("LIFS's resnet needs num_classes (the embedding head)"));
        }
        self.decoder.validate()?;
        if self.decoder != UNetDecoderConfig::for_resnet(&self.resnet) {
            return Err(VirlError::config(
                "LIFS's decoder must be sized for its resnet (UNetDecoderConfig::for_resnet)",
            ));
        }
        self.objective.validate_for("LIFS", true)
    }
}

/// The LIFS network.
#[derive(Debug, Clone)]
pub struct LifsModel {
    config: MethodConfig,
    resnet: ResNet,
    decoder: UNetDecoder,
    image_size_px: usize,
    device: Device,
}

impl LifsModel {
    /// Builds the network of `cfg` over `vb`.
    pub fn new(cfg: &LifsMethodConfig, vb: VarBuilder) -> Result<Self> {
        cfg.validate()?;
        Ok(Self {
            config: MethodConfig::Lifs(cfg.clone()),
            resnet: ResNet::new(&cfg.resnet, vb.pp("encoder").pp("resnet"))?,
            decoder: UNetDecoder::new(&cfg.decoder, vb.pp("decoder"))?,
            image_size_px: cfg.image_size_px,
            device: vb.device().clone(),
        })
    }
}

impl Model for LifsModel {
    fn config(&self) -> &MethodConfig {
        &self.config
    }

    fn embed(&self, frames: &[FrameRef<'_>], _missed: &mut MissedDetections) -> Result<Tensor> {
        // no decoder here: the plain forward pass keeps no stage outputs alive
        let x = frame_tensor(frames, self.image_size_px, &self.device)?; // (n, 3, s, s)
        Ok(candle_core::Module::forward(&self.resnet, &x)?)
    }

    fn encode(&self, frames: &[FrameRef<'_>], _missed: &mut MissedDetections) -> Result<Encoded> {
        let x = frame_tensor(frames, self.image_size_px, &self.device)?; // (n, 3, s, s)
        let stages = self.resnet.forward_stages(&x)?;
        let embeddings = self.resnet.head(stages.last().expect("a ResNet has stages"))?; // (n, e)
        let prediction = self.decoder.forward(&stages, true)?; // (n, 3, s/4, s/4), BN in train mode
        let (_, _, r, _) = prediction.dims4()?;
        let target = interpolate_bilinear(&x, (r, r), true)?.detach();
        Ok(Encoded { embeddings, reconstruction: Some((prediction, target)) })
    }
}
