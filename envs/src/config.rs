//! Environment configuration: the knobs a user sets, with ranges and defaults.
//!
//! Everything the simulation does is a pure function of an [`EnvConfig`], the reset seed and
//! the actions. Names parse from and print to the lowercase strings used by the Python package
//! (`"gripper"`, `"shortstick"`, `"domain_shift"`, ...).

use crate::error::{EnvError, Result};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// Largest supported number of debris.
pub const MAX_DEBRIS: usize = 12;

macro_rules! named_enum {
    ($(#[$meta:meta])* $name:ident, $kind:literal, { $($(#[$vmeta:meta])* $variant:ident => $s:literal),+ $(,)? }) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        pub enum $name { $($(#[$vmeta])* $variant),+ }

        // Serialised as `name()`, the same string as in ids, folder names and Python.
        impl Serialize for $name {
            fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
                s.serialize_str(self.name())
            }
        }
        impl<'de> Deserialize<'de> for $name {
            fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
                let s = String::deserialize(d)?;
                s.parse().map_err(serde::de::Error::custom)
            }
        }

        impl $name {
            /// Every value, in declaration order.
            pub const ALL: &'static [$name] = &[$($name::$variant),+];
            /// The lowercase name used in configs, ids and Python.
            pub fn name(self) -> &'static str {
                match self { $($name::$variant => $s),+ }
            }
        }
        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result { f.write_str(self.name()) }
        }
        impl FromStr for $name {
            type Err = EnvError;
            fn from_str(s: &str) -> Result<Self> {
                // Case, '-' and '_' are ignored: "short-stick", "ShortStick", "domain_shift" all parse.
                let squash = |t: &str| t.to_ascii_lowercase().replace(['-', '_'], "");
                let key = squash(s);
                $name::ALL
                    .iter()
                    .copied()
                    .find(|v| squash(v.name()) == key)
                    .ok_or_else(|| EnvError::UnknownName {
                        kind: $kind,
                        name: s.to_string(),
                        expected: $name::ALL.iter().map(|v| v.name()).collect::<Vec<_>>().join(", "),
                    })
            }
        }
    };
}

named_enum!(
    /// The agent's body and controls (X-MAGICAL's four embodiments).
    Embodiment, "embodiment", {
        /// Disc with two grasping fingers; 3-D action (drive, turn, grip).
        Gripper => "gripper",
        /// 0.3 x 0.1 plough; 2-D action.
        ShortStick => "shortstick",
        /// 0.6 x 0.1 plough; 2-D action.
        MediumStick => "mediumstick",
        /// 1.6 x 0.1 plough; 2-D action; 50-step episodes.
        LongStick => "longstick",
    }
);

named_enum!(
    /// Debris outline. Every shape has the area of a circle of radius 0.12 (X-MAGICAL's size),
    /// except the star, which keeps X-MAGICAL's radii (outer 0.156, inner 0.078).
    DebrisShape, "shape", {
        /// Axis-aligned square, side 0.2127.
        Square => "square",
        /// Disc of radius 0.12 (drawn as a 100-gon).
        Circle => "circle",
        /// Equilateral triangle, pointing up.
        Triangle => "triangle",
        /// Regular pentagon, pointing up.
        Pentagon => "pentagon",
        /// Regular hexagon.
        Hexagon => "hexagon",
        /// Five-pointed star.
        Star => "star",
    }
);

named_enum!(
    /// X-MAGICAL's palette.
    Colour, "colour", {
        /// Pink-red.
        Red => "red",
        /// Olive green.
        Green => "green",
        /// Light blue.
        Blue => "blue",
        /// Yellow.
        Yellow => "yellow",
    }
);

named_enum!(
    /// Where debris start.
    Layout, "layout", {
        /// X-MAGICAL's demo layout generalised to N: a centred row at y = 0.
        Fixed => "fixed",
        /// X-MAGICAL's randomised layout (TestLayout) generalised to N debris.
        Random => "random",
    }
);

