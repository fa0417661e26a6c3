//! VIRL core.
mod config;
mod error;
mod frozen_batch_norm;
mod graph_batch;
mod graph_transformer;
mod graphify;
mod object_box;
mod resnet;
mod tcc;
mod transformer_conv;

pub use config::{
    DecoderConfig, GraphTransformerConfig, PretrainConfig, ResNetConfig, TccConfig, TccVariant,
    VirlConfig, PRESET_NAMES,
};
pub use error::{Result, VirlError};
pub use frozen_batch_norm::FrozenBatchNorm2d;
pub use graph_batch::GraphBatch;
pub use graph_transformer::GraphTransformer;
pub use graphify::{FrameGraph, Graphify};
pub use object_box::{ObjectBox, ObjectClass};
pub use resnet::ResNet;
pub use tcc::TccLoss;
pub use transformer_conv::{TransformerConv, TransformerConvConfig};
