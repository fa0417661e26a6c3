//! [`UNetDecoder`]: the reconstruction path of XIRL's LIFS baseline, a U-Net decoder over a
//! ResNet's stage outputs.
//!
//! Facts read from the reference, `xirl/xirl/models.py` of google-research/google-research
//! (`Resnet18LinearEncoderAutoEncoderNet.decode_all_res` and its `Upsampling` block, adapted
//! there from milesial/Pytorch-UNet), with the loss in `xirl/xirl/trainers/lifs.py`:
//!
//! - **Input**: the ResNet's feature maps, not the embedding. The deepest input is the global
//!   average pool of the last stage, `(b, c_K, 1, 1)` (the tensor fed to `fc`); the skips are
//!   the outputs of `layer4, layer3, layer2, layer1`, deepest first. The stem is not used.
//! - **One up stage** (`Upsampling(in, out)`), given the running map `x` and a skip: `x` is
//!   upsampled 2x, **bilinear with `align_corners=True`** (`nn.Upsample(scale_factor=2)`), then
//!   zero-padded or cropped to the skip's size, `diff // 2` before and the rest after
//!   (`F.pad` with Python floor division, so a negative difference of 1 drops the *first* row
//!   and column); then `cat([skip, x], dim=1)`, `Conv3x3(in, in / 2) - BN - ReLU -
//!   Conv3x3(in / 2, out) - BN - ReLU` (convolutions with bias, padding 1; BatchNorm2d in
//!   training mode during training).
//! - **Sizes** for ResNet-18: `up1 = Upsampling(1024, 256)` on (pool, layer4), `up2 = (512, 128)`
//!   on layer3, `up3 = (256, 64)` on layer2, `up4 = (128, 64)` on layer1; here, for stage widths
//!   `w_1..w_K`, up stage on skip `k` takes `w_k` + the incoming channels (`w_K` from the pool,
//!   else the previous stage's output) and gives `w_{k-1}` (`w_1` for the last), which is the
//!   reference for `64, 128, 256, 512` and works for any widths.
//! - **Output**: `out_conv = Conv2d(w_1, 3, kernel_size=1)` with bias and **no nonlinearity**,
//!   at layer1's resolution: `(b, 3, s/4, s/4)`, so **28 x 28 for XIRL's 112 x 112 frames**
//!   (the code comments' 56 x 56 are for 224 px input).
//! - **Loss** (`LIFSTrainer.compute_auxiliary_loss`): MSE against the frames resized to the
//!   reconstruction's size by `F.interpolate(mode="bilinear", align_corners=True)`, which is
//!   [`crate::interpolate_bilinear`] with `align_corners = true`.
//!
//! The BatchNorms follow torch: with `train = true` they normalise by the batch statistics
//! (biased variance) and update their running statistics (momentum 0.1, unbiased variance);
//! with `train = false` they use the running statistics. Parameters keep the reference's names:
//! `up{1..K}.conv.{0,3}` (convolutions), `up{1..K}.conv.{1,4}` (BatchNorms, with
//! `running_mean`, `running_var`), `out_conv`; built under the same `VarBuilder` as the
//! [`crate::ResNet`], a `Resnet18LinearEncoderAutoEncoderNet` state dict loads unchanged.
//!
//! ```
//! use candle_core::{DType, Device, Tensor};
//! use candle_nn::VarBuilder;
//! use virl::{ResNet, ResNetConfig, UNetDecoder, UNetDecoderConfig};
//!
//! let resnet_cfg = ResNetConfig { stem_width: 4, widths: vec![4, 8], blocks: vec![1, 1], num_classes: None };
//! let vb = VarBuilder::zeros(DType::F32, &Device::Cpu);
//! let resnet = ResNet::new(&resnet_cfg, vb.clone())?;
//! let decoder = UNetDecoder::new(&UNetDecoderConfig::for_resnet(&resnet_cfg), vb)?;
//! let x = Tensor::zeros((2, 3, 32, 32), DType::F32, &Device::Cpu)?;
//! let recon = decoder.forward(&resnet.forward_stages(&x)?, false)?;
//! assert_eq!(recon.dims(), &[2, 3, 8, 8]);
//! # Ok::<(), virl::VirlError>(())
//! ```

use candle_core::{Module, ModuleT, Tensor, D};
use candle_nn::{BatchNorm, VarBuilder};
use serde::{Deserialize, Serialize};

use crate::error::{Result, VirlError};
use crate::nn::{interpolate_bilinear, Conv2d, ResNetConfig};

