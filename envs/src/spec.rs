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

impl EnvSpec {
    /// Lower and upper bound of every state component (`state_dim` each), from the layout
    /// above: positions lie in the arena, cos/sin in [-1, 1], normalised distances in
    /// [0, arena diagonal / 2.828], finger width and target flags in [0, 1].
    pub fn state_bounds(&self) -> (Vec<f32>, Vec<f32>) {
        use crate::observation::DIST_NORM;
        use crate::world::ARENA_HALF;
        let n = self.num_debris;
        let max_dist = 2.0 * std::f32::consts::SQRT_2 * ARENA_HALF / DIST_NORM;
        let (mut low, mut high) = (vec![0.0; self.state_dim], vec![1.0; self.state_dim]);
        low[..2 + 2 * n].fill(-ARENA_HALF);
        high[..2 + 2 * n].fill(ARENA_HALF);
        low[2 + 2 * n..4 + 2 * n].fill(-1.0);
        high[4 + 2 * n..4 + 4 * n].fill(max_dist);
        (low, high)
    }
}

#[cfg(test)]
mod state_bounds_tests {
    use crate::{Embodiment, EnvConfig, SweepToGoalEnv};

    #[test]
    fn random_rollouts_stay_within_state_bounds() {
        for emb in Embodiment::ALL {
            let mut env = SweepToGoalEnv::new(EnvConfig::new(*emb, 4)).unwrap();
            let (low, high) = env.spec().state_bounds();
            let mut x = 0.37f32;
            for step in 0..env.spec().max_episode_steps {
                x = (x * 997.0 + 0.123).fract();
                let a = [2.0 * x - 1.0, if step % 20 < 10 { 1.0 } else { -1.0 }, x];
                env.step(&a[..env.spec().action_dim]).unwrap();
                for (i, v) in env.state().iter().enumerate() {
                    assert!(low[i] <= *v && *v <= high[i], "{emb:?} component {i} = {v}");
                }
            }
        }
    }
}
