"""The benchmark grid: the paper's tasks x methods x held-out embodiments x seeds, expanded into
stages with their dependencies (:class:`virl.bench.store.Stage`)::

    demos (per dataset, shared) -> pretrain (method x training setting x held-out x seed)
        -> quality (reward quality on the held-out embodiment's videos and in its simulator)
        -> sac (SAC with that learned reward)
    references per task env, embodiment and seed: sac with the env's dense and sparse reward,
    and the random policy.

The grid's data (datasets, tasks, methods, budgets) is ``conf/grid.yaml``, composed with
OmegaConf; every stage's config is fully resolved (the SAC config included), so its folder's
hash changes exactly when what it computes does. Identical stages of different tasks (the
2 -> 3 pretraining that the missed-detection ablation reuses, the reference runs shared by
Task I's two settings) are one stage.
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from virl.bench.store import Stage
from virl.errors import ConfigError
from virl.rl.config import compose, load_config

__all__ = ["DEFAULT_GRID", "Cell", "Plan", "expand", "load_grid"]

DEFAULT_GRID = Path(__file__).resolve().parent / "conf" / "grid.yaml"

EMBODIMENTS = ("gripper", "short_stick", "medium_stick", "long_stick")
#: Methods whose encoder takes a fixed object count (the training videos'): SAC on another
#: count is not applicable, and the grid makes no SAC stage for it.
FIXED_COUNT_METHODS = ("graphirl",)


def _key(name: str) -> str:
    return name.lower().replace("-", "").replace("_", "")


def load_grid(
    config_file: str | os.PathLike[str] | None = None, overrides: Sequence[str] = ()
) -> dict[str, Any]:
    """``conf/grid.yaml``, then ``config_file`` merged over it, then dotted ``key=value``
    overrides; new tasks, datasets and budgets may be added, keys inside them must exist in
    the package's structure."""
    base: Any = OmegaConf.load(DEFAULT_GRID)
    assert isinstance(base, DictConfig)
    layers: list[Any] = []
    if config_file is not None:
        layers.append(OmegaConf.load(Path(config_file)))
    # Tasks, datasets and budgets are open dicts (a user adds their own); everything else is struct.
    OmegaConf.set_struct(base, True)
    for section in ("datasets", "tasks", "budgets"):
        OmegaConf.set_struct(base[section], False)
    try:
        for layer in [*layers, OmegaConf.from_dotlist(list(overrides))] if overrides else layers:
            base = OmegaConf.merge(base, layer)
        out = OmegaConf.to_container(base, resolve=True)
    except Exception as e:  # omegaconf's errors: an unknown key or a bad value
        raise ConfigError(f"benchmark config: {str(e).splitlines()[0]}") from None
    assert isinstance(out, dict)
    return {str(k): v for k, v in out.items()}


@dataclass(frozen=True)
class Cell:
    """One row of the results: a task, a method (or a reference: ``env``, ``sparse``,
    ``random``), a held-out embodiment, a seed and a missed-detection probability, with the ids
    of its stages (``pretrain``, ``quality``, ``sac``, ``random``; absent when not applicable)."""

    task: str
    method: str
    embodiment: str
    seed: int
    missed_detection_p: float
    stages: dict[str, str]

    def to_dict(self) -> dict[str, Any]:
        return {
            "task": self.task,
            "method": self.method,
            "embodiment": self.embodiment,
            "seed": self.seed,
            "missed_detection_p": self.missed_detection_p,
            "stages": self.stages,
        }


@dataclass
class Plan:
    """The stages of a grid in dependency order, and the cells that read them."""

    stages: list[Stage]
    cells: list[Cell]
    budget: str


def _env_debris(env_id: str) -> int:
    m = re.search(r"(\d+)debris", env_id)
    if m is None:
        raise ConfigError(f"cannot tell the debris count of env id {env_id!r} (expected ...-<N>debris)")
    return int(m.group(1))


def _pick(requested: Sequence[str] | None, known: Sequence[str], what: str) -> list[str]:
    if requested is None:
        return list(known)
    unknown = [r for r in requested if r not in known]
    if unknown:
        raise ConfigError(f"unknown {what} {unknown}; known: {', '.join(known)}")
    return list(requested)


