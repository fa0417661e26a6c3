"""``virl-bench report DIR``: the files a reader opens, from a benchmark folder's ``grid.json``
and its stages' results (whatever is done so far):

    DIR/report/
        curves.csv            every SAC evaluation: task, row, embodiment, seed, p, env steps,
                              eval score, wall seconds
        final_scores.csv      each SAC run's final eval score and the random policy's
        reward_quality.csv    every reward-quality number of every (task, method, embodiment, seed, p)
        reward_quality.md     method x task x embodiment: Spearman and partial-progress tau, mean +- std
        <task>[-p<p>].png     the paper's layout: one panel per held-out embodiment, eval score
                              against env steps, mean and spread over seeds, one line per method,
                              the env's dense and sparse rewards and the random policy as references
        summary.md            the tables and figures, and what is not done yet
"""

from __future__ import annotations

import csv
import math
import os
import statistics
from collections import defaultdict
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from virl.atomic_write import atomic_path, write_text_atomic
from virl.bench.store import read_json

__all__ = ["write_report"]

REFERENCES = ("env", "sparse", "random")
QUALITY_FIELDS = (
    "applicable",
    "spearman_reward_time",
    "last_above_first",
    "kendall_tau",
    "partial_progress_tau",
    "random_corr_score",
    "random_corr_env_reward",
    "expert_corr_score",
    "expert_corr_env_reward",
    "reward_frames_per_s",
)


def _write_csv(path: Path, fields: Sequence[str], rows: Iterable[dict[str, Any]]) -> None:
    with atomic_path(path) as tmp, tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(fields))
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in fields})


def _result(root: Path, stage_id: str | None) -> dict[str, Any] | None:
    if stage_id is None:
        return None
    path = root / stage_id / "result.json"
    return read_json(path) if path.is_file() else None


def _quality_row(q: dict[str, Any]) -> dict[str, Any]:
    row: dict[str, Any] = {"applicable": q.get("applicable", True)}
    for k in ("spearman_reward_time", "last_above_first", "kendall_tau", "reward_frames_per_s"):
        row[k] = q.get(k)
    row["partial_progress_tau"] = (q.get("partial_progress") or {}).get("kendall_tau")
    for kind in ("random", "expert"):
        r = q.get(f"{kind}_rollouts") or {}
        row[f"{kind}_corr_score"] = r.get("corr_reward_score")
        row[f"{kind}_corr_env_reward"] = r.get("corr_reward_env_reward")
    return row


def _mean_std(values: Sequence[float]) -> tuple[float, float]:
    vals = [v for v in values if v is not None and math.isfinite(v)]
    if not vals:
        return math.nan, math.nan
    return statistics.fmean(vals), (statistics.pstdev(vals) if len(vals) > 1 else 0.0)


def _fmt(values: Sequence[float], digits: int = 2) -> str:
    m, s = _mean_std(values)
    if math.isnan(m):
        return "-"
    return f"{m:.{digits}f}" if len(values) < 2 else f"{m:.{digits}f} ± {s:.{digits}f}"


def quality_cell(rows: Sequence[dict[str, Any]], in_task: bool) -> str:
    """A reward-quality table cell: Spearman / partial-progress tau (mean ± std over the seeds'
    rows); n/a where the method cannot take the task's object count, — where the task leaves the
    embodiment out (``in_task`` false), empty where nothing has run yet."""
    if not rows:
        return "" if in_task else "—"
    if not all(r["applicable"] for r in rows):
        return "n/a"
    sp = _fmt([r["spearman_reward_time"] for r in rows])
    pp = _fmt([r["partial_progress_tau"] for r in rows])
    return f"{sp} / {pp}"


