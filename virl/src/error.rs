//! The crate's one error type.

use std::path::PathBuf;

/// Everything that can go wrong in `virl`.
///
/// Input errors (bad boxes, bad shapes, bad configs, bad checkpoints) are typed variants, so a
/// caller (or the Python bindings) can tell a user mistake from an internal failure.
#[derive(Debug, thiserror::Error)]
pub enum VirlError {
    /// A demonstration dataset could not be written or read (the message names the file).
    #[error("dataset: {0}")]
    Dataset(String),

    /// An encoder folder or built-in name cannot be used (missing, unknown, bad `reward.json`).
    #[error("encoder: {0}")]
    Encoder(String),

    /// A tensor operation failed inside candle.
    #[error("tensor operation failed: {0}")]
    Candle(#[from] candle_core::Error),

    /// Reading or writing a file failed.
    #[error("i/o error on {path}: {source}")]
    Io {
        /// The file involved.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },

    /// A configuration is inconsistent (for example widths and blocks of different lengths).
    #[error("invalid config: {0}")]
    InvalidConfig(String),

    /// An unknown preset name was asked for.
    #[error("unknown preset {name:?} (known: {known})")]
    UnknownPreset {
        /// The name asked for.
        name: String,
        /// The known names, comma separated.
        known: String,
    },

    /// The method cannot take these frames by design (GraphIRL's fixed object count asked for
    /// another count): the paper's "not applicable", reported as such by the tools.
    #[error("not applicable: {0}")]
    NotApplicable(String),

    /// Caller input has the wrong shape, length or value.
    #[error("invalid input: {0}")]
    InvalidInput(String),

    /// Another process is writing the folder (it holds the folder's lock, see
    /// [`FolderLock`](crate::FolderLock)).
    #[error("busy: {0}")]
    Busy(String),

    /// A checkpoint or weights file is not valid safetensors (truncated, corrupt header...).
    #[error("corrupt checkpoint {path}: {reason}")]
    CheckpointCorrupt {
        /// The file read.
        path: PathBuf,
        /// What the safetensors parser said.
        reason: String,
    },

    /// A checkpoint lacks a tensor the model needs.
    #[error("checkpoint {path} is missing tensor {name:?}")]
    CheckpointMissingTensor {
        /// The file read.
        path: PathBuf,
        /// The tensor's name (its parameter path).
        name: String,
    },

    /// A checkpoint holds a tensor the model does not have.
    #[error("checkpoint {path} has unexpected tensor {name:?}")]
    CheckpointUnexpectedTensor {
        /// The file read.
        path: PathBuf,
        /// The tensor's name.
        name: String,
    },

    /// A checkpoint tensor has a different shape than the model's parameter.
    #[error("checkpoint {path}: tensor {name:?} has shape {found:?}, the model expects {expected:?}")]
    CheckpointShapeMismatch {
        /// The file read.
        path: PathBuf,
        /// The tensor's name.
        name: String,
        /// The model's shape.
        expected: Vec<usize>,
        /// The file's shape.
        found: Vec<usize>,
    },

    /// A checkpoint tensor has a different dtype than the model's parameter.
    #[error("checkpoint {path}: tensor {name:?} has dtype {found}, the model expects {expected}")]
    CheckpointDtypeMismatch {
        /// The file read.
        path: PathBuf,
        /// The tensor's name.
        name: String,
        /// The model's dtype.
        expected: String,
        /// The file's dtype.
        found: String,
    },

    /// A checkpoint's embedded config is missing or does not parse.
    #[error("checkpoint {path} has no valid config: {reason}")]
    CheckpointConfig {
        /// The file read.
        path: PathBuf,
        /// Why the config could not be read.
        reason: String,
    },
}

/// `Result` with [`VirlError`].
pub type Result<T> = std::result::Result<T, VirlError>;

impl VirlError {
    /// Shorthand for [`VirlError::InvalidInput`].
    pub(crate) fn input(msg: impl Into<String>) -> Self {
        Self::InvalidInput(msg.into())
    }

    /// Shorthand for [`VirlError::InvalidConfig`].
    pub(crate) fn config(msg: impl Into<String>) -> Self {
        Self::InvalidConfig(msg.into())
    }
}
