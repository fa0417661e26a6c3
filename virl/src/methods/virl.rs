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
//!
//! Every preset makes the agent a node, as the paper does. `agent_node: false` (ours; the method
//! `virl-no-agent`, `virl pretrain --method virl-no-agent`) leaves it out of the graph: the nodes
//! are the debris and the goal, so the embedding cannot follow the robot, as the environment's
//! own dense reward does not.

use std::borrow::Cow;
use std::sync::{Arc, Mutex};

use candle_core::{Device, Tensor};
use candle_nn::VarBuilder;
use serde::{Deserialize, Serialize};

use crate::data::{ObjectBox, ObjectClass};
use crate::error::{Result, VirlError};
use crate::featurize::{FrameGraph, GraphBatch, MissedDetections};
use crate::methods::{Encoded, FrameRef, MethodConfig, Model, NodeFeatureCache, Preset, VirlEncoder};
use crate::nn::{GraphTransformerConfig, ObjectDecoder, ObjectDecoderConfig, ResNetConfig, ResNetInference};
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
    /// Whether the agent is a node of the graph (the paper, and every preset: yes). Without it the
    /// graph is the debris and the goal only, so the embedding, and the reward, cannot follow the
    /// robot (`virl/encoders/README.md`, "What the reward follows"). Absent in a file: yes.
    #[serde(default = "yes", skip_serializing_if = "is_true")]
    pub agent_node: bool,
}

fn yes() -> bool {
    true
}

