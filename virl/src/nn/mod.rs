//! Network layers in candle: the project's im2col [`Conv2d`] (candle 0.11's convolution has no
//! fast backward), BatchNorm with frozen statistics, the torchvision-layout [`ResNet`],
//! torch_geometric's [`TransformerConv`] and the [`GraphTransformer`] over it, VIRL's
//! [`ObjectDecoder`], GraphIRL's [`InteractionNetwork`], LIFS's [`UNetDecoder`] and the bilinear
//! interpolation it needs ([`interpolate_bilinear`], with a backward that candle 0.11 lacks).

mod conv2d;
mod conv_affine;
mod frozen_batch_norm;
mod graph_transformer;
mod interaction_network;
mod interpolate_bilinear;
mod linear;
#[cfg(target_arch = "x86_64")]
mod matmul_avx512;
#[cfg(target_arch = "x86_64")]
mod matmul_shifted;
mod object_decoder;
mod parallel_tasks;
mod resnet;
mod resnet_inference;
mod stem;
#[cfg(test)]
mod test_support;
mod transformer_conv;
mod unet_decoder;
mod upsample_nearest;

pub(crate) use conv2d::with_values3;
pub use conv2d::Conv2d;
pub use frozen_batch_norm::FrozenBatchNorm2d;
pub use graph_transformer::{GraphTransformer, GraphTransformerConfig};
pub use interaction_network::{InteractionNetwork, InteractionNetworkConfig};
pub use interpolate_bilinear::interpolate_bilinear;
pub use object_decoder::{ObjectDecoder, ObjectDecoderConfig};
pub(crate) use parallel_tasks::{map_tasks, planes_per_task};
pub use resnet::{ResNet, ResNetConfig};
pub use resnet_inference::ResNetInference;
pub use transformer_conv::{TransformerConv, TransformerConvConfig};
pub use unet_decoder::{UNetDecoder, UNetDecoderConfig};
pub(crate) use upsample_nearest::upsample_nearest_2x;
