//! [`Pretrainer`]: pretraining of any method over videos, resumable, then the reward fit.
//!
//! Each step samples `batch_videos` distinct training videos (with replacement only when there
//! are fewer videos than that) and, from each, the frames of the method's clip sampler, lets the
//! model encode them (objects dropped with `missed_detection_p`) and takes one [`Adam`] step on
//! the method's [`Objective`]. The random numbers of step `k` come from a
//! [`SeededRng`] seeded with `(seed, k)` alone, so a run resumed from its state file continues
//! exactly as if it had not stopped, on any machine.
//!
//! An output folder holds:
//!
//! ```text
//! OUT/train_state.safetensors   parameters, Adam moments, step, config, schedule, seed, data tag (resume)
//! OUT/train_log.csv             step, loss, <the objective's terms>, valid_kendall_tau, seconds
//! OUT/encoder.safetensors       the Checkpoint at the end
//! OUT/reward.json               goal embedding and scale fitted on the training demos
//! ```
//!
//! Every file is written atomically; the log is rewritten on resume to drop rows past the state.

use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::{Device, Tensor};
use safetensors::SafeTensors;
use virl_rng::SeededRng;

use crate::atomic_write::write_atomic;
use crate::data::TrainVideo;
use crate::error::{Result, VirlError};
use crate::evaluation::stats::alignment_kendall_tau;
use crate::featurize::MissedDetections;
use crate::methods::{FrameRef, MethodConfig, Model};
use crate::objectives::{Objective, SampledClips};
use crate::reward::{GoalReward, RewardForm, RewardModel, TrainedOn};
use crate::training::checkpoint::copy_checked;
use crate::training::{Adam, AdamParams, Checkpoint, TrainSchedule};

/// One step's numbers.
#[derive(Debug, Clone, PartialEq)]
pub struct StepLog {
    /// Steps done after this one (1-based).
    pub step: usize,
    /// The objective's total.
    pub loss: f64,
    /// Each term of the objective, unweighted, in [`Objective::term_names`] order.
    pub terms: Vec<(&'static str, f64)>,
    /// Validation alignment (Kendall's tau), when this step evaluated.
    pub valid_kendall_tau: Option<f64>,
    /// Wall-clock seconds of this step (including evaluation).
    pub seconds: f64,
}

/// How to run a pretraining, beyond what identifies it.
#[derive(Debug, Clone, PartialEq)]
pub struct PretrainOptions {
    /// Evaluate validation Kendall's tau every this many steps (0: only at the end).
    pub eval_every: usize,
    /// Write the state file every this many steps (0: only at the end).
    pub checkpoint_every: usize,
    /// Form of the fitted reward.
    pub reward_form: RewardForm,
    /// Frame stride of the validation alignment (XIRL: 3).
    pub eval_stride: usize,
    /// What the encoder is trained on, recorded in its `reward.json`.
    pub trained_on: Option<TrainedOn>,
}

impl Default for PretrainOptions {
    fn default() -> Self {
        Self {
            eval_every: 100,
            checkpoint_every: 100,
            reward_form: RewardForm::Squared,
            eval_stride: 3,
            trained_on: None,
        }
    }
}

/// The seed of step `k`'s random numbers.
fn step_seed(seed: u64, step: usize) -> u64 {
    virl_rng::split_seed(seed, step as u64)
}

/// Pretraining state: the model, its objective, its optimiser and where it writes.
pub struct Pretrainer {
    config: MethodConfig,
    schedule: TrainSchedule,
    checkpoint: Checkpoint,
    model: Box<dyn Model>,
    objective: Objective,
    opt: Adam,
    step: usize,
    seed: u64,
    data_tag: String,
    out: PathBuf,
    device: Device,
}

impl std::fmt::Debug for Pretrainer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Pretrainer")
            .field("method", &self.config.name())
            .field("step", &self.step)
            .field("out", &self.out)
            .finish()
    }
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> VirlError + '_ {
    move |source| VirlError::Io { path: path.to_path_buf(), source }
}

/// The schedule as it identifies a run: everything but its length.
fn identity(schedule: &TrainSchedule) -> TrainSchedule {
    TrainSchedule { steps: 0, ..schedule.clone() }
}

impl Pretrainer {
    /// State file name.
    pub const STATE_FILE: &'static str = "train_state.safetensors";
    /// Log file name.
    pub const LOG_FILE: &'static str = "train_log.csv";
    /// `format` of the state file.
    pub const STATE_FORMAT: &'static str = "virl-train-state-v2";

