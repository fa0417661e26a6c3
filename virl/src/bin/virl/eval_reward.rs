//! `virl eval-reward`: how well a learned reward follows progress, as one JSON object.
//!
//! - `kendall_tau`: XIRL's alignment between the videos (every 3rd frame);
//! - `spearman_reward_time`: mean over videos of Spearman(reward, frame index);
//! - `last_above_first`: fraction of videos whose last frame scores above the first;
//! - with `--random-rollouts N`, `corr_reward_score_random`: Pearson correlation of the reward with
//!   the environment's `eval_score` over every frame of N random-policy episodes (null when the
//!   score never changes), and `corr_reward_env_reward_random`, with the environment's dense
//!   (distance-shaped) reward.

use std::path::PathBuf;
use std::time::Instant;

use clap::Args;
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64;
use virl::stats::{alignment_kendall_tau, pearson, spearman};
use virl::{load_videos, object_box, RewardModel, VideoFilter};
use virl_envs::{Embodiment, EnvConfig, SweepToGoalEnv};

/// `virl eval-reward` flags.
#[derive(Args, Debug)]
pub struct EvalArgs {
    /// Encoder folder (encoder.safetensors + reward.json, as `virl pretrain` writes) or
    /// builtin:NAME (gripper, shortstick, mediumstick, longstick: the encoder that never saw it).
    #[arg(long)]
    encoder: String,
    /// Dataset folder.
    #[arg(long)]
    data: PathBuf,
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
    /// Also roll out N random-policy episodes and correlate reward with eval_score.
    #[arg(long, default_value_t = 0)]
    random_rollouts: usize,
    /// Embodiment of the random rollouts (default: the first of --embodiments, else gripper).
    #[arg(long)]
    rollout_embodiment: Option<String>,
    /// Debris of the random rollouts (default: the first of --debris, else 3).
    #[arg(long)]
    rollout_debris: Option<usize>,
    /// Seed of the random rollouts.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Include every frame's reward (and eval_score when annotated) in `per_video`.
    #[arg(long)]
    per_frame: bool,
    /// Print only the JSON object (the default output is the same object; kept for scripts).
    #[arg(long)]
    json: bool,
}

/// What random rollouts measure.
struct RandomRollouts {
    /// Pearson(learned reward, eval_score) over every frame (`None` when either is constant,
    /// e.g. no random episode ever moved a debris into the goal).
    corr_score: Option<f64>,
    /// Pearson(learned reward, the environment's dense reward) over every frame after a step.
    corr_env_reward: Option<f64>,
    frames: usize,
}

/// Correlations of the learned reward over every frame of `n` random episodes.
fn random_rollouts(model: &mut RewardModel, cfg: EnvConfig, n: usize, seed: u64) -> Result<RandomRollouts, String> {
    let size = model.render_size_px();
    let mut env = SweepToGoalEnv::new(cfg).map_err(|e| e.to_string())?;
    let mut rng = Pcg64::seed_from_u64(seed);
    let (mut rewards, mut scores, mut env_rewards, mut learned_after_step) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for ep in 0..n {
        env.reset(Some(seed.wrapping_add(ep as u64)));
        let (mut frames, mut boxes) = (Vec::new(), Vec::new());
        let mut action = vec![0f32; env.spec().action_dim];
        loop {
            frames.extend(env.render(size as u32).map_err(|e| e.to_string())?);
            boxes.push(env.object_boxes(size as u32).iter().map(object_box).collect::<Vec<_>>());
            scores.push(f64::from(env.eval_score()));
            if env.is_over() {
                break;
            }
            for a in &mut action {
                *a = rng.random_range(-1.0f32..=1.0);
            }
            env_rewards.push(f64::from(env.step(&action).map_err(|e| e.to_string())?.reward));
        }
        let r: Vec<f64> =
            model.rewards(&frames, size, size, &boxes).map_err(|e| e.to_string())?.into_iter().map(f64::from).collect();
        learned_after_step.extend_from_slice(&r[1..]);
        rewards.extend(r);
    }
    Ok(RandomRollouts {
        corr_score: pearson(&rewards, &scores),
        corr_env_reward: pearson(&learned_after_step, &env_rewards),
        frames: rewards.len(),
    })
}

