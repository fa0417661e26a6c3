"""The advisory lock a job takes on the folder it writes, the Python twin of the Rust
``virl::FolderLock``: the same ``.lock`` file holding the holder's process id, ``flock`` on Unix
(``msvcrt.locking`` on Windows). The operating system releases it when the process dies, so a
killed job never leaves a stale lock. Used by SAC runs and benchmark stages.

    with FolderLock(folder, "SAC run"):            # or FolderLock(..., wait=True) to queue
        ...
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from types import TracebackType
from typing import IO

from virl.errors import BusyError

__all__ = ["LOCK_FILE", "FolderLock"]

#: The lock file's name inside the locked folder (the same as Rust's ``virl::LOCK_FILE``).
LOCK_FILE = ".lock"


def _try_lock(f: IO[str]) -> bool:
    if sys.platform == "win32":  # pragma: no cover - exercised on Windows only
        import msvcrt

        try:
            msvcrt.locking(f.fileno(), msvcrt.LK_NBLCK, 1)
        except OSError:
            return False
        return True
    import fcntl

    try:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    return True


class FolderLock:
    """An exclusive lock on ``folder/.lock`` (the folder is created). Without ``wait``, a
    folder another process holds raises :class:`virl.BusyError` naming the folder and the
    process; with ``wait=True`` it waits, printing once to stderr what it waits for."""

    def __init__(self, folder: str | os.PathLike[str], what: str = "folder", *, wait: bool = False) -> None:
        self.folder = Path(folder)
        self.what = what
        self.wait = wait
        self._file: IO[str] | None = None

    def acquire(self) -> FolderLock:
        self.folder.mkdir(parents=True, exist_ok=True)
        f = (self.folder / LOCK_FILE).open("a+")
        told = False
        while not _try_lock(f):
            f.seek(0)
            holder = f.read().strip()
            by = f" (process {holder})" if holder else ""
            msg = f"the {self.what} {self.folder} is being written by another process{by}"
            if not self.wait:
                f.close()
                raise BusyError(f"{msg}: wait for it to finish, or write to another folder")
            if not told:
                print(f"{msg}: waiting for it", file=sys.stderr, flush=True)
                told = True
            time.sleep(0.5)
        f.seek(0)
        f.truncate()
        f.write(str(os.getpid()))
        f.flush()
        self._file = f
        return self

    def release(self) -> None:
        if self._file is not None:
            self._file.close()  # closing the descriptor releases the lock
            self._file = None

    def __enter__(self) -> FolderLock:
        return self.acquire()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.release()
