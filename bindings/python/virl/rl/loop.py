"""One SAC run (TorchRL) on a Sweep-to-Goal env, from a config of :mod:`virl.rl.config`:

    from virl.rl import load_config, train

    cfg = load_config("cpu", ["env.embodiment=long_stick", "env.reward=learned",
                              "env.encoder=runs/virl-long_stick"])
    results = train(cfg, "runs/sac-long_stick", resume=True)
    results["final_eval_score"]

XIRL's protocol: the state vector stacked 3 frames, uniform random actions first, deterministic
evaluation (policy mean) every ``eval.every`` env steps over ``eval.episodes`` fixed layouts,
reporting the mean ``eval_score`` at the episode's end. The folder gets ``config.yaml`` (the
resolved config), ``metrics.csv`` (one row per evaluation), ``tensorboard/`` (if installed),
``checkpoint.pt`` (atomic; a resumed run continues from it), ``results.json`` (with where the
time went) and ``eval_score.png`` (if matplotlib is installed). The folder is locked while the
run writes it.
"""

from __future__ import annotations

import json
import os
import platform
import random
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import OmegaConf
from tensordict import TensorDictBase
from torchrl.envs import EnvBase, ExplorationType, set_exploration_type
from torchrl.modules import ProbabilisticActor

from virl.atomic_write import atomic_path, write_text_atomic
from virl.errors import InputError
from virl.folder_lock import FolderLock
from virl.rl.config import Config
from virl.rl.factories import (
    make_collector,
    make_environment,
    make_loss_module,
    make_multi_step,
    make_optimizer,
    make_replay_buffer,
    make_sac_agent,
    max_episode_steps,
    step_timings,
    torch_device,
)
from virl.rl.metrics import MetricsLogger, Progress, save_plot
from virl.rl.update import make_update

__all__ = ["CHECKPOINT", "evaluate", "train"]

# The native env's step timers that results.json reports within collect_s.
COLLECT_PARTS = ("env_step_s", "reward_render_s", "reward_model_s")

CHECKPOINT = "checkpoint.pt"


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def rng_state() -> dict[str, Any]:
    return {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state()}


def set_rng_state(state: dict[str, Any]) -> None:
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])


def package_versions() -> dict[str, str]:
    """The versions of the packages a run's numbers depend on ("none" where one is not installed)."""
    from importlib.metadata import PackageNotFoundError, version

    out: dict[str, str] = {"python": platform.python_version()}
    for name in ("virl", "torch", "torchrl", "tensordict", "numpy"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "none"
    return out


def save_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    """``torch.save``, atomically."""
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)


def evaluate(eval_env: EnvBase, actor: ProbabilisticActor, seed: int, steps: int) -> dict[str, float]:
    """One batched rollout of ``eval.episodes`` episodes with the policy mean, on the same
    seeded layouts at every evaluation; the score is ``eval_score`` at the episode's end."""
    eval_env.set_seed(seed)
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        td = eval_env.rollout(steps, actor, break_when_any_done=False)
    score = td["next", "eval_score"][:, -1]
    return {
        "eval_score_mean": score.mean().item(),
        "eval_success_rate": (score >= 1.0).float().mean().item(),
        "eval_return_mean": td["next", "reward"].sum(dim=(-2, -1)).mean().item(),
    }


def episode_returns(td: TensorDictBase) -> list[float]:
    done = td["next", "done"].squeeze(-1)
    return td["next", "episode_reward"].squeeze(-1)[done].tolist()


def _same_run(old: Config, new: Config) -> bool:
    """Configs equal but for the step budget (a resumed run may be extended)."""

    def strip(c: Config) -> Config:
        return dict(c, collector=dict(c["collector"], total_steps=None))

    return strip(old) == strip(new)


def train(
    cfg: Mapping[str, Any],
    out: str | os.PathLike[str],
    *,
    resume: bool = False,
    progress: bool = True,
    command: str | None = None,
) -> dict[str, Any]:
    """Runs SAC with ``cfg`` into ``out`` (or, with ``resume``, continues the run there) and
    returns ``results.json`` as a dict. A folder holding a checkpoint is refused without
    ``resume``; a folder another process writes is a :class:`virl.BusyError`."""
    cfg = dict(cfg)
    out = Path(out)
    with FolderLock(out, "SAC run"):
        return _train(cfg, out, resume, progress, command)


