//! Reward-learning methods behind one seam: a [`MethodConfig`] builds a [`Model`] (featurizer +
//! encoder + optional decoder) whose [`crate::Objective`] the trainer optimises.

mod frame_method;
mod graphirl;
mod lifs;
mod method_config;
mod model;
mod node_feature_cache;
mod virl;
mod virl_encoder;

pub use frame_method::{FrameMethodConfig, FrameModel};
pub use graphirl::{GraphIrlConfig, GraphIrlModel};
pub use lifs::{LifsMethodConfig, LifsModel};
pub use method_config::{MethodConfig, MethodName, Preset};
pub use model::{Encoded, FrameRef, Model};
pub use node_feature_cache::NodeFeatureCache;
pub use virl::{VirlConfig, VirlModel};
pub use virl_encoder::VirlEncoder;
