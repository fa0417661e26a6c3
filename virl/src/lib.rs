//! VIRL (Visual-Graph Inverse RL): learn a dense reward from unlabeled videos.
//!
//! The method of Huang et al. (CoRL 2024) in [candle]: every frame becomes a graph of its
//! objects, a shared ResNet encodes each object's masked frame into a node, a graph transformer
//! and mean pooling give one embedding per frame, and pretraining aligns videos in time (TCC)
//! while reconstructing the non-agent objects. The reward is the negative distance to the mean
//! last-frame embedding of the demonstrations.
//!
//! The crate holds VIRL and the paper's baselines behind one seam: a method is a featurizer (what
//! it sees of a frame), an encoder and an objective (loss terms with their clip sampler); the
//! trainer, checkpoints, reward, evaluation and the simulator's learned reward work on any
//! [`MethodConfig`] through the [`Model`] trait.
//!
//! | stage | folder | types |
//! |---|---|---|
//! | boxes, frames, videos, datasets | `data/` | [`ObjectBox`], [`TrainVideo`], `load_videos`, `demo_dataset` (feature `envs`) |
//! | pixels -> boxes (X-MAGICAL colours), fallback to the previous frame | `detection/` | [`PixelDetector`], [`TrackingDetector`] |
//! | what a method sees | `featurize/` | [`Graphify`] -> [`FrameGraph`] -> [`GraphBatch`] (VIRL), [`frame_tensor`] (whole frames), [`BoxGraph`] (GraphIRL), [`MissedDetections`] |
//! | layers | `nn/` | [`Conv2d`], [`ResNet`], [`TransformerConv`], [`GraphTransformer`], [`ObjectDecoder`], [`InteractionNetwork`], [`UNetDecoder`], [`interpolate_bilinear`] |
//! | methods | `methods/` | [`MethodConfig`] -> `Box<dyn` [`Model`]`>`: [`VirlModel`], [`FrameModel`] (XIRL, TCN), [`LifsModel`], [`GraphIrlModel`] |
//! | losses and samplers | `objectives/` | [`Objective`], [`TccLoss`], [`TcnLoss`], [`LifsLoss`], [`ClipSampler`] |
//! | pretraining, resumable | `training/` | [`Checkpoint`], [`Pretrainer`], [`TrainSchedule`], [`Adam`] |
//! | embeddings -> rewards | `reward/` | [`GoalReward`], [`RewardModel`], `builtin_encoders`, `EnvReward` (feature `envs`) |
//! | reward quality | `evaluation/` | [`stats`] |
//!
//! ```
//! use candle_core::Device;
//! use virl::{Checkpoint, FrameRef, GoalReward, MethodConfig, MethodName, MissedDetections, ObjectBox, ObjectClass, Preset, RewardForm};
//!
//! let cfg = MethodConfig::preset(MethodName::Virl, Preset::Tiny); // 32 x 32 frames
//! let ckpt = Checkpoint::init(&cfg, &Device::Cpu)?;
//! let model = ckpt.model()?;
//! let frame_at = |x: f32| {
//!     let frame = vec![128u8; 32 * 32 * 3]; // u8 (h, w, 3)
//!     let boxes = vec![
//!         ObjectBox { id: 0, class: ObjectClass::Agent, bbox_xyxy_px: [x, 10.0, x + 4.0, 14.0] },
//!         ObjectBox { id: 1, class: ObjectClass::Debris, bbox_xyxy_px: [x + 5.0, 10.0, x + 8.0, 13.0] },
//!         ObjectBox { id: 2, class: ObjectClass::Goal, bbox_xyxy_px: [24.0, 0.0, 32.0, 32.0] },
//!     ];
//!     (frame, boxes)
//! };
//! let (start, end) = (frame_at(0.0), frame_at(16.0));
//! let frames = [&start, &end].map(|(f, b)| FrameRef { rgb_hw3: f, boxes: b });
//! let emb = model.embed(&frames, &mut MissedDetections::none())?; // (2, 8)
//! let reward = GoalReward::fit(&emb.narrow(0, 0, 1)?, &emb.narrow(0, 1, 1)?, RewardForm::Squared)?;
//! let r = reward.rewards(&emb)?;
//! assert!((r[0] + 1.0).abs() < 1e-5 && r[1] == 0.0);
//! # Ok::<(), virl::VirlError>(())
//! ```
//!
//! [candle]: https://crates.io/crates/candle-core
#![warn(missing_docs)]
mod atomic_write;
mod candle_workers;
pub mod data;
pub mod detection;
mod device;
mod error;
pub mod evaluation;
pub mod featurize;
mod folder_lock;
mod heap_trim;
pub mod methods;
pub mod nn;
pub mod objectives;
mod rayon_worker;
pub mod reward;
pub mod training;

pub use candle_workers::{park_idle_candle_workers, PARKED_SPIN_LIMIT, SPIN_LIMIT_VAR};
#[cfg(feature = "envs")]
pub use data::{demo_dataset, load_videos, VideoFilter};
pub use data::{frame_resize, name_key, ObjectBox, ObjectClass, TrainVideo};
pub use detection::{
    ColourPair, Connectivity, DetectionFailure, FrameStatus, PixelDetector, PixelDetectorConfig, Rgb, TrackedBoxes,
    TrackingDetector, TrackingStats,
};
pub use device::{default_device_name, device};
pub use error::{Result, VirlError};
pub use evaluation::stats;
pub use featurize::{frame_tensor, BoxGraph, FrameGraph, GraphBatch, Graphify, MissedDetections};
pub use folder_lock::{FolderLock, LOCK_FILE};
pub use heap_trim::keep_freed_heap_memory;
pub use methods::{
    Encoded, FrameMethodConfig, FrameModel, FrameRef, GraphIrlConfig, GraphIrlModel, LifsMethodConfig, LifsModel,
    MethodConfig, MethodName, Model, Preset, VirlConfig, VirlEncoder, VirlModel,
};
pub use nn::{
    interpolate_bilinear, Conv2d, FrozenBatchNorm2d, GraphTransformer, GraphTransformerConfig, InteractionNetwork,
    InteractionNetworkConfig, ObjectDecoder, ObjectDecoderConfig, ResNet, ResNetConfig, ResNetInference,
    TransformerConv, TransformerConvConfig, UNetDecoder, UNetDecoderConfig,
};
pub use objectives::{
    sample_tcn_pairs, AlignmentLoss, ClipSampler, LifsConfig, LifsLoss, LossTerms, Objective, ObjectiveConfig,
    SampledClips, SamplerKind, TccConfig, TccLoss, TccVariant, TcnConfig, TcnLoss, TcnPairs,
};
pub use rayon_worker::on_rayon_worker;
#[cfg(feature = "builtin-encoders")]
pub use reward::builtin_encoders;
#[cfg(feature = "envs")]
pub use reward::{fit_reward, object_box, EnvReward, FitRewardSpec};
pub use reward::{GoalReward, RewardForm, RewardModel, TrainedOn};
#[cfg(feature = "envs")]
pub use training::{pretrain, PretrainSpec};
pub use training::{Adam, AdamParams, Checkpoint, PretrainOptions, Pretrainer, StepLog, TrainSchedule};
