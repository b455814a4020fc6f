"""The simulator's error type (its own module so that every core can raise it)."""

from __future__ import annotations

from enavi_common.cli import EnaviError

__all__ = ["SimError"]


class SimError(EnaviError):
    """A simulation request that cannot be served (bad preset, size, path, knob, output, ...)."""
