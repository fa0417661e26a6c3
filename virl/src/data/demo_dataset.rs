//! Demonstration videos on disk, in XIRL's layout, made by the scripted experts of `virl-envs`.
//!
//! ```text
//! DIR/manifest.json                                   what was asked for, and every video written
//! DIR/{split}/{embodiment}/{video_id}/{frame:06}.png  RGB frames
//! DIR/{split}/{embodiment}/{video_id}/annotations.json per-frame boxes, states, actions, rewards,
//!                                                     final_eval_score, the env config and seeds
//! ```
//!
//! Every video is written into `DIR/.partial/` and renamed into place when complete, so an
//! interrupted run leaves no half-written video; running the same spec again skips the videos that
//! exist and makes the rest. A folder that holds a dataset of another spec is refused.
//! [`read_video`] reads any video folder; `annotations.json` is optional (frames-only folders, e.g.
//! your own videos, are valid, and a detector then supplies boxes).

use crate::error::{Result, VirlError};
// SplitMix64: independent, portable seeds for each video from the dataset seed.
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use virl_envs::{Embodiment, EnvConfig, Expert, ExpertConfig, SweepToGoalEnv, Variant};
use virl_rng::splitmix64 as mix;

/// Format tag written into every manifest.
pub const DATASET_FORMAT: &str = "virl-demos-1";

/// What a demonstration dataset holds. The same spec and seed always give the same videos.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoSpec {
    /// Embodiments that demonstrate.
    pub embodiments: Vec<Embodiment>,
    /// Debris counts.
    pub debris: Vec<usize>,
    /// Environment variant.
    pub variant: Variant,
    /// Videos per embodiment and debris count (train and valid together).
    pub episodes: usize,
    /// Fraction of each (embodiment, debris) group that goes to `valid`.
    pub valid_fraction: f64,
    /// Frame side in pixels.
    pub size: u32,
    /// Seed of every environment and expert stream.
    pub seed: u64,
    /// Episode limit for demonstrations; `None`: the environment's, raised to 150 steps for three
    /// or more debris with the one-at-a-time pushers (see the README's expert table).
    pub max_steps: Option<u32>,
}

/// The objects of one frame, as the simulator reports them.
pub type FrameObjects = Vec<virl_envs::ObjectBox>;

/// The sidecar of one video.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Annotations {
    /// The environment config of the episode.
    pub env_config: EnvConfig,
    /// Reset seed of the environment.
    pub env_seed: u64,
    /// Seed of the expert.
    pub expert_seed: u64,
    /// Frame side in pixels (boxes are in these pixels).
    pub frame_size: u32,
    /// Per frame: the objects' boxes.
    pub objects: Vec<FrameObjects>,
    /// Per frame: the state vector.
    pub states: Vec<Vec<f32>>,
    /// Per frame but the last: the action taken from it.
    pub actions: Vec<Vec<f32>>,
    /// Per frame but the first: the environment reward on arriving there.
    pub rewards: Vec<f32>,
    /// Per frame: the score.
    pub eval_scores: Vec<f32>,
    /// Score of the last frame.
    pub final_eval_score: f32,
}

/// One entry of the manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VideoEntry {
    /// `train` or `valid`.
    pub split: String,
    /// Demonstrator.
    pub embodiment: Embodiment,
    /// Debris count.
    pub debris: usize,
    /// Folder name under `{split}/{embodiment}/`.
    pub video_id: String,
    /// Number of frames.
    pub frames: usize,
    /// Score of the last frame.
    pub final_eval_score: f32,
}

/// `DIR/manifest.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// [`DATASET_FORMAT`].
    pub format: String,
    /// What was asked for.
    pub spec: DemoSpec,
    /// Every video, in a fixed order.
    pub videos: Vec<VideoEntry>,
}

/// One video to make.
#[derive(Debug, Clone)]
struct Job {
    entry: VideoEntry,
    env_seed: u64,
    expert_seed: u64,
}

