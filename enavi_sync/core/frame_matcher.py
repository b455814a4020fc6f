"""Frame <-> trigger association, streaming: which trigger edge (sensor µs) ends each frame's window.

Inputs, in stream order: trigger edges from the event stream (:meth:`FrameMatcher.add_edge`, each
with its host time under the clock map at the moment it was decoded), RGB frames' host stamps
(:meth:`FrameMatcher.add_frame`) and the event stream's progress (:meth:`FrameMatcher.decide`).
Output: one :class:`FrameDecision` per kept frame, in frame order, with the sensor time its event
window ends at and the flags of the repairs it needed.

The rules (``frame_latency`` is the time from a frame's trigger edge to its host stamp: exposure,
transfer and jitter, a few to a few tens of ms):

- **Edges.** Only the chosen edge (rising by default) of the chosen channel counts. An edge
  closer than ``min_trigger_interval_us`` to the previous one is a duplicate (switch bounce,
  a re-sent word) and is dropped (``duplicate_triggers``).
- **Latency.** The first frame is matched to the latest edge at least ``frame_latency_min_us``
  before its stamp; this assumes the latency exceeds that bound by less than one trigger period.
  After that the latency is the median of the last 16 matched frames' latencies.
- **Matching.** Frame j expects its edge at ``e_j = stamp_j - latency``. It is matched to the
  unused edge nearest ``e_j`` within ``match_tolerance_us``, once the event stream has passed
  ``e_j + tolerance`` (every candidate has been decoded). Unused edges before the matched one are
  frames the camera or the transport lost (``dropped_frames``); the matched frame carries
  ``FLAG_AFTER_DROPPED_FRAME`` and its window reaches back to the previous kept frame, so no
  event is lost. Unused edges before the first matched frame are
  ``triggers_before_first_frame``; after the last, ``triggers_after_last_frame``.
- **Missing edge.** With no edge near ``e_j``, the frame's edge is the previous matched edge plus
  a whole number ``n`` of trigger periods (the median of the last 32 edge intervals up to that
  edge), ``n`` the nearest to ``e_j``. If an unused edge lies within the tolerance of that time,
  the frame was merely late (a USB hiccup): it is matched to it (``late_frames``). Otherwise the
  edge was lost and its time is filled in (``interpolated_triggers``). ``n = 0`` means a second
  frame for an edge already used: a duplicate frame, dropped (``duplicate_frames``).
  ``n > max_interpolated_periods`` (or too few edges to know the period): a host-time window.
  A late frame's latency does not enter the median: a stalled driver that hands over frames
  late must not move the estimate that the frames after the stall are matched with.
- **Relock.** After 8 consecutive frames (``_RELOCK_AFTER``) that the latency estimate did not match
  to an edge within the tolerance (late, interpolated, host-time, duplicate), the estimate is
  taken as wrong (a stall of the camera or its driver while the clock map moved, a changed
  exposure) and found again as for the first frame: the latest edge at least
  ``frame_latency_min_us`` and at most one trigger period more before the next frame's stamp
  (``latency_relocks``). Without a candidate edge the old estimate stays; so a transient
  disturbance costs a few frames, never the rest of the stream.
- **No trigger.** While no edge has been seen at all and the stream has run ``trigger_wait_s``
  past a frame's expected time, or for frames that cannot be interpolated, the window ends at the
  frame's stamp minus ``frame_latency_us`` mapped to sensor time (``host_time_windows``,
  ``FLAG_HOST_TIME_WINDOW``). The owner says so loudly.
- **Frame stamps** equal to the previous frame's are duplicates; earlier ones are
  ``frames_out_of_order``; both are dropped.

Every decision depends only on the order of the inputs within each stream, not on how the streams
interleave (host times of edges are fixed when the edge is decoded; host-time windows use the
clock fit that was current when the stream passed the frame's expected time), so the offline
converter and the online node decide alike.
"""

from __future__ import annotations

import collections
import dataclasses
import statistics
from typing import Any

