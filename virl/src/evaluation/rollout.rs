//! [`rollout`] (feature `envs`): simulator episodes scored by a learned reward computed in Rust,
//! as one JSON object; `virl rollout` and the Python package run this same code.

use std::time::Instant;

use serde::{Deserialize, Serialize};
use serde_json::{json, Value};
use virl_envs::{Embodiment, EnvConfig, Expert, ExpertConfig, SweepToGoalEnv, Variant};
use virl_rng::SeededRng;

use crate::error::{Result, VirlError};
use crate::evaluation::stats::spearman;
use crate::reward::{EnvReward, RewardModel};

/// Who acts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "envs", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum Policy {
    /// The scripted demonstrator.
    Expert,
    /// Uniform random actions.
    Random,
    /// Zero actions.
    Still,
}

/// What to roll out.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RolloutSpec {
    /// Encoder folder or `builtin:NAME` (none: `builtin:<embodiment>`, the one that never saw it).
    #[serde(default)]
    pub encoder: Option<String>,
    /// The agent.
    pub embodiment: Embodiment,
    /// Debris count.
    pub debris: usize,
    /// Environment variant.
    pub variant: Variant,
    /// Who acts.
    pub policy: Policy,
    /// Episodes.
    pub episodes: usize,
    /// Seed of layouts, policy and missed detections.
    pub seed: u64,
    /// Missed-detection probability per object (paper A.5).
    #[serde(default)]
    pub missed_detection_p: f64,
    /// Device of the encoder: `cpu` (default), `cuda`, `cuda:N`, `metal` ([`crate::device`]).
    #[serde(default = "crate::default_device_name")]
    pub device: String,
}

/// Runs the episodes of `spec`.
pub fn rollout(spec: &RolloutSpec) -> Result<Value> {
    let env_err = |e: virl_envs::EnvError| VirlError::input(e.to_string());
    let encoder = spec.encoder.clone().unwrap_or_else(|| format!("builtin:{}", spec.embodiment.name()));
    let mut model = RewardModel::open_on(&encoder, &crate::device(&spec.device)?)?;
    model.set_missed_detection(spec.missed_detection_p, spec.seed)?;
    let method = model.method();
    let mut reward = EnvReward::new(model);
    let cfg = EnvConfig { variant: spec.variant, ..EnvConfig::new(spec.embodiment, spec.debris) };
    let mut env = SweepToGoalEnv::new(cfg).map_err(env_err)?;
    let mut rng = SeededRng::seed(spec.seed);
    let mut episodes = Vec::new();
    let (mut frames, t0) = (0usize, Instant::now());
    for ep in 0..spec.episodes {
        let ep_seed = spec.seed.wrapping_add(ep as u64);
        env.reset(Some(ep_seed));
        let mut expert = Expert::new(ExpertConfig { seed: ep_seed, ..ExpertConfig::default() });
        let mut action = vec![0f32; env.spec().action_dim];
        let (mut learned, mut env_return, mut scores) = (Vec::new(), 0.0f64, Vec::new());
        while !env.is_over() {
            match spec.policy {
                Policy::Expert => expert.act(&env, &mut action),
                Policy::Random => action.iter_mut().for_each(|a| *a = rng.uniform(-1.0, 1.0)),
                Policy::Still => action.fill(0.0),
            }
            let out = env.step(&action).map_err(env_err)?;
            env_return += f64::from(out.reward);
            learned.push(f64::from(reward.rewards(std::slice::from_mut(&mut env))?[0]));
            scores.push(f64::from(out.eval_score));
        }
        frames += learned.len();
        let time: Vec<f64> = (0..learned.len()).map(|k| k as f64).collect();
        episodes.push(json!({
            "seed": ep_seed,
            "steps": learned.len(),
            "learned_return": learned.iter().sum::<f64>(),
            "env_return": env_return,
            "final_eval_score": scores.last(),
            "first_reward": learned.first(),
            "last_reward": learned.last(),
            "spearman_reward_time": spearman(&time, &learned),
        }));
    }
    let n = episodes.len() as f64;
    let mean = |k: &str| episodes.iter().filter_map(|e| e[k].as_f64()).sum::<f64>() / n;
    let secs = t0.elapsed().as_secs_f64();
    Ok(json!({
        "encoder": encoder,
        "method": method,
        "env": format!("{} {} debris ({})", spec.embodiment.name(), spec.debris, spec.variant.name()),
        "policy": spec.policy,
        "device": spec.device,
        "episodes": spec.episodes,
        "mean_learned_return": mean("learned_return"),
        "mean_env_return": mean("env_return"),
        "mean_final_eval_score": mean("final_eval_score"),
        "env_steps_per_s": frames as f64 / secs,
        "per_episode": episodes,
    }))
}
