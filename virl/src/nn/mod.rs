//! Network layers in candle: the project's im2col [`Conv2d`] (candle 0.11's convolution has no
//! fast backward), BatchNorm with frozen statistics, the torchvision-layout [`ResNet`],
//! torch_geometric's [`TransformerConv`] and the [`GraphTransformer`] over it, and VIRL's
//! [`ObjectDecoder`].

mod conv2d;
mod frozen_batch_norm;
mod graph_transformer;
mod object_decoder;
mod resnet;
mod transformer_conv;

pub use conv2d::Conv2d;
pub use frozen_batch_norm::FrozenBatchNorm2d;
pub use graph_transformer::{GraphTransformer, GraphTransformerConfig};
pub use object_decoder::{ObjectDecoder, ObjectDecoderConfig};
pub use resnet::{ResNet, ResNetConfig};
pub use transformer_conv::{TransformerConv, TransformerConvConfig};
