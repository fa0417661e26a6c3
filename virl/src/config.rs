//! [`VirlConfig`]: every knob of the method, as plain serde data with named presets.
//!
//! The presets:
//!
//! | preset  | input  | ResNet widths (blocks)   | node dim | graph transformer     | embedding |
//! |---------|--------|--------------------------|----------|-----------------------|-----------|
//! | `paper` | 112 px | 64/128/256/512 (2,2,2,2) | 512      | 2 layers, 4 x 128     | 512       |
//! | `small` | 64 px  | 16/32/64/128 (1,1,1,1)   | 128      | 2 layers, 2 x 32      | 32        |
//! | `tiny`  | 32 px  | 4/8/8/16 (1,1,1,1)       | 16       | 1 layer, 2 x 4        | 8         |
//!
//! `paper` follows the paper's appendix A.3 (ResNet-18, 512-d node features, 512-d graph
//! embedding) and XIRL's X-MAGICAL pretraining values (4 videos x 40 frames, Adam at 1e-5,
//! 4,000 iterations). The graph transformer's depth and head count, the decoder and
//! `lambda_rec` are not given by the paper: those values are ours. Both presets use
//! `lambda_rec = 1`; a larger weight made the held-out reward follow the robot's position more
//! (`virl/encoders/README.md`). `small` keeps torchvision's ResNet layout with narrow widths and
//! pretrains on 4 videos x 8 frames, 1,000 steps by default, so that pretraining fits a 2-core
//! CPU (the built-in encoders took 300 steps, about 0.8 s a step on one thread); `tiny` is for
//! tests.
//!
//! ```
//! let cfg = virl::VirlConfig::preset("small").unwrap();
//! assert_eq!(cfg.resnet.feature_dim(), 128);
//! let json = serde_json::to_string(&cfg).unwrap();
//! let back: virl::VirlConfig = serde_json::from_str(&json).unwrap();
//! assert_eq!(back, cfg);
//! ```

use serde::{Deserialize, Serialize};

use crate::error::{Result, VirlError};

/// The names accepted by [`VirlConfig::preset`].
pub const PRESET_NAMES: [&str; 3] = ["paper", "small", "tiny"];

/// Everything that defines a VIRL model and its pretraining.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VirlConfig {
    /// Side of the square input frames in pixels (frames are resized to this before graphify).
    pub image_size_px: usize,
    /// The per-object visual encoder.
    pub resnet: ResNetConfig,
    /// The graph encoder.
    pub graph: GraphTransformerConfig,
    /// The reconstruction decoder.
    pub decoder: DecoderConfig,
    /// The temporal cycle-consistency loss.
    pub tcc: TccConfig,
    /// Weight of the reconstruction loss: `L = L_tcc + lambda_rec * L_rec` (the paper's lambda_1).
    pub lambda_rec: f64,
    /// Pretraining schedule.
    pub pretrain: PretrainConfig,
}

/// A ResNet in torchvision's layout (`conv1`, `bn1`, `layer{1..}.{block}.conv1`, ...) built
/// from torchvision's `BasicBlock`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ResNetConfig {
    /// Output channels of the 7x7/2 stem convolution (torchvision: 64).
    pub stem_width: usize,
    /// Output channels of each stage (torchvision ResNet-18: 64, 128, 256, 512).
    pub widths: Vec<usize>,
    /// Basic blocks per stage (ResNet-18: 2, 2, 2, 2).
    pub blocks: Vec<usize>,
    /// Size of the final `fc` layer; `None` omits it and the network returns pooled features.
    pub num_classes: Option<usize>,
}

impl ResNetConfig {
    /// torchvision's ResNet-18 without its classifier.
    pub fn resnet18() -> Self {
        Self { stem_width: 64, widths: vec![64, 128, 256, 512], blocks: vec![2, 2, 2, 2], num_classes: None }
    }

    /// Length of the feature vector the network returns (the last width, or `num_classes`).
    pub fn feature_dim(&self) -> usize {
        match self.num_classes {
            Some(n) => n,
            None => self.widths.last().copied().unwrap_or(self.stem_width),
        }
    }

    /// Checks widths and blocks.
    pub fn validate(&self) -> Result<()> {
        if self.widths.is_empty() || self.widths.len() != self.blocks.len() {
            return Err(VirlError::config(format!(
                "resnet: widths ({}) and blocks ({}) must be non-empty and of equal length",
                self.widths.len(),
                self.blocks.len()
            )));
        }
        if self.stem_width == 0 || self.widths.contains(&0) || self.blocks.contains(&0) {
            return Err(VirlError::config("resnet: widths and blocks must be positive"));
        }
        if self.num_classes == Some(0) {
            return Err(VirlError::config("resnet: num_classes must be positive"));
        }
        Ok(())
    }
}