from enavi_sync.core.clock_map import ClockFit
from enavi_sync.formats.episode_file import (
    FLAG_AFTER_DROPPED_FRAME,
    FLAG_HOST_TIME_WINDOW,
    FLAG_INTERPOLATED_TRIGGER,
)

__all__ = ["Edge", "FrameDecision", "FrameMatcher", "MatchCounts", "fit_to_host_ns", "fit_to_sensor_us"]

_LATENCY_HISTORY = 16
_RELOCK_AFTER = 8  # about a quarter of a second at 30 Hz
_PERIOD_HISTORY = 32


def fit_to_host_ns(fit: ClockFit, t_sensor_us: int) -> int:
    """Host time (ns) of a sensor time (µs) under a fixed clock fit."""
    rel_us = int(t_sensor_us) - fit.ref_sensor_us
    return fit.ref_host_ns + rel_us * 1000 + round(fit.offset_ns + fit.drift * rel_us)


def fit_to_sensor_us(fit: ClockFit, t_host_ns: int) -> int:
    """Sensor time (µs, rounded) of a host time (ns) under a fixed clock fit."""
    rel_host = int(t_host_ns) - fit.ref_host_ns - fit.offset_ns
    return fit.ref_sensor_us + round(rel_host / (1000.0 + fit.drift))


@dataclasses.dataclass(frozen=True)
class Edge:
    """One accepted trigger edge.

    Attributes:
        t_sensor_us: the edge's sensor time.
        t_host_ns: its host time under the clock fit current when it was decoded.
        fit: that clock fit (used to extrapolate from this edge).
        period_us: median edge interval up to this edge (0 before the second edge).
    """

    t_sensor_us: int
    t_host_ns: int
    fit: ClockFit
    period_us: float


@dataclasses.dataclass(frozen=True)
class FrameDecision:
    """Where one kept frame's event window ends, and how that was found.

    Attributes:
        key: what the caller gave :meth:`FrameMatcher.add_frame` (e.g. the frame's index).
        t_host_ns: the frame's host stamp.
        end_sensor_us: window end on the sensor clock (inclusive).
        end_host_ns: the same on the host clock (for the action labels).
        flags: ``FLAG_*`` bits of :mod:`enavi_sync.formats.episode_file`.
        latency_ns: stamp minus edge host time (matched frames), else the latency used.
    """

    key: Any
    t_host_ns: int
    end_sensor_us: int
    end_host_ns: int
    flags: int
    latency_ns: int


@dataclasses.dataclass
class MatchCounts:
    """Repairs and oddities the matcher counted."""

    frames: int = 0
    matched_frames: int = 0
    dropped_frames: int = 0
    interpolated_triggers: int = 0
    host_time_windows: int = 0
    late_frames: int = 0
    duplicate_frames: int = 0
    frames_out_of_order: int = 0
    duplicate_triggers: int = 0
    trigger_edges: int = 0
    triggers_before_first_frame: int = 0
    triggers_after_last_frame: int = 0
    latency_relocks: int = 0

    def as_dict(self) -> dict[str, int]:
        """The counts by name."""
        return dataclasses.asdict(self)


@dataclasses.dataclass
class _Frame:
    key: Any
    t_host_ns: int


