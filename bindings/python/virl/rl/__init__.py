"""Reinforcement learning on the Sweep-to-Goal envs with TorchRL (``pip install virl[rl]``):
SAC with the env's dense or sparse reward or a learned one, configured as data.

    from virl.rl import load_config, train

    cfg = load_config("cpu", ["env.embodiment=long_stick"])   # sac.yaml: base + presets
    results = train(cfg, "runs/sac-long_stick")              # resumable, locked folder
    results["final_eval_score"], results["time_split_s"]

- :mod:`virl.rl.config`: the config (OmegaConf; presets ``cpu`` and ``paper``), overrides;
- :mod:`virl.rl.factories`: env, collector, replay buffer, agent, loss, optimisers (TorchRL);
- :mod:`virl.rl.loop`: the training loop (:func:`train`), evaluation, checkpoints, ``results.json``;
- :mod:`virl.rl.metrics`: CSV / TensorBoard rows, progress bar, the run's plot;
- :mod:`virl.rl.random_policy`: the random-policy reference;
- :mod:`virl.rl.watch`: a trained run's policy as a GIF, with the reward it learned from
  (``python -m virl.rl.watch RUN``, or ``from virl.rl.watch import watch``);
- ``python -m virl.rl``: the command line (:mod:`virl.rl.cli`).

Importing this package does not import torch; :func:`train` does.
"""

from __future__ import annotations

from typing import Any

from virl.rl.config import DEFAULT_CONFIG, compose, load_config, presets

__all__ = ["DEFAULT_CONFIG", "compose", "load_config", "presets", "train"]


def train(*args: Any, **kwargs: Any) -> dict[str, Any]:
    """:func:`virl.rl.loop.train` (imports torch and TorchRL on first use)."""
    from virl.rl.loop import train as _train

    return _train(*args, **kwargs)
