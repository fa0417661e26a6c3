"""One SAC update (the loss, its backward and the optimiser steps), eager or, with
``optim.compile: true``, under ``torch.compile``.

At the ``cpu`` preset's size (128 x 2 MLPs, batch 128) an update is a few hundred small
operations, and eager PyTorch spends much of its time dispatching them; inductor fuses the
elementwise ones into C++ kernels, the matrix products stay library calls
(``benchmarks/sac_update_cost.py --compile both`` measures the two side by side).
On this project's 2-core CPU machine that made an update 1.5x faster and a run's updates 1.17x
faster after a minute of compiling (``examples/sac/README.md``), so the presets stay eager.

What stays the same: TorchRL's ``SACLoss`` and the optimisers are the ones the eager update uses
(compiling traces them, it does not replace them), and the random numbers of the actor's samples
inside the loss are eager's (inductor's ``fallback_random``), so a compiled update equals the eager
one to float rounding (``tests/test_compiled_update.py``). What differs: the rounding, so a
compiled run is not bitwise the eager run of the same seed, and the first update compiles (tens of
seconds; inductor caches the result on disk for the next run). A compiled update is
deterministic: the same config and seed give the same numbers.

Inductor compiles C++: it needs a C++ compiler (``g++``, or ``$CXX``); without one a run with
``optim.compile: true`` stops before it starts, naming the missing compiler.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable, Mapping

import torch
from tensordict import TensorDictBase
from torchrl.objectives import LossModule

from virl.errors import ConfigError
from virl.rl.config import Config

__all__ = ["UpdateFn", "check_compiler", "make_update", "sac_update"]

#: ``update(batch, update_actor) -> loss tensordict`` (detached): one gradient step.
UpdateFn = Callable[[TensorDictBase, bool], TensorDictBase]


def sac_update(
    loss_module: LossModule,
    optimizers: Mapping[str, torch.optim.Optimizer],
    batch: TensorDictBase,
    update_actor: bool,
) -> TensorDictBase:
    """One gradient step on a replay batch: the critics always, the actor and the temperature
    when ``update_actor``; returns the loss module's output (losses, alpha, entropy), detached.
    The target critics' soft update is the caller's."""
    loss_td = loss_module(batch)
    loss = loss_td["loss_qvalue"]
    if update_actor:
        loss = loss + loss_td["loss_actor"] + loss_td["loss_alpha"]
    for opt in optimizers.values():
        opt.zero_grad(set_to_none=True)
    loss.backward()
    for name, opt in optimizers.items():
        if update_actor or name == "critic":
            opt.step()
    return loss_td.detach()


def check_compiler() -> None:
    """A :class:`ConfigError` unless inductor's C++ compiler is on the ``PATH``."""
    cxx = os.environ.get("CXX") or "g++"
    if shutil.which(cxx) is None:
        raise ConfigError(
            f"optim.compile=true needs a C++ compiler for torch.compile (inductor), and {cxx!r} is not on "
            "the PATH: install one (g++) or set optim.compile=false"
        )


def make_update(
    cfg: Config, loss_module: LossModule, optimizers: Mapping[str, torch.optim.Optimizer]
) -> UpdateFn:
    """The run's update: :func:`sac_update` on ``loss_module`` and ``optimizers``, compiled when
    ``optim.compile`` is true."""

    def update(batch: TensorDictBase, update_actor: bool) -> TensorDictBase:
        return sac_update(loss_module, optimizers, batch, update_actor)

    on = cfg["optim"].get("compile", False)
    if not isinstance(on, bool):
        raise ConfigError(f"optim.compile must be true or false, got {on!r}")
    if not on:
        return update
    check_compiler()
    import torch._inductor.config as inductor_config

    # The actor's samples come from torch's own generator, as in the eager update.
    inductor_config.fallback_random = True
    # Compile in this process: no pool of compiler workers beside a run that holds its threads.
    inductor_config.compile_threads = 1
    compiled: UpdateFn = torch.compile(update, dynamic=False)
    return compiled
