"""``SweepToGoalEnv``: one Sweep-to-Goal environment as a ``gymnasium.Env``.

Physics, reward, score, truncation, rendering and the spec all live in Rust
(``virl._native.Env``); this class only adapts them to gymnasium.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import EzPickle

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

__all__ = ["SweepToGoalEnv"]

#: The constructor keywords that are fields of the native ``EnvConfig`` (the rest configure the
#: gymnasium wrapper: observation, frame size, render mode, boxes, autoreset).
CONFIG_FIELDS = (
    "embodiment",
    "num_debris",
    "layout",
    "variant",
    "debris_shape",
    "debris_colour",
    "goal_colour",
    "target_shape",
    "same_shape_k",
    "reward",
    "max_episode_steps",
)


#: ``reward=`` values beside the native reward kinds (``dense``, ``sparse``): ``"env"`` is the
#: environment's own (dense) reward; ``"learned"`` the learned reward of an encoder folder of any
#: method (VIRL, XIRL, TCN, LIFS, GraphIRL); ``"virl"`` the same, refusing an encoder of another
#: method than VIRL (either graph: ``virl`` or ``virl-no-agent``).
LEARNED_REWARDS = {"virl": "virl", "learned": None}
ENV_REWARD = "env"


def native_config(kwargs: dict[str, Any]) -> _native.EnvConfig:
    """The native config from a constructor's keywords (``None`` takes the Rust default)."""
    fields = {k: kwargs[k] for k in CONFIG_FIELDS}
    if fields["reward"] == ENV_REWARD or fields["reward"] in LEARNED_REWARDS:
        fields["reward"] = None  # the environment's default (dense) reward
    return _native.EnvConfig(**fields)


def reward_model(
    config: _native.EnvConfig,
    reward: str | None,
    encoder: str | None,
    missed_detection_p: float,
    device: str = "cpu",
) -> _native.RewardModel | None:
    """The learned reward for ``reward="virl"`` or ``"learned"``: ``encoder`` (a folder or
    ``builtin:NAME``), by default the built-in (VIRL) encoder that never saw this embodiment; None
    for any other reward."""
    if reward not in LEARNED_REWARDS:
        if encoder is not None:
            raise ConfigError(
                f'encoder={encoder!r} is only used with reward="virl" or "learned" (reward is {reward!r})'
            )
        return None
    method = LEARNED_REWARDS[reward]
    spec = encoder or f"builtin:{config.embodiment}"
    return _native.RewardModel(spec, missed_detection_p, method=method, device=device)


class SweepToGoalEnv(gym.Env[ObsType, np.ndarray], EzPickle):
    """Sweep the debris into the goal zone at the top of the arena.

    Config arguments (``embodiment``, ``num_debris``, ``layout``, ``variant``, ``debris_shape``,
    ``debris_colour``, ``goal_colour``, ``target_shape``, ``same_shape_k``,
    ``max_episode_steps``) are those of ``virl._native.EnvConfig``; ``None`` takes the Rust default.
    Episodes end by truncation only, after ``max_episode_steps`` steps (from the native spec:
    100, long stick 50, unless set).

    Args:
        observation: ``"state"`` (float32 state vector), ``"pixels"`` (uint8 RGB frame) or
            ``"both"`` (a Dict space with keys ``"state"`` and ``"pixels"``).
        frame_size: side of the rendered frames in pixels (observations and ``render()``).
        render_mode: ``None`` or ``"rgb_array"``.
        with_boxes: add ``info["object_boxes"]``, the ground-truth boxes of the current frame.
        reward: ``"env"`` (default: the environment's dense reward), ``"dense"``, ``"sparse"``,
            ``"learned"``: the learned reward of the frame after each step, computed in Rust by an
            encoder of any method with the simulator's boxes (the environment's reward is then in
            ``info["env_reward"]``), or ``"virl"``: the same, for a VIRL encoder only (``virl`` or
            ``virl-no-agent``).
        encoder: with a learned reward, an encoder folder (``virl pretrain --out``, any
            ``--method``) or ``"builtin:NAME"``; default ``"builtin:<embodiment>"``, the built-in
            VIRL encoder that never saw this embodiment (cross-embodiment, as in the paper).
        missed_detection_p: with a learned reward, the chance that each object's crop is zeroed
            (the paper's missed-detection ablation).
        device: with a learned reward, candle's device for its encoder (``"cpu"``, ``"cuda"``,
            ``"cuda:1"``, ``"metal"``; a GPU needs virl built with that cargo feature).

    ``info`` always carries ``eval_score`` (fraction of counted debris entirely in the goal) and
    ``is_success`` (score 1), and with a learned reward after a step ``env_reward``. Pickling
    rebuilds the environment from its arguments.
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": None}  # noqa: RUF012

    def __init__(
        self,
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
        encoder: str | None = None,
        missed_detection_p: float = 0.0,
        device: str = "cpu",
    ) -> None:
        kwargs = dict(locals())
        kwargs.pop("self")
        EzPickle.__init__(self, **kwargs)
        self.observation = check_observation(observation)
        check_render_mode(render_mode)
        self.config = native_config(kwargs)
        self.native = _native.Env(self.config, frame_size)
        self.reward_model = reward_model(self.config, reward, encoder, missed_detection_p, device)
        self.native.set_reward_model(self.reward_model)
        self.native_spec = self.native.spec
        self.render_mode = render_mode
        self.with_boxes = with_boxes
        self.metadata = {**self.metadata, "render_fps": self.native_spec.steps_per_second}
        self.observation_space = observation_space(self.native_spec, self.observation, frame_size)
        self.action_space = action_space(self.native_spec)

    @property
    def max_episode_steps(self) -> int:
        """Steps before truncation (from the native spec)."""
        return self.native_spec.max_episode_steps

    def _observe(self) -> ObsType:
        states = self.native.state() if self.observation != "pixels" else None
        frames = self.native.render() if self.observation != "state" else None
        return compose(self.observation, states, frames)  # type: ignore[arg-type]

    def _info(self, stepped: bool = False) -> dict[str, Any]:
        info: dict[str, Any] = {
            "eval_score": self.native.eval_score,
            "is_success": self.native.is_success,
        }
        if stepped and self.reward_model is not None:
            info["env_reward"] = self.native.last_env_reward
        if self.with_boxes:
            info["object_boxes"] = self.native.object_boxes()
        return info

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[ObsType, dict[str, Any]]:
        """Starts an episode; a seed restarts the environment's random stream."""
        super().reset(seed=seed)
        self.native.reset(seed)
        return self._observe(), self._info()

    def step(self, action: Any) -> tuple[ObsType, float, bool, bool, dict[str, Any]]:
        """One step; raises ``virl.ActionError`` for a malformed or non-finite action and
        ``virl.EpisodeOverError`` after truncation without a reset."""
        reward, _score, truncated = self.native.step(as_action_array(action))
        return self._observe(), float(reward), False, bool(truncated), self._info(stepped=True)

    def render(self) -> np.ndarray | None:  # type: ignore[override]
        """The current frame (``render_mode="rgb_array"``), else None."""
        if self.render_mode == "rgb_array":
            return self.native.render()
        return None
