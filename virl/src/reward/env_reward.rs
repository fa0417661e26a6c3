//! [`EnvReward`] (feature `envs`): the learned reward of simulator frames, with the simulator's
//! ground-truth boxes, batched over environments.
//!
//! The frame is rendered *after* the step at [`RewardModel::render_size_px`] (the size of the
//! frames the goal was fitted on), boxes come from the simulator, and every environment's frame
//! goes through the encoder in one batch. Missed-detection injection (paper A.5) is optional.
//!
//! ```
//! use virl::{EnvReward, RewardModel};
//! use virl_envs::{Embodiment, EnvConfig, SweepToGoalEnv};
//! let mut reward = EnvReward::new(RewardModel::open("builtin:gripper")?);
//! let mut env = SweepToGoalEnv::new(EnvConfig::new(Embodiment::Gripper, 3)).unwrap();
//! env.reset(Some(0));
//! env.step(&[1.0, 0.0, 0.0]).unwrap();
//! let r = reward.rewards(std::slice::from_mut(&mut env))?;
//! assert!(r[0].is_finite() && r[0] < 0.5);
//! # Ok::<(), virl::VirlError>(())
//! ```

use virl_envs::SweepToGoalEnv;

use crate::data::{ObjectBox, ObjectClass};
use crate::error::{Result, VirlError};
use crate::reward::RewardModel;

/// A simulator box as the method's box.
pub fn object_box(b: &virl_envs::ObjectBox) -> ObjectBox {
    let class = match b.class {
        virl_envs::ObjectClass::Agent => ObjectClass::Agent,
        virl_envs::ObjectClass::Debris => ObjectClass::Debris,
        virl_envs::ObjectClass::Goal => ObjectClass::Goal,
    };
    ObjectBox { id: b.id, class, bbox_xyxy_px: b.bbox_xyxy_px }
}

/// A reward model with its render buffers.
#[derive(Debug)]
pub struct EnvReward {
    model: RewardModel,
    frames: Vec<u8>,
    boxes: Vec<Vec<ObjectBox>>,
    scratch: Vec<virl_envs::ObjectBox>,
}

impl EnvReward {
    /// Wraps a loaded reward model.
    pub fn new(model: RewardModel) -> Self {
        Self { model, frames: Vec::new(), boxes: Vec::new(), scratch: Vec::new() }
    }

    /// The reward model.
    pub fn model(&self) -> &RewardModel {
        &self.model
    }

    /// The reward model, mutably (to embed or score other frames).
    pub fn model_mut(&mut self) -> &mut RewardModel {
        &mut self.model
    }

    /// Missed-detection injection: each object's crop is zeroed with probability `p`.
    pub fn set_missed_detection(&mut self, p: f64, seed: u64) -> Result<()> {
        self.model.set_missed_detection(p, seed)
    }

    /// Side of the frames to render.
    pub fn render_size_px(&self) -> u32 {
        self.model.render_size_px() as u32
    }

    /// The learned reward of every environment's current frame.
    pub fn rewards(&mut self, envs: &mut [SweepToGoalEnv]) -> Result<Vec<f32>> {
        let size = self.render_size_px();
        let bytes = (size as usize) * (size as usize) * 3;
        self.frames.resize(envs.len() * bytes, 0);
        for (env, frame) in envs.iter_mut().zip(self.frames.chunks_exact_mut(bytes)) {
            env.render_into(size, frame).map_err(|e| VirlError::input(e.to_string()))?;
        }
        self.rewards_of_rendered(envs, None)
    }

    /// The learned reward of frames the caller already rendered at [`EnvReward::render_size_px`]
    /// (`u8 (n, size, size, 3)`, `n = envs.len()`); boxes are read from `envs`. With `None`, the
    /// frames of the last [`EnvReward::rewards`] call are used.
    pub fn rewards_of_rendered(&mut self, envs: &[SweepToGoalEnv], frames: Option<&[u8]>) -> Result<Vec<f32>> {
        let size = self.render_size_px();
        // keep each env's box list (and its allocation) from step to step
        self.boxes.resize_with(envs.len(), Vec::new);
        for (env, boxes) in envs.iter().zip(&mut self.boxes) {
            env.object_boxes_into(size, &mut self.scratch);
            boxes.clear();
            boxes.extend(self.scratch.iter().map(object_box));
        }
        let s = size as usize;
        let frames = frames.unwrap_or(&self.frames);
        self.model.rewards(frames, s, s, &self.boxes)
    }
}
