"""``virl-bench`` (or ``python -m virl.bench``): the benchmark grid.

    virl-bench run --tasks extrapolation-2to3,extrapolation-1to3 --methods virl,xirl \\
        --embodiments long_stick,medium_stick --seeds 3 --budget cpu --out bench/cpu --jobs 2
    virl-bench run ... --executor ray [--ray-address auto]
    virl-bench report bench/cpu
    virl-bench collect other-machine/bench/cpu --into bench/cpu [--results-only]

``run`` expands the grid into stages, skips the finished ones, runs the rest (resuming what
they had written) and writes the report; a failed stage is reported and its dependents are
skipped, the rest goes on, and the next run retries it (exit status 1 while any failed).
Trailing ``key=value`` arguments override the grid's config (``virl/bench/conf/grid.yaml``).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any

from virl.bench.collect import collect, is_results_only, reopen
from virl.bench.executors import Event, LocalExecutor, RayExecutor
from virl.bench.grid import EMBODIMENTS, Cell, Plan, expand, load_grid
from virl.bench.store import Stage, write_grid_json
from virl.errors import ConfigError, VirlError
from virl.folder_lock import FolderLock

__all__ = ["main", "run"]


def _csv(text: str | None) -> list[str] | None:
    return None if text is None else [t.strip() for t in text.split(",") if t.strip()]


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="virl-bench", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run (or resume) a grid, then report it")
    r.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="override a key of the grid config")
    r.add_argument("--tasks", help="comma separated (default: every task)")
    r.add_argument("--methods", help="comma separated (default: every method)")
    r.add_argument(
        "--embodiments", help=f"held-out embodiments, comma separated (default: {','.join(EMBODIMENTS)})"
    )
    r.add_argument("--seeds", type=int, default=1, help="seeds 0..N-1 (default 1)")
    r.add_argument("--budget", default="smoke", help="smoke (default), cpu, paper, or one of --config")
    r.add_argument("--out", type=Path, required=True, help="the benchmark's folder")
    r.add_argument("--config", type=Path, help="a grid config merged over the package's")
    r.add_argument("--executor", choices=("local", "ray"), default="local")
    r.add_argument("--ray-address", help="a running Ray cluster (default: start a local Ray instance)")
    r.add_argument("--jobs", type=int, help="parallel stages (default: CPU cores / the budget's threads)")
    r.add_argument("--no-progress", action="store_true", help="no progress bar (the stage lines stay)")
    r.add_argument(
        "--only",
        help="run only these stage kinds and what they need, e.g. quality (the reward-quality table "
        "without SAC); kinds: demos, pretrain, quality, sac, random",
    )
    r.add_argument("--dry-run", action="store_true", help="list the stages and their status, run nothing")
    rep = sub.add_parser("report", help="write the CSVs, figures and summary of a benchmark folder")
    rep.add_argument("out", type=Path)
    col = sub.add_parser(
        "collect",
        help="copy the finished stages of benchmark folders into one (grids run in parts elsewhere)",
    )
    col.add_argument("sources", nargs="+", type=Path, metavar="SRC", help="benchmark folders")
    col.add_argument("--into", type=Path, required=True, help="the benchmark folder they go into")
    col.add_argument(
        "--results-only",
        action="store_true",
        help="only each stage's config, result and SAC metrics (small; a later run rebuilds the "
        "files a pending stage needs)",
    )
    return p.parse_args(argv)


class _Progress:
    """A bar over the grid's stages and one line per stage event."""

    def __init__(self, total: int, initial: int, enabled: bool, log_path: Path) -> None:
        self.bar: Any = None
        self.log = log_path.open("a")
        if enabled:
            try:
                from tqdm import tqdm
            except ImportError:
                pass
            else:
                self.bar = tqdm(
                    total=total, initial=initial, unit="stage", dynamic_ncols=True, file=sys.stderr
                )

    def line(self, text: str) -> None:
        stamped = f"{time.strftime('%H:%M:%S')} {text}"
        print(stamped, file=self.log, flush=True)
        if self.bar is not None:
            self.bar.write(stamped, file=sys.stderr)
        else:
            print(stamped, file=sys.stderr, flush=True)

    def event(self, root: Path, e: Event) -> None:
        folder = e.stage.folder(root)
        if e.kind == "start":
            self.line(f"start   {e.stage.id}")
        elif e.kind == "done":
            self.line(f"done    {e.stage.id} ({e.seconds:.0f} s)")
        elif e.kind == "failed":
            self.line(f"FAILED  {e.stage.id}: {e.error.splitlines()[0] if e.error else ''} -> {folder}")
        else:
            self.line(f"skipped {e.stage.id}: {e.error}")
        if e.kind != "start" and self.bar is not None:
            self.bar.update(1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        self.log.close()


def only(plan: Plan, kinds: list[str]) -> Plan:
    """The plan's stages of ``kinds`` and the stages they depend on; each cell keeps the stages
    that remain."""
    known = ("demos", "pretrain", "quality", "sac", "random")
    bad = [k for k in kinds if k not in known]
    if bad:
        raise ConfigError(f"--only: unknown stage kinds {bad}; known: {', '.join(known)}")
    by_id = {s.id: s for s in plan.stages}
    keep: set[str] = set()
    todo = [s.id for s in plan.stages if s.kind in kinds]
    while todo:
        sid = todo.pop()
        if sid not in keep:
            keep.add(sid)
            todo.extend(by_id[sid].deps)
    cells = [
        Cell(
            c.task,
            c.method,
            c.embodiment,
            c.seed,
            c.missed_detection_p,
            {k: v for k, v in c.stages.items() if v in keep},
        )
        for c in plan.cells
    ]
    return Plan([s for s in plan.stages if s.id in keep], [c for c in cells if c.stages], plan.budget)


def needed_results_only(stages: list[Stage], root: Path) -> set[str]:
    """The results-only stages (``virl-bench collect --results-only``) whose files a pending
    stage needs, directly or through another such stage."""
    by_id = {s.id: s for s in stages}
    need: set[str] = set()
    todo = [d for s in stages if s.status(root) != "done" for d in s.deps]
    while todo:
        sid = todo.pop()
        if sid in need or sid not in by_id or not is_results_only(root / sid):
            continue
        need.add(sid)
        todo.extend(by_id[sid].deps)
    return need


def run(args: argparse.Namespace) -> int:
    grid = load_grid(args.config, args.overrides)
    plan = expand(
        grid,
        budget=args.budget,
        tasks=_csv(args.tasks),
        methods=_csv(args.methods),
        embodiments=_csv(args.embodiments),
        seeds=args.seeds,
    )
    if args.only:
        plan = only(plan, _csv(args.only) or [])
    root: Path = args.out
    root.mkdir(parents=True, exist_ok=True)
    threads = int(grid["budgets"][args.budget].get("threads", 1))
    jobs = args.jobs or max(1, (os.cpu_count() or 1) // threads)
    status = {s.id: s.status(root) for s in plan.stages}
    rebuild = needed_results_only(plan.stages, root)
    if args.dry_run:
        for s in plan.stages:
            label = "rebuild" if s.id in rebuild else status[s.id]
            print(f"{label:8} {s.id}")
        n_done = sum(v == "done" for v in status.values()) - len(rebuild)
        print(f"{len(plan.stages)} stages, {n_done} done, {len(rebuild)} to rebuild, {len(plan.cells)} cells")
        return 0
    # One `run` per folder at a time; the stages lock their own folders too.
    with FolderLock(root, "benchmark"):
        # Collected results whose files a pending stage needs: run again (the same files).
        rebuild = needed_results_only(plan.stages, root)
        for sid in sorted(rebuild):
            reopen(root / sid)
        n_done = sum(s.status(root) == "done" for s in plan.stages)
        write_grid_json(
            root, [c.to_dict() for c in plan.cells], {s.id: s.to_dict() for s in plan.stages}, [args.budget]
        )
        progress = _Progress(len(plan.stages), n_done, not args.no_progress, root / "bench.log")
        progress.line(
            f"grid: {len(plan.stages)} stages ({n_done} done, {len(rebuild)} collected ones rebuilt), "
            f"{len(plan.cells)} cells, "
            f"budget {args.budget}, executor {args.executor}, {jobs} jobs x {threads} threads, in {root}"
        )
        t0 = time.monotonic()
        executor = (
            LocalExecutor(jobs, threads)
            if args.executor == "local"
            else RayExecutor(args.ray_address, None if args.ray_address else jobs, threads)
        )
        try:
            outcome = executor.run(root, plan.stages, lambda e: progress.event(root, e))
        finally:
            progress.line(f"grid finished in {time.monotonic() - t0:.0f} s")
            progress.close()
    from virl.bench.report import write_report

    summary = write_report(root)
    print(
        json.dumps(
            {
                "stages": len(plan.stages),
                "done_before": n_done,
                "done_now": len(outcome.done),
                "failed": outcome.failed,
                "skipped": len(outcome.skipped),
                "report": str(summary),
                "wall_s": round(time.monotonic() - t0, 1),
            }
        )
    )
    return 1 if outcome.failed or outcome.skipped else 0


def _exit_on_sigterm(signum: int, frame: Any) -> None:
    raise SystemExit(128 + signum)


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    try:
        if args.command == "run":
            # `kill PID` (a scheduler's timeout, say) unwinds like Ctrl-C, so that the local pool
            # stops its workers instead of leaving them running without it.
            signal.signal(signal.SIGTERM, _exit_on_sigterm)
            code = run(args)
        elif args.command == "collect":
            got = collect(args.sources, args.into, results_only=args.results_only)
            print(json.dumps(got.to_dict()))
            code = 0
        else:
            from virl.bench.report import write_report

            print(write_report(args.out))
            code = 0
    except VirlError as e:
        raise SystemExit(f"error: {e}") from None
    raise SystemExit(code)
