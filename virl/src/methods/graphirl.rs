//! GraphIRL: [`GraphIrlConfig`] and its [`Model`], an interaction network over the objects' boxes.
//!
//! Featurizer: [`BoxGraph`] (agent first, then the debris, box coordinates as node features).
//! Encoder: [`InteractionNetwork`] (self, relation and affector MLPs, mean over nodes).
//! Objective: TCC on uniformly sampled frames (`../shared/reference/baselines.md`).
//!
//! The reference hard-codes 4 nodes, so it cannot take another object count: with
//! `node_count: Some(n)` (method `graphirl`, fixed to the training videos' count by
//! [`MethodConfig::fit_to_videos`]) a frame with another count is
//! [`VirlError::NotApplicable`](crate::VirlError::NotApplicable), the paper's "n/a" for
//! extrapolation. `node_count: None` (method `graphirl-any`) is the same network summed over any
//! number of nodes: what GraphIRL would do if it could extrapolate.
//!
//! | preset | embedding | frames per video |
//! |---|---|---|
//! | `paper` | 32 (the release's smoke test; the paper does not give it) | 40 |
//! | `small` | 32 | 8 |
//! | `tiny` | 8 | 4 |

use candle_core::{Device, Tensor};
use candle_nn::VarBuilder;
use serde::{Deserialize, Serialize};

use crate::error::{Result, VirlError};
use crate::featurize::{BoxGraph, MissedDetections};
use crate::methods::{Encoded, FrameRef, MethodConfig, Model};
use crate::nn::{InteractionNetwork, InteractionNetworkConfig};
use crate::objectives::ObjectiveConfig;

/// GraphIRL's network and objective.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GraphIrlConfig {
    /// Side of the frames the boxes are measured in (boxes are divided by it).
    pub image_size_px: usize,
    /// The interaction network.
    pub network: InteractionNetworkConfig,
    /// Agent + debris nodes of every frame (`None`: any number, the count-agnostic variant).
    pub node_count: Option<usize>,
    /// The pretraining objective.
    pub objective: ObjectiveConfig,
}

impl GraphIrlConfig {
    /// Checks the parts.
    pub fn validate(&self) -> Result<()> {
        if self.image_size_px == 0 {
            return Err(VirlError::config("image_size_px must be positive"));
        }
        self.network.validate()?;
        if self.network.node_dim != 4 {
            return Err(VirlError::config("GraphIRL's nodes are boxes: node_dim must be 4"));
        }
        if self.node_count == Some(0) {
            return Err(VirlError::config("node_count must be positive (or null: any count)"));
        }
        self.objective.validate_for("GraphIRL", false)
    }
}

/// The GraphIRL network.
#[derive(Debug, Clone)]
pub struct GraphIrlModel {
    config: MethodConfig,
    network: InteractionNetwork,
    image_size_px: usize,
    node_count: Option<usize>,
    device: Device,
}

impl GraphIrlModel {
    /// Builds the network of `cfg` over `vb` (`encoder.*`).
    pub fn new(cfg: &GraphIrlConfig, vb: VarBuilder) -> Result<Self> {
        cfg.validate()?;
        Ok(Self {
            config: MethodConfig::Graphirl(cfg.clone()),
            network: InteractionNetwork::new(&cfg.network, vb.pp("encoder"))?,
            image_size_px: cfg.image_size_px,
            node_count: cfg.node_count,
            device: vb.device().clone(),
        })
    }
}

impl Model for GraphIrlModel {
    fn config(&self) -> &MethodConfig {
        &self.config
    }

    fn embed(&self, frames: &[FrameRef<'_>], missed: &mut MissedDetections) -> Result<Tensor> {
        let g = BoxGraph::new(frames, self.image_size_px, self.node_count, missed, &self.device)?;
        self.network.forward(&g.nodes, &g.node_mask)
    }

    fn encode(&self, frames: &[FrameRef<'_>], missed: &mut MissedDetections) -> Result<Encoded> {
        Ok(Encoded { embeddings: self.embed(frames, missed)?, reconstruction: None })
    }
}
