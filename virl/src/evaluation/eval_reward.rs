//! [`eval_reward`] (feature `envs`): how well a learned reward follows task progress, as one JSON
//! object; `virl eval-reward` and the Python package run this same code.
//!
//! On videos of a dataset (any method's encoder):
//! - `kendall_tau`: XIRL's alignment between the videos (every 3rd frame);
//! - `spearman_reward_time`: mean over videos of Spearman(reward, frame index);
//! - `last_above_first`: fraction of videos whose last frame scores above the first.
//!
//! In the simulator (`env`):
//! - with `random_rollouts` / `expert_rollouts` N: Pearson correlation of the reward with the
//!   environment's `eval_score` (null when the score never changes) and with its dense
//!   (distance-shaped) reward, over every frame of N random-policy / expert episodes;
//! - with `partial_progress_layouts` N: the stopped-expert test of [`partial_progress`].
//!
//! A method that cannot take the frames (GraphIRL asked for another object count than it was
//! trained on) gives `"applicable": false` with the reason instead of numbers.

use std::path::PathBuf;
use std::time::Instant;

use serde::{Deserialize, Serialize};
use serde_json::{json, Value};
use virl_envs::{Embodiment, EnvConfig, Expert, ExpertConfig, SweepToGoalEnv, Variant};
use virl_rng::SeededRng;

use crate::data::{load_videos, VideoFilter};
use crate::error::{Result, VirlError};
use crate::evaluation::partial_progress;
use crate::evaluation::stats::{alignment_kendall_tau, pearson, spearman};
use crate::reward::{EnvReward, RewardModel};

/// The simulator episodes of an evaluation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalEnv {
    /// The agent (the held-out embodiment).
    pub embodiment: Embodiment,
    /// Debris count.
    pub debris: usize,
    /// Variant (default: standard).
    #[serde(default = "standard")]
    pub variant: Variant,
    /// Random-policy episodes correlated with the env's score and reward.
    #[serde(default)]
    pub random_rollouts: usize,
    /// Expert episodes correlated with the env's score and reward.
    #[serde(default)]
    pub expert_rollouts: usize,
    /// Layouts of the partial-progress test (each run `debris + 1` times).
    #[serde(default)]
    pub partial_progress_layouts: usize,
}

/// What to evaluate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalRewardSpec {
    /// Encoder folder or `builtin:NAME`.
    pub encoder: String,
    /// Dataset folder of videos to score (none: simulator measures only).
    #[serde(default)]
    pub data: Option<PathBuf>,
    /// Splits of `data` to read.
    #[serde(default = "default_splits")]
    pub splits: Vec<String>,
    /// Embodiment folders to read (empty: all).
    #[serde(default)]
    pub embodiments: Vec<String>,
    /// Debris counts to read (empty: all).
    #[serde(default)]
    pub debris: Vec<usize>,
    /// At most this many videos per embodiment and split.
    #[serde(default)]
    pub max_videos: Option<usize>,
    /// Include every frame's reward in `per_video`.
    #[serde(default)]
    pub per_frame: bool,
    /// Simulator episodes.
    #[serde(default)]
    pub env: Option<EvalEnv>,
    /// Missed-detection probability when the reward is computed (paper A.5).
    #[serde(default)]
    pub missed_detection_p: f64,
    /// Seed of rollouts, layouts and missed detections.
    #[serde(default)]
    pub seed: u64,
    /// Device of the encoder: `cpu` (default), `cuda`, `cuda:N`, `metal` ([`crate::device`]).
    #[serde(default = "crate::default_device_name")]
    pub device: String,
}

fn standard() -> Variant {
    Variant::Standard
}

fn default_splits() -> Vec<String> {
    vec!["train".into(), "valid".into()]
}

/// Correlations of the learned reward over every frame of `n` episodes of `policy`.
fn rollout_correlations(model: &mut RewardModel, cfg: &EnvConfig, n: usize, seed: u64, expert: bool) -> Result<Value> {
    let size = model.render_size_px();
    let env_err = |e: virl_envs::EnvError| VirlError::input(e.to_string());
    let mut env = SweepToGoalEnv::new(cfg.clone()).map_err(env_err)?;
    let mut rng = SeededRng::seed(seed);
    let (mut rewards, mut scores, mut env_rewards, mut learned_after_step) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for ep in 0..n {
        let ep_seed = seed.wrapping_add(ep as u64);
        env.reset(Some(ep_seed));
        let mut demo = Expert::new(ExpertConfig { seed: ep_seed, ..ExpertConfig::default() });
        let (mut frames, mut boxes) = (Vec::new(), Vec::new());
        let mut action = vec![0f32; env.spec().action_dim];
        loop {
            frames.extend(env.render(size as u32).map_err(env_err)?);
            boxes.push(env.object_boxes(size as u32).iter().map(crate::object_box).collect::<Vec<_>>());
            scores.push(f64::from(env.eval_score()));
            if env.is_over() {
                break;
            }
            if expert {
                demo.act(&env, &mut action);
            } else {
                action.iter_mut().for_each(|a| *a = rng.uniform(-1.0, 1.0));
            }
            env_rewards.push(f64::from(env.step(&action).map_err(env_err)?.reward));
        }
        let r: Vec<f64> = model.rewards(&frames, size, size, &boxes)?.into_iter().map(f64::from).collect();
        learned_after_step.extend_from_slice(&r[1..]);
        rewards.extend(r);
    }
    Ok(json!({
        "episodes": n,
        "frames": rewards.len(),
        "corr_reward_score": pearson(&rewards, &scores),
        "corr_reward_env_reward": pearson(&learned_after_step, &env_rewards),
    }))
}

