//! VIRL (section 3): [`VirlConfig`] and its [`Model`], the visual graph encoder with the
//! object-centric decoder.
//!
//! Featurizer: [`Graphify`] (one masked frame per object, centre distances as edges, the
//! non-agent objects' union as the reconstruction target). Encoder: [`VirlEncoder`] (a shared
//! ResNet per node, a graph transformer, mean pooling). Objective: TCC on uniformly sampled
//! frames plus `lambda_1` times the reconstruction error of [`ObjectDecoder`].
//!
//! | preset  | input  | ResNet widths (blocks)   | node dim | graph transformer | embedding | frames per video |
//! |---------|--------|--------------------------|----------|-------------------|-----------|------------------|
//! | `paper` | 112 px | 64/128/256/512 (2,2,2,2) | 512      | 2 layers, 4 x 128 | 512       | 40               |
//! | `small` | 64 px  | 16/32/64/128 (1,1,1,1)   | 128      | 2 layers, 2 x 32  | 32        | 8                |
//! | `tiny`  | 32 px  | 4/8/8/16 (1,1,1,1)       | 16       | 1 layer, 2 x 4    | 8         | 4                |
//!
//! `paper` follows appendix A.3 (ResNet-18, 512-d node features and graph embedding) and XIRL's
//! X-MAGICAL sampling (40 frames per video). The graph transformer's depth and head count, the
//! decoder and `lambda_1 = 1` are not given by the paper: those values are ours (a larger
//! weight made the held-out reward follow the robot's position more, `virl/encoders/README.md`).
//! `small` keeps torchvision's ResNet layout with narrow widths so that pretraining fits a
//! 2-core CPU; `tiny` is for tests.

use candle_core::{Device, Tensor};
use candle_nn::VarBuilder;
use serde::{Deserialize, Serialize};

use crate::error::{Result, VirlError};
use crate::featurize::{FrameGraph, GraphBatch, MissedDetections};
use crate::methods::{Encoded, FrameRef, MethodConfig, Model, Preset, VirlEncoder};
use crate::nn::{GraphTransformerConfig, ObjectDecoder, ObjectDecoderConfig, ResNetConfig};
use crate::objectives::{AlignmentLoss, ClipSampler, ObjectiveConfig, SamplerKind, TccConfig};

/// The architecture of a VIRL model and its pretraining objective.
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
    pub decoder: ObjectDecoderConfig,
    /// TCC + `lambda_1` reconstruction on uniformly sampled frames.
    pub objective: ObjectiveConfig,
}

fn tcc_objective(frames_per_video: usize) -> ObjectiveConfig {
    ObjectiveConfig {
        sampler: ClipSampler { kind: SamplerKind::Uniform, frames_per_video },
        alignment: AlignmentLoss::Tcc(TccConfig::default()),
        reconstruction_weight: 1.0,
    }
}

impl VirlConfig {
    /// A preset (table above).
    pub fn preset(preset: Preset) -> Self {
        match preset {
            Preset::Paper => Self {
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
                decoder: ObjectDecoderConfig { target_size_px: 28, channels: vec![128, 64] },
                objective: tcc_objective(40),
            },
            Preset::Small => Self {
                image_size_px: 64,
                resnet: ResNetConfig::narrow(16, vec![16, 32, 64, 128]),
                graph: GraphTransformerConfig {
                    layers: 2,
                    heads: 2,
                    head_dim: 32,
                    concat: true,
                    root_weight: true,
                    edge_dim: 1,
                    embedding_dim: 32,
                },
                decoder: ObjectDecoderConfig { target_size_px: 16, channels: vec![32, 16] },
                objective: tcc_objective(8),
            },
            Preset::Tiny => Self {
                image_size_px: 32,
                resnet: ResNetConfig::narrow(4, vec![4, 8, 8, 16]),
                graph: GraphTransformerConfig {
                    layers: 1,
                    heads: 2,
                    head_dim: 4,
                    concat: true,
                    root_weight: true,
                    edge_dim: 1,
                    embedding_dim: 8,
                },
                decoder: ObjectDecoderConfig { target_size_px: 8, channels: vec![8] },
                objective: tcc_objective(4),
            },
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
        self.objective.validate_for("VIRL", true)
    }
}

/// The VIRL network: encoder (`encoder.*`) and decoder (`decoder.*`).
#[derive(Debug, Clone)]
pub struct VirlModel {
    config: MethodConfig,
    encoder: VirlEncoder,
    decoder: ObjectDecoder,
    image_size_px: usize,
    device: Device,
}

impl VirlModel {
    /// Builds the model of `cfg` over `vb`.
    pub fn new(cfg: &VirlConfig, vb: VarBuilder) -> Result<Self> {
        cfg.validate()?;
        Ok(Self {
            config: MethodConfig::Virl(cfg.clone()),
            encoder: VirlEncoder::new(cfg, vb.pp("encoder"))?,
            decoder: ObjectDecoder::new(&cfg.decoder, cfg.graph.embedding_dim, vb.pp("decoder"))?,
            image_size_px: cfg.image_size_px,
            device: vb.device().clone(),
        })
    }

    /// The encoder alone.
    pub fn encoder(&self) -> &VirlEncoder {
        &self.encoder
    }

    fn graphs(&self, frames: &[FrameRef<'_>], missed: &mut MissedDetections) -> Result<GraphBatch> {
        let s = self.image_size_px;
        let graphs = frames
            .iter()
            .map(|f| FrameGraph::new(f.rgb_hw3, s, s, f.boxes, &missed.draw(f.boxes.len())))
            .collect::<Result<Vec<_>>>()?;
        GraphBatch::new(&graphs, &self.device)
    }
}

impl Model for VirlModel {
    fn config(&self) -> &MethodConfig {
        &self.config
    }

    fn embed(&self, frames: &[FrameRef<'_>], missed: &mut MissedDetections) -> Result<Tensor> {
        self.encoder.forward(&self.graphs(frames, missed)?)
    }

    fn encode(&self, frames: &[FrameRef<'_>], missed: &mut MissedDetections) -> Result<Encoded> {
        let batch = self.graphs(frames, missed)?;
        let embeddings = self.encoder.forward(&batch)?; // (n, e)
        let prediction = self.decoder.forward(&embeddings)?;
        let target = self.decoder.downsample_target(&batch.targets)?;
        Ok(Encoded { embeddings, reconstruction: Some((prediction, target)) })
    }
}