pub fn run(args: &EvalArgs) -> Result<String, String> {
    let t0 = Instant::now();
    let mut model = RewardModel::open(&args.encoder).map_err(|e| e.to_string())?;
    let size = model.image_size_px();
    let mut videos = Vec::new();
    for split in &args.split {
        if !args.data.join(split).is_dir() {
            continue;
        }
        let filter = VideoFilter {
            split: split.clone(),
            embodiments: args.embodiments.clone(),
            debris: args.debris.clone(),
            max_per_embodiment: args.max_videos,
        };
        videos.extend(load_videos(&args.data, &filter, size).map_err(|e| e.to_string())?);
    }
    if videos.is_empty() {
        return Err(format!("{}: no videos in splits {:?}", args.data.display(), args.split));
    }
    let t1 = Instant::now();
    let mut per_video = Vec::new();
    let mut aligned = Vec::new();
    let mut frames_done = 0usize;
    for v in &videos {
        let emb = model.embed(&v.frames, size, size, &v.boxes).map_err(|e| e.to_string())?;
        let rewards: Vec<f64> = model.rewards_of(&emb).into_iter().map(f64::from).collect();
        frames_done += rewards.len();
        let time: Vec<f64> = (0..rewards.len()).map(|k| k as f64).collect();
        let rho = spearman(&time, &rewards).unwrap_or(0.0);
        per_video.push(serde_json::json!({
            "video": v.name,
            "frames": rewards.len(),
            "spearman_reward_time": rho,
            "first_reward": rewards[0],
            "last_reward": rewards[rewards.len() - 1],
            "final_eval_score": v.eval_scores.as_ref().and_then(|s| s.last()),
        }));
        if args.per_frame {
            let last = per_video.len() - 1;
            per_video[last]["rewards"] = rewards.clone().into();
            per_video[last]["eval_scores"] = v.eval_scores.clone().into();
        }
        aligned.push(emb.into_iter().step_by(3).collect::<Vec<_>>());
    }
    let embed_s = t1.elapsed().as_secs_f64();
    let n = per_video.len() as f64;
    let mean = |key: &str| per_video.iter().filter_map(|v| v[key].as_f64()).sum::<f64>() / n;
    let above = per_video
        .iter()
        .filter(|v| v["last_reward"].as_f64().unwrap_or(0.0) > v["first_reward"].as_f64().unwrap_or(0.0))
        .count() as f64
        / n;
    let mut out = serde_json::json!({
        "encoder": args.encoder,
        "data": args.data.display().to_string(),
        "videos": videos.len(),
        "frames": frames_done,
        "kendall_tau": alignment_kendall_tau(&aligned, 1),
        "spearman_reward_time": mean("spearman_reward_time"),
        "last_above_first": above,
        "mean_first_reward": mean("first_reward"),
        "mean_last_reward": mean("last_reward"),
        "reward_frames_per_s": frames_done as f64 / embed_s,
    });
    if args.random_rollouts > 0 {
        let emb = match (&args.rollout_embodiment, args.embodiments.first()) {
            (Some(e), _) | (None, Some(e)) => e.parse::<Embodiment>().map_err(|e| e.to_string())?,
            (None, None) => Embodiment::Gripper,
        };
        let debris = args.rollout_debris.or(args.debris.first().copied()).unwrap_or(3);
        let r = random_rollouts(&mut model, EnvConfig::new(emb, debris), args.random_rollouts, args.seed)?;
        out["corr_reward_score_random"] = r.corr_score.into();
        out["corr_reward_env_reward_random"] = r.corr_env_reward.into();
        out["random_rollouts"] = args.random_rollouts.into();
        out["random_rollout_frames"] = r.frames.into();
        out["random_rollout_env"] = format!("{emb} {debris} debris").into();
    }
    out["per_video"] = per_video.into();
    out["seconds"] = t0.elapsed().as_secs_f64().into();
    Ok(out.to_string())
}
