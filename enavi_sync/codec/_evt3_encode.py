# Flat numba state machines with positional arguments.
# ruff: noqa: PLR0915, PLR0917
"""The EVT 3.0 encoder kernel (numba), private to :mod:`enavi_sync.codec.evt3`.

It writes words the way the EVK4 does: a TIME_HIGH every ``time_high_period_us`` of sensor time
(and whenever the high bits change), a TIME_LOW whenever the time changes, an ADDR_Y after every
TIME_LOW and whenever the row changes, ADDR_X per single event, VECT_BASE_X + VECT_12 + VECT_12 +
VECT_8 for a row run of events (same time, row and polarity, rising x inside one 32-pixel aligned
block), EXT_TRIGGER words for trigger edges, and optionally the ERC counters as OTHERS words with
two CONTINUED_12 words each, once per 4096 µs period. Items are written strictly in the order
given, so decoding gives back the same sequence.

Encoder state between calls lives in a small int64 array (indices ``E_*``).
"""

from __future__ import annotations

import numba
import numpy as np
import numpy.typing as npt

# Word type codes (bits 15..12).
ADDR_Y = 0x0
ADDR_X = 0x2
VECT_BASE_X = 0x3
VECT_12 = 0x4
VECT_8 = 0x5
TIME_LOW = 0x6
CONTINUED_4 = 0x7
TIME_HIGH = 0x8
EXT_TRIGGER = 0xA
OTHERS = 0xE
CONTINUED_12 = 0xF

ERC_IN_TD_EVENT_COUNT = 0x014
"""OTHERS subtype: CD events that entered the event-rate controller in the last period."""
ERC_RATE_CONTROL_TD_EVENT_COUNT = 0x016
"""OTHERS subtype: CD events that left the event-rate controller in the last period."""

# Encoder state indices.
E_STARTED = 0  # 1 once the first TIME_HIGH was written
E_HIGH = 1  # current time >> 12, loops included (the decoder's view)
E_LOW = 2  # current time & 0xFFF as the decoder knows it, -1 = must send a TIME_LOW
E_Y = 3  # current row as the decoder knows it, -1 = must send an ADDR_Y
E_VECT_NEXT = 4  # the decoder's vector base after the last vector word, -1 = none
E_VECT_POL = 5  # polarity of that vector base
E_NEXT_TICK_US = 6  # sensor time of the next periodic TIME_HIGH
E_MAX_T_US = 7  # latest item time written so far
E_ERC_COUNT = 8  # CD events since the last ERC counter words
E_SIZE = 9

# Parameter indices.
P_TIME_HIGH_PERIOD_US = 0  # 0: TIME_HIGH only when the high bits change
P_VECTOR_MIN_EVENTS = 1  # 0: never write vectors
P_ERC = 2  # 1: write ERC counter words
P_SIZE = 3

_HIGH_STEP_MAX = 1024  # at most this many 4096-µs units between TIME_HIGHs (loop rule: < 2048)


def new_encoder_state() -> npt.NDArray[np.int64]:
    """Return the state of an encoder that has written nothing yet."""
    state = np.zeros(E_SIZE, dtype=np.int64)
    state[E_HIGH] = -1
    state[E_LOW] = -1
    state[E_Y] = -1
    state[E_VECT_NEXT] = -1
    return state


@numba.njit(cache=True, nogil=True)
def _emit_erc(out: npt.NDArray[np.uint16], n: int, state: npt.NDArray[np.int64]) -> int:
    count = state[E_ERC_COUNT] & 0xFFFFFF
    for subtype in (ERC_IN_TD_EVENT_COUNT, ERC_RATE_CONTROL_TD_EVENT_COUNT):
        out[n] = (OTHERS << 12) | subtype
        out[n + 1] = (CONTINUED_12 << 12) | (count & 0xFFF)
        out[n + 2] = (CONTINUED_12 << 12) | (count >> 12)
        n += 3
    state[E_ERC_COUNT] = 0
    return n


@numba.njit(cache=True, nogil=True)
def _move_high(
    out: npt.NDArray[np.uint16],
    n: int,
    state: npt.NDArray[np.int64],
    high: int,
    erc: bool,
    resend: bool,
) -> int:
    """Write TIME_HIGH words that take the decoder's high part to ``high`` (loops included).

    ``resend`` writes a TIME_HIGH even when the high part does not change (the periodic
    re-send). Returns the new word count, or -1 when ``out`` is full.
    """
    capacity = out.shape[0] - 8
    current = state[E_HIGH]
    if current < 0:
        # Stream start: the decoder begins with zero loops, so step up from 0 in safe strides.
        out[n] = TIME_HIGH << 12
        n += 1
        current = 0
        resend = False
    while high - current > _HIGH_STEP_MAX:
        if n > capacity:
            return -1
        current += _HIGH_STEP_MAX
        out[n] = (TIME_HIGH << 12) | (current & 0xFFF)
        n += 1
    if high != current:
        if erc and state[E_HIGH] >= 0 and high > state[E_HIGH]:
            n = _emit_erc(out, n, state)
        out[n] = (TIME_HIGH << 12) | (high & 0xFFF)
        n += 1
    elif resend:
        out[n] = (TIME_HIGH << 12) | (high & 0xFFF)
        n += 1
    state[E_HIGH] = high
    state[E_LOW] = -1
    state[E_STARTED] = 1
    return n


