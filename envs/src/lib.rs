//! # virl-envs
//!
//! Sweep-to-Goal, an X-MAGICAL-style top-down manipulation environment in Rust: rapier2d
//! physics, tiny-skia rendering, four embodiments (gripper, short, medium and long stick), any
//! number of debris, shape and colour shifts, a same-shape sorting variant, ground-truth object
//! boxes and scripted experts. It is the simulator under `virl` (Visual-Graph Inverse RL).
//!
//! ```
//! use virl_envs::{EnvConfig, Embodiment, SweepToGoalEnv};
//!
//! let cfg = EnvConfig::new(Embodiment::Gripper, 3);
//! let mut env = SweepToGoalEnv::new(cfg).unwrap();
//! env.reset(Some(0));
//! let mut frame = vec![0u8; 112 * 112 * 3];
//! for _ in 0..env.spec().max_episode_steps {
//!     let out = env.step(&[1.0, 0.0, 0.0]).unwrap();
//!     env.render_into(112, &mut frame).unwrap();
//!     if out.truncated { break; }
//! }
//! println!("score {}", env.eval_score());
//! ```

mod boxes;
mod colour;
mod config;
mod embodiment;
mod env;
mod error;
mod experts;
mod layout;
mod observation;
mod render;
mod shape;
mod spec;
mod task;
mod vec_env;
mod world;

pub use boxes::{ObjectBox, ObjectClass};
pub use colour::{debris as colour_of_debris, goal as colour_of_goal, Rgb};
pub use config::{Colour, DebrisShape, Embodiment, EnvConfig, Layout, RewardKind, Variant, MAX_DEBRIS};
pub use embodiment::EmbodimentSpec;
pub use env::{StepOutcome, SweepToGoalEnv};
pub use error::{EnvError, Result};
pub use experts::{Expert, ExpertConfig};
pub use layout::{DebrisInit, EpisodeInit};
pub use render::Renderer;
pub use spec::EnvSpec;
pub use vec_env::{AutoReset, VecEnv, VecStepBuffers};
/// The simulator's random stream: the workspace's portable PCG-64 ([`virl_rng::SeededRng`]).
pub use virl_rng::SeededRng as EnvRng;
pub use world::{Pose2, ARENA_HALF, DT, GOAL_XYXY, STEPS_PER_SECOND, SUBSTEPS};
