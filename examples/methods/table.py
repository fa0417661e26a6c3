"""The Markdown table of examples/methods/task1.sh's output folder: one row per method, demo
setting and held-out embodiment (GraphIRL's extrapolation cells say n/a).

Usage: python examples/methods/table.py OUT
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

METHODS = ["virl", "virl-no-agent", "xirl", "tcn", "lifs", "graphirl", "graphirl-any"]
HEADER = (
    "| held out | demos | method | train s | Spearman(reward, time) | last > first | alignment tau "
    "| partial-progress tau | mean reward at k = 0 / 1 / 2 / 3 | corr. env reward (random) |\n"
    "|---|---|---|---:|---:|---:|---:|---:|---|---:|"
)


def fmt(x: float | None, digits: int = 3) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def row(cell: Path, method: str) -> str | None:
    holdout, debris = cell.name.rsplit("-", 1)
    train, evalf = cell / f"{method}.train.json", cell / f"{method}.eval.json"
    if not (train.exists() and evalf.exists() and evalf.stat().st_size > 0):
        return None
    t, e = json.loads(train.read_text()), json.loads(evalf.read_text())
    head = f"| {holdout} | {debris} debris | {method} | {t['train_seconds']:.0f} |"
    if not e["applicable"]:
        return head + " n/a | n/a | n/a | n/a | n/a (fixed object count) | n/a |"
    p = e["partial_progress"]
    per_k = " / ".join(fmt(r) for r in p["mean_reward_per_k"])
    return (
        f"{head} {fmt(e['spearman_reward_time'])} | {e['last_above_first']:.0%} | {fmt(e['kendall_tau'])} "
        f"| {fmt(p['kendall_tau'])} | {per_k} | {fmt(e['random_rollouts']['corr_reward_env_reward'], 2)} |"
    )


def main(out: Path) -> None:
    print(HEADER)
    for cell in sorted(p for p in out.iterdir() if p.is_dir()):
        for m in METHODS:
            r = row(cell, m)
            if r:
                print(r)


if __name__ == "__main__":
    main(Path(sys.argv[1]))