def final_cell(scores: Sequence[float], env_scores: Sequence[float], reference: bool) -> str:
    """A summary table cell: the final eval scores' mean (± std and the seed count n when there
    are several) and, for a learned reward, the mean as a share of the env reward's mean."""
    if not scores:
        return ""
    cell = _fmt(scores) + (f", n={len(scores)}" if len(scores) > 1 else "")
    if env_scores and not reference and statistics.fmean(env_scores) > 0:
        cell += f" ({statistics.fmean(scores) / statistics.fmean(env_scores):.0%} of env)"
    return cell


def _panel_key(cell: dict[str, Any]) -> str:
    p = float(cell["missed_detection_p"])
    return cell["task"] if p == 0 else f"{cell['task']}-p{p:g}"


def _row_order(row: str) -> tuple[bool, str]:
    return (row in REFERENCES, row)


def _common_points(runs: list[list[list[float]]]) -> int:
    """How many evaluations every run of a panel's row has (0 without runs): what its line draws,
    and the one condition for a row to be drawn and counted in the legend."""
    return min((len(r) for r in runs), default=0)


def row_styles(curves: dict[str, dict[str, list[list[list[float]]]]]) -> dict[str, tuple[int, str]]:
    """Each row's ``(colour index, legend label)`` over all of a figure's panels: one colour per row
    whichever panels have it (a colour cycle per panel would give a row another row's colour
    where a panel lacks some rows), and its seed count, or their range where panels differ."""
    counts: dict[str, list[int]] = defaultdict(list)
    for rows in curves.values():
        for row, runs in rows.items():
            if _common_points(runs) > 0:
                counts[row].append(len(runs))
    ordered = sorted(counts, key=_row_order)
    styles = {}
    for i, row in enumerate(ordered):
        lo, hi = min(counts[row]), max(counts[row])
        name = {"env": "env reward (dense)", "sparse": "env reward (sparse)"}.get(row, row)
        n = f"n={lo}" if lo == hi else f"n={lo}-{hi}"
        styles[row] = (i, f"{name} ({n})")
    return styles