/// The video measures of `spec` (`None` without `data`).
fn video_measures(model: &mut RewardModel, spec: &EvalRewardSpec) -> Result<Option<Value>> {
    let Some(data) = &spec.data else { return Ok(None) };
    let size = model.image_size_px();
    let mut videos = Vec::new();
    for split in &spec.splits {
        if !data.join(split).is_dir() {
            continue;
        }
        let filter = VideoFilter {
            split: split.clone(),
            embodiments: spec.embodiments.clone(),
            debris: spec.debris.clone(),
            max_per_embodiment: spec.max_videos,
        };
        videos.extend(load_videos(data, &filter, size)?);
    }
    if videos.is_empty() {
        return Err(VirlError::Dataset(format!("{}: no videos in splits {:?}", data.display(), spec.splits)));
    }
    let t0 = Instant::now();
    let (mut per_video, mut aligned, mut frames_done) = (Vec::new(), Vec::new(), 0usize);
    for v in &videos {
        let emb = model.embed(&v.frames, size, size, &v.boxes)?;
        let rewards: Vec<f64> = model.rewards_of(&emb).into_iter().map(f64::from).collect();
        frames_done += rewards.len();
        let time: Vec<f64> = (0..rewards.len()).map(|k| k as f64).collect();
        let mut row = json!({
            "video": v.name,
            "frames": rewards.len(),
            "spearman_reward_time": spearman(&time, &rewards).unwrap_or(0.0),
            "first_reward": rewards[0],
            "last_reward": rewards[rewards.len() - 1],
            "final_eval_score": v.eval_scores.as_ref().and_then(|s| s.last()),
        });
        if spec.per_frame {
            row["rewards"] = rewards.clone().into();
            row["eval_scores"] = v.eval_scores.clone().into();
        }
        per_video.push(row);
        aligned.push(emb.into_iter().step_by(3).collect::<Vec<_>>());
    }
    let embed_s = t0.elapsed().as_secs_f64();
    let n = per_video.len() as f64;
    let mean = |key: &str| per_video.iter().filter_map(|v| v[key].as_f64()).sum::<f64>() / n;
    let above = per_video
        .iter()
        .filter(|v| v["last_reward"].as_f64().unwrap_or(0.0) > v["first_reward"].as_f64().unwrap_or(0.0))
        .count() as f64
        / n;
    Ok(Some(json!({
        "videos": videos.len(),
        "frames": frames_done,
        "kendall_tau": alignment_kendall_tau(&aligned, 1),
        "spearman_reward_time": mean("spearman_reward_time"),
        "last_above_first": above,
        "mean_first_reward": mean("first_reward"),
        "mean_last_reward": mean("last_reward"),
        "reward_frames_per_s": frames_done as f64 / embed_s,
        "per_video": per_video,
    })))
}

/// Runs the evaluation of `spec`.
pub fn eval_reward(spec: &EvalRewardSpec) -> Result<Value> {
    let t0 = Instant::now();
    let device = crate::device(&spec.device)?;
    let mut model = RewardModel::open_on(&spec.encoder, &device)?;
    model.set_missed_detection(spec.missed_detection_p, spec.seed)?;
    let mut out = json!({
        "encoder": spec.encoder,
        "method": model.method(),
        "data": spec.data.as_ref().map(|d| d.display().to_string()),
        "missed_detection_p": spec.missed_detection_p,
        "device": spec.device,
        "applicable": true,
    });
    let result = (|| -> Result<()> {
        if let Some(v) = video_measures(&mut model, spec)? {
            let Value::Object(m) = v else { unreachable!("video measures are an object") };
            out.as_object_mut().expect("object").extend(m);
        }
        if let Some(e) = &spec.env {
            let cfg = EnvConfig { variant: e.variant, ..EnvConfig::new(e.embodiment, e.debris) };
            out["env"] = format!("{} {} debris ({})", e.embodiment.name(), e.debris, e.variant.name()).into();
            if e.random_rollouts > 0 {
                out["random_rollouts"] = rollout_correlations(&mut model, &cfg, e.random_rollouts, spec.seed, false)?;
            }
            if e.expert_rollouts > 0 {
                out["expert_rollouts"] = rollout_correlations(&mut model, &cfg, e.expert_rollouts, spec.seed, true)?;
            }
            if e.partial_progress_layouts > 0 {
                let mut reward = EnvReward::new(RewardModel::open_on(&spec.encoder, &device)?);
                reward.set_missed_detection(spec.missed_detection_p, spec.seed)?;
                let p = partial_progress(&mut reward, &cfg, e.partial_progress_layouts, spec.seed)?;
                out["partial_progress"] = serde_json::to_value(p).map_err(|e| VirlError::input(e.to_string()))?;
            }
        }
        Ok(())
    })();
    match result {
        Ok(()) => {}
        Err(VirlError::NotApplicable(reason)) => {
            out["applicable"] = false.into();
            out["reason"] = reason.into();
        }
        Err(e) => return Err(e),
    }
    out["seconds"] = t0.elapsed().as_secs_f64().into();
    Ok(out)
}
