//! One Sweep-to-Goal environment: reset, step, observe, render, boxes.

use crate::boxes::{self, ObjectBox};
use crate::config::{EnvConfig, Variant};
use crate::embodiment::{self, EmbodimentSpec};
use crate::error::{EnvError, Result};
use crate::layout::{self, EpisodeInit};
use crate::observation;
use crate::render::Renderer;
use crate::spec::EnvSpec;
use crate::task::{self, TaskEval};
use crate::world::{Command, Pose2, World};
use crate::EnvRng;

/// What one step returns.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutcome {
    /// The environment reward of the state after the step.
    pub reward: f32,
    /// The score after the step (see [`crate::EnvConfig`] and the `task` docs).
    pub eval_score: f32,
    /// The episode reached its time limit. Episodes never terminate otherwise.
    pub truncated: bool,
}

/// A single environment. Deterministic: the same config, reset seed and actions give
/// bit-identical states and frames.
pub struct SweepToGoalEnv {
    cfg: EnvConfig,
    spec: EnvSpec,
    emb: EmbodimentSpec,
    rng: EnvRng,
    init: EpisodeInit,
    is_target: Vec<bool>,
    world: World,
    eval: TaskEval,
    steps: u32,
    renderer: Option<Renderer>,
}

impl std::fmt::Debug for SweepToGoalEnv {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SweepToGoalEnv").field("cfg", &self.cfg).field("steps", &self.steps).finish()
    }
}

/// Clips an action and turns it into a servo command (see [`crate::embodiment`]).
fn command(action: &[f32], has_fingers: bool) -> Command {
    let a = |i: usize| action.get(i).copied().unwrap_or(0.0).clamp(-1.0, 1.0);
    Command {
        speed: a(0).clamp(-embodiment::MAX_SPEED, embodiment::MAX_SPEED),
        yaw_rate: (embodiment::TURN_GAIN * a(1)).clamp(-embodiment::MAX_YAW_RATE, embodiment::MAX_YAW_RATE),
        finger_target_rad: if has_fingers {
            (embodiment::FINGER_OPEN_RAD - a(2)).clamp(0.0, embodiment::FINGER_OPEN_RAD)
        } else {
            embodiment::FINGER_OPEN_RAD
        },
    }
}

impl SweepToGoalEnv {
    /// Builds an environment and resets it with seed 0.
    pub fn new(cfg: EnvConfig) -> Result<Self> {
        cfg.validate()?;
        let spec = EnvSpec::of(&cfg);
        let emb = EmbodimentSpec::of(cfg.embodiment);
        let mut rng = EnvRng::seed(0);
        let init = layout::sample(&cfg, &mut rng);
        let world = World::new(emb, &init);
        let mut env = Self {
            is_target: init.debris.iter().map(|d| d.is_target).collect(),
            cfg,
            spec,
            emb,
            rng,
            init,
            world,
            eval: TaskEval { eval_score: 0.0, reward: 0.0 },
            steps: 0,
            renderer: None,
        };
        env.eval = env.evaluate();
        Ok(env)
    }

    fn evaluate(&self) -> TaskEval {
        task::evaluate(&self.world, &self.is_target, self.cfg.counted_debris(), self.cfg.reward)
    }

    /// Starts a new episode. With a seed, the random stream restarts from it; without, it goes on.
    pub fn reset(&mut self, seed: Option<u64>) {
        if let Some(s) = seed {
            self.rng = EnvRng::seed(s);
        }
        self.init = layout::sample(&self.cfg, &mut self.rng);
        self.is_target.clear();
        self.is_target.extend(self.init.debris.iter().map(|d| d.is_target));
        self.world = World::new(self.emb, &self.init);
        self.steps = 0;
        self.eval = self.evaluate();
    }