fn io(path: &Path, e: std::io::Error) -> VirlError {
    VirlError::Dataset(format!("{}: {e}", path.display()))
}

fn bad(msg: impl Into<String>) -> VirlError {
    VirlError::Dataset(msg.into())
}

impl DemoSpec {
    /// Checks ranges.
    pub fn validate(&self) -> Result<()> {
        if self.embodiments.is_empty() || self.debris.is_empty() || self.episodes == 0 {
            return Err(bad("a dataset needs at least one embodiment, one debris count and one episode"));
        }
        if !(0.0..1.0).contains(&self.valid_fraction) {
            return Err(bad(format!("valid fraction {} is not in [0, 1)", self.valid_fraction)));
        }
        for &n in &self.debris {
            EnvConfig { variant: self.variant, ..EnvConfig::new(self.embodiments[0], n) }
                .validate()
                .map_err(|e| bad(e.to_string()))?;
        }
        if !(16..=2048).contains(&self.size) {
            return Err(bad(format!("frame size {} px is out of range (16..=2048)", self.size)));
        }
        Ok(())
    }

    /// The environment config of one group's demonstrations.
    pub fn env_config(&self, embodiment: Embodiment, debris: usize) -> EnvConfig {
        let longer = debris >= 3 && embodiment != Embodiment::LongStick;
        let max_episode_steps = self.max_steps.or(if longer { Some(150) } else { None });
        EnvConfig { variant: self.variant, max_episode_steps, ..EnvConfig::new(embodiment, debris) }
    }

    fn jobs(&self) -> Vec<Job> {
        let mut jobs = Vec::new();
        let n_valid = (self.episodes as f64 * self.valid_fraction).round() as usize;
        for &e in &self.embodiments {
            for &n in &self.debris {
                for k in 0..self.episodes {
                    let split = if k >= self.episodes - n_valid { "valid" } else { "train" };
                    let key = mix(self.seed ^ mix((e as u64) << 48 | (n as u64) << 32 | k as u64));
                    jobs.push(Job {
                        entry: VideoEntry {
                            split: split.into(),
                            embodiment: e,
                            debris: n,
                            video_id: format!("{n}debris_{k:05}"),
                            frames: 0,
                            final_eval_score: 0.0,
                        },
                        env_seed: key,
                        expert_seed: mix(key),
                    });
                }
            }
        }
        jobs
    }
}

fn video_dir(root: &Path, e: &VideoEntry) -> PathBuf {
    root.join(&e.split).join(e.embodiment.name()).join(&e.video_id)
}

fn write_png(path: &Path, rgb: &[u8], size: u32) -> Result<()> {
    let file = std::fs::File::create(path).map_err(|e| io(path, e))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), size, size);
    enc.set_color(png::ColorType::Rgb);
    enc.write_header().and_then(|mut w| w.write_image_data(rgb)).map_err(|e| bad(format!("{}: {e}", path.display())))
}

fn write_json_atomic<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let text = serde_json::to_vec_pretty(value).map_err(|e| bad(e.to_string()))?;
    crate::atomic_write::write_atomic(path, &text)
}

