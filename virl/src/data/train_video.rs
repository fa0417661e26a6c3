//! [`TrainVideo`]: one video in memory at the encoder's input size, with its boxes per frame
//! (`load_videos`, feature `envs`, reads them from a dataset folder).

use crate::data::ObjectBox;
use crate::error::{Result, VirlError};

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
        if size_px == 0 || frames.is_empty() || !frames.len().is_multiple_of(frame_bytes) {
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
