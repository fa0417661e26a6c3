//! [`MethodConfig`]: which method a model is and its architecture, the tag every file records.
//!
//! | method | sees | encoder | objective (sampler) |
//! |---|---|---|---|
//! | `virl` | one masked frame per object, centre distances | shared ResNet + graph transformer, mean pool | TCC + reconstruction (uniform) |
//! | `virl-no-agent` | the same without the agent's node (ours, not in the paper) | the same | the same |
//! | `xirl` | the whole frame | ResNet + linear head | TCC (uniform) |
//! | `tcn` | the whole frame | ResNet + linear head | TCN's time-contrastive loss (window) |
//! | `lifs` | the whole frame | ResNet + linear head, U-Net decoder on its stages | same-time loss + reconstruction (strided) |
//! | `graphirl` | the boxes of agent and debris, fixed count | interaction network, mean pool | TCC (uniform) |
//! | `graphirl-any` | the same, any count (not in the reference) | the same | TCC (uniform) |
//!
//! GraphIRL's two names are one config: `node_count` fixed (`graphirl`) or absent (`graphirl-any`);
//! so are VIRL's: `agent_node` true (`virl`) or false (`virl-no-agent`).
//! A config serialises as `{"method": "virl", "config": {...}}`; presets are
//! [`MethodConfig::preset`] (`paper`: the reference sizes, `small`: a 2-core CPU, `tiny`: tests).
//!
//! ```
//! use virl::{MethodConfig, MethodName, Preset};
//! let cfg = MethodConfig::preset(MethodName::Xirl, Preset::Small);
//! let json = serde_json::to_string(&cfg).unwrap();
//! assert!(json.starts_with(r#"{"method":"xirl","config":"#));
//! assert_eq!(serde_json::from_str::<MethodConfig>(&json).unwrap(), cfg);
//! assert_eq!(cfg.embedding_dim(), 32);
//! ```

use candle_nn::VarBuilder;
use serde::{Deserialize, Serialize};

use crate::data::TrainVideo;
use crate::error::{Result, VirlError};
use crate::methods::{
    FrameMethodConfig, FrameModel, GraphIrlConfig, GraphIrlModel, LifsMethodConfig, LifsModel, Model, VirlConfig,
    VirlModel,
};
use crate::nn::{InteractionNetworkConfig, UNetDecoderConfig};
use crate::objectives::{AlignmentLoss, ClipSampler, LifsConfig, ObjectiveConfig, SamplerKind, TccConfig, TcnConfig};

/// A method's name, as the command line and every file spell it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[cfg_attr(feature = "envs", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum MethodName {
    /// Visual-graph IRL (this crate's method).
    Virl,
    /// VIRL whose graph is the debris and the goal only (the agent is no node): a reward that
    /// cannot follow the robot.
    VirlNoAgent,
    /// XIRL: TCC on whole frames.
    Xirl,
    /// Time-contrastive networks (single view).
    Tcn,
    /// LIFS: same-time contrastive loss + reconstruction.
    Lifs,
    /// GraphIRL: an interaction network on the boxes, with the reference's fixed object count.
    Graphirl,
    /// GraphIRL summed over any number of objects (so it can be asked to extrapolate).
    GraphirlAny,
}

impl MethodName {
    /// Every method, in table order.
    pub const ALL: [MethodName; 7] =
        [Self::Virl, Self::VirlNoAgent, Self::Xirl, Self::Tcn, Self::Lifs, Self::Graphirl, Self::GraphirlAny];

    /// The lower-case name (`virl`, `xirl`, ...).
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Virl => "virl",
            Self::VirlNoAgent => "virl-no-agent",
            Self::Xirl => "xirl",
            Self::Tcn => "tcn",
            Self::Lifs => "lifs",
            Self::Graphirl => "graphirl",
            Self::GraphirlAny => "graphirl-any",
        }
    }

    /// Whether an encoder of this method serves where `asked` is required: its own name, and
    /// either VIRL graph where `virl` is asked (`reward="virl"`).
    pub fn serves_as(self, asked: MethodName) -> bool {
        self == asked || (asked == Self::Virl && self == Self::VirlNoAgent)
    }
}