/// A stack of torch_geometric `TransformerConv` layers, mean pooling and a linear projection.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GraphTransformerConfig {
    /// Number of `TransformerConv` layers (ReLU between layers, none after the last).
    pub layers: usize,
    /// Attention heads per layer.
    pub heads: usize,
    /// Channels per head (torch_geometric's `out_channels`).
    pub head_dim: usize,
    /// Concatenate heads (`heads * head_dim` outputs) or average them (`head_dim` outputs).
    pub concat: bool,
    /// Add the skip connection `W_1 h_i` (torch_geometric's `root_weight`).
    pub root_weight: bool,
    /// Length of an edge feature (1: the centre distance).
    pub edge_dim: usize,
    /// Length of the final graph embedding (output of the projection head).
    pub embedding_dim: usize,
}

impl GraphTransformerConfig {
    /// Width of a layer's output node features.
    pub fn layer_out_dim(&self) -> usize {
        if self.concat {
            self.heads * self.head_dim
        } else {
            self.head_dim
        }
    }

    /// Checks the sizes.
    pub fn validate(&self) -> Result<()> {
        if self.layers == 0 || self.heads == 0 || self.head_dim == 0 || self.edge_dim == 0 || self.embedding_dim == 0 {
            return Err(VirlError::config(
                "graph: layers, heads, head_dim, edge_dim and embedding_dim must be positive",
            ));
        }
        Ok(())
    }
}

/// Decoder from the graph embedding to the (downsampled) reconstruction target.
///
/// A linear layer maps the embedding to `channels[0] x start x start`, where
/// `start = target_size_px / 2^channels.len()`; each entry of `channels` is one stage of
/// nearest 2x upsampling, 3x3 convolution and ReLU; a last 3x3 convolution and a sigmoid give RGB.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DecoderConfig {
    /// Side of the reconstructed image; the target is average-pooled from the input size to it.
    pub target_size_px: usize,
    /// Channels of each upsampling stage.
    pub channels: Vec<usize>,
}

impl DecoderConfig {
    /// Side of the first feature map (before upsampling).
    pub fn start_size_px(&self) -> usize {
        self.target_size_px >> self.channels.len()
    }

    /// Checks that the sizes divide.
    pub fn validate(&self, image_size_px: usize) -> Result<()> {
        let stages = self.channels.len();
        if self.channels.is_empty() || self.channels.contains(&0) {
            return Err(VirlError::config("decoder: channels must be non-empty and positive"));
        }
        if self.target_size_px == 0
            || image_size_px % self.target_size_px != 0
            || self.target_size_px % (1 << stages) != 0
        {
            return Err(VirlError::config(format!(
                "decoder: target_size_px {} must divide image_size_px {image_size_px} and be a \
                 multiple of 2^{stages}",
                self.target_size_px
            )));
        }
        Ok(())
    }
}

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

/// Pretraining schedule (XIRL's X-MAGICAL values for `paper`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PretrainConfig {
    /// Videos per batch.
    pub batch_videos: usize,
    /// Frames sampled per video (uniformly without replacement, then sorted).
    pub frames_per_video: usize,
    /// Adam learning rate.
    pub learning_rate: f64,
    /// Adam weight decay.
    pub weight_decay: f64,
    /// Optimiser steps.
    pub iterations: usize,
    /// Probability that each object is dropped (its crop zeroed) to mimic missed detections.
    pub missed_detection_p: f64,
}

impl VirlConfig {
    /// The paper's model: ResNet-18 at 112 px, 512-d nodes and embedding.
    pub fn paper() -> Self {
        Self {
            image_size_px: 112,
            resnet: ResNetConfig::resnet18(),
            graph: GraphTransformerConfig {
                layers: 2,
                heads: 4,
                head_dim: 128,
                concat: true,
                root_weight: true,
                edge_dim: 1,
                embedding_dim: 512,
            },
            decoder: DecoderConfig { target_size_px: 28, channels: vec![128, 64] },
            tcc: TccConfig::default(),
            lambda_rec: 1.0,
            pretrain: PretrainConfig {
                batch_videos: 4,
                frames_per_video: 40,
                learning_rate: 1e-5,
                weight_decay: 1e-4,
                iterations: 4000,
                missed_detection_p: 0.0,
            },
        }
    }

    /// A narrow ResNet in the same layout, sized for CPU pretraining.
    pub fn small() -> Self {
        Self {
            image_size_px: 64,
            resnet: ResNetConfig {
                stem_width: 16,
                widths: vec![16, 32, 64, 128],
                blocks: vec![1, 1, 1, 1],
                num_classes: None,
            },
            graph: GraphTransformerConfig {
                layers: 2,
                heads: 2,
                head_dim: 32,
                concat: true,
                root_weight: true,
                edge_dim: 1,
                embedding_dim: 32,
            },
            decoder: DecoderConfig { target_size_px: 16, channels: vec![32, 16] },
            tcc: TccConfig::default(),
            lambda_rec: 1.0,
            pretrain: PretrainConfig {
                batch_videos: 4,
                frames_per_video: 8,
                learning_rate: 1e-4,
                weight_decay: 1e-4,
                iterations: 1000,
                missed_detection_p: 0.0,
            },
        }
    }

