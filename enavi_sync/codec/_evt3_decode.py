# Flat numba state machines with positional arguments: the branch and argument counts are the point.
# ruff: noqa: PLR0912, PLR0915, PLR0917, PLR1714
"""The EVT 3.0 decoder kernels (numba), private to :mod:`enavi_sync.codec.evt3`.

All kernels share one decoder state (an int64 array, indices ``S_*``) and one set of counters
(an int64 array, indices ``C_*``), so a stream can be decoded partly into arrays, partly into a
histogram and partly by the trigger scan, with the same result as one decoder.

Why the main loops look the way they do (measured; a plain ``if``/``elif`` state machine runs at
half the speed): in real streams ADDR_Y, ADDR_X, TIME_LOW and re-sent TIME_HIGH words are almost
every word (99 % in the real recording: the EVK4 repeats TIME_HIGH every 16 µs, which is one
word in nine there), in no predictable order, so a branch on the type mispredicts about once
per word. Those words therefore share one branch-free inner loop, left only for a word of
another type (or a TIME_HIGH that changes the high part): each such word writes an output slot
unconditionally and advances the output count by "this was an in-bounds ADDR_X" (0 or 1); the
row, the time and the counters update through selects (the time as ``t if not TIME_LOW else
tbase | low``, one cycle on the time's dependency chain). A row's table entry is loaded at every
word, because LLVM turns a load under a condition into a mispredicted branch. Word-type counts
and time steps back are packed into one 64-bit accumulator of 10-bit fields, flushed every 1023
words, so the inner loop keeps all its values in registers. Everything else (vectors,
triggers, OTHERS, CONTINUED, unknown codes, a new TIME_HIGH) leaves the inner loop for one
rarely taken branch. Indexing goes through unsigned integers, which spares numba's
negative-index wraparound code, and compares whose results are added are unsigned, which
numba adds with a carry. An output slot is 16 bytes, written as two 64-bit stores.

Output capacity: the caller guarantees ``capacity - n >= words left`` when a call starts; ADDR_X
keeps that invariant (one word, at most one event), and a vector word checks it before it writes
(it may write 12), stopping early with everything consistent when it would not hold. The caller
then grows the output and calls again from the returned position.
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np
import numpy.typing as npt
from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic

# Decoder state indices.
S_STARTED = 0  # 1 once the first TIME_HIGH was seen
S_HIGH = 1  # last TIME_HIGH payload (12 bits)
S_TBASE = 2  # loops << 24 | high << 12
S_T = 3  # current time, µs
S_Y = 4  # current row
S_BASE_X = 5  # vector base x
S_POL = 6  # vector polarity
S_LIMIT = 7  # window limit found at a trigger edge (histogram path), or NO_LIMIT
S_SIZE = 8

NO_LIMIT = np.iinfo(np.int64).max

# Counter indices: 0..15 are words by type (after the first TIME_HIGH).
C_SKIPPED = 16  # words before the first TIME_HIGH
C_CD = 17  # CD events decoded in bounds (output, counted into a histogram, or scanned)
C_OUT_OF_BOUNDS = 18  # CD events outside width x height, dropped
C_TRIGGERS = 19  # trigger edges decoded
C_TIME_BACKWARDS = 20  # time words that set the time earlier than it was
C_LOOPS = 21  # 24-bit wraps of the time counter
C_UNMAPPED = 22  # in-bounds CD events a histogram's pixel map dropped (LUT entry -1)
C_SIZE = 23

TYPE_TIME_HIGH = 0x8
FAST_TYPES = (1 << 0x0) | (1 << 0x2) | (1 << 0x6)  # ADDR_Y, ADDR_X, TIME_LOW
LOOP_THRESHOLD = 2048  # OpenEB's rule: a loop when previous high >= new high + 2048


_U = np.uint64  # unsigned indices spare numba's negative-index wraparound code


def _trailing_zeros_typer(typing_context: Any, value: Any) -> Any:
    """Trailing zero bits of a uint64 (LLVM ``cttz``; the argument must not be 0)."""

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        return builder.cttz(args[0], ir.Constant(ir.IntType(1), 1))

    return types.uint64(types.uint64), codegen


_trailing_zeros: Any = intrinsic(_trailing_zeros_typer)


def _leading_zeros_typer(typing_context: Any, value: Any) -> Any:
    """Leading zero bits of a uint64 (LLVM ``ctlz``; the argument must not be 0)."""

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        return builder.ctlz(args[0], ir.Constant(ir.IntType(1), 1))

    return types.uint64(types.uint64), codegen


_leading_zeros: Any = intrinsic(_leading_zeros_typer)


def _bits_set_typer(typing_context: Any, value: Any) -> Any:
    """Set bits of a uint64 (LLVM ``ctpop``)."""

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        return builder.ctpop(args[0])

    return types.uint64(types.uint64), codegen


_bits_set: Any = intrinsic(_bits_set_typer)


_BITS_SET = np.array([bin(mask).count("1") for mask in range(1 << 12)], dtype=np.uint8)  # of a vector mask


@numba.njit(cache=True, nogil=True, inline="always")
def _word(words: npt.NDArray[np.uint16], i: int) -> int:
    """Word ``i`` as int64 (numba keeps ``int(uint16)`` unsigned, which turns arithmetic slow)."""
    return int(np.int64(words[_U(i)]))


def new_state() -> npt.NDArray[np.int64]:
    """Return the state of a decoder that has seen nothing."""
    state = np.zeros(S_SIZE, dtype=np.int64)
    state[S_LIMIT] = NO_LIMIT
    return state


@numba.njit(cache=True, nogil=True, inline="always")
def _skip_to_time_high(
    words: npt.NDArray[np.uint16],
    pos: int,
    end: int,
    state: npt.NDArray[np.int64],
    counts: npt.NDArray[np.int64],
) -> int:
    """Skip words before the stream's first TIME_HIGH; consume that TIME_HIGH. Returns the position."""
    if state[S_STARTED] != 0:
        return pos
    while pos < end:
        w = _word(words, pos)
        pos += 1
        if (w >> 12) == TYPE_TIME_HIGH:
            high = w & 0xFFF
            state[S_STARTED] = 1
            state[S_HIGH] = high
            state[S_TBASE] = high << 12
            state[S_T] = high << 12
            counts[TYPE_TIME_HIGH] += 1
            return pos
        counts[C_SKIPPED] += 1
    return pos


