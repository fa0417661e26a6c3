//! `EnvConfig` and `EnvSpec` as frozen Python classes. Names parse in Rust (`FromStr`), so the
//! Python package never lists them; defaults are Rust's `EnvConfig::default()`.

use crate::error::VirlResult;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};
use std::str::FromStr;
use virl_envs::{EnvConfig, EnvSpec};

/// Parses an optional name into `slot`.
fn set<T: FromStr<Err = virl_envs::EnvError>>(slot: &mut T, name: Option<&str>) -> VirlResult<()> {
    if let Some(n) = name {
        *slot = n.parse()?;
    }
    Ok(())
}

/// Everything that defines an environment (Rust `virl_envs::EnvConfig`). Every argument is
/// optional and defaults to the Rust default; names are the lowercase Rust names.
#[pyclass(name = "EnvConfig", module = "virl._native", frozen, eq)]
#[derive(PartialEq)]
pub(crate) struct PyEnvConfig(pub(crate) EnvConfig);

#[pymethods]
impl PyEnvConfig {
    #[new]
    #[pyo3(signature = (*, embodiment=None, num_debris=None, layout=None, variant=None,
        debris_shape=None, debris_colour=None, goal_colour=None, target_shape=None,
        same_shape_k=None, reward=None, max_episode_steps=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        embodiment: Option<&str>,
        num_debris: Option<usize>,
        layout: Option<&str>,
        variant: Option<&str>,
        debris_shape: Option<&str>,
        debris_colour: Option<&str>,
        goal_colour: Option<&str>,
        target_shape: Option<&str>,
        same_shape_k: Option<usize>,
        reward: Option<&str>,
        max_episode_steps: Option<u32>,
    ) -> VirlResult<Self> {
        let mut c = EnvConfig::default();
        set(&mut c.embodiment, embodiment)?;
        set(&mut c.layout, layout)?;
        set(&mut c.variant, variant)?;
        set(&mut c.debris_shape, debris_shape)?;
        set(&mut c.debris_colour, debris_colour)?;
        set(&mut c.goal_colour, goal_colour)?;
        set(&mut c.target_shape, target_shape)?;
        set(&mut c.reward, reward)?;
        c.num_debris = num_debris.unwrap_or(c.num_debris);
        c.same_shape_k = same_shape_k.unwrap_or(c.same_shape_k);
        c.max_episode_steps = max_episode_steps.or(c.max_episode_steps);
        c.validate()?;
        Ok(Self(c))
    }

    /// The derived shapes, bounds and episode length.
    fn spec(&self) -> PyEnvSpec {
        PyEnvSpec(EnvSpec::of(&self.0))
    }

    /// The config as keyword arguments of the constructor (names as strings).
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let c = &self.0;
        let d = PyDict::new(py);
        d.set_item("embodiment", c.embodiment.name())?;
        d.set_item("num_debris", c.num_debris)?;
        d.set_item("layout", c.layout.name())?;
        d.set_item("variant", c.variant.name())?;
        d.set_item("debris_shape", c.debris_shape.name())?;
        d.set_item("debris_colour", c.debris_colour.name())?;
        d.set_item("goal_colour", c.goal_colour.name())?;
        d.set_item("target_shape", c.target_shape.name())?;
        d.set_item("same_shape_k", c.same_shape_k)?;
        d.set_item("reward", c.reward.name())?;
        d.set_item("max_episode_steps", c.max_episode_steps)?;
        Ok(d)
    }

    /// Pickles as `EnvConfig(**self.to_dict())`.
    fn __getnewargs_ex__<'py>(&self, py: Python<'py>) -> PyResult<(Bound<'py, PyTuple>, Bound<'py, PyDict>)> {
        Ok((PyTuple::empty(py), self.to_dict(py)?))
    }

    fn __repr__(&self) -> String {
        format!("EnvConfig({:?})", self.0)
    }

    #[getter]
    fn embodiment(&self) -> &'static str {
        self.0.embodiment.name()
    }
    #[getter]
    fn num_debris(&self) -> usize {
        self.0.num_debris
    }
    #[getter]
    fn layout(&self) -> &'static str {
        self.0.layout.name()
    }
    #[getter]
    fn variant(&self) -> &'static str {
        self.0.variant.name()
    }
    #[getter]
    fn reward(&self) -> &'static str {
        self.0.reward.name()
    }
    #[getter]
    fn max_episode_steps(&self) -> Option<u32> {
        self.0.max_episode_steps
    }
}

/// Shapes, bounds and episode length derived from a config (Rust `virl_envs::EnvSpec`).
#[pyclass(name = "EnvSpec", module = "virl._native", frozen)]
pub(crate) struct PyEnvSpec(pub(crate) EnvSpec);

#[pymethods]
impl PyEnvSpec {
    #[getter]
    fn action_dim(&self) -> usize {
        self.0.action_dim
    }
    #[getter]
    fn action_low(&self) -> Vec<f32> {
        self.0.action_low.clone()
    }
    #[getter]
    fn action_high(&self) -> Vec<f32> {
        self.0.action_high.clone()
    }
    #[getter]
    fn state_dim(&self) -> usize {
        self.0.state_dim
    }
    /// Lower bound of each state component.
    #[getter]
    fn state_low(&self) -> Vec<f32> {
        self.0.state_bounds().0
    }
    /// Upper bound of each state component.
    #[getter]
    fn state_high(&self) -> Vec<f32> {
        self.0.state_bounds().1
    }
    #[getter]
    fn max_episode_steps(&self) -> u32 {
        self.0.max_episode_steps
    }
    #[getter]
    fn steps_per_second(&self) -> u32 {
        self.0.steps_per_second
    }
    #[getter]
    fn substeps(&self) -> u32 {
        self.0.substeps
    }
    #[getter]
    fn num_debris(&self) -> usize {
        self.0.num_debris
    }
    #[getter]
    fn num_objects(&self) -> usize {
        self.0.num_objects
    }

    fn __repr__(&self) -> String {
        format!("EnvSpec({:?})", self.0)
    }
}
