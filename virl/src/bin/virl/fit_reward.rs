//! `virl fit-reward`: flags -> [`virl::FitRewardSpec`], a JSON report.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use virl::{fit_reward, FitRewardSpec, RewardForm};

/// `virl fit-reward` flags.
#[derive(Args, Debug)]
pub struct FitRewardArgs {
    /// Encoder folder or builtin:NAME (gripper, shortstick, mediumstick, longstick).
    #[arg(long)]
    encoder: String,
    /// Dataset folder (default: the one the encoder records it was trained on).
    #[arg(long)]
    data: Option<PathBuf>,
    /// Split to read.
    #[arg(long, default_value = "train")]
    split: String,
    /// Embodiments, comma-separated (default: the encoder's training embodiments).
    #[arg(long, value_delimiter = ',')]
    embodiments: Vec<String>,
    /// Debris counts, comma-separated (default: the encoder's training debris counts).
    #[arg(long, value_delimiter = ',')]
    debris: Vec<usize>,
    /// At most this many videos per embodiment.
    #[arg(long)]
    max_videos: Option<usize>,
    /// Reward form to fit.
    #[arg(long, value_enum)]
    form: RewardForm,
    /// New encoder folder (the encoder, with the refitted reward.json).
    #[arg(long)]
    out: PathBuf,
    /// Device: cpu, cuda, cuda:N, metal (cuda and metal need virl built with that cargo feature).
    #[arg(long, default_value = "cpu")]
    device: String,
}

pub fn run(args: &FitRewardArgs) -> Result<String> {
    let spec = FitRewardSpec {
        encoder: args.encoder.clone(),
        data: args.data.clone(),
        split: args.split.clone(),
        embodiments: args.embodiments.clone(),
        debris: args.debris.clone(),
        max_videos: args.max_videos,
        form: args.form,
        out: args.out.clone(),
        device: args.device.clone(),
    };
    let report = fit_reward(&spec)
        .with_context(|| format!("refitting the reward of {} into {}", args.encoder, args.out.display()))?;
    Ok(report.to_string())
}
