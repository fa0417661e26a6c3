"""Vector-env throughput from Python vs the pure-Rust figure, printed as JSON.

    python benchmarks/python_vec_env.py                # Python only
    python benchmarks/python_vec_env.py --rust         # also runs the Rust `throughput` example
    python benchmarks/python_vec_env.py --reward virl --render 64 --envs 1 4 16   # learned reward

Steps ``gym.make_vec(id, num_envs=N, observation="pixels", frame_size=112,
autoreset_mode="same_step")`` with uniform random actions (pre-drawn, cycled) for N = 1, 8, 32,
``--steps`` environment steps in total per N (after a warm-up), and reports env steps/s, best of
``--repeat`` trials (trials of Python and Rust alternate, so that other load hits both). With
``--rust`` it builds and runs ``cargo run --release -p virl-envs --example throughput`` with the
same embodiment, debris, frame size, step count and N, and reports the Python overhead in wall
time, ``1 - python_steps_per_s / rust_steps_per_s`` (best trials), and in CPU time per step,
``python_cpu / rust_cpu - 1`` (the steadier figure on a loaded machine). Build the wheel in release mode first
(``pip install .`` or ``maturin develop --release``): a debug build measures the debug build.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from typing import Any

import gymnasium as gym
import numpy as np

import virl  # noqa: F401  (registers the ids)


def python_steps_per_s(args: argparse.Namespace, n: int) -> dict[str, Any]:
    envs = gym.make_vec(
        f"VIRL-SweepToGoal-{args.debris}debris",
        num_envs=n,
        embodiment=args.embodiment,
        observation="pixels",
        frame_size=args.render,
        autoreset_mode="same_step",
        **({"reward": "virl"} if args.reward == "virl" else {}),
    )
    envs.reset(seed=0)
    rng = np.random.default_rng(1)
    actions = rng.uniform(-1, 1, size=(64, *envs.action_space.shape)).astype(np.float32)
    batches = -(-args.steps // n)
    for i in range(min(batches, 200) // 10 + 1):  # warm-up
        envs.step(actions[i % 64])
    start, cpu_start = time.perf_counter(), time.process_time()
    for i in range(batches):
        obs, *_ = envs.step(actions[i % 64])
    secs, cpu = time.perf_counter() - start, time.process_time() - cpu_start
    assert obs.shape == (n, args.render, args.render, 3)
    envs.close()
    steps = batches * n
    return {
        "envs": n,
        "steps": steps,
        "seconds": round(secs, 4),
        "steps_per_s": round(steps / secs, 1),
        "cpu_us_per_step": round(cpu * 1e6 / steps, 2),
    }


def rust_example(root: str) -> str:
    """Builds the Rust throughput example (release) and returns the path of its binary."""
    cmd = ["cargo", "build", "--release", "--quiet", "-p", "virl-envs", "--example", "throughput"]
    subprocess.run(cmd, cwd=root, check=True)
    target = os.environ.get("CARGO_TARGET_DIR", os.path.join(root, "target"))
    return os.path.join(target, "release", "examples", "throughput")


def rust_steps_per_s(args: argparse.Namespace, binary: str, n: int) -> dict[str, Any]:
    cmd = [
        binary, "--embodiment", args.embodiment, "--debris", str(args.debris),
        "--render", str(args.render), "--steps", str(args.steps), "--envs", str(n),
    ]  # fmt: skip
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    row = dict(json.loads(out.strip().splitlines()[-1]))
    # Whole-process CPU time: includes building the envs, a small share of the total.
    cpu = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)
    row["cpu_us_per_step"] = round(cpu * 1e6 / row["steps"], 2)
    return row


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--embodiment", default="gripper")
    p.add_argument("--debris", type=int, default=3)
    p.add_argument("--render", type=int, default=112)
    p.add_argument("--steps", type=int, default=20000)
    p.add_argument("--envs", type=int, nargs="+", default=[1, 8, 32])
    p.add_argument("--rust", action="store_true", help="also time the pure-Rust example")
    p.add_argument("--repeat", type=int, default=5, help="trials per figure; the best one is kept")
    p.add_argument(
        "--reward", choices=["env", "virl"], default="env", help="virl: the built-in learned reward"
    )
    args = p.parse_args()
    results = []
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    binary = rust_example(root) if args.rust else ""
    for n in args.envs:
        # Trials alternate between Python and Rust so that load from other processes hits both;
        # the best (least disturbed) trial of each is reported.
        py_trials, rust_trials = [], []
        for _ in range(args.repeat):
            py_trials.append(python_steps_per_s(args, n))
            if args.rust:
                rust_trials.append(rust_steps_per_s(args, binary, n))
        row: dict[str, Any] = {
            "python": max(py_trials, key=lambda r: r["steps_per_s"]),
            "python_trials_steps_per_s": [r["steps_per_s"] for r in py_trials],
        }
        if args.rust:
            row["rust"] = max(rust_trials, key=lambda r: r["steps_per_s"])
            row["rust_trials_steps_per_s"] = [r["steps_per_s"] for r in rust_trials]
            ratio = row["python"]["steps_per_s"] / row["rust"]["steps_per_s"]
            row["python_overhead"] = round(1.0 - ratio, 4)
            # CPU time per step is far less sensitive to other load on the machine than wall time.
            cpu_py = min(r["cpu_us_per_step"] for r in py_trials)
            cpu_rust = min(r["cpu_us_per_step"] for r in rust_trials)
            row["python_cpu_overhead"] = round(cpu_py / cpu_rust - 1.0, 4)
        results.append({"envs": n, **row})
    print(json.dumps({
        "embodiment": args.embodiment, "debris": args.debris, "render": args.render, "reward": args.reward,
        "steps": args.steps, "repeat": args.repeat, "python_version": sys.version.split()[0],
        "cores": os.cpu_count(), "load_avg_1min": round(os.getloadavg()[0], 2), "results": results,
    }))  # fmt: skip


if __name__ == "__main__":
    main()
