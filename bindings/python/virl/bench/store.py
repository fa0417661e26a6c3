"""Where a stage lives and whether it is done: one folder per stage under the benchmark's
output folder, named by a hash of the stage's full resolved config, holding that config.

    OUT/<kind>/<label>-<hash>/
        stage.json      the resolved config (what the hash is of)
        result.json     written last, atomically: the stage is done
        failed.json     the last failure's error (removed when a rerun starts)
        log.txt         the stage's own output (progress, warnings)
        .lock           held while a process runs the stage (virl.FolderLock)
        ...             the job's files (data/, encoder/, run/)

Re-running a grid skips stages with ``result.json`` and resumes the others from their files. A
key added to the SAC config after stages were computed is left out of the hash at the value that
computes what they did (:data:`HASH_NEUTRAL_SAC_KEYS`), so they keep their folders.
"""

from __future__ import annotations

import copy
import functools
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from virl.atomic_write import write_text_atomic

__all__ = [
    "HASH_LEN",
    "HASH_NEUTRAL_SAC_KEYS",
    "Stage",
    "config_hash",
    "hashed_config",
    "read_json",
    "write_grid_json",
    "write_json_atomic",
]

#: Hex digits of the config hash in a folder name.
HASH_LEN = 12

#: SAC config keys added after stages had been computed, each with the value that computes what
#: those stages did (the behaviour before the key existed). At that value a key is left out of the
#: hash, so a finished stage keeps its folder; any other value is hashed as usual.
HASH_NEUTRAL_SAC_KEYS: dict[tuple[str, ...], Any] = {("optim", "compile"): False}


def canonical_json(value: Any) -> str:
    """Sorted keys, no spaces, floats as Python's repr: the same config gives the same text."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)


def config_hash(config: dict[str, Any]) -> str:
    """SHA-256 of the canonical JSON of ``config``, first :data:`HASH_LEN` hex digits."""
    return hashlib.sha256(canonical_json(config).encode()).hexdigest()[:HASH_LEN]


def hashed_config(config: dict[str, Any]) -> dict[str, Any]:
    """``config`` as its hash sees it: a SAC config (under ``sac``) without the keys of
    :data:`HASH_NEUTRAL_SAC_KEYS` that hold their neutral value."""
    sac = config.get("sac")
    if not isinstance(sac, dict):
        return config
    sac = copy.deepcopy(sac)
    for path, neutral in HASH_NEUTRAL_SAC_KEYS.items():
        *parents, leaf = path
        node: Any = sac
        for key in parents:
            node = node.get(key) if isinstance(node, dict) else None
        if (
            isinstance(node, dict)
            and leaf in node
            and node[leaf] == neutral
            and type(node[leaf]) is type(neutral)
        ):
            del node[leaf]
    return {**config, "sac": sac}


def write_json_atomic(path: Path, value: Any) -> None:
    """``value`` as JSON into ``path``, atomically."""
    write_text_atomic(path, json.dumps(value, indent=1, sort_keys=True) + "\n")


def read_json(path: Path) -> Any:
    return json.loads(path.read_text())


def _cell_key(c: dict[str, Any]) -> tuple[Any, ...]:
    return (c["task"], c["method"], c["embodiment"], c["seed"], c["missed_detection_p"])


def write_grid_json(
    root: Path, cells: list[dict[str, Any]], stages: dict[str, dict[str, Any]], budgets: list[str]
) -> None:
    """Merges cells, stages (by id) and budgets into ``root/grid.json``: it keeps every cell
    and stage any run (or ``collect``) put in the folder, so the report covers the folder. A
    cell keeps the stages of earlier grids that the new one does not name (``--only``)."""
    path = root / "grid.json"
    old = read_json(path) if path.is_file() else {"cells": [], "stages": {}, "budgets": []}
    merged = {_cell_key(c): c for c in old["cells"]}
    for c in cells:
        prev = merged.get(_cell_key(c), {"stages": {}})
        merged[_cell_key(c)] = {**c, "stages": {**prev["stages"], **c["stages"]}}
    all_stages = {**old["stages"], **stages}
    all_budgets = sorted(set(old.get("budgets", [])) | set(budgets))
    write_json_atomic(path, {"cells": list(merged.values()), "stages": all_stages, "budgets": all_budgets})


@dataclass(frozen=True)
class Stage:
    """One job of the grid: its kind (``demos``, ``pretrain``, ``quality``, ``sac``,
    ``random``), its resolved config (dependencies named by their ids inside it), the ids of
    the stages it needs, and a readable label. ``id`` is ``<kind>/<label>-<hash>``, which is
    also its folder relative to the benchmark's output folder."""

    kind: str
    config: dict[str, Any]
    label: str
    deps: tuple[str, ...] = ()
    resources: dict[str, float] = field(default_factory=dict)

    @functools.cached_property
    def hash(self) -> str:
        return config_hash(hashed_config({"kind": self.kind, **self.config}))

    @functools.cached_property
    def id(self) -> str:
        return f"{self.kind}/{self.label}-{self.hash}"

    def folder(self, root: Path) -> Path:
        return root / self.id

    def status(self, root: Path) -> str:
        """``done``, ``failed`` (last attempt) or ``pending``."""
        d = self.folder(root)
        if (d / "result.json").is_file():
            return "done"
        if (d / "failed.json").is_file():
            return "failed"
        return "pending"

    def result(self, root: Path) -> dict[str, Any] | None:
        path = self.folder(root) / "result.json"
        return read_json(path) if path.is_file() else None

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "config": self.config,
            "label": self.label,
            "deps": list(self.deps),
            "resources": self.resources,
        }

    @staticmethod
    def from_dict(d: dict[str, Any]) -> Stage:
        return Stage(d["kind"], d["config"], d["label"], tuple(d["deps"]), dict(d.get("resources", {})))