# Word counts of the inner loops, packed into one int64 of 12-bit fields at type * _FIELD_BITS:
# ADDR_Y (type 0), ADDR_X (2), TIME_LOW (6), re-sent TIME_HIGH (8), and time steps back.
_FIELD_BITS = 5
_FIELD_Y = 0x0 * _FIELD_BITS
_FIELD_X = 0x2 * _FIELD_BITS
_FIELD_BACK = 0x4 * _FIELD_BITS  # time words that stepped back (type 4 words are not counted here)
_FIELD_TL = 0x6 * _FIELD_BITS
_FIELD_TH = 0x8 * _FIELD_BITS
_FIELD_MASK = (1 << _FIELD_BITS * 2) - 1
_BLOCK_WORDS = _FIELD_MASK  # words per accumulator flush (a field must not overflow)


@numba.njit(cache=True, nogil=True, inline="always")
def _flush(acc: int, counts: npt.NDArray[np.int64]) -> None:
    counts[0x0] += (acc >> _FIELD_Y) & _FIELD_MASK
    counts[0x2] += (acc >> _FIELD_X) & _FIELD_MASK
    counts[0x6] += (acc >> _FIELD_TL) & _FIELD_MASK
    counts[C_TIME_BACKWARDS] += (acc >> _FIELD_BACK) & _FIELD_MASK
    counts[TYPE_TIME_HIGH] += (acc >> _FIELD_TH) & _FIELD_MASK


@numba.njit(cache=True, nogil=True, inline="always")
def _time_high_value(payload: int, high: int, tbase: int, t: int) -> tuple[int, int, bool]:
    """What a TIME_HIGH word would do: (new tbase, new time, whether it is a loop)."""
    loops_part = tbase & ~0xFFFFFF
    loop = high >= payload + LOOP_THRESHOLD
    if loop:
        loops_part += 1 << 24
    new_tbase = loops_part | (payload << 12)
    new_t = new_tbase if payload != high else new_tbase | (t & 0xFFF)
    return new_tbase, new_t, loop


ROW_X_LIMIT_SHIFT = 40  # row table entries: y << 16 | x limit << ROW_X_LIMIT_SHIFT


def row_table(width: int, height: int) -> npt.NDArray[np.int64]:
    """The row table of :func:`decode_arrays`, one entry for every 11-bit y.

    An entry holds ``y << 16`` (the row's place in an output record) and, from bit
    ``ROW_X_LIMIT_SHIFT`` up, the row's x limit: ``width``, or 0 for a row outside the sensor.
    """
    y = np.arange(2048, dtype=np.int64)
    return (y << 16) | (np.where(y < height, width, 0).astype(np.int64) << ROW_X_LIMIT_SHIFT)


