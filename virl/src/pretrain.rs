//! [`Pretrainer`]: TCC + reconstruction pretraining over videos, resumable, then the reward fit.
//!
//! Each step samples `batch_videos` distinct training videos (with replacement only when there are
//! fewer videos than that) and, from each, `frames_per_video` frame indices uniformly at random
//! without replacement, sorted (XIRL's sampler; with replacement when a video is shorter), graphs
//! them with missed-detection injection `pretrain.missed_detection_p`, and takes one [`Adam`] step
//! on `L = L_tcc + lambda_rec * L_rec`. The random numbers of step `k` come from a PCG seeded with
//! `(seed, k)` alone, so a run resumed from its state file continues exactly as if it had not
//! stopped.
//!
//! An output folder holds:
//!
//! ```text
//! OUT/train_state.safetensors   parameters, Adam moments, step, config, seed, data tag (resume)
//! OUT/train_log.csv             step, loss, tcc, rec, valid_kendall_tau, seconds
//! OUT/encoder.safetensors       the encoder (Checkpoint) at the end
//! OUT/reward.json               goal embedding and scale fitted on the training demos
//! ```
//!
//! Every file is written atomically; the log is rewritten on resume to drop rows past the state.

use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::{Device, Tensor};
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64;
use safetensors::SafeTensors;

use crate::adam::{Adam, AdamParams};
use crate::checkpoint::{write_atomic, Checkpoint};
use crate::config::VirlConfig;
use crate::error::{Result, VirlError};
use crate::graph_batch::GraphBatch;
use crate::graphify::{FrameGraph, Graphify};
use crate::model::VirlModel;
use crate::pretrain_batch::PretrainBatch;
use crate::reward::{GoalReward, RewardForm};
use crate::reward_model::{RewardModel, TrainedOn};
use crate::stats::alignment_kendall_tau;
use crate::video_set::TrainVideo;

/// One step's numbers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepLog {
    /// Steps done after this one (1-based).
    pub step: usize,
    /// `tcc + lambda_rec * rec`.
    pub loss: f64,
    /// TCC term.
    pub tcc: f64,
    /// Reconstruction term.
    pub rec: f64,
    /// Validation alignment (Kendall's tau), when this step evaluated.
    pub valid_kendall_tau: Option<f64>,
    /// Wall-clock seconds of this step (including evaluation).
    pub seconds: f64,
}

/// How to run a pretraining.
#[derive(Debug, Clone, PartialEq)]
pub struct PretrainOptions {
    /// Total steps (a resumed run stops at the same total).
    pub steps: usize,
    /// Seed of initialisation and sampling.
    pub seed: u64,
    /// Evaluate validation Kendall's tau every this many steps (0: only at the end).
    pub eval_every: usize,
    /// Write the state file every this many steps (0: only at the end).
    pub checkpoint_every: usize,
    /// Form of the fitted reward.
    pub reward_form: RewardForm,
    /// Frame stride of the validation alignment (XIRL: 3).
    pub eval_stride: usize,
}

impl Default for PretrainOptions {
    fn default() -> Self {
        Self {
            steps: 1000,
            seed: 0,
            eval_every: 100,
            checkpoint_every: 100,
            reward_form: RewardForm::Squared,
            eval_stride: 3,
        }
    }
}

/// SplitMix64 of a pair: the seed of step `k`'s random numbers.
fn step_seed(seed: u64, step: usize) -> u64 {
    crate::seed::finalise(seed ^ (step as u64).wrapping_mul(crate::seed::GOLDEN).wrapping_add(0xD1B5_4A32_D192_ED03))
}

/// `k` distinct values of `0..n` in random order (partial Fisher-Yates; `k <= n`).
fn sample(rng: &mut Pcg64, n: usize, k: usize) -> Vec<usize> {
    let mut pool: Vec<usize> = (0..n).collect();
    for i in 0..k {
        let j = rng.random_range(i..n);
        pool.swap(i, j);
    }
    pool.truncate(k);
    pool
}

