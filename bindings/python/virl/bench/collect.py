"""``virl-bench collect SRC... --into DEST``: the finished stages of benchmark folders gathered
into one, so a grid can be run in parts on machines that share no file system (or on machines
that do not last) and reported, or resumed, as one.

A stage folder is named by the hash of its full config, so a finished stage means the same
wherever it ran. ``collect`` copies each source's finished stages that ``DEST`` lacks and
merges the sources' ``grid.json`` into ``DEST``'s. With ``--results-only`` a stage brings only
the files the report reads (:data:`RESULT_FILES`: its config, its result, a SAC run's
``metrics.csv``) and a ``results_only.json`` marker: small enough to keep in a repository,
enough for ``virl-bench report``. Such a stage counts as done; when a later ``virl-bench run``
has a pending stage that needs its files (the encoder of a pretraining, the videos of a
dataset), the run reopens it first (its result moves to ``result.collected.json``) and runs it
again, which gives the same files (the stages are deterministic).

A stage that ``DEST`` holds unfinished (a run that stopped) is moved aside to
``<folder>.unfinished-<time>`` before the finished copy takes its place: nothing is deleted.
``DEST`` is locked as a ``virl-bench run`` locks it; each copy is written to a temporary folder
and renamed into place.
"""

from __future__ import annotations

import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from virl.bench.store import read_json, write_grid_json, write_json_atomic
from virl.errors import InputError
from virl.folder_lock import LOCK_FILE, FolderLock

__all__ = ["RESULTS_ONLY_MARKER", "RESULT_FILES", "Collected", "collect", "is_results_only", "reopen"]

#: The files a results-only stage keeps (relative to its folder; absent ones are skipped).
RESULT_FILES = ("stage.json", "result.json", "run/metrics.csv")
#: The marker of a results-only stage folder.
RESULTS_ONLY_MARKER = "results_only.json"


@dataclass
class Collected:
    """What :func:`collect` did, by stage id."""

    copied: list[str] = field(default_factory=list)
    already_done: list[str] = field(default_factory=list)
    not_finished: list[str] = field(default_factory=list)
    moved_aside: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {
            "copied": len(self.copied),
            "already_done": len(self.already_done),
            "not_finished_in_sources": len(self.not_finished),
            "moved_aside": self.moved_aside,
        }


def is_results_only(folder: Path) -> bool:
    """Whether a stage folder holds only a collected stage's results."""
    return (folder / RESULTS_ONLY_MARKER).is_file()


def reopen(folder: Path) -> None:
    """Makes a results-only stage pending again, so that a run rebuilds its files: its
    ``result.json`` becomes ``result.collected.json`` and the marker goes."""
    # In this order, and each step skipped once done, so that a reopen cut off half-way is
    # finished by the next one.
    if (folder / "result.json").is_file():
        os.replace(folder / "result.json", folder / "result.collected.json")
    (folder / RESULTS_ONLY_MARKER).unlink(missing_ok=True)


def _copy_stage(src: Path, tmp: Path, results_only: bool, source: Path) -> None:
    if results_only:
        kept = []
        for name in RESULT_FILES:
            if (src / name).is_file():
                (tmp / name).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(src / name, tmp / name)
                kept.append(name)
        write_json_atomic(tmp / RESULTS_ONLY_MARKER, {"source": str(source), "files": kept})
    else:
        shutil.copytree(src, tmp, ignore=shutil.ignore_patterns(LOCK_FILE), dirs_exist_ok=True)


def collect(sources: list[Path], dest: Path, results_only: bool = False) -> Collected:
    """Copies the sources' finished stages into ``dest`` (see the module's doc)."""
    if dest.exists() and not dest.is_dir():
        raise InputError(f"{dest}: not a folder")
    grids = []
    for src in sources:
        if not (src / "grid.json").is_file():
            raise InputError(f"{src}: no grid.json (not a benchmark folder)")
        if src.resolve() == dest.resolve():
            raise InputError(f"{src}: a source is the destination")
        grids.append((src, read_json(src / "grid.json")))
    dest.mkdir(parents=True, exist_ok=True)
    out = Collected()
    with FolderLock(dest, "benchmark"):
        for src, grid in grids:
            for sid in sorted(grid["stages"]):
                from_dir, to_dir = src / sid, dest / sid
                if not (from_dir / "result.json").is_file():
                    out.not_finished.append(sid)
                    continue
                if (to_dir / "result.json").is_file():
                    out.already_done.append(sid)
                    continue
                tmp = to_dir.with_name(f".collect-{to_dir.name}-{os.getpid()}")
                if tmp.exists():
                    shutil.rmtree(tmp)
                tmp.mkdir(parents=True)
                _copy_stage(from_dir, tmp, results_only, src)
                if to_dir.exists():
                    aside = to_dir.with_name(f"{to_dir.name}.unfinished-{time.strftime('%Y%m%d-%H%M%S')}")
                    os.replace(to_dir, aside)
                    out.moved_aside.append(str(aside))
                os.replace(tmp, to_dir)
                out.copied.append(sid)
            write_grid_json(dest, grid["cells"], grid["stages"], grid.get("budgets", []))
    return out
