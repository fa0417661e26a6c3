//! [`TrainVideo`]: one video in memory at the encoder's input size, with its boxes per frame;
//! [`load_videos`] (feature `envs`) reads them from a dataset folder.
//!
//! Frames are resized to the encoder's `image_size_px` once, at load time (area averaging), and
//! boxes scaled with them. Boxes come from `annotations.json` when the video has one; a
//! frames-only video gets them from the [`TrackingDetector`](crate::TrackingDetector) (X-MAGICAL
//! colours; the previous frame's boxes where detection fails).

use crate::error::{Result, VirlError};
use crate::object_box::ObjectBox;

/// How embodiment folder names are compared: lower case, without `-` and `_`
/// (`Short-Stick`, `short_stick` and `shortstick` are one embodiment).
pub fn name_key(name: &str) -> String {
    name.chars().filter(|c| *c != '-' && *c != '_').flat_map(char::to_lowercase).collect()
}

/// One video, frames `u8 (t, size, size, 3)` with boxes in the same pixels.
#[derive(Debug, Clone)]
pub struct TrainVideo {
    /// `{split}/{embodiment}/{video_id}` (or the folder name) for messages and reports.
    pub name: String,
    /// The demonstrator's folder name (`gripper`, ...).
    pub embodiment: String,
    /// Debris count (from the annotations; else the number of debris boxes of the first frame).
    pub debris: usize,
    /// Frame side in pixels.
    pub size_px: usize,
    /// Side of the frames as stored, before resizing to `size_px` (the size a simulator should
    /// render at to show the encoder the same pixels).
    pub source_size_px: usize,
    /// `t * size * size * 3` bytes.
    pub frames: Vec<u8>,
    /// `t` lists of boxes.
    pub boxes: Vec<Vec<ObjectBox>>,
    /// Per frame: the environment's score when the annotations have it.
    pub eval_scores: Option<Vec<f32>>,
}

impl TrainVideo {
    /// Checks sizes and builds a video.
    pub fn new(
        name: impl Into<String>,
        embodiment: impl Into<String>,
        size_px: usize,
        frames: Vec<u8>,
        boxes: Vec<Vec<ObjectBox>>,
    ) -> Result<Self> {
        let name = name.into();
        let frame_bytes = size_px * size_px * 3;
        if size_px == 0 || frames.is_empty() || frames.len() % frame_bytes != 0 {
            return Err(VirlError::input(format!(
                "video {name}: {} bytes is not a whole number of {size_px} x {size_px} x 3 frames",
                frames.len()
            )));
        }
        let t = frames.len() / frame_bytes;
        if boxes.len() != t {
            return Err(VirlError::input(format!("video {name}: {t} frames but {} box lists", boxes.len())));
        }
        if let Some(k) = boxes.iter().position(Vec::is_empty) {
            return Err(VirlError::input(format!("video {name}: frame {k} has no object boxes")));
        }
        let debris = boxes[0].iter().filter(|b| b.class == crate::ObjectClass::Debris).count();
        Ok(Self {
            name,
            embodiment: embodiment.into(),
            debris,
            size_px,
            source_size_px: size_px,
            frames,
            boxes,
            eval_scores: None,
        })
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.boxes.len()
    }

    /// Whether the video has no frames (never, once built).
    pub fn is_empty(&self) -> bool {
        self.boxes.is_empty()
    }

    /// Frame `k`, `u8 (size, size, 3)`.
    pub fn frame(&self, k: usize) -> &[u8] {
        let n = self.size_px * self.size_px * 3;
        &self.frames[k * n..(k + 1) * n]
    }
}

#[cfg(feature = "envs")]
pub use loader::{load_videos, VideoFilter};

#[cfg(feature = "envs")]
mod loader {
    use super::TrainVideo;
    use crate::demo_dataset::read_video;
    use crate::error::{Result, VirlError};
    use crate::frame_resize::{resize_area, resize_boxes};
    use crate::object_box::ObjectBox;
    use rayon::prelude::*;
    use std::path::{Path, PathBuf};

    /// Which videos of a dataset to load.
    #[derive(Debug, Clone, Default, PartialEq)]
    pub struct VideoFilter {
        /// `train` or `valid` (the folder under the dataset root).
        pub split: String,
        /// Embodiment folders to keep (names compared ignoring case, `-` and `_`); empty: all.
        pub embodiments: Vec<String>,
        /// Debris counts to keep; empty: all.
        pub debris: Vec<usize>,
        /// Keep at most this many videos per embodiment (in name order); `None`: all.
        pub max_per_embodiment: Option<usize>,
    }