    /// A toy model for tests and smoke runs.
    pub fn tiny() -> Self {
        Self {
            image_size_px: 32,
            resnet: ResNetConfig {
                stem_width: 4,
                widths: vec![4, 8, 8, 16],
                blocks: vec![1, 1, 1, 1],
                num_classes: None,
            },
            graph: GraphTransformerConfig {
                layers: 1,
                heads: 2,
                head_dim: 4,
                concat: true,
                root_weight: true,
                edge_dim: 1,
                embedding_dim: 8,
            },
            decoder: DecoderConfig { target_size_px: 8, channels: vec![8] },
            tcc: TccConfig::default(),
            lambda_rec: 1.0,
            pretrain: PretrainConfig {
                batch_videos: 2,
                frames_per_video: 4,
                learning_rate: 1e-3,
                weight_decay: 0.0,
                iterations: 10,
                missed_detection_p: 0.0,
            },
        }
    }

    /// A preset by name (see [`PRESET_NAMES`]).
    pub fn preset(name: &str) -> Result<Self> {
        match name {
            "paper" => Ok(Self::paper()),
            "small" => Ok(Self::small()),
            "tiny" => Ok(Self::tiny()),
            _ => Err(VirlError::UnknownPreset { name: name.to_string(), known: PRESET_NAMES.join(", ") }),
        }
    }

    /// Checks that all parts fit together.
    pub fn validate(&self) -> Result<()> {
        if self.image_size_px < 8 {
            return Err(VirlError::config("image_size_px must be at least 8"));
        }
        self.resnet.validate()?;
        self.graph.validate()?;
        self.decoder.validate(self.image_size_px)?;
        self.tcc.validate()?;
        if !(self.lambda_rec.is_finite() && self.lambda_rec >= 0.0) {
            return Err(VirlError::config("lambda_rec must be finite and >= 0"));
        }
        let p = self.pretrain.missed_detection_p;
        if !(0.0..=1.0).contains(&p) {
            return Err(VirlError::config("pretrain.missed_detection_p must be in [0, 1]"));
        }
        Ok(())
    }
}

impl Default for VirlConfig {
    fn default() -> Self {
        Self::paper()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_preset_validates_and_round_trips_through_json() {
        for name in PRESET_NAMES {
            let cfg = VirlConfig::preset(name).unwrap();
            cfg.validate().unwrap();
            let back: VirlConfig = serde_json::from_str(&serde_json::to_string(&cfg).unwrap()).unwrap();
            assert_eq!(back, cfg, "{name}");
        }
    }

    #[test]
    fn paper_preset_matches_the_paper() {
        let cfg = VirlConfig::paper();
        assert_eq!(cfg.image_size_px, 112);
        assert_eq!(cfg.resnet, ResNetConfig::resnet18());
        assert_eq!(cfg.resnet.feature_dim(), 512);
        assert_eq!(cfg.graph.embedding_dim, 512);
        assert_eq!(cfg.tcc.temperature, 1.0);
        assert_eq!(cfg.pretrain.learning_rate, 1e-5);
    }

    #[test]
    fn unknown_preset_and_bad_configs_are_typed_errors() {
        assert!(matches!(VirlConfig::preset("huge"), Err(VirlError::UnknownPreset { .. })));
        let mut cfg = VirlConfig::small();
        cfg.resnet.blocks.pop();
        assert!(matches!(cfg.validate(), Err(VirlError::InvalidConfig(_))));
        let mut cfg = VirlConfig::small();
        cfg.decoder.target_size_px = 24; // does not divide 64
        assert!(matches!(cfg.validate(), Err(VirlError::InvalidConfig(_))));
        let mut cfg = VirlConfig::small();
        cfg.tcc.temperature = 0.0;
        assert!(matches!(cfg.validate(), Err(VirlError::InvalidConfig(_))));
    }

    #[test]
    fn variant_serialises_with_xirl_names() {
        let s = serde_json::to_string(&TccVariant::RegressionMseVar).unwrap();
        assert_eq!(s, "\"regression_mse_var\"");
    }

    #[test]
    fn unknown_fields_are_rejected() {
        let mut v = serde_json::to_value(VirlConfig::tiny()).unwrap();
        v["typo_knob"] = serde_json::json!(1);
        assert!(serde_json::from_value::<VirlConfig>(v).is_err());
    }
}
