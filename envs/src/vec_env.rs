//! N environments stepped in parallel with rayon, writing into caller-provided buffers.
//!
//! With one thread in rayon's pool (`RAYON_NUM_THREADS=1`, as SAC runs and the benchmark's jobs
//! set it) the envs are stepped on the calling thread instead: a one-thread pool only hands the
//! work to its own thread while the caller waits, and waking that thread after the caller did
//! something else (a policy's forward pass, a learned reward) took up to 4 ms a step on a
//! loaded 2-core machine, several times the physics of four envs (`virl/README.md`). Each env is independent, so the
//! results are the same either way.

use crate::config::EnvConfig;
use crate::env::SweepToGoalEnv;
use crate::error::{EnvError, Result};
use crate::spec::EnvSpec;
use rayon::prelude::*;

/// What happens to an environment whose episode ends during `step`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AutoReset {
    /// Nothing: the caller resets it (TorchRL's preferred mode, with a reset mask).
    Disabled,
    /// It is reset within the same step: `states`/`frames` hold the first observation of the new
    /// episode, `final_states` the last one of the old; reward, score and `truncated` describe the
    /// step that ended the old episode (gymnasium's `SAME_STEP`).
    SameStep,
}

/// Output buffers of one batched step. Lengths: `n` for the per-env vectors,
/// `n * state_dim` for states, `n * size * size * 3` for frames.
#[derive(Debug)]
pub struct VecStepBuffers<'a> {
    /// State vectors after the step.
    pub states: &'a mut [f32],
    /// Frames after the step, if wanted, with their size.
    pub frames: Option<(&'a mut [u8], u32)>,
    /// Rewards.
    pub rewards: &'a mut [f32],
    /// Scores.
    pub scores: &'a mut [f32],
    /// Truncation flags.
    pub truncated: &'a mut [bool],
    /// With [`AutoReset::SameStep`]: the final state of every env that ended (others untouched).
    pub final_states: Option<&'a mut [f32]>,
}

/// A batch of environments sharing one config.
#[derive(Debug)]
pub struct VecEnv {
    envs: Vec<SweepToGoalEnv>,
    spec: EnvSpec,
}

fn check_len(what: &'static str, got: usize, expected: usize) -> Result<()> {
    if got == expected {
        Ok(())
    } else {
        Err(EnvError::BufferSize { what, expected, got })
    }
}

/// `buf` in `n` rows of `len` entries, each `Some`, or `n` times `None` without a buffer.
fn rows<T>(buf: Option<&mut [T]>, len: usize, n: usize) -> Vec<Option<&mut [T]>> {
    match buf {
        Some(b) => b.chunks_mut(len.max(1)).map(Some).collect(),
        None => (0..n).map(|_| None).collect(),
    }
}

/// `f` on every item: in parallel on rayon's pool when it has more than one thread, else in
/// order on the calling thread (module docs). Errors as `try_for_each`'s.
fn try_for_each_env<T: Send>(items: Vec<T>, f: impl Fn(T) -> Result<()> + Sync + Send) -> Result<()> {
    if items.len() > 1 && rayon::current_num_threads() > 1 {
        items.into_par_iter().try_for_each(f)
    } else {
        items.into_iter().try_for_each(f)
    }
}

impl VecEnv {
    /// `num_envs` environments; env `i` is reset with `seed + i`.
    pub fn new(cfg: EnvConfig, num_envs: usize, seed: u64) -> Result<Self> {
        if num_envs == 0 {
            return Err(EnvError::InvalidConfig("num_envs must be at least 1".into()));
        }
        let mut envs = Vec::with_capacity(num_envs);
        for i in 0..num_envs {
            let mut e = SweepToGoalEnv::new(cfg.clone())?;
            e.reset(Some(seed.wrapping_add(i as u64)));
            envs.push(e);
        }
        let spec = envs[0].spec().clone();
        Ok(Self { envs, spec })
    }

    /// Number of environments.
    pub fn num_envs(&self) -> usize {
        self.envs.len()
    }

    /// The shared spec.
    pub fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    /// The environments, e.g. to read boxes or poses.
    pub fn envs(&self) -> &[SweepToGoalEnv] {
        &self.envs
    }