    /// Checks an action's length and values without stepping.
    pub fn check_action(&self, action: &[f32]) -> Result<()> {
        if action.len() != self.spec.action_dim {
            return Err(EnvError::ActionLength {
                expected: self.spec.action_dim,
                got: action.len(),
                embodiment: self.cfg.embodiment.name(),
            });
        }
        if let Some((index, &value)) = action.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(EnvError::NonFiniteAction { index, value });
        }
        Ok(())
    }

    /// Advances one step. Actions are clipped to [-1, 1]; a wrong length or a non-finite value is
    /// an error and leaves the environment unchanged, as does stepping a finished episode.
    pub fn step(&mut self, action: &[f32]) -> Result<StepOutcome> {
        self.check_action(action)?;
        if self.is_over() {
            return Err(EnvError::EpisodeOver { steps: self.steps });
        }
        self.world.step(command(action, self.emb.has_fingers));
        self.steps += 1;
        self.eval = self.evaluate();
        Ok(StepOutcome { reward: self.eval.reward, eval_score: self.eval.eval_score, truncated: self.is_over() })
    }

    /// Whether the episode reached its time limit.
    pub fn is_over(&self) -> bool {
        self.steps >= self.spec.max_episode_steps
    }

    /// Writes the state vector into `out` (length `spec().state_dim`).
    pub fn state_into(&self, out: &mut [f32]) -> Result<()> {
        if out.len() != self.spec.state_dim {
            return Err(EnvError::BufferSize { what: "state", expected: self.spec.state_dim, got: out.len() });
        }
        let targets = (self.cfg.variant == Variant::SameShape).then_some(self.is_target.as_slice());
        observation::write_state(&self.world, self.emb.has_fingers, targets, out);
        Ok(())
    }

    /// The state vector.
    pub fn state(&self) -> Vec<f32> {
        let mut v = vec![0.0; self.spec.state_dim];
        // The buffer has the right length by construction.
        let _ = self.state_into(&mut v);
        v
    }

    /// Renders the current frame into `out_rgb` (`size * size * 3` bytes).
    pub fn render_into(&mut self, size: u32, out_rgb: &mut [u8]) -> Result<()> {
        if self.renderer.as_ref().map(Renderer::size) != Some(size) {
            self.renderer = Some(Renderer::new(size)?);
        }
        match self.renderer.as_mut() {
            Some(r) => r.render_into(&self.world, &self.init, &self.emb, out_rgb),
            None => Err(EnvError::FrameSize(size)),
        }
    }

    /// The current frame as a new buffer.
    pub fn render(&mut self, size: u32) -> Result<Vec<u8>> {
        let mut v = vec![0u8; (size as usize).pow(2) * 3];
        self.render_into(size, &mut v)?;
        Ok(v)
    }

    /// Ground-truth boxes of every object in a `size x size` frame, into `out`.
    pub fn object_boxes_into(&self, size: u32, out: &mut Vec<ObjectBox>) {
        boxes::write_boxes(&self.world, &self.init, size, out);
    }

    /// Ground-truth boxes of every object in a `size x size` frame.
    pub fn object_boxes(&self, size: u32) -> Vec<ObjectBox> {
        let mut v = Vec::with_capacity(self.spec.num_objects);
        self.object_boxes_into(size, &mut v);
        v
    }

    /// The current score.
    pub fn eval_score(&self) -> f32 {
        self.eval.eval_score
    }

    /// Whether the score is 1.
    pub fn is_success(&self) -> bool {
        self.eval.eval_score >= 1.0
    }

    /// The environment reward of the current state.
    pub fn reward(&self) -> f32 {
        self.eval.reward
    }

    /// Steps taken in this episode.
    pub fn steps(&self) -> u32 {
        self.steps
    }

    /// The config.
    pub fn config(&self) -> &EnvConfig {
        &self.cfg
    }

    /// Shapes, bounds and lengths.
    pub fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    /// The embodiment's geometry and gains.
    pub fn embodiment(&self) -> &EmbodimentSpec {
        &self.emb
    }

    /// This episode's initial conditions (shapes, colours, targets).
    pub fn episode(&self) -> &EpisodeInit {
        &self.init
    }

    /// The robot's pose.
    pub fn robot_pose(&self) -> Pose2 {
        self.world.robot_pose()
    }

    /// The robot's linear speed (world units / s).
    pub fn robot_speed(&self) -> f32 {
        self.world.robot_speed()
    }

    /// Debris `i`'s pose.
    pub fn debris_pose(&self, i: usize) -> Pose2 {
        self.world.debris_pose(i)
    }

    /// Whether debris `i` lies entirely in the goal zone.
    pub fn debris_in_goal(&self, i: usize) -> bool {
        task::aabb_in_goal(self.world.debris_aabb(i))
    }

    /// Finger width as in the state vector (1 open, 0 closed); 1 for sticks.
    pub fn finger_width(&self) -> f32 {
        (2.0 * self.world.finger_opening_rad().to_degrees() / 45.0).clamp(0.0, 1.0)
    }

    /// Whether every body's position and velocity is finite.
    pub fn is_finite(&self) -> bool {
        self.world.is_finite()
    }
}
