//! [`PretrainBatch`]: frames of several videos, graphified, with their times.

use candle_core::{Device, Tensor};

use crate::error::{Result, VirlError};
use crate::graph_batch::GraphBatch;
use crate::graphify::FrameGraph;

/// `b` videos of `t` sampled frames each, video after video.
#[derive(Debug, Clone)]
pub struct PretrainBatch {
    /// `b * t` graphs, video-major.
    pub graphs: GraphBatch,
    /// `(b, t)` f32: each sampled frame's index in its video.
    pub steps: Tensor,
    /// `(b,)` f32: each video's length in frames.
    pub seq_lens: Tensor,
}

impl PretrainBatch {
    /// `frames[v][k]` is the graph of frame `steps[v][k]` of video `v`, of length `seq_lens[v]`.
    /// Every video must have the same number of sampled frames.
    pub fn new(frames: &[Vec<FrameGraph>], steps: &[Vec<usize>], seq_lens: &[usize], device: &Device) -> Result<Self> {
        let b = frames.len();
        let t = frames.first().map_or(0, Vec::len);
        if b == 0 || t == 0 || steps.len() != b || seq_lens.len() != b {
            return Err(VirlError::input(format!(
                "pretrain batch: {b} videos, {} step lists, {} lengths (need equal, non-empty)",
                steps.len(),
                seq_lens.len()
            )));
        }
        for v in 0..b {
            if frames[v].len() != t || steps[v].len() != t {
                return Err(VirlError::input(format!(
                    "video {v}: {} frames and {} steps, expected {t}",
                    frames[v].len(),
                    steps[v].len()
                )));
            }
            if let Some(&s) = steps[v].iter().find(|&&s| s >= seq_lens[v]) {
                return Err(VirlError::input(format!("video {v}: step {s} is outside its length {}", seq_lens[v])));
            }
        }
        let all: Vec<FrameGraph> = frames.iter().flatten().cloned().collect();
        let steps_f: Vec<f32> = steps.iter().flatten().map(|&s| s as f32).collect();
        let lens_f: Vec<f32> = seq_lens.iter().map(|&l| l as f32).collect();
        Ok(Self {
            graphs: GraphBatch::new(&all, device)?,
            steps: Tensor::from_vec(steps_f, (b, t), device)?,
            seq_lens: Tensor::from_vec(lens_f, b, device)?,
        })
    }

    /// `(b, t)`.
    pub fn dims(&self) -> Result<(usize, usize)> {
        Ok(self.steps.dims2()?)
    }
}