impl std::fmt::Display for MethodName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for MethodName {
    type Err = VirlError;
    fn from_str(s: &str) -> Result<Self> {
        Self::ALL.into_iter().find(|m| m.as_str() == s).ok_or_else(|| VirlError::UnknownPreset {
            name: s.to_string(),
            known: Self::ALL.map(Self::as_str).join(", "),
        })
    }
}

/// A size preset of every method.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "envs", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum Preset {
    /// The reference sizes (ResNet-18 at 112 px, the references' frame counts).
    Paper,
    /// Narrow networks at 64 px: pretraining fits a 2-core CPU.
    Small,
    /// Toy sizes for tests.
    Tiny,
}

impl Preset {
    /// Every preset.
    pub const ALL: [Preset; 3] = [Self::Paper, Self::Small, Self::Tiny];

    /// The lower-case name.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Paper => "paper",
            Self::Small => "small",
            Self::Tiny => "tiny",
        }
    }
}

impl std::str::FromStr for Preset {
    type Err = VirlError;
    fn from_str(s: &str) -> Result<Self> {
        Self::ALL.into_iter().find(|p| p.as_str() == s).ok_or_else(|| VirlError::UnknownPreset {
            name: s.to_string(),
            known: Self::ALL.map(Self::as_str).join(", "),
        })
    }
}

/// A method and its architecture: what a checkpoint is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "method", content = "config", rename_all = "snake_case")]
pub enum MethodConfig {
    /// VIRL (method `virl` with the agent's node, `virl-no-agent` without).
    Virl(VirlConfig),
    /// XIRL.
    Xirl(FrameMethodConfig),
    /// TCN.
    Tcn(FrameMethodConfig),
    /// LIFS.
    Lifs(LifsMethodConfig),
    /// GraphIRL (method `graphirl` with a fixed `node_count`, `graphirl-any` without).
    Graphirl(GraphIrlConfig),
}

/// The frames of a preset's clips: the reference's 40 (`paper`) or fewer on a CPU.
fn frames_per_video(preset: Preset) -> usize {
    match preset {
        Preset::Paper => 40,
        Preset::Small => 8,
        Preset::Tiny => 4,
    }
}

fn objective(kind: SamplerKind, frames_per_video: usize, alignment: AlignmentLoss, rec: f64) -> ObjectiveConfig {
    ObjectiveConfig { sampler: ClipSampler { kind, frames_per_video }, alignment, reconstruction_weight: rec }
}

impl MethodConfig {
    /// The preset of a method.
    pub fn preset(method: MethodName, preset: Preset) -> Self {
        match method {
            MethodName::Virl => Self::Virl(VirlConfig::preset(preset)),
            MethodName::VirlNoAgent => Self::Virl(VirlConfig { agent_node: false, ..VirlConfig::preset(preset) }),
            MethodName::Xirl => {
                let (image_size_px, resnet) = FrameMethodConfig::preset_network(preset);
                let tcc = AlignmentLoss::Tcc(TccConfig::default());
                let objective = objective(SamplerKind::Uniform, frames_per_video(preset), tcc, 0.0);
                Self::Xirl(FrameMethodConfig { image_size_px, resnet, objective })
            }
            MethodName::Tcn => {
                let (image_size_px, resnet) = FrameMethodConfig::preset_network(preset);
                // a window must leave every anchor a negative beyond neg_radius 4: at least 10 frames
                let frames = match preset {
                    Preset::Paper => 40,
                    Preset::Small => 12,
                    Preset::Tiny => 10,
                };
                let objective = objective(SamplerKind::Window, frames, AlignmentLoss::Tcn(TcnConfig::default()), 0.0);
                Self::Tcn(FrameMethodConfig { image_size_px, resnet, objective })
            }
            MethodName::Lifs => {
                let (image_size_px, resnet) = FrameMethodConfig::preset_network(preset);
                let frames = if preset == Preset::Paper { 15 } else { frames_per_video(preset) };
                let lifs = AlignmentLoss::Lifs(LifsConfig::default());
                let objective = objective(SamplerKind::Strided, frames, lifs, 1.0);
                let decoder = UNetDecoderConfig::for_resnet(&resnet);
                Self::Lifs(LifsMethodConfig { image_size_px, resnet, decoder, objective })
            }
            MethodName::Graphirl | MethodName::GraphirlAny => {
                let (image_size_px, _) = FrameMethodConfig::preset_network(preset);
                let embedding_dim = if preset == Preset::Tiny { 8 } else { 32 };
                let tcc = AlignmentLoss::Tcc(TccConfig::default());
                Self::Graphirl(GraphIrlConfig {
                    image_size_px,
                    network: InteractionNetworkConfig { node_dim: 4, embedding_dim },
                    node_count: (method == MethodName::Graphirl).then_some(4),
                    objective: objective(SamplerKind::Uniform, frames_per_video(preset), tcc, 0.0),
                })
            }
        }
    }

