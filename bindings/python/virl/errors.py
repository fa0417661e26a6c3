"""The exception tree of ``virl``.

Every error raised by the native module is a :class:`VirlError`. Errors caused by what the
caller passed (a bad config, action, frame size, mask, seed array or encoder) also subclass
:class:`ValueError`, so code that catches ``ValueError`` keeps working.

This module imports nothing from the native extension: the extension looks these classes up
by name when it maps a Rust ``EnvError``.
"""

from __future__ import annotations

__all__ = [
    "ActionError",
    "BusyError",
    "ConfigError",
    "EncoderError",
    "EpisodeOverError",
    "InputError",
    "VirlError",
]


class VirlError(Exception):
    """Base class of every error raised by ``virl``."""


class InputError(VirlError, ValueError):
    """An argument was invalid (wrong shape, length, dtype or value)."""


class ConfigError(InputError):
    """An environment config is out of range or inconsistent, or a name is unknown."""


class ActionError(InputError):
    """An action had the wrong shape or dtype, or a non-finite value."""


class EncoderError(InputError):
    """An encoder could not be loaded: a missing folder or file, an unknown built-in name, or a
    checkpoint that is truncated, corrupt or does not match its config (the message names the
    file and tensor)."""


class EpisodeOverError(VirlError, RuntimeError):
    """``step`` was called on an episode that already ended; call ``reset`` first."""


class BusyError(VirlError, RuntimeError):
    """Another process is writing the folder (a dataset, a pretraining run, a benchmark stage):
    it holds the folder's lock. The message names the folder and the process."""