def _plot(
    path: Path, title: str, curves: dict[str, dict[str, list[list[list[float]]]]], randoms: dict[str, float]
) -> bool:
    """One panel per embodiment: mean +- std over seeds (truncated to the shortest run), one
    line per row in the same colour on every panel; references dashed, random dotted; one
    legend for the figure."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    styles = row_styles(curves)
    cmap = plt.get_cmap("tab10" if len(styles) <= 10 else "tab20")
    embs = sorted(curves)
    fig, axes = plt.subplots(
        1, len(embs), figsize=(max(6.4, 4.2 * len(embs)), 4.4), squeeze=False, sharey=True
    )
    legend: dict[str, Any] = {}
    for ax, emb in zip(axes[0], embs, strict=True):
        for row, runs in sorted(curves[emb].items(), key=lambda kv: _row_order(kv[0])):
            n = _common_points(runs)
            if n == 0:
                continue
            steps = [runs[0][i][0] / 1000 for i in range(n)]
            mean = [statistics.fmean(r[i][1] for r in runs) for i in range(n)]
            std = [statistics.pstdev([r[i][1] for r in runs]) if len(runs) > 1 else 0.0 for i in range(n)]
            color = cmap(styles[row][0])
            ls = "--" if row in ("env", "sparse") else "-"
            (line,) = ax.plot(steps, mean, marker="o", ms=3, color=color, ls=ls)
            legend.setdefault(row, line)
            low = [m - s for m, s in zip(mean, std, strict=True)]
            high = [m + s for m, s in zip(mean, std, strict=True)]
            ax.fill_between(steps, low, high, color=color, alpha=0.15)
        if emb in randoms:
            legend["random"] = ax.axhline(randoms[emb], color="gray", ls=":")
        ax.set(title=f"held out: {emb}", xlabel="env steps (thousands)", ylim=(-0.02, 1.02))
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("eval score")
    rows = [r for r in styles if r in legend] + (["random"] if "random" in legend else [])
    labels = [styles[r][1] if r in styles else "random policy" for r in rows]
    fig.legend([legend[r] for r in rows], labels, fontsize=7, loc="lower center", ncol=4, frameon=False)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0.14, 1, 1))
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return True


def write_report(root: str | os.PathLike[str]) -> Path:
    """Writes ``root/report/`` from what is done; returns the summary's path."""
    root = Path(root)
    grid_path = root / "grid.json"
    if not grid_path.is_file():
        from virl.errors import InputError

        raise InputError(
            f"{root}: no grid.json (not a benchmark folder; run `virl-bench run --out {root}` first)"
        )
    grid = read_json(grid_path)
    out = root / "report"
    out.mkdir(exist_ok=True)
    cells: list[dict[str, Any]] = grid["cells"]

    curve_rows: list[dict[str, Any]] = []
    final_rows: list[dict[str, Any]] = []
    quality_rows: list[dict[str, Any]] = []
    missing: set[str] = set()
    # panel -> embodiment -> row -> [curve per seed]
    curves: dict[str, dict[str, dict[str, list[list[list[float]]]]]] = defaultdict(lambda: defaultdict(dict))
    randoms: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    finals: dict[tuple[str, str, str], list[float]] = defaultdict(list)
    for c in cells:
        base = {k: c[k] for k in ("task", "method", "embodiment", "seed", "missed_detection_p")}
        panel = _panel_key(c)
        for sid in c["stages"].values():
            if _result(root, sid) is None:
                missing.add(sid)
        if "random" in c["stages"]:
            r = _result(root, c["stages"]["random"])
            if r is not None:
                randoms[panel][c["embodiment"]].append(float(r["eval_score_mean"]))
                final_rows.append({**base, "final_eval_score": r["eval_score_mean"], "env_steps": 0})
                finals[(panel, c["method"], c["embodiment"])].append(float(r["eval_score_mean"]))
        if "sac" in c["stages"]:
            r = _result(root, c["stages"]["sac"])
            if r is not None:
                curve = r.get("curve") or []
                run_dir = root / c["stages"]["sac"] / "run" / "metrics.csv"
                walls: dict[int, str] = {}
                if run_dir.is_file():
                    with run_dir.open(newline="") as f:
                        walls = {int(m["env_steps"]): m["wall_s"] for m in csv.DictReader(f)}
                for steps, score in curve:
                    curve_rows.append(
                        {**base, "env_steps": steps, "eval_score": score, "wall_s": walls.get(int(steps), "")}
                    )
                curves[panel][c["embodiment"]].setdefault(c["method"], []).append(curve)
                final_rows.append(
                    {**base, "final_eval_score": r.get("final_eval_score"), "env_steps": r.get("env_steps"),
                     "wall_s": r.get("wall_s"), "env_steps_per_s": r.get("env_steps_per_s")}
                )  # fmt: skip
                if r.get("final_eval_score") is not None:
                    finals[(panel, c["method"], c["embodiment"])].append(float(r["final_eval_score"]))
        elif c["method"] not in REFERENCES and "quality" in c["stages"]:
            # No SAC stage: n/a where the method cannot take the task's object count (its quality
            # result says so); a cell run for its reward quality only gets no row.
            q = _result(root, c["stages"]["quality"])
            if q is not None and not q.get("applicable", True):
                final_rows.append({**base, "final_eval_score": "n/a"})
        if "quality" in c["stages"]:
            q = _result(root, c["stages"]["quality"])
            if q is not None:
                quality_rows.append({**base, **_quality_row(q)})

    base_fields = ("task", "method", "embodiment", "seed", "missed_detection_p")
    _write_csv(out / "curves.csv", (*base_fields, "env_steps", "eval_score", "wall_s"), curve_rows)
    _write_csv(
        out / "final_scores.csv",
        (*base_fields, "final_eval_score", "env_steps", "wall_s", "env_steps_per_s"),
        final_rows,
    )
    _write_csv(out / "reward_quality.csv", (*base_fields, *QUALITY_FIELDS), quality_rows)

    figures = []
    for panel in sorted(curves):
        rand = {e: statistics.fmean(v) for e, v in randoms[panel].items() if v}
        path = out / f"{panel}.png"
        if _plot(path, f"{panel}: SAC on the held-out embodiment", curves[panel], rand):
            figures.append(path.name)

    # Reward-quality table: method x (task, embodiment), Spearman and partial-progress tau.
    q_by: dict[tuple[str, str, str], list[dict[str, Any]]] = defaultdict(list)
    for r in quality_rows:
        q_by[(_panel_key(r), r["method"], r["embodiment"])].append(r)
    panels = sorted({k[0] for k in q_by})
    methods = sorted({k[1] for k in q_by})
    embs = sorted({k[2] for k in q_by})

    in_grid = {(_panel_key(c), c["embodiment"]) for c in cells}

    lines = [
        "# Reward quality on the held-out embodiment",
        "",
        "Each cell: Spearman(reward, time) on the held-out embodiment's videos / Kendall's tau of the",
        "partial-progress test (the expert stopped after k debris), mean ± std over seeds; n/a: the",
        "method cannot take the task's object count; —: the task leaves that embodiment out; empty:",
        "not run yet.",
        "",
    ]
    for panel in panels:
        lines += [f"## {panel}", "", "| method | " + " | ".join(embs) + " |", "|---" * (len(embs) + 1) + "|"]
        for m in methods:
            method_cells = [quality_cell(q_by[(panel, m, e)], (panel, e) in in_grid) for e in embs]
            lines.append(f"| {m} | " + " | ".join(method_cells) + " |")
        lines.append("")
    write_text_atomic(out / "reward_quality.md", "\n".join(lines))

    # Final eval scores: rows x embodiments, per panel, with the fraction of the env reward's score.
    summary = [
        "# Benchmark summary",
        "",
        f"Folder: `{root}`; budgets run here: {', '.join(grid.get('budgets', []))}.",
        "",
    ]
    # The stages the cells read, and what those depend on (grid.json also keeps stages of
    # earlier grids in this folder that no cell reads any more).
    needed: set[str] = set()
    todo = [sid for c in cells for sid in c["stages"].values()]
    while todo:
        sid = todo.pop()
        if sid not in needed:
            needed.add(sid)
            todo.extend(grid["stages"].get(sid, {}).get("deps", []))
    n_missing = sum(_result(root, sid) is None for sid in needed)
    summary.append(f"Stages: {len(needed)} in the grid, {len(needed) - n_missing} done.")
    if missing:
        summary.append(
            f"Not done (yet, or failed: see `bench.log`): {len(missing)} stages; "
            "the tables show what is done."
        )
    summary.append("")
    for panel in sorted({_panel_key(c) for c in cells}):
        rows = sorted({k[1] for k in finals if k[0] == panel}, key=lambda r: (r in REFERENCES, r))
        pembs = sorted({k[2] for k in finals if k[0] == panel})
        if not rows:
            continue
        summary += [f"## {panel}: final eval score (SAC, held-out embodiment)", ""]
        if f"{panel}.png" in figures:
            summary += [f"![{panel}]({panel}.png)", ""]
        summary += ["| row | " + " | ".join(pembs) + " |", "|---" * (len(pembs) + 1) + "|"]
        for row in rows:
            vals = []
            for e in pembs:
                v = finals.get((panel, row, e), [])
                vals.append(final_cell(v, finals.get((panel, "env", e), []), row in REFERENCES))
            summary.append(f"| {row} | " + " | ".join(vals) + " |")
        summary.append("")
    summary += [
        "## Reward quality",
        "",
        "See [reward_quality.md](reward_quality.md); numbers in `reward_quality.csv`,",
        "curves in `curves.csv`, final scores in `final_scores.csv`.",
        "",
    ]
    path = out / "summary.md"
    write_text_atomic(path, "\n".join(summary))
    return path
