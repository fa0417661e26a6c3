"""What each kind of stage does, run in a worker process (a local pool's or a Ray worker):
:func:`run_stage` takes the stage's folder lock, runs the job with the wheel's own code (the Rust
jobs through :mod:`virl.jobs` and :mod:`virl.demos`, SAC through :mod:`virl.rl`), logs to the
stage's ``log.txt`` and writes ``result.json`` last. A failure writes ``failed.json`` with the
error and re-raises; the next run retries the stage, resuming from what it had written."""

from __future__ import annotations

import contextlib
import copy
import os
import sys
import time
import traceback
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

from virl.bench.store import Stage, read_json, write_json_atomic
from virl.folder_lock import FolderLock

__all__ = ["StageFailed", "run_stage", "set_threads"]


class StageFailed(RuntimeError):
    """A stage raised: the message names the stage, its folder and the error."""


def set_threads(threads: int) -> None:
    """Thread counts of every library a stage uses; call before they start their pools."""
    for var in ("RAYON_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = str(threads)


@contextlib.contextmanager
def _output_to(log: IO[str]) -> Iterator[None]:
    """The process's stdout and stderr (file descriptors 1 and 2, so the Rust side's output and
    any logging handler bound to ``sys.stderr`` too) go to ``log`` for the block."""
    for stream in (sys.stdout, sys.stderr):
        stream.flush()
    saved = [os.dup(1), os.dup(2)]
    try:
        os.dup2(log.fileno(), 1)
        os.dup2(log.fileno(), 2)
        yield
    finally:
        for stream in (sys.stdout, sys.stderr):
            stream.flush()
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in saved:
            os.close(fd)


def _demos(cfg: dict[str, Any], folder: Path, root: Path, log: IO[str]) -> dict[str, Any]:
    import virl.demos

    def progress(done: int, total: int) -> None:
        if done == total or done % max(total // 10, 1) == 0:
            print(f"{done}/{total} videos", file=log, flush=True)

    manifest = virl.demos.generate(
        folder / "data",
        embodiments=cfg["embodiments"],
        debris=cfg["debris"],
        variant=cfg["variant"],
        episodes=int(cfg["episodes"]),
        valid_fraction=float(cfg["valid_fraction"]),
        size=int(cfg["size"]),
        seed=int(cfg["seed"]),
        progress=progress,
    )
    return {"videos": len(manifest["videos"]), "data": "data"}


def _pretrain(cfg: dict[str, Any], folder: Path, root: Path, log: IO[str]) -> dict[str, Any]:
    import virl.jobs

    last = [0.0]

    def progress(step: int, total: int, loss: float, line: str | None) -> None:
        if line is not None:
            print(line, file=log, flush=True)
        elif step == total or time.monotonic() - last[0] > 10:
            last[0] = time.monotonic()
            print(f"step {step}/{total} loss {loss:.5f}", file=log, flush=True)

    spec = {k: v for k, v in cfg.items() if k != "data" and v is not None}
    summary = virl.jobs.pretrain(
        data=root / cfg["data"] / "data", out=folder / "encoder", progress=progress, **spec
    )
    return {**summary, "encoder": "encoder"}


def _quality(cfg: dict[str, Any], folder: Path, root: Path, log: IO[str]) -> dict[str, Any]:
    import virl.jobs

    env = {
        "embodiment": cfg["embodiment"],
        "debris": int(cfg["debris"]),
        "variant": cfg["variant"],
        "random_rollouts": int(cfg["random_rollouts"]),
        "expert_rollouts": int(cfg["expert_rollouts"]),
        "partial_progress_layouts": int(cfg["partial_progress_layouts"]),
    }
    report = virl.jobs.eval_reward(
        encoder=str(root / cfg["encoder"] / "encoder"),
        data=root / cfg["data"] / "data",
        embodiments=[cfg["embodiment"]],
        debris=[int(cfg["debris"])],
        max_videos=cfg["max_videos"],
        missed_detection_p=float(cfg["missed_detection_p"]),
        seed=int(cfg["seed"]),
        env=env,
        **({"device": cfg["device"]} if "device" in cfg else {}),
    )
    report.pop("per_video", None)
    # Paths inside the report are this machine's; the stage's config names its inputs.
    report.pop("encoder", None)
    report.pop("data", None)
    return report


def _sac(cfg: dict[str, Any], folder: Path, root: Path, log: IO[str]) -> dict[str, Any]:
    from virl.rl.loop import train

    sac = copy.deepcopy(cfg["sac"])
    if cfg.get("encoder"):
        sac["env"]["encoder"] = str(root / cfg["encoder"] / "encoder")
    results = train(sac, folder / "run", resume=True, progress=False, command="virl-bench")
    results.pop("encoder", None)
    return {**results, "run": "run"}


def _random(cfg: dict[str, Any], folder: Path, root: Path, log: IO[str]) -> dict[str, Any]:
    from virl.rl.random_policy import random_eval_score

    return random_eval_score(
        cfg["env_id"], cfg["embodiment"], int(cfg["episodes"]), int(cfg["seed"]), cfg.get("kwargs") or {}
    )


KINDS: dict[str, Callable[[dict[str, Any], Path, Path, IO[str]], dict[str, Any]]] = {
    "demos": _demos,
    "pretrain": _pretrain,
    "quality": _quality,
    "sac": _sac,
    "random": _random,
}


def run_stage(root: str, stage_dict: dict[str, Any], threads: int = 1) -> dict[str, Any]:
    """Runs one stage (or returns its result if it is done) and returns ``{"id", "seconds",
    "skipped"}``; raises :class:`StageFailed` after writing ``failed.json``. A stage another
    process is running is waited for."""
    set_threads(threads)
    stage = Stage.from_dict(stage_dict)
    root_path = Path(root)
    folder = stage.folder(root_path)
    if stage.status(root_path) == "done":
        return {"id": stage.id, "seconds": 0.0, "skipped": True}
    t0 = time.monotonic()
    with FolderLock(folder, "benchmark stage", wait=True):
        if stage.status(root_path) == "done":  # another process finished it while we waited
            return {"id": stage.id, "seconds": 0.0, "skipped": True}
        with contextlib.suppress(FileNotFoundError):
            (folder / "failed.json").unlink()
        write_json_atomic(folder / "stage.json", {"kind": stage.kind, **stage.config})
        with (folder / "log.txt").open("a") as log:
            print(f"== {time.strftime('%Y-%m-%d %H:%M:%S')} start (pid {os.getpid()})", file=log, flush=True)
            try:
                with _output_to(log):
                    result = KINDS[stage.kind](stage.config, folder, root_path, log)
            except BaseException as e:
                write_json_atomic(
                    folder / "failed.json",
                    {"error": f"{type(e).__name__}: {e}", "traceback": traceback.format_exc()},
                )
                print(traceback.format_exc(), file=log, flush=True)
                raise StageFailed(
                    f"{stage.id}: {type(e).__name__}: {e} (log: {folder / 'log.txt'})"
                ) from None
            seconds = time.monotonic() - t0
            write_json_atomic(folder / "result.json", {**result, "stage_seconds": round(seconds, 2)})
            print(f"== done in {seconds:.1f} s", file=log, flush=True)
    return {"id": stage.id, "seconds": seconds, "skipped": False}


def stage_error(root: Path, stage: Stage) -> str:
    """The recorded error of a failed stage."""
    path = stage.folder(root) / "failed.json"
    return str(read_json(path)["error"]) if path.is_file() else "unknown error"
