//! [`load_videos`] (feature `envs`): the videos of a demonstration dataset folder, in memory at
//! the encoder's input size.
//!
//! Frames are resized to the encoder's `image_size_px` once, at load time (area averaging), and
//! boxes scaled with them. Boxes come from `annotations.json` when the video has one; a
//! frames-only video gets them from the [`TrackingDetector`](crate::TrackingDetector) (X-MAGICAL
//! colours; the previous frame's boxes where detection fails).

use crate::data::demo_dataset::read_video;
use crate::data::frame_resize::{resize_area, resize_boxes};
use crate::data::ObjectBox;
use crate::data::TrainVideo;
use crate::error::{Result, VirlError};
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
    let wanted: Vec<String> = filter.embodiments.iter().map(|e| crate::data::name_key(e)).collect();
    let mut jobs = Vec::new();
    let mut seen = Vec::new();
    for emb_dir in sorted_dirs(&split_dir)? {
        let emb = emb_dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        seen.push(emb.clone());
        if !wanted.is_empty() && !wanted.contains(&crate::data::name_key(&emb)) {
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
