# Flat numba state machines with positional arguments: the branch and argument counts are the point.
# ruff: noqa: PLR0912, PLR0915, PLR0917, PLR1714
"""The EVT 3.0 decoder kernels (numba), private to :mod:`enavi_sync.evt3`.

All kernels share one decoder state (an int64 array, indices ``S_*``) and one set of counters
(an int64 array, indices ``C_*``), so a stream can be decoded partly into arrays, partly into a
histogram and partly by the trigger scan, with the same result as one decoder.

Why the main loop looks the way it does (measured; a plain ``if``/``elif`` state machine runs at
half the speed): in real streams ADDR_Y, ADDR_X and TIME_LOW are almost every word (87 % in the
real recording, more at high rates), in no predictable order, so a branch on the type
mispredicts about once per word. Those three types therefore share one branch-free inner loop:
each such word writes an output slot unconditionally and advances the output count by "this was
an in-bounds ADDR_X" (0 or 1); y, the time and the counters update through bit masks (written as
masks, not ``a if c else b``, which numba lowers to branches). Word-type counts for the three
are packed into one 64-bit accumulator of 16-bit fields, flushed every 65535 words, so the
inner loop carries only seven values and keeps them all in registers. Everything else
(TIME_HIGH, vectors, triggers, OTHERS, CONTINUED, unknown codes) leaves the inner loop for one
rarely taken branch. Indexing goes through unsigned integers, which spares numba's
negative-index wraparound code. An output slot is 16 bytes, written as two 64-bit stores.

Output capacity: the caller guarantees ``capacity - n >= words left`` when a call starts; ADDR_X
keeps that invariant (one word, at most one event), and a vector word checks it before it writes
(it may write 12), stopping early with everything consistent when it would not hold. The caller
then grows the output and calls again from the returned position.
"""

from __future__ import annotations

import numba
import numpy as np
import numpy.typing as npt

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


_FIELD_Y = 0  # accumulator fields (16 bits each): ADDR_Y words,
_FIELD_X = 16  # ADDR_X words,
_FIELD_BACK = 32  # TIME_LOW words that stepped back,
_FIELD_TL = 48  # TIME_LOW words.
_BLOCK_WORDS = 65535  # words per accumulator flush (a field must not overflow)


@numba.njit(cache=True, nogil=True, inline="always")
def _flush(acc: int, counts: npt.NDArray[np.int64]) -> None:
    counts[0x0] += (acc >> _FIELD_Y) & 0xFFFF
    counts[0x2] += (acc >> _FIELD_X) & 0xFFFF
    counts[C_TIME_BACKWARDS] += (acc >> _FIELD_BACK) & 0xFFFF
    counts[0x6] += (acc >> _FIELD_TL) & 0xFFFF


@numba.njit(cache=True, nogil=True, inline="always")
def _popcount(mask: int) -> int:
    count = 0
    while mask:
        mask &= mask - 1
        count += 1
    return count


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


