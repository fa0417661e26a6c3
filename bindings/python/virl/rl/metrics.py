"""What a SAC run writes as it goes: one CSV row per evaluation (and TensorBoard scalars when
``tensorboard`` is installed), a progress bar, and the run's eval-score plot."""

from __future__ import annotations

import csv
import math
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from virl.atomic_write import atomic_path

CSV_FIELDS = (
    "env_steps",
    "updates",
    "wall_s",
    "eval_score_mean",
    "eval_success_rate",
    "eval_return_mean",
    "train_return_mean",
    "loss_actor",
    "loss_qvalue",
    "loss_alpha",
    "alpha",
    "entropy",
)


class MetricsLogger:
    """One CSV row per evaluation (``metrics.csv``) and, if ``torch.utils.tensorboard`` imports
    (it needs the ``tensorboard`` package), the same scalars as TensorBoard events."""

    def __init__(self, out_dir: Path, tensorboard: bool, resume_steps: int | None) -> None:
        self.path = out_dir / "metrics.csv"
        self.rows: list[dict[str, Any]] = []
        if resume_steps is not None and self.path.exists():
            # Keep the rows up to the checkpoint; later ones are redone after the resume.
            with self.path.open(newline="") as f:
                self.rows = [r for r in csv.DictReader(f) if int(r["env_steps"]) <= resume_steps]
        with self.path.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=CSV_FIELDS)
            writer.writeheader()
            writer.writerows(self.rows)
        self.writer = None
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:
                print("tensorboard is not installed: TensorBoard logging is off", file=sys.stderr)
            else:
                self.writer = SummaryWriter(log_dir=str(out_dir / "tensorboard"))

    def log(self, row: Mapping[str, Any]) -> None:
        row = {k: row.get(k, "") for k in CSV_FIELDS}
        self.rows.append(row)
        with self.path.open("a", newline="") as f:
            csv.DictWriter(f, fieldnames=CSV_FIELDS).writerow(row)
        log_metrics(self.writer, row, int(row["env_steps"]))

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


def log_metrics(writer: Any, metrics: Mapping[str, Any], step: int) -> None:
    """Writes the finite numeric metrics as TensorBoard scalars (no-op without a writer)."""
    if writer is None:
        return
    for name, value in metrics.items():
        if name == "env_steps" or value == "" or value is None:
            continue
        value = float(value)
        if math.isfinite(value):
            writer.add_scalar(f"sac/{name}", value, step)
    writer.flush()


class Progress:
    """``tqdm`` if it is installed, else a line to stderr every 10% of the run."""

    def __init__(self, total: int, initial: int, enabled: bool) -> None:
        self.total, self.n, self.initial, self.enabled = total, initial, initial, enabled
        self.bar: Any = None
        self.next_print = initial
        self.start = time.monotonic()
        if enabled:
            try:
                from tqdm import tqdm
            except ImportError:
                pass
            else:
                self.bar = tqdm(total=total, initial=initial, unit="step", dynamic_ncols=True)

    def update(self, n: int, postfix: Mapping[str, Any] | None = None) -> None:
        self.n += n
        if not self.enabled:
            return
        if self.bar is not None:
            self.bar.update(n)
            if postfix:
                self.bar.set_postfix(postfix, refresh=False)
        elif self.n >= self.next_print:
            rate = (self.n - self.initial) / max(time.monotonic() - self.start, 1e-9)
            extra = " ".join(f"{k}={v}" for k, v in (postfix or {}).items())
            print(f"[{self.n}/{self.total}] {rate:.0f} steps/s {extra}", file=sys.stderr, flush=True)
            self.next_print = self.n + max(self.total // 10, 1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def save_plot(rows: list[dict[str, Any]], path: Path, title: str) -> bool:
    """eval_score (and success rate) against env steps as a PNG; False without matplotlib."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    steps = [int(r["env_steps"]) for r in rows]
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(steps, [float(r["eval_score_mean"]) for r in rows], marker="o", label="mean eval_score")
    ax.plot(steps, [float(r["eval_success_rate"]) for r in rows], ls="--", label="success rate")
    ax.set(xlabel="env steps", ylabel="eval_score", ylim=(-0.02, 1.02), title=title)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)
    return True


__all__ = ["CSV_FIELDS", "MetricsLogger", "Progress", "log_metrics", "save_plot"]
