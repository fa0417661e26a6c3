//! # virl-py
//!
//! The `virl._native` extension module: thin pyo3 wrappers over `virl-envs` and `virl`. It holds no
//! environment logic, only argument checks, numpy conversion, GIL release (`py.detach`) and
//! error mapping; the Python package `virl` (gymnasium classes, registration) sits on top.

mod arrays;
mod config;
mod demos;
mod env;
mod error;
mod jobs;
mod reward_model;
mod vec_env;

use pyo3::prelude::*;
use virl_envs::{Colour, DebrisShape, Embodiment, Layout, RewardKind, Variant, MAX_DEBRIS};

/// The lowercase names of every value of a Rust enum.
fn names<T: Copy>(all: &[T], name: fn(T) -> &'static str) -> Vec<&'static str> {
    all.iter().map(|&v| name(v)).collect()
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    // before any candle op: its elementwise workers park when idle (virl::park_idle_candle_workers)
    virl::park_idle_candle_workers();
    m.add_class::<config::PyEnvConfig>()?;
    m.add_class::<config::PyEnvSpec>()?;
    m.add_class::<env::PyEnv>()?;
    m.add_class::<vec_env::PyVecEnv>()?;
    m.add_class::<reward_model::PyRewardModel>()?;
    m.add_function(wrap_pyfunction!(demos::generate_demos, m)?)?;
    m.add_function(wrap_pyfunction!(demos::read_video, m)?)?;
    m.add_function(wrap_pyfunction!(jobs::pretrain, m)?)?;
    m.add_function(wrap_pyfunction!(jobs::fit_reward, m)?)?;
    m.add_function(wrap_pyfunction!(jobs::eval_reward, m)?)?;
    m.add_function(wrap_pyfunction!(jobs::rollout, m)?)?;
    m.add("METHODS", virl::MethodName::ALL.map(virl::MethodName::as_str).to_vec())?;
    m.add("BUILTIN_ENCODERS", virl::builtin_encoders::NAMES.to_vec())?;
    m.add("MAX_DEBRIS", MAX_DEBRIS)?;
    m.add("EMBODIMENTS", names(Embodiment::ALL, Embodiment::name))?;
    m.add("VARIANTS", names(Variant::ALL, Variant::name))?;
    m.add("LAYOUTS", names(Layout::ALL, Layout::name))?;
    m.add("DEBRIS_SHAPES", names(DebrisShape::ALL, DebrisShape::name))?;
    m.add("COLOURS", names(Colour::ALL, Colour::name))?;
    m.add("REWARDS", names(RewardKind::ALL, RewardKind::name))?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
