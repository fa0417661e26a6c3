//! `virl`: the command-line tool.
//!
//! - `virl demos ...` writes a demonstration dataset;
//! - `virl pretrain ...` pretrains an encoder of any method (resumable) and fits its reward;
//! - `virl fit-reward ...` refits an encoder's goal in another reward form or on other videos;
//! - `virl eval-reward ...` measures how well a learned reward follows task progress;
//! - `virl rollout ...` runs simulator episodes scored by a learned reward.
//!
//! Each prints one JSON object on success. The work is the library's (`virl::pretrain`,
//! `virl::evaluation::{eval_reward, rollout}`): the Python package calls the same functions.
//! See `virl <command> --help`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use virl::demo_dataset::{generate, DemoSpec};
use virl_envs::{Embodiment, Variant};

mod eval_reward;
mod fit_reward;
mod pretrain;
mod rollout;

#[derive(Parser)]
#[command(name = "virl", version, about = "VIRL: learn dense rewards from unlabeled videos")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// An embodiment name as the simulator spells it (`gripper`, `short-stick`, `shortstick`, ...).
pub(crate) fn embodiment(s: &str) -> Result<Embodiment, virl_envs::EnvError> {
    s.parse()
}

/// A variant name; `demo` is the standard variant.
pub(crate) fn variant(s: &str) -> Result<Variant, virl_envs::EnvError> {
    if s == "demo" {
        Ok(Variant::Standard)
    } else {
        s.parse()
    }
}

/// A progress bar over `total` items with a per-second rate.
pub(crate) fn bar(total: u64, unit: &str) -> Result<ProgressBar> {
    let bar = ProgressBar::new(total);
    bar.set_style(ProgressStyle::with_template(&format!(
        "{{spinner}} [{{elapsed_precise}}] {{bar:30}} {{pos}}/{{len}} {unit} ({{per_sec}}, eta {{eta}}) {{msg}}"
    ))?);
    Ok(bar)
}

#[derive(Subcommand)]
enum Command {
    /// Write scripted-expert demonstration videos in XIRL's layout
    /// ({split}/{embodiment}/{video_id}/{frame:06}.png + annotations.json, manifest.json).
    /// Re-running with the same arguments resumes an interrupted run.
    Demos {
        /// Demonstrating embodiments, comma-separated.
        #[arg(long, value_delimiter = ',', default_value = "gripper,shortstick,mediumstick,longstick", value_parser = embodiment)]
        embodiment: Vec<Embodiment>,
        /// Debris counts, comma-separated.
        #[arg(long, value_delimiter = ',', default_value = "1,2,3")]
        debris: Vec<usize>,
        /// Environment variant ("demo" is the standard one).
        #[arg(long, default_value = "demo", value_parser = variant)]
        variant: Variant,
        /// Videos per embodiment and debris count.
        #[arg(long, default_value_t = 50)]
        episodes: usize,
        /// Fraction of each group written to the valid split.
        #[arg(long, default_value_t = 0.1)]
        valid_fraction: f64,
        /// Frame side in pixels.
        #[arg(long, default_value_t = 112)]
        size: u32,
        /// Seed of the whole dataset.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Episode limit for demonstrations (default: the environment's, 150 for 3+ debris with
        /// the one-at-a-time pushers).
        #[arg(long)]
        max_steps: Option<u32>,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
    },
    /// Pretrain an encoder (VIRL or a baseline) on demonstration videos and fit its reward.
    /// Re-running with the same arguments resumes from OUT/train_state.safetensors.
    Pretrain(pretrain::PretrainArgs),
    /// Refit an encoder's goal embedding and scale on a dataset's first and last frames, in either
    /// reward form (squared, log_squared), into a new encoder folder. Prints one JSON object.
    FitReward(fit_reward::FitRewardArgs),
    /// Evaluate a learned reward on videos and in the simulator: alignment, reward against time,
    /// random and expert rollouts, the partial-progress test. Prints one JSON object.
    EvalReward(eval_reward::EvalArgs),
    /// Run episodes in the simulator (expert, random or still policy) scored by a learned reward
    /// computed in Rust. Prints one JSON object.
    Rollout(rollout::RolloutArgs),
}

fn run(cli: Cli) -> Result<String> {
    match cli.command {
        Command::Demos { embodiment, debris, variant, episodes, valid_fraction, size, seed, max_steps, out } => {
            let spec =
                DemoSpec { embodiments: embodiment, debris, variant, episodes, valid_fraction, size, seed, max_steps };
            let bar = bar(0, "videos")?;
            let start = std::time::Instant::now();
            let manifest = generate(&out, &spec, &|done, total| {
                bar.set_length(total as u64);
                bar.set_position(done as u64);
            })
            .with_context(|| format!("writing demonstrations to {}", out.display()))?;
            bar.finish_and_clear();
            let secs = start.elapsed().as_secs_f64();
            let n = manifest.videos.len();
            let ok = manifest.videos.iter().filter(|v| v.final_eval_score >= 1.0).count();
            let frames: usize = manifest.videos.iter().map(|v| v.frames).sum();
            Ok(serde_json::json!({
                "out": out.display().to_string(),
                "videos": n,
                "successful": ok,
                "frames": frames,
                "seconds": secs,
                "videos_per_s": n as f64 / secs,
            })
            .to_string())
        }
        Command::Pretrain(args) => pretrain::run(&args),
        Command::FitReward(args) => fit_reward::run(&args),
        Command::EvalReward(args) => eval_reward::run(&args),
        Command::Rollout(args) => rollout::run(&args),
    }
}

fn main() -> ExitCode {
    // freed tensors stay in the heap for the next training step (no result changes)
    virl::keep_freed_heap_memory();
    // candle's elementwise workers sleep when idle instead of spinning (no result changes)
    virl::park_idle_candle_workers();
    match run(Cli::parse()) {
        Ok(line) => {
            println!("{line}");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
