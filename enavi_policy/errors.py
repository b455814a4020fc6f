"""The policy package's error type: a failure with a reason a user can act on."""

from __future__ import annotations

from enavi_common.cli import EnaviError

__all__ = ["PolicyError"]


class PolicyError(EnaviError):
    """A policy input, configuration, checkpoint or export that cannot be used, with the reason.

    Commands print it as one line (``enavi-train: <message>``) and exit 1.
    """
