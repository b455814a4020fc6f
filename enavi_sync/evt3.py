"""EVT 3.0, the Prophesee EVK4's event stream format: a streaming decoder and an encoder.

Decoding::

    from enavi_sync.evt3 import Evt3Decoder, encode_evt3
    dec = Evt3Decoder(width=1280, height=720)
    cd, triggers = dec.feed(packet.events)   # bytes, bytearray, memoryview, uint8/uint16 ndarray
    # cd: CD_DTYPE records t (int64 µs, sensor clock, 24-bit wrap unrolled), x, y (uint16),
    #     p (uint8, 1 = ON); triggers: TRIGGER_DTYPE records t (int64 µs), value (1 = rising), id
    dec.stats                                # Evt3Stats: words by type, drops, steps back, ...
    dec.reset()

The decoder keeps its state between calls: packets start at arbitrary words (inside a vector
group, before a TIME_LOW, ...), and an odd trailing byte waits for the next call. Splitting a
stream at any byte gives exactly the result of decoding it whole.

Decoding rules (``../shared/design/EVT3.md``; OpenEB's where it has one):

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

Encoding::

    data = encode_evt3(cd, triggers)         # bytes, as the EVK4 writes them
    enc = Evt3Encoder(); enc.encode(cd_part1) + enc.encode(cd_part2)   # the same, streamed

``decode(encode(events)) == events`` for events in stream order (see :class:`Evt3Encoder`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from enavi_sync import _evt3_decode as _dec
from enavi_sync import _evt3_encode as _enc
from enavi_sync.cli import EnaviError

__all__ = [
    "CD_DTYPE",
    "TRIGGER_DTYPE",
    "WORD_TYPE_NAMES",
    "Evt3Decoder",
    "Evt3Encoder",
    "Evt3Error",
    "Evt3Stats",
    "encode_evt3",
    "readout_order",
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


class Evt3Decoder:
    """A streaming EVT 3.0 decoder for one sensor of ``width`` x ``height`` pixels.

    Args:
        width: sensor width in pixels (1280 for the EVK4); events with x >= width are dropped.
        height: sensor height in pixels (720 for the EVK4); events with y >= height are dropped.
    """

    def __init__(self, width: int, height: int) -> None:
        if not (0 < int(width) <= 2048 and 0 < int(height) <= 2048):
            msg = f"sensor size {width}x{height} outside 1..2048 (EVT 3.0 has 11-bit addresses)"
            raise ValueError(msg)
        self.width: Final = int(width)
        self.height: Final = int(height)
        self._state = _dec.new_state()
        self._counts = np.zeros(_dec.C_SIZE, dtype=np.int64)
        self._odd_byte = -1
        self._bytes_fed = 0

    def reset(self) -> None:
        """Forget all state and statistics, as if newly made."""
        self._state = _dec.new_state()
        self._counts = np.zeros(_dec.C_SIZE, dtype=np.int64)
        self._odd_byte = -1
        self._bytes_fed = 0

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
            time_us=int(self._state[_dec.S_T]) if started else None,
            pending_bytes=self._pending_bytes(),
        )

    def _pending_bytes(self) -> int:
        return 1 if self._odd_byte >= 0 else 0

    def _take_words(self, data: Any) -> npt.NDArray[np.uint16]:
        """Join ``data`` to a pending odd byte; return the whole words, keep a new odd byte."""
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

    def feed(self, data: Any) -> tuple[npt.NDArray[np.void], npt.NDArray[np.void]]:
        """Decode the next piece of the stream.

        Args:
            data: the next bytes of the stream: bytes, bytearray, memoryview, array.array, a
                uint8 ndarray, or a uint16 ndarray of little-endian words. Not kept.

        Returns:
            ``(cd, triggers)``: the CD events (``CD_DTYPE``) and trigger edges
            (``TRIGGER_DTYPE``) completed by this piece, in stream order.
        """
        words = self._take_words(data)
        return self._decode_to_arrays(words)

    def _decode_to_arrays(
        self, words: npt.NDArray[np.uint16]
    ) -> tuple[npt.NDArray[np.void], npt.NDArray[np.void]]:
        end = words.size
        capacity = end + 16
        cd = np.empty(capacity, dtype=CD_DTYPE)
        triggers = np.empty(_TRIGGER_START_ROWS, dtype=TRIGGER_DTYPE)
        cd_chunks: list[npt.NDArray[np.void]] = []
        pos = n_cd = n_trig = 0
        events_before = 0  # events in finished chunks
        while True:
            cd_view = cd.view(np.uint64)
            trig_view = triggers.view(np.uint64)
            pos, n_cd, n_trig = _dec.decode_arrays(
                words, pos, end, self.width, self.height, cd_view, n_cd, trig_view, n_trig,
                self._state, self._counts,
            )  # fmt: skip
            del cd_view, trig_view
            if pos >= end:
                break
            if n_trig == triggers.size:
                triggers = np.resize(triggers, 2 * triggers.size)
            if cd.size - n_cd - 12 < end - pos - 1:
                # Vectors outran one event per word: close this chunk, size the next one from
                # the events per word seen so far (at most 12).
                cd.resize(n_cd, refcheck=False)
                cd_chunks.append(cd)
                events_before += n_cd
                left = end - pos
                per_word = min(12.0, max(1.0, events_before / max(pos, 1)))
                cd = np.empty(int(left * per_word * 1.25) + left + 64, dtype=CD_DTYPE)
                n_cd = 0
        cd.resize(n_cd, refcheck=False)
        if cd_chunks:
            cd_chunks.append(cd)
            cd = np.concatenate(cd_chunks)
        return cd, triggers[:n_trig].copy()


def readout_order(cd: npt.NDArray[np.void]) -> npt.NDArray[np.void]:
    """Return ``cd`` sorted as the sensor reads events out: by time, then row, polarity, x.

    The encoder keeps the order it is given; in this order, runs of neighbouring pixels in a
    row become vector words, as on the EVK4. The sort is stable.

    Args:
        cd: events with fields t, x, y, p.

    Returns:
        A sorted copy.
    """
    order = np.lexsort((cd["x"], cd["p"], cd["y"], cd["t"]))
    return cd[order]


class Evt3Encoder:
    """A streaming EVT 3.0 encoder that writes the words the way the EVK4 does.

    It writes a TIME_HIGH every ``time_high_period_us`` of sensor time, idle time included (and
    whenever the high part changes), a TIME_LOW whenever the time changes, an ADDR_Y after each
    TIME_LOW and whenever the row changes, one ADDR_X per single event, VECT_BASE_X + VECT_12 +
    VECT_12 + VECT_8 for a run of at least ``vector_min_events`` events of one time, row and
    polarity with rising x inside one 32-pixel aligned block (a following block reuses the base),
    an EXT_TRIGGER word per trigger edge (before CD events of the same time), and, with
    ``erc_counters``, OTHERS 0x014 and 0x016 words with two CONTINUED_12 words each (the event
    counts of the last 4096 µs) whenever the high part advances. The stream starts at sensor time
    0: when the first item is later than 2^24 µs, TIME_HIGH words step through the wraps first,
    so a decoder that starts with the stream unrolls the same absolute times.

    Items are written in the order given, so decoding returns exactly the input. Times may step
    back (a decoder counts it), but by at most 2^22 µs and never back across a 2^24 µs wrap.
    Call :meth:`encode` repeatedly to stream; the calls join into one stream.

    Args:
        time_high_period_us: TIME_HIGH re-send period of sensor time (EVK4: 16); 0 sends one
            only when the high part changes.
        vector_min_events: shortest run written as vector words; 0 writes no vectors.
        erc_counters: write the event-rate-controller counter words.
    """

    def __init__(
        self, *, time_high_period_us: int = 16, vector_min_events: int = 4, erc_counters: bool = False
    ) -> None:
        if time_high_period_us < 0 or vector_min_events < 0:
            msg = (
                f"time_high_period_us={time_high_period_us} and vector_min_events="
                f"{vector_min_events} must be >= 0"
            )
            raise Evt3Error(msg)
        self._params = np.zeros(_enc.P_SIZE, dtype=np.int64)
        self._params[_enc.P_TIME_HIGH_PERIOD_US] = time_high_period_us
        self._params[_enc.P_VECTOR_MIN_EVENTS] = vector_min_events
        self._params[_enc.P_ERC] = int(erc_counters)
        self._state = _enc.new_encoder_state()

    def encode(
        self, cd: npt.NDArray[np.void] | None = None, triggers: npt.NDArray[np.void] | None = None
    ) -> bytes:
        """Encode the next CD events and trigger edges; return the words written, as bytes.

        Args:
            cd: CD events with fields t (µs), x, y (< 2048), p (0/1), in stream order, all at
                or after the previous call's items (up to the allowed steps back).
            triggers: trigger edges with fields t (µs), value (0/1), id (< 16), in time order;
                merged with ``cd`` by time.

        Returns:
            The EVT 3.0 bytes (little-endian words).

        Raises:
            Evt3Error: a field is missing or out of range, or times the stream cannot carry.
        """
        cd_t, cd_x, cd_y, cd_p = _cd_columns(cd)
        trig_t, trig_value, trig_id = _trigger_columns(triggers)
        start_max = int(self._state[_enc.E_MAX_T_US]) if self._state[_enc.E_STARTED] else 0
        for name, times in (("cd", cd_t), ("trigger", trig_t)):
            bad = _enc.loop_order_violation(times, start_max)
            if bad >= 0:
                msg = (
                    f"{name} time {int(times[bad])} µs at index {bad}: negative, or more than 2^22 µs "
                    "(or across a 2^24 µs wrap) before an earlier item"
                )
                raise Evt3Error(msg)
        if trig_t.size > 1 and np.any(np.diff(trig_t) < 0):
            raise Evt3Error("trigger edges must be in time order")
        items = cd_t.size + trig_t.size
        if items == 0:
            return b""
        t_last = max(int(cd_t.max()) if cd_t.size else 0, int(trig_t.max()) if trig_t.size else 0)
        period = int(self._params[_enc.P_TIME_HIGH_PERIOD_US])
        t_first = min(int(cd_t.min()) if cd_t.size else t_last, int(trig_t.min()) if trig_t.size else t_last)
        span = t_last - (start_max if self._state[_enc.E_STARTED] else t_first)
        high_changes = span // 4096 + 2
        estimate = 3 * cd_t.size + 4 * trig_t.size + (span // period if period else 0) + 7 * high_changes
        estimate += (t_last >> 12) // 1024 + 64
        while True:
            out = np.empty(estimate, dtype=np.uint16)
            state = self._state.copy()
            n = _enc.encode_kernel(
                cd_t, cd_x, cd_y, cd_p, trig_t, trig_value, trig_id, out, state, self._params
            )
            if n >= 0:
                self._state = state
                return out[:n].tobytes()
            estimate *= 2


def _field(array: npt.NDArray[np.void], name: str, what: str) -> npt.NDArray[Any]:
    if array.dtype.names is None or name not in array.dtype.names:
        msg = f"{what} needs a field {name!r} (has {array.dtype.names})"
        raise Evt3Error(msg)
    return array[name]


def _cd_columns(
    cd: npt.NDArray[np.void] | None,
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.uint16], npt.NDArray[np.uint16], npt.NDArray[np.uint8]]:
    if cd is None:
        return (
            np.empty(0, np.int64),
            np.empty(0, np.uint16),
            np.empty(0, np.uint16),
            np.empty(0, np.uint8),
        )
    cd = np.asarray(cd).reshape(-1)
    t = np.ascontiguousarray(_field(cd, "t", "cd"), dtype=np.int64)
    x = _field(cd, "x", "cd")
    y = _field(cd, "y", "cd")
    p = _field(cd, "p", "cd")
    for name, values, limit in (("x", x, 2048), ("y", y, 2048), ("p", p, 2)):
        if values.size and (int(values.min()) < 0 or int(values.max()) >= limit):
            msg = (
                f"cd field {name} must lie in 0..{limit - 1} (EVT 3.0), "
                f"got {int(values.min())}..{int(values.max())}"
            )
            raise Evt3Error(msg)
    return (
        t,
        np.ascontiguousarray(x, dtype=np.uint16),
        np.ascontiguousarray(y, dtype=np.uint16),
        np.ascontiguousarray(p, dtype=np.uint8),
    )


def _trigger_columns(
    triggers: npt.NDArray[np.void] | None,
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.uint8], npt.NDArray[np.uint8]]:
    if triggers is None:
        return np.empty(0, np.int64), np.empty(0, np.uint8), np.empty(0, np.uint8)
    triggers = np.asarray(triggers).reshape(-1)
    t = np.ascontiguousarray(_field(triggers, "t", "triggers"), dtype=np.int64)
    value = _field(triggers, "value", "triggers")
    channel = (
        triggers["id"]
        if triggers.dtype.names is not None and "id" in triggers.dtype.names
        else np.zeros(t.size, np.uint8)
    )
    for name, values, limit in (("value", value, 2), ("id", channel, 16)):
        if values.size and (int(values.min()) < 0 or int(values.max()) >= limit):
            msg = (
                f"trigger field {name} must lie in 0..{limit - 1}, "
                f"got {int(values.min())}..{int(values.max())}"
            )
            raise Evt3Error(msg)
    return t, np.ascontiguousarray(value, dtype=np.uint8), np.ascontiguousarray(channel, dtype=np.uint8)


def encode_evt3(
    cd: npt.NDArray[np.void] | None = None,
    triggers: npt.NDArray[np.void] | None = None,
    *,
    time_high_period_us: int = 16,
    vector_min_events: int = 4,
    erc_counters: bool = False,
) -> bytes:
    """Encode CD events and trigger edges as one EVT 3.0 stream, as the EVK4 writes it.

    A one-call :class:`Evt3Encoder`; see there for the words written and the order rules.

    Args:
        cd: CD events with fields t (µs), x, y, p, in stream order (e.g. :func:`readout_order`).
        triggers: trigger edges with fields t (µs), value and optionally id (default 0), in time
            order.
        time_high_period_us: TIME_HIGH re-send period (EVK4: 16 µs); 0: only on change.
        vector_min_events: shortest row run written as vector words; 0: no vectors.
        erc_counters: write ERC counter words (OTHERS + CONTINUED_12) every 4096 µs.

    Returns:
        The EVT 3.0 bytes.

    Raises:
        Evt3Error: a field is missing or out of range, or times the stream cannot carry.
    """
    encoder = Evt3Encoder(
        time_high_period_us=time_high_period_us,
        vector_min_events=vector_min_events,
        erc_counters=erc_counters,
    )
    return encoder.encode(cd, triggers)
