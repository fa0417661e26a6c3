//! `virl._native.VecEnv`: a batch of environments stepped in parallel, GIL released.

use crate::arrays::{read_f32, read_vec, slice, writable, zeros};
use crate::config::{PyEnvConfig, PyEnvSpec};
use crate::env::boxes_dict;
use crate::error::VirlResult;
use crate::reward_model::{lock, PyRewardModel, SharedReward};
use numpy::{PyArray1, PyArray2, PyArray4};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use std::time::{Duration, Instant};
use virl_envs::{AutoReset, Renderer, VecEnv, VecStepBuffers};

type States<'py> = Bound<'py, PyArray2<f32>>;
type Frames<'py> = Bound<'py, PyArray4<u8>>;
type Flags<'py> = Bound<'py, PyArray1<bool>>;
type Floats<'py> = Bound<'py, PyArray1<f32>>;

/// What `VecEnv.step` returns: `(states, frames, rewards, scores, success, truncated,
/// final_states, final_frames)`; frames are None without pixels, finals None unless `same_step`.
type StepResult<'py> = (
    States<'py>,
    Option<Frames<'py>>,
    Floats<'py>,
    Floats<'py>,
    Flags<'py>,
    Flags<'py>,
    Option<States<'py>>,
    Option<Frames<'py>>,
);

/// `num_envs` environments sharing one config (Rust `virl_envs::VecEnv`); env `i` starts from
/// seed `seed + i`. With `pixels`, reset and step also return `frame_size` px frames.
#[pyclass(name = "VecEnv", module = "virl._native")]
pub(crate) struct PyVecEnv {
    vec: VecEnv,
    frame_size: u32,
    pixels: bool,
    reward: Option<SharedReward>,
    /// The environment rewards of the last step when a reward model replaced them.
    last_env_rewards: Vec<f32>,
    /// Render buffers for the reward model: states and frames at its size, and an all-false
    /// reset mask (a reset that only observes).
    scratch_states: Vec<f32>,
    scratch_frames: Vec<u8>,
    observe_only: Vec<bool>,
    timings: StepTimings,
}

/// Where `step`'s time went since the env was made: wall time of each part, summed over calls.
#[derive(Debug, Default, Clone, Copy)]
struct StepTimings {
    /// `step` calls.
    steps: u64,
    /// The simulator: physics, state vectors, and the observation frames when `pixels`.
    env_step: Duration,
    /// Frames rendered at the reward model's size for it (none when the observation frames are
    /// already at that size).
    reward_render: Duration,
    /// The learned reward of those frames: detection or boxes, graphify, encoder, distance.
    reward_model: Duration,
}

impl PyVecEnv {
    fn n(&self) -> usize {
        self.vec.num_envs()
    }

    fn new_states<'py>(&self, py: Python<'py>) -> States<'py> {
        zeros(py, [self.n(), self.vec.spec().state_dim])
    }

    fn new_frames<'py>(&self, py: Python<'py>) -> Frames<'py> {
        let s = self.frame_size as usize;
        zeros(py, [self.n(), s, s, 3])
    }

    /// Same-step autoreset after a step in which some env ended: copies the observation out as
    /// the final one, then resets the ended envs and writes the new observation in place.
    fn restart_ended<'py>(
        &mut self,
        py: Python<'py>,
        states: &States<'py>,
        frames: &Option<Frames<'py>>,
    ) -> VirlResult<(Option<States<'py>>, Option<Frames<'py>>)> {
        let fin_s = states.call_method0("copy")?.cast_into::<PyArray2<f32>>().map_err(PyErr::from)?;
        let fin_f = match frames {
            Some(f) => Some(f.call_method0("copy")?.cast_into::<PyArray4<u8>>().map_err(PyErr::from)?),
            None => None,
        };
        let mask: Vec<bool> = self.vec.envs().iter().map(|e| e.is_over()).collect();
        let (mut s_rw, mut f_rw) = (writable(states)?, frames.as_ref().map(writable).transpose()?);
        let (s, f) = (slice(&mut s_rw)?, f_rw.as_mut().map(slice).transpose()?);
        let size = self.frame_size;
        py.detach(|| self.vec.reset(Some(&mask), None, s, f.map(|f| (f, size))))?;
        Ok((Some(fin_s), fin_f))
    }
}

