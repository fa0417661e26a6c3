"""The package's one way to write a file a reader may open at any time (the Python twin of the
Rust crate's ``write_atomic``): write a temporary file in the same folder, then rename it over
the target. A reader sees the old file or the new one, never half of one, and a failed write
leaves no temporary file behind.

    with atomic_path(out / "checkpoint.pt") as tmp:
        torch.save(payload, tmp)
    write_text_atomic(out / "results.json", text)
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

__all__ = ["atomic_path", "write_text_atomic"]


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """A temporary path next to ``path`` (hidden, with this process's id, the same suffix so
    that writers that pick a format from it still do) to write; renamed over ``path`` when the
    block ends, removed if it raises."""
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text_atomic(path: str | os.PathLike[str], text: str) -> None:
    """``text`` into ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)
