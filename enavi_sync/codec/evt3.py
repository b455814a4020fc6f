"""EVT 3.0, the Prophesee EVK4's event stream format: the streaming decoder.

Decoding::

    from enavi_sync.codec.evt3 import Evt3Decoder
    dec = Evt3Decoder(width=1280, height=720)
    cd, triggers = dec.feed(packet.events)   # bytes, bytearray, memoryview, uint8/uint16 ndarray
    # cd: CD_DTYPE records t (int64 µs, sensor clock, 24-bit wrap unrolled), x, y (uint16),
    #     p (uint8, 1 = ON); triggers: TRIGGER_DTYPE records t (int64 µs), value (1 = rising), id
    dec.stats                                # Evt3Stats: words by type, drops, steps back, ...
    dec.reset()

The decoder keeps its state between calls: packets start at arbitrary words (inside a vector
group, before a TIME_LOW, ...), and an odd trailing byte waits for the next call. Splitting a
stream at any byte gives exactly the result of decoding it whole.

Decoding rules (``docs/design/evt3.md``; OpenEB's where it has one):

- Words are 16-bit little-endian; the type is bits 15..12.
- Everything before the stream's first TIME_HIGH is skipped (counted in ``skipped_words``).
- time = loops * 2^24 + high << 12 + low, in µs. A loop is counted when a TIME_HIGH's payload is
  at least 2048 below the previous one. A TIME_HIGH that changes the high part restarts the low
  part at 0; a re-sent unchanged one keeps it.
- TIME_LOW may set the time earlier than it was (real streams do this by a few µs): the time is
  taken as it comes, never clamped or reordered; ``time_backwards`` counts such words.
- ADDR_Y sets y (bits 10..0); ADDR_X emits one event (x bits 10..0, polarity bit 11);
  VECT_BASE_X sets the vector base and polarity; VECT_12 / VECT_8 emit an event at base + i for
  every set mask bit i (LSB first), then advance the base by 12 / 8.
- Events outside width x height are dropped and counted (``out_of_bounds``); nothing is ever
  written outside the output.
- EXT_TRIGGER gives an edge: value bit 0 (1 rising), channel id bits 11..8, at the current time.
- OTHERS, CONTINUED_4, CONTINUED_12 are counted and skipped; codes 0x1, 0x9, 0xB, 0xC, 0xD are
  counted as ``unknown_words`` and skipped.

Hostile input (random bytes, truncated packets, empty packets, huge packets) never raises and
never writes out of bounds. Memory stays bounded: the output is allocated for at most one event
per input word and grown, from what the stream has shown so far, only when vectors need more.

The encoder, which writes the words as the EVK4 does, is :mod:`enavi_sync.codec.evt3_encoder`;
``decode(encode(events)) == events`` for events in stream order.
"""

from __future__ import annotations

import collections
import dataclasses
import mmap
from collections.abc import Mapping
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from enavi_common.cli import EnaviError
from enavi_sync.codec import _evt3_decode as _dec
from enavi_sync.codec.pixel_map import PixelMap, sensor_size, whole_number

__all__ = [
    "CD_DTYPE",
    "TRIGGER_DTYPE",
    "WORD_TYPE_NAMES",
    "Evt3Decoder",
    "Evt3Error",
    "Evt3Stats",
    "WindowResult",
]

CD_DTYPE: Final = np.dtype([("t", "<i8"), ("x", "<u2"), ("y", "<u2"), ("p", "u1")], align=True)
"""A CD event: sensor time (µs, wrap unrolled), pixel x, y, polarity (1 = ON). 16 bytes."""
TRIGGER_DTYPE: Final = np.dtype([("t", "<i8"), ("value", "u1"), ("id", "u1")], align=True)
"""A trigger edge: sensor time (µs), value (1 = rising, 0 = falling), channel id. 16 bytes."""

