"""The ``make_*`` factories of SAC, in the shape of TorchRL's ``sota-implementations/sac/utils.py``:
environment (a native ``gym.make_vec`` vector env behind ``GymWrapper``, state stacked 3 frames),
collector, replay buffer, SAC agent (``TanhNormal`` actor, twin ``ValueOperator`` critics), loss
and target updater, optimisers. The config is the plain nested dict of :mod:`virl.rl.config`.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import torch
from tensordict.nn import InteractionType, TensorDictModule
from torch import nn, optim
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer, Unbounded
from torchrl.envs import (
    CatFrames,
    Compose,
    DoubleToFloat,
    EnvBase,
    GymWrapper,
    MultiStepTransform,
    RewardScaling,
    RewardSum,
    StepCounter,
    TransformedEnv,
)
from torchrl.envs.libs.gym import default_info_dict_reader
from torchrl.modules import MLP, BatchRenorm1d, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import CrossQLoss, LossModule, SACLoss, SoftUpdate

import virl  # noqa: F401  (registers the VIRL-SweepToGoal-* ids)
from virl.errors import ConfigError
from virl.rl.sort_debris import SortDebris

Config = dict[str, Any]

# ====================================================================
# Environment
# -----------


#: ``env.reward``: the env's own dense reward (``env``), its sparse reward (the fraction of debris
#: in the goal), or a learned one (``learned``: any method's encoder folder; ``virl``: a VIRL
#: encoder, ``builtin:<embodiment>`` or a folder).
REWARDS = ("env", "sparse", "learned", "virl")


def env_kwargs(cfg: Config, learned_reward: bool = True) -> dict[str, Any]:
    """Keywords for ``gym.make_vec``: the embodiment, extra ``env.kwargs`` and, for the training
    env (``learned_reward``), the reward of ``env.reward`` with its ``encoder=`` (the env's
    default, dense reward otherwise)."""
    env_cfg = cfg["env"]
    kwargs: dict[str, Any] = {"embodiment": env_cfg["embodiment"], **(env_cfg.get("kwargs") or {})}
    reward = env_cfg["reward"]
    if reward not in REWARDS:
        raise ValueError(f"env.reward must be one of {', '.join(REWARDS)}, got {reward!r}")
    if learned_reward and reward != "env":
        kwargs["reward"] = reward
        if reward in ("learned", "virl") and env_cfg.get("encoder"):
            kwargs["encoder"] = env_cfg["encoder"]
    return kwargs


def torch_device(cfg: Config) -> torch.device:
    """``device``: where the networks, the replay buffer and the updates live (``cpu``, ``cuda``,
    ``cuda:1``, ``mps``). The simulator and a learned reward run in Rust either way (see the
    Rust side's own ``device``); the env's tensors are moved to this device."""
    name = str(cfg.get("device", "cpu"))
    try:
        device = torch.device(name)
    except RuntimeError as e:
        raise ConfigError(f"device: {e}") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(
            f"device {name!r}: this torch sees no CUDA device (torch.cuda.is_available() is False)"
        )
    if device.type == "mps" and not torch.backends.mps.is_available():
        raise ConfigError(f"device {name!r}: this torch has no MPS backend available")
    return device


def env_maker(cfg: Config, num_envs: int, learned_reward: bool = True) -> GymWrapper:
    """The native vector env (autoreset disabled, as TorchRL prefers) with ``eval_score`` read
    from ``info`` into the tensordict (root and ``"next"``)."""
    kwargs = env_kwargs(cfg, learned_reward)
    venv = gym.make_vec(cfg["env"]["id"], num_envs=num_envs, autoreset_mode="disabled", **kwargs)
    env = GymWrapper(venv, device=torch_device(cfg))
    spec = {"eval_score": Unbounded(shape=(num_envs,), dtype=torch.float32)}
    env.set_info_dict_reader(default_info_dict_reader(["eval_score"], spec=spec))
    return env


def apply_env_transforms(
    env: GymWrapper,
    frame_stack: int,
    reward_scale: float = 1.0,
    reward_loc: float = 0.0,
    sort: bool = False,
) -> TransformedEnv:
    """Step counter, float32, episode return (of the env's reward), the reward the learner sees,
    ``reward * reward_scale + reward_loc`` (training env only), the debris slots sorted by
    distance to the goal (``sort``, :mod:`virl.rl.sort_debris`) and XIRL's 3-frame stack of the
    state vector (at a reset the first state fills the stack)."""
    transforms: list[Any] = [StepCounter(), DoubleToFloat(), RewardSum()]
    if reward_scale != 1.0 or reward_loc != 0.0:
        transforms.append(RewardScaling(loc=reward_loc, scale=reward_scale))
    if sort:
        spec = env._env.unwrapped.native_spec
        transforms.append(SortDebris(int(spec.num_debris), int(spec.state_dim)))
    if frame_stack > 1:
        transforms.append(CatFrames(N=frame_stack, dim=-1, in_keys=["observation"]))
    return TransformedEnv(env, Compose(*transforms))


def make_environment(cfg: Config) -> tuple[TransformedEnv, TransformedEnv]:
    """Training env (``collector.num_envs`` envs) and evaluation env (one env per evaluation
    episode, so an evaluation is a single batched rollout). Evaluation reports ``eval_score`` and
    uses the env's own reward for its returns, so it never pays for the learned reward."""
    stack = int(cfg["env"]["frame_stack"])
    scale = float(cfg["env"].get("reward_scale", 1.0))
    loc = float(cfg["env"].get("reward_loc", 0.0))
    sort = bool(cfg["env"].get("sort_debris", False))
    num_envs = int(cfg["collector"]["num_envs"])
    train_env = apply_env_transforms(env_maker(cfg, num_envs), stack, scale, loc, sort)
    eval_env = apply_env_transforms(
        env_maker(cfg, int(cfg["eval"]["episodes"]), learned_reward=False), stack, sort=sort
    )
    return train_env, eval_env


def _vec_env(env: EnvBase) -> Any:
    """The ``SweepToGoalVecEnv`` behind TorchRL's wrapper and transforms."""
    base = env.base_env if isinstance(env, TransformedEnv) else env
    return base._env.unwrapped  # type: ignore[union-attr]


def max_episode_steps(env: EnvBase) -> int:
    """Episode length, from the native spec behind the wrappers."""
    return int(_vec_env(env).max_episode_steps)


def step_timings(env: EnvBase) -> dict[str, float]:
    """Seconds the native vector env behind the wrappers spent in its steps since it was made:
    ``env_step_s`` (the simulator), ``reward_render_s`` and ``reward_model_s`` (the learned
    reward's frames and model; 0 with the env's reward), ``steps`` (batched step calls)."""
    return dict(_vec_env(env).native.step_timings())


# ====================================================================
# Collector and replay buffer
# ---------------------------


def make_collector(
    cfg: Config, train_env: EnvBase, policy: nn.Module, total_frames: int, init_random_frames: int
) -> Collector:
    """Single-process collector; uniform random actions for the first ``init_random_frames``.
    Both counts are rounded up to whole batches (TorchRL would do so anyway, with a warning)."""
    frames_per_batch = int(cfg["collector"]["num_envs"]) * int(cfg["collector"]["steps_per_batch"])

    def whole(n: int) -> int:
        return -(-n // frames_per_batch) * frames_per_batch

    return Collector(
        train_env,
        policy,
        frames_per_batch=frames_per_batch,
        total_frames=whole(total_frames),
        init_random_frames=whole(init_random_frames),
        device=torch_device(cfg),
        auto_register_policy_transforms=False,  # the actor is a plain MLP: no InitTracker needed
    )


def make_multi_step(cfg: Config) -> MultiStepTransform | None:
    """``optim.n_steps``-step returns (``None`` for 1): TorchRL's replay-buffer transform, applied
    to each collected batch (``[num_envs, time]``) before it is stored; it sums the discounted
    rewards up to an episode's end and writes ``steps_to_next_obs``, which the TD(0) estimator
    uses to discount the bootstrap by ``gamma ** steps``. It keeps the last ``n`` steps of each
    env between batches, so a stored transition lags ``n`` steps behind the env."""
    n = int(cfg["optim"].get("n_steps", 1))
    if n <= 1:
        return None
    return MultiStepTransform(n_steps=n, gamma=float(cfg["optim"]["gamma"]))


def make_replay_buffer(cfg: Config) -> TensorDictReplayBuffer:
    """Uniform replay over a ``LazyTensorStorage`` (no prefetch thread: determinism)."""
    return TensorDictReplayBuffer(
        storage=LazyTensorStorage(int(cfg["replay_buffer"]["size"]), device=torch_device(cfg)),
        batch_size=int(cfg["optim"]["batch_size"]),
    )


# ====================================================================
# Model
# -----


class TanhBoundedNormalParams(nn.Module):
    """Splits a net's output into ``loc`` and ``scale``; ``log_std`` is squashed by tanh into
    ``[log_std_min, log_std_max]`` (XIRL / pytorch_sac)."""

    def __init__(self, log_std_min: float, log_std_max: float) -> None:
        super().__init__()
        self.log_std_min = log_std_min
        self.log_std_max = log_std_max

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc, log_std = x.chunk(2, dim=-1)
        log_std = torch.tanh(log_std)
        log_std = self.log_std_min + 0.5 * (self.log_std_max - self.log_std_min) * (log_std + 1)
        return loc, log_std.exp()


def activation_class(name: str) -> type[nn.Module]:
    classes: dict[str, type[nn.Module]] = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU}
    if name not in classes:
        raise ValueError(f"network.activation must be one of {sorted(classes)}, got {name!r}")
    return classes[name]


class InputNorm(nn.Module):
    """``net(norm(cat(inputs)))``: the critic's inputs concatenated, then normalised."""

    def __init__(self, norm: nn.Module, net: nn.Module) -> None:
        super().__init__()
        self.norm = norm
        self.net = net

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        return self.net(self.norm(torch.cat(inputs, dim=-1)))


def batch_renorm_kwargs(net_cfg: Config) -> dict[str, Any]:
    return {"momentum": 0.01, "warmup_steps": int(net_cfg.get("batch_renorm_warmup", 10000))}


def critic_norm_kwargs(net_cfg: Config) -> dict[str, Any]:
    """``MLP`` keywords for the critics' hidden layers (``Linear -> Dropout -> norm -> act``):
    ``network.critic_norm`` null, ``layer_norm`` (DroQ with ``critic_dropout``) or
    ``batch_renorm`` (CrossQ)."""
    norm = net_cfg.get("critic_norm")
    hidden = [int(h) for h in net_cfg.get("critic_hidden_sizes") or net_cfg["hidden_sizes"]]
    kwargs: dict[str, Any] = {}
    if norm == "layer_norm":
        kwargs["norm_class"] = nn.LayerNorm
        kwargs["norm_kwargs"] = [{"normalized_shape": h} for h in hidden]
    elif norm == "batch_renorm":
        kwargs["norm_class"] = BatchRenorm1d
        kwargs["norm_kwargs"] = [{"num_features": h, **batch_renorm_kwargs(net_cfg)} for h in hidden]
    elif norm is not None:
        raise ValueError(f"network.critic_norm must be null, layer_norm or batch_renorm, got {norm!r}")
    dropout = net_cfg.get("critic_dropout")
    if dropout:
        kwargs["dropout"] = float(dropout)
    return kwargs


#: The unsaturated part of each action component (envs/src/embodiment.rs): the drive target speed
#: is ``clip(a0, -0.8, 0.8)``, the yaw rate ``clamp(40 * a1, -2.5, 2.5)`` (so ``|a1| > 0.0625`` is
#: all the same full turn), the finger target ``clip(pi/8 - a2, 0, pi/8)`` (``a2`` outside
#: ``[0, pi/8]`` is fully open or closed).
UNSATURATED_RANGE = {"drive": (-0.8, 0.8), "turn": (-2.5 / 40.0, 2.5 / 40.0), "grip": (0.0, math.pi / 8)}


def action_bounds(cfg: Config, action_spec: Any) -> tuple[torch.Tensor, torch.Tensor]:
    """The actor's ``TanhNormal`` bounds. ``env.action_range: full`` is the env's box
    ``[-1, 1]^|A|``; ``unsaturated`` bounds each component to the range where the env's command
    still changes (``UNSATURATED_RANGE``): every command the env can tell apart stays reachable,
    but the policy's noise and its tanh are spent where they make a difference (a full-range
    policy's turn is bang-bang for all but 6% of its range)."""
    low = action_spec.space.low.clone().float()
    high = action_spec.space.high.clone().float()
    kind = cfg["env"].get("action_range", "full")
    if kind == "unsaturated":
        names = ("drive", "turn", "grip")[: low.shape[-1]]
        low = torch.tensor([UNSATURATED_RANGE[n][0] for n in names])
        high = torch.tensor([UNSATURATED_RANGE[n][1] for n in names])
    elif kind != "full":
        raise ValueError(f"env.action_range must be full or unsaturated, got {kind!r}")
    return low, high


def make_sac_agent(cfg: Config, train_env: EnvBase) -> tuple[nn.ModuleList, ProbabilisticActor]:
    """``TanhNormal`` actor and one critic template (``SACLoss`` makes the twin copies)."""
    net_cfg = cfg["network"]
    obs_dim = int(train_env.observation_spec["observation"].shape[-1])
    action_spec = train_env.action_spec_unbatched
    action_dim = int(action_spec.shape[-1])
    act = activation_class(net_cfg["activation"])
    hidden = [int(h) for h in net_cfg["hidden_sizes"]]

    actor_net = nn.Sequential(
        MLP(in_features=obs_dim, out_features=2 * action_dim, num_cells=hidden, activation_class=act),
        TanhBoundedNormalParams(float(net_cfg["log_std_min"]), float(net_cfg["log_std_max"])),
    )
    low, high = (b.to(torch_device(cfg)) for b in action_bounds(cfg, action_spec))
    actor = ProbabilisticActor(
        module=TensorDictModule(actor_net, in_keys=["observation"], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        spec=action_spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": low, "high": high, "tanh_loc": False},
        default_interaction_type=InteractionType.RANDOM,
        return_log_prob=False,
    )
    critic_hidden = [int(h) for h in net_cfg.get("critic_hidden_sizes") or hidden]
    qvalue_net = MLP(
        in_features=obs_dim + action_dim,
        out_features=1,
        num_cells=critic_hidden,
        activation_class=act,
        **critic_norm_kwargs(net_cfg),
    )
    if net_cfg.get("critic_norm") == "batch_renorm":
        # CrossQ: also normalise the critic's input (observation and action).
        in_norm = BatchRenorm1d(obs_dim + action_dim, **batch_renorm_kwargs(net_cfg))
        qvalue_net = InputNorm(in_norm, qvalue_net)
    qvalue = ValueOperator(module=qvalue_net, in_keys=["observation", "action"])
    model = nn.ModuleList([actor, qvalue]).to(torch_device(cfg))
    return model, actor


# ====================================================================
# SAC loss and optimisers
# -----------------------


def target_entropy(cfg: Config, model: nn.ModuleList) -> float:
    """``optim.target_entropy``: a number, or ``auto``: ``-|A|`` on the env's box ``[-1, 1]^|A|``
    (XIRL's), shifted by ``sum_i log(width_i / 2)`` when the actor's bounds are narrower
    (``env.action_range: unsaturated``), so that the policy is as concentrated relative to its
    box as XIRL's is in ``[-1, 1]^|A|``."""
    value = cfg["optim"].get("target_entropy", "auto")
    if value != "auto":
        return float(value)
    dist_kwargs = model[0].module[-1].distribution_kwargs  # ProbabilisticTensorDictModule
    width = dist_kwargs["high"] - dist_kwargs["low"]
    return float(-width.numel() + torch.log(width / 2).sum())


def make_loss_module(cfg: Config, model: nn.ModuleList) -> tuple[LossModule, SoftUpdate | None]:
    """``optim.loss``: ``sac`` (TorchRL's ``SACLoss``: no state-value net, twin critics with
    target copies updated by ``SoftUpdate``) or ``crossq`` (TorchRL's ``CrossQLoss``: no target
    critics, the batch-renormed critics see the current and next batch in one forward pass; no
    target updater). Both learn the temperature towards ``optim.target_entropy`` (``auto``:
    ``-|A|``) and bootstrap through truncation (the env never terminates)."""
    opt = cfg["optim"]
    kind = str(opt.get("loss", "sac"))
    shared: dict[str, Any] = dict(
        actor_network=model[0],
        qvalue_network=model[1],
        num_qvalue_nets=2,
        loss_function=str(opt["loss_function"]),
        alpha_init=float(opt["alpha_init"]),
        target_entropy=target_entropy(cfg, model),
        deactivate_vmap=bool(opt.get("deactivate_vmap", False)),
    )
    if kind == "sac":
        loss_module: LossModule = SACLoss(**shared, delay_actor=False, delay_qvalue=True)
    elif kind == "crossq":
        loss_module = CrossQLoss(**shared)
    else:
        raise ValueError(f"optim.loss must be sac or crossq, got {kind!r}")
    loss_module.make_value_estimator(gamma=float(opt["gamma"]))
    updater = SoftUpdate(loss_module, tau=float(opt["tau"])) if kind == "sac" else None
    return loss_module, updater


def make_optimizer(cfg: Config, loss_module: LossModule) -> dict[str, optim.Adam]:
    """One Adam each for the actor, the critics and the temperature."""
    opt = cfg["optim"]
    actor_params = list(loss_module.actor_network_params.flatten_keys().values())
    critic_params = list(loss_module.qvalue_network_params.flatten_keys().values())
    kw = {"eps": float(opt["adam_eps"]), "betas": (float(opt.get("adam_beta1", 0.9)), 0.999)}
    return {
        "actor": optim.Adam(actor_params, lr=float(opt["lr_actor"]), **kw),
        "critic": optim.Adam(critic_params, lr=float(opt["lr_critic"]), **kw),
        "alpha": optim.Adam([loss_module.log_alpha], lr=float(opt["lr_alpha"]), **kw),
    }


__all__ = [
    "REWARDS",
    "UNSATURATED_RANGE",
    "apply_env_transforms",
    "env_kwargs",
    "env_maker",
    "make_collector",
    "make_environment",
    "make_loss_module",
    "make_multi_step",
    "make_optimizer",
    "make_replay_buffer",
    "make_sac_agent",
    "max_episode_steps",
    "target_entropy",
    "torch_device",
]
