//! `virl rollout`: flags -> [`virl::evaluation::RolloutSpec`], a JSON report.

use anyhow::Result;
use clap::Args;
use virl::evaluation::{rollout, Policy, RolloutSpec};
use virl_envs::{Embodiment, Variant};

/// `virl rollout` flags.
#[derive(Args, Debug)]
pub struct RolloutArgs {
    /// Encoder folder or builtin:NAME (default: builtin:<embodiment>, the one that never saw it).
    #[arg(long)]
    encoder: Option<String>,
    /// The agent.
    #[arg(long, default_value = "gripper", value_parser = crate::embodiment)]
    embodiment: Embodiment,
    /// Debris count.
    #[arg(long, default_value_t = 3)]
    debris: usize,
    /// Environment variant (standard, shape, colour, domain_shift, same_shape).
    #[arg(long, default_value = "standard", value_parser = crate::variant)]
    variant: Variant,
    /// Who acts.
    #[arg(long, value_enum, default_value_t = Policy::Expert)]
    policy: Policy,
    /// Episodes.
    #[arg(long, default_value_t = 5)]
    episodes: usize,
    /// Seed of layouts and policy.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Missed-detection injection probability per object (paper A.5).
    #[arg(long, default_value_t = 0.0)]
    missed_detection_p: f64,
    /// Device: cpu, cuda, cuda:N, metal (cuda and metal need virl built with that cargo feature).
    #[arg(long, default_value = "cpu")]
    device: String,
}

pub fn run(args: &RolloutArgs) -> Result<String> {
    let spec = RolloutSpec {
        encoder: args.encoder.clone(),
        embodiment: args.embodiment,
        debris: args.debris,
        variant: args.variant,
        policy: args.policy,
        episodes: args.episodes,
        seed: args.seed,
        missed_detection_p: args.missed_detection_p,
        device: args.device.clone(),
    };
    Ok(rollout(&spec)?.to_string())
}
