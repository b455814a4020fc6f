"""A subscription callback that keeps every message with its arrival time, for the node tests."""

from __future__ import annotations

import time
from typing import Any


class Recorder:
    """Messages received on one topic, with their arrival times (monotonic s)."""

    def __init__(self) -> None:
        self.messages: list[tuple[float, Any]] = []

    def __call__(self, message: Any) -> None:
        self.messages.append((time.monotonic(), message))

    def since(self, t_s: float) -> list[Any]:
        """The messages that arrived at or after ``t_s`` (monotonic s)."""
        return [m for t, m in self.messages if t >= t_s]