/// Sizes of a [`UNetDecoder`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UNetDecoderConfig {
    /// Channels of the backbone's stage outputs, shallow to deep (a ResNet's `widths`).
    pub skip_widths: Vec<usize>,
    /// Channels of the reconstruction (3: RGB).
    pub out_channels: usize,
}

impl UNetDecoderConfig {
    /// The decoder for a ResNet's stages, reconstructing RGB.
    pub fn for_resnet(resnet: &ResNetConfig) -> Self {
        Self { skip_widths: resnet.widths.clone(), out_channels: 3 }
    }

    /// Checks that there is at least one stage and that all sizes are positive.
    pub fn validate(&self) -> Result<()> {
        if self.skip_widths.is_empty() || self.skip_widths.contains(&0) || self.out_channels == 0 {
            return Err(VirlError::config(format!(
                "unet decoder: skip widths {:?} must be non-empty and positive, out_channels ({}) positive",
                self.skip_widths, self.out_channels
            )));
        }
        Ok(())
    }

    /// `(in, mid, out)` channels of each up stage, deepest first (ResNet-18:
    /// `(1024, 512, 256), (512, 256, 128), (256, 128, 64), (128, 64, 64)`).
    pub fn stage_channels(&self) -> Vec<(usize, usize, usize)> {
        let w = &self.skip_widths;
        let mut incoming = w.last().copied().unwrap_or(0);
        (0..w.len())
            .rev()
            .map(|k| {
                let c_in = w[k] + incoming;
                let c_out = w[k.saturating_sub(1)];
                incoming = c_out;
                (c_in, c_in / 2, c_out)
            })
            .collect()
    }
}

/// One `Upsampling` block: 2x bilinear, fit to the skip, concatenate, two conv-BN-ReLU.
#[derive(Debug, Clone)]
struct UpStage {
    conv1: Conv2d,
    bn1: BatchNorm,
    conv2: Conv2d,
    bn2: BatchNorm,
}

impl UpStage {
    fn new((c_in, c_mid, c_out): (usize, usize, usize), vb: VarBuilder) -> Result<Self> {
        let bn = |c: usize, vb: VarBuilder| candle_nn::batch_norm(c, candle_nn::BatchNormConfig::default(), vb);
        let vb = vb.pp("conv");
        Ok(Self {
            conv1: Conv2d::new(c_in, c_mid, 3, 1, 1, true, vb.pp("0"))?,
            bn1: bn(c_mid, vb.pp("1"))?,
            conv2: Conv2d::new(c_mid, c_out, 3, 1, 1, true, vb.pp("3"))?,
            bn2: bn(c_out, vb.pp("4"))?,
        })
    }

    /// `x (b, c_x, h, w)`, `skip (b, c_s, h_s, w_s)` -> `(b, c_out, h_s, w_s)`.
    fn forward(&self, x: &Tensor, skip: &Tensor, train: bool) -> Result<Tensor> {
        let (_, _, h, w) = x.dims4()?;
        let (_, _, h_s, w_s) = skip.dims4()?;
        let x = interpolate_bilinear(x, (2 * h, 2 * w), true)?;
        let x = fit_axis(&fit_axis(&x, 2, h_s)?, 3, w_s)?;
        let x = Tensor::cat(&[skip, &x], 1)?;
        let x = self.bn1.forward_t(&self.conv1.forward(&x)?, train)?.relu()?;
        Ok(self.bn2.forward_t(&self.conv2.forward(&x)?, train)?.relu()?)
    }
}

/// Zero-pads or crops axis `dim` to `target`, as `F.pad` with `[diff // 2, diff - diff // 2]`
/// (floor division; negative amounts crop).
fn fit_axis(x: &Tensor, dim: usize, target: usize) -> Result<Tensor> {
    let size = x.dim(dim)?;
    let diff = target as i64 - size as i64;
    let before = diff.div_euclid(2);
    let after = diff - before;
    // crop the negative sides, then pad the positive ones
    let start = (-before).max(0) as usize;
    let end = size - (-after).max(0) as usize;
    let x = if start > 0 || end < size { x.narrow(dim, start, end - start)? } else { x.clone() };
    let (pad_before, pad_after) = (before.max(0) as usize, after.max(0) as usize);
    Ok(if pad_before + pad_after > 0 { x.pad_with_zeros(dim, pad_before, pad_after)? } else { x })
}

/// LIFS's U-Net decoder: a ResNet's stage outputs -> an image at the first stage's resolution.
#[derive(Debug, Clone)]
pub struct UNetDecoder {
    ups: Vec<UpStage>,
    out_conv: Conv2d,
    skip_widths: Vec<usize>,
}

