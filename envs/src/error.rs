//! The crate's one error type.

use thiserror::Error;

/// Everything that can go wrong when configuring, stepping or rendering an environment.
///
/// Input errors (`Action*`, `Buffer*`, `InvalidConfig`) describe what the caller passed;
/// none of them leaves the environment in a half-updated state.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum EnvError {
    /// The configuration is out of range or inconsistent.
    #[error("invalid environment config: {0}")]
    InvalidConfig(String),
    /// An action had the wrong number of components.
    #[error("action has {got} components, but the {embodiment} embodiment takes {expected}")]
    ActionLength {
        /// What the embodiment takes.
        expected: usize,
        /// What was passed.
        got: usize,
        /// The embodiment's name.
        embodiment: &'static str,
    },
    /// An action component was NaN or infinite.
    #[error("action component {index} is not finite ({value})")]
    NonFiniteAction {
        /// Index of the offending component (flattened over the batch for vector envs).
        index: usize,
        /// The value passed.
        value: f32,
    },
    /// A caller-provided buffer has the wrong length.
    #[error("{what} buffer has length {got}, expected {expected}")]
    BufferSize {
        /// Which buffer.
        what: &'static str,
        /// The length it must have.
        expected: usize,
        /// The length passed.
        got: usize,
    },
    /// `step` was called on an episode that already ended (truncated) without a reset.
    #[error("the episode ended after {steps} steps; call reset() before stepping again")]
    EpisodeOver {
        /// Steps taken in the finished episode.
        steps: u32,
    },
    /// A frame size outside the supported range.
    #[error("frame size {0} px is out of range (16..=2048)")]
    FrameSize(u32),
    /// An unknown name for an enum-valued option.
    #[error("unknown {kind} '{name}'; expected one of: {expected}")]
    UnknownName {
        /// The option kind ("embodiment", "variant", ...).
        kind: &'static str,
        /// The name passed.
        name: String,
        /// The valid names.
        expected: String,
    },
}

/// Shorthand for results in this crate.
pub type Result<T, E = EnvError> = std::result::Result<T, E>;