    /// Starts a run in `out`, or resumes the one there. `data_tag` names the training data (for
    /// example the dataset path and embodiments); resuming with another config, schedule (apart
    /// from its number of steps), seed or data tag is an error, so a folder never mixes two runs.
    /// `init` optionally loads torchvision ResNet weights into a fresh model.
    pub fn start(
        out: &Path,
        config: &MethodConfig,
        schedule: &TrainSchedule,
        seed: u64,
        data_tag: &str,
        init: Option<&Path>,
    ) -> Result<Self> {
        Self::start_on(&Device::Cpu, out, config, schedule, seed, data_tag, init)
    }

    /// [`Pretrainer::start`] with the parameters on `device` (the initial values are drawn on
    /// the CPU's PCG either way, so a seed gives the same model on every device).
    pub fn start_on(
        device: &Device,
        out: &Path,
        config: &MethodConfig,
        schedule: &TrainSchedule,
        seed: u64,
        data_tag: &str,
        init: Option<&Path>,
    ) -> Result<Self> {
        config.validate()?;
        schedule.validate()?;
        std::fs::create_dir_all(out).map_err(io(out))?;
        let device = device.clone();
        let checkpoint = Checkpoint::init_seeded(config, &device, seed)?;
        let opt = Adam::new(&checkpoint.varmap, AdamParams::new(schedule.learning_rate, schedule.weight_decay))?;
        let model = checkpoint.model()?;
        let mut me = Self {
            config: config.clone(),
            schedule: schedule.clone(),
            checkpoint,
            model,
            objective: Objective::new(config.objective())?,
            opt,
            step: 0,
            seed,
            data_tag: data_tag.to_string(),
            out: out.to_path_buf(),
            device,
        };
        let state = out.join(Self::STATE_FILE);
        if state.exists() {
            me.resume(&state)?;
        } else if let Some(weights) = init {
            me.checkpoint.load_pretrained_resnet(weights)?;
        }
        me.rewrite_log()?;
        Ok(me)
    }

    fn resume(&mut self, path: &Path) -> Result<()> {
        let bytes = std::fs::read(path).map_err(io(path))?;
        let corrupt = |reason: String| VirlError::CheckpointCorrupt { path: path.to_path_buf(), reason };
        let (_, meta) = SafeTensors::read_metadata(&bytes).map_err(|e| corrupt(e.to_string()))?;
        let meta = meta.metadata().clone().unwrap_or_default();
        let get = |k: &str| meta.get(k).cloned().ok_or_else(|| corrupt(format!("no {k:?} metadata")));
        if get("format")? != Self::STATE_FORMAT {
            return Err(corrupt(format!("not a {} file", Self::STATE_FORMAT)));
        }
        let config: MethodConfig = serde_json::from_str(&get("config")?).map_err(|e| corrupt(e.to_string()))?;
        let schedule: TrainSchedule = serde_json::from_str(&get("schedule")?).map_err(|e| corrupt(e.to_string()))?;
        let seed: u64 = get("seed")?.parse().map_err(|_| corrupt("bad seed".into()))?;
        let step: usize = get("step")?.parse().map_err(|_| corrupt("bad step".into()))?;
        let tag = get("data_tag")?;
        let differs = [
            (config.name() != self.config.name(), format!("method {}, not {}", config.name(), self.config.name())),
            (config != self.config, "another config".to_string()),
            (identity(&schedule) != identity(&self.schedule), "another schedule".to_string()),
            (seed != self.seed, format!("seed {seed}, not {}", self.seed)),
            (tag != self.data_tag, format!("data {tag:?}, not {:?}", self.data_tag)),
        ];
        let what: Vec<String> = differs.into_iter().filter(|(d, _)| *d).map(|(_, w)| w).collect();
        if !what.is_empty() {
            return Err(VirlError::input(format!(
                "{} holds another run ({}); resume it with the same arguments or choose another --out",
                path.display(),
                what.join(", ")
            )));
        }
        let st = SafeTensors::deserialize(&bytes).map_err(|e| corrupt(e.to_string()))?;
        // the parameters, checked by name, dtype and shape as a checkpoint's; then Adam's moments
        copy_checked(&st, &self.checkpoint.varmap, "", path, false)?;
        let mut moments = BTreeMap::new();
        for (name, view) in st.tensors() {
            if let Some(rest) = name.strip_prefix("adam.") {
                moments.insert(rest.to_string(), candle_core::safetensors::Load::load(&view, &self.device)?);
            }
        }
        self.opt.load_state(&moments, step as u64)?;
        self.step = step;
        Ok(())
    }

    /// Steps done.
    pub fn step(&self) -> usize {
        self.step
    }