    /// The method's name.
    pub fn name(&self) -> MethodName {
        match self {
            Self::Virl(c) if c.agent_node => MethodName::Virl,
            Self::Virl(_) => MethodName::VirlNoAgent,
            Self::Xirl(_) => MethodName::Xirl,
            Self::Tcn(_) => MethodName::Tcn,
            Self::Lifs(_) => MethodName::Lifs,
            Self::Graphirl(c) if c.node_count.is_some() => MethodName::Graphirl,
            Self::Graphirl(_) => MethodName::GraphirlAny,
        }
    }

    /// Side of the square frames the model takes.
    pub fn image_size_px(&self) -> usize {
        match self {
            Self::Virl(c) => c.image_size_px,
            Self::Xirl(c) | Self::Tcn(c) => c.image_size_px,
            Self::Lifs(c) => c.image_size_px,
            Self::Graphirl(c) => c.image_size_px,
        }
    }

    /// Length of a frame embedding.
    pub fn embedding_dim(&self) -> usize {
        match self {
            Self::Virl(c) => c.graph.embedding_dim,
            Self::Xirl(c) | Self::Tcn(c) => c.resnet.feature_dim(),
            Self::Lifs(c) => c.resnet.feature_dim(),
            Self::Graphirl(c) => c.network.embedding_dim,
        }
    }

    /// The pretraining objective.
    pub fn objective(&self) -> &ObjectiveConfig {
        match self {
            Self::Virl(c) => &c.objective,
            Self::Xirl(c) | Self::Tcn(c) => &c.objective,
            Self::Lifs(c) => &c.objective,
            Self::Graphirl(c) => &c.objective,
        }
    }

    /// The objective, to change its knobs.
    pub fn objective_mut(&mut self) -> &mut ObjectiveConfig {
        match self {
            Self::Virl(c) => &mut c.objective,
            Self::Xirl(c) | Self::Tcn(c) => &mut c.objective,
            Self::Lifs(c) => &mut c.objective,
            Self::Graphirl(c) => &mut c.objective,
        }
    }

    /// Checks the config.
    pub fn validate(&self) -> Result<()> {
        match self {
            Self::Virl(c) => c.validate(),
            Self::Xirl(c) | Self::Tcn(c) => c.validate(),
            Self::Lifs(c) => c.validate(),
            Self::Graphirl(c) => c.validate(),
        }
    }

