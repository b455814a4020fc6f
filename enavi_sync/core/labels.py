"""Action labels: velocity samples averaged over each frame's window, on the host clock.

The paper's label (section 3.C) is the mean of the samples that fall in the frame's window,
``a_i = mean{c_t : t_{i-1} < t <= t_i}``; eNavi computes it for two streams:

- ``action``: the odometry twist ``[linear.x, angular.z]`` (the executed motion, stamped by
  ``header.stamp``). A window with no odometry sample (a dropout, or a window shorter than the
  odometry period) gets the twist **interpolated linearly at the window's midpoint** between the
  last sample at or before the window's start and the first sample after its end, provided the two
  are at most ``max_gap_ns`` apart; otherwise the action is unknown (NaN, ``action_known`` false).
- ``cmd``: the velocity commands ``[linear.x, angular.z]`` (stamped at receipt; they carry no
  header). A window with no command gets the **latest earlier command** when it is at most
  ``hold_ns`` old at the window's end (the base keeps executing a command until its timeout);
  otherwise NaN.

Samples must come in time order; a sample not later than the previous one is dropped and counted
(``out_of_order``). A sample whose values are not finite numbers a float32 label can hold (NaN,
infinite, beyond 3.4e38) is not a measurement: dropped and counted (``not_finite``). Windows are
(start, end] in host ns: a sample exactly at ``start`` belongs to the previous window.
"""

from __future__ import annotations

import bisect
import dataclasses

import numpy as np
import numpy.typing as npt

__all__ = ["EMPTY_HOLD", "EMPTY_INTERPOLATE", "Average", "WindowAverager"]

EMPTY_INTERPOLATE = "interpolate"
EMPTY_HOLD = "hold"


@dataclasses.dataclass(frozen=True)
class Average:
    """One window's label.

    Attributes:
        value: ``[v m/s, omega rad/s]`` as float32, NaN when unknown.
        known: whether ``value`` holds a label.
        samples: samples averaged (0 when interpolated, held or unknown).
        rule: ``"mean"``, ``"interpolated"``, ``"held"`` or ``"none"``.
    """

    value: npt.NDArray[np.float32]
    known: bool
    samples: int
    rule: str


_UNKNOWN = np.array([np.nan, np.nan], dtype=np.float32)
_FLOAT32_MAX = float(np.finfo(np.float32).max)


class WindowAverager:
    """Time-ordered 2-vector samples and their per-window means (module docstring: the rules).

    Args:
        empty_rule: ``"interpolate"`` (odometry) or ``"hold"`` (commands).
        max_gap_ns: for ``interpolate``, the largest gap between the neighbouring samples.
        hold_ns: for ``hold``, the oldest a held sample may be at the window's end.
        max_samples: samples kept at most (the oldest go first, counted in ``overflowed``), so
            that a stream whose windows never come cannot grow without bound.
    """

    def __init__(
        self,
        *,
        empty_rule: str,
        max_gap_ns: int = 100_000_000,
        hold_ns: int = 600_000_000,
        max_samples: int = 10_000,
    ) -> None:
        if empty_rule not in (EMPTY_INTERPOLATE, EMPTY_HOLD):
            msg = f"empty_rule must be {EMPTY_INTERPOLATE!r} or {EMPTY_HOLD!r}, not {empty_rule!r}"
            raise ValueError(msg)
        self._rule = empty_rule
        self._max_gap_ns = max_gap_ns
        self._hold_ns = hold_ns
        self._max_samples = max_samples
        self.overflowed = 0
        """Samples forgotten because ``max_samples`` were held."""
        self._times: list[int] = []
        self._values: list[tuple[float, float]] = []
        self.received = 0
        """Samples offered."""
        self.out_of_order = 0
        """Samples dropped because they were not later than the previous one."""
        self.not_finite = 0
        """Samples dropped because a value was NaN, infinite or beyond float32."""

    def add(self, t_host_ns: int, linear_mps: float, angular_rps: float) -> bool:
        """Add one sample; False (and counted) when it is not later than the last one or not finite."""
        self.received += 1
        linear_mps, angular_rps = float(linear_mps), float(angular_rps)
        if not (abs(linear_mps) <= _FLOAT32_MAX and abs(angular_rps) <= _FLOAT32_MAX):  # NaN fails too
            self.not_finite += 1
            return False
        t_host_ns = int(t_host_ns)
        if self._times and t_host_ns <= self._times[-1]:
            self.out_of_order += 1
            return False
        self._times.append(t_host_ns)
        self._values.append((linear_mps, angular_rps))
        if len(self._times) > self._max_samples:
            drop = len(self._times) - self._max_samples // 2
            del self._times[:drop]
            del self._values[:drop]
            self.overflowed += drop
        return True

    @property
    def latest_ns(self) -> int | None:
        """Stamp of the newest sample, or None."""
        return self._times[-1] if self._times else None

    def covers(self, end_ns: int) -> bool:
        """Whether a sample later than ``end_ns`` has arrived (so the window (.., end] is complete)."""
        return bool(self._times) and self._times[-1] > end_ns

    def average(self, start_ns: int, end_ns: int) -> Average:
        """The label of the window (start_ns, end_ns]; a window with ``end_ns < start_ns`` is empty.

        (Online, a clock-map restart can map a window's end before the previous window's end: such
        a window holds no sample and gets the rule for windows without samples at ``end_ns``.)
        """
        start_ns = min(start_ns, end_ns)
        lo = bisect.bisect_right(self._times, start_ns)
        hi = bisect.bisect_right(self._times, end_ns)
        if hi > lo:
            values = np.asarray(self._values[lo:hi], dtype=np.float64)
            return Average(values.mean(axis=0).astype(np.float32), True, hi - lo, "mean")
        if self._rule == EMPTY_INTERPOLATE:
            if lo > 0 and hi < len(self._times):
                t0, t1 = self._times[lo - 1], self._times[hi]
                if t1 - t0 <= self._max_gap_ns:
                    v0 = np.asarray(self._values[lo - 1])
                    v1 = np.asarray(self._values[hi])
                    weight = ((start_ns + end_ns) / 2.0 - t0) / (t1 - t0)
                    weight = min(max(weight, 0.0), 1.0)
                    return Average((v0 + weight * (v1 - v0)).astype(np.float32), True, 0, "interpolated")
        elif lo > 0 and end_ns - self._times[lo - 1] <= self._hold_ns:
            return Average(np.asarray(self._values[lo - 1], dtype=np.float32), True, 0, "held")
        return Average(_UNKNOWN.copy(), False, 0, "none")

    def prune(self, before_ns: int) -> None:
        """Forget samples no window ending after ``before_ns`` needs (one at or before it is kept)."""
        index = bisect.bisect_right(self._times, before_ns) - 1
        if index > 0:
            del self._times[:index]
            del self._values[:index]

    def __len__(self) -> int:
        """Samples held."""
        return len(self._times)
