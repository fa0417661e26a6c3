"""Observation and action spaces derived from the native spec (never restated here)."""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from gymnasium import spaces

from virl._native import EnvSpec
from virl.errors import ActionError, ConfigError

#: What an environment observes: the state vector, the frame, or both in a Dict space.
Observation = Literal["state", "pixels", "both"]
OBSERVATIONS: tuple[Observation, ...] = ("state", "pixels", "both")
RENDER_MODES: tuple[str, ...] = ("rgb_array",)

ObsType = np.ndarray | dict[str, np.ndarray]


def check_observation(observation: str) -> Observation:
    """Checks an ``observation`` argument."""
    if observation not in OBSERVATIONS:
        raise ConfigError(f"unknown observation {observation!r}; expected one of: {', '.join(OBSERVATIONS)}")
    return observation  # type: ignore[return-value]


def check_render_mode(render_mode: str | None) -> None:
    """Checks a ``render_mode`` argument."""
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise ConfigError(
            f"unsupported render_mode {render_mode!r}; expected None or one of: {', '.join(RENDER_MODES)}"
        )


def state_space(spec: EnvSpec) -> spaces.Box:
    """The state vector's space (float32, ``(state_dim,)``, bounds from the spec)."""
    low = np.asarray(spec.state_low, dtype=np.float32)
    high = np.asarray(spec.state_high, dtype=np.float32)
    return spaces.Box(low, high, dtype=np.float32)


def pixels_space(frame_size: int) -> spaces.Box:
    """An RGB frame's space (uint8, ``(frame_size, frame_size, 3)``)."""
    return spaces.Box(0, 255, shape=(frame_size, frame_size, 3), dtype=np.uint8)


def observation_space(spec: EnvSpec, observation: Observation, frame_size: int) -> spaces.Space[Any]:
    """The single-env observation space."""
    if observation == "state":
        return state_space(spec)
    if observation == "pixels":
        return pixels_space(frame_size)
    return spaces.Dict({"state": state_space(spec), "pixels": pixels_space(frame_size)})


def action_space(spec: EnvSpec) -> spaces.Box:
    """The single-env action space (float32, bounds from the spec)."""
    low = np.asarray(spec.action_low, dtype=np.float32)
    high = np.asarray(spec.action_high, dtype=np.float32)
    return spaces.Box(low, high, dtype=np.float32)


def as_action_array(action: Any) -> np.ndarray:
    """Any real-valued array-like as a contiguous float32 array; shape is checked natively."""
    if isinstance(action, np.ndarray) and action.dtype == np.float32 and action.flags.c_contiguous:
        return action  # the hot path: nothing to convert
    try:
        arr = np.asarray(action)
    except (ValueError, TypeError) as e:
        raise ActionError(f"action is not an array of numbers: {e}") from e
    if arr.dtype.kind not in "fiu":
        raise ActionError(f"action must hold real numbers; got dtype {arr.dtype}")
    # Values beyond float32's range become inf, which the native check then rejects.
    with np.errstate(over="ignore"):
        return np.ascontiguousarray(arr, dtype=np.float32)


def compose(observation: Observation, states: np.ndarray, frames: np.ndarray | None) -> ObsType:
    """The observation from a native call's states and frames."""
    if observation == "state":
        return states
    assert frames is not None
    if observation == "pixels":
        return frames
    return {"state": states, "pixels": frames}
