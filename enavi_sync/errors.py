"""The synchronization package's error: every refusal in enavi_sync is a :class:`SyncError`."""

from __future__ import annotations

from enavi_common.cli import EnaviError

__all__ = ["SyncError"]


class SyncError(EnaviError):
    """Synchronization cannot go on: bad parameters, unusable input, a broken stream."""
