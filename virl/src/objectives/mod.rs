//! Pretraining objectives: which frames a step sees ([`ClipSampler`]) and the loss terms
//! ([`Objective`]: TCC, TCN, LIFS, reconstruction).

mod clip_sampler;
mod lifs_loss;
mod objective;
mod tcc;
mod tcn_loss;

pub use clip_sampler::{ClipSampler, SamplerKind};
pub use lifs_loss::{LifsConfig, LifsLoss};
pub use objective::{AlignmentLoss, LossTerms, Objective, ObjectiveConfig, SampledClips};
pub use tcc::{TccConfig, TccLoss, TccVariant};
pub use tcn_loss::{sample_tcn_pairs, TcnConfig, TcnLoss, TcnPairs};
