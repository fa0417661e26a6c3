"""The SAC config as data (OmegaConf, TorchRL's convention): ``sac.yaml`` in this package has a
``base`` with every key and named ``presets`` that override some of them; overrides are
dotted ``key=value`` strings (Hydra's syntax) or a nested mapping. Unknown keys are a
:class:`virl.ConfigError` naming them.

    cfg = load_config("cpu", ["env.embodiment=long_stick", "collector.total_steps=60000"])
    cfg["optim"]["batch_size"]        # a plain nested dict
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from virl.errors import ConfigError

__all__ = ["DEFAULT_CONFIG", "Config", "compose", "load_config", "presets"]

#: The config file shipped with the package.
DEFAULT_CONFIG = Path(__file__).resolve().with_name("sac.yaml")

Config = dict[str, Any]


def _raw(path: str | os.PathLike[str] | None) -> DictConfig:
    raw = OmegaConf.load(Path(path) if path is not None else DEFAULT_CONFIG)
    if not isinstance(raw, DictConfig) or "base" not in raw or "presets" not in raw:
        raise ConfigError(f"{path or DEFAULT_CONFIG}: expected a mapping with 'base' and 'presets'")
    return raw


def presets(path: str | os.PathLike[str] | None = None) -> list[str]:
    """The preset names of a config file (the package's by default)."""
    return sorted(str(k) for k in _raw(path).presets)


def compose(
    base: Mapping[str, Any] | DictConfig, *layers: Mapping[str, Any] | DictConfig | Sequence[str]
) -> Config:
    """``base`` with each layer merged over it in order (a mapping, or a list of dotted
    ``key=value`` strings); a key not in ``base`` is a :class:`ConfigError`. Returns a plain dict."""
    cfg: Any = OmegaConf.create(dict(base)) if not isinstance(base, DictConfig) else base.copy()
    OmegaConf.set_struct(cfg, True)
    _open_free_form(cfg)
    try:
        for layer in layers:
            if isinstance(layer, Sequence) and not isinstance(layer, str | bytes):
                bad = [item for item in layer if "=" not in item]
                if bad:
                    raise ConfigError(f"overrides must be KEY=VALUE, got {bad}")
                layer = OmegaConf.from_dotlist(list(layer))
            cfg = OmegaConf.merge(cfg, layer)
        out = OmegaConf.to_container(cfg, resolve=True)
    except OmegaConfBaseException as e:
        raise ConfigError(f"config: {str(e).splitlines()[0]} ({getattr(e, 'full_key', '')})") from None
    assert isinstance(out, dict)
    return {str(k): v for k, v in out.items()}


def _open_free_form(node: DictConfig) -> None:
    """An empty mapping in the base (``env.kwargs``) holds free-form keys: any key may be added."""
    for key in node:
        child = node._get_node(key)
        if isinstance(child, DictConfig):
            if len(child) == 0:
                OmegaConf.set_struct(child, False)
            else:
                _open_free_form(child)


def load_config(
    preset: str = "cpu",
    overrides: Sequence[str] | Mapping[str, Any] = (),
    path: str | os.PathLike[str] | None = None,
) -> Config:
    """``base``, then the preset, then the overrides, as a plain nested dict with ``preset`` set."""
    raw = _raw(path)
    if preset not in raw.presets:
        raise ConfigError(f"unknown SAC preset {preset!r}; {path or DEFAULT_CONFIG} has {presets(path)}")
    return compose(raw.base, raw.presets[preset], {"preset": preset}, overrides)