/// Runs one demonstration and writes it under `partial`, then renames it into place.
fn make_video(root: &Path, spec: &DemoSpec, job: &Job) -> Result<VideoEntry> {
    let cfg = spec.env_config(job.entry.embodiment, job.entry.debris);
    let mut env = SweepToGoalEnv::new(cfg.clone()).map_err(|e| bad(e.to_string()))?;
    env.reset(Some(job.env_seed));
    let mut expert = Expert::new(ExpertConfig { seed: job.expert_seed, ..ExpertConfig::default() });
    let size = spec.size;
    let partial =
        root.join(".partial").join(format!("{}_{}_{}", job.entry.split, job.entry.embodiment, job.entry.video_id));
    if partial.exists() {
        std::fs::remove_dir_all(&partial).map_err(|e| io(&partial, e))?;
    }
    std::fs::create_dir_all(&partial).map_err(|e| io(&partial, e))?;
    let mut ann = Annotations {
        env_config: cfg,
        env_seed: job.env_seed,
        expert_seed: job.expert_seed,
        frame_size: size,
        objects: vec![],
        states: vec![],
        actions: vec![],
        rewards: vec![],
        eval_scores: vec![],
        final_eval_score: 0.0,
    };
    let mut frame = vec![0u8; (size * size * 3) as usize];
    let mut action = vec![0.0f32; env.spec().action_dim];
    // Demonstrations end two steps after success (or at the limit): real videos stop when done.
    let mut after_success = None;
    loop {
        let t = ann.states.len();
        env.render_into(size, &mut frame).map_err(|e| bad(e.to_string()))?;
        write_png(&partial.join(format!("{t:06}.png")), &frame, size)?;
        ann.objects.push(env.object_boxes(size));
        ann.states.push(env.state());
        ann.eval_scores.push(env.eval_score());
        if env.is_success() && after_success.is_none() {
            after_success = Some(2);
        }
        if env.is_over() || after_success == Some(0) {
            break;
        }
        after_success = after_success.map(|k: u32| k - 1);
        expert.act(&env, &mut action);
        let out = env.step(&action).map_err(|e| bad(e.to_string()))?;
        ann.actions.push(action.clone());
        ann.rewards.push(out.reward);
    }
    ann.final_eval_score = env.eval_score();
    write_json_atomic(&partial.join("annotations.json"), &ann)?;
    let dest = video_dir(root, &job.entry);
    if let Some(parent) = dest.parent() {
        std::fs::create_dir_all(parent).map_err(|e| io(parent, e))?;
    }
    if dest.exists() {
        std::fs::remove_dir_all(&dest).map_err(|e| io(&dest, e))?;
    }
    std::fs::rename(&partial, &dest).map_err(|e| io(&dest, e))?;
    Ok(VideoEntry { frames: ann.states.len(), final_eval_score: ann.final_eval_score, ..job.entry.clone() })
}

/// A finished video already on disk (from an interrupted run of the same spec).
fn existing(root: &Path, job: &Job) -> Option<VideoEntry> {
    let dir = video_dir(root, &job.entry);
    let text = std::fs::read(dir.join("annotations.json")).ok()?;
    let ann: Annotations = serde_json::from_slice(&text).ok()?;
    (ann.env_seed == job.env_seed).then(|| VideoEntry {
        frames: ann.states.len(),
        final_eval_score: ann.final_eval_score,
        ..job.entry.clone()
    })
}

/// Writes (or completes) the dataset `spec` under `root`, in parallel over the rayon pool;
/// `progress` is called once per finished video with (done, total). Returns the manifest.
pub fn generate(root: &Path, spec: &DemoSpec, progress: &(dyn Fn(usize, usize) + Sync)) -> Result<Manifest> {
    use rayon::prelude::*;
    spec.validate()?;
    let _lock = crate::FolderLock::acquire(root, "dataset")?;
    let manifest_path = root.join("manifest.json");
    if let Ok(text) = std::fs::read(&manifest_path) {
        let old: Manifest = serde_json::from_slice(&text)
            .map_err(|e| bad(format!("{}: not a virl dataset manifest ({e})", manifest_path.display())))?;
        if old.spec != *spec {
            return Err(bad(format!(
                "{} holds a different dataset ({:?}); choose another --out or delete it",
                root.display(),
                old.spec
            )));
        }
    } else if std::fs::read_dir(root)
        .map_err(|e| io(root, e))?
        .any(|e| e.is_ok_and(|e| e.file_name() != ".partial" && e.file_name() != crate::LOCK_FILE))
    {
        return Err(bad(format!("{} is not empty and holds no virl dataset manifest", root.display())));
    }
    // Record the spec first, so a resumed run knows what the folder is for.
    write_json_atomic(&manifest_path, &Manifest { format: DATASET_FORMAT.into(), spec: spec.clone(), videos: vec![] })?;
    let jobs = spec.jobs();
    let total = jobs.len();
    let done = std::sync::atomic::AtomicUsize::new(0);
    let videos = jobs
        .par_iter()
        .map(|job| {
            let v = match existing(root, job) {
                Some(v) => v,
                None => make_video(root, spec, job)?,
            };
            progress(done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1, total);
            Ok(v)
        })
        .collect::<Result<Vec<_>>>()?;
    let partial = root.join(".partial");
    if partial.exists() {
        std::fs::remove_dir_all(&partial).map_err(|e| io(&partial, e))?;
    }
    let manifest = Manifest { format: DATASET_FORMAT.into(), spec: spec.clone(), videos };
    write_json_atomic(&manifest_path, &manifest)?;
    Ok(manifest)
}

