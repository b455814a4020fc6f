"""From simulated CD events and trigger edges to the EventPackets metavision_driver publishes.

Three stages, as on the robot:

1. The sensor: events (sensor clock, µs) in readout order (by time, then row, polarity, column:
   the order in which neighbouring pixels of a row become EVT3 vector words) and the trigger
   edges are encoded by :class:`enavi_sync.codec.evt3_encoder.Evt3Encoder` (the streaming form of
   ``encode_evt3``: periodic TIME_HIGH, vectors, EXT_TRIGGER, ERC counters, 24-bit wrap) as one
   continuous word stream.
2. USB: the word stream is cut into SDK buffers, each closed when it holds ``sdk_buffer_bytes`` or
   when the sensor time has run ``sdk_buffer_timeout_s`` past its first word. Cuts fall at
   arbitrary words: inside a vector group, between a TIME_HIGH and its TIME_LOW. A buffer reaches
   the host ``usb_latency_s`` (plus exponential jitter) after its last word, in order.
3. The driver: buffers are gathered into one ``EventPacket`` until ``packet_time_threshold_s`` of
   host time has passed since the packet's first buffer (``event_message_time_threshold``);
   ``header.stamp`` is that first buffer's host arrival, ``seq`` counts up by one per packet,
   ``time_base`` is 0. A dropped packet (a fault an episode may ask for) still uses its ``seq``.

To cut the stream, each word's sensor time is followed by a small scan of the TIME_HIGH and
TIME_LOW words the encoder wrote (:func:`word_times_us`); this scan is not a decoder (it ignores
events), only a clock for the cutter.
"""

from __future__ import annotations

import dataclasses

import numba
import numpy as np
import numpy.typing as npt

from enavi_sim.clocks import EpisodeClocks
from enavi_sim.event_camera import EventBatch
from enavi_sync.codec.evt3 import CD_DTYPE, TRIGGER_DTYPE
from enavi_sync.codec.evt3_encoder import Evt3Encoder

__all__ = ["EventStream", "PacketOutput", "readout_sorted", "word_times_us"]

_TIME_HIGH = 0x8
_TIME_LOW = 0x6
_LOOP_US = 1 << 24


@dataclasses.dataclass(frozen=True)
class PacketOutput:
    """One EventPacket as the driver would publish it.

    Attributes:
        seq: the packet's sequence number.
        stamp_s: header stamp: host arrival of its first buffer, simulation seconds.
        publish_s: when the driver published it (arrival of its last buffer), simulation seconds.
        data: the EVT 3.0 bytes.
        dropped: lost in transport (never recorded).
    """

    seq: int
    stamp_s: float
    publish_s: float
    data: bytes
    dropped: bool


@numba.njit(cache=True)
def _word_times(
    words: npt.NDArray[np.uint16], state: npt.NDArray[np.int64], out: npt.NDArray[np.int64]
) -> None:
    """Sensor time after each word; ``state`` = (started, high, low, loops) carries across calls."""
    started = state[0]
    high = state[1]
    low = state[2]
    loops = state[3]
    for i in range(words.shape[0]):
        word = words[i]
        kind = word >> 12
        if kind == _TIME_HIGH:
            payload = word & 0xFFF
            if started and high - payload >= 2048:
                loops += 1
            if not started or payload != high:
                low = 0
            high = payload
            started = 1
        elif kind == _TIME_LOW:
            low = word & 0xFFF
        out[i] = loops * _LOOP_US + (high << 12) + low if started else -1
    state[0] = started
    state[1] = high
    state[2] = low
    state[3] = loops


def word_times_us(
    words: npt.NDArray[np.uint16], state: npt.NDArray[np.int64] | None = None
) -> npt.NDArray[np.int64]:
    """The sensor time (µs, unrolled) current after each EVT 3.0 word (-1 before the first TIME_HIGH).

    Args:
        words: the stream's 16-bit words.
        state: scan state carried between calls (4 int64: started, high, low, loops); a fresh one
            when None.
    """
    if state is None:
        state = np.zeros(4, np.int64)
    out = np.empty(len(words), np.int64)
    _word_times(np.ascontiguousarray(words, dtype=np.uint16), state, out)
    return out


def readout_sorted(t_us: npt.NDArray[np.int64], batch: EventBatch) -> npt.NDArray[np.void]:
    """CD records (``enavi_sync.codec.evt3.CD_DTYPE``) in readout order: time, row, polarity, column.

    One sort of a packed 64-bit key (time offset, row, polarity, column), much cheaper than a
    lexicographic sort of four arrays.
    """
    cd = np.empty(len(t_us), CD_DTYPE)
    if len(t_us) == 0:
        return cd
    base = int(t_us.min())
    key = (
        ((t_us - base) << 22) | (batch.y.astype(np.int64) << 12) | (batch.p.astype(np.int64) << 11) | batch.x
    )
    key.sort()
    cd["t"] = (key >> 22) + base
    cd["y"] = (key >> 12) & 0x3FF
    cd["p"] = (key >> 11) & 0x1
    cd["x"] = key & 0x7FF
    return cd