@numba.njit(cache=True, nogil=True)
def _advance_to(
    out: npt.NDArray[np.uint16],
    n: int,
    state: npt.NDArray[np.int64],
    t_us: int,
    params: npt.NDArray[np.int64],
) -> int:
    """Write the time words that make the decoder's current time ``t_us``; -1 when full."""
    capacity = out.shape[0] - 16
    period = params[P_TIME_HIGH_PERIOD_US]
    erc = params[P_ERC] != 0
    if state[E_STARTED] == 0:
        n = _move_high(out, n, state, t_us >> 12, erc, False)
        if n < 0:
            return -1
        if period > 0:
            state[E_NEXT_TICK_US] = (t_us // period + 1) * period
        state[E_MAX_T_US] = t_us
    elif period > 0:
        # Periodic TIME_HIGH re-sends as the sensor does, also through idle time.
        while state[E_NEXT_TICK_US] <= t_us:
            if n > capacity:
                return -1
            n = _move_high(out, n, state, state[E_NEXT_TICK_US] >> 12, erc, True)
            if n < 0:
                return -1
            state[E_NEXT_TICK_US] += period
    high = t_us >> 12
    if high != state[E_HIGH]:
        n = _move_high(out, n, state, high, erc, False)
        if n < 0:
            return -1
    low = t_us & 0xFFF
    if state[E_LOW] != low:
        out[n] = (TIME_LOW << 12) | low
        n += 1
        state[E_LOW] = low
        state[E_Y] = -1
        state[E_VECT_NEXT] = -1
    state[E_MAX_T_US] = max(state[E_MAX_T_US], t_us)
    return n


@numba.njit(cache=True, nogil=True)
def encode_kernel(
    cd_t: npt.NDArray[np.int64],
    cd_x: npt.NDArray[np.uint16],
    cd_y: npt.NDArray[np.uint16],
    cd_p: npt.NDArray[np.uint8],
    trig_t: npt.NDArray[np.int64],
    trig_value: npt.NDArray[np.uint8],
    trig_id: npt.NDArray[np.uint8],
    out: npt.NDArray[np.uint16],
    state: npt.NDArray[np.int64],
    params: npt.NDArray[np.int64],
) -> int:
    """Encode CD events and trigger edges (each in stream order) into ``out``.

    A trigger edge goes before CD events of the same time. Returns the number of words written,
    or -1 when ``out`` is too small (``state`` is then unusable; retry from a copy).
    """
    n_cd = cd_t.shape[0]
    n_trig = trig_t.shape[0]
    capacity = out.shape[0]
    vector_min = params[P_VECTOR_MIN_EVENTS]
    i = 0
    j = 0
    n = 0
    # Beyond the time words (checked where they are written), an item writes at most a TIME_HIGH,
    # 6 ERC words, a TIME_LOW, an ADDR_Y and 4 vector words.
    margin = 32
    while i < n_cd or j < n_trig:
        if n + margin > capacity:
            return -1
        take_trigger = j < n_trig and (i >= n_cd or trig_t[j] <= cd_t[i])
        t_us = trig_t[j] if take_trigger else cd_t[i]
        n = _advance_to(out, n, state, t_us, params)
        if n < 0:
            return -1
        if take_trigger:
            out[n] = (EXT_TRIGGER << 12) | ((np.int64(trig_id[j]) & 0xF) << 8) | (trig_value[j] & 1)
            n += 1
            j += 1
            continue
        x = np.int64(cd_x[i])
        y = np.int64(cd_y[i])
        p = np.int64(cd_p[i]) & 1
        if state[E_Y] != y:
            out[n] = (ADDR_Y << 12) | y
            n += 1
            state[E_Y] = y
        run_end = i + 1
        if vector_min > 0:
            block = x >> 5
            while (
                run_end < n_cd
                and cd_t[run_end] == t_us
                and cd_y[run_end] == y
                and (cd_p[run_end] & 1) == p
                and cd_x[run_end] > cd_x[run_end - 1]
                and (np.int64(cd_x[run_end]) >> 5) == block
            ):
                run_end += 1
        if run_end - i >= vector_min > 0:
            base = (x >> 5) << 5
            mask = np.int64(0)
            for k in range(i, run_end):
                mask |= np.int64(1) << (np.int64(cd_x[k]) - base)
            if state[E_VECT_NEXT] != base or state[E_VECT_POL] != p:
                out[n] = (VECT_BASE_X << 12) | (p << 11) | base
                n += 1
            out[n] = (VECT_12 << 12) | (mask & 0xFFF)
            out[n + 1] = (VECT_12 << 12) | ((mask >> 12) & 0xFFF)
            out[n + 2] = (VECT_8 << 12) | ((mask >> 24) & 0xFF)
            n += 3
            state[E_VECT_NEXT] = base + 32
            state[E_VECT_POL] = p
            state[E_ERC_COUNT] += run_end - i
            i = run_end
        else:
            out[n] = (ADDR_X << 12) | (p << 11) | x
            n += 1
            state[E_ERC_COUNT] += 1
            i += 1
    return n


@numba.njit(cache=True, nogil=True)
def loop_order_violation(t_us: npt.NDArray[np.int64], start_max_t_us: int) -> int:
    """Index of the first time the encoder cannot represent, or -1.

    Times may step back (the decoder counts it), but not by more than 2^22 µs and never back
    across a 2^24 µs wrap: the decoder's loop counter only moves forward.
    """
    running_max = start_max_t_us
    for i in range(t_us.shape[0]):
        t = t_us[i]
        if t < 0:
            return i
        if t < running_max and (running_max - t > (1 << 22) or (t >> 24) != (running_max >> 24)):
            return i
        running_max = max(running_max, t)
    return -1
