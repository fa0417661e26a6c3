//! Pretraining: the checkpoint format, the optimiser, the schedule and the resumable trainer,
//! the same for every method.

mod adam;
mod checkpoint;
mod pretrainer;
mod schedule;

pub use adam::{Adam, AdamParams};
pub use checkpoint::Checkpoint;
pub use pretrainer::{PretrainOptions, Pretrainer, StepLog};
pub use schedule::TrainSchedule;
#[cfg(feature = "envs")]
mod pretrain_run;
#[cfg(feature = "envs")]
pub use pretrain_run::{pretrain, PretrainSpec};