class FrameMatcher:
    """Streaming frame <-> trigger association (module docstring: the rules).

    Args:
        min_trigger_interval_us: edges closer than this to the previous edge are duplicates.
        frame_latency_min_us: least trigger-to-stamp latency (for the first match).
        frame_latency_us: nominal latency, for host-time windows before any match.
        match_tolerance_us: largest distance between a frame's expected edge time and its edge.
        max_interpolated_periods: farthest a missing edge is filled in from the previous edge.
        trigger_wait_s: how long the stream must run past a frame with no edge ever seen before
            host-time windows are used.
    """

    def __init__(
        self,
        *,
        min_trigger_interval_us: int = 5_000,
        frame_latency_min_us: int = 0,
        frame_latency_us: int = 20_000,
        match_tolerance_us: int = 10_000,
        max_interpolated_periods: int = 3,
        trigger_wait_s: float = 1.0,
    ) -> None:
        self._min_interval_us = min_trigger_interval_us
        self._latency_min_ns = frame_latency_min_us * 1000
        self._latency_nominal_ns = frame_latency_us * 1000
        self._tolerance_ns = match_tolerance_us * 1000
        self._max_periods = max_interpolated_periods
        self._trigger_wait_ns = round(trigger_wait_s * 1e9)
        self._edges: collections.deque[Edge] = collections.deque()
        self._frames: collections.deque[_Frame] = collections.deque()
        self._intervals: collections.deque[int] = collections.deque(maxlen=_PERIOD_HISTORY)
        self._period_us = 0.0  # median of the recent edge intervals (0 before two edges)
        self._latencies: collections.deque[int] = collections.deque(maxlen=_LATENCY_HISTORY)
        self._last_edge_us: int | None = None
        self._last_frame_ns: int | None = None
        self._last_matched: Edge | None = None
        self._last_end_us: int | None = None
        self._pending_drop = False
        self._misses = 0  # consecutive frames not matched within the tolerance of the estimate
        self._any_edge = False
        self._any_frame_kept = False
        # Clock fits by the stream progress (host ns) at which they became current.
        self._fits: collections.deque[tuple[int, ClockFit]] = collections.deque(maxlen=256)
        self.counts = MatchCounts()

    # -- inputs ------------------------------------------------------------------------------

    def add_edge(self, t_sensor_us: int, t_host_ns: int, fit: ClockFit) -> bool:
        """Offer one trigger edge of the chosen polarity and channel; False if it was a duplicate."""
        t_sensor_us = int(t_sensor_us)
        if self._last_edge_us is not None and t_sensor_us - self._last_edge_us < self._min_interval_us:
            self.counts.duplicate_triggers += 1
            return False
        if self._last_edge_us is not None:
            self._intervals.append(t_sensor_us - self._last_edge_us)
        self._period_us = float(statistics.median(self._intervals)) if self._intervals else 0.0
        self._edges.append(Edge(t_sensor_us, int(t_host_ns), fit, self._period_us))
        self._last_edge_us = t_sensor_us
        self._any_edge = True
        self.counts.trigger_edges += 1
        return True

    def add_frame(self, key: Any, t_host_ns: int) -> bool:
        """Offer one RGB frame by host stamp; False if it was dropped as duplicate or out of order."""
        t_host_ns = int(t_host_ns)
        self.counts.frames += 1
        if self._last_frame_ns is not None and t_host_ns <= self._last_frame_ns:
            if t_host_ns == self._last_frame_ns:
                self.counts.duplicate_frames += 1
            else:
                self.counts.frames_out_of_order += 1
            return False
        self._last_frame_ns = t_host_ns
        self._frames.append(_Frame(key, t_host_ns))
        return True

    def note_fit(self, progress_host_ns: int, fit: ClockFit) -> None:
        """Record that ``fit`` became the current clock fit when the stream reached this host time."""
        if not self._fits or self._fits[-1][1] is not fit:
            self._fits.append((int(progress_host_ns), fit))

    @property
    def pending_frames(self) -> int:
        """Frames waiting for a decision."""
        return len(self._frames)

    @property
    def pending_edges(self) -> int:
        """Edges not yet used by a frame."""
        return len(self._edges)

    @property
    def latency_ns(self) -> int | None:
        """Median trigger-to-stamp latency of the recently matched frames (None before a match)."""
        return self._latency_ns()

    @property
    def seen_edges(self) -> bool:
        """Whether any trigger edge has been accepted."""
        return self._any_edge

    # -- decisions ---------------------------------------------------------------------------

    def _latency_ns(self) -> int | None:
        if not self._latencies:
            return None
        return int(statistics.median(self._latencies))

    def _fit_at(self, host_ns: int) -> ClockFit:
        chosen = self._fits[0][1]
        for activated_ns, fit in self._fits:
            if activated_ns > host_ns:
                break
            chosen = fit
        return chosen

    def decide(
        self, progress_host_ns: int, *, final: bool = False, fit: ClockFit | None = None
    ) -> list[FrameDecision]:
        """Decide every pending frame the stream has advanced far enough for.

        Args:
            progress_host_ns: the event stream's progress (its current sensor time) on the host clock.
            final: the streams have ended: decide everything left.
            fit: the current clock fit (recorded with :meth:`note_fit` if new).

        Returns:
            The decisions, in frame order (frames dropped as duplicates produce none).
        """
        if fit is not None:
            self.note_fit(progress_host_ns, fit)
        decisions: list[FrameDecision] = []
        while self._frames and self._fits:
            decision = self._decide_first(progress_host_ns, final)
            if decision is _WAIT:
                break
            if isinstance(decision, FrameDecision):
                decisions.append(decision)
        if final:
            self.counts.triggers_after_last_frame += len(self._edges)
            self._edges.clear()
        return decisions

    def _decide_first(self, progress_ns: int, final: bool) -> FrameDecision | object:
        frame = self._frames[0]
        latency = self._latency_ns()
        relock = latency is not None and (self._misses >= _RELOCK_AFTER or not self._plausible(latency))
        if (latency is None or relock) and self._edges:
            # First match: the latest edge at least frame_latency_min before the stamp.
            latest = frame.t_host_ns - self._latency_min_ns
            if progress_ns < latest and not final:
                return _WAIT
            before = [edge for edge in self._edges if edge.t_host_ns <= latest]
            if relock:
                latency = self._relock(frame, before[-1] if before else None, latency)
            elif before:
                latency = frame.t_host_ns - before[-1].t_host_ns
        nominal = latency if latency is not None else self._latency_nominal_ns
        expected_ns = frame.t_host_ns - nominal
        if not self._any_edge:
            if progress_ns < expected_ns + self._trigger_wait_ns and not final:
                return _WAIT
            self._frames.popleft()
            return self._host_time(frame, expected_ns, nominal)
        if progress_ns < expected_ns + self._tolerance_ns and not final:
            return _WAIT
        self._frames.popleft()
        best: Edge | None = None
        best_index = -1
        for index, edge in enumerate(self._edges):
            distance = abs(edge.t_host_ns - expected_ns)
            if distance <= self._tolerance_ns and (
                best is None or distance < abs(best.t_host_ns - expected_ns)
            ):
                best, best_index = edge, index
            if edge.t_host_ns > expected_ns + self._tolerance_ns:
                break
        if best is not None:
            self._consume_edges_before(best_index)
            self._edges.popleft()
            self._misses = 0
            return self._matched(frame, best)
        self._misses += 1
        return self._missing_edge(frame, expected_ns, nominal)

    def _relock(self, frame: _Frame, latest: Edge | None, latency_ns: int | None) -> int | None:
        """The latency from the latest edge allowed before ``frame``, if it is plausible.

        Only an edge at most a trigger period beyond ``frame_latency_min`` qualifies: after a
        trigger outage the last edge seen may be seconds old. Otherwise the estimate stays.
        """
        if latest is None or latest.period_us <= 0:
            return latency_ns
        candidate = frame.t_host_ns - latest.t_host_ns
        if candidate > self._latency_min_ns + latest.period_us * 1000:
            return latency_ns
        self._latencies.clear()
        self._misses = 0
        self.counts.latency_relocks += 1
        return candidate

    def _plausible(self, latency_ns: int) -> bool:
        """Whether a latency lies in [frame_latency_min, frame_latency_min + one period].

        Every latency in that band matches frames to their own edges; one a period longer matches
        each frame, just as consistently, to the edge before its own. Only the band tells them
        apart, so an estimate outside it (learnt while the clock map or the stamps were off)
        is relocked.
        """
        if self._period_us <= 0:
            return True
        return self._latency_min_ns <= latency_ns <= self._latency_min_ns + self._period_us * 1000

    def _consume_edges_before(self, index: int) -> None:
        """Drop the ``index`` unused edges that precede the one being used."""
        for _ in range(index):
            self._edges.popleft()
        if index:
            if self._any_frame_kept:
                self.counts.dropped_frames += index
                self._pending_drop = True
            else:
                self.counts.triggers_before_first_frame += index

    def _flags(self, base: int) -> int:
        flags = base
        if self._pending_drop:
            flags |= FLAG_AFTER_DROPPED_FRAME
            self._pending_drop = False
        return flags

    def _emit(self, frame: _Frame, end_us: int, end_ns: int, flags: int, latency_ns: int) -> FrameDecision:
        self._last_end_us = end_us
        self._any_frame_kept = True
        return FrameDecision(frame.key, frame.t_host_ns, end_us, end_ns, self._flags(flags), latency_ns)

    def _matched(self, frame: _Frame, edge: Edge, *, late: bool = False) -> FrameDecision:
        latency = frame.t_host_ns - edge.t_host_ns
        if not late:
            self._latencies.append(latency)
        self._last_matched = edge
        self.counts.matched_frames += 1
        return self._emit(frame, edge.t_sensor_us, edge.t_host_ns, 0, latency)

    def _missing_edge(self, frame: _Frame, expected_ns: int, latency_ns: int) -> FrameDecision | object:
        previous = self._last_matched
        if previous is not None and previous.period_us > 0:
            expected_us = fit_to_sensor_us(previous.fit, expected_ns)
            periods = round((expected_us - previous.t_sensor_us) / previous.period_us)
            if periods < 1 or (self._last_end_us is not None and expected_us <= self._last_end_us):
                self.counts.duplicate_frames += 1
                return _DROPPED
            if periods <= self._max_periods:
                end_us = previous.t_sensor_us + round(periods * previous.period_us)
                late = self._edge_near(end_us)
                if late is not None:
                    # The frame came later than the tolerance, but its edge is where the period
                    # puts it: a late frame, matched.
                    self.counts.late_frames += 1
                    self._consume_edges_before(late)
                    return self._matched(frame, self._edges.popleft(), late=True)
                if self._last_end_us is None or end_us > self._last_end_us:
                    # Unused edges before the filled-in one were frames lost.
                    index = 0
                    for edge in self._edges:
                        if edge.t_sensor_us >= end_us:
                            break
                        index += 1
                    self._consume_edges_before(index)
                    self.counts.interpolated_triggers += 1
                    end_ns = fit_to_host_ns(previous.fit, end_us)
                    return self._emit(frame, end_us, end_ns, FLAG_INTERPOLATED_TRIGGER, latency_ns)
        return self._host_time(frame, expected_ns, latency_ns)

    def _edge_near(self, t_sensor_us: int) -> int | None:
        """Index of the unused edge within the tolerance of a sensor time, or None."""
        tolerance_us = self._tolerance_ns // 1000
        for index, edge in enumerate(self._edges):
            if abs(edge.t_sensor_us - t_sensor_us) <= tolerance_us:
                return index
            if edge.t_sensor_us > t_sensor_us + tolerance_us:
                break
        return None

    def _host_time(self, frame: _Frame, expected_ns: int, latency_ns: int) -> FrameDecision | object:
        fit = self._fit_at(expected_ns + (self._tolerance_ns if self._any_edge else self._trigger_wait_ns))
        end_us = fit_to_sensor_us(fit, expected_ns)
        if self._last_end_us is not None and end_us <= self._last_end_us:
            self.counts.duplicate_frames += 1
            return _DROPPED
        index = 0
        for edge in self._edges:
            if edge.t_sensor_us > end_us:
                break
            index += 1
        self._consume_edges_before(index)
        self.counts.host_time_windows += 1
        return self._emit(frame, end_us, expected_ns, FLAG_HOST_TIME_WINDOW, latency_ns)


_WAIT = object()
_DROPPED = object()
