//! Pretraining objectives: which frames a step sees ([`ClipSampler`]) and the loss terms
//! ([`Objective`]: TCC, TCN, LIFS, reconstruction).

mod clip_sampler;
mod objective;
mod tcc;

pub use clip_sampler::{ClipSampler, SamplerKind};
pub use objective::{AlignmentLoss, LossTerms, Objective, ObjectiveConfig, SampledClips};
pub use tcc::{TccConfig, TccLoss, TccVariant};