@numba.njit(cache=True, nogil=True)
def decode_arrays(
    words: npt.NDArray[np.uint16],
    pos: int,
    end: int,
    width: int,
    rows: npt.NDArray[np.int64],
    out: npt.NDArray[np.uint64],
    n_out: int,
    trig_out: npt.NDArray[np.uint64],
    n_trig: int,
    state: npt.NDArray[np.int64],
    counts: npt.NDArray[np.int64],
) -> tuple[int, int, int]:
    """Decode ``words[pos:end]`` into CD rows from ``n_out`` and trigger rows from ``n_trig``.

    ``out`` is the flat uint64 view of the CD records: row i is ``out[2i]`` = time and
    ``out[2i+1]`` = ``x | y << 16 | p << 32`` (the memory of an aligned (t, x, y, p) record).
    ``trig_out`` likewise: time, ``value | id << 8``. ``rows`` is :func:`row_table` of the
    sensor size. The caller guarantees ``len(out) / 2 - n_out >= end - pos``. Returns
    (position reached, CD rows, trigger rows); the position is short of ``end`` only when an
    output is full.
    """
    pos = _skip_to_time_high(words, pos, end, state, counts)
    capacity = out.shape[0] // 2
    trig_capacity = trig_out.shape[0] // 2
    t = int(state[S_T])
    tbase = int(state[S_TBASE])
    high = int(state[S_HIGH])
    y = int(state[S_Y])
    base_x = int(state[S_BASE_X])
    pol = int(state[S_POL])
    n = n_out
    n_vector = 0
    x_words = int(counts[0x2])
    i = pos
    full = False
    while i < end and not full:
        block_end = min(end, i + _BLOCK_WORDS)
        acc = 0
        while i < block_end:
            resent_high = (TYPE_TIME_HIGH << 12) | high
            while i < block_end:
                w = _word(words, i)
                ty = w >> 12
                if not (((FAST_TYPES >> ty) & 1) | (w == resent_high)):
                    break
                # The row's table entry, read at every word: a load only at ADDR_Y words would
                # compile to a branch, mispredicted at about every ADDR_Y.
                y = y if ty != 0x0 else w & 0x7FF
                row = int(rows[_U(y)])
                out[_U(2 * n)] = t
                out[_U(2 * n + 1)] = (w & 0x7FF) | ((w & 0x800) << 21) | (row & 0xFFFFFFFF)
                # (Unsigned compares: numba adds them with a carry, no flag-to-register steps.)
                n += int(_U((w ^ 0x2000) & 0xF7FF) < _U(row >> ROW_X_LIMIT_SHIFT))
                new_t = t if ty != 0x6 else tbase | (w & 0xFFF)  # a select: one cycle on t's chain
                acc += (1 << (ty * _FIELD_BITS)) + (int(_U(new_t) < _U(t)) << _FIELD_BACK)
                t = new_t
                i += 1
            if i >= block_end:
                break
            w = _word(words, i)
            ty = w >> 12
            payload = w & 0xFFF
            if ty == TYPE_TIME_HIGH:
                tbase, new_t, loop = _time_high_value(payload, high, tbase, t)
                counts[TYPE_TIME_HIGH] += 1
                counts[C_LOOPS] += loop
                counts[C_TIME_BACKWARDS] += new_t < t
                t = new_t
                high = payload
            elif ty == 0x4 or ty == 0x5:
                if capacity - n - 12 < end - i - 1:
                    full = True  # this word's events might not fit; the caller grows the output
                    break
                counts[ty] += 1
                bits = 12 if ty == 0x4 else 8
                mask = payload if ty == 0x4 else payload & 0xFF
                row = int(rows[_U(y)])
                record = (row & 0xFFFFFFFF) | (pol << 32)
                n_before = n
                y_inside = (row >> ROW_X_LIMIT_SHIFT) != 0
                if y_inside and base_x + bits <= width:
                    for k in range(bits):
                        out[_U(2 * n)] = t
                        out[_U(2 * n + 1)] = record | (base_x + k)
                        n += (mask >> k) & 1
                else:
                    for k in range(bits):
                        if (mask >> k) & 1:
                            if y_inside and base_x + k < width:
                                out[_U(2 * n)] = t
                                out[_U(2 * n + 1)] = record | (base_x + k)
                                n += 1
                            else:
                                counts[C_OUT_OF_BOUNDS] += 1
                n_vector += n - n_before
                base_x += bits
            elif ty == 0x3:
                counts[ty] += 1
                base_x = payload & 0x7FF
                pol = payload >> 11
            elif ty == 0xA:
                if n_trig >= trig_capacity:
                    full = True  # the caller grows the trigger output
                    break
                counts[ty] += 1
                counts[C_TRIGGERS] += 1
                trig_out[_U(2 * n_trig)] = t
                trig_out[_U(2 * n_trig + 1)] = (payload & 1) | (((payload >> 8) & 0xF) << 8)
                n_trig += 1
            else:
                counts[ty] += 1
            i += 1
        _flush(acc, counts)
    counts[C_CD] += n - n_out
    counts[C_OUT_OF_BOUNDS] += (counts[0x2] - x_words) - (n - n_out - n_vector)
    state[S_T] = t
    state[S_TBASE] = tbase
    state[S_HIGH] = high
    state[S_Y] = y
    state[S_BASE_X] = base_x
    state[S_POL] = pol
    return i, n, n_trig