    /// Adapts the config to its training videos before a run: a no-op but for a method whose
    /// architecture depends on the data (GraphIRL's fixed object count).
    pub fn fit_to_videos(&mut self, videos: &[TrainVideo]) -> Result<()> {
        let Self::Graphirl(GraphIrlConfig { node_count: Some(count), .. }) = self else { return Ok(()) };
        let mut counts: Vec<usize> = videos.iter().map(|v| v.debris + 1).collect();
        counts.sort_unstable();
        counts.dedup();
        match counts.as_slice() {
            [n] => {
                *count = *n;
                Ok(())
            }
            [] => Err(VirlError::input("GraphIRL needs training videos to fix its object count")),
            many => Err(VirlError::config(format!(
                "GraphIRL has a fixed object count, but the training videos have {} objects (agent + debris): \
                 train on one debris count, or use graphirl-any",
                many.iter().map(usize::to_string).collect::<Vec<_>>().join(" and ")
            ))),
        }
    }

    /// The model for inference over parameters that will not change (`vb` over detached
    /// tensors: [`crate::Checkpoint::frozen_model`]); VIRL's keeps its folded ResNet and a node
    /// feature cache ([`VirlModel::new_frozen`]).
    pub fn build_frozen(&self, vb: VarBuilder) -> Result<Box<dyn Model>> {
        match self {
            Self::Virl(c) => Ok(Box::new(VirlModel::new_frozen(c, vb)?)),
            _ => self.build(vb),
        }
    }

    /// The model over `vb`'s parameters (`vb` from a [`crate::Checkpoint`]'s varmap).
    pub fn build(&self, vb: VarBuilder) -> Result<Box<dyn Model>> {
        Ok(match self {
            Self::Virl(c) => Box::new(VirlModel::new(c, vb)?),
            Self::Xirl(c) | Self::Tcn(c) => Box::new(FrameModel::new(self.clone(), c, vb)?),
            Self::Lifs(c) => Box::new(LifsModel::new(c, vb)?),
            Self::Graphirl(c) => Box::new(GraphIrlModel::new(c, vb)?),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_preset_of_every_method_validates_and_round_trips_through_json() {
        for m in MethodName::ALL {
            for p in Preset::ALL {
                let cfg = MethodConfig::preset(m, p);
                cfg.validate().unwrap_or_else(|e| panic!("{m} {p:?}: {e}"));
                assert_eq!(cfg.name(), m);
                let back: MethodConfig = serde_json::from_str(&serde_json::to_string(&cfg).unwrap()).unwrap();
                assert_eq!(back, cfg, "{m} {p:?}");
            }
        }
    }

    #[test]
    fn paper_presets_have_the_reference_sizes() {
        let MethodConfig::Virl(v) = MethodConfig::preset(MethodName::Virl, Preset::Paper) else { unreachable!() };
        assert_eq!((v.image_size_px, v.resnet.feature_dim(), v.graph.embedding_dim), (112, 512, 512));
        let x = MethodConfig::preset(MethodName::Xirl, Preset::Paper);
        assert_eq!((x.image_size_px(), x.embedding_dim()), (112, 32));
        assert_eq!(x.objective().sampler.frames_per_video, 40);
    }

    #[test]
    fn names_parse_and_unknown_fields_are_rejected() {
        assert_eq!("xirl".parse::<MethodName>().unwrap(), MethodName::Xirl);
        assert_eq!("graphirl-any".parse::<MethodName>().unwrap(), MethodName::GraphirlAny);
        assert_eq!(serde_json::to_string(&MethodName::GraphirlAny).unwrap(), "\"graphirl-any\"");
        assert!(matches!("sirl".parse::<MethodName>(), Err(VirlError::UnknownPreset { .. })));
        let mut v = serde_json::to_value(MethodConfig::preset(MethodName::Virl, Preset::Tiny)).unwrap();
        v["config"]["typo_knob"] = serde_json::json!(1);
        assert!(serde_json::from_value::<MethodConfig>(v).is_err());
        let mut cfg = MethodConfig::preset(MethodName::Virl, Preset::Small);
        let MethodConfig::Virl(c) = &mut cfg else { unreachable!() };
        c.decoder.target_size_px = 24; // does not divide 64
        assert!(matches!(cfg.validate(), Err(VirlError::InvalidConfig(_))));
    }
}
