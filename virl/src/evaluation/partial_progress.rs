//! [`partial_progress`] (feature `envs`): does the reward rank states by how much of the task is
//! done, beyond what time alone tells?
//!
//! In an expert video, time and progress rise together, so Spearman(reward, time) rewards any
//! feature that moves with time. Here the expert of the held-out embodiment runs on `layouts`
//! fresh layouts, and for each target `k = 0..=n` (n debris) it is stopped once `k` debris are
//! in the goal; the robot then holds still (zero action) until the episode's time limit, and the
//! learned reward of the last frame is recorded with the number of debris actually in the goal
//! then. A reward that extrapolates ranks 3 > 2 > 1 > 0: the report gives Kendall's tau-b
//! between that count and the reward over all episodes, and the mean reward per count.

use serde::Serialize;
use virl_envs::{EnvConfig, Expert, ExpertConfig, SweepToGoalEnv};

use crate::error::{Result, VirlError};
use crate::evaluation::stats::kendall_tau_b;
use crate::reward::EnvReward;

/// What [`partial_progress`] measures.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PartialProgress {
    /// Kendall's tau-b between debris in the goal at the end and the last frame's reward.
    pub kendall_tau: Option<f64>,
    /// Mean last-frame reward per number of debris in the goal (`None`: no episode ended there).
    pub mean_reward_per_k: Vec<Option<f64>>,
    /// Episodes that ended with each number of debris in the goal.
    pub episodes_per_k: Vec<usize>,
    /// Episodes whose expert reached its target count (of `layouts * (n + 1)`).
    pub reached_target: usize,
    /// Episodes run.
    pub episodes: usize,
}

fn in_goal(env: &SweepToGoalEnv) -> usize {
    (0..env.config().num_debris).filter(|&i| env.debris_in_goal(i)).count()
}

/// Runs the stopped-expert episodes of `cfg` on `layouts` layouts (seeds `seed + i`) and scores
/// each last frame with `reward`.
pub fn partial_progress(reward: &mut EnvReward, cfg: &EnvConfig, layouts: usize, seed: u64) -> Result<PartialProgress> {
    let mut env = SweepToGoalEnv::new(cfg.clone()).map_err(|e| VirlError::input(e.to_string()))?;
    let n = cfg.num_debris;
    let mut action = vec![0f32; env.spec().action_dim];
    let (mut counts, mut rewards) = (Vec::new(), Vec::new());
    let mut reached_target = 0;
    for layout in 0..layouts {
        let layout_seed = seed.wrapping_add(layout as u64);
        for target in 0..=n {
            env.reset(Some(layout_seed));
            let mut expert = Expert::new(ExpertConfig { seed: layout_seed, ..ExpertConfig::default() });
            while !env.is_over() {
                if in_goal(&env) >= target {
                    action.fill(0.0);
                } else {
                    expert.act(&env, &mut action);
                }
                env.step(&action).map_err(|e| VirlError::input(e.to_string()))?;
            }
            let done = in_goal(&env);
            reached_target += usize::from(done >= target);
            counts.push(done);
            rewards.push(f64::from(reward.rewards(std::slice::from_mut(&mut env))?[0]));
        }
    }
    let mut sums = vec![(0.0f64, 0usize); n + 1];
    for (&k, &r) in counts.iter().zip(&rewards) {
        sums[k].0 += r;
        sums[k].1 += 1;
    }
    let k_f: Vec<f64> = counts.iter().map(|&k| k as f64).collect();
    Ok(PartialProgress {
        kendall_tau: kendall_tau_b(&k_f, &rewards),
        mean_reward_per_k: sums.iter().map(|&(s, c)| (c > 0).then(|| s / c as f64)).collect(),
        episodes_per_k: sums.iter().map(|&(_, c)| c).collect(),
        reached_target,
        episodes: counts.len(),
    })
}
