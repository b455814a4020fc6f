"""The EVT 3.0 encoder: CD events and trigger edges in, the words the EVK4 writes out.

Encoding::

    from enavi_sync.codec.evt3_encoder import Evt3Encoder, encode_evt3
    data = encode_evt3(cd, triggers)         # bytes, as the EVK4 writes them
    enc = Evt3Encoder(); enc.encode(cd_part1) + enc.encode(cd_part2)   # the same, streamed

``decode(encode(events)) == events`` for events in stream order (see :class:`Evt3Encoder`); the
decoder is :mod:`enavi_sync.codec.evt3`. The simulator writes its event streams with it, tests and
benchmarks their synthetic ones.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from enavi_sync.codec import _evt3_encode as _enc
from enavi_sync.codec.evt3 import Evt3Error

__all__ = ["Evt3Encoder", "encode_evt3", "readout_order"]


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
        span = max(0, t_last - (start_max if self._state[_enc.E_STARTED] else t_first))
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