class EventStream:
    """The event camera's path to the host: encoder, USB buffers, driver packets.

    Args:
        clocks: the episode's clocks (sensor time of events, host arrival of buffers).
        rng: seeded generator (USB jitter, dropped packets).
        dropped_packet_fraction: fraction of packets lost in transport.
    """

    def __init__(
        self, clocks: EpisodeClocks, rng: np.random.Generator, *, dropped_packet_fraction: float = 0.0
    ) -> None:
        self._clocks = clocks
        self._params = clocks.params
        self._rng = rng
        self._drop = dropped_packet_fraction
        self._encoder = Evt3Encoder(time_high_period_us=16, vector_min_events=4, erc_counters=True)
        self._scan_state = np.zeros(4, np.int64)
        self._words = np.empty(0, np.uint16)
        self._times = np.empty(0, np.int64)
        self._last_arrival_s = -1.0
        self._packet: list[bytes] = []
        self._packet_stamp_s = 0.0
        self._seq = 0
        self._rate = 1e6 * (1.0 + clocks.sensor_drift_ppm * 1e-6)
        self.packets = 0
        self.dropped_packets = 0

    def _to_sim_s(self, t_sensor_us: float) -> float:
        return (t_sensor_us - self._clocks.sensor_start_us) / self._rate

    def push(
        self, start_s: float, events: EventBatch, triggers: list[tuple[float, int]], *, final: bool = False
    ) -> list[PacketOutput]:
        """Add one period's events and trigger edges; return the packets completed so far.

        Args:
            start_s: the period's start (simulation time); no word is older (the stream's
                opening TIME_HIGH words, from sensor time 0, count as sent at the first period).
            events: CD events (simulation times).
            triggers: ``(t_s, value)`` edges, in time order.
            final: the episode ends here: flush the last buffer and packet.
        """
        t_us = self._clocks.sensor_us(events.t_s)
        cd = readout_sorted(t_us, events)
        edges = np.empty(len(triggers), TRIGGER_DTYPE)
        if triggers:
            edges["t"] = self._clocks.sensor_us(np.array([t for t, _ in triggers]))
            edges["value"] = [v for _, v in triggers]
            edges["id"] = 0
        data = self._encoder.encode(cd, edges)
        words = np.frombuffer(data, dtype="<u2")
        times = np.maximum(word_times_us(words, self._scan_state), self._clocks.sensor_us_scalar(start_s))
        self._words = np.concatenate([self._words, words])
        self._times = np.concatenate([self._times, times])
        return self._cut(final)

    def _cut(self, final: bool) -> list[PacketOutput]:
        params = self._params
        limit_words = params.sdk_buffer_bytes // 2
        timeout_us = params.sdk_buffer_timeout_s * 1e6
        out: list[PacketOutput] = []
        start = 0
        n = len(self._words)
        while start < n:
            first_time = self._times[start]
            end = min(start + limit_words, n)
            by_time = start + int(
                np.searchsorted(self._times[start:end], first_time + timeout_us, side="left")
            )
            closed_by_time = by_time < end
            end = max(by_time, start + 1) if closed_by_time else end
            if not closed_by_time and end - start < limit_words and not final:
                break  # an open buffer: more words may join it
            last_time = self._times[end - 1]
            ready_us = first_time + timeout_us if closed_by_time else last_time
            arrival = (
                self._to_sim_s(ready_us)
                + params.usb_latency_s
                + float(self._rng.exponential(params.usb_jitter_s))
            )
            arrival = max(arrival, self._last_arrival_s)
            self._last_arrival_s = arrival
            out.extend(self._deliver(self._words[start:end].tobytes(), arrival))
            start = end
        self._words = self._words[start:]
        self._times = self._times[start:]
        if final and self._packet:
            out.append(self._publish(self._last_arrival_s))
        return out

    def _deliver(self, buffer: bytes, arrival_s: float) -> list[PacketOutput]:
        """The driver's buffer callback: append, and publish once the time threshold is passed."""
        if not self._packet:
            self._packet_stamp_s = arrival_s
        self._packet.append(buffer)
        if arrival_s - self._packet_stamp_s >= self._params.packet_time_threshold_s:
            return [self._publish(arrival_s)]
        return []

    def _publish(self, publish_s: float) -> PacketOutput:
        data = b"".join(self._packet)
        self._packet = []
        dropped = bool(self._drop > 0 and self._rng.random() < self._drop)
        packet = PacketOutput(self._seq, self._packet_stamp_s, publish_s, data, dropped)
        self._seq += 1
        self.packets += 1
        self.dropped_packets += int(dropped)
        return packet
