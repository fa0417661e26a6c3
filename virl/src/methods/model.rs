//! [`Model`]: what the pipeline knows of a method's network, and the frames it is given.
//!
//! A method is a featurizer (what it sees of a frame), an encoder (features -> one embedding per
//! frame) and an objective ([`crate::Objective`]: loss terms and the clip sampler). The network
//! half of that, featurizer and encoder plus an optional decoder, is a [`Model`]: the trainer,
//! the checkpoints, the goal-embedding reward, the evaluation tools, the learned reward in the
//! environments and the Python bindings all hold a `Box<dyn Model>` built from a
//! [`MethodConfig`] and never name a concrete method.

use candle_core::Tensor;

use crate::data::ObjectBox;
use crate::error::Result;
use crate::featurize::MissedDetections;
use crate::methods::MethodConfig;

/// One frame at the model's input size: `u8 (s, s, 3)` pixels and its object boxes in those pixels.
#[derive(Debug, Clone, Copy)]
pub struct FrameRef<'a> {
    /// `s * s * 3` bytes, row-major RGB.
    pub rgb_hw3: &'a [u8],
    /// The objects of the frame (agent, debris, goal), in the frame's pixels.
    pub boxes: &'a [ObjectBox],
}

/// What a model computes on `n` frames for pretraining.
#[derive(Debug, Clone)]
pub struct Encoded {
    /// `(n, embedding_dim)`.
    pub embeddings: Tensor,
    /// With a decoder: `(prediction, target)`, both `(n, 3, r, r)` in `[0, 1]`.
    pub reconstruction: Option<(Tensor, Tensor)>,
}

/// A method's network over the parameters of a [`crate::Checkpoint`].
pub trait Model: Send + Sync {
    /// The architecture this model was built from.
    fn config(&self) -> &MethodConfig;

    /// Embeddings `(n, embedding_dim)` of frames of side [`MethodConfig::image_size_px`];
    /// objects flagged missed by `missed` are hidden from methods that use detections.
    fn embed(&self, frames: &[FrameRef<'_>], missed: &mut MissedDetections) -> Result<Tensor>;

    /// Embeddings and, for a method with a decoder, its reconstruction and target: the inputs of
    /// the pretraining objective.
    fn encode(&self, frames: &[FrameRef<'_>], missed: &mut MissedDetections) -> Result<Encoded>;
}
