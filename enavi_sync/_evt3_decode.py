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
        w = int(words[pos])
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
_U = np.uint64


@numba.njit(cache=True, nogil=True, inline="always")
def _flush(acc: int, counts: npt.NDArray[np.int64]) -> None:
    counts[0x0] += (acc >> _FIELD_Y) & 0xFFFF
    counts[0x2] += (acc >> _FIELD_X) & 0xFFFF
    counts[C_TIME_BACKWARDS] += (acc >> _FIELD_BACK) & 0xFFFF
    counts[0x6] += (acc >> _FIELD_TL) & 0xFFFF


@numba.njit(cache=True, nogil=True, inline="always")
def _time_high(payload: int, high: int, tbase: int, t: int, counts: npt.NDArray[np.int64]) -> tuple[int, int]:
    """Apply a TIME_HIGH word: returns (new tbase, new time)."""
    counts[TYPE_TIME_HIGH] += 1
    loops_part = tbase & ~0xFFFFFF
    if high >= payload + LOOP_THRESHOLD:
        loops_part += 1 << 24
        counts[C_LOOPS] += 1
    new_tbase = loops_part | (payload << 12)
    # On a changed high part the low part restarts at 0; a re-sent unchanged one keeps it.
    new_t = new_tbase if payload != high else new_tbase | (t & 0xFFF)
    if new_t < t:
        counts[C_TIME_BACKWARDS] += 1
    return new_tbase, new_t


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
                w = int(words[_U(i)])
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
            w = int(words[_U(i)])
            ty = w >> 12
            payload = w & 0xFFF
            if ty == TYPE_TIME_HIGH:
                tbase, t = _time_high(payload, high, tbase, t, counts)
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