impl PyVecEnv {
    /// Replaces the step's rewards by the learned reward of every env's new frame (one batch),
    /// keeping the environment's in `last_env_rewards`.
    fn learned_rewards(&mut self, py: Python<'_>, rw: &mut StepViews<'_>) -> VirlResult<()> {
        let Some(model) = &self.reward else { return Ok(()) };
        let n = self.vec.num_envs();
        let rewards = slice(&mut rw.rewards)?;
        self.last_env_rewards.clear();
        self.last_env_rewards.extend_from_slice(rewards);
        let size = lock(model)?.render_size_px();
        let reuse = self.pixels && size == self.frame_size;
        let frames: Option<&[u8]> = match (&mut rw.frames, reuse) {
            (Some(f), true) => Some(slice(f)?),
            _ => None,
        };
        let (vec, states, scratch, none) =
            (&mut self.vec, &mut self.scratch_states, &mut self.scratch_frames, &self.observe_only);
        let timings = &mut self.timings;
        let learned = py.detach(|| -> VirlResult<Vec<f32>> {
            let frames = match frames {
                Some(f) => f,
                None => {
                    // Render at the model's size.
                    let t0 = Instant::now();
                    states.resize(n * vec.spec().state_dim, 0.0);
                    scratch.resize(n * (size as usize).pow(2) * 3, 0);
                    vec.reset(Some(none), None, states, Some((scratch, size)))?;
                    timings.reward_render += t0.elapsed();
                    scratch
                }
            };
            let t0 = Instant::now();
            let learned = lock(model)?.rewards_of_rendered(vec.envs(), Some(frames))?;
            timings.reward_model += t0.elapsed();
            Ok(learned)
        })?;
        rewards.copy_from_slice(&learned);
        Ok(())
    }
}

#[pymethods]
impl PyVecEnv {
    /// Attaches a learned reward (or detaches it with None): `step` then returns it, batched
    /// over the envs, and `last_env_rewards` the environments' own.
    #[pyo3(signature = (model=None))]
    fn set_reward_model(&mut self, model: Option<PyRef<'_, PyRewardModel>>) {
        self.reward = model.map(|m| m.inner.clone());
        self.last_env_rewards.clear();
    }

    /// The environments' own rewards at the last step (float32, `(n,)`): with a reward model
    /// attached; without one, `step`'s rewards are these.
    #[getter]
    fn last_env_rewards<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f32>> {
        PyArray1::from_slice(py, &self.last_env_rewards)
    }

    #[new]
    #[pyo3(signature = (config, num_envs, seed, frame_size, pixels))]
    fn new(
        config: PyRef<'_, PyEnvConfig>,
        num_envs: usize,
        seed: u64,
        frame_size: u32,
        pixels: bool,
    ) -> VirlResult<Self> {
        Renderer::new(frame_size)?;
        let vec = VecEnv::new(config.0.clone(), num_envs, seed)?;
        Ok(Self {
            vec,
            frame_size,
            pixels,
            reward: None,
            last_env_rewards: Vec::new(),
            scratch_states: Vec::new(),
            scratch_frames: Vec::new(),
            observe_only: vec![false; num_envs],
            timings: StepTimings::default(),
        })
    }