named_enum!(
    /// What is randomised per episode, and what counts as success.
    Variant, "variant", {
        /// Shapes and colours as configured; sweep every debris into the goal.
        Standard => "standard",
        /// Each debris shape drawn per episode from square, pentagon, star, circle (X-MAGICAL TestShape).
        Shape => "shape",
        /// Goal colour and each debris colour drawn per episode (X-MAGICAL TestColor).
        Colour => "colour",
        /// Paper Task III: goal colour and debris shapes drawn per episode from all six shapes.
        DomainShift => "domain_shift",
        /// Paper Task II: exactly `same_shape_k` debris share `target_shape` and only those should
        /// reach the goal; the others have distinct other shapes.
        SameShape => "same_shape",
    }
);

named_enum!(
    /// The environment reward.
    RewardKind, "reward", {
        /// Minus the mean over counted debris of the distance to the line y = 1 (0 once in the goal);
        /// same-shape variant: non-target debris in the goal cost 1 each.
        Dense => "dense",
        /// The current score (fraction in the goal), as X-MAGICAL registers it.
        Sparse => "sparse",
    }
);

/// Everything that defines an environment. `Default` is the gripper with 3 red square debris in
/// the randomised layout, dense reward.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct EnvConfig {
    /// The agent.
    pub embodiment: Embodiment,
    /// Number of debris, 1..=[`MAX_DEBRIS`].
    pub num_debris: usize,
    /// Initial placement.
    pub layout: Layout,
    /// Per-episode randomisation and success rule.
    pub variant: Variant,
    /// Debris shape when the variant does not draw one.
    pub debris_shape: DebrisShape,
    /// Debris colour when the variant does not draw one.
    pub debris_colour: Colour,
    /// Goal-zone colour when the variant does not draw one.
    pub goal_colour: Colour,
    /// Same-shape variant: the shape that should reach the goal.
    pub target_shape: DebrisShape,
    /// Same-shape variant: how many debris have the target shape (1..num_debris).
    pub same_shape_k: usize,
    /// The environment reward.
    pub reward: RewardKind,
    /// Episode length in steps; `None` takes the embodiment's default (100, long stick 50).
    pub max_episode_steps: Option<u32>,
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self {
            embodiment: Embodiment::Gripper,
            num_debris: 3,
            layout: Layout::Random,
            variant: Variant::Standard,
            debris_shape: DebrisShape::Square,
            debris_colour: Colour::Red,
            goal_colour: Colour::Red,
            target_shape: DebrisShape::Square,
            same_shape_k: 2,
            reward: RewardKind::Dense,
            max_episode_steps: None,
        }
    }
}

impl EnvConfig {
    /// A default config for an embodiment and debris count.
    pub fn new(embodiment: Embodiment, num_debris: usize) -> Self {
        Self { embodiment, num_debris, ..Self::default() }
    }

    /// Checks ranges and consistency.
    pub fn validate(&self) -> Result<()> {
        if !(1..=MAX_DEBRIS).contains(&self.num_debris) {
            return Err(EnvError::InvalidConfig(format!(
                "num_debris = {} is out of range 1..={MAX_DEBRIS}",
                self.num_debris
            )));
        }
        if self.max_episode_steps == Some(0) {
            return Err(EnvError::InvalidConfig("max_episode_steps must be at least 1".into()));
        }
        if self.variant == Variant::SameShape {
            let others = DebrisShape::ALL.len() - 1;
            if self.same_shape_k == 0 || self.same_shape_k >= self.num_debris {
                return Err(EnvError::InvalidConfig(format!(
                    "same_shape variant needs 1 <= same_shape_k < num_debris, got k = {} with {} debris",
                    self.same_shape_k, self.num_debris
                )));
            }
            if self.num_debris - self.same_shape_k > others {
                return Err(EnvError::InvalidConfig(format!(
                    "same_shape variant: at most {others} non-target debris (one per other shape), got {}",
                    self.num_debris - self.same_shape_k
                )));
            }
        }
        Ok(())
    }

    /// Debris that count towards the score: all of them, or the `k` target-shape ones.
    pub fn counted_debris(&self) -> usize {
        match self.variant {
            Variant::SameShape => self.same_shape_k,
            _ => self.num_debris,
        }
    }
}
