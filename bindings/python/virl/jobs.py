"""The jobs of the ``virl`` command-line tool from Python, run by the same Rust code (GIL
released): pretraining of any method, refitting a reward's goal, reward evaluation and
learned-reward rollouts::

    import virl.jobs

    summary = virl.jobs.pretrain(data="data/demos", out="runs/xirl", method="xirl", preset="small",
                                 holdout="gripper", debris=[2], steps=300)
    report = virl.jobs.eval_reward(encoder="runs/xirl", data="data/demos", embodiments=["gripper"],
                                   debris=[3], env={"embodiment": "gripper", "debris": 3,
                                                    "partial_progress_layouts": 20})
    report["partial_progress"]["kendall_tau"]
    # The paper's log form of an encoder's reward, on the videos it was trained on:
    virl.jobs.fit_reward(encoder="runs/xirl", form="log_squared", out="runs/xirl-log")

``pretrain`` shows a progress bar on stderr (``progress=False`` for none, or a callable
``(step, total, loss, line)``: after each step with ``line`` None, and with each status line).
Keywords are the fields of the Rust specs (``virl::PretrainSpec``, ``virl::FitRewardSpec``,
``virl::evaluation::EvalRewardSpec``, ``RolloutSpec``; unknown keywords are an ``InputError``
naming them); each returns the JSON report as a dict, the same object the command prints.
"""

from __future__ import annotations

import json
import math
import os
import sys
from collections.abc import Callable
from typing import Any

from virl import _native

__all__ = ["eval_reward", "fit_reward", "pretrain", "rollout"]


def _spec(kwargs: dict[str, Any]) -> str:
    return json.dumps({k: os.fspath(v) if isinstance(v, os.PathLike) else v for k, v in kwargs.items()})


ProgressFn = Callable[[int, int, float, "str | None"], object]


def _bar(step: int, total: int, loss: float, line: str | None) -> None:
    """A one-line progress bar on stderr; status lines above it."""
    if line is not None:
        sys.stderr.write(f"\r{line}\n")
    else:
        width = 30
        filled = width * step // max(total, 1)
        shown = f"{loss:.4f}" if math.isfinite(loss) else "-"
        end = "\n" if step >= total else ""
        sys.stderr.write(f"\r[{'#' * filled}{'.' * (width - filled)}] step {step}/{total} loss {shown}{end}")
    sys.stderr.flush()


def pretrain(*, progress: bool | ProgressFn = True, **spec: Any) -> dict[str, Any]:
    """Pretrains (or resumes) an encoder; required: ``data``, ``out``, ``method``, ``preset``.
    Raises ``virl.BusyError`` when another process is writing ``out``."""
    callback = _bar if progress is True else (progress or None)
    result: dict[str, Any] = json.loads(_native.pretrain(_spec(spec), callback))
    return result


def fit_reward(**spec: Any) -> dict[str, Any]:
    """Refits an encoder's goal embedding and scale (``form``: ``"squared"`` or
    ``"log_squared"``) on a dataset's first and last frames and writes the encoder with it into
    the new folder ``out``; required: ``encoder``, ``form``, ``out``. ``data``, ``embodiments``
    and ``debris`` default to what the encoder was trained on."""
    result: dict[str, Any] = json.loads(_native.fit_reward(_spec(spec)))
    return result


def eval_reward(**spec: Any) -> dict[str, Any]:
    """Evaluates a learned reward; required: ``encoder``."""
    result: dict[str, Any] = json.loads(_native.eval_reward(_spec(spec)))
    return result


def rollout(**spec: Any) -> dict[str, Any]:
    """Simulator episodes scored by a learned reward; required: ``embodiment``, ``debris``,
    ``variant``, ``policy``, ``episodes``, ``seed``."""
    result: dict[str, Any] = json.loads(_native.rollout(_spec(spec)))
    return result
