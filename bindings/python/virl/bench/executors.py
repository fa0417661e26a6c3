"""Executors hand the grid's stages to workers in dependency order and report each stage's
start, finish or failure; they schedule nothing else.

- :class:`LocalExecutor`: a process pool (``spawn``) of ``jobs`` workers, each with its
  thread counts set and a fresh process per stage (a stage's memory goes back to the system
  when it ends); a stage is submitted when its dependencies are done.
- :class:`RayExecutor`: every stage a Ray task with its resource request (CPUs, GPU fraction),
  its dependencies passed as the results of their tasks so that Ray orders them; the same grid
  fills a cluster (``address``) or a local Ray instance. The output folder must be on a file
  system every node sees.

A failed stage's dependents are skipped and reported; the rest of the grid goes on.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from virl.bench.stages import StageFailed, run_stage, set_threads
from virl.bench.store import Stage

__all__ = ["Event", "LocalExecutor", "Outcome", "RayExecutor"]


@dataclass(frozen=True)
class Event:
    """``start``, ``done``, ``failed`` or ``skipped`` (a dependency failed), for a stage."""

    kind: str
    stage: Stage
    seconds: float = 0.0
    error: str = ""


@dataclass
class Outcome:
    """Stage ids by what happened to them in this run."""

    done: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    skipped: list[str] = field(default_factory=list)


def _init_worker(threads: int) -> None:
    set_threads(threads)


class LocalExecutor:
    """A process pool of ``jobs`` workers with ``threads`` threads each."""

    def __init__(self, jobs: int, threads: int = 1) -> None:
        self.jobs = max(1, jobs)
        self.threads = threads

    def _pool(self, ctx: Any) -> cf.ProcessPoolExecutor:
        return cf.ProcessPoolExecutor(
            self.jobs,
            mp_context=ctx,
            initializer=_init_worker,
            initargs=(self.threads,),
            max_tasks_per_child=1,
        )

    def run(self, root: Path, stages: Sequence[Stage], on_event: Callable[[Event], None]) -> Outcome:
        out = Outcome()
        by_id = {s.id: s for s in stages}
        todo = [s for s in stages if s.status(root) != "done"]
        finished = {s.id for s in stages if s.id not in {t.id for t in todo}}
        bad: set[str] = set()
        running: dict[cf.Future[dict[str, Any]], tuple[Stage, float]] = {}
        ctx = multiprocessing.get_context("spawn")
        pool = self._pool(ctx)
        try:
            while todo or running:
                # Skip what can no longer run; submit what is ready, up to one stage per worker.
                for s in [s for s in todo if any(d in bad for d in s.deps)]:
                    todo.remove(s)
                    bad.add(s.id)
                    out.skipped.append(s.id)
                    on_event(Event("skipped", s, error="a dependency failed"))
                for s in [s for s in todo if all(d in finished or d not in by_id for d in s.deps)]:
                    if len(running) >= self.jobs:
                        break
                    todo.remove(s)
                    running[pool.submit(run_stage, str(root), s.to_dict(), self.threads)] = (
                        s,
                        time.monotonic(),
                    )
                    on_event(Event("start", s))
                if not running:
                    continue
                done, _ = cf.wait(running, return_when=cf.FIRST_COMPLETED)
                for fut in done:
                    s, t0 = running.pop(fut)
                    try:
                        fut.result()
                    except cf.process.BrokenProcessPool:
                        # A worker died (killed, out of memory): the stage failed; start a new pool.
                        msg = "its worker process died"
                        bad.add(s.id)
                        out.failed[s.id] = msg
                        on_event(Event("failed", s, time.monotonic() - t0, msg))
                        pool.shutdown(wait=False, cancel_futures=True)
                        for other, (o, _t) in list(running.items()):
                            running.pop(other)
                            todo.insert(0, o)
                        pool = self._pool(ctx)
                        break
                    except Exception as e:
                        bad.add(s.id)
                        out.failed[s.id] = str(e)
                        on_event(Event("failed", s, time.monotonic() - t0, str(e)))
                    else:
                        finished.add(s.id)
                        out.done.append(s.id)
                        on_event(Event("done", s, time.monotonic() - t0))
        except BaseException:
            # Interrupted (Ctrl-C, SIGTERM via the CLI): stop the running stages now rather than
            # wait for them; each resumes from its files on the next run.
            _terminate_workers(pool)
            raise
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
        return out


def _terminate_workers(pool: cf.ProcessPoolExecutor) -> None:
    """Terminates a process pool's workers and waits for them to exit."""
    # The pool has no public way to stop running tasks; its worker processes are `_processes`.
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        if p.is_alive():
            p.terminate()
    for p in procs:
        p.join(timeout=30)


def _ray_stage(root: str, stage_dict: dict[str, Any], threads: int, *deps: Any) -> dict[str, Any]:
    """A Ray task: the dependencies' results arrive as arguments (Ray runs it after them)."""
    return run_stage(root, stage_dict, threads)


class RayExecutor:
    """Every stage a Ray task (``num_cpus`` = the stage's threads, ``num_gpus`` its GPU
    fraction). ``address`` None starts a local Ray instance of ``jobs`` CPUs; ``"auto"`` or
    ``"ray://host:10001"`` joins a running cluster."""

    def __init__(self, address: str | None = None, jobs: int | None = None, threads: int = 1) -> None:
        self.address = address
        self.jobs = jobs
        self.threads = threads

    def run(self, root: Path, stages: Sequence[Stage], on_event: Callable[[Event], None]) -> Outcome:
        try:
            import ray
        except ImportError:
            raise RuntimeError("the ray executor needs Ray: pip install 'virl[bench]'") from None
        out = Outcome()
        started_here = not ray.is_initialized()
        if started_here:
            env = {"RAYON_NUM_THREADS": str(self.threads), "OMP_NUM_THREADS": str(self.threads)}
            kwargs: dict[str, Any] = {
                "include_dashboard": False,
                "log_to_driver": False,
                "runtime_env": {"env_vars": env},
            }
            if self.address is None and self.jobs is not None:
                kwargs["num_cpus"] = self.jobs
            ray.init(address=self.address, **kwargs)
        try:
            task = ray.remote(max_retries=0)(_ray_stage)
            refs: dict[str, Any] = {}
            meta: dict[Any, Stage] = {}
            for s in stages:  # dependency order: a stage's dependencies have refs already
                if s.status(root) == "done":
                    continue
                dep_refs = [refs[d] for d in s.deps if d in refs]
                ref = task.options(
                    num_cpus=s.resources.get("cpus", 1.0), num_gpus=s.resources.get("gpus", 0.0), name=s.id
                ).remote(str(root), s.to_dict(), self.threads, *dep_refs)
                refs[s.id] = ref
                meta[ref] = s
                on_event(Event("start", s))
            t0 = time.monotonic()
            pending = list(meta)
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                s = meta[ready[0]]
                try:
                    res = ray.get(ready[0])
                except Exception as e:
                    cause = getattr(e, "cause", None) or e
                    # A failed dependency surfaces here as that dependency's own error.
                    if isinstance(cause, StageFailed) and str(cause).startswith(f"{s.id}:"):
                        out.failed[s.id] = str(cause)
                        on_event(Event("failed", s, time.monotonic() - t0, str(cause)))
                    else:
                        out.skipped.append(s.id)
                        on_event(Event("skipped", s, error="a dependency failed"))
                else:
                    out.done.append(s.id)
                    on_event(Event("done", s, float(res.get("seconds", 0.0))))
        finally:
            if started_here:
                ray.shutdown()
        return out