@numba.njit(cache=True, nogil=True)
def decode_arrays(
    words: npt.NDArray[np.uint16],
    pos: int,
    end: int,
    width: int,
    height: int,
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
    ``trig_out`` likewise: time, ``value | id << 8``. The caller guarantees
    ``len(out) / 2 - n_out >= end - pos``. Returns (position reached, CD rows, trigger rows);
    the position is short of ``end`` only when an output is full.
    """
    pos = _skip_to_time_high(words, pos, end, state, counts)
    capacity = out.shape[0] // 2
    trig_capacity = trig_out.shape[0] // 2
    t = int(state[S_T])
    tbase = int(state[S_TBASE])
    high = int(state[S_HIGH])
    y16 = int(state[S_Y]) << 16
    xlim = width if state[S_Y] < height else 0  # x must be below this: 0 when y is out of range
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
            while i < block_end:
                w = _word(words, i)
                ty = w >> 12
                if not (FAST_TYPES >> ty) & 1:
                    break
                payload = w & 0xFFF
                x = payload & 0x7FF
                out[_U(2 * n)] = t
                out[_U(2 * n + 1)] = x | y16 | ((payload >> 11) << 32)
                n += (ty == 0x2) & (x < xlim)
                new_t = tbase | payload
                acc += (1 << (ty << 3)) + (int((ty == 0x6) & (new_t < t)) << _FIELD_BACK)
                is_tl = -int(ty == 0x6)
                t = t ^ ((t ^ new_t) & is_tl)
                is_y = -int(ty == 0x0)
                y16 = y16 ^ ((y16 ^ (x << 16)) & is_y)
                xlim = xlim ^ ((xlim ^ (width & -int(x < height))) & is_y)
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
                row = y16 | (pol << 32)
                n_before = n
                if xlim != 0 and base_x + bits <= width:
                    for k in range(bits):
                        out[_U(2 * n)] = t
                        out[_U(2 * n + 1)] = row | (base_x + k)
                        n += (mask >> k) & 1
                else:
                    for k in range(bits):
                        if (mask >> k) & 1:
                            if xlim != 0 and base_x + k < width:
                                out[_U(2 * n)] = t
                                out[_U(2 * n + 1)] = row | (base_x + k)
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
    state[S_Y] = y16 >> 16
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

DROP = -(1 << 40)  # a pixel-table entry for "not in the histogram": any sum with it stays < 0


STAGE_CELLS = 4096  # histogram cells staged between two increment passes (fits L1)


@numba.njit(cache=True, nogil=True, inline="always")
def _add_staged(
    hist: npt.NDArray[np.uint16] | npt.NDArray[np.uint32],
    stage: npt.NDArray[np.int64],
    n: int,
    max_count: int,
) -> None:
    for k in range(n):
        cell = _U(stage[_U(k)])
        value = int(np.int64(hist[cell]))
        hist[cell] = value + int(value < max_count)


@numba.njit(cache=True, nogil=True)
def decode_histogram(
    words: npt.NDArray[np.uint16],
    pos: int,
    end: int,
    width: int,
    height: int,
    row_offset: npt.NDArray[np.int64],
    column_offset: npt.NDArray[np.int64],
    lut: npt.NDArray[np.int64] | None,
    on_offset: int,
    off_offset: int,
    hist: npt.NDArray[np.uint16] | npt.NDArray[np.uint32],
    max_count: int,
    stage: npt.NDArray[np.int64],
    limit_us: int,
    end_at_edge: int,
    trig_out: npt.NDArray[np.uint64],
    n_trig: int,
    state: npt.NDArray[np.int64],
    counts: npt.NDArray[np.int64],
) -> tuple[int, int, int, int, int]:
    """Decode ``words[pos:end]``, adding each in-bounds CD event to one cell of ``hist`` (flat).

    The cell of event (x, y, p) is ``row_offset[y] + column_offset[x]`` (separable tables of
    2048 entries, pre-multiplied by the histogram's strides) or, given a ``lut``,
    ``lut[row_offset[y] + x]`` (``row_offset[y] = y * width``), plus ``on_offset`` for ON and
    ``off_offset`` for OFF events. A negative cell (``DROP``) leaves the event out. Counts
    saturate at ``max_count``. (``lut=None`` compiles a separate, separable-only kernel.)

    The decode loop only writes each event's cell into ``stage`` (``STAGE_CELLS`` long),
    branch-free like :func:`decode_arrays`; a second tight loop adds the staged cells to the
    histogram whenever the stage fills and at the end. Incrementing inside the decode loop
    costs a branch or a read-modify-write per word; staged, it runs about twice as fast.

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
    xlim = width if y < height else 0
    base_x = int(state[S_BASE_X])
    pol = int(state[S_POL])
    channel_step = on_offset - off_offset
    counted = 0
    counted_vector = 0
    n = 0  # staged cells
    inside_x = 0
    x_words = int(counts[0x2])
    closing = -1
    status = STOP_END_OF_INPUT
    i = pos
    while i < end and status == STOP_END_OF_INPUT:
        block_start = i
        block_end = min(end, i + _BLOCK_WORDS)
        rare = 0
        acc = 0
        while i < block_end:
            if n >= stage_limit:
                _add_staged(hist, stage, n, max_count)
                counted += n
                n = 0
            # Each fast word stages at most one cell: bound the inner loop by the room left.
            inner_end = min(block_end, i + (stage_limit - n))
            while i < inner_end:
                w = _word(words, i)
                ty = w >> 12
                if not (FAST_TYPES >> ty) & 1:
                    break
                payload = w & 0xFFF
                new_t = tbase | payload
                is_tl = ty == 0x6
                if is_tl & (new_t > limit):
                    status = STOP_WINDOW_END
                    break
                x = payload & 0x7FF
                inside = (ty == 0x2) & (x < xlim)
                if lut is None:
                    cell = row_offset[_U(y)] + column_offset[_U(x)]
                else:
                    cell = lut[_U((row_offset[_U(y)] + x) & -int(inside))]
                cell += off_offset + (channel_step & -(payload >> 11))
                stage[_U(n)] = cell
                n += inside & (cell >= 0)
                # Field 0 counts in-bounds ADDR_X events here; ADDR_Y words are derived at flush.
                acc += ((1 << (ty << 3)) & ~1) + inside + (int(is_tl & (new_t < t)) << _FIELD_BACK)
                t = t ^ ((t ^ new_t) & -int(is_tl))
                mask_y = -int(ty == 0x0)
                y = y ^ ((y ^ x) & mask_y)
                xlim = xlim ^ ((xlim ^ (width & -int(x < height))) & mask_y)
                i += 1
            if status != STOP_END_OF_INPUT:
                break
            if i >= inner_end:
                continue
            w = _word(words, i)
            ty = w >> 12
            payload = w & 0xFFF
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
                channel = off_offset + (channel_step & -pol)
                n_before = n
                if xlim != 0 and base_x + bits <= width:
                    for k in range(bits):
                        x = base_x + k
                        if lut is None:
                            cell = row_offset[_U(y)] + column_offset[_U(x)]
                        else:
                            cell = lut[_U(row_offset[_U(y)] + x)]
                        stage[_U(n)] = cell + channel
                        n += ((mask >> k) & 1) & (cell >= 0)
                    counts[C_CD] += _popcount(mask)
                    counts[C_UNMAPPED] += _popcount(mask) - (n - n_before)
                else:
                    for k in range(bits):
                        if (mask >> k) & 1:
                            x = base_x + k
                            if xlim != 0 and x < width:
                                counts[C_CD] += 1
                                if lut is None:
                                    cell = row_offset[_U(y)] + column_offset[_U(x)]
                                else:
                                    cell = lut[_U(row_offset[_U(y)] + x)]
                                if cell >= 0:
                                    stage[_U(n)] = cell + channel
                                    n += 1
                                else:
                                    counts[C_UNMAPPED] += 1
                            else:
                                counts[C_OUT_OF_BOUNDS] += 1
                counted_vector += n - n_before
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
            rare += 1
            i += 1
        x_in_block = (acc >> _FIELD_X) & 0xFFFF
        tl_in_block = (acc >> _FIELD_TL) & 0xFFFF
        counts[0x0] += (i - block_start) - rare - x_in_block - tl_in_block
        counts[0x2] += x_in_block
        counts[0x6] += tl_in_block
        counts[C_TIME_BACKWARDS] += (acc >> _FIELD_BACK) & 0xFFFF
        inside_x += acc & 0xFFFF
    _add_staged(hist, stage, n, max_count)
    counted += n
    counts[C_CD] += inside_x
    counts[C_OUT_OF_BOUNDS] += (counts[0x2] - x_words) - inside_x
    counts[C_UNMAPPED] += inside_x - (counted - counted_vector)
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
    """
    pos = _skip_to_time_high(words, pos, end, state, counts)
    trig_capacity = trig_out.shape[0] // 2
    t = int(state[S_T])
    tbase = int(state[S_TBASE])
    high = int(state[S_HIGH])
    y = int(state[S_Y])
    xlim = width if y < height else 0
    base_x = int(state[S_BASE_X])
    full = False
    i = pos
    while i < end and not full:
        block_start = i
        block_end = min(end, i + _BLOCK_WORDS)
        rare = 0
        acc = 0
        while i < block_end:
            while i < block_end:
                w = _word(words, i)
                ty = w >> 12
                if not (FAST_TYPES >> ty) & 1:
                    break
                payload = w & 0xFFF
                x = payload & 0x7FF
                new_t = tbase | payload
                is_tl = ty == 0x6
                acc += (
                    ((1 << (ty << 3)) & ~1)
                    + ((ty == 0x2) & (x < xlim))
                    + (int(is_tl & (new_t < t)) << _FIELD_BACK)
                )
                t = t ^ ((t ^ new_t) & -int(is_tl))
                mask_y = -int(ty == 0x0)
                y = y ^ ((y ^ x) & mask_y)
                xlim = xlim ^ ((xlim ^ (width & -int(x < height))) & mask_y)
                i += 1
            if i >= block_end:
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
                for k in range(bits):
                    if (mask >> k) & 1:
                        if xlim != 0 and base_x + k < width:
                            counts[C_CD] += 1
                        else:
                            counts[C_OUT_OF_BOUNDS] += 1
                base_x += bits
            elif ty == 0x3:
                base_x = payload & 0x7FF
                state[S_POL] = payload >> 11
            elif ty == 0xA:
                if n_trig >= trig_capacity:
                    full = True
                    break
                counts[C_TRIGGERS] += 1
                trig_out[_U(2 * n_trig)] = t
                trig_out[_U(2 * n_trig + 1)] = (payload & 1) | (((payload >> 8) & 0xF) << 8)
                n_trig += 1
            counts[ty] += 1
            rare += 1
            i += 1
        x_in_block = (acc >> _FIELD_X) & 0xFFFF
        tl_in_block = (acc >> _FIELD_TL) & 0xFFFF
        inside = acc & 0xFFFF
        counts[0x0] += (i - block_start) - rare - x_in_block - tl_in_block
        counts[0x2] += x_in_block
        counts[0x6] += tl_in_block
        counts[C_TIME_BACKWARDS] += (acc >> _FIELD_BACK) & 0xFFFF
        counts[C_CD] += inside
        counts[C_OUT_OF_BOUNDS] += x_in_block - inside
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
