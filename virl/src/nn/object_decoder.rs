//! [`ObjectDecoder`]: VIRL's decoder, graph embedding -> object-centric reconstruction (section 3.3).
//!
//! `Linear(emb -> c_0 * s * s)`, reshape to `(c_0, s, s)`, then per stage nearest 2x upsampling,
//! 3x3 convolution and ReLU, then a 3x3 convolution to RGB and a sigmoid (targets are in
//! `[0, 1]`). The loss is the mean squared error to the target average-pooled to the decoder's
//! resolution, as XIRL's LIFS baseline compares to a downsampled frame. The architecture is ours:
//! the paper does not describe its decoder.

use candle_core::{Module, Tensor};
use candle_nn::VarBuilder;

use serde::{Deserialize, Serialize};

use crate::error::{Result, VirlError};
use crate::nn::linear::{self, Linear};
use crate::nn::{upsample_nearest_2x, Conv2d};

/// ObjectDecoder from the graph embedding to the (downsampled) reconstruction target.
///
/// A linear layer maps the embedding to `channels[0] x start x start`, where
/// `start = target_size_px / 2^channels.len()`; each entry of `channels` is one stage of
/// nearest 2x upsampling, 3x3 convolution and ReLU; a last 3x3 convolution and a sigmoid give RGB.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectDecoderConfig {
    /// Side of the reconstructed image; the target is average-pooled from the input size to it.
    pub target_size_px: usize,
    /// Channels of each upsampling stage.
    pub channels: Vec<usize>,
}

impl ObjectDecoderConfig {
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
            || !image_size_px.is_multiple_of(self.target_size_px)
            || !self.target_size_px.is_multiple_of(1 << stages)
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

/// The reconstruction decoder.
#[derive(Debug, Clone)]
pub struct ObjectDecoder {
    fc: Linear,
    stages: Vec<Conv2d>,
    out: Conv2d,
    start_channels: usize,
    start_size_px: usize,
    target_size_px: usize,
}

impl ObjectDecoder {
    /// `embedding_dim` is the graph embedding's length.
    pub fn new(cfg: &ObjectDecoderConfig, embedding_dim: usize, vb: VarBuilder) -> Result<Self> {
        let first = *cfg.channels.first().ok_or_else(|| VirlError::config("decoder: channels must be non-empty"))?;
        let s = cfg.start_size_px();
        if s == 0 {
            return Err(VirlError::config("decoder: target too small for its stages"));
        }
        let fc = linear::linear(embedding_dim, first * s * s, vb.pp("fc"))?;
        let vbs = vb.pp("stages");
        let mut stages = Vec::with_capacity(cfg.channels.len());
        for (k, &c_in) in cfg.channels.iter().enumerate() {
            let c_out = cfg.channels.get(k + 1).copied().unwrap_or(c_in);
            stages.push(Conv2d::new(c_in, c_out, 3, 1, 1, true, vbs.pp(k))?);
        }
        let last = cfg.channels.last().copied().unwrap_or(first);
        let out = Conv2d::new(last, 3, 3, 1, 1, true, vb.pp("out"))?;
        Ok(Self { fc, stages, out, start_channels: first, start_size_px: s, target_size_px: cfg.target_size_px })
    }

    /// `(b, emb)` -> `(b, 3, target, target)` in `(0, 1)`.
    pub fn forward(&self, emb: &Tensor) -> Result<Tensor> {
        let (b, _) = emb.dims2()?;
        let s = self.start_size_px;
        let mut x = self.fc.forward(emb)?.relu()?.reshape((b, self.start_channels, s, s))?;
        for conv in &self.stages {
            x = conv.forward(&upsample_nearest_2x(&x)?)?.relu()?;
        }
        Ok(candle_nn::ops::sigmoid(&self.out.forward(&x)?)?)
    }

