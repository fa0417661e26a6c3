//! [`fit_reward`] (feature `envs`): refits an encoder's goal embedding, scale and reward form on a
//! dataset's videos and writes a new encoder folder with the same encoder; `virl fit-reward` and
//! the Python package (`virl.jobs.fit_reward`) run this same code.
//!
//! The goal of section 3.4 depends on the encoder and on the demonstrations only through their
//! first and last frames ([`GoalReward::fit`]), so the reward form (`squared` or the paper's
//! `log_squared`) or the demonstrations it is measured from can change without pretraining
//! again: `virl fit-reward --encoder builtin:gripper --data DEMOS --form log_squared --out DIR`,
//! then `reward="virl", encoder=DIR` in the env. By default the videos are the ones the encoder
//! was trained on (`trained_on` of its `reward.json`: the same embodiments and debris counts of
//! the train split), which with the same form gives back the encoder's own goal.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

use crate::data::{load_videos, TrainVideo, VideoFilter};
use crate::error::{Result, VirlError};
use crate::reward::{GoalReward, RewardForm, RewardModel};

/// What to refit, on which videos, and where to write it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FitRewardSpec {
    /// Encoder folder or `builtin:NAME`.
    pub encoder: String,
    /// Dataset folder (default: the `trained_on.data` of the encoder, when it has one).
    #[serde(default)]
    pub data: Option<PathBuf>,
    /// Split of `data` to read.
    #[serde(default = "train_split")]
    pub split: String,
    /// Embodiment folders (empty: the encoder's training embodiments, else every folder).
    #[serde(default)]
    pub embodiments: Vec<String>,
    /// Debris counts (empty: the encoder's training debris counts, else all).
    #[serde(default)]
    pub debris: Vec<usize>,
    /// At most this many videos per embodiment.
    #[serde(default)]
    pub max_videos: Option<usize>,
    /// The reward form to fit.
    pub form: RewardForm,
    /// The new encoder folder (must not hold an encoder already).
    pub out: PathBuf,
    /// Device of the encoder: `cpu` (default), `cuda`, `cuda:N`, `metal` ([`crate::device`]).
    #[serde(default = "crate::default_device_name")]
    pub device: String,
}

fn train_split() -> String {
    "train".into()
}

/// Embeddings, one row per frame.
type Rows = Vec<Vec<f32>>;

/// The embeddings of each video's first frame and of its last frame (videos at the encoder's
/// input size, as [`load_videos`] gives them), in one batched pass.
fn first_last_embeddings(model: &mut RewardModel, videos: &[TrainVideo]) -> Result<(Rows, Rows)> {
    let s = model.image_size_px();
    let (mut frames, mut boxes) = (Vec::new(), Vec::new());
    for v in videos {
        if v.size_px != s {
            return Err(VirlError::input(format!("{}: frames of {} px, the encoder takes {s} px", v.name, v.size_px)));
        }
        for k in [0, v.len() - 1] {
            frames.extend_from_slice(v.frame(k));
            boxes.push(v.boxes[k].clone());
        }
    }
    let mut e = model.embed(&frames, s, s, &boxes)?.into_iter();
    let (mut first, mut last) = (Vec::new(), Vec::new());
    while let (Some(a), Some(b)) = (e.next(), e.next()) {
        first.push(a);
        last.push(b);
    }
    Ok((first, last))
}

/// [`GoalReward::fit`] of embeddings as rows.
fn goal_of(first: &[Vec<f32>], last: &[Vec<f32>], form: RewardForm) -> Result<GoalReward> {
    let rows = |e: &[Vec<f32>]| {
        let dim = e.first().map_or(0, Vec::len);
        candle_core::Tensor::from_vec(e.concat(), (e.len(), dim), &candle_core::Device::Cpu)
    };
    GoalReward::fit(&rows(first)?, &rows(last)?, form)
}

fn holds_encoder(dir: &std::path::Path) -> Result<()> {
    if dir.join(RewardModel::REWARD_FILE).exists() || dir.join(RewardModel::ENCODER_FILE).exists() {
        return Err(VirlError::input(format!(
            "{} already holds an encoder; fit-reward writes a new folder (choose another out folder)",
            dir.display()
        )));
    }
    Ok(())
}

/// Refits the goal of `spec.encoder` on `spec`'s videos and writes the encoder with it into
/// `spec.out`; returns a JSON report (the videos used, the new and the previous form and scale,
/// how far the goal moved, the mean reward of the videos' first and last frames).
pub fn fit_reward(spec: &FitRewardSpec) -> Result<Value> {
    holds_encoder(&spec.out)?;
    let device = crate::device(&spec.device)?;
    let mut model = RewardModel::open_on(&spec.encoder, &device)?;
    let trained_on = model.trained_on.clone();
    let data = match (&spec.data, &trained_on) {
        (Some(d), _) => d.clone(),
        (None, Some(t)) => PathBuf::from(&t.data),
        (None, None) => {
            return Err(VirlError::input(format!(
                "{}: the encoder does not record its training data; give the dataset folder (--data)",
                spec.encoder
            )))
        }
    };
    if !data.is_dir() {
        return Err(VirlError::Dataset(format!(
            "{}: no such dataset folder{}",
            data.display(),
            if spec.data.is_none() { " (the encoder's trained_on.data; give --data)" } else { "" }
        )));
    }
    // Empty lists: what the encoder was trained on, when it records it (else every folder / count).
    let embodiments = match (spec.embodiments.is_empty(), &trained_on) {
        (true, Some(t)) => t.embodiments.clone(),
        _ => spec.embodiments.clone(),
    };
    let debris = match (spec.debris.is_empty(), &trained_on) {
        (true, Some(t)) => t.debris.clone(),
        _ => spec.debris.clone(),
    };
    let filter = VideoFilter { split: spec.split.clone(), embodiments, debris, max_per_embodiment: spec.max_videos };
    let videos = load_videos(&data, &filter, model.image_size_px())?;

    let (first, last) = first_last_embeddings(&mut model, &videos)?;
    let previous = model.reward.clone();
    model.reward = goal_of(&first, &last, spec.form)?;
    let goal_shift_l2 = model
        .reward
        .goal
        .iter()
        .zip(&previous.goal)
        .map(|(a, b)| (f64::from(*a) - f64::from(*b)).powi(2))
        .sum::<f64>()
        .sqrt();
    let mean_reward =
        |e: &[Vec<f32>]| e.iter().map(|x| f64::from(model.reward.reward_of(x))).sum::<f64>() / e.len() as f64;
    let (mean_first_reward, mean_last_reward) = (mean_reward(&first), mean_reward(&last));
    let source = videos[0].source_size_px;
    model.source_frame_px = videos.iter().all(|v| v.source_size_px == source).then_some(source);

    let _lock = crate::FolderLock::acquire(&spec.out, "encoder folder")?;
    holds_encoder(&spec.out)?;
    model.save(&spec.out)?;
    Ok(json!({
        "out": spec.out.display().to_string(),
        "encoder": spec.encoder,
        "data": data.display().to_string(),
        "split": spec.split,
        "embodiments": filter.embodiments,
        "debris": filter.debris,
        "videos": videos.len(),
        "form": model.reward.form,
        "scale": model.reward.scale,
        "previous": {"form": previous.form, "scale": previous.scale},
        "goal_shift_l2": goal_shift_l2,
        "mean_first_reward": mean_first_reward,
        "mean_last_reward": mean_last_reward,
    }))
}