# Histogram kernel results (status).
STOP_END_OF_INPUT = 0  # every word given was consumed; the window goes on
STOP_WINDOW_END = 1  # stopped before the first word past the window's end
STOP_TRIGGERS_FULL = 2  # the trigger output is full; grow it and call again

EDGE_NONE = -1  # end_at_edge modes: no edge ends the window,
EDGE_FALLING = 0  # a falling edge,
EDGE_RISING = 1  # a rising edge,
EDGE_ANY = 2  # any edge.

# Pixel-table entries (int32) for events the histogram does not take. Valid cells are below
# 2^24 (2048 x 2048 x 2), so a sum of two entries classifies: >= 0 counted, below
# OUT_OF_BOUNDS_BELOW outside the sensor, otherwise dropped by the map.
OUT_OF_BOUNDS = -(1 << 30)
UNMAPPED = -(1 << 26)
OUT_OF_BOUNDS_BELOW = -(1 << 28)


STAGE_CELLS = 4096  # histogram cells staged between two increment passes (fits L1)


@numba.njit(cache=True, nogil=True, inline="always")
def _add_staged(
    hist: npt.NDArray[np.uint16] | npt.NDArray[np.uint32],
    stage: npt.NDArray[np.int32],
    n: int,
    max_count: int,
    counts: npt.NDArray[np.int64],
) -> int:
    """Add the staged cells to the histogram; count the others. Returns the cells added."""
    added = 0
    out_of_bounds = 0
    for k in range(n):
        cell = int(stage[_U(k)])
        if cell >= 0:
            value = int(np.int64(hist[_U(cell)]))
            hist[_U(cell)] = value + int(value < max_count)
            added += 1
        elif cell < OUT_OF_BOUNDS_BELOW:
            out_of_bounds += 1
    counts[C_CD] += n - out_of_bounds
    counts[C_OUT_OF_BOUNDS] += out_of_bounds
    counts[C_UNMAPPED] += n - out_of_bounds - added
    return added