    /// Average-pools full-resolution targets `(b, 3, h, w)` to `(b, 3, target, target)`.
    pub fn downsample_target(&self, targets: &Tensor) -> Result<Tensor> {
        let (_, _, h, w) = targets.dims4()?;
        let t = self.target_size_px;
        if h != w || h % t != 0 {
            return Err(VirlError::input(format!("reconstruction target {h}x{w} cannot be pooled to {t}x{t}")));
        }
        let k = h / t;
        Ok(if k == 1 { targets.clone() } else { targets.avg_pool2d(k)? })
    }

    /// Mean squared error between the reconstruction of `emb` and the pooled `targets`.
    pub fn loss(&self, emb: &Tensor, targets: &Tensor) -> Result<Tensor> {
        let recon = self.forward(emb)?;
        let target = self.downsample_target(targets)?.detach();
        Ok(candle_nn::loss::mse(&recon, &target)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device, Var};
    use candle_nn::{Optimizer, VarMap};

    fn decoder(varmap: &VarMap) -> ObjectDecoder {
        let cfg = ObjectDecoderConfig { target_size_px: 8, channels: vec![6, 4] };
        ObjectDecoder::new(&cfg, 5, VarBuilder::from_varmap(varmap, DType::F32, &Device::Cpu)).unwrap()
    }

    #[test]
    fn output_has_the_target_shape_and_range() {
        let varmap = VarMap::new();
        let dec = decoder(&varmap);
        let emb = Tensor::randn(0f32, 3f32, (3, 5), &Device::Cpu).unwrap();
        let y = dec.forward(&emb).unwrap();
        assert_eq!(y.dims(), &[3, 3, 8, 8]);
        let v = y.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert!(v.iter().all(|&p| (0.0..=1.0).contains(&p)));
    }

    #[test]
    fn target_is_average_pooled_blockwise() {
        let varmap = VarMap::new();
        let dec = decoder(&varmap);
        // 16x16 target, value = 1 in the top-left 2x2 block's first pixel only
        let mut data = vec![0f32; 3 * 16 * 16];
        data[0] = 1.0;
        let t = Tensor::from_vec(data, (1, 3, 16, 16), &Device::Cpu).unwrap();
        let p = dec.downsample_target(&t).unwrap();
        assert_eq!(p.dims(), &[1, 3, 8, 8]);
        let v = p.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert_eq!(v[0], 0.25);
        assert_eq!(v.iter().sum::<f32>(), 0.25);
        let bad = Tensor::zeros((1, 3, 12, 12), DType::F32, &Device::Cpu).unwrap();
        assert!(matches!(dec.downsample_target(&bad), Err(VirlError::InvalidInput(_))));
    }

    #[test]
    fn training_the_decoder_reduces_the_reconstruction_loss() {
        let varmap = VarMap::new();
        let dec = decoder(&varmap);
        let emb = Var::randn(0f32, 1f32, (2, 5), &Device::Cpu).unwrap();
        // two learnable pictures, one per embedding: the first bright on its left half, the
        // second on its top half (uniform noise as a target left nothing to learn but its mean,
        // and the loss then fell by less than 30% in about one run in ten)
        let target: Vec<f32> = (0..2 * 3 * 16 * 16)
            .map(|i| {
                let (b, y, x) = (i / (3 * 256), (i / 16) % 16, i % 16);
                if (if b == 0 { x } else { y }) < 8 {
                    0.9
                } else {
                    0.1
                }
            })
            .collect();
        let target = Tensor::from_vec(target, (2, 3, 16, 16), &Device::Cpu).unwrap();
        let mut opt = candle_nn::AdamW::new_lr(varmap.all_vars(), 1e-2).unwrap();
        let first = dec.loss(emb.as_tensor(), &target).unwrap().to_scalar::<f32>().unwrap();
        for _ in 0..60 {
            let loss = dec.loss(emb.as_tensor(), &target).unwrap();
            opt.backward_step(&loss).unwrap();
        }
        let last = dec.loss(emb.as_tensor(), &target).unwrap().to_scalar::<f32>().unwrap();
        // learning only the mean (0.5, where the sigmoid starts) would leave the loss where it was
        assert!(last < 0.7 * first, "loss {first} -> {last}");
    }
}
