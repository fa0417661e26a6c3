//! `virl pretrain`: flags -> [`virl::PretrainSpec`], a progress bar, a JSON summary.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use virl::{pretrain, MethodConfig, MethodName, Preset, PretrainSpec, RewardForm};

/// `virl pretrain` flags.
#[derive(Args, Debug)]
pub struct PretrainArgs {
    /// Dataset folder ({split}/{embodiment}/{video}/*.png, as `virl demos` writes).
    #[arg(long)]
    data: PathBuf,
    /// The method: VIRL or a baseline of the paper.
    #[arg(long, value_enum, default_value_t = MethodName::Virl)]
    method: MethodName,
    /// Model and schedule preset.
    #[arg(long, value_enum, default_value_t = Preset::Small)]
    preset: Preset,
    /// A JSON MethodConfig file ({"method": ..., "config": ...}) instead of the preset's model.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Training embodiments, comma-separated (default: every embodiment folder but --holdout).
    #[arg(long, value_delimiter = ',')]
    embodiments: Vec<String>,
    /// Leave this embodiment out of training (cross-embodiment: the reward is for it).
    #[arg(long)]
    holdout: Option<String>,
    /// Debris counts to train on, comma-separated (default: all).
    #[arg(long, value_delimiter = ',')]
    debris: Vec<usize>,
    /// Optimiser steps (default: the preset's).
    #[arg(long)]
    steps: Option<usize>,
    /// Missed-detection probability per object while training (default: 0).
    #[arg(long)]
    missed_detection_p: Option<f64>,
    /// Seed of initialisation and sampling.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Validation Kendall's tau every N steps (on the valid split of the training embodiments).
    #[arg(long, default_value_t = 100)]
    eval_every: usize,
    /// Write the resumable state every N steps.
    #[arg(long, default_value_t = 50)]
    checkpoint_every: usize,
    /// Videos per embodiment used for validation.
    #[arg(long, default_value_t = 4)]
    valid_videos: usize,
    /// Reward form fitted at the end.
    #[arg(long, value_enum, default_value_t = RewardForm::Squared)]
    reward_form: RewardForm,
    /// torchvision ResNet weights (safetensors state_dict) to start the ResNet from.
    #[arg(long)]
    init_resnet: Option<PathBuf>,
    /// Output folder (encoder.safetensors, reward.json, train_log.csv, train_state.safetensors).
    #[arg(long)]
    out: PathBuf,
    /// Device: cpu, cuda, cuda:N, metal (cuda and metal need virl built with that cargo feature).
    #[arg(long, default_value = "cpu")]
    device: String,
}

pub fn run(args: &PretrainArgs) -> Result<String> {
    let config = match &args.config {
        Some(path) => {
            let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
            Some(serde_json::from_str::<MethodConfig>(&text).with_context(|| format!("parsing {}", path.display()))?)
        }
        None => None,
    };
    let spec = PretrainSpec {
        config,
        embodiments: args.embodiments.clone(),
        holdout: args.holdout.clone(),
        debris: args.debris.clone(),
        steps: args.steps,
        missed_detection_p: args.missed_detection_p,
        seed: args.seed,
        eval_every: args.eval_every,
        checkpoint_every: args.checkpoint_every,
        valid_videos: args.valid_videos,
        reward_form: args.reward_form,
        init_resnet: args.init_resnet.clone(),
        device: args.device.clone(),
        ..PretrainSpec::new(&args.data, &args.out, args.method, args.preset)
    };
    let bar = crate::bar(0, "steps")?;
    let mut last_tau = None;
    let summary = pretrain(
        &spec,
        &mut |log, total| {
            bar.set_length(total as u64);
            if log.valid_kendall_tau.is_some() {
                last_tau = log.valid_kendall_tau;
            }
            let terms: Vec<String> = log.terms.iter().map(|(n, v)| format!("{n} {v:.4}")).collect();
            let tau = last_tau.map_or(String::from("-"), |t| format!("{t:.3}"));
            bar.set_message(format!("loss {:.4} ({}) valid tau {tau}", log.loss, terms.join(", ")));
            bar.set_position(log.step as u64);
        },
        &mut |line| bar.println(line),
    )
    .with_context(|| format!("pretraining {} into {}", args.method, args.out.display()))?;
    bar.finish_and_clear();
    Ok(summary.to_string())
}