/// One video read back: frames `u8 (t, h, w, 3)` flattened, their size, and the sidecar if any.
#[derive(Debug, Clone)]
pub struct Video {
    /// RGB frames, row-major, `frames * size * size * 3` bytes.
    pub frames: Vec<u8>,
    /// Number of frames.
    pub num_frames: usize,
    /// Frame height and width.
    pub hw: [u32; 2],
    /// `annotations.json`, when the folder has one.
    pub annotations: Option<Annotations>,
}

/// Reads a video folder: every `*.png` in name order, and `annotations.json` if present.
pub fn read_video(dir: &Path) -> Result<Video> {
    let mut names: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| io(dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "png"))
        .collect();
    names.sort();
    if names.is_empty() {
        return Err(bad(format!("{}: no frames (*.png)", dir.display())));
    }
    let mut frames = Vec::new();
    let mut hw = None;
    for p in &names {
        let file = std::fs::File::open(p).map_err(|e| io(p, e))?;
        let mut dec = png::Decoder::new(std::io::BufReader::new(file));
        dec.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
        let mut reader = dec.read_info().map_err(|e| bad(format!("{}: {e}", p.display())))?;
        let mut buf = vec![0; reader.output_buffer_size().ok_or_else(|| bad(format!("{}: too large", p.display())))?];
        let info = reader.next_frame(&mut buf).map_err(|e| bad(format!("{}: {e}", p.display())))?;
        buf.truncate(info.buffer_size());
        let rgb: Vec<u8> = match info.color_type {
            png::ColorType::Rgb => buf,
            png::ColorType::Rgba => buf.chunks_exact(4).flat_map(|c| [c[0], c[1], c[2]]).collect(),
            png::ColorType::Grayscale => buf.iter().flat_map(|&g| [g, g, g]).collect(),
            png::ColorType::GrayscaleAlpha => buf.chunks_exact(2).flat_map(|c| [c[0], c[0], c[0]]).collect(),
            other => return Err(bad(format!("{}: unsupported colour type {other:?}", p.display()))),
        };
        let this = [info.height, info.width];
        if *hw.get_or_insert(this) != this {
            return Err(bad(format!("{}: frame size {:?} differs from the first frame's", p.display(), this)));
        }
        frames.extend_from_slice(&rgb);
    }
    let ann_path = dir.join("annotations.json");
    let annotations = match std::fs::read(&ann_path) {
        Ok(text) => Some(
            serde_json::from_slice(&text)
                .map_err(|e| bad(format!("{}: corrupt annotations ({e})", ann_path.display())))?,
        ),
        Err(_) => None,
    };
    if let Some(a) = &annotations {
        let a: &Annotations = a;
        if a.states.len() != names.len() {
            return Err(bad(format!(
                "{}: annotations describe {} frames but the folder has {}",
                dir.display(),
                a.states.len(),
                names.len()
            )));
        }
    }
    Ok(Video { frames, num_frames: names.len(), hw: hw.unwrap_or([0, 0]), annotations })
}
