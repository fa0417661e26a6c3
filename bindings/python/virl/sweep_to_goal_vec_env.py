"""``SweepToGoalVecEnv``: a native batch of environments as a ``gymnasium.vector.VectorEnv``.

Each ``step`` is one call into Rust that steps and renders every environment in parallel with
the GIL released, returning fresh numpy arrays.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.utils import EzPickle
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from virl import _native
from virl.errors import ConfigError
from virl.spaces import (
    ObsType,
    action_space,
    as_action_array,
    check_observation,
    check_render_mode,
    compose,
    observation_space,
)
from virl.sweep_to_goal_env import native_config, reward_model

__all__ = ["SweepToGoalVecEnv"]

_AUTORESET_MODES = (AutoresetMode.DISABLED, AutoresetMode.SAME_STEP)


def _autoreset_mode(mode: AutoresetMode | str) -> AutoresetMode:
    """An ``AutoresetMode``, or its name or value in any case (``"same_step"``, ``"Disabled"``)."""
    key = str(getattr(mode, "value", mode)).lower().replace("_", "")
    for m in _AUTORESET_MODES:
        if key == m.value.lower():
            return m
    raise ConfigError(
        f"autoreset_mode {mode!r} is not supported; expected one of: "
        + ", ".join(f"AutoresetMode.{m.name}" for m in _AUTORESET_MODES)
    )


class SweepToGoalVecEnv(VectorEnv[ObsType, np.ndarray, np.ndarray], EzPickle):
    """``num_envs`` Sweep-to-Goal environments sharing one config, stepped in Rust.

    Takes the arguments of :class:`virl.SweepToGoalEnv` plus:

    Args:
        num_envs: batch size.
        autoreset_mode: ``AutoresetMode.DISABLED`` (default; reset ended envs with
            ``reset(options={"reset_mask": mask})``, as TorchRL does) or ``AutoresetMode.SAME_STEP``
            (ended envs restart within ``step``; their last observation is in
            ``info["final_obs"]`` and last info in ``info["final_info"]``, gymnasium-style).

    ``reset(seed=s)`` seeds env ``i`` with ``s + i``; a sequence of seeds seeds each env.
    With ``reward="virl"`` the rewards are the learned reward of every env's new frame, computed
    in one Rust batch, and ``info["env_reward"]`` holds the environments' own.
    ``info`` carries ``eval_score`` (float32, ``(n,)``) and ``is_success`` (bool, ``(n,)``) with
    gymnasium's ``_key`` masks, and with ``with_boxes`` ``object_boxes``: one dict per env as in
    ``SweepToGoalEnv``.
    """

    metadata: dict[str, Any] = {  # noqa: RUF012
        "render_modes": ["rgb_array"],
        "render_fps": None,
        "autoreset_mode": AutoresetMode.DISABLED,
    }

    def __init__(
        self,
        num_envs: int = 1,
        *,
        embodiment: str | None = None,
        num_debris: int | None = None,
        layout: str | None = None,
        variant: str | None = None,
        debris_shape: str | None = None,
        debris_colour: str | None = None,
        goal_colour: str | None = None,
        target_shape: str | None = None,
        same_shape_k: int | None = None,
        reward: str | None = None,
        max_episode_steps: int | None = None,
        observation: str = "state",
        frame_size: int = 112,
        render_mode: str | None = None,
        with_boxes: bool = False,
        autoreset_mode: AutoresetMode | str = AutoresetMode.DISABLED,
        encoder: str | None = None,
        missed_detection_p: float = 0.0,
        device: str = "cpu",
    ) -> None:
        kwargs = dict(locals())
        kwargs.pop("self")
        EzPickle.__init__(self, **kwargs)
        self.observation = check_observation(observation)
        check_render_mode(render_mode)
        self.autoreset_mode = _autoreset_mode(autoreset_mode)
        self.config = native_config(kwargs)
        self.native = _native.VecEnv(self.config, num_envs, 0, frame_size, self.observation != "state")
        self.reward_model = reward_model(self.config, reward, encoder, missed_detection_p, device)
        self.native.set_reward_model(self.reward_model)
        self.native_spec = self.native.spec
        self.num_envs = num_envs
        self.render_mode = render_mode
        self.with_boxes = with_boxes
        self.metadata = {
            **self.metadata,
            "render_fps": self.native_spec.steps_per_second,
            "autoreset_mode": self.autoreset_mode,
        }
        self.single_observation_space = observation_space(self.native_spec, self.observation, frame_size)
        self.single_action_space = action_space(self.native_spec)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        # The "_key" masks of keys every env reports: shared, so read-only.
        self._every_env = np.ones(num_envs, dtype=bool)
        self._every_env.flags.writeable = False

    @property
    def max_episode_steps(self) -> int:
        """Steps before truncation (from the native spec)."""
        return self.native_spec.max_episode_steps

    def _seeds(self, seed: int | list[int] | np.ndarray | None) -> np.ndarray | None:
        if seed is None:
            return None
        if isinstance(seed, (int, np.integer)):
            return np.arange(self.num_envs, dtype=np.uint64) + np.uint64(seed)
        return np.asarray(seed, dtype=np.uint64)

    def _boxes(self, info: dict[str, Any]) -> dict[str, Any]:
        if self.with_boxes:
            info["object_boxes"] = tuple(self.native.object_boxes())
            info["_object_boxes"] = self._every_env
        return info

    def reset(
        self,
        *,
        seed: int | list[int] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[ObsType, dict[str, Any]]:
        """Resets every env, or those where ``options["reset_mask"]`` is true; returns the
        observation of every env."""
        super().reset(seed=seed if isinstance(seed, int) else None)
        mask = None
        if options is not None and options.get("reset_mask") is not None:
            mask = np.ascontiguousarray(options["reset_mask"], dtype=bool)
        states, frames = self.native.reset(mask, self._seeds(seed))
        return compose(self.observation, states, frames), self._boxes({})

    def step(self, actions: Any) -> tuple[ObsType, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Steps every env once (one native call, GIL released)."""
        same_step = self.autoreset_mode == AutoresetMode.SAME_STEP
        states, frames, rewards, scores, success, truncated, fin_s, fin_f = self.native.step(
            as_action_array(actions), same_step
        )
        obs = compose(self.observation, states, frames)
        terminated = np.zeros(self.num_envs, dtype=bool)
        info: dict[str, Any] = {
            "eval_score": scores,
            "_eval_score": self._every_env,
            "is_success": success,
            "_is_success": self._every_env,
        }
        if self.reward_model is not None:
            info["env_reward"] = self.native.last_env_rewards
            info["_env_reward"] = self._every_env
        if same_step and truncated.any():
            assert fin_s is not None
            final_obs = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(truncated):
                final_obs[i] = compose(
                    self.observation,
                    fin_s[i],
                    None if fin_f is None else fin_f[i],
                )
            info["final_obs"] = final_obs
            info["_final_obs"] = truncated
            info["final_info"] = {
                "eval_score": scores,
                "_eval_score": truncated,
                "is_success": success,
                "_is_success": truncated,
            }
            info["_final_info"] = truncated
        return obs, rewards, terminated, truncated, self._boxes(info)

    def render(self) -> tuple[np.ndarray, ...] | None:
        """Every env's current frame (``render_mode="rgb_array"``), else None."""
        if self.render_mode == "rgb_array":
            return tuple(self.native.render())
        return None