/// XIRL's sampler: `t` sorted indices of `0..len`, without replacement when `len >= t`.
pub fn sample_frame_indices(len: usize, t: usize, rng: &mut Pcg64) -> Vec<usize> {
    let mut idx: Vec<usize> =
        if len >= t { sample(rng, len, t) } else { (0..t).map(|_| rng.random_range(0..len)).collect() };
    idx.sort_unstable();
    idx
}

/// Pretraining state: the model, its optimiser and where it writes.
pub struct Pretrainer {
    config: VirlConfig,
    checkpoint: Checkpoint,
    model: VirlModel,
    opt: Adam,
    step: usize,
    seed: u64,
    data_tag: String,
    out: PathBuf,
    device: Device,
}

impl std::fmt::Debug for Pretrainer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Pretrainer").field("step", &self.step).field("out", &self.out).finish()
    }
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> VirlError + '_ {
    move |source| VirlError::Io { path: path.to_path_buf(), source }
}

const LOG_HEADER: &str = "step,loss,tcc,rec,valid_kendall_tau,seconds";

impl Pretrainer {
    /// State file name.
    pub const STATE_FILE: &'static str = "train_state.safetensors";
    /// Log file name.
    pub const LOG_FILE: &'static str = "train_log.csv";
    /// `format` of the state file.
    pub const STATE_FORMAT: &'static str = "virl-train-state-v1";