@numba.njit(cache=True, nogil=True)
def decode_histogram(
    words: npt.NDArray[np.uint16],
    pos: int,
    end: int,
    row_offset: npt.NDArray[np.int32],
    payload_offset: npt.NDArray[np.int32],
    lut: npt.NDArray[np.int32] | None,
    hist: npt.NDArray[np.uint16] | npt.NDArray[np.uint32],
    max_count: int,
    stage: npt.NDArray[np.int32],
    limit_us: int,
    end_at_edge: int,
    trig_out: npt.NDArray[np.uint64],
    n_trig: int,
    state: npt.NDArray[np.int64],
    counts: npt.NDArray[np.int64],
) -> tuple[int, int, int, int, int]:
    """Decode ``words[pos:end]``, adding each in-bounds CD event to one cell of ``hist`` (flat).

    The cell of an event at row y with ADDR_X-style payload ``x | p << 11`` is
    ``row_offset[y] + payload_offset[x | p << 11]`` (separable tables with the histogram's
    strides and channel offsets folded in) or, given a ``lut``, ``lut[row_offset[y] + x] +
    payload_offset[...]`` (a table of 2048 columns per sensor row plus one more row, and
    ``payload_offset`` holding only the channel offsets). The tables also carry the sensor
    bounds: entries for x >= width or y >= height are ``OUT_OF_BOUNDS`` and entries the map
    drops are ``UNMAPPED``, both negative (any sum with them stays negative, and a sum with an
    ``OUT_OF_BOUNDS`` part stays below ``OUT_OF_BOUNDS_BELOW``). Counts saturate at
    ``max_count``. ``lut=None`` compiles a separate, separable-only kernel.

    The decode loop writes the cell of every ADDR_X event, whatever it is, into ``stage``
    (``STAGE_CELLS`` long, int32), branch-free like :func:`decode_arrays` but lighter: no
    bounds test (the tables carry it), and the end-of-window test folded into the loop's one
    exit test. A second tight loop adds the staged cells when the stage fills and at the end,
    and counts the out-of-bounds and unmapped ones. Incrementing inside the decode loop costs a
    branch or a read-modify-write per word; staged, the fused path runs about twice as fast.

    Decoding stops before the first word that would set the time beyond ``limit_us``; nothing
    is consumed when the time is beyond it already. A trigger edge matching ``end_at_edge``
    lowers the limit to its own time (kept in ``state[S_LIMIT]`` until the window ends), so the
    window ends after it and the events of its microsecond.

    Returns (position reached, events counted, trigger rows, status ``STOP_*``, index of the
    trigger row that ended the window or -1).
    """
    pos = _skip_to_time_high(words, pos, end, state, counts)
    limit = min(limit_us, int(state[S_LIMIT]))
    if state[S_T] > limit:
        state[S_LIMIT] = NO_LIMIT
        return pos, 0, n_trig, STOP_WINDOW_END, -1
    trig_capacity = trig_out.shape[0] // 2
    stage_limit = stage.shape[0] - 12  # room for one more vector word
    t = int(state[S_T])
    tbase = int(state[S_TBASE])
    high = int(state[S_HIGH])
    y = int(state[S_Y])
    base_x = int(state[S_BASE_X])
    pol = int(state[S_POL])
    counted = 0
    n = 0  # staged cells
    closing = -1
    status = STOP_END_OF_INPUT
    i = pos
    while i < end and status == STOP_END_OF_INPUT:
        block_end = min(end, i + _BLOCK_WORDS)
        acc = 0
        while i < block_end:
            if n >= stage_limit:
                counted += _add_staged(hist, stage, n, max_count, counts)
                n = 0
            # Each fast word stages at most one cell: bound the inner loop by the room left.
            inner_end = min(block_end, i + (stage_limit - n))
            resent_high = (TYPE_TIME_HIGH << 12) | high
            while i < inner_end:
                w = _word(words, i)
                ty = w >> 12
                # One branch for both exits (a word of another type, a TIME_LOW past the end):
                # as a mask and a single test, so that the time is not taken on a branch.
                new_t = t if ty != 0x6 else tbase | (w & 0xFFF)
                if not ((((FAST_TYPES >> ty) & 1) | (w == resent_high)) & (new_t <= limit)):
                    break
                y = y if ty != 0x0 else w & 0x7FF  # the row's offset is read at every word:
                row = int(row_offset[_U(y)])  # a load at ADDR_Y words only would be a branch
                if lut is None:
                    stage[_U(n)] = row + int(payload_offset[_U(w & 0xFFF)])
                else:
                    stage[_U(n)] = int(lut[_U(row + (w & 0x7FF))]) + int(payload_offset[_U(w & 0xFFF)])
                n += ty == 0x2
                acc += (1 << (ty * _FIELD_BITS)) + (int(_U(new_t) < _U(t)) << _FIELD_BACK)
                t = new_t
                i += 1
            if i >= inner_end:
                continue
            w = _word(words, i)
            ty = w >> 12
            payload = w & 0xFFF
            if ty == 0x6:
                status = STOP_WINDOW_END
                break
            if ty == TYPE_TIME_HIGH:
                new_tbase, new_t, loop = _time_high_value(payload, high, tbase, t)
                if new_t > limit:
                    status = STOP_WINDOW_END
                    break
                counts[C_LOOPS] += loop
                counts[C_TIME_BACKWARDS] += new_t < t
                tbase = new_tbase
                t = new_t
                high = payload
            elif ty == 0x4 or ty == 0x5:
                bits = 12 if ty == 0x4 else 8
                mask = payload if ty == 0x4 else payload & 0xFF
                polarity_bit = pol << 11
                row = int(row_offset[_U(y)])
                if base_x + bits <= 2048:
                    for k in range(bits):
                        x = base_x + k
                        if lut is None:
                            stage[_U(n)] = row + int(payload_offset[_U(x | polarity_bit)])
                        else:
                            stage[_U(n)] = int(lut[_U(row + x)]) + int(payload_offset[_U(x | polarity_bit)])
                        n += (mask >> k) & 1
                else:  # a base pushed past 11 bits: every such x is outside any sensor
                    for k in range(bits):
                        if (mask >> k) & 1:
                            x = base_x + k
                            if x < 2048:
                                if lut is None:
                                    stage[_U(n)] = row + int(payload_offset[_U(x | polarity_bit)])
                                else:
                                    stage[_U(n)] = int(lut[_U(row + x)]) + int(
                                        payload_offset[_U(x | polarity_bit)]
                                    )
                                n += 1
                            else:
                                counts[C_OUT_OF_BOUNDS] += 1
                base_x += bits
            elif ty == 0x3:
                base_x = payload & 0x7FF
                pol = payload >> 11
            elif ty == 0xA:
                if n_trig >= trig_capacity:
                    status = STOP_TRIGGERS_FULL
                    break
                value_bit = payload & 1
                counts[C_TRIGGERS] += 1
                trig_out[_U(2 * n_trig)] = t
                trig_out[_U(2 * n_trig + 1)] = value_bit | (((payload >> 8) & 0xF) << 8)
                if end_at_edge == EDGE_ANY or end_at_edge == value_bit:  # noqa: SIM109
                    limit = min(limit, t)
                    if closing < 0:
                        closing = n_trig
                    state[S_LIMIT] = limit
                n_trig += 1
            counts[ty] += 1
            i += 1
        _flush(acc, counts)
    counted += _add_staged(hist, stage, n, max_count, counts)
    if status == STOP_WINDOW_END:
        state[S_LIMIT] = NO_LIMIT
    state[S_T] = t
    state[S_TBASE] = tbase
    state[S_HIGH] = high
    state[S_Y] = y
    state[S_BASE_X] = base_x
    state[S_POL] = pol
    return i, counted, n_trig, status, closing


