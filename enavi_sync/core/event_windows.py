"""Event windows: the EVT3 stream cut into per-frame ON/OFF histograms, as packets arrive.

:class:`EventWindower` owns one :class:`~enavi_sync.codec.evt3.Evt3Decoder` and decodes every packet at
once, straight into histograms at the output size (the codec's fused path,
:meth:`~enavi_sync.codec.evt3.Evt3Decoder.decode_window`), so that a frame's histogram is ready the moment
its window is known. The stream is cut into *segments*: a segment ends at every trigger edge of the
chosen polarity (the window end a matched frame will ask for) and after at most ``segment_max_us``
of sensor time. A window (start, end] is then the sum of the segments between its ends; where an
end falls inside a segment (a filled-in trigger, a host-time window, the start of a fixed-duration
window) the segment is split exactly by decoding it again, from a copy of the decoder taken at the
segment's start, up to that time; the rest of the segment is the difference of the two histograms.

Window membership follows the codec: an event is in (start, end] when it comes after the word that
took the time beyond ``start`` and before the first word that takes it beyond ``end`` (for times
in stream order, exactly ``start < t <= end``; the few µs by which real streams step back never move
an event across a window boundary differently from how it was decoded). Every in-bounds event of
the stream is in exactly one window, in the gap before a fixed-duration window
(``events_between_windows``), before a window's ``max_window_us`` reach (``events_discarded``), or
after the last window.

Counts are accumulated as uint32 and clipped to uint16 (65535) when a window is handed out;
``clipped_bins`` says how many bins hit the clip.
"""

from __future__ import annotations

import collections
import copy
import dataclasses
from typing import Any

import numpy as np
import numpy.typing as npt

from enavi_sync.codec.evt3 import TRIGGER_DTYPE, Evt3Decoder
from enavi_sync.codec.pixel_map import PixelMap
from enavi_sync.formats.episode_file import EVENT_COUNT_MAX

__all__ = ["EventWindow", "EventWindower", "pixel_map_for"]

_MAX_IDLE_SPAN_US = 1_000_000


def pixel_map_for(event_size: tuple[int, int], output_size: tuple[int, int]) -> PixelMap:
    """The binning of sensor pixels into output pixels: column ``x * w // W``, row ``y * h // H``."""
    width, height = event_size
    out_width, out_height = output_size
    if width % out_width == 0 and height % out_height == 0:
        return PixelMap.binned(width, height, out_width, out_height)
    columns = np.arange(width, dtype=np.int64) * out_width // width
    rows = np.arange(height, dtype=np.int64) * out_height // height
    return PixelMap.separable(columns, rows, out_width, out_height)


@dataclasses.dataclass(frozen=True)
class EventWindow:
    """One window's events.

    Attributes:
        start_us: window start (exclusive), sensor µs.
        end_us: window end (inclusive), sensor µs.
        histogram: (H, W, 2) uint16, channel 0 ON, 1 OFF, clipped at 65535.
        event_count: CD events counted (before clipping).
        clipped_bins: bins that hit 65535.
    """

    start_us: int
    end_us: int
    histogram: npt.NDArray[np.uint16]
    event_count: int
    clipped_bins: int


@dataclasses.dataclass
class _Segment:
    start_us: int
    end_us: int | None  # None while open
    span_us: int  # the longest this segment may get
    counts: npt.NDArray[np.uint32]
    events: int
    snapshot: Evt3Decoder  # the decoder as it was at start_us (pending input included)
    packets: list[Any]  # packets pushed after the snapshot was taken