    /// Resets the environments where `mask` is true (all when `None`). With `seeds`, env `i` is
    /// reseeded with `seeds[i]`. Writes every env's state (and frame) afterwards.
    pub fn reset(
        &mut self,
        mask: Option<&[bool]>,
        seeds: Option<&[u64]>,
        states: &mut [f32],
        frames: Option<(&mut [u8], u32)>,
    ) -> Result<()> {
        let n = self.envs.len();
        if let Some(m) = mask {
            check_len("reset mask", m.len(), n)?;
        }
        if let Some(s) = seeds {
            check_len("seeds", s.len(), n)?;
        }
        let sd = self.spec.state_dim;
        check_len("states", states.len(), n * sd)?;
        let (frames, size) = split_frames(frames, n)?;
        let frames = rows(frames, (size as usize).pow(2) * 3, n);
        let items: Vec<_> = self.envs.iter_mut().enumerate().zip(states.chunks_mut(sd)).zip(frames).collect();
        try_for_each_env(items, |(((i, env), state), frame)| {
            if mask.is_none_or(|m| m[i]) {
                env.reset(seeds.map(|s| s[i]));
            }
            env.state_into(state)?;
            match frame {
                Some(f) => env.render_into(size, f),
                None => Ok(()),
            }
        })
    }

    /// Steps every environment with its row of `actions` (`n * action_dim`, row-major).
    /// Every action is checked before any environment moves, so a bad batch changes nothing.
    pub fn step(&mut self, actions: &[f32], autoreset: AutoReset, out: VecStepBuffers<'_>) -> Result<()> {
        let n = self.envs.len();
        let (ad, sd) = (self.spec.action_dim, self.spec.state_dim);
        check_len("actions", actions.len(), n * ad)?;
        if let Some((index, &value)) = actions.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(EnvError::NonFiniteAction { index, value });
        }
        check_len("states", out.states.len(), n * sd)?;
        check_len("rewards", out.rewards.len(), n)?;
        check_len("scores", out.scores.len(), n)?;
        check_len("truncated", out.truncated.len(), n)?;
        if let Some(f) = &out.final_states {
            check_len("final states", f.len(), n * sd)?;
        }
        if autoreset == AutoReset::Disabled {
            if let Some(i) = self.envs.iter().position(|e| e.is_over()) {
                return Err(EnvError::EpisodeOver { steps: self.envs[i].steps() });
            }
        }
        let (frames, size) = split_frames(out.frames, n)?;
        let frames = rows(frames, (size as usize).pow(2) * 3, n);
        let finals = rows(out.final_states, sd, n);
        let items: Vec<_> = self
            .envs
            .iter_mut()
            .zip(actions.chunks(ad))
            .zip(out.states.chunks_mut(sd))
            .zip(out.rewards.iter_mut())
            .zip(out.scores.iter_mut())
            .zip(out.truncated.iter_mut())
            .zip(frames)
            .zip(finals)
            .collect();
        try_for_each_env(items, |(((((((env, action), state), reward), score), truncated), frame), fin)| {
            if env.is_over() {
                // Only reachable with SameStep after an external change; start afresh.
                env.reset(None);
            }
            let o = env.step(action)?;
            *reward = o.reward;
            *score = o.eval_score;
            *truncated = o.truncated;
            if o.truncated && autoreset == AutoReset::SameStep {
                if let Some(f) = fin {
                    env.state_into(f)?;
                }
                env.reset(None);
            }
            env.state_into(state)?;
            match frame {
                Some(f) => env.render_into(size, f),
                None => Ok(()),
            }
        })
    }
}

fn split_frames(frames: Option<(&mut [u8], u32)>, n: usize) -> Result<(Option<&mut [u8]>, u32)> {
    match frames {
        Some((buf, size)) => {
            if !crate::render::FRAME_SIZE_RANGE.contains(&size) {
                return Err(EnvError::FrameSize(size));
            }
            check_len("frames", buf.len(), n * (size as usize).pow(2) * 3)?;
            Ok((Some(buf), size))
        }
        None => Ok((None, 0)),
    }
}