    /// The checkpoint being trained (parameters shared with the model).
    pub fn checkpoint(&self) -> &Checkpoint {
        &self.checkpoint
    }

    /// The objective's term names (the log's loss columns).
    pub fn term_names(&self) -> Vec<&'static str> {
        self.objective.term_names()
    }

    /// Writes the state file atomically.
    pub fn save_state(&self) -> Result<()> {
        let mut tensors: BTreeMap<String, Tensor> = {
            let data = self.checkpoint.varmap.data().lock().map_err(|_| VirlError::input("poisoned varmap"))?;
            data.iter().map(|(k, v)| (k.clone(), v.as_tensor().clone())).collect()
        };
        for (k, v) in self.opt.state_tensors() {
            tensors.insert(format!("adam.{k}"), v);
        }
        let json = |v: serde_json::Result<String>| v.map_err(|e| VirlError::config(e.to_string()));
        let metadata = HashMap::from([
            ("format".to_string(), Self::STATE_FORMAT.to_string()),
            ("config".to_string(), json(serde_json::to_string(&self.config))?),
            ("schedule".to_string(), json(serde_json::to_string(&self.schedule))?),
            ("seed".to_string(), self.seed.to_string()),
            ("step".to_string(), self.step.to_string()),
            ("data_tag".to_string(), self.data_tag.clone()),
        ]);
        let bytes = safetensors::serialize(tensors.iter(), Some(metadata))
            .map_err(|e| VirlError::input(format!("cannot serialise the training state: {e}")))?;
        write_atomic(&self.out.join(Self::STATE_FILE), &bytes)
    }

    fn log_header(&self) -> String {
        format!("step,loss,{},valid_kendall_tau,seconds", self.objective.term_names().join(","))
    }

    /// Keeps the log's rows up to the current step (drops what an interrupted run wrote after its
    /// last state file).
    fn rewrite_log(&self) -> Result<()> {
        let path = self.out.join(Self::LOG_FILE);
        let old = std::fs::read_to_string(&path).unwrap_or_default();
        let mut text = self.log_header();
        text.push('\n');
        for line in old.lines().skip(1) {
            let step: Option<usize> = line.split(',').next().and_then(|s| s.parse().ok());
            if step.is_some_and(|s| s <= self.step) {
                text.push_str(line);
                text.push('\n');
            }
        }
        write_atomic(&path, text.as_bytes())
    }

    fn append_log(&self, log: &StepLog) -> Result<()> {
        let path = self.out.join(Self::LOG_FILE);
        let mut f = std::fs::OpenOptions::new().append(true).open(&path).map_err(io(&path))?;
        let tau = log.valid_kendall_tau.map_or(String::new(), |t| format!("{t:.6}"));
        let terms: String = log.terms.iter().map(|(_, v)| format!(",{v:.6}")).collect();
        writeln!(f, "{},{:.6}{terms},{tau},{:.3}", log.step, log.loss, log.seconds).map_err(io(&path))
    }

    /// One optimisation step on clips sampled from `videos`.
    pub fn train_step(&mut self, videos: &[TrainVideo]) -> Result<StepLog> {
        if videos.is_empty() {
            return Err(VirlError::input("pretraining needs at least one training video"));
        }
        let start = Instant::now();
        let s = self.config.image_size_px();
        if let Some(v) = videos.iter().find(|v| v.size_px != s) {
            return Err(VirlError::input(format!("video {} is {} px, the encoder takes {s} px", v.name, v.size_px)));
        }
        let batch_videos = self.schedule.batch_videos;
        let mut rng = SeededRng::seed(step_seed(self.seed, self.step));
        let chosen: Vec<usize> = if videos.len() >= batch_videos {
            rng.choose_distinct(videos.len(), batch_videos)
        } else {
            (0..batch_videos).map(|_| rng.below(videos.len())).collect()
        };
        let mut missed = MissedDetections::new(self.schedule.missed_detection_p, rng.next_u64())?;
        let sampler = self.objective.config().sampler;
        let mut clips = SampledClips { steps: Vec::new(), seq_lens: Vec::new() };
        let mut frames = Vec::new();
        for &v in &chosen {
            let video = &videos[v];
            let idx = sampler.sample(video.len(), &mut rng);
            frames.extend(idx.iter().map(|&k| FrameRef { rgb_hw3: video.frame(k), boxes: &video.boxes[k] }));
            clips.steps.push(idx);
            clips.seq_lens.push(video.len());
        }
        // (on a rayon worker, so that the step's parallel operations start in place)
        let (model, objective, opt) = (&self.model, &self.objective, &mut self.opt);
        let loss = crate::on_rayon_worker(|| -> Result<_> {
            let encoded = model.encode(&frames, &mut missed)?;
            let loss = objective.loss(&encoded, &clips, &mut rng)?;
            opt.step(&loss.total.backward()?)?;
            Ok(loss)
        })?;
        self.step += 1;
        let scalar = |t: &Tensor| -> Result<f64> { Ok(f64::from(t.to_scalar::<f32>()?)) };
        let log = StepLog {
            step: self.step,
            loss: scalar(&loss.total)?,
            terms: loss.terms.iter().map(|(n, t)| Ok((*n, scalar(t)?))).collect::<Result<_>>()?,
            valid_kendall_tau: None,
            seconds: start.elapsed().as_secs_f64(),
        };
        if !log.loss.is_finite() {
            return Err(VirlError::input(format!(
                "the loss became {} at step {} ({:?}): lower the learning rate",
                log.loss, self.step, log.terms
            )));
        }
        Ok(log)
    }

    /// Embeddings of the given frames of a video (no missed detections), one row per frame, in
    /// batches of [`RewardModel::BATCH_FRAMES`].
    pub fn embed_frames(&self, video: &TrainVideo, frames: &[usize]) -> Result<Vec<Vec<f32>>> {
        let mut out = Vec::with_capacity(frames.len());
        for chunk in frames.chunks(RewardModel::BATCH_FRAMES) {
            let refs: Vec<FrameRef<'_>> =
                chunk.iter().map(|&k| FrameRef { rgb_hw3: video.frame(k), boxes: &video.boxes[k] }).collect();
            out.extend(self.model.embed(&refs, &mut MissedDetections::none())?.to_vec2::<f32>()?);
        }
        Ok(out)
    }

    /// XIRL's validation alignment: Kendall's tau between every ordered pair of `videos`, every
    /// `stride`-th frame.
    pub fn validate(&self, videos: &[TrainVideo], stride: usize) -> Result<Option<f64>> {
        let embs = videos
            .iter()
            .map(|v| self.embed_frames(v, &(0..v.len()).step_by(stride.max(1)).collect::<Vec<_>>()))
            .collect::<Result<Vec<_>>>()?;
        Ok(alignment_kendall_tau(&embs, 1))
    }

    /// Trains until the schedule's steps, evaluating and saving on schedule, calling `progress`
    /// after every step; then fits the reward on `train`'s first and last frames and writes the
    /// encoder folder. Returns the reward model.
    pub fn run(
        &mut self,
        train: &[TrainVideo],
        valid: &[TrainVideo],
        opts: &PretrainOptions,
        progress: &mut dyn FnMut(&StepLog),
    ) -> Result<RewardModel> {
        let steps = self.schedule.steps;
        while self.step < steps {
            let mut log = self.train_step(train)?;
            let last = self.step == steps;
            if !valid.is_empty() && ((opts.eval_every > 0 && self.step.is_multiple_of(opts.eval_every)) || last) {
                let t0 = Instant::now();
                log.valid_kendall_tau = self.validate(valid, opts.eval_stride)?;
                log.seconds += t0.elapsed().as_secs_f64();
            }
            self.append_log(&log)?;
            if (opts.checkpoint_every > 0 && self.step.is_multiple_of(opts.checkpoint_every)) || last {
                self.save_state()?;
            }
            progress(&log);
        }
        self.save_state()?;
        let reward = self.fit_reward(train, opts.reward_form)?;
        let mut model = RewardModel::new(self.checkpoint.clone(), reward)?;
        let source = train.first().map(|v| v.source_size_px);
        if train.iter().all(|v| Some(v.source_size_px) == source) {
            model.source_frame_px = source;
        }
        model.trained_on = opts.trained_on.clone();
        model.save(&self.out)?;
        Ok(model)
    }

    /// The goal embedding and scale from the videos' first and last frames.
    pub fn fit_reward(&self, videos: &[TrainVideo], form: RewardForm) -> Result<GoalReward> {
        let mut first = Vec::new();
        let mut last = Vec::new();
        for v in videos {
            let e = self.embed_frames(v, &[0, v.len() - 1])?;
            first.extend_from_slice(&e[0]);
            last.extend_from_slice(&e[1]);
        }
        let dim = self.config.embedding_dim();
        let first = Tensor::from_vec(first, (videos.len(), dim), &self.device)?;
        let last = Tensor::from_vec(last, (videos.len(), dim), &self.device)?;
        GoalReward::fit(&first, &last, form)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_seeds_differ() {
        assert_ne!(step_seed(0, 0), step_seed(0, 1));
        assert_ne!(step_seed(0, 1), step_seed(1, 1));
    }
}