    /// Resets the envs where `mask` (bool, `(n,)`) is true, all when None, reseeding env `i`
    /// with `seeds[i]` (uint64, `(n,)`) if given. Returns every env's `(states, frames)`.
    #[pyo3(signature = (mask=None, seeds=None))]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        mask: Option<&Bound<'py, PyAny>>,
        seeds: Option<&Bound<'py, PyAny>>,
    ) -> VirlResult<(States<'py>, Option<Frames<'py>>)> {
        let mask = read_vec::<bool>(mask, "reset mask", self.n())?;
        let seeds = read_vec::<u64>(seeds, "seeds", self.n())?;
        let (states, frames) = (self.new_states(py), self.pixels.then(|| self.new_frames(py)));
        let (mut s_rw, mut f_rw) = (writable(&states)?, frames.as_ref().map(writable).transpose()?);
        let (s, f) = (slice(&mut s_rw)?, f_rw.as_mut().map(slice).transpose()?);
        let size = self.frame_size;
        py.detach(|| self.vec.reset(mask.as_deref(), seeds.as_deref(), s, f.map(|f| (f, size))))?;
        Ok((states, frames))
    }

    /// Steps every env with its row of `actions` (float32, `(n, action_dim)`). With `same_step`,
    /// envs whose episode ended are reset in the same call and `final_*` (allocated only when
    /// some env ended) hold the last observation of every env.
    #[pyo3(signature = (actions, same_step=false))]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: &Bound<'py, PyAny>,
        same_step: bool,
    ) -> VirlResult<StepResult<'py>> {
        let a = read_f32(actions, "actions", &[self.n(), self.vec.spec().action_dim])?;
        let n = self.n();
        let (states, frames) = (self.new_states(py), self.pixels.then(|| self.new_frames(py)));
        let (rewards, scores) = (zeros::<f32, _, _>(py, n), zeros::<f32, _, _>(py, n));
        let (success, truncated) = (zeros::<bool, _, _>(py, n), zeros::<bool, _, _>(py, n));
        let mut rw = StepViews::new(&states, &frames, &rewards, &scores, &success, &truncated)?;
        let (vec, size) = (&mut self.vec, self.frame_size);
        let (bufs, ok) = rw.buffers(size)?;
        let t0 = Instant::now();
        let ended = py.detach(|| step_batch(vec, &a, bufs, ok))?;
        self.timings.env_step += t0.elapsed();
        self.timings.steps += 1;
        if self.reward.is_some() {
            self.learned_rewards(py, &mut rw)?;
        }
        drop(rw);
        let (fin_s, fin_f) = if same_step && ended { self.restart_ended(py, &states, &frames)? } else { (None, None) };
        Ok((states, frames, rewards, scores, success, truncated, fin_s, fin_f))
    }

    /// Where `step`'s wall time went since the env was made, summed over its calls: a dict of
    /// `steps` (calls), `env_step_s` (physics, state vectors and, with `pixels`, the observation
    /// frames), `reward_render_s` (frames rendered at the reward model's size for it) and
    /// `reward_model_s` (the learned reward of those frames); the last two are 0 without a model.
    fn step_timings<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let t = self.timings;
        let d = PyDict::new(py);
        d.set_item("steps", t.steps)?;
        d.set_item("env_step_s", t.env_step.as_secs_f64())?;
        d.set_item("reward_render_s", t.reward_render.as_secs_f64())?;
        d.set_item("reward_model_s", t.reward_model.as_secs_f64())?;
        Ok(d)
    }

    /// Every env's current frame, without stepping: uint8 `(n, frame_size, frame_size, 3)`.
    fn render<'py>(&mut self, py: Python<'py>) -> VirlResult<Frames<'py>> {
        let (states, frames) = (self.new_states(py), self.new_frames(py));
        let (mut s_rw, mut f_rw) = (writable(&states)?, writable(&frames)?);
        let (s, f) = (slice(&mut s_rw)?, slice(&mut f_rw)?);
        let (none, size) = (vec![false; self.n()], self.frame_size);
        // A reset with an all-false mask only observes.
        py.detach(|| self.vec.reset(Some(&none), None, s, Some((f, size))))?;
        drop(f_rw);
        Ok(frames)
    }

    /// Every env's ground-truth boxes of the current frame, as in `Env.object_boxes`.
    fn object_boxes<'py>(&self, py: Python<'py>) -> VirlResult<Bound<'py, PyList>> {
        let dicts = self.vec.envs().iter().map(|e| boxes_dict(py, &e.object_boxes(self.frame_size)));
        Ok(PyList::new(py, dicts.collect::<VirlResult<Vec<_>>>()?)?)
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.n()
    }
    #[getter]
    fn frame_size(&self) -> u32 {
        self.frame_size
    }
    #[getter]
    fn pixels(&self) -> bool {
        self.pixels
    }
    #[getter]
    fn spec(&self) -> PyEnvSpec {
        PyEnvSpec(self.vec.spec().clone())
    }
    #[getter]
    fn config(&self) -> PyEnvConfig {
        PyEnvConfig(self.vec.envs()[0].config().clone())
    }
}

/// Writable views of the per-step output arrays.
struct StepViews<'py> {
    states: numpy::PyReadwriteArray2<'py, f32>,
    frames: Option<numpy::PyReadwriteArray4<'py, u8>>,
    rewards: numpy::PyReadwriteArray1<'py, f32>,
    scores: numpy::PyReadwriteArray1<'py, f32>,
    success: numpy::PyReadwriteArray1<'py, bool>,
    truncated: numpy::PyReadwriteArray1<'py, bool>,
}

impl<'py> StepViews<'py> {
    fn new(
        states: &States<'py>,
        frames: &Option<Frames<'py>>,
        rewards: &Floats<'py>,
        scores: &Floats<'py>,
        success: &Flags<'py>,
        truncated: &Flags<'py>,
    ) -> VirlResult<Self> {
        Ok(Self {
            states: writable(states)?,
            frames: frames.as_ref().map(writable).transpose()?,
            rewards: writable(rewards)?,
            scores: writable(scores)?,
            success: writable(success)?,
            truncated: writable(truncated)?,
        })
    }

    fn buffers(&mut self, size: u32) -> VirlResult<(VecStepBuffers<'_>, &mut [bool])> {
        let frames = self.frames.as_mut().map(slice).transpose()?;
        Ok((
            VecStepBuffers {
                states: slice(&mut self.states)?,
                frames: frames.map(|f| (f, size)),
                rewards: slice(&mut self.rewards)?,
                scores: slice(&mut self.scores)?,
                truncated: slice(&mut self.truncated)?,
                final_states: None,
            },
            slice(&mut self.success)?,
        ))
    }
}

/// One batched step without autoreset, plus every env's success flag; returns whether any
/// env's episode ended. (Rust's `AutoReset::SameStep` keeps final states but not final frames,
/// so same-step autoreset is done by [`PyVecEnv::restart_ended`].)
fn step_batch(vec: &mut VecEnv, actions: &[f32], out: VecStepBuffers<'_>, success: &mut [bool]) -> VirlResult<bool> {
    vec.step(actions, AutoReset::Disabled, out)?;
    for (ok, env) in success.iter_mut().zip(vec.envs()) {
        *ok = env.is_success();
    }
    Ok(vec.envs().iter().any(|e| e.is_over()))
}
