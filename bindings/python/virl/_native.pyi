"""Type stubs of the native extension ``virl._native`` (checked by ``mypy.stubtest``)."""

from collections.abc import Callable
from typing import Any, final

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "BUILTIN_ENCODERS",
    "COLOURS",
    "DEBRIS_SHAPES",
    "EMBODIMENTS",
    "LAYOUTS",
    "MAX_DEBRIS",
    "METHODS",
    "REWARDS",
    "VARIANTS",
    "Env",
    "EnvConfig",
    "EnvSpec",
    "RewardModel",
    "VecEnv",
    "__version__",
    "eval_reward",
    "fit_reward",
    "generate_demos",
    "pretrain",
    "read_video",
    "rollout",
]

__version__: str
MAX_DEBRIS: int
EMBODIMENTS: list[str]
VARIANTS: list[str]
LAYOUTS: list[str]
DEBRIS_SHAPES: list[str]
COLOURS: list[str]
REWARDS: list[str]
BUILTIN_ENCODERS: list[str]
METHODS: list[str]

def generate_demos(
    out: str,
    embodiments: list[str],
    debris: list[int],
    variant: str,
    episodes: int,
    valid_fraction: float,
    size: int,
    seed: int,
    max_steps: int | None = None,
    progress: Any = None,
) -> str: ...
def read_video(path: str) -> tuple[NDArray[np.uint8], str | None]: ...
def pretrain(
    spec_json: str, progress: Callable[[int, int, float, str | None], object] | None = None
) -> str: ...
def fit_reward(spec_json: str) -> str: ...
def eval_reward(spec_json: str) -> str: ...
def rollout(spec_json: str) -> str: ...

@final
class RewardModel:
    """A learned reward: an encoder folder of any method or ``builtin:NAME``, shared by the envs
    it is attached to. ``method`` (``"virl"``, ``"xirl"``, ...) refuses a folder of another method
    (``"virl"`` takes either VIRL graph, ``virl`` or ``virl-no-agent``).
    ``boxes`` are dicts as ``Env.object_boxes()`` returns. ``device``: candle's device for the
    model (``"cpu"``, ``"cuda"``, ``"cuda:1"``, ``"metal"``; a GPU needs virl built with it)."""

    def __new__(
        cls,
        encoder: str,
        missed_detection_p: float = 0.0,
        seed: int = 0,
        method: str | None = None,
        device: str = "cpu",
    ) -> RewardModel: ...
    def rewards(self, frames: NDArray[np.uint8], boxes: list[dict[str, Any]]) -> NDArray[np.float32]: ...
    def embed(self, frames: NDArray[np.uint8], boxes: list[dict[str, Any]]) -> NDArray[np.float32]: ...
    def goal(self) -> dict[str, Any]: ...
    @property
    def source(self) -> str: ...
    @property
    def image_size_px(self) -> int: ...
    @property
    def render_size_px(self) -> int: ...
    @property
    def embedding_dim(self) -> int: ...
    @property
    def method(self) -> str: ...

@final
class EnvSpec:
    """Shapes, bounds and episode length derived from an ``EnvConfig`` (Rust ``EnvSpec``)."""

    @property
    def action_dim(self) -> int: ...
    @property
    def action_low(self) -> list[float]: ...
    @property
    def action_high(self) -> list[float]: ...
    @property
    def state_dim(self) -> int: ...
    @property
    def state_low(self) -> list[float]: ...
    @property
    def state_high(self) -> list[float]: ...
    @property
    def max_episode_steps(self) -> int: ...
    @property
    def steps_per_second(self) -> int: ...
    @property
    def substeps(self) -> int: ...
    @property
    def num_debris(self) -> int: ...
    @property
    def num_objects(self) -> int: ...

@final
class EnvConfig:
    """Everything that defines an environment; ``None`` takes the Rust default. Names are the
    lowercase Rust enum names; a bad name or range raises ``virl.ConfigError``."""

    def __new__(
        cls,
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
    ) -> EnvConfig: ...
    def spec(self) -> EnvSpec: ...
    def to_dict(self) -> dict[str, Any]: ...
    def __getnewargs_ex__(self) -> tuple[tuple[()], dict[str, Any]]: ...
    @property
    def embodiment(self) -> str: ...
    @property
    def num_debris(self) -> int: ...
    @property
    def layout(self) -> str: ...
    @property
    def variant(self) -> str: ...
    @property
    def reward(self) -> str: ...
    @property
    def max_episode_steps(self) -> int | None: ...

@final
class Env:
    """One environment rendering ``frame_size`` px frames. ``step`` takes float32 ``(action_dim,)``
    and returns ``(reward, eval_score, truncated)``; arrays returned are fresh."""

    def __new__(cls, config: EnvConfig, frame_size: int) -> Env: ...
    def reset(self, seed: int | None = None) -> None: ...
    def step(self, action: NDArray[np.float32]) -> tuple[float, float, bool]: ...
    def state(self) -> NDArray[np.float32]: ...
    def render(self) -> NDArray[np.uint8]: ...
    def object_boxes(self) -> dict[str, Any]: ...
    def set_reward_model(self, model: RewardModel | None = None) -> None: ...
    @property
    def last_env_reward(self) -> float: ...
    @property
    def eval_score(self) -> float: ...
    @property
    def is_success(self) -> bool: ...
    @property
    def steps(self) -> int: ...
    @property
    def is_over(self) -> bool: ...
    @property
    def frame_size(self) -> int: ...
    @property
    def spec(self) -> EnvSpec: ...
    @property
    def config(self) -> EnvConfig: ...

@final
class VecEnv:
    """``num_envs`` environments (env ``i`` seeded ``seed + i``) stepped in parallel with the GIL
    released. ``step`` returns ``(states, frames, rewards, scores, success, truncated,
    final_states, final_frames)``: frames only with ``pixels``, finals only with ``same_step``."""

    def __new__(
        cls,
        config: EnvConfig,
        num_envs: int,
        seed: int,
        frame_size: int,
        pixels: bool,
    ) -> VecEnv: ...
    def reset(
        self,
        mask: NDArray[np.bool_] | None = None,
        seeds: NDArray[np.uint64] | None = None,
    ) -> tuple[NDArray[np.float32], NDArray[np.uint8] | None]: ...
    def step(
        self, actions: NDArray[np.float32], same_step: bool = False
    ) -> tuple[
        NDArray[np.float32],
        NDArray[np.uint8] | None,
        NDArray[np.float32],
        NDArray[np.float32],
        NDArray[np.bool_],
        NDArray[np.bool_],
        NDArray[np.float32] | None,
        NDArray[np.uint8] | None,
    ]: ...
    def render(self) -> NDArray[np.uint8]: ...
    def step_timings(self) -> dict[str, float]: ...
    def object_boxes(self) -> list[dict[str, Any]]: ...
    def set_reward_model(self, model: RewardModel | None = None) -> None: ...
    @property
    def last_env_rewards(self) -> NDArray[np.float32]: ...
    @property
    def num_envs(self) -> int: ...
    @property
    def frame_size(self) -> int: ...
    @property
    def pixels(self) -> bool: ...
    @property
    def spec(self) -> EnvSpec: ...
    @property
    def config(self) -> EnvConfig: ...
