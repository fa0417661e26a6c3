//! The learned reward: goal embedding and scale ([`GoalReward`]), an encoder folder as a reward of
//! frames ([`RewardModel`]), the built-in encoders and the reward of simulator frames
//! (`EnvReward`, feature `envs`) and the refit of a goal on other videos or in another form
//! ([`fit_reward`], feature `envs`).

#[cfg(feature = "builtin-encoders")]
pub mod builtin_encoders;
#[cfg(feature = "envs")]
mod env_reward;
#[cfg(feature = "envs")]
mod fit_reward;
mod goal_reward;
mod reward_model;

#[cfg(feature = "envs")]
pub use env_reward::{object_box, EnvReward};
#[cfg(feature = "envs")]
pub use fit_reward::{fit_reward, FitRewardSpec};
pub use goal_reward::{GoalReward, RewardForm};
pub use reward_model::{RewardModel, TrainedOn};
