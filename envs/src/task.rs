//! The Sweep-to-Goal task: which debris count, when a debris is in the goal, score and reward.
//!
//! - In the goal: the debris' whole axis-aligned bounding box lies inside [`GOAL_XYXY`]
//!   (X-MAGICAL's rule; in practice its lowest point at y >= 0.76).
//! - `eval_score` (standard variants): the fraction of debris in the goal.
//! - `eval_score` (same-shape variant): `max(0, (targets in goal - others in goal) / k)`, so only
//!   the k target-shape debris in the goal and nothing else scores 1.
//! - Dense reward: `-(1/N) * sum_i d_i`, with `d_i = 0` for a target debris in the goal and
//!   `max(0, 1 - y_i)` otherwise (X-MAGICAL's distance to the line y = 1); a non-target debris
//!   (same-shape variant) has `d_i = 1` when it is in the goal and 0 otherwise.
//! - Sparse reward: the current `eval_score`.

use crate::config::RewardKind;
use crate::world::{World, GOAL_XYXY};

/// Whether a world-frame AABB `[x0, y0, x1, y1]` lies entirely inside the goal zone.
pub fn aabb_in_goal(aabb: [f32; 4]) -> bool {
    aabb[0] >= GOAL_XYXY[0] && aabb[1] >= GOAL_XYXY[1] && aabb[2] <= GOAL_XYXY[2] && aabb[3] <= GOAL_XYXY[3]
}

/// The task's view of the world at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TaskEval {
    /// The score in [0, 1].
    pub eval_score: f32,
    /// The environment reward.
    pub reward: f32,
}

/// Scores the world. `is_target[i]` says whether debris `i` should reach the goal; `k` is how many do.
pub fn evaluate(world: &World, is_target: &[bool], k: usize, reward: RewardKind) -> TaskEval {
    let n = world.num_debris();
    let (mut hits, mut wrong, mut dist) = (0usize, 0usize, 0.0f32);
    for (i, &target) in is_target.iter().enumerate().take(n) {
        let inside = aabb_in_goal(world.debris_aabb(i));
        match (target, inside) {
            (true, true) => hits += 1,
            (true, false) => dist += (1.0 - world.debris_pose(i).xy[1]).max(0.0),
            (false, true) => {
                wrong += 1;
                dist += 1.0;
            }
            (false, false) => {}
        }
    }
    let eval_score = ((hits as f32 - wrong as f32) / k as f32).max(0.0);
    let reward = match reward {
        RewardKind::Dense => -dist / n as f32,
        RewardKind::Sparse => eval_score,
    };
    TaskEval { eval_score, reward }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn goal_containment_is_the_whole_box() {
        assert!(aabb_in_goal([-0.1, 0.77, 0.1, 0.98]));
        assert!(!aabb_in_goal([-0.1, 0.75, 0.1, 0.96]));
        assert!(aabb_in_goal([-1.1, 0.76, -0.9, 1.1]));
    }
}

#[cfg(test)]
mod score_tests {
    use super::*;
    use crate::config::{Colour, DebrisShape, Embodiment};
    use crate::embodiment::EmbodimentSpec;
    use crate::layout::{DebrisInit, EpisodeInit};

    fn world_with(debris: &[([f32; 2], bool)]) -> (World, Vec<bool>) {
        let init = EpisodeInit {
            debris: debris
                .iter()
                .map(|&(xy, is_target)| DebrisInit { xy, shape: DebrisShape::Square, colour: Colour::Red, is_target })
                .collect(),
            goal_colour: Colour::Red,
        };
        (World::new(EmbodimentSpec::of(Embodiment::ShortStick), &init), debris.iter().map(|d| d.1).collect())
    }

    #[test]
    fn standard_score_and_dense_reward_by_hand() {
        // One square fully inside (centre 0.9, bottom 0.794), one straddling (bottom 0.694), one at 0.
        let (w, t) = world_with(&[([-0.5, 0.9], true), ([0.0, 0.8], true), ([0.5, 0.0], true)]);
        let e = evaluate(&w, &t, 3, RewardKind::Dense);
        assert!((e.eval_score - 1.0 / 3.0).abs() < 1e-6);
        // d = 0 (in goal) + (1 - 0.8) + (1 - 0) over 3.
        assert!((e.reward + (0.2 + 1.0) / 3.0).abs() < 1e-5, "{}", e.reward);
        assert_eq!(evaluate(&w, &t, 3, RewardKind::Sparse).reward, e.eval_score);
    }

    #[test]
    fn same_shape_score_counts_wrong_debris_against() {
        // Targets: two; one target in the goal and one non-target in the goal: (1 - 1) / 2 = 0.
        let (w, t) = world_with(&[([-0.5, 0.9], true), ([0.0, 0.0], true), ([0.5, 0.9], false)]);
        let e = evaluate(&w, &t, 2, RewardKind::Dense);
        assert_eq!(e.eval_score, 0.0);
        assert!((e.reward + (1.0 + 1.0) / 3.0).abs() < 1e-5, "{}", e.reward);
        // Both targets in, the other out: success.
        let (w, t) = world_with(&[([-0.5, 0.9], true), ([0.0, 0.9], true), ([0.5, 0.0], false)]);
        let e = evaluate(&w, &t, 2, RewardKind::Dense);
        assert_eq!(e.eval_score, 1.0);
        assert_eq!(e.reward, 0.0);
    }
}