fn is_true(b: &bool) -> bool {
    *b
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
                agent_node: true,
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
                agent_node: true,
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
                agent_node: true,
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
///
/// [`Model::embed`] never records autograd state: on the CPU it runs the ResNet through
/// [`ResNetInference`] (BatchNorm folded, only the windows of the feature maps that a node's
/// box reaches) and detaches the graph transformer's output. A model built with
/// [`VirlModel::new_frozen`] (the reward path: parameters that no longer change) builds that
/// engine once and reuses the features of node images it saw in the last two calls
/// ([`NodeFeatureCache`]); a trainable model builds the engine from the current parameters at
/// every call.
#[derive(Debug, Clone)]
pub struct VirlModel {
    config: MethodConfig,
    encoder: VirlEncoder,
    decoder: ObjectDecoder,
    image_size_px: usize,
    device: Device,
    frozen: Option<Arc<Frozen>>,
}

/// What a frozen model keeps between calls.
#[derive(Debug)]
struct Frozen {
    resnet: ResNetInference,
    cache: Mutex<NodeFeatureCache>,
    use_cache: bool,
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
            frozen: None,
        })
    }

    /// [`VirlModel::new`] for inference over parameters that will not change (`vb` over
    /// detached tensors, e.g. [`crate::Checkpoint::frozen_model`]): the ResNet's inference
    /// engine is built once and node features are cached by exact node image.
    pub fn new_frozen(cfg: &VirlConfig, vb: VarBuilder) -> Result<Self> {
        let mut model = Self::new(cfg, vb)?;
        if model.device.is_cpu() {
            let resnet = model.encoder.resnet_inference()?;
            let cache = Mutex::new(NodeFeatureCache::default());
            model.frozen = Some(Arc::new(Frozen { resnet, cache, use_cache: true }));
        }
        Ok(model)
    }

    /// A frozen model that computes every node (no cache, no reuse within a call): what a
    /// benchmark against a plain forward pass measures. No-op for other models.
    pub fn without_node_cache(mut self) -> Self {
        if let Some(f) = self.frozen.take() {
            let Frozen { resnet, cache, .. } = Arc::try_unwrap(f).unwrap_or_else(|f| Frozen {
                resnet: ResNetInference::clone_of(&f.resnet),
                cache: Mutex::new(NodeFeatureCache::default()),
                use_cache: false,
            });
            self.frozen = Some(Arc::new(Frozen { resnet, cache, use_cache: false }));
        }
        self
    }

    /// Forgets the cached node features of a frozen model.
    pub fn clear_node_cache(&self) {
        if let Some(f) = &self.frozen {
            *f.cache.lock().unwrap_or_else(|e| e.into_inner()) = NodeFeatureCache::default();
        }
    }

    /// [`Model::embed`] of frames already graphified: `(b, embedding_dim)`, no autograd state.
    pub fn embed_graphs(&self, graphs: &[FrameGraph]) -> Result<Tensor> {
        if !self.device.is_cpu() {
            return Ok(self.encoder.forward(&GraphBatch::new(graphs, &self.device)?)?.detach());
        }
        let batch = GraphBatch::without_images(graphs, &self.device)?;
        let feats = self.node_features_inference(graphs)?;
        let total = feats.len() / self.encoder.feature_dim();
        let feats = Tensor::from_vec(feats, (total, self.encoder.feature_dim()), &self.device)?;
        Ok(self.encoder.forward_from_node_features(&feats, &batch)?.detach())
    }

    /// Node-feature cache hits and misses of a frozen model (`None` otherwise).
    pub fn cache_stats(&self) -> Option<(u64, u64)> {
        self.frozen.as_ref().map(|f| f.cache.lock().unwrap_or_else(|e| e.into_inner()).stats())
    }

    /// The encoder alone.
    pub fn encoder(&self) -> &VirlEncoder {
        &self.encoder
    }

    /// The graphs of frames: one node per box, the agent's left out when the config says so
    /// (before the missed-detection draws, so those are one per node).
    fn frame_graphs(&self, frames: &[FrameRef<'_>], missed: &mut MissedDetections) -> Result<Vec<FrameGraph>> {
        let s = self.image_size_px;
        let agent_node = matches!(&self.config, MethodConfig::Virl(c) if c.agent_node);
        frames
            .iter()
            .map(|f| {
                let nodes: Cow<[ObjectBox]> = if agent_node {
                    Cow::Borrowed(f.boxes)
                } else {
                    let objects: Vec<ObjectBox> =
                        f.boxes.iter().filter(|b| b.class != ObjectClass::Agent).copied().collect();
                    if objects.is_empty() && !f.boxes.is_empty() {
                        return Err(VirlError::input(
                            "a frame has no object but the agent, and this VIRL model has no agent node",
                        ));
                    }
                    Cow::Owned(objects)
                };
                FrameGraph::new(f.rgb_hw3, s, s, &nodes, &missed.draw(nodes.len()))
            })
            .collect()
    }

    fn graphs(&self, frames: &[FrameRef<'_>], missed: &mut MissedDetections) -> Result<GraphBatch> {
        GraphBatch::new(&self.frame_graphs(frames, missed)?, &self.device)
    }

    /// ResNet features `(total, f)` of the graphs' nodes by the inference engine, through the
    /// cache when the model is frozen.
    fn node_features_inference(&self, graphs: &[FrameGraph]) -> Result<Vec<f32>> {
        let s = self.image_size_px;
        let images: Vec<&[f32]> = graphs.iter().flat_map(|g| g.node_images.chunks_exact(3 * s * s)).collect();
        let Some(frozen) = &self.frozen else {
            return self.encoder.resnet_inference()?.forward(&images, s, s);
        };
        if !frozen.use_cache {
            return frozen.resnet.forward(&images, s, s);
        }
        let mut cache = frozen.cache.lock().unwrap_or_else(|e| e.into_inner());
        let lookup = cache.lookup(&images, s, s);
        let todo: Vec<usize> =
            (0..images.len()).filter(|&i| lookup.found[i].is_none() && lookup.same_as[i].is_none()).collect();
        let todo_images: Vec<&[f32]> = todo.iter().map(|&i| images[i]).collect();
        let computed = if todo.is_empty() { Vec::new() } else { frozen.resnet.forward(&todo_images, s, s)? };
        let f = frozen.resnet.feature_dim();
        let mut slot = vec![usize::MAX; images.len()];
        for (k, &i) in todo.iter().enumerate() {
            slot[i] = k;
        }
        let mut feats = Vec::with_capacity(images.len() * f);
        for i in 0..images.len() {
            match (&lookup.found[i], lookup.same_as[i]) {
                (Some(v), _) => feats.extend_from_slice(v),
                (None, Some(j)) => feats.extend_from_slice(&computed[slot[j] * f..(slot[j] + 1) * f]),
                (None, None) => feats.extend_from_slice(&computed[slot[i] * f..(slot[i] + 1) * f]),
            }
        }
        let stored: Vec<(usize, Vec<f32>)> =
            todo.iter().enumerate().map(|(k, &i)| (i, computed[k * f..(k + 1) * f].to_vec())).collect();
        cache.store(lookup, stored);
        Ok(feats)
    }
}

impl Model for VirlModel {
    fn config(&self) -> &MethodConfig {
        &self.config
    }

    fn embed(&self, frames: &[FrameRef<'_>], missed: &mut MissedDetections) -> Result<Tensor> {
        self.embed_graphs(&self.frame_graphs(frames, missed)?)
    }

    fn encode(&self, frames: &[FrameRef<'_>], missed: &mut MissedDetections) -> Result<Encoded> {
        let batch = self.graphs(frames, missed)?;
        let embeddings = self.encoder.forward(&batch)?; // (n, e)
        let prediction = self.decoder.forward(&embeddings)?;
        let target = self.decoder.downsample_target(&batch.targets)?;
        Ok(Encoded { embeddings, reconstruction: Some((prediction, target)) })
    }
}
