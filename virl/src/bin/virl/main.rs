//! `virl`: the command-line tool.
//!
//! - `virl demos ...` writes a demonstration dataset;
//! - `virl pretrain ...` pretrains an encoder on one (resumable) and fits its reward;
//! - `virl eval-reward ...` measures how well a learned reward follows task progress;
//! - `virl rollout ...` runs simulator episodes scored by a learned reward.
//!
//! See `virl <command> --help`.

use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
use std::process::ExitCode;
use virl::demo_dataset::{generate, DemoSpec};
use virl_envs::{Embodiment, Variant};

mod eval_reward;
mod pretrain;
mod rollout;

#[derive(Parser)]
#[command(name = "virl", version, about = "VIRL: learn dense rewards from unlabeled videos")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Write scripted-expert demonstration videos in XIRL's layout
    /// ({split}/{embodiment}/{video_id}/{frame:06}.png + annotations.json, manifest.json).
    /// Re-running with the same arguments resumes an interrupted run.
    Demos {
        /// Demonstrating embodiments, comma-separated.
        #[arg(long, value_delimiter = ',', default_value = "gripper,shortstick,mediumstick,longstick")]
        embodiment: Vec<String>,
        /// Debris counts, comma-separated.
        #[arg(long, value_delimiter = ',', default_value = "1,2,3")]
        debris: Vec<usize>,
        /// Environment variant ("demo" is the standard one).
        #[arg(long, default_value = "demo")]
        variant: String,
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
    /// Pretrain a VIRL encoder (TCC + reconstruction) on demonstration videos and fit its reward.
    /// Re-running with the same arguments resumes from OUT/train_state.safetensors.
    Pretrain(pretrain::PretrainArgs),
    /// Evaluate a learned reward on videos: alignment, reward against time, optional random
    /// rollouts. Prints one JSON object.
    EvalReward(eval_reward::EvalArgs),
    /// Run episodes in the simulator (expert, random or still policy) scored by a learned reward
    /// computed in Rust. Prints one JSON object.
    Rollout(rollout::RolloutArgs),
}

fn run(cli: Cli) -> Result<String, String> {
    match cli.command {
        Command::Demos { embodiment, debris, variant, episodes, valid_fraction, size, seed, max_steps, out } => {
            let embodiments = embodiment
                .iter()
                .map(|e| e.parse::<Embodiment>())
                .collect::<Result<Vec<_>, _>>()
                .map_err(|e| e.to_string())?;
            let variant = if variant == "demo" {
                Variant::Standard
            } else {
                variant.parse().map_err(|e: virl_envs::EnvError| e.to_string())?
            };
            let spec = DemoSpec { embodiments, debris, variant, episodes, valid_fraction, size, seed, max_steps };
            let bar = ProgressBar::new(0);
            bar.set_style(
                ProgressStyle::with_template(
                    "{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} videos ({per_sec}, eta {eta})",
                )
                .map_err(|e| e.to_string())?,
            );
            let start = std::time::Instant::now();
            let manifest = generate(&out, &spec, &|done, total| {
                bar.set_length(total as u64);
                bar.set_position(done as u64);
            })
            .map_err(|e| e.to_string())?;
            bar.finish_and_clear();
            let secs = start.elapsed().as_secs_f64();
            let n = manifest.videos.len();
            let ok = manifest.videos.iter().filter(|v| v.final_eval_score >= 1.0).count();
            let frames: usize = manifest.videos.iter().map(|v| v.frames).sum();
            Ok(format!(
                "{{\"out\":\"{}\",\"videos\":{n},\"successful\":{ok},\"frames\":{frames},\"seconds\":{secs:.2},\"videos_per_s\":{:.2}}}",
                out.display(),
                n as f64 / secs
            ))
        }
        Command::Pretrain(args) => pretrain::run(&args),
        Command::EvalReward(args) => eval_reward::run(&args),
        Command::Rollout(args) => rollout::run(&args),
    }
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(line) => {
            println!("{line}");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
