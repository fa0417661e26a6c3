//! Evaluating a learned reward: rank statistics, and (feature `envs`) the reward-quality report
//! on videos and in the simulator, the partial-progress test and learned-reward rollouts.

#[cfg(feature = "envs")]
mod eval_reward;
#[cfg(feature = "envs")]
mod partial_progress;
#[cfg(feature = "envs")]
mod rollout;
pub mod stats;

#[cfg(feature = "envs")]
pub use eval_reward::{eval_reward, EvalEnv, EvalRewardSpec};
#[cfg(feature = "envs")]
pub use partial_progress::{partial_progress, PartialProgress};
#[cfg(feature = "envs")]
pub use rollout::{rollout, Policy, RolloutSpec};
