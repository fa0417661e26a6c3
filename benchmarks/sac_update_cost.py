"""The cost of one SAC update (TorchRL's ``SACLoss``, twin critics, Adam, soft target update) at
the ``cpu`` preset's settings with a chosen MLP width and batch, on one torch thread: one JSON
line per width x batch x compile setting, with milliseconds per update and per replay-buffer
sample (and, compiled, the seconds the first updates took to compile).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/sac_update_cost.py --sizes 128x128,256x256,1024x1024
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/sac_update_cost.py --sizes 128x128 network.critic_norm=null
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/sac_update_cost.py --sizes 128x128 --compile both --rounds 3

The replay buffer is filled with 2,000 random-action steps of the gripper, 3 debris; the update
is ``virl.rl.update.make_update``, the loop's own (actor, critics and temperature every update).
``--compile both`` times eager and compiled updates of the same model in turns (``--rounds``),
so that both see the same load, and prints their ratio.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import torch

from virl.rl.config import load_config
from virl.rl.factories import (
    make_collector,
    make_environment,
    make_loss_module,
    make_optimizer,
    make_replay_buffer,
    make_sac_agent,
)
from virl.rl.update import make_update


def measure(
    width: int, batch: int, updates: int, overrides: list[str], compile_: str, rounds: int
) -> dict[str, object]:
    sizes = [f"network.hidden_sizes=[{width},{width}]", f"optim.batch_size={batch}"]
    cfg = load_config("cpu", sizes + overrides)
    settings = {"off": [False], "on": [True], "both": [False, True]}[compile_]
    torch.manual_seed(0)
    train_env, _ = make_environment(cfg)
    model, actor = make_sac_agent(cfg, train_env)
    loss_module, target_updater = make_loss_module(cfg, model)
    assert target_updater is not None
    optimizers = make_optimizer(cfg, loss_module)
    replay_buffer = make_replay_buffer(cfg)
    for data in make_collector(cfg, train_env, actor, total_frames=2000, init_random_frames=2000):
        replay_buffer.extend(data.reshape(-1))

    t = time.perf_counter()
    for _ in range(updates):
        replay_buffer.sample()
    sample_ms = (time.perf_counter() - t) / updates * 1e3
    fns = {}
    compile_s = {}
    for on in settings:
        fn = make_update({**cfg, "optim": {**cfg["optim"], "compile": on}}, loss_module, optimizers)
        t = time.perf_counter()
        for _ in range(5):  # warm-up (and, compiled, the compilation)
            fn(replay_buffer.sample(), True)
            target_updater.step()
        compile_s[on] = time.perf_counter() - t
        fns[on] = fn
    times: dict[bool, list[float]] = {on: [] for on in settings}
    for _ in range(rounds):
        for on in settings:
            t = time.perf_counter()
            for _ in range(updates):
                fns[on](replay_buffer.sample(), True)
                target_updater.step()
            times[on].append((time.perf_counter() - t) / updates * 1e3)
    best = {on: min(v) for on, v in times.items()}
    out: dict[str, object] = {
        "width": width,
        "batch": batch,
        "critic_norm": cfg["network"]["critic_norm"],
        "overrides": overrides,
        "updates": updates,
        "rounds": rounds,
    }
    for on in settings:
        tag = "compiled" if on else "eager"
        out[f"ms_per_update_{tag}"] = round(best[on], 2)
        out[f"ms_per_update_{tag}_rounds"] = [round(v, 2) for v in times[on]]
    if True in best:
        out["compile_s"] = round(compile_s[True], 1)
    if len(best) == 2:
        out["eager_over_compiled"] = round(best[False] / best[True], 2)
    out.update(
        {
            "ms_per_sample": round(sample_ms, 3),
            "threads": torch.get_num_threads(),
            "machine": platform.machine(),
            "cpus": os.cpu_count(),
            "loadavg_1min": round(os.getloadavg()[0], 2),
        }
    )
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sizes", default="128x128,256x256", help="WIDTHxBATCH[,...]")
    p.add_argument("--updates", type=int, default=0, help="timed updates (0: 200, 20 at width >= 512)")
    p.add_argument(
        "--compile", choices=("off", "on", "both"), default="off", help="optim.compile (both: in turns)"
    )
    p.add_argument(
        "--rounds", type=int, default=1, help="timed rounds of --updates each (the best is reported)"
    )
    p.add_argument("overrides", nargs="*", help="KEY=VALUE over the cpu preset (network.critic_norm=null)")
    args = p.parse_args()
    torch.set_num_threads(1)
    for size in args.sizes.split(","):
        width, batch = (int(v) for v in size.lower().split("x"))
        n = args.updates or (20 if width >= 512 else 200)
        print(json.dumps(measure(width, batch, n, args.overrides, args.compile, args.rounds)), flush=True)


if __name__ == "__main__":
    main()
