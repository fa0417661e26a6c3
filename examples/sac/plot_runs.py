"""Eval score against environment steps for several SAC runs, grouped by label, with the random
policy as a line: a PNG plot and a markdown table.

    python examples/sac/plot_runs.py --run "VIRL reward=runs/virl-s0,runs/virl-s1,runs/virl-s2" \\
        --run "env reward=runs/env-s0" --random runs/random.json --out runs/eval_score.png

Each run folder holds the ``results.json`` that ``train_sac.py`` writes. A run may also be one
of the results kept in ``examples/sac/results``: ``--run "env=examples/sac/results/NAME.json"``.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path
from typing import Any

import numpy as np

from virl.atomic_write import atomic_path


def load_group(spec: str) -> tuple[str, list[dict[str, Any]]]:
    """``"label=run1,run2"`` -> (label, results of each run). A run is a run folder (its
    ``results.json`` and ``metrics.csv``) or a results file kept in ``examples/sac/results``
    (``NAME.json``, with ``NAME.csv`` beside it for the curve against wall time)."""
    if "=" not in spec:
        raise SystemExit(f"--run {spec!r}: expected LABEL=RUN[,RUN...]")
    label, names = spec.split("=", 1)
    runs = []
    for d in names.split(","):  # a run folder or a kept results .json
        if d.endswith(".json"):
            if not Path(d).is_file():
                raise SystemExit(f"{d}: no such results file")
            path, metrics = Path(d), Path(d).with_suffix(".csv")
        else:
            path, metrics = Path(d) / "results.json", Path(d) / "metrics.csv"
        rows: list[dict[str, str]] = []
        if metrics.is_file():
            with metrics.open(newline="") as f:
                rows = list(csv.DictReader(f))
        if path.is_file():
            run = json.loads(path.read_text())
        elif rows:  # a run stopped before its end: its evaluations so far
            print(f"{d}: no results.json, using its metrics.csv ({rows[-1]['env_steps']} env steps)")
            run = stopped_run(rows)
        else:
            raise SystemExit(f"{d}: neither results.json nor metrics.csv (did the run start?)")
        # Wall time of each evaluation (metrics.csv), for the curve against wall time.
        if rows:
            run["wall_curve"] = [float(r["wall_s"]) for r in rows]
        runs.append(run)
    return label, runs


def stopped_run(rows: list[dict[str, str]]) -> dict[str, Any]:
    """What the plot and the table read from ``results.json``, from the evaluations of a run
    that was stopped before it wrote one."""
    curve = [[int(r["env_steps"]), float(r["eval_score_mean"])] for r in rows]
    scores = [v for _, v in curve]
    wall_s = float(rows[-1]["wall_s"])
    return {
        "curve": curve,
        "env_steps": curve[-1][0],
        "final_eval_score": scores[-1],
        "best_eval_score": max(scores),
        "wall_s": wall_s,
        "env_steps_per_s": curve[-1][0] / max(wall_s, 1e-9),
    }


def table(groups: list[tuple[str, list[dict[str, Any]]]], random: dict[str, Any] | None) -> str:
    """Markdown: per group, seeds, env steps, final eval score mean +- std, best, wall time."""
    rows = [
        "| run | seeds | env steps | final eval_score (mean +- std) | best | wall min (mean) | env steps/s |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for label, runs in groups:
        final = np.array([r["final_eval_score"] for r in runs])
        best = np.array([r["best_eval_score"] for r in runs])
        wall = np.mean([r["wall_s"] for r in runs]) / 60
        sps = np.mean([r["env_steps_per_s"] for r in runs])
        lo, hi = min(r["env_steps"] for r in runs), max(r["env_steps"] for r in runs)
        steps = f"{lo}" if lo == hi else f"{lo}-{hi}"  # runs stopped at different points
        rows.append(
            f"| {label} | {len(runs)} | {steps} | {final.mean():.3f} +- {final.std():.3f} "
            f"| {best.mean():.3f} | {wall:.1f} | {sps:.0f} |"
        )
    if random is not None:
        rows.append(f"| random policy | - | - | {random['eval_score_mean']:.3f} | - | - | - |")
    return "\n".join(rows)


def plot(
    groups: list[tuple[str, list[dict[str, Any]]]],
    random: dict[str, Any] | None,
    out: Path,
    title: str,
    paper: list[dict[str, Any]] | None = None,
) -> bool:
    """Two panels, eval_score against env steps and against wall minutes: mean curve and
    min-max band per group, the paper preset's first points (``paper``) dotted, the random policy
    as a line; False when matplotlib is missing."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.4), dpi=110, sharey=True)
    series = [(label, runs, "-") for label, runs in groups]
    if paper:
        series.append(("paper preset (first steps)", paper, ":"))
    for label, runs, ls in series:
        n = min(len(r["curve"]) for r in runs)
        steps = np.array([s for s, _ in runs[0]["curve"][:n]])
        scores = np.array([[v for _, v in r["curve"][:n]] for r in runs])
        name = f"{label} ({len(runs)} seed{'' if len(runs) == 1 else 's'})"
        line = axes[0].plot(steps, scores.mean(0), ls=ls, marker="o", ms=3, label=name)[0]
        color = line.get_color()
        if len(runs) > 1:
            axes[0].fill_between(steps, scores.min(0), scores.max(0), color=color, alpha=0.2)
        if all("wall_curve" in r for r in runs):
            wall = np.array([r["wall_curve"][:n] for r in runs]).mean(0) / 60
            axes[1].plot(wall, scores.mean(0), ls=ls, marker="o", ms=3, color=color)
            if len(runs) > 1:
                axes[1].fill_between(wall, scores.min(0), scores.max(0), color=color, alpha=0.2)
    for ax, xlabel in zip(axes, ("environment steps", "wall minutes (mean over seeds)"), strict=True):
        if random is not None:
            ax.axhline(random["eval_score_mean"], color="grey", linestyle="--", label="random policy")
        ax.set_xlabel(xlabel)
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("mean eval_score (deterministic policy)")
    axes[0].legend(loc="upper left", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out) as tmp:
        fig.savefig(tmp)
    plt.close(fig)
    return True


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    runs_help = "LABEL=RUN[,RUN...] (repeatable): run folders or results .json files"
    p.add_argument("--run", action="append", required=True, help=runs_help)
    p.add_argument("--random", type=Path, help="random_baseline.py's JSON")
    p.add_argument("--paper", help="RUN[,RUN...] of paper-preset runs, drawn dotted")
    p.add_argument("--out", type=Path, required=True, help="PNG to write")
    p.add_argument("--title", default="SAC on Sweep-to-Goal")
    args = p.parse_args()
    groups = [load_group(s) for s in args.run]
    random = json.loads(args.random.read_text()) if args.random else None
    paper = load_group(f"paper={args.paper}")[1] if args.paper else None
    print(table(groups + ([("paper preset", paper)] if paper else []), random))
    if plot(groups, random, args.out, args.title, paper):
        print(f"plot: {args.out}")
    else:
        print("matplotlib is not installed: no plot")


if __name__ == "__main__":
    main()
