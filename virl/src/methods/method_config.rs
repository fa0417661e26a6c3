//! [`MethodConfig`]: which method a model is and its architecture, the tag every file records.
//!
//! | method | sees | encoder | objective (sampler) |
//! |---|---|---|---|
//! | `virl` | one masked frame per object, centre distances | shared ResNet + graph transformer, mean pool | TCC + reconstruction (uniform) |
//! | `xirl` | the whole frame | ResNet + linear head | TCC (uniform) |
//!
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
use crate::methods::{FrameMethodConfig, FrameModel, Model, VirlConfig, VirlModel};
use crate::objectives::{AlignmentLoss, ClipSampler, ObjectiveConfig, SamplerKind, TccConfig};

/// A method's name, as the command line and every file spell it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[cfg_attr(feature = "envs", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum MethodName {
    /// Visual-graph IRL (this crate's method).
    Virl,
    /// XIRL: TCC on whole frames.
    Xirl,
}

impl MethodName {
    /// Every method, in table order.
    pub const ALL: [MethodName; 2] = [Self::Virl, Self::Xirl];

    /// The lower-case name (`virl`, `xirl`, ...).
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Virl => "virl",
            Self::Xirl => "xirl",
        }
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
    /// VIRL.
    Virl(VirlConfig),
    /// XIRL.
    Xirl(FrameMethodConfig),
}

/// The frames of a preset's clips: the reference's 40 (`paper`) or fewer on a CPU.
fn frames_per_video(preset: Preset) -> usize {
    match preset {
        Preset::Paper => 40,
        Preset::Small => 8,
        Preset::Tiny => 4,
    }
}

impl MethodConfig {
    /// The preset of a method.
    pub fn preset(method: MethodName, preset: Preset) -> Self {
        match method {
            MethodName::Virl => Self::Virl(VirlConfig::preset(preset)),
            MethodName::Xirl => {
                let (image_size_px, resnet) = FrameMethodConfig::preset_network(preset);
                let objective = ObjectiveConfig {
                    sampler: ClipSampler { kind: SamplerKind::Uniform, frames_per_video: frames_per_video(preset) },
                    alignment: AlignmentLoss::Tcc(TccConfig::default()),
                    reconstruction_weight: 0.0,
                };
                Self::Xirl(FrameMethodConfig { image_size_px, resnet, objective })
            }
        }
    }

    /// The method's name.
    pub fn name(&self) -> MethodName {
        match self {
            Self::Virl(_) => MethodName::Virl,
            Self::Xirl(_) => MethodName::Xirl,
        }
    }

    /// Side of the square frames the model takes.
    pub fn image_size_px(&self) -> usize {
        match self {
            Self::Virl(c) => c.image_size_px,
            Self::Xirl(c) => c.image_size_px,
        }
    }

    /// Length of a frame embedding.
    pub fn embedding_dim(&self) -> usize {
        match self {
            Self::Virl(c) => c.graph.embedding_dim,
            Self::Xirl(c) => c.resnet.feature_dim(),
        }
    }

    /// The pretraining objective.
    pub fn objective(&self) -> &ObjectiveConfig {
        match self {
            Self::Virl(c) => &c.objective,
            Self::Xirl(c) => &c.objective,
        }
    }

    /// The objective, to change its knobs.
    pub fn objective_mut(&mut self) -> &mut ObjectiveConfig {
        match self {
            Self::Virl(c) => &mut c.objective,
            Self::Xirl(c) => &mut c.objective,
        }
    }

    /// Checks the config.
    pub fn validate(&self) -> Result<()> {
        match self {
            Self::Virl(c) => c.validate(),
            Self::Xirl(c) => c.validate(),
        }
    }

    /// Adapts the config to its training videos before a run: a no-op but for a method whose
    /// architecture depends on the data (GraphIRL's fixed object count).
    pub fn fit_to_videos(&mut self, videos: &[TrainVideo]) -> Result<()> {
        let _ = videos;
        match self {
            Self::Virl(_) | Self::Xirl(_) => Ok(()),
        }
    }

    /// The model over `vb`'s parameters (`vb` from a [`crate::Checkpoint`]'s varmap).
    pub fn build(&self, vb: VarBuilder) -> Result<Box<dyn Model>> {
        Ok(match self {
            Self::Virl(c) => Box::new(VirlModel::new(c, vb)?),
            Self::Xirl(c) => Box::new(FrameModel::new(self.clone(), c, vb)?),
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