@numba.njit(cache=True, nogil=True)
def _count_run(
    words: npt.NDArray[np.uint16],
    start: int,
    stop: int,
    width: int,
    height: int,
    y: int,
    counts: npt.NDArray[np.int64],
) -> int:
    """Count the words and CD events of a run of fast words (see :func:`scan_triggers`).

    The run holds only ADDR_Y, ADDR_X, TIME_LOW and re-sent TIME_HIGH words and starts at row
    ``y``; returns the row after it.

    One loop with no state from word to word (LLVM vectorizes it) counts the words by type,
    the ADDR_X words with x in bounds and the ADDR_Y words with y in bounds. When every row of
    the run is in bounds, the first is the in-bounds CD count; otherwise a second loop follows
    the rows.
    """
    y_words = 0
    x_words = 0
    low_words = 0
    x_inside = 0
    y_inside = 0
    for k in range(start, stop):
        w = _word(words, k)
        ty = w >> 12
        y_words += ty == 0x0
        x_words += ty == 0x2
        low_words += ty == 0x6
        x_inside += ((w ^ 0x2000) & 0xF7FF) < width
        y_inside += (w & 0xF7FF) < height
    counts[0x0] += y_words
    counts[0x2] += x_words
    counts[0x6] += low_words
    counts[TYPE_TIME_HIGH] += (stop - start) - y_words - x_words - low_words
    if y_inside == y_words and y < height:
        inside = x_inside
        if y_words:
            k = stop - 1
            while (_word(words, k) >> 12) != 0x0:
                k -= 1
            y = _word(words, k) & 0x7FF
    else:
        inside = 0
        for k in range(start, stop):
            w = _word(words, k)
            ty = w >> 12
            if ty == 0x0:
                y = w & 0x7FF
            elif ty == 0x2 and (w & 0x7FF) < width and y < height:
                inside += 1
    counts[C_CD] += inside
    counts[C_OUT_OF_BOUNDS] += x_words - inside
    return y


@numba.njit(cache=True, nogil=True)
def _scan_sequential(
    words: npt.NDArray[np.uint16],
    pos: int,
    end: int,
    width: int,
    height: int,
    trig_out: npt.NDArray[np.uint64],
    n_trig: int,
    state: npt.NDArray[np.int64],
    counts: npt.NDArray[np.int64],
) -> tuple[int, int]:
    """:func:`scan_triggers` word by word, for blocks its masks do not cover.

    Those are blocks whose rows leave the sensor or whose trigger edges might not fit.

    The loop that follows the time looks at nothing else: it runs over ADDR_Y, ADDR_X,
    TIME_LOW and re-sent TIME_HIGH words carrying only the time, and leaves the counting of
    each such run to :func:`_count_run`.
    """
    pos = _skip_to_time_high(words, pos, end, state, counts)
    trig_capacity = trig_out.shape[0] // 2
    t = int(state[S_T])
    tbase = int(state[S_TBASE])
    high = int(state[S_HIGH])
    y = int(state[S_Y])
    base_x = int(state[S_BASE_X])
    i = pos
    while i < end:
        run_start = i
        resent_high = (TYPE_TIME_HIGH << 12) | high
        back = 0
        while i < end:
            w = _word(words, i)
            ty = w >> 12
            if not (((FAST_TYPES >> ty) & 1) | (w == resent_high)):
                break
            new_t = t if ty != 0x6 else tbase | (w & 0xFFF)
            back += int(_U(new_t) < _U(t))
            t = new_t
            i += 1
        counts[C_TIME_BACKWARDS] += back
        if i > run_start:
            y = _count_run(words, run_start, i, width, height, y, counts)
        if i >= end:
            break
        w = _word(words, i)
        ty = w >> 12
        payload = w & 0xFFF
        if ty == TYPE_TIME_HIGH:
            new_tbase, new_t, loop = _time_high_value(payload, high, tbase, t)
            counts[C_LOOPS] += loop
            counts[C_TIME_BACKWARDS] += new_t < t
            tbase = new_tbase
            t = new_t
            high = payload
        elif ty == 0x4 or ty == 0x5:
            bits = 12 if ty == 0x4 else 8
            mask = payload if ty == 0x4 else payload & 0xFF
            columns_inside = min(bits, max(0, width - base_x)) if y < height else 0
            inside = int(_BITS_SET[_U(mask & ((1 << columns_inside) - 1))])
            counts[C_CD] += inside
            counts[C_OUT_OF_BOUNDS] += int(_BITS_SET[_U(mask)]) - inside
            base_x += bits
        elif ty == 0x3:
            base_x = payload & 0x7FF
            state[S_POL] = payload >> 11
        elif ty == 0xA:
            if n_trig >= trig_capacity:
                break
            counts[C_TRIGGERS] += 1
            trig_out[_U(2 * n_trig)] = t
            trig_out[_U(2 * n_trig + 1)] = (payload & 1) | (((payload >> 8) & 0xF) << 8)
            n_trig += 1
        counts[ty] += 1
        i += 1
    state[S_T] = t
    state[S_TBASE] = tbase
    state[S_HIGH] = high
    state[S_Y] = y
    state[S_BASE_X] = base_x
    return i, n_trig