WORD_TYPE_NAMES: Final[Mapping[int, str]] = {
    0x0: "ADDR_Y",
    0x2: "ADDR_X",
    0x3: "VECT_BASE_X",
    0x4: "VECT_12",
    0x5: "VECT_8",
    0x6: "TIME_LOW",
    0x7: "CONTINUED_4",
    0x8: "TIME_HIGH",
    0xA: "EXT_TRIGGER",
    0xE: "OTHERS",
    0xF: "CONTINUED_12",
}
"""EVT 3.0 word type codes (bits 15..12) and their names; other codes are unknown."""

_WORD_DTYPE: Final = np.dtype("<u2")
_UNKNOWN_TYPES: Final = tuple(code for code in range(16) if code not in WORD_TYPE_NAMES)
_TRIGGER_START_ROWS: Final = 64


class Evt3Error(EnaviError):
    """Events or options the EVT 3.0 encoder cannot write, with the reason."""


@dataclasses.dataclass(frozen=True)
class Evt3Stats:
    """What a decoder has seen since it was made or reset.

    Attributes:
        bytes_fed: bytes given to the decoder.
        words: 16-bit words decoded or skipped (a pending odd byte is not a word yet).
        skipped_words: words before the stream's first TIME_HIGH, not decoded.
        words_by_type: decoded words per type name (``WORD_TYPE_NAMES``; unknown codes as
            ``"0xB"`` etc.), only types that occurred.
        cd_events: CD events inside width x height (returned, histogrammed or scanned over).
        out_of_bounds: CD events outside width x height, dropped.
        unmapped_events: in-bounds CD events that a histogram's pixel map dropped.
        trigger_edges: EXT_TRIGGER edges decoded.
        time_backwards: time words that set the time earlier than it was.
        time_loops: 24-bit wraps of the sensor clock unrolled.
        unknown_words: words of codes 0x1, 0x9, 0xB, 0xC, 0xD, skipped.
        started: a TIME_HIGH has been seen, so times are known.
        time_us: the current sensor time (µs), or None before the first TIME_HIGH.
        pending_bytes: bytes fed but not decoded yet (an odd byte, or input after a window stop).
    """

    bytes_fed: int
    words: int
    skipped_words: int
    words_by_type: dict[str, int]
    cd_events: int
    out_of_bounds: int
    unmapped_events: int
    trigger_edges: int
    time_backwards: int
    time_loops: int
    unknown_words: int
    started: bool
    time_us: int | None
    pending_bytes: int


def _as_bytes(data: Any) -> npt.NDArray[np.uint8]:
    """View ``data`` as a flat uint8 array, without copying where that is possible."""
    if isinstance(data, np.ndarray):
        if data.dtype == np.uint8:
            return np.ascontiguousarray(data).reshape(-1)
        if data.dtype.kind == "u" and data.dtype.itemsize == 2:
            words = np.ascontiguousarray(data, dtype="<u2").reshape(-1)
            return words.view(np.uint8)
        msg = f"EVT3 data must be uint8 or uint16, not {data.dtype}"
        raise TypeError(msg)
    try:
        view = memoryview(data)
    except TypeError:
        msg = f"EVT3 data must be bytes-like or a uint8/uint16 array, not {type(data).__name__}"
        raise TypeError(msg) from None
    if view.contiguous:
        return np.frombuffer(view.cast("B") if view.format != "B" else view, dtype=np.uint8)
    return np.frombuffer(view.tobytes(), dtype=np.uint8)


@dataclasses.dataclass(frozen=True)
class WindowResult:
    """What one :meth:`Evt3Decoder.decode_window` call did.

    Attributes:
        complete: decoding stopped at the window's end: the next word would have set the time
            beyond ``end_t_us``; that word and everything after it wait for the next window.
            False: the input ran out first; push more and call again with the same histogram
            to continue the same window.
        events: CD events added to the histogram by this call.
        triggers: every trigger edge this call decoded (``TRIGGER_DTYPE``), in stream order.
        end_t_us: the window's end in force: the ``end_t_us`` asked for, or the time of the edge
            that ended the window if earlier; None when neither is known yet.
        closing_edge: index in ``triggers`` of the edge that set ``end_t_us`` (reported once, by
            the call that decoded it), or None.
        t_us: the decoder's sensor time after the call (None before the first TIME_HIGH).
    """

    complete: bool
    events: int
    triggers: npt.NDArray[np.void]
    end_t_us: int | None
    closing_edge: int | None
    t_us: int | None