impl UNetDecoder {
    /// Builds the decoder, parameters `up{1..K}.*` (deepest first) and `out_conv.*` under `vb`.
    pub fn new(cfg: &UNetDecoderConfig, vb: VarBuilder) -> Result<Self> {
        cfg.validate()?;
        let ups = cfg
            .stage_channels()
            .into_iter()
            .enumerate()
            .map(|(i, c)| UpStage::new(c, vb.pp(format!("up{}", i + 1))))
            .collect::<Result<Vec<_>>>()?;
        let out_conv = Conv2d::new(cfg.skip_widths[0], cfg.out_channels, 1, 1, 0, true, vb.pp("out_conv"))?;
        Ok(Self { ups, out_conv, skip_widths: cfg.skip_widths.clone() })
    }

    /// Reconstructs from [`crate::ResNet::forward_stages`]'s output `[stem, stage_1, ...,
    /// stage_K]` (the stem is not used): `stage_k (b, w_k, h_k, w_k)` -> `(b, out_channels, h_1,
    /// w_1)`, i.e. `(b, 3, s/4, s/4)` for `s x s` images. `train` picks the BatchNorms' mode
    /// (and, when set, updates their running statistics).
    pub fn forward(&self, stages: &[Tensor], train: bool) -> Result<Tensor> {
        let k = self.skip_widths.len();
        if stages.len() != k + 1 {
            return Err(VirlError::input(format!(
                "unet decoder: {} feature maps, expected the stem and {k} stages",
                stages.len()
            )));
        }
        let skips = &stages[1..];
        for (i, (s, &w)) in skips.iter().zip(&self.skip_widths).enumerate() {
            if s.rank() != 4 || s.dim(1)? != w {
                return Err(VirlError::input(format!(
                    "unet decoder: stage {} is {:?}, expected (b, {w}, h, w)",
                    i + 1,
                    s.dims()
                )));
            }
        }
        // (b, w_K, 1, 1): the pooled features
        let mut x = skips[k - 1].mean_keepdim(D::Minus1)?.mean_keepdim(D::Minus2)?;
        for (up, skip) in self.ups.iter().zip(skips.iter().rev()) {
            x = up.forward(&x, skip, train)?;
        }
        Ok(self.out_conv.forward(&x)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};

    #[test]
    fn resnet18_sizes_are_the_references() {
        let cfg = UNetDecoderConfig::for_resnet(&ResNetConfig::resnet18());
        assert_eq!(cfg.stage_channels(), vec![(1024, 512, 256), (512, 256, 128), (256, 128, 64), (128, 64, 64)]);
        let small = UNetDecoderConfig { skip_widths: vec![16, 32, 64, 128], out_channels: 3 };
        assert_eq!(small.stage_channels(), vec![(256, 128, 64), (128, 64, 32), (64, 32, 16), (32, 16, 16)]);
    }

    #[test]
    fn fitting_pads_and_crops_like_torch_pad_with_floor_division() {
        let x = Tensor::arange(0f32, 4.0, &Device::Cpu).unwrap().reshape((1, 1, 1, 4)).unwrap();
        let row = |t: Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        // diff 3 -> 1 before, 2 after; diff -1 -> drop the first; diff -3 -> drop 2 first, 1 last
        assert_eq!(row(fit_axis(&x, 3, 7).unwrap()), vec![0., 0., 1., 2., 3., 0., 0.]);
        assert_eq!(row(fit_axis(&x, 3, 3).unwrap()), vec![1., 2., 3.]);
        assert_eq!(row(fit_axis(&x, 3, 1).unwrap()), vec![2.]);
        assert_eq!(row(fit_axis(&x, 3, 4).unwrap()), vec![0., 1., 2., 3.]);
    }

    #[test]
    fn wrong_stage_lists_are_input_errors() {
        let cfg = UNetDecoderConfig { skip_widths: vec![4, 8], out_channels: 3 };
        let dec = UNetDecoder::new(&cfg, VarBuilder::zeros(DType::F32, &Device::Cpu)).unwrap();
        let t = |c: usize, s: usize| Tensor::zeros((1, c, s, s), DType::F32, &Device::Cpu).unwrap();
        assert!(matches!(dec.forward(&[t(4, 8), t(4, 8)], false), Err(VirlError::InvalidInput(_))));
        assert!(matches!(dec.forward(&[t(4, 8), t(4, 8), t(6, 4)], false), Err(VirlError::InvalidInput(_))));
        assert_eq!(dec.forward(&[t(4, 8), t(4, 8), t(8, 4)], false).unwrap().dims(), &[1, 3, 8, 8]);
        let bad = UNetDecoderConfig { skip_widths: vec![], out_channels: 3 };
        assert!(matches!(bad.validate(), Err(VirlError::InvalidConfig(_))));
    }
}