def expand(
    grid: Mapping[str, Any],
    *,
    budget: str,
    tasks: Sequence[str] | None = None,
    methods: Sequence[str] | None = None,
    embodiments: Sequence[str] | None = None,
    seeds: int = 1,
) -> Plan:
    """The stages and cells of ``tasks x methods x embodiments x range(seeds)`` at ``budget``.
    An embodiment a task excludes (the long stick in Task II) is skipped for that task."""
    if budget not in grid["budgets"]:
        raise ConfigError(f"unknown budget {budget!r}; known: {', '.join(grid['budgets'])}")
    if seeds < 1:
        raise ConfigError(f"--seeds must be at least 1, got {seeds}")
    b = grid["budgets"][budget]
    task_names = _pick(tasks, list(grid["tasks"]), "tasks")
    method_names = _pick(methods, list(grid["methods"]), "methods")
    wanted = None
    if embodiments:
        # Spelled as the simulator takes them: case, "-" and "_" do not matter.
        unknown = [e for e in embodiments if _key(e) not in {_key(k) for k in EMBODIMENTS}]
        if unknown:
            raise ConfigError(f"unknown embodiments {unknown}; known: {', '.join(EMBODIMENTS)}")
        wanted = [_key(e) for e in embodiments]
    threads = int(b.get("threads", 1))
    resources = {"cpus": float(threads), "gpus": float(b.get("gpus", 0.0))}
    # The budget's `device` (default cpu) is where SAC's torch side runs and, when not the CPU,
    # the Rust jobs' candle device; named in a pretraining's or quality stage's config only when
    # it is not the CPU, so that CPU stages keep their folders.
    device = str(b.get("device", "cpu"))
    on_device = {} if device == "cpu" else {"device": device}

    stages: dict[str, Stage] = {}
    cells: list[Cell] = []

    def add(stage: Stage) -> str:
        stages.setdefault(stage.id, stage)
        return stage.id

    def dataset(name: str) -> str:
        if name not in grid["datasets"]:
            raise ConfigError(f"unknown dataset {name!r}; known: {', '.join(grid['datasets'])}")
        d = grid["datasets"][name]
        cfg = {
            "embodiments": list(d["embodiments"]),
            "debris": [int(x) for x in d["debris"]],
            "variant": d["variant"],
            **b["demos"],
        }
        return add(Stage("demos", cfg, f"{name}-{cfg['size']}px", (), resources))

    def sac_config(task: Mapping[str, Any], emb: str, seed: int, reward: str, p: float) -> dict[str, Any]:
        s = b["sac"]
        kwargs = dict(task["env"].get("kwargs") or {})
        if p > 0 and reward in ("learned", "virl"):
            kwargs["missed_detection_p"] = p
        total = s["total_steps"][emb] if isinstance(s["total_steps"], Mapping) else s["total_steps"]
        layer = {
            "seed": seed,
            "threads": threads,
            "device": device,
            "env": {"id": task["env"]["id"], "embodiment": emb, "reward": reward, "kwargs": kwargs},
            "collector": {"total_steps": int(total)},
        }
        return compose(load_config(s["preset"]), s.get("overrides") or {}, layer)

    for task_name in task_names:
        t = grid["tasks"][task_name]
        train_ds = dataset(t["train"]["dataset"])
        eval_ds = dataset(t["eval"]["dataset"])
        env_debris = _env_debris(t["env"]["id"])
        variant = t["env"].get("kwargs", {}).get("variant", "standard")
        embs = [e for e in t["embodiments"] if wanted is None or _key(e) in wanted]
        for emb in embs:
            for seed in range(seeds):
                # References: SAC on the env's own rewards, and the random policy.
                for ref in b["references"]:
                    cfg = {"sac": sac_config(t, emb, seed, ref, 0.0)}
                    sid = add(Stage("sac", cfg, f"{ref}-{emb}-{variant}-s{seed}", (), resources))
                    for p in t["missed_detection_p"]:
                        cells.append(Cell(task_name, ref, emb, seed, float(p), {"sac": sid}))
                rcfg = {
                    "env_id": t["env"]["id"],
                    "embodiment": emb,
                    "kwargs": dict(t["env"].get("kwargs") or {}),
                    "episodes": int(b["random"]["episodes"]),
                    "seed": seed,
                }
                rid = add(Stage("random", rcfg, f"{emb}-{variant}-s{seed}", (), resources))
                for p in t["missed_detection_p"]:
                    cells.append(Cell(task_name, "random", emb, seed, float(p), {"random": rid}))

                for method in method_names:
                    pcfg = {
                        "data": train_ds,
                        "method": method,
                        "holdout": emb,
                        "debris": [int(x) for x in t["train"]["debris"]],
                        "seed": seed,
                        **b["pretrain"],
                        **on_device,
                    }
                    debris_label = "".join(str(x) for x in pcfg["debris"])
                    pre = add(
                        Stage(
                            "pretrain",
                            pcfg,
                            f"{method}-{t['train']['dataset']}-d{debris_label}-hold-{emb}-s{seed}",
                            (train_ds,),
                            resources,
                        )
                    )
                    sac_ok = method not in FIXED_COUNT_METHODS or set(pcfg["debris"]) == {env_debris}
                    for p in t["missed_detection_p"]:
                        qcfg = {
                            "encoder": pre,
                            "data": eval_ds,
                            "embodiment": emb,
                            "debris": int(t["eval"]["debris"]),
                            "variant": t["eval"]["variant"],
                            "missed_detection_p": float(p),
                            "seed": seed,
                            **b["quality"],
                            **on_device,
                        }
                        q = add(
                            Stage(
                                "quality",
                                qcfg,
                                f"{method}-{emb}-{qcfg['variant']}-d{qcfg['debris']}-p{p}-s{seed}",
                                (pre, eval_ds),
                                resources,
                            )
                        )
                        ids = {"pretrain": pre, "quality": q}
                        if sac_ok:
                            scfg = {"encoder": pre, "sac": sac_config(t, emb, seed, "learned", float(p))}
                            ids["sac"] = add(
                                Stage(
                                    "sac", scfg, f"{method}-{emb}-{variant}-p{p}-s{seed}", (pre,), resources
                                )
                            )
                        cells.append(Cell(task_name, method, emb, seed, float(p), ids))

    return Plan(_topological(stages), cells, budget)


def _topological(stages: Mapping[str, Stage]) -> list[Stage]:
    """Dependencies first; otherwise the order of expansion (cheap stages of a kind together)."""
    order = {"demos": 0, "pretrain": 1, "quality": 2, "random": 3, "sac": 4}
    out: list[Stage] = []
    seen: set[str] = set()

    def visit(s: Stage) -> None:
        if s.id in seen:
            return
        for d in s.deps:
            visit(stages[d])
        seen.add(s.id)
        out.append(s)

    for s in sorted(stages.values(), key=lambda s: order.get(s.kind, 9)):
        visit(s)
    return out
