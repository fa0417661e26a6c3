//! [`FrozenBatchNorm2d`]: BatchNorm in evaluation mode, with frozen running statistics.

use candle_core::{Module, Tensor};
use candle_nn::{Init, VarBuilder};

use crate::error::Result;

/// BatchNorm2d as torch computes it in `eval()` mode:
///
/// `y = (x - running_mean) / sqrt(running_var + eps) * weight + bias`
///
/// The running statistics are loaded (keys `running_mean`, `running_var`, as in torch's
/// `state_dict()`) and detached: they never receive gradients and never change, so every frame
/// is normalised the same way whatever else is in the batch. `weight` and `bias` stay trainable,
/// as in torch's `BatchNorm2d` under `eval()` (torchvision's `FrozenBatchNorm2d` freezes them too).
///
/// Why not candle-nn's `BatchNorm` in evaluation mode: its formula is the same, but it reads the
/// running statistics as variables of the `VarMap`, so they would take part in the graph and an
/// optimiser over the VarMap could move them; here they are detached constants. (LIFS's decoder,
/// whose reference trains its BatchNorms on batch statistics, does use candle-nn's.)
#[derive(Debug, Clone)]
pub struct FrozenBatchNorm2d {
    weight: Tensor,
    bias: Tensor,
    running_mean: Tensor,
    running_var: Tensor,
    eps: f64,
}

impl FrozenBatchNorm2d {
    /// torch's default epsilon.
    pub const EPS: f64 = 1e-5;

    /// Loads or creates the four tensors under `vb` (new ones: weight 1, bias 0, mean 0, var 1).
    pub fn new(channels: usize, vb: VarBuilder) -> Result<Self> {
        let weight = vb.get_with_hints(channels, "weight", Init::Const(1.0))?;
        let bias = vb.get_with_hints(channels, "bias", Init::Const(0.0))?;
        let running_mean = vb.get_with_hints(channels, "running_mean", Init::Const(0.0))?.detach();
        let running_var = vb.get_with_hints(channels, "running_var", Init::Const(1.0))?.detach();
        Ok(Self { weight, bias, running_mean, running_var, eps: Self::EPS })
    }
}

impl FrozenBatchNorm2d {
    /// The per-channel `(scale, shift)` with `y = x * scale + shift`, both `(c,)`: what the
    /// inference engine folds into the preceding convolution.
    pub fn scale_shift(&self) -> candle_core::Result<(Tensor, Tensor)> {
        let scale = (&self.weight / (&self.running_var + self.eps)?.sqrt()?)?;
        let shift = (&self.bias - (&self.running_mean * &scale)?)?;
        Ok((scale, shift))
    }
}

impl Module for FrozenBatchNorm2d {
    fn forward(&self, xs: &Tensor) -> candle_core::Result<Tensor> {
        // (c,): fold the statistics into one scale and shift per channel.
        let (scale, shift) = self.scale_shift()?;
        let c = scale.dim(0)?;
        // (n, c, h, w)
        xs.broadcast_mul(&scale.reshape((1, c, 1, 1))?)?.broadcast_add(&shift.reshape((1, c, 1, 1))?)
    }
}
