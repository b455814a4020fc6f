"""The one version string every eNavi output records as its ``software``."""

from __future__ import annotations

import importlib.metadata

__all__ = ["software_version"]


def software_version() -> str:
    """``"enavi <version>"`` of the installed distribution (``"enavi unknown"`` from a bare checkout)."""
    try:
        return f"enavi {importlib.metadata.version('enavi')}"
    except importlib.metadata.PackageNotFoundError:
        return "enavi unknown"