SCAN_BLOCK_WORDS = 64  # words per block of the trigger scan: one bit each in a 64-bit mask


@numba.njit(cache=True, nogil=True)
def scan_triggers(
    words: npt.NDArray[np.uint16],
    pos: int,
    end: int,
    width: int,
    height: int,
    trig_out: npt.NDArray[np.uint64],
    n_trig: int,
    state: npt.NDArray[np.int64],
    counts: npt.NDArray[np.int64],
) -> tuple[int, int]:
    """Track time and pixel state through ``words[pos:end]``; output only trigger rows.

    CD events are counted (in bounds or not) but not output. Returns (position reached, trigger
    rows); the position is short of ``end`` only when the trigger output is full.

    Block by block (``SCAN_BLOCK_WORDS``): one loop with no state from word to word (LLVM
    vectorizes it) sets a bit per word in masks by kind: ADDR_Y, ADDR_X (and those with x in
    bounds), TIME_LOW, TIME_HIGH, the re-sent TIME_HIGH word, ADDR_Y with y outside. A block
    ends after its first TIME_HIGH that changes the high part (the words after it are sorted
    again with the new re-sent word). The word counts and the in-bounds CD count are then
    population counts, and only the TIME_LOW words (for the time and its steps back) and the
    rare other words (vectors, triggers, a new TIME_HIGH, ...) are visited one by one, through
    their mask bits. A block with a row outside the sensor, or with more words that might be
    trigger edges than the output has room for, goes through :func:`_scan_sequential`.
    """
    pos = _skip_to_time_high(words, pos, end, state, counts)
    trig_capacity = trig_out.shape[0] // 2
    t = int(state[S_T])
    tbase = int(state[S_TBASE])
    high = int(state[S_HIGH])
    y = int(state[S_Y])
    base_x = int(state[S_BASE_X])
    i = pos
    while i < end:
        n = min(SCAN_BLOCK_WORDS, end - i)
        resent_high = (TYPE_TIME_HIGH << 12) | high
        m_y = m_x = m_x_in = m_low = m_high = m_resent = m_y_out = _U(0)
        for k in range(n):
            w = _word(words, i + k)
            ty = w >> 12
            bit = _U(1) << _U(k)
            m_y |= bit & -_U(ty == 0x0)
            m_x |= bit & -_U(ty == 0x2)
            m_x_in |= bit & -_U(((w ^ 0x2000) & 0xF7FF) < width)
            m_low |= bit & -_U(ty == 0x6)
            m_high |= bit & -_U(ty == TYPE_TIME_HIGH)
            m_resent |= bit & -_U(w == resent_high)
            m_y_out |= bit & -_U((ty == 0x0) & ((w & 0x7FF) >= height))
        block = _U(-1) if n == SCAN_BLOCK_WORDS else (_U(1) << _U(n)) - _U(1)
        new_high = m_high & ~m_resent
        if new_high:
            n = int(_trailing_zeros(new_high)) + 1
            block = _U(-1) if n == SCAN_BLOCK_WORDS else (_U(1) << _U(n)) - _U(1)
        m_slow = block & ~(m_y | m_x | m_low | m_resent)
        if (m_y_out & block) or y >= height or n_trig + int(_bits_set(m_slow)) > trig_capacity:
            state[S_T] = t
            state[S_TBASE] = tbase
            state[S_HIGH] = high
            state[S_Y] = y
            state[S_BASE_X] = base_x
            done, n_trig = _scan_sequential(words, i, i + n, width, height, trig_out, n_trig, state, counts)
            t = int(state[S_T])
            tbase = int(state[S_TBASE])
            high = int(state[S_HIGH])
            y = int(state[S_Y])
            base_x = int(state[S_BASE_X])
            if done < i + n:
                return done, n_trig
            i = done
            continue
        m_y &= block
        m_x &= block
        m_low &= block
        y_words = int(_bits_set(m_y))
        x_words = int(_bits_set(m_x))
        low_words = int(_bits_set(m_low))
        inside = int(_bits_set(m_x_in & m_x))
        counts[0x0] += y_words
        counts[0x2] += x_words
        counts[0x6] += low_words
        counts[TYPE_TIME_HIGH] += int(_bits_set(m_resent & block))
        counts[C_CD] += inside
        counts[C_OUT_OF_BOUNDS] += x_words - inside
        if m_y:
            y = _word(words, i + 63 - int(_leading_zeros(m_y))) & 0x7FF
        # The TIME_LOW and other words in stream order.
        visit = m_low | m_slow
        back = 0
        while visit:
            k = int(_trailing_zeros(visit))
            visit &= visit - _U(1)
            w = _word(words, i + k)
            if w >> 12 == 0x6:
                new_t = tbase | (w & 0xFFF)
                back += new_t < t
                t = new_t
                continue
            ty = w >> 12
            payload = w & 0xFFF
            if ty == TYPE_TIME_HIGH:
                new_tbase, new_t, loop = _time_high_value(payload, high, tbase, t)
                counts[C_LOOPS] += loop
                back += new_t < t
                tbase = new_tbase
                t = new_t
                high = payload
            elif ty == 0x4 or ty == 0x5:
                bits = 12 if ty == 0x4 else 8
                mask = payload if ty == 0x4 else payload & 0xFF
                in_row = int(_BITS_SET[_U(mask & ((1 << min(bits, max(0, width - base_x))) - 1))])
                counts[C_CD] += in_row
                counts[C_OUT_OF_BOUNDS] += int(_BITS_SET[_U(mask)]) - in_row
                base_x += bits
            elif ty == 0x3:
                base_x = payload & 0x7FF
                state[S_POL] = payload >> 11
            elif ty == 0xA:
                counts[C_TRIGGERS] += 1
                trig_out[_U(2 * n_trig)] = t
                trig_out[_U(2 * n_trig + 1)] = (payload & 1) | (((payload >> 8) & 0xF) << 8)
                n_trig += 1
            counts[ty] += 1
        counts[C_TIME_BACKWARDS] += back
        i += n
    state[S_T] = t
    state[S_TBASE] = tbase
    state[S_HIGH] = high
    state[S_Y] = y
    state[S_BASE_X] = base_x
    return i, n_trig


