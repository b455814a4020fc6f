"""The simulator's error type (its own module so that every core can raise it), and its field checks."""

from __future__ import annotations

from collections.abc import Iterable

from enavi_common.cli import EnaviError

__all__ = ["SimError", "require_non_negative", "require_positive"]


class SimError(EnaviError):
    """A simulation request that cannot be served (bad preset, size, path, knob, output, ...)."""


def require_positive(config: object, names: Iterable[str], what: str) -> None:
    """Refuse the first field of ``names`` that is not > 0: ``<what> <name> must be positive, got ...``."""
    for name in names:
        value = getattr(config, name)
        if not value > 0:
            msg = f"{what} {name} must be positive, got {value}"
            raise SimError(msg)


def require_non_negative(config: object, names: Iterable[str], what: str) -> None:
    """Refuse the first field of ``names`` below 0: ``<what> <name> must not be negative, got ...``."""
    for name in names:
        value = getattr(config, name)
        if value < 0:
            msg = f"{what} {name} must not be negative, got {value}"
            raise SimError(msg)