def _train(cfg: Config, out: Path, resume: bool, show_progress: bool, command: str | None) -> dict[str, Any]:
    ckpt_path = out / CHECKPOINT
    ckpt: dict[str, Any] | None = None
    if ckpt_path.exists():
        if not resume:
            raise InputError(f"{ckpt_path} exists: pass --resume to continue it or choose another --out")
        ckpt = torch.load(ckpt_path, weights_only=False, map_location=torch_device(cfg))
        assert ckpt is not None
        if not _same_run(ckpt["config"], cfg):
            print("warning: the config differs from the checkpoint's; using the new one", file=sys.stderr)
    write_text_atomic(out / "config.yaml", OmegaConf.to_yaml(OmegaConf.create(cfg)))

    torch.set_num_threads(int(cfg["threads"]))
    seed = int(cfg["seed"])
    seed_everything(seed)

    train_env, eval_env = make_environment(cfg)
    episode_len = max_episode_steps(eval_env)
    model, actor = make_sac_agent(cfg, train_env)
    loss_module, target_updater = make_loss_module(cfg, model)
    optimizers = make_optimizer(cfg, loss_module)
    update = make_update(cfg, loss_module, optimizers)
    replay_buffer = make_replay_buffer(cfg)
    multi_step = make_multi_step(cfg)

    total_steps = int(cfg["collector"]["total_steps"])
    init_random = int(cfg["collector"]["init_random_steps"])
    eval_every = int(cfg["eval"]["every"])
    ckpt_every = int(cfg["checkpoint"]["every"])
    eval_seed = seed + int(cfg["eval"]["seed_offset"])
    utd = float(cfg["optim"]["utd_ratio"])
    target_period = int(cfg["optim"]["target_update_period"])
    policy_delay = int(cfg["optim"].get("policy_delay", 1))

    # Counters, and where the wall time goes (collect: env physics, rendering and the reward,
    # learned or not, inside the collector; update: sampling and gradient steps; eval; checkpoint).
    st: dict[str, Any] = {
        "env_steps": 0,
        "updates": 0,
        "wall_s": 0.0,
        "eval_wall_s": 0.0,
        "update_credit": 0.0,
    }
    split = {"collect_s": 0.0, "update_s": 0.0, "eval_s": 0.0, "checkpoint_s": 0.0}
    # Within collect: the native env's own timers (simulator, the learned reward's rendering and
    # model), summed over the run's processes (a resume adds its env's to the checkpoint's).
    parts_before = dict.fromkeys(COLLECT_PARTS, 0.0)
    if ckpt is not None:
        loss_module.load_state_dict(ckpt["loss_module"])
        for name, opt in optimizers.items():
            opt.load_state_dict(ckpt["optimizers"][name])
        if "replay_buffer" in ckpt:
            replay_buffer.load_state_dict(ckpt["replay_buffer"])
        st.update(ckpt["state"])
        split.update(ckpt.get("time_split", {}))
        parts_before.update(ckpt.get("collect_parts", {}))
        set_rng_state(ckpt["rng"])
        print(f"resumed at {st['env_steps']} env steps", file=sys.stderr)
    # A resumed run starts fresh episodes (the simulator's streams are not checkpointed), seeded
    # from the step count so that they differ from the episodes already played.
    train_env.set_seed(seed + st["env_steps"])

    logger = MetricsLogger(out, bool(cfg["logger"]["tensorboard"]), st["env_steps"] if ckpt else None)
    collector = make_collector(
        cfg,
        train_env,
        actor,
        total_frames=max(total_steps - st["env_steps"], 1),
        init_random_frames=max(init_random - st["env_steps"], 0),
    )
    progress = Progress(total_steps, st["env_steps"], show_progress and bool(cfg["logger"]["progress"]))
    losses: list[torch.Tensor] = []
    train_returns: list[float] = []
    last: dict[str, float] = {}
    t0 = time.monotonic() - st["wall_s"]

    def record_eval() -> None:
        te = time.monotonic()
        metrics = evaluate(eval_env, actor, eval_seed, episode_len)
        st["eval_wall_s"] += time.monotonic() - te
        split["eval_s"] += time.monotonic() - te
        row: dict[str, Any] = {
            "env_steps": st["env_steps"],
            "updates": st["updates"],
            "wall_s": round(time.monotonic() - t0, 2),
            **{k: round(v, 5) for k, v in metrics.items()},
        }
        if train_returns:
            row["train_return_mean"] = round(float(np.mean(train_returns)), 4)
            train_returns.clear()
        if losses:
            mean = torch.stack(losses).mean(0).tolist()
            keys = ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy")
            row.update({k: round(v, 5) for k, v in zip(keys, mean, strict=True)})
            losses.clear()
        logger.log(row)
        last.update(metrics)

    def collect_parts() -> dict[str, float]:
        now = step_timings(train_env)
        return {k: parts_before[k] + float(now[k]) for k in COLLECT_PARTS}

    def checkpoint() -> None:
        tc = time.monotonic()
        st["wall_s"] = time.monotonic() - t0
        payload: dict[str, Any] = {
            "config": cfg,
            "state": dict(st),
            "time_split": dict(split),
            "collect_parts": collect_parts(),
            "loss_module": loss_module.state_dict(),  # actor, critics, target critics, log_alpha
            "optimizers": {k: o.state_dict() for k, o in optimizers.items()},
            "rng": rng_state(),
        }
        if cfg["checkpoint"]["replay_buffer"]:
            payload["replay_buffer"] = replay_buffer.state_dict()
        save_checkpoint(out / CHECKPOINT, payload)
        split["checkpoint_s"] += time.monotonic() - tc

    tc = time.monotonic()
    for data in collector:
        split["collect_s"] += time.monotonic() - tc
        n = data.numel()
        train_returns += episode_returns(data)
        if multi_step is not None:
            data = multi_step.inv(data)  # [num_envs, time]; None until n steps are held
        if data is not None:
            replay_buffer.extend(data.reshape(-1))
        prev = st["env_steps"]
        st["env_steps"] += n

        tu = time.monotonic()
        if st["env_steps"] >= init_random:
            st["update_credit"] += utd * n
            while st["update_credit"] >= 1.0:
                st["update_credit"] -= 1.0
                # The actor and the temperature step every `policy_delay` critic updates.
                update_actor = st["updates"] % policy_delay == 0
                loss_td = update(replay_buffer.sample(), update_actor)
                st["updates"] += 1
                if target_updater is not None and st["updates"] % target_period == 0:
                    target_updater.step()
                losses.append(
                    torch.stack(
                        [loss_td[k] for k in ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy")]
                    )
                )
        split["update_s"] += time.monotonic() - tu

        if st["env_steps"] // eval_every > prev // eval_every or st["env_steps"] >= total_steps:
            record_eval()
        if st["env_steps"] // ckpt_every > prev // ckpt_every or st["env_steps"] >= total_steps:
            checkpoint()
        progress.update(n, {"score": f"{last.get('eval_score_mean', float('nan')):.2f}"})
        if st["env_steps"] >= total_steps:
            break
        tc = time.monotonic()

    progress.close()
    collector.shutdown()
    logger.close()
    wall_s = time.monotonic() - t0
    rows = logger.rows
    scores = [float(r["eval_score_mean"]) for r in rows]
    best = int(np.argmax(scores)) if scores else -1
    threshold = float(cfg["eval"]["threshold"])
    reached = [int(r["env_steps"]) for r in rows if float(r["eval_score_mean"]) >= threshold]
    train_s = max(wall_s - st["eval_wall_s"], 1e-9)
    parts = collect_parts()
    results = {
        "env_id": cfg["env"]["id"],
        "embodiment": cfg["env"]["embodiment"],
        "reward": cfg["env"]["reward"],
        "encoder": cfg["env"].get("encoder"),
        "preset": cfg.get("preset"),
        "seed": seed,
        "env_steps": st["env_steps"],
        "updates": st["updates"],
        "final_eval_score": scores[-1] if scores else None,
        "best_eval_score": scores[best] if scores else None,
        "best_at_env_steps": int(rows[best]["env_steps"]) if scores else None,
        f"first_env_steps_at_{threshold}": reached[0] if reached else None,
        "wall_s": round(wall_s, 2),
        "eval_wall_s": round(st["eval_wall_s"], 2),
        "env_steps_per_s": round(st["env_steps"] / max(wall_s, 1e-9), 1),
        "train_env_steps_per_s": round(st["env_steps"] / train_s, 1),
        # Seconds of the whole run (resumes included) in each part of the loop; "other" is the
        # replay-buffer writes, logging and Python overhead between them.
        "time_split_s": {
            **{k: round(v, 2) for k, v in split.items()},
            "other_s": round(max(wall_s - sum(split.values()), 0.0), 2),
            # collect_s's parts: the simulator, the learned reward's frames and its model (both
            # 0 with the env's reward), and the rest (the policy's actions, TorchRL's collector
            # and transforms), to 0.1 ms: a short run's reward may take less than 10 ms.
            "collect_parts_s": {
                **{k: round(v, 4) for k, v in parts.items()},
                "other_s": round(max(split["collect_s"] - sum(parts.values()), 0.0), 4),
            },
        },
        "curve": [[int(r["env_steps"]), float(r["eval_score_mean"])] for r in rows],
        "command": command if command is not None else " ".join([sys.executable, *sys.argv]),
        # What computed it: results of one config and seed differ across these versions.
        "versions": package_versions(),
    }
    write_text_atomic(out / "results.json", json.dumps(results, indent=2) + "\n")
    title = f"SAC {cfg['env']['id']} {cfg['env']['embodiment']} ({cfg.get('preset')}, seed {seed})"
    if not save_plot(rows, out / "eval_score.png", title):
        print("matplotlib is not installed: no eval_score.png", file=sys.stderr)
    return results
