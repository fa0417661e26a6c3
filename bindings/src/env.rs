//! `virl._native.Env`: one Sweep-to-Goal environment.

use crate::arrays::{read_f32, slice, writable, zeros};
use crate::config::{PyEnvConfig, PyEnvSpec};
use crate::error::VirlResult;
use crate::reward_model::{lock, PyRewardModel, SharedReward};
use numpy::{PyArray1, PyArray2, PyArray3};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use virl_envs::{EnvSpec, ObjectBox, Renderer, SweepToGoalEnv};

/// One environment (Rust `virl_envs::SweepToGoalEnv`) rendering `frame_size` px frames.
#[pyclass(name = "Env", module = "virl._native")]
pub(crate) struct PyEnv {
    env: SweepToGoalEnv,
    frame_size: u32,
    reward: Option<SharedReward>,
    last_env_reward: f32,
}

#[pymethods]
impl PyEnv {
    #[new]
    #[pyo3(signature = (config, frame_size))]
    fn new(config: PyRef<'_, PyEnvConfig>, frame_size: u32) -> VirlResult<Self> {
        Renderer::new(frame_size)?;
        Ok(Self { env: SweepToGoalEnv::new(config.0.clone())?, frame_size, reward: None, last_env_reward: 0.0 })
    }

    /// Starts a new episode; with a seed the random stream restarts from it.
    #[pyo3(signature = (seed=None))]
    fn reset(&mut self, py: Python<'_>, seed: Option<u64>) {
        py.detach(|| self.env.reset(seed));
    }

    /// One step with a float32 action of shape `(action_dim,)`: `(reward, eval_score, truncated)`.
    /// With a reward model attached, `reward` is the learned reward of the frame after the step
    /// and `last_env_reward` the environment's.
    fn step(&mut self, py: Python<'_>, action: &Bound<'_, PyAny>) -> VirlResult<(f32, f32, bool)> {
        let a = read_f32(action, "action", &[self.env.spec().action_dim])?;
        let (env, model) = (&mut self.env, &self.reward);
        let (o, learned) = py.detach(|| -> VirlResult<_> {
            let o = env.step(&a)?;
            let learned = match model {
                Some(m) => Some(lock(m)?.rewards(std::slice::from_mut(env))?[0]),
                None => None,
            };
            Ok((o, learned))
        })?;
        self.last_env_reward = o.reward;
        Ok((learned.unwrap_or(o.reward), o.eval_score, o.truncated))
    }

    /// Attaches a learned reward (or detaches it with None): `step` then returns it.
    #[pyo3(signature = (model=None))]
    fn set_reward_model(&mut self, model: Option<PyRef<'_, PyRewardModel>>) {
        self.reward = model.map(|m| m.inner.clone());
    }

    /// The environment's own reward at the last step (the same as `step`'s without a model).
    #[getter]
    fn last_env_reward(&self) -> f32 {
        self.last_env_reward
    }

    /// The state vector, a fresh float32 array of shape `(state_dim,)`.
    fn state<'py>(&self, py: Python<'py>) -> VirlResult<Bound<'py, PyArray1<f32>>> {
        let arr = zeros(py, self.env.spec().state_dim);
        self.env.state_into(slice(&mut writable(&arr)?)?)?;
        Ok(arr)
    }

    /// The current frame, a fresh uint8 array of shape `(frame_size, frame_size, 3)`.
    fn render<'py>(&mut self, py: Python<'py>) -> VirlResult<Bound<'py, PyArray3<u8>>> {
        let s = self.frame_size as usize;
        let arr = zeros(py, [s, s, 3]);
        let mut rw = writable(&arr)?;
        let buf = slice(&mut rw)?;
        py.detach(|| self.env.render_into(self.frame_size, buf))?;
        drop(rw);
        Ok(arr)
    }

    /// Ground-truth boxes of the current frame: a dict of `id` (int64, `(m,)`), `class`,
    /// `shape`, `colour` (lists of names, None where not applicable) and `bbox_xyxy_px`
    /// (float32, `(m, 4)`), with `m = num_objects`.
    fn object_boxes<'py>(&self, py: Python<'py>) -> VirlResult<Bound<'py, PyDict>> {
        boxes_dict(py, &self.env.object_boxes(self.frame_size))
    }

    /// The current score (fraction of counted debris entirely in the goal).
    #[getter]
    fn eval_score(&self) -> f32 {
        self.env.eval_score()
    }
    /// Whether the score is 1.
    #[getter]
    fn is_success(&self) -> bool {
        self.env.is_success()
    }
    /// Steps taken in this episode.
    #[getter]
    fn steps(&self) -> u32 {
        self.env.steps()
    }
    /// Whether the episode reached its time limit.
    #[getter]
    fn is_over(&self) -> bool {
        self.env.is_over()
    }
    #[getter]
    fn frame_size(&self) -> u32 {
        self.frame_size
    }
    #[getter]
    fn spec(&self) -> PyEnvSpec {
        PyEnvSpec(EnvSpec::clone(self.env.spec()))
    }
    #[getter]
    fn config(&self) -> PyEnvConfig {
        PyEnvConfig(self.env.config().clone())
    }
}

/// Boxes as a dict of arrays and name lists.
pub(crate) fn boxes_dict<'py>(py: Python<'py>, boxes: &[ObjectBox]) -> VirlResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let ids: Vec<i64> = boxes.iter().map(|b| i64::from(b.id)).collect();
    let xyxy: Vec<[f32; 4]> = boxes.iter().map(|b| b.bbox_xyxy_px).collect();
    d.set_item("id", PyArray1::from_vec(py, ids))?;
    d.set_item("class", PyList::new(py, boxes.iter().map(|b| b.class.name()))?)?;
    d.set_item("shape", PyList::new(py, boxes.iter().map(|b| b.shape.map(|s| s.name())))?)?;
    d.set_item("colour", PyList::new(py, boxes.iter().map(|b| b.colour.map(|c| c.name())))?)?;
    d.set_item("bbox_xyxy_px", PyArray2::from_owned_array(py, xyxy_array(&xyxy)))?;
    Ok(d)
}

fn xyxy_array(xyxy: &[[f32; 4]]) -> numpy::ndarray::Array2<f32> {
    numpy::ndarray::Array2::from_shape_fn((xyxy.len(), 4), |(i, j)| xyxy[i][j])
}
