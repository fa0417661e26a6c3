//! `virl pretrain`: load videos, train with a progress bar, print a JSON summary.

use std::path::PathBuf;
use std::time::Instant;

use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use virl::{load_videos, name_key, PretrainOptions, Pretrainer, RewardForm, VideoFilter, VirlConfig};
use virl_envs::Embodiment;

/// `virl pretrain` flags.
#[derive(Args, Debug)]
pub struct PretrainArgs {
    /// Dataset folder ({split}/{embodiment}/{video}/*.png, as `virl demos` writes).
    #[arg(long)]
    data: PathBuf,
    /// Training embodiments, comma-separated (default: every embodiment folder but --holdout).
    #[arg(long, value_delimiter = ',')]
    embodiments: Vec<String>,
    /// Leave this embodiment out of training (cross-embodiment: the reward is for it).
    #[arg(long)]
    holdout: Option<String>,
    /// Debris counts to train on, comma-separated (default: all).
    #[arg(long, value_delimiter = ',')]
    debris: Vec<usize>,
    /// Model and schedule preset: paper, small or tiny.
    #[arg(long, default_value = "small")]
    preset: String,
    /// A JSON VirlConfig file instead of a preset.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Optimiser steps (default: the preset's iterations).
    #[arg(long)]
    steps: Option<usize>,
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
    /// Reward form fitted at the end: squared or log_squared.
    #[arg(long, default_value = "squared")]
    reward_form: String,
    /// torchvision ResNet weights (safetensors state_dict) to start the ResNet from.
    #[arg(long)]
    init_resnet: Option<PathBuf>,
    /// Output folder (encoder.safetensors, reward.json, train_log.csv, train_state.safetensors).
    #[arg(long)]
    out: PathBuf,
}

/// The training embodiments: `--embodiments`, or every embodiment folder of the train split but
/// `--holdout`.
fn embodiment_names(args: &PretrainArgs) -> Result<Vec<String>, String> {
    let holdout = args.holdout.as_deref().map(name_key);
    if let Some(h) = &args.holdout {
        if !Embodiment::ALL.iter().any(|e| name_key(e.name()) == name_key(h))
            && !args.data.join("train").join(h).is_dir()
        {
            return Err(format!("--holdout {h:?} is neither an embodiment nor a folder of the train split"));
        }
    }
    let chosen: Vec<String> = if args.embodiments.is_empty() {
        let dir = args.data.join("train");
        let mut names: Vec<String> = std::fs::read_dir(&dir)
            .map_err(|e| format!("{}: {e}", dir.display()))?
            .filter_map(|e| e.ok())
            .filter(|e| e.path().is_dir())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| !n.starts_with('.'))
            .collect();
        // the simulator's order (gripper, short, medium, long), then other folders by name
        names.sort_by_key(|n| {
            (Embodiment::ALL.iter().position(|e| name_key(e.name()) == name_key(n)).unwrap_or(usize::MAX), n.clone())
        });
        names.into_iter().filter(|n| Some(name_key(n)) != holdout).collect()
    } else {
        args.embodiments.clone()
    };
    if let Some(h) = &holdout {
        if chosen.iter().any(|n| &name_key(n) == h) {
            return Err(format!("--holdout {h} is also in --embodiments"));
        }
    }
    if chosen.is_empty() {
        return Err("no training embodiments left".into());
    }
    Ok(chosen)
}

pub fn run(args: &PretrainArgs) -> Result<String, String> {
    let cfg = match &args.config {
        Some(path) => {
            let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
            serde_json::from_str::<VirlConfig>(&text).map_err(|e| format!("{}: {e}", path.display()))?
        }
        None => VirlConfig::preset(&args.preset).map_err(|e| e.to_string())?,
    };
    cfg.validate().map_err(|e| e.to_string())?;
    // the total is not part of the run's identity: `--steps` may grow to continue a run
    let steps = args.steps.unwrap_or(cfg.pretrain.iterations);
    let reward_form: RewardForm = serde_json::from_value(serde_json::Value::String(args.reward_form.clone()))
        .map_err(|_| format!("--reward-form {:?}: expected squared or log_squared", args.reward_form))?;
    let embodiments = embodiment_names(args)?;
    let size = cfg.image_size_px;

    let t0 = Instant::now();
    let filter = VideoFilter {
        split: "train".into(),
        embodiments: embodiments.clone(),
        debris: args.debris.clone(),
        max_per_embodiment: None,
    };
    let train = load_videos(&args.data, &filter, size).map_err(|e| e.to_string())?;
    let valid_filter =
        VideoFilter { split: "valid".into(), max_per_embodiment: Some(args.valid_videos), ..filter.clone() };
    let valid = if args.data.join("valid").is_dir() && args.valid_videos > 0 {
        load_videos(&args.data, &valid_filter, size).map_err(|e| e.to_string())?
    } else {
        Vec::new()
    };
    let load_s = t0.elapsed().as_secs_f64();
    eprintln!(
        "loaded {} training and {} validation videos of {} at {size} px in {load_s:.1} s",
        train.len(),
        valid.len(),
        embodiments.join(", ")
    );

    let data = std::fs::canonicalize(&args.data).unwrap_or(args.data.clone());
    let tag = format!("{}|{}|{:?}", data.display(), embodiments.join(","), args.debris);
    let mut trainer =
        Pretrainer::start(&args.out, &cfg, args.seed, &tag, args.init_resnet.as_deref()).map_err(|e| e.to_string())?;
    let resumed_at = trainer.step();
    let opts = PretrainOptions {
        steps,
        seed: args.seed,
        eval_every: args.eval_every,
        checkpoint_every: args.checkpoint_every,
        reward_form,
        eval_stride: 3,
    };
    let bar = ProgressBar::new(steps as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} steps ({per_sec}, eta {eta}) {msg}",
        )
        .map_err(|e| e.to_string())?,
    );
    bar.set_position(resumed_at as u64);
    let mut last_tau = None;
    let mut last_loss = f64::NAN;
    let t1 = Instant::now();
    let trained_on = virl::TrainedOn {
        embodiments: embodiments.clone(),
        debris: args.debris.clone(),
        videos: train.len(),
        steps,
        data: args.data.display().to_string(),
    };
    let model = trainer
        .run_recording(&train, &valid, &opts, Some(trained_on), &mut |log| {
            last_loss = log.loss;
            if log.valid_kendall_tau.is_some() {
                last_tau = log.valid_kendall_tau;
            }
            let tau = last_tau.map_or(String::from("-"), |t| format!("{t:.3}"));
            bar.set_message(format!("loss {:.4} (tcc {:.4}, rec {:.4}) valid tau {tau}", log.loss, log.tcc, log.rec));
            bar.set_position(log.step as u64);
        })
        .map_err(|e| e.to_string())?;
    bar.finish_and_clear();
    let summary = serde_json::json!({
        "out": args.out.display().to_string(),
        "embodiments": embodiments,
        "debris": args.debris,
        "train_videos": train.len(),
        "valid_videos": valid.len(),
        "steps": steps,
        "resumed_at": resumed_at,
        "final_loss": last_loss,
        "valid_kendall_tau": last_tau,
        "reward_scale": model.reward.scale,
        "load_seconds": load_s,
        "train_seconds": t1.elapsed().as_secs_f64(),
    });
    Ok(summary.to_string())
}
