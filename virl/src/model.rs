//! [`VirlModel`]: the encoder with its reconstruction decoder and the pretraining loss.
//!
//! `L = L_tcc + lambda_rec * L_rec` (section 3.3): TCC on the per-video embedding sequences,
//! mean squared reconstruction error of the non-agent objects' image from each embedding.

use candle_core::Tensor;
use candle_nn::VarBuilder;

use crate::config::VirlConfig;
use crate::decoder::Decoder;
use crate::encoder::VirlEncoder;
use crate::error::Result;
use crate::graph_batch::GraphBatch;
use crate::pretrain_batch::PretrainBatch;
use crate::reward::{GoalReward, RewardForm};
use crate::tcc::TccLoss;

/// The three scalars of a pretraining step.
#[derive(Debug, Clone)]
pub struct PretrainLoss {
    /// `tcc + lambda_rec * rec`, to differentiate.
    pub total: Tensor,
    /// The TCC term.
    pub tcc: Tensor,
    /// The reconstruction term (before weighting).
    pub rec: Tensor,
}

/// Encoder (`encoder.*`) and decoder (`decoder.*`).
#[derive(Debug, Clone)]
pub struct VirlModel {
    encoder: VirlEncoder,
    decoder: Decoder,
    tcc: TccLoss,
    lambda_rec: f64,
}

impl VirlModel {
    /// Builds the model described by `cfg`.
    pub fn new(cfg: &VirlConfig, vb: VarBuilder) -> Result<Self> {
        cfg.validate()?;
        Ok(Self {
            encoder: VirlEncoder::new(cfg, vb.pp("encoder"))?,
            decoder: Decoder::new(&cfg.decoder, cfg.graph.embedding_dim, vb.pp("decoder"))?,
            tcc: TccLoss::new(&cfg.tcc),
            lambda_rec: cfg.lambda_rec,
        })
    }

    /// The encoder alone (what the reward uses).
    pub fn encoder(&self) -> &VirlEncoder {
        &self.encoder
    }

    /// The decoder.
    pub fn decoder(&self) -> &Decoder {
        &self.decoder
    }

    /// Frame embeddings `(b, embedding_dim)`.
    pub fn embed(&self, graphs: &GraphBatch) -> Result<Tensor> {
        self.encoder.forward(graphs)
    }

    /// Fits the learned reward from the demonstrations' first and last frames (one graph per
    /// demonstration in each batch), embedded without gradients.
    pub fn goal_reward(
        &self,
        first_frames: &GraphBatch,
        last_frames: &GraphBatch,
        form: RewardForm,
    ) -> Result<GoalReward> {
        let first = self.embed(first_frames)?.detach();
        let last = self.embed(last_frames)?.detach();
        GoalReward::fit(&first, &last, form)
    }

    /// The pretraining loss of a batch of videos.
    pub fn pretrain_loss(&self, batch: &PretrainBatch) -> Result<PretrainLoss> {
        let (b, t) = batch.dims()?;
        let emb = self.encoder.forward(&batch.graphs)?; // (b * t, e)
        let e = emb.dim(1)?;
        let tcc = self.tcc.forward(&emb.reshape((b, t, e))?, &batch.steps, &batch.seq_lens)?;
        let rec = self.decoder.loss(&emb, &batch.graphs.targets)?;
        let total = (&tcc + (&rec * self.lambda_rec)?)?;
        Ok(PretrainLoss { total, tcc, rec })
    }
}
