//! VIRL core.
mod checkpoint;
mod config;
mod decoder;
mod encoder;
mod error;
mod frozen_batch_norm;
mod graph_batch;
mod graph_transformer;
mod graphify;
mod model;
mod object_box;
mod pretrain_batch;
mod resnet;
mod tcc;
mod transformer_conv;

pub use checkpoint::Checkpoint;
pub use config::{
    DecoderConfig, GraphTransformerConfig, PretrainConfig, ResNetConfig, TccConfig, TccVariant,
    VirlConfig, PRESET_NAMES,
};
pub use decoder::Decoder;
pub use encoder::VirlEncoder;
pub use error::{Result, VirlError};
pub use frozen_batch_norm::FrozenBatchNorm2d;
pub use graph_batch::GraphBatch;
pub use graph_transformer::GraphTransformer;
pub use graphify::{FrameGraph, Graphify};
pub use model::{PretrainLoss, VirlModel};
pub use object_box::{ObjectBox, ObjectClass};
pub use pretrain_batch::PretrainBatch;
pub use resnet::ResNet;
pub use tcc::TccLoss;
pub use transformer_conv::{TransformerConv, TransformerConvConfig};
