//! `virl rollout`: episodes in the simulator scored by a learned reward, as one JSON object.

use std::time::Instant;

use clap::Args;
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64;
use virl::stats::spearman;
use virl::{EnvReward, RewardModel};
use virl_envs::{Embodiment, EnvConfig, Expert, ExpertConfig, SweepToGoalEnv, Variant};

/// `virl rollout` flags.
#[derive(Args, Debug)]
pub struct RolloutArgs {
    /// Encoder folder or builtin:NAME (default: builtin:<embodiment>, the one that never saw it).
    #[arg(long)]
    encoder: Option<String>,
    /// The agent.
    #[arg(long, default_value = "gripper")]
    embodiment: String,
    /// Debris count.
    #[arg(long, default_value_t = 3)]
    debris: usize,
    /// Environment variant (standard, shape, colour, domain_shift, same_shape).
    #[arg(long, default_value = "standard")]
    variant: String,
    /// Who acts: expert (the scripted demonstrator), random (uniform actions) or still (zeros).
    #[arg(long, default_value = "expert")]
    policy: String,
    /// Episodes.
    #[arg(long, default_value_t = 5)]
    episodes: usize,
    /// Seed of layouts and policy.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Missed-detection injection probability per object (paper A.5).
    #[arg(long, default_value_t = 0.0)]
    missed_detection_p: f64,
}

pub fn run(args: &RolloutArgs) -> Result<String, String> {
    let embodiment: Embodiment = args.embodiment.parse().map_err(|e: virl_envs::EnvError| e.to_string())?;
    let variant: Variant = args.variant.parse().map_err(|e: virl_envs::EnvError| e.to_string())?;
    if !["expert", "random", "still"].contains(&args.policy.as_str()) {
        return Err(format!("--policy {:?}: expected expert, random or still", args.policy));
    }
    let encoder = args.encoder.clone().unwrap_or_else(|| format!("builtin:{}", embodiment.name()));
    let mut model = RewardModel::open(&encoder).map_err(|e| e.to_string())?;
    model.set_missed_detection(args.missed_detection_p, args.seed).map_err(|e| e.to_string())?;
    let mut reward = EnvReward::new(model);
    let cfg = EnvConfig { variant, ..EnvConfig::new(embodiment, args.debris) };
    let mut env = SweepToGoalEnv::new(cfg).map_err(|e| e.to_string())?;
    let mut rng = Pcg64::seed_from_u64(args.seed);
    let mut episodes = Vec::new();
    let (mut frames, t0) = (0usize, Instant::now());
    for ep in 0..args.episodes {
        env.reset(Some(args.seed.wrapping_add(ep as u64)));
        let mut expert =
            Expert::new(ExpertConfig { seed: args.seed.wrapping_add(ep as u64), ..ExpertConfig::default() });
        let mut action = vec![0f32; env.spec().action_dim];
        let (mut learned, mut env_return, mut scores) = (Vec::new(), 0.0f64, Vec::new());
        while !env.is_over() {
            match args.policy.as_str() {
                "expert" => expert.act(&env, &mut action),
                "random" => action.iter_mut().for_each(|a| *a = rng.random_range(-1.0f32..=1.0)),
                _ => action.fill(0.0),
            }
            let out = env.step(&action).map_err(|e| e.to_string())?;
            env_return += f64::from(out.reward);
            learned.push(f64::from(reward.rewards(std::slice::from_mut(&mut env)).map_err(|e| e.to_string())?[0]));
            scores.push(f64::from(out.eval_score));
        }
        frames += learned.len();
        let time: Vec<f64> = (0..learned.len()).map(|k| k as f64).collect();
        episodes.push(serde_json::json!({
            "seed": args.seed.wrapping_add(ep as u64),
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
    let out = serde_json::json!({
        "encoder": encoder,
        "env": format!("{} {} debris ({})", embodiment.name(), args.debris, variant.name()),
        "policy": args.policy,
        "episodes": args.episodes,
        "mean_learned_return": mean("learned_return"),
        "mean_env_return": mean("env_return"),
        "mean_final_eval_score": mean("final_eval_score"),
        "env_steps_per_s": frames as f64 / secs,
        "per_episode": episodes,
    });
    Ok(out.to_string())
}
