//! Maps [`EnvError`] and [`virl::VirlError`] onto the Python exception tree rooted at `virl.VirlError`.
//!
//! The exception classes are plain Python classes in `virl/errors.py` (so they can inherit from
//! both `VirlError` and `ValueError`); this module looks them up once and raises them.

use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::PyType;
use virl_envs::EnvError;

/// Python class names in `virl.errors`, one per kind of failure.
const CONFIG: &str = "ConfigError";
const ACTION: &str = "ActionError";
const INPUT: &str = "InputError";
const EPISODE_OVER: &str = "EpisodeOverError";
const ENCODER: &str = "EncoderError";
const BASE: &str = "VirlError";
const BUSY: &str = "BusyError";

/// A Rust-side error on its way to Python.
#[derive(Debug)]
pub(crate) enum VirlErr {
    /// An error of the env crate.
    Env(EnvError),
    /// An error of the method crate (encoders, checkpoints, datasets).
    Virl(virl::VirlError),
    /// A bad argument caught in the bindings: (class name in `virl.errors`, message).
    Input(&'static str, String),
    /// A Python error raised while building a result.
    Py(PyErr),
}

impl From<PyErr> for VirlErr {
    fn from(e: PyErr) -> Self {
        VirlErr::Py(e)
    }
}

impl From<EnvError> for VirlErr {
    fn from(e: EnvError) -> Self {
        VirlErr::Env(e)
    }
}

impl From<virl::VirlError> for VirlErr {
    fn from(e: virl::VirlError) -> Self {
        VirlErr::Virl(e)
    }
}

impl VirlErr {
    /// An action of the wrong type or shape.
    pub(crate) fn action(msg: String) -> Self {
        VirlErr::Input(ACTION, msg)
    }

    /// Any other bad argument.
    pub(crate) fn input(msg: String) -> Self {
        VirlErr::Input(INPUT, msg)
    }
}

fn class_of(e: &EnvError) -> &'static str {
    match e {
        EnvError::InvalidConfig(_) | EnvError::UnknownName { .. } | EnvError::FrameSize(_) => CONFIG,
        EnvError::ActionLength { .. } | EnvError::NonFiniteAction { .. } => ACTION,
        EnvError::BufferSize { .. } => INPUT,
        EnvError::EpisodeOver { .. } => EPISODE_OVER,
    }
}

fn virl_class_of(e: &virl::VirlError) -> &'static str {
    use virl::VirlError as V;
    match e {
        V::Candle(_) => BASE,
        V::Busy(_) => BUSY,
        V::Dataset(_) => INPUT,
        V::InvalidInput(_) => INPUT,
        V::InvalidConfig(_) | V::UnknownPreset { .. } => CONFIG,
        V::Io { .. }
        | V::Encoder(_)
        | V::NotApplicable(_)
        | V::CheckpointCorrupt { .. }
        | V::CheckpointMissingTensor { .. }
        | V::CheckpointUnexpectedTensor { .. }
        | V::CheckpointShapeMismatch { .. }
        | V::CheckpointDtypeMismatch { .. }
        | V::CheckpointConfig { .. } => ENCODER,
    }
}

fn raise(py: Python<'_>, class: &str, msg: String) -> PyErr {
    static ERRORS: PyOnceLock<Py<PyModule>> = PyOnceLock::new();
    let module = ERRORS.get_or_try_init(py, || py.import("virl.errors").map(Bound::unbind));
    match module.and_then(|m| m.bind(py).getattr(class)?.cast_into::<PyType>().map_err(PyErr::from)) {
        Ok(ty) => PyErr::from_type(ty, msg),
        // Only reachable if the Python package is broken; still never a panic.
        Err(e) => PyRuntimeError::new_err(format!("{msg} (and virl.errors failed to load: {e})")),
    }
}

impl From<VirlErr> for PyErr {
    fn from(e: VirlErr) -> Self {
        Python::attach(|py| match e {
            VirlErr::Env(e) => raise(py, class_of(&e), e.to_string()),
            VirlErr::Virl(e) => raise(py, virl_class_of(&e), e.to_string()),
            VirlErr::Input(class, msg) => raise(py, class, msg),
            VirlErr::Py(e) => e,
        })
    }
}

/// Result of a bindings call.
pub(crate) type VirlResult<T> = Result<T, VirlErr>;