    /// Starts a run in `out`, or resumes the one there. `data_tag` names the training data (for
    /// example the dataset path and embodiments); resuming with another config, seed or data tag
    /// is an error, so a folder never mixes two runs. `init` optionally loads torchvision ResNet
    /// weights into a fresh model.
    pub fn start(out: &Path, config: &VirlConfig, seed: u64, data_tag: &str, init: Option<&Path>) -> Result<Self> {
        config.validate()?;
        std::fs::create_dir_all(out).map_err(io(out))?;
        let device = Device::Cpu;
        let checkpoint = Checkpoint::init_seeded(config, &device, seed)?;
        let lr = config.pretrain.learning_rate;
        let opt = Adam::new(&checkpoint.varmap, AdamParams::new(lr, config.pretrain.weight_decay))?;
        let model = checkpoint.model()?;
        let mut me = Self {
            config: config.clone(),
            checkpoint,
            model,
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
        let config: VirlConfig = serde_json::from_str(&get("config")?).map_err(|e| corrupt(e.to_string()))?;
        let seed: u64 = get("seed")?.parse().map_err(|_| corrupt("bad seed".into()))?;
        let step: usize = get("step")?.parse().map_err(|_| corrupt("bad step".into()))?;
        let tag = get("data_tag")?;
        if config != self.config || seed != self.seed || tag != self.data_tag {
            return Err(VirlError::input(format!(
                "{} holds another run (seed {seed}, data {tag:?}, config {}); \
                 resume it with the same arguments or choose another --out",
                path.display(),
                if config == self.config { "same" } else { "different" }
            )));
        }
        let st = SafeTensors::deserialize(&bytes).map_err(|e| corrupt(e.to_string()))?;
        let mut params = HashMap::new();
        let mut moments = BTreeMap::new();
        for (name, view) in st.tensors() {
            let t = candle_core::safetensors::Load::load(&view, &self.device)?;
            match name.strip_prefix("adam.") {
                Some(rest) => {
                    moments.insert(rest.to_string(), t);
                }
                None => {
                    params.insert(name, t);
                }
            }
        }
        {
            let data = self.checkpoint.varmap.data().lock().map_err(|_| VirlError::input("poisoned varmap"))?;
            for (name, var) in data.iter() {
                let t = params.get(name).ok_or_else(|| VirlError::CheckpointMissingTensor {
                    path: path.to_path_buf(),
                    name: name.clone(),
                })?;
                if t.dims() != var.as_tensor().dims() {
                    return Err(VirlError::CheckpointShapeMismatch {
                        path: path.to_path_buf(),
                        name: name.clone(),
                        expected: var.as_tensor().dims().to_vec(),
                        found: t.dims().to_vec(),
                    });
                }
                var.set(t)?;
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

    /// Writes the state file atomically.
    pub fn save_state(&self) -> Result<()> {
        let mut tensors: BTreeMap<String, Tensor> = {
            let data = self.checkpoint.varmap.data().lock().map_err(|_| VirlError::input("poisoned varmap"))?;
            data.iter().map(|(k, v)| (k.clone(), v.as_tensor().clone())).collect()
        };
        for (k, v) in self.opt.state_tensors() {
            tensors.insert(format!("adam.{k}"), v);
        }
        let config = serde_json::to_string(&self.config).map_err(|e| VirlError::config(e.to_string()))?;
        let metadata = HashMap::from([
            ("format".to_string(), Self::STATE_FORMAT.to_string()),
            ("config".to_string(), config),
            ("seed".to_string(), self.seed.to_string()),
            ("step".to_string(), self.step.to_string()),
            ("data_tag".to_string(), self.data_tag.clone()),
        ]);
        let bytes = safetensors::serialize(tensors.iter(), Some(metadata))
            .map_err(|e| VirlError::input(format!("cannot serialise the training state: {e}")))?;
        write_atomic(&self.out.join(Self::STATE_FILE), &bytes)
    }

    /// Keeps the log's rows up to the current step (drops what an interrupted run wrote after its
    /// last state file).
    fn rewrite_log(&self) -> Result<()> {
        let path = self.out.join(Self::LOG_FILE);
        let old = std::fs::read_to_string(&path).unwrap_or_default();
        let mut text = String::from(LOG_HEADER);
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
        writeln!(f, "{},{:.6},{:.6},{:.6},{tau},{:.3}", log.step, log.loss, log.tcc, log.rec, log.seconds)
            .map_err(io(&path))
    }

    /// One optimisation step on a batch sampled from `videos`.
    pub fn train_step(&mut self, videos: &[TrainVideo]) -> Result<StepLog> {
        if videos.is_empty() {
            return Err(VirlError::input("pretraining needs at least one training video"));
        }
        let start = Instant::now();
        let p = &self.config.pretrain;
        let s = self.config.image_size_px;
        if let Some(v) = videos.iter().find(|v| v.size_px != s) {
            return Err(VirlError::input(format!("video {} is {} px, the encoder takes {s} px", v.name, v.size_px)));
        }
        let mut rng = Pcg64::seed_from_u64(step_seed(self.seed, self.step));
        let chosen: Vec<usize> = if videos.len() >= p.batch_videos {
            sample(&mut rng, videos.len(), p.batch_videos)
        } else {
            (0..p.batch_videos).map(|_| rng.random_range(0..videos.len())).collect()
        };
        let mut graphify = Graphify::new(p.missed_detection_p, rng.random::<u64>())?;
        let (mut frames, mut steps, mut lens) = (Vec::new(), Vec::new(), Vec::new());
        for &v in &chosen {
            let video = &videos[v];
            let idx = sample_frame_indices(video.len(), p.frames_per_video, &mut rng);
            let graphs = idx
                .iter()
                .map(|&k| graphify.frame(video.frame(k), s, s, &video.boxes[k]))
                .collect::<Result<Vec<FrameGraph>>>()?;
            frames.push(graphs);
            steps.push(idx);
            lens.push(video.len());
        }
        let batch = PretrainBatch::new(&frames, &steps, &lens, &self.device)?;
        let loss = self.model.pretrain_loss(&batch)?;
        let grads = loss.total.backward()?;
        self.opt.step(&grads)?;
        self.step += 1;
        let scalar = |t: &Tensor| -> Result<f64> { Ok(f64::from(t.to_scalar::<f32>()?)) };
        let log = StepLog {
            step: self.step,
            loss: scalar(&loss.total)?,
            tcc: scalar(&loss.tcc)?,
            rec: scalar(&loss.rec)?,
            valid_kendall_tau: None,
            seconds: start.elapsed().as_secs_f64(),
        };
        if !log.loss.is_finite() {
            return Err(VirlError::input(format!(
                "the loss became {} at step {} (tcc {}, rec {}): lower the learning rate",
                log.loss, self.step, log.tcc, log.rec
            )));
        }
        Ok(log)
    }

    /// Embeddings of the given frames of a video (no missed detections), one row per frame, in
    /// batches of [`RewardModel::BATCH_FRAMES`].
    pub fn embed_frames(&self, video: &TrainVideo, frames: &[usize]) -> Result<Vec<Vec<f32>>> {
        let s = video.size_px;
        let mut graphify = Graphify::new(0.0, 0)?;
        let mut out = Vec::with_capacity(frames.len());
        for chunk in frames.chunks(RewardModel::BATCH_FRAMES) {
            let graphs = chunk
                .iter()
                .map(|&k| graphify.frame(video.frame(k), s, s, &video.boxes[k]))
                .collect::<Result<Vec<_>>>()?;
            out.extend(self.model.embed(&GraphBatch::new(&graphs, &self.device)?)?.to_vec2::<f32>()?);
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

    /// Trains until `opts.steps`, evaluating and saving on schedule, calling `progress` after
    /// every step; then fits the reward on `train`'s first and last frames and writes the encoder
    /// folder (with `trained_on`, when given, in its `reward.json`). Returns the reward model.
    pub fn run(
        &mut self,
        train: &[TrainVideo],
        valid: &[TrainVideo],
        opts: &PretrainOptions,
        progress: &mut dyn FnMut(&StepLog),
    ) -> Result<RewardModel> {
        self.run_recording(train, valid, opts, None, progress)
    }

    /// [`Pretrainer::run`], recording where the encoder comes from.
    pub fn run_recording(
        &mut self,
        train: &[TrainVideo],
        valid: &[TrainVideo],
        opts: &PretrainOptions,
        trained_on: Option<TrainedOn>,
        progress: &mut dyn FnMut(&StepLog),
    ) -> Result<RewardModel> {
        while self.step < opts.steps {
            let mut log = self.train_step(train)?;
            let last = self.step == opts.steps;
            if !valid.is_empty() && ((opts.eval_every > 0 && self.step % opts.eval_every == 0) || last) {
                let t0 = Instant::now();
                log.valid_kendall_tau = self.validate(valid, opts.eval_stride)?;
                log.seconds += t0.elapsed().as_secs_f64();
            }
            self.append_log(&log)?;
            if (opts.checkpoint_every > 0 && self.step % opts.checkpoint_every == 0) || last {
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
        model.trained_on = trained_on;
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
        let dim = self.config.graph.embedding_dim;
        let first = Tensor::from_vec(first, (videos.len(), dim), &self.device)?;
        let last = Tensor::from_vec(last, (videos.len(), dim), &self.device)?;
        GoalReward::fit(&first, &last, form)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sampler_is_sorted_distinct_and_in_range() {
        let mut rng = Pcg64::seed_from_u64(3);
        for len in [8usize, 9, 40, 100] {
            let idx = sample_frame_indices(len, 8, &mut rng);
            assert_eq!(idx.len(), 8);
            assert!(idx.windows(2).all(|w| w[0] < w[1]), "{idx:?}");
            assert!(idx.iter().all(|&k| k < len));
        }
        let short = sample_frame_indices(3, 8, &mut rng);
        assert!(short.windows(2).all(|w| w[0] <= w[1]) && short.iter().all(|&k| k < 3));
        // uniform: over many draws from 0..10 every index is picked about 8/10 of the time
        let mut counts = [0usize; 10];
        for _ in 0..2000 {
            for k in sample_frame_indices(10, 8, &mut rng) {
                counts[k] += 1;
            }
        }
        assert!(counts.iter().all(|&c| (1500..1700).contains(&c)), "{counts:?}");
    }

    #[test]
    fn step_seeds_differ() {
        assert_ne!(step_seed(0, 0), step_seed(0, 1));
        assert_ne!(step_seed(0, 1), step_seed(1, 1));
    }
}