@numba.njit(cache=True, nogil=True)
def time_cuts(
    words: npt.NDArray[np.uint16],
    pos: int,
    end: int,
    period_us: int,
    cuts: npt.NDArray[np.int64],
    cut_times: npt.NDArray[np.int64],
    state: npt.NDArray[np.int64],
) -> tuple[int, int]:
    """Find where the sensor time first reaches each multiple of ``period_us`` (packet cuts).

    Tracks only the time (TIME_HIGH, TIME_LOW; the decoder's rules). For each crossing, writes
    the index of the word whose time reached the boundary to ``cuts`` and that time to
    ``cut_times``. ``state[S_LIMIT]`` holds the next boundary (NO_LIMIT = not set yet: the first
    boundary follows the first TIME_HIGH). Returns (position reached, cuts written); the
    position is short of ``end`` only when ``cuts`` is full.
    """
    n = 0
    capacity = cuts.shape[0]
    started = state[S_STARTED] != 0
    t = int(state[S_T])
    tbase = int(state[S_TBASE])
    high = int(state[S_HIGH])
    boundary = int(state[S_LIMIT])
    i = pos
    while i < end and n < capacity:
        w = _word(words, i)
        ty = w >> 12
        payload = w & 0xFFF
        if not started:
            if ty == TYPE_TIME_HIGH:
                started = True
                high = payload
                tbase = payload << 12
                t = tbase
                boundary = (t // period_us + 1) * period_us
        elif ty == 0x6:
            t = tbase | payload
        elif ty == TYPE_TIME_HIGH:
            tbase, t, _ = _time_high_value(payload, high, tbase, t)
            high = payload
        if started and t >= boundary:
            cuts[_U(n)] = i
            cut_times[_U(n)] = t
            n += 1
            boundary = (t // period_us + 1) * period_us
        i += 1
    state[S_STARTED] = started
    state[S_T] = t
    state[S_TBASE] = tbase
    state[S_HIGH] = high
    state[S_LIMIT] = boundary
    return i, n