class EventWindower:
    """Decode EVT3 packets into segment histograms; hand out windows on request (module docstring).

    Args:
        event_size: (width, height) of the event sensor.
        output_size: (width, height) of the histograms.
        edge: trigger edge that ends segments (``"rising"``, ``"falling"``) or None.
        segment_max_us: longest segment, sensor µs (bounds the work of a split).
        history_us: segments ending more than this before the stream's time are dropped.
    """

    def __init__(
        self,
        *,
        event_size: tuple[int, int],
        output_size: tuple[int, int],
        edge: str | None = "rising",
        segment_max_us: int = 50_000,
        history_us: int = 3_000_000,
    ) -> None:
        self.event_size = event_size
        self.output_size = output_size
        self._decoder = Evt3Decoder(*event_size)
        self._map = pixel_map_for(event_size, output_size)
        self._edge = edge
        self._segment_max_us = segment_max_us
        self._history_us = history_us
        self._shape = (output_size[1], output_size[0], 2)
        self._segments: collections.deque[_Segment] = collections.deque()  # closed, oldest first
        self._open: _Segment | None = None
        self.start_us: int | None = None
        """Sensor time at the stream's first TIME_HIGH (the first window starts just before it)."""
        self.time_us: int | None = None
        """The decoder's current sensor time (the stream's progress)."""
        self.max_time_us: int | None = None
        """The latest sensor time reached so far."""
        self.events_between_windows = 0
        """Events left out between a window's start and the previous window's end."""
        self.events_discarded = 0
        """Events dropped because no window reaches back to them (``history_us``, ``max_window``)."""
        self._consumed_us: int | None = None  # end of the last window handed out
        self._pool: list[npt.NDArray[np.uint32]] = []

    @property
    def decoder(self) -> Evt3Decoder:
        """The decoder (for its statistics)."""
        return self._decoder

    def _zeros(self) -> npt.NDArray[np.uint32]:
        """A zeroed histogram, from the pool of used ones when there is one (saves page faults)."""
        if self._pool:
            counts = self._pool.pop()
            counts.fill(0)
            return counts
        return np.zeros(self._shape, np.uint32)

    def _release(self, counts: npt.NDArray[np.uint32]) -> None:
        if len(self._pool) < 8:
            self._pool.append(counts)

    def _new_segment(self, start_us: int, span_us: int) -> _Segment:
        return _Segment(start_us, None, span_us, self._zeros(), 0, copy.deepcopy(self._decoder), [])

    def feed(self, data: Any) -> npt.NDArray[np.void]:
        """Decode one packet's bytes into the open segment(s); return the trigger edges in it.

        Returns:
            Every trigger edge decoded (``TRIGGER_DTYPE``: t, value, id), in stream order.
        """
        self._decoder.push(data)
        if self._open is not None:
            self._open.packets.append(data)
        edges: list[npt.NDArray[np.void]] = []
        if self.start_us is None:
            started = self._decoder.decode_window(
                np.zeros(self._shape, np.uint32), self._map, end_t_us=-1, end_at_edge=None
            )
            edges.append(started.triggers)
            if started.t_us is None:
                return edges[0]
            self.start_us = started.t_us
            self._open = self._new_segment(started.t_us - 1, self._segment_max_us)
        while True:
            segment = self._open
            assert segment is not None
            result = self._decoder.decode_window(
                segment.counts,
                self._map,
                end_t_us=segment.start_us + segment.span_us,
                end_at_edge=self._edge,
            )
            segment.events += result.events
            triggers: npt.NDArray[np.void] = result.triggers
            if triggers.size:
                edges.append(triggers)
            if not result.complete:
                break
            assert result.end_t_us is not None
            segment.end_us = result.end_t_us
            self._segments.append(segment)
            # A stretch without events (a stream that starts with its clock far behind, an idle
            # sensor) needs no short segments: they only bound the cost of splitting events.
            idle = segment.events == 0 and segment.end_us == segment.start_us + segment.span_us
            span = min(2 * segment.span_us, _MAX_IDLE_SPAN_US) if idle else self._segment_max_us
            self._open = self._new_segment(result.end_t_us, span)
        self.time_us = self._decoder.stats.time_us if result.t_us is None else result.t_us
        if self.time_us is not None:
            self.max_time_us = (
                self.time_us if self.max_time_us is None else max(self.max_time_us, self.time_us)
            )
        self._drop_old()
        if not edges:
            return np.zeros(0, dtype=TRIGGER_DTYPE)
        return edges[0] if len(edges) == 1 else np.concatenate(edges)

    def _drop_old(self) -> None:
        if self.max_time_us is None:
            return
        horizon = self.max_time_us - self._history_us
        while self._segments and (self._segments[0].end_us or 0) < horizon:
            dropped = self._segments.popleft()
            self.events_discarded += dropped.events
            self._consumed_us = dropped.end_us
            self._release(dropped.counts)

    def ready(self, end_us: int) -> bool:
        """Whether every event up to ``end_us`` has been decoded (the window can be taken)."""
        return self.time_us is not None and self.time_us > end_us

    def _split(self, segment: _Segment, at_us: int) -> tuple[npt.NDArray[np.uint32], int]:
        """Cut ``segment`` at ``at_us``: return the first part's counts; ``segment`` becomes the rest."""
        replay = copy.deepcopy(segment.snapshot)
        head = self._zeros()
        events = 0
        used = 0  # packets of the segment pushed into the replay
        result = replay.decode_window(head, self._map, end_t_us=at_us, end_at_edge=None)
        events += result.events
        while not result.complete and used < len(segment.packets):
            result = replay.decode_window(
                head, self._map, end_t_us=at_us, end_at_edge=None, data=segment.packets[used]
            )
            used += 1
            events += result.events
        segment.counts -= head
        segment.events -= events
        segment.start_us = at_us
        # ``replay`` now stands at ``at_us``, the rest of the packets it was given pending in it.
        segment.snapshot = replay
        segment.packets = segment.packets[used:]
        return head, events

    def _take_until(self, end_us: int) -> tuple[npt.NDArray[np.uint32], int]:
        """Remove and sum everything from the oldest segment up to ``end_us``."""
        total: npt.NDArray[np.uint32] | None = None
        events = 0
        while True:
            segment = self._segments[0] if self._segments else self._open
            assert segment is not None
            if segment.start_us >= end_us:
                break
            if segment.end_us is not None and segment.end_us <= end_us:
                part, part_events = segment.counts, segment.events
                self._segments.popleft()
            else:
                part, part_events = self._split(segment, end_us)
            events += part_events
            if total is None:
                total = part  # the first part becomes the sum: no copy for a one-segment window
            else:
                total += part
                self._release(part)
            if segment.end_us is None or segment.end_us > end_us:
                break
        return (total if total is not None else self._zeros()), events

    def take(self, start_us: int, end_us: int, *, final: bool = False) -> EventWindow:
        """Hand out the window (start_us, end_us]; windows must be taken in order.

        Events between the previous window's end and ``start_us`` are left out (counted in
        ``events_between_windows``). Call only when :meth:`ready` (``end_us``), or with ``final``
        at the end of the stream (the window then holds what the stream had).
        """
        if not final and not self.ready(end_us):
            msg = f"window ending at {end_us} µs taken before the stream reached it"
            raise RuntimeError(msg)
        if self._consumed_us is not None and start_us < self._consumed_us:
            # Reaching back before what is left (dropped history): the window starts there.
            start_us = self._consumed_us
        if start_us >= end_us:
            return self._window(start_us, max(end_us, start_us), np.zeros(self._shape, np.uint32), 0)
        skipped_counts, skipped = self._take_until(start_us)
        self._release(skipped_counts)
        if self._consumed_us is None:
            self.events_discarded += skipped
        else:
            self.events_between_windows += skipped
        counts, events = self._take_until(end_us)
        self._consumed_us = end_us
        return self._window(start_us, end_us, counts, events)

    def _window(self, start_us: int, end_us: int, counts: npt.NDArray[np.uint32], events: int) -> EventWindow:
        clipped = int(np.count_nonzero(counts >= EVENT_COUNT_MAX))
        histogram = np.minimum(counts, EVENT_COUNT_MAX).astype(np.uint16)
        self._release(counts)
        return EventWindow(start_us, end_us, histogram, events, clipped)

    def events_after_last_window(self) -> int:
        """Events decoded after the last window handed out (call at the end of a stream)."""
        pending = sum(segment.events for segment in self._segments)
        return pending + (self._open.events if self._open is not None else 0)
