//! Derived facts about an environment: shapes, bounds, episode length, the state layout.
//!
//! Python reads this instead of restating any of it.

use crate::config::{EnvConfig, Variant};
use crate::embodiment::EmbodimentSpec;
use serde::{Deserialize, Serialize};

/// Shapes, bounds and lengths derived from an [`EnvConfig`].
///
/// The state vector (`state_dim` floats) is laid out as X-MAGICAL's, generalised to N debris:
///
/// | slice | content |
/// |---|---|
/// | `[0, 2)` | robot x, y (world units, arena is [-1.1, 1.1]^2, y up) |
/// | `[2, 2 + 2N)` | debris i x, y |
/// | `[2 + 2N, 4 + 2N)` | cos, sin of the robot angle (0 = facing +y, the goal) |
/// | `[4 + 2N, 4 + 3N)` | distance robot to debris i / 2.828 |
/// | `[4 + 3N, 4 + 4N)` | distance debris i to (x_i, 1) / 2.828 |
/// | gripper only: 1 | finger width in [0, 1] (1 = open) |
/// | same-shape only: N | 1 if debris i has the target shape, else 0 |
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EnvSpec {
    /// Action components (gripper 3, sticks 2).
    pub action_dim: usize,
    /// Lower action bound per component (all -1).
    pub action_low: Vec<f32>,
    /// Upper action bound per component (all 1).
    pub action_high: Vec<f32>,
    /// Length of the state vector.
    pub state_dim: usize,
    /// Steps before truncation.
    pub max_episode_steps: u32,
    /// Environment steps per simulated second.
    pub steps_per_second: u32,
    /// Physics sub-steps per environment step.
    pub substeps: u32,
    /// Number of debris.
    pub num_debris: usize,
    /// Objects in the ground-truth box list: agent, each debris, goal zone.
    pub num_objects: usize,
}

impl EnvSpec {
    /// The spec of a (validated) config.
    pub fn of(cfg: &EnvConfig) -> Self {
        let emb = EmbodimentSpec::of(cfg.embodiment);
        let n = cfg.num_debris;
        let mut state_dim = 4 + 4 * n;
        if emb.has_fingers {
            state_dim += 1;
        }
        if cfg.variant == Variant::SameShape {
            state_dim += n;
        }
        Self {
            action_dim: emb.action_dim,
            action_low: vec![-1.0; emb.action_dim],
            action_high: vec![1.0; emb.action_dim],
            state_dim,
            max_episode_steps: cfg.max_episode_steps.unwrap_or(emb.default_episode_steps),
            steps_per_second: crate::world::STEPS_PER_SECOND,
            substeps: crate::world::SUBSTEPS,
            num_debris: n,
            num_objects: n + 2,
        }
    }
}