    fn sorted_dirs(dir: &Path) -> Result<Vec<PathBuf>> {
        let mut out: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(|e| VirlError::Dataset(format!("{}: {e}", dir.display())))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_dir() && !p.file_name().is_some_and(|n| n.to_string_lossy().starts_with('.')))
            .collect();
        out.sort();
        Ok(out)
    }

    /// Boxes of a frames-only video from the pixel detector, falling back to the previous
    /// frame's boxes where detection fails (paper A.7).
    fn detect_boxes(name: &str, frames: &[u8], h: usize, w: usize) -> Result<Vec<Vec<ObjectBox>>> {
        let tracked = crate::TrackingDetector::default().detect_video(frames, h, w)?;
        tracked
            .into_iter()
            .enumerate()
            .map(|(k, t)| {
                if t.boxes.is_empty() {
                    Err(VirlError::Dataset(format!(
                        "{name}: no annotations.json and the pixel detector finds no object in frame {k} ({:?})",
                        t.status
                    )))
                } else {
                    Ok(t.boxes)
                }
            })
            .collect()
    }

    /// Loads the videos of `root/{split}/{embodiment}/{video}` that pass `filter`, resized to
    /// `size_px`, in name order, reading folders in parallel. An empty selection is an error that
    /// names what was looked for.
    pub fn load_videos(root: &Path, filter: &VideoFilter, size_px: usize) -> Result<Vec<TrainVideo>> {
        let split_dir = root.join(&filter.split);
        if !split_dir.is_dir() {
            return Err(VirlError::Dataset(format!(
                "{}: no {:?} split (expected {{split}}/{{embodiment}}/{{video}}/*.png)",
                root.display(),
                filter.split
            )));
        }
        let wanted: Vec<String> = filter.embodiments.iter().map(|e| super::name_key(e)).collect();
        let mut jobs = Vec::new();
        let mut seen = Vec::new();
        for emb_dir in sorted_dirs(&split_dir)? {
            let emb = emb_dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            seen.push(emb.clone());
            if !wanted.is_empty() && !wanted.contains(&super::name_key(&emb)) {
                continue;
            }
            for video_dir in sorted_dirs(&emb_dir)? {
                jobs.push((emb.clone(), video_dir));
            }
        }
        let loaded: Vec<Option<TrainVideo>> = jobs
            .par_iter()
            .map(|(emb, dir)| -> Result<Option<TrainVideo>> {
                let video = read_video(dir)?;
                let name = format!(
                    "{}/{emb}/{}",
                    filter.split,
                    dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()
                );
                let debris = video.annotations.as_ref().map(|a| a.env_config.num_debris);
                if let (Some(d), false) = (debris, filter.debris.is_empty()) {
                    if !filter.debris.contains(&d) {
                        return Ok(None);
                    }
                }
                let [h, w] = [video.hw[0] as usize, video.hw[1] as usize];
                let t = video.num_frames;
                let boxes: Vec<Vec<ObjectBox>> = match &video.annotations {
                    Some(a) => a.objects.iter().map(|f| f.iter().map(crate::object_box).collect()).collect(),
                    None => detect_boxes(&name, &video.frames, h, w)?,
                };
                let n = h * w * 3;
                let mut frames = Vec::with_capacity(t * size_px * size_px * 3);
                let mut scaled = Vec::with_capacity(t);
                for (k, b) in boxes.iter().enumerate() {
                    frames.extend(resize_area(&video.frames[k * n..(k + 1) * n], h, w, size_px, size_px)?);
                    scaled.push(resize_boxes(b, h, w, size_px, size_px));
                }
                let mut v = TrainVideo::new(name, emb.clone(), size_px, frames, scaled)?;
                v.source_size_px = h;
                if let Some(a) = &video.annotations {
                    v.debris = a.env_config.num_debris;
                    v.eval_scores = Some(a.eval_scores.clone());
                }
                if !filter.debris.is_empty() && !filter.debris.contains(&v.debris) {
                    return Ok(None);
                }
                Ok(Some(v))
            })
            .collect::<Result<Vec<_>>>()?;
        let mut videos: Vec<TrainVideo> = Vec::new();
        for v in loaded.into_iter().flatten() {
            let count = videos.iter().filter(|x| x.embodiment == v.embodiment).count();
            if filter.max_per_embodiment.is_none_or(|m| count < m) {
                videos.push(v);
            }
        }
        if videos.is_empty() {
            return Err(VirlError::Dataset(format!(
                "{}: no videos match split {:?}, embodiments {:?}, debris {:?} (embodiments present: {})",
                root.display(),
                filter.split,
                filter.embodiments,
                filter.debris,
                seen.join(", ")
            )));
        }
        Ok(videos)
    }
}
