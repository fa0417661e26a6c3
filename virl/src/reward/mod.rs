//! The learned reward: goal embedding and scale ([`GoalReward`]), an encoder folder as a reward of
//! frames ([`RewardModel`]), the built-in encoders and the reward of simulator frames
//! (`EnvReward`, feature `envs`).

#[cfg(feature = "builtin-encoders")]
pub mod builtin_encoders;
#[cfg(feature = "envs")]
mod env_reward;
mod goal_reward;
mod reward_model;

#[cfg(feature = "envs")]
pub use env_reward::{object_box, EnvReward};
pub use goal_reward::{GoalReward, RewardForm};
pub use reward_model::{RewardModel, TrainedOn};
