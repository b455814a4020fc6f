"""The recorder's error type."""

from __future__ import annotations

from enavi_common.cli import EnaviError

__all__ = ["RecorderError"]


class RecorderError(EnaviError):
    """A recorder failure with a reason the operator can act on (bad parameter, disk, writer)."""
