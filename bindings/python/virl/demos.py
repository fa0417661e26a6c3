"""Demonstration datasets from Python: the same generator as ``virl demos`` (Rust, parallel,
atomic per video, resumable) and a loader of any dataset folder in XIRL's layout::

    import virl.demos

    manifest = virl.demos.generate("data/demos", embodiments=["gripper", "longstick"], debris=[1, 2])
    for frames, annotations in virl.demos.load("data/demos", split="train", embodiments=["gripper"]):
        frames.shape                     # (T, H, W, 3) uint8
        annotations["final_eval_score"]  # None for a frames-only video

The layout is ``{split}/{embodiment}/{video_id}/{frame:06d}.png`` with an optional
``annotations.json`` per video and ``manifest.json`` at the root.
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from virl import _native
from virl.errors import InputError

__all__ = ["generate", "load", "read_video", "video_dirs"]

ALL_EMBODIMENTS = ("gripper", "shortstick", "mediumstick", "longstick")


def _bar(done: int, total: int) -> None:
    """A one-line progress bar on stderr."""
    width = 30
    filled = width * done // max(total, 1)
    end = "\n" if done >= total else ""
    sys.stderr.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {done}/{total} videos{end}")
    sys.stderr.flush()


def generate(
    out: str | os.PathLike[str],
    *,
    embodiments: Sequence[str] = ALL_EMBODIMENTS,
    debris: Sequence[int] = (1, 2, 3),
    variant: str = "demo",
    episodes: int = 50,
    valid_fraction: float = 0.1,
    size: int = 112,
    seed: int = 0,
    max_steps: int | None = None,
    progress: bool | Callable[[int, int], None] = True,
) -> dict[str, Any]:
    """Writes scripted-expert demonstrations to ``out`` (or resumes an interrupted run with the
    same arguments) and returns the manifest. The options are those of ``virl demos``:
    ``episodes`` videos per embodiment and debris count, ``valid_fraction`` of each group in the
    ``valid`` split, ``size`` px frames. ``progress``: True for a bar on stderr, False for none,
    or a callable ``(done, total)``. Raises ``virl.InputError`` for bad options or a folder that
    holds another dataset."""
    if isinstance(embodiments, str):
        embodiments = [e.strip() for e in embodiments.split(",")]
    callback = _bar if progress is True else (progress or None)
    text = _native.generate_demos(
        os.fspath(out),
        list(embodiments),
        [int(d) for d in debris],
        variant,
        int(episodes),
        float(valid_fraction),
        int(size),
        int(seed),
        max_steps,
        callback,
    )
    manifest: dict[str, Any] = json.loads(text)
    return manifest


def read_video(path: str | os.PathLike[str]) -> tuple[np.ndarray, dict[str, Any] | None]:
    """One video folder: frames ``uint8 (T, H, W, 3)`` and its annotations (None without
    ``annotations.json``)."""
    frames, ann = _native.read_video(os.fspath(path))
    return frames, (json.loads(ann) if ann is not None else None)


def _norm(name: str) -> str:
    return name.lower().replace("-", "").replace("_", "")


def video_dirs(
    root: str | os.PathLike[str],
    *,
    split: str | Sequence[str] | None = None,
    embodiments: Sequence[str] | None = None,
) -> list[Path]:
    """The video folders of a dataset, in name order: every split (or ``split``), every
    embodiment folder (or those in ``embodiments``, compared ignoring case, ``-`` and ``_``)."""
    root = Path(root)
    if not root.is_dir():
        raise InputError(f"{root}: no such dataset folder")
    splits = [split] if isinstance(split, str) else split
    wanted = None if embodiments is None else {_norm(e) for e in embodiments}
    out = []
    for split_dir in sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")):
        if splits is not None and split_dir.name not in splits:
            continue
        for emb_dir in sorted(p for p in split_dir.iterdir() if p.is_dir()):
            if wanted is not None and _norm(emb_dir.name) not in wanted:
                continue
            out.extend(sorted(p for p in emb_dir.iterdir() if p.is_dir() and not p.name.startswith(".")))
    return out


def load(
    root: str | os.PathLike[str],
    *,
    split: str | Sequence[str] | None = None,
    embodiments: Sequence[str] | None = None,
    debris: Sequence[int] | None = None,
) -> Iterator[tuple[np.ndarray, dict[str, Any] | None]]:
    """Yields ``(frames uint8 (T, H, W, 3), annotations)`` for every video of ``root`` that
    matches (see :func:`video_dirs`; ``debris`` filters on the annotations' env config, and
    frames-only videos pass it). Raises ``virl.InputError`` when nothing matches."""
    dirs = video_dirs(root, split=split, embodiments=embodiments)
    if not dirs:
        raise InputError(f"{root}: no videos for split={split!r}, embodiments={embodiments!r}")
    for d in dirs:
        frames, ann = read_video(d)
        if debris is not None and ann is not None and ann["env_config"]["num_debris"] not in debris:
            continue
        yield frames, ann