_EDGE_MODES: Final[Mapping[str | None, int]] = {
    None: _dec.EDGE_NONE,
    "rising": _dec.EDGE_RISING,
    "falling": _dec.EDGE_FALLING,
    "any": _dec.EDGE_ANY,
}
_BAD_EDGE_MODE: Final = -99
_HISTOGRAM_MAX: Final[Mapping[np.dtype[Any], int]] = {
    np.dtype(np.uint16): 0xFFFF,
    np.dtype(np.uint32): 0xFFFFFFFF,
}


class Evt3Decoder:
    """A streaming EVT 3.0 decoder for one sensor of ``width`` x ``height`` pixels.

    Three ways to decode share one state, so they can be mixed on one stream: :meth:`feed`
    (to event arrays), :meth:`decode_window` (straight into a histogram, window by window) and
    :meth:`scan_triggers` (time and trigger edges only). Input that :meth:`push` queued (or
    that a window left over) is decoded first by whichever comes next.

    Args:
        width: sensor width in pixels (1280 for the EVK4); events with x >= width are dropped.
        height: sensor height in pixels (720 for the EVK4); events with y >= height are dropped.

    Raises:
        TypeError: a size that is not an integer (a float, a string, a bool).
        ValueError: a size outside 1..2048.
    """

    def __init__(self, width: int, height: int) -> None:
        sizes = sensor_size(width, height)
        self.width: Final = sizes[0]
        self.height: Final = sizes[1]
        self._rows = _dec.row_table(self.width, self.height)
        self.reset()

    def reset(self) -> None:
        """Forget all state, pending input and statistics, as if newly made."""
        self._state = _dec.new_state()
        self._counts = np.zeros(_dec.C_SIZE, dtype=np.int64)
        self._odd_byte = -1
        self._bytes_fed = 0
        self._pending: collections.deque[npt.NDArray[np.uint16]] = collections.deque()
        self._pending_pos = 0
        self._stage = np.empty(_dec.STAGE_CELLS, dtype=np.int32)
        self._window_triggers = np.empty(2 * _TRIGGER_START_ROWS, dtype=np.uint64)  # scratch
        self._trigger_rows = np.empty(2 * _TRIGGER_START_ROWS, dtype=np.uint64)  # scratch

    @property
    def stats(self) -> Evt3Stats:
        """A snapshot of what this decoder has seen (see :class:`Evt3Stats`)."""
        counts = [int(c) for c in self._counts]
        by_type = {
            WORD_TYPE_NAMES.get(code, f"0x{code:X}"): counts[code] for code in range(16) if counts[code]
        }
        started = bool(self._state[_dec.S_STARTED])
        return Evt3Stats(
            bytes_fed=self._bytes_fed,
            words=sum(counts[:16]) + counts[_dec.C_SKIPPED],
            skipped_words=counts[_dec.C_SKIPPED],
            words_by_type=by_type,
            cd_events=counts[_dec.C_CD],
            out_of_bounds=counts[_dec.C_OUT_OF_BOUNDS],
            unmapped_events=counts[_dec.C_UNMAPPED],
            trigger_edges=counts[_dec.C_TRIGGERS],
            time_backwards=counts[_dec.C_TIME_BACKWARDS],
            time_loops=counts[_dec.C_LOOPS],
            unknown_words=sum(counts[code] for code in _UNKNOWN_TYPES),
            started=started,
            time_us=self._time_us(),
            pending_bytes=self._pending_bytes(),
        )

    def _time_us(self) -> int | None:
        return int(self._state[_dec.S_T]) if self._state[_dec.S_STARTED] else None

    def _pending_bytes(self) -> int:
        words = sum(chunk.size for chunk in self._pending) - self._pending_pos
        return 2 * words + (1 if self._odd_byte >= 0 else 0)

    def _take_words(self, data: Any) -> npt.NDArray[np.uint16]:
        """Join ``data`` to a pending odd byte; return the whole words, keep a new odd byte."""
        kind = type(data)
        if self._odd_byte < 0 and (
            kind is bytes
            or kind is bytearray
            or (kind is memoryview and data.format == "B" and data.ndim == 1 and data.c_contiguous)
        ):
            # The common case, a packet's bytes: viewed as words in one step.
            size = len(data)
            self._bytes_fed += size
            if size % 2:
                self._odd_byte = data[-1]
            words = np.frombuffer(data, dtype=_WORD_DTYPE, count=size // 2)
            if kind is not bytes and not words.flags.aligned:
                words = words.copy()
            return words
        raw = _as_bytes(data)
        self._bytes_fed += raw.size
        if raw.size == 0:
            return np.empty(0, dtype=np.uint16)
        if self._odd_byte >= 0:
            joined = np.empty(raw.size + 1, dtype=np.uint8)
            joined[0] = self._odd_byte
            joined[1:] = raw
            raw = joined
            self._odd_byte = -1
        if raw.size % 2:
            self._odd_byte = int(raw[-1])
            raw = raw[:-1]
        words = raw.view("<u2")
        if not words.flags.aligned:
            words = words.copy()
        return words

    def push(self, data: Any) -> None:
        """Queue the next piece of the stream without decoding it.

        Args:
            data: as for :meth:`feed`. ``bytes`` are kept by reference; anything mutable is
                copied, so the caller may reuse its buffer.
        """
        immutable = type(data) is bytes
        words = self._take_words(data)
        if words.size:
            self._pending.append(words if immutable else words.copy())

    def _drain(self, words: npt.NDArray[np.uint16]) -> list[tuple[npt.NDArray[np.uint16], int]]:
        """The pending input then ``words``, as (words, start) pieces; the queue is emptied."""
        pieces = []
        first = True
        while self._pending:
            pieces.append((self._pending.popleft(), self._pending_pos if first else 0))
            first = False
        self._pending_pos = 0
        if words.size:
            pieces.append((words, 0))
        self._state[_dec.S_LIMIT] = _dec.NO_LIMIT  # a window in progress is abandoned
        return pieces

    def feed(self, data: Any = b"") -> tuple[npt.NDArray[np.void], npt.NDArray[np.void]]:
        """Decode the next piece of the stream (after any pending input) into event arrays.

        Args:
            data: the next bytes of the stream: bytes, bytearray, memoryview, array.array, a
                uint8 ndarray, or a uint16 ndarray of little-endian words. Not kept.

        Returns:
            ``(cd, triggers)``: the CD events (``CD_DTYPE``) and trigger edges
            (``TRIGGER_DTYPE``) completed by this piece, in stream order.
        """
        words = self._take_words(data)
        if not self._pending:
            return self._decode_to_arrays(words, 0)
        cd_parts, trigger_parts = [], []
        for piece, start in self._drain(words):
            cd, triggers = self._decode_to_arrays(piece, start)
            cd_parts.append(cd)
            trigger_parts.append(triggers)
        return np.concatenate(cd_parts), np.concatenate(trigger_parts)

    def _decode_to_arrays(
        self, words: npt.NDArray[np.uint16], pos: int
    ) -> tuple[npt.NDArray[np.void], npt.NDArray[np.void]]:
        end = words.size
        triggers = self._trigger_rows  # scratch; the rows found are copied out
        if end - pos <= _SLICE_WORDS:
            # The common case, a driver packet: one call, one plain allocation, no growth.
            cd = np.empty(2 * (end - pos + 16), dtype=np.uint64)
            done, n_cd, n_trig = _dec.decode_arrays(
                words, pos, end, self.width, self._rows, cd, 0, triggers, 0, self._state, self._counts
            )
            if done == end:
                cd.resize(2 * n_cd, refcheck=False)
                return np.frombuffer(cd, CD_DTYPE), _trigger_records(triggers, n_trig)
            rows = _Rows(cd)
            pos = done
        else:
            rows = _Rows(np.empty(0, dtype=np.uint64), mapped_rows=_SLICE_WORDS + 16)
            n_cd = n_trig = 0
        while pos < end:
            # One event per word at most, except vectors (checked by the kernel): a slice always
            # fits, and memory grows with the output, not with the worst case of the input.
            slice_end = min(end, pos + _SLICE_WORDS)
            rows.reserve(n_cd + (slice_end - pos) + 16)
            buffer = rows.buffer()
            done, n_cd, n_trig = _dec.decode_arrays(
                words, pos, slice_end, self.width, self._rows, buffer, n_cd, triggers, n_trig,
                self._state, self._counts,
            )  # fmt: skip
            del buffer  # a mapped buffer cannot grow while a view of it is alive
            if done < slice_end:
                if 2 * n_trig == triggers.size:
                    triggers = _grown(triggers)
                else:  # vectors outran one event per word: room for 2 per word left in the slice
                    rows.reserve(n_cd + 2 * (slice_end - done) + 16)
            pos = done
        return np.frombuffer(rows.finish(n_cd), CD_DTYPE), _trigger_records(triggers, n_trig)

    def scan_triggers(self, data: Any = b"") -> npt.NDArray[np.void]:
        """Decode the next piece of the stream for time and trigger edges only (no CD output).

        Cheaper than :meth:`feed` (no event output is written); the decoder's state and
        statistics (CD events included) come out as if the piece had been fed.

        Args:
            data: as for :meth:`feed`.

        Returns:
            The trigger edges (``TRIGGER_DTYPE``) in this piece, in stream order.
        """
        words = self._take_words(data)
        if not self._pending:
            return self._scan_piece(words, 0)
        parts = [self._scan_piece(piece, start) for piece, start in self._drain(words)]
        return parts[0] if len(parts) == 1 else np.concatenate(parts)

    def _scan_piece(self, words: npt.NDArray[np.uint16], pos: int) -> npt.NDArray[np.void]:
        triggers = self._trigger_rows  # scratch; the rows found are copied out
        end = words.size
        pos, n_trig = _dec.scan_triggers(
            words, pos, end, self.width, self.height, triggers, 0, self._state, self._counts
        )
        while pos < end:
            triggers = self._trigger_rows = _grown(triggers)
            pos, n_trig = _dec.scan_triggers(
                words, pos, end, self.width, self.height, triggers, n_trig, self._state, self._counts
            )
        return _trigger_records(triggers, n_trig)

    def decode_window(
        self,
        histogram: npt.NDArray[np.uint16] | npt.NDArray[np.uint32],
        pixel_map: PixelMap,
        *,
        end_t_us: int | None = None,
        end_at_edge: str | None = None,
        data: Any = None,
    ) -> WindowResult:
        """Decode pending input (and ``data``) straight into ``histogram``, up to a window end.

        The window is ``(start, end]`` in sensor time, where the start is wherever the previous
        window stopped: every CD event decoded before the stop is added to its output pixel's
        ON or OFF count. Decoding stops before the first word that would set the sensor time
        beyond the end, so every counted event has ``t <= end`` and nothing is skipped: that
        word is the first of the next window. (Time words are the only words that change the
        time, so events of the end microsecond are all in, wherever they sit.) If the time is
        beyond the end when the call starts, nothing is decoded and the window is complete.
        Before the stream's first TIME_HIGH there is no time: the words up to it are consumed.

        The end is ``end_t_us``, or, with ``end_at_edge``, the time of the next trigger edge
        of that kind (``"rising"``, ``"falling"`` or ``"any"``) if that comes first: the edge
        is reported (``closing_edge``) and the window takes the events of the edge's
        microsecond that follow it, then ends. With neither, the call decodes all input.
        When the input runs out first, the result says ``complete=False`` and the edge-given
        end is remembered: call again after pushing more input, with the same arguments and
        histogram, to finish the same window. :meth:`feed` and :meth:`scan_triggers` abandon an
        unfinished window.

        Args:
            histogram: the caller's counts, C-contiguous uint16 (saturating at 65535) or
                uint32, shape (out_height, out_width, 2) with channel 0 ON and 1 OFF, or
                (2, out_height, out_width), ON first. Added to, never cleared.
            pixel_map: where sensor pixels go; its sensor size must be this decoder's.
            end_t_us: the window's last microsecond (inclusive), or None; an integer. The
                sensor clock is int64 µs: an end beyond ``2**63 - 1`` is never reached (the call
                decodes all input, as with None), and every end below 0 (down to any negative
                number) ends the window before the stream's first time.
            end_at_edge: ``"rising"``, ``"falling"``, ``"any"`` or None.
            data: the next piece of the stream, queued first as by :meth:`push`.

        Returns:
            What the call did (:class:`WindowResult`).

        Raises:
            TypeError: ``end_t_us`` is not an integer.
            ValueError: ``end_at_edge`` is not one of its values, or the pixel map is for another
                sensor size.
        """
        limit = _dec.NO_LIMIT if end_t_us is None else _window_limit(end_t_us)
        if data is not None:
            self.push(data)
        edge_mode = _EDGE_MODES.get(end_at_edge, _BAD_EDGE_MODE)
        if edge_mode == _BAD_EDGE_MODE:
            msg = f"end_at_edge must be 'rising', 'falling', 'any' or None, not {end_at_edge!r}"
            raise ValueError(msg)
        if pixel_map.sensor_width != self.width or pixel_map.sensor_height != self.height:
            msg = (
                f"pixel map is for a {pixel_map.sensor_width}x{pixel_map.sensor_height} sensor, "
                f"the decoder for {self.width}x{self.height}"
            )
            raise ValueError(msg)
        flat, stride_row, stride_column, on_offset, off_offset = _histogram_layout(histogram, pixel_map)
        earlier_edge_end = self._state.item(_dec.S_LIMIT)  # an edge met by an earlier call
        n_trig, counted, closing, complete = self._run_window(
            (flat, _HISTOGRAM_MAX[histogram.dtype]),
            pixel_map._kernel_tables(stride_row, stride_column, on_offset, off_offset),
            limit, edge_mode,
        )  # fmt: skip
        window_end = min(limit, earlier_edge_end, self._state.item(_dec.S_LIMIT))
        rows = self._window_triggers
        if closing >= 0:
            window_end = min(window_end, rows.item(2 * closing))
        return WindowResult(
            complete=complete,
            events=counted,
            triggers=_trigger_records(rows, n_trig),
            end_t_us=None if window_end == _dec.NO_LIMIT else window_end,
            closing_edge=None if closing < 0 else closing,
            t_us=self._state.item(_dec.S_T) if self._state.item(_dec.S_STARTED) else None,
        )

    def _run_window(
        self,
        output: tuple[npt.NDArray[Any], int],
        tables: tuple[npt.NDArray[np.int32], npt.NDArray[np.int32], npt.NDArray[np.int32] | None],
        limit: int,
        edge_mode: int,
    ) -> tuple[int, int, int, bool]:
        """Run the histogram kernel over the pending input into ``self._window_triggers``.

        Returns (trigger rows, events, closing row or -1, complete).
        """
        flat, max_count = output
        row_offset, payload_offset, lut = tables
        pending = self._pending
        n_trig = counted = 0
        closing = -1
        while True:
            words, pos = (pending[0], self._pending_pos) if pending else (_NO_WORDS, 0)
            pos, events, n_trig, status, closing_here = _dec.decode_histogram(
                words, pos, words.size, row_offset, payload_offset, lut, flat, max_count, self._stage,
                limit, edge_mode, self._window_triggers, n_trig, self._state, self._counts,
            )  # fmt: skip
            counted += events
            if closing < 0:
                closing = closing_here
            if pending:
                if pos >= words.size:
                    pending.popleft()
                    self._pending_pos = 0
                else:
                    self._pending_pos = pos
            if status == _dec.STOP_WINDOW_END:
                return n_trig, counted, closing, True
            if status == _dec.STOP_TRIGGERS_FULL:
                self._window_triggers = _grown(self._window_triggers)
            elif not pending:
                return n_trig, counted, closing, False


_NO_WORDS: Final = np.empty(0, dtype=np.uint16)
_INT64_MIN: Final = int(np.iinfo(np.int64).min)


def _window_limit(end_t_us: Any) -> int:
    """A window end as the kernels take it: an int64, clamped (sensor time is in 0..2**63-1)."""
    end = whole_number("end_t_us", end_t_us)
    return max(_INT64_MIN, min(end, _dec.NO_LIMIT))


_SLICE_WORDS: Final = 1 << 22  # words decoded per kernel call into arrays (64 MB of output room)


class _Rows:
    """A growing output buffer of 16-byte rows (CD or trigger records, as uint64 pairs).

    Either a plain array (recycled heap memory: no page faults for small packets; grows by
    copying, which only vector-dense streams need), or, for inputs of more than one slice, a
    private anonymous memory map that grows and shrinks with ``mremap``: no copy, no
    zero-fill, and pages that are never written never take memory.
    """

    def __init__(self, array: npt.NDArray[np.uint64], mapped_rows: int = 0) -> None:
        self._map: mmap.mmap | None = None
        self._array = array
        self.capacity = array.size // 2
        if mapped_rows and hasattr(mmap, "MAP_PRIVATE"):
            self._map = mmap.mmap(-1, 16 * mapped_rows, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
            if hasattr(mmap, "MADV_HUGEPAGE"):
                self._map.madvise(mmap.MADV_HUGEPAGE)
            self.capacity = mapped_rows

    def buffer(self) -> npt.NDArray[np.uint64]:
        """The whole buffer as flat uint64 (two per row); drop it before :meth:`reserve`."""
        if self._map is not None:
            return np.frombuffer(self._map, dtype=np.uint64)
        return self._array

    def reserve(self, rows: int) -> None:
        """Make room for at least ``rows`` rows, keeping the contents."""
        if rows <= self.capacity:
            return
        capacity = max(int(rows), self.capacity * 3 // 2)
        if self._map is not None:
            self._map.resize(16 * capacity)
        else:
            grown = np.empty(2 * capacity, dtype=np.uint64)
            grown[: self._array.size] = self._array
            self._array = grown
        self.capacity = capacity

    def finish(self, rows: int) -> npt.NDArray[np.uint64]:
        """The first ``rows`` rows, releasing the rest of the buffer."""
        if self._map is not None:
            self._map.resize(16 * max(rows, 1))
            return np.frombuffer(self._map, dtype=np.uint64, count=2 * rows)
        self._array.resize(2 * rows, refcheck=False)
        return self._array


def _trigger_records(rows: npt.NDArray[np.uint64], n: int) -> npt.NDArray[np.void]:
    """The first ``n`` trigger rows of a kernel's scratch output, as a new TRIGGER_DTYPE array."""
    if n == 0:
        return np.empty(0, TRIGGER_DTYPE)
    return np.frombuffer(rows[: 2 * n].copy(), TRIGGER_DTYPE)


def _grown(rows: npt.NDArray[np.uint64]) -> npt.NDArray[np.uint64]:
    """A copy of an output buffer with twice the room (an array that owns its memory)."""
    grown = np.empty(2 * rows.size, dtype=rows.dtype)
    grown[: rows.size] = rows
    return grown


def _histogram_layout(
    histogram: npt.NDArray[Any], pixel_map: PixelMap
) -> tuple[npt.NDArray[Any], int, int, int, int]:
    """Check the histogram; return its flat view, row and column strides and channel offsets."""
    if not isinstance(histogram, np.ndarray) or histogram.dtype not in _HISTOGRAM_MAX:
        msg = "histogram must be a uint16 or uint32 numpy array"
        raise TypeError(msg)
    if not histogram.flags.c_contiguous or not histogram.flags.writeable:
        raise ValueError("histogram must be C-contiguous and writeable")
    height, width = pixel_map.out_height, pixel_map.out_width
    if histogram.shape == (height, width, 2):
        return histogram.reshape(-1), 2 * width, 2, 0, 1
    if histogram.shape == (2, height, width):
        return histogram.reshape(-1), width, 1, 0, height * width
    msg = f"histogram shape {histogram.shape} is neither {(height, width, 2)} nor {(2, height, width)}"
    raise ValueError(msg)
