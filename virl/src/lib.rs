//! VIRL (Visual-Graph Inverse RL): learn a dense reward from unlabeled videos.
//!
//! The method of Huang et al. (CoRL 2024) in [candle]: every frame becomes a graph of its
//! objects, a shared ResNet encodes each object's masked frame into a node, a graph transformer
//! and mean pooling give one embedding per frame, and pretraining aligns videos in time (TCC)
//! while reconstructing the non-agent objects. The reward is the negative distance to the mean
//! last-frame embedding of the demonstrations.
//!
//! | step | type |
//! |---|---|
//! | frame + boxes -> masked node images, edge distances, target | [`Graphify`] -> [`FrameGraph`] |
//! | graphs of any sizes -> padded batch | [`GraphBatch`], [`PretrainBatch`] |
//! | node image -> feature (torchvision layout, frozen BN) | [`ResNet`] |
//! | graph -> embedding | [`TransformerConv`], [`GraphTransformer`] |
//! | the encoder phi_vg | [`VirlEncoder`] |
//! | `L = L_tcc + lambda_rec L_rec` | [`VirlModel`], [`TccLoss`], [`Decoder`] |
//! | config + parameters on disk | [`Checkpoint`] |
//! | embeddings -> rewards | [`GoalReward`] |
//! | pixels -> boxes (X-MAGICAL colours), fallback to the previous frame | [`PixelDetector`], [`TrackingDetector`] |
//! | videos in memory, resized to the encoder | [`TrainVideo`], `load_videos` (feature `envs`) |
//! | TCC + reconstruction pretraining, resumable | [`Pretrainer`], [`Adam`] |
//! | encoder folder / built-in name -> rewards of frames | [`RewardModel`], `builtin_encoders` (feature `builtin-encoders`) |
//! | rewards of simulator frames, batched | `EnvReward` (feature `envs`) |
//! | flat-colour frame -> boxes (no annotations) | [`PixelDetector`], [`TrackingDetector`] |
//!
//! ```
//! use candle_core::Device;
//! use virl::{Checkpoint, GoalReward, GraphBatch, Graphify, ObjectBox, ObjectClass, RewardForm, VirlConfig};
//!
//! let cfg = VirlConfig::tiny(); // 32 x 32 frames
//! let ckpt = Checkpoint::init(&cfg, &Device::Cpu)?;
//! let model = ckpt.model()?;
//! let mut graphify = Graphify::new(0.0, 0)?;
//! let frame_at = |x: f32| {
//!     let frame = vec![128u8; 32 * 32 * 3]; // u8 (h, w, 3)
//!     let boxes = vec![
//!         ObjectBox { id: 0, class: ObjectClass::Agent, bbox_xyxy_px: [x, 10.0, x + 4.0, 14.0] },
//!         ObjectBox { id: 1, class: ObjectClass::Debris, bbox_xyxy_px: [x + 5.0, 10.0, x + 8.0, 13.0] },
//!         ObjectBox { id: 2, class: ObjectClass::Goal, bbox_xyxy_px: [24.0, 0.0, 32.0, 32.0] },
//!     ];
//!     (frame, boxes)
//! };
//! let graphs = [0.0, 16.0]
//!     .iter()
//!     .map(|&x| { let (f, b) = frame_at(x); graphify.frame(&f, 32, 32, &b) })
//!     .collect::<virl::Result<Vec<_>>>()?;
//! let emb = model.embed(&GraphBatch::new(&graphs, &Device::Cpu)?)?; // (2, 8)
//! let reward = GoalReward::fit(&emb.narrow(0, 0, 1)?, &emb.narrow(0, 1, 1)?, RewardForm::Squared)?;
//! let r = reward.rewards(&emb)?;
//! assert!((r[0] + 1.0).abs() < 1e-5 && r[1] == 0.0);
//! # Ok::<(), virl::VirlError>(())
//! ```
//!
//! [candle]: https://crates.io/crates/candle-core
#![warn(missing_docs)]
mod adam;
#[cfg(feature = "builtin-encoders")]
pub mod builtin_encoders;
mod checkpoint;
mod config;
mod conv2d;
mod decoder;
#[cfg(feature = "envs")]
pub mod demo_dataset;
mod detector;
mod encoder;
#[cfg(feature = "envs")]
mod env_reward;
mod error;
pub mod frame_resize;
mod frozen_batch_norm;
mod graph_batch;
mod graph_transformer;
mod graphify;
mod interaction_network;
mod interpolate_bilinear;
mod model;
mod object_box;
mod pretrain;
mod pretrain_batch;
mod resnet;
mod reward;
mod reward_model;
mod seed;
pub mod stats;
mod tcc;
mod transformer_conv;
mod unet_decoder;
mod video_set;

pub use adam::{Adam, AdamParams};
pub use checkpoint::Checkpoint;
pub use config::{
    DecoderConfig, GraphTransformerConfig, PretrainConfig, ResNetConfig, TccConfig, TccVariant, VirlConfig,
    PRESET_NAMES,
};
pub use conv2d::Conv2d;
pub use decoder::Decoder;
pub use detector::{
    ColourPair, Connectivity, DetectionFailure, FrameStatus, PixelDetector, PixelDetectorConfig, Rgb, TrackedBoxes,
    TrackingDetector, TrackingStats,
};
pub use encoder::VirlEncoder;
#[cfg(feature = "envs")]
pub use env_reward::{object_box, EnvReward};
pub use error::{Result, VirlError};
pub use frozen_batch_norm::FrozenBatchNorm2d;
pub use graph_batch::GraphBatch;
pub use graph_transformer::GraphTransformer;
pub use graphify::{FrameGraph, Graphify};
pub use interaction_network::{InteractionNetwork, InteractionNetworkConfig};
pub use interpolate_bilinear::interpolate_bilinear;
pub use model::{PretrainLoss, VirlModel};
pub use object_box::{ObjectBox, ObjectClass};
pub use pretrain::{sample_frame_indices, PretrainOptions, Pretrainer, StepLog};
pub use pretrain_batch::PretrainBatch;
pub use resnet::ResNet;
pub use reward::{GoalReward, RewardForm};
pub use reward_model::{RewardModel, TrainedOn};
pub use tcc::TccLoss;
pub use transformer_conv::{TransformerConv, TransformerConvConfig};
pub use unet_decoder::{UNetDecoder, UNetDecoderConfig};
#[cfg(feature = "envs")]
pub use video_set::{load_videos, VideoFilter};
pub use video_set::{name_key, TrainVideo};
