//! `virl eval-reward`: flags -> [`virl::evaluation::EvalRewardSpec`], a JSON report (the
//! measures are described in `virl::evaluation`).

use std::path::PathBuf;

use anyhow::{bail, Result};
use clap::Args;
use virl::evaluation::{eval_reward, EvalEnv, EvalRewardSpec};
use virl_envs::{Embodiment, Variant};

/// `virl eval-reward` flags.
#[derive(Args, Debug)]
pub struct EvalArgs {
    /// Encoder folder (encoder.safetensors + reward.json, as `virl pretrain` writes) or
    /// builtin:NAME (gripper, shortstick, mediumstick, longstick: the encoder that never saw it).
    #[arg(long)]
    encoder: String,
    /// Dataset folder of videos to score.
    #[arg(long)]
    data: Option<PathBuf>,
    /// Splits to read, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "train,valid")]
    split: Vec<String>,
    /// Embodiments to evaluate on, comma-separated (default: all in the data).
    #[arg(long, value_delimiter = ',')]
    embodiments: Vec<String>,
    /// Debris counts, comma-separated (default: all).
    #[arg(long, value_delimiter = ',')]
    debris: Vec<usize>,
    /// At most this many videos per embodiment and split.
    #[arg(long)]
    max_videos: Option<usize>,
    /// Roll out N random-policy episodes and correlate the reward with eval_score and the env reward.
    #[arg(long, default_value_t = 0)]
    random_rollouts: usize,
    /// Roll out N expert episodes and correlate the reward with eval_score and the env reward.
    #[arg(long, default_value_t = 0)]
    expert_rollouts: usize,
    /// The partial-progress test on N layouts: the expert stopped after k = 0..n debris.
    #[arg(long, default_value_t = 0)]
    partial_progress: usize,
    /// Embodiment of the simulator measures (default: the first of --embodiments, else gripper).
    #[arg(long, value_parser = crate::embodiment)]
    rollout_embodiment: Option<Embodiment>,
    /// Debris of the simulator measures (default: the first of --debris, else 3).
    #[arg(long)]
    rollout_debris: Option<usize>,
    /// Variant of the simulator measures.
    #[arg(long, default_value = "standard", value_parser = crate::variant)]
    rollout_variant: Variant,
    /// Missed-detection probability per object when the reward is computed (paper A.5).
    #[arg(long, default_value_t = 0.0)]
    missed_detection_p: f64,
    /// Seed of rollouts, layouts and missed detections.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Include every frame's reward (and eval_score when annotated) in `per_video`.
    #[arg(long)]
    per_frame: bool,
    /// Print only the JSON object (the default output is the same object; kept for scripts).
    #[arg(long)]
    json: bool,
    /// Device: cpu, cuda, cuda:N, metal (cuda and metal need virl built with that cargo feature).
    #[arg(long, default_value = "cpu")]
    device: String,
}

pub fn run(args: &EvalArgs) -> Result<String> {
    let sim = args.random_rollouts + args.expert_rollouts + args.partial_progress > 0;
    if args.data.is_none() && !sim {
        bail!("nothing to evaluate: give --data, --random-rollouts, --expert-rollouts or --partial-progress");
    }
    let env = if sim {
        let embodiment = match (args.rollout_embodiment, args.embodiments.first()) {
            (Some(e), _) => e,
            (None, Some(e)) => crate::embodiment(e)?,
            (None, None) => Embodiment::Gripper,
        };
        Some(EvalEnv {
            embodiment,
            debris: args.rollout_debris.or(args.debris.first().copied()).unwrap_or(3),
            variant: args.rollout_variant,
            random_rollouts: args.random_rollouts,
            expert_rollouts: args.expert_rollouts,
            partial_progress_layouts: args.partial_progress,
        })
    } else {
        None
    };
    let spec = EvalRewardSpec {
        encoder: args.encoder.clone(),
        data: args.data.clone(),
        splits: args.split.clone(),
        embodiments: args.embodiments.clone(),
        debris: args.debris.clone(),
        max_videos: args.max_videos,
        per_frame: args.per_frame,
        env,
        missed_detection_p: args.missed_detection_p,
        seed: args.seed,
        device: args.device.clone(),
    };
    Ok(eval_reward(&spec)?.to_string())
}
