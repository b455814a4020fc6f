"""The trigger scan: find the camera trigger's edges inside the EVT3 stream, packet by packet.

One :class:`TriggerScanner` carries one decoder state across every EventPacket of the stream
(packets start at arbitrary words, so decoding them independently would lose edges). For each
packet it returns the edges completed by it, stamped with the packet's host time and seq: the
``enavi_msgs/TriggerEvent`` contents.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from enavi_sync.codec.evt3 import TRIGGER_DTYPE, Evt3Decoder
from enavi_sync.codec.evt3_encoder import encode_evt3

if TYPE_CHECKING:
    from enavi_sync.codec.event_packet import EventPacketView

__all__ = ["TriggerEdge", "TriggerScanner", "trigger_edges_us"]

_MAX_SENSOR_SIZE = 2048  # EVT 3.0 addresses are 11 bits; the scan keeps no CD events anyway


@dataclasses.dataclass(frozen=True)
class TriggerEdge:
    """One trigger edge found in the stream.

    Attributes:
        t_host_ns: host stamp of the EventPacket that carried it (``header.stamp``), ns.
        t_sensor_us: edge time on the sensor clock, µs, 24-bit wrap unrolled.
        rising: True for a rising edge (an exposure starts).
        channel: EXT_TRIGGER channel id (0: the EVK4's main input).
        packet_seq: seq of the carrying EventPacket.
    """

    t_host_ns: int
    t_sensor_us: int
    rising: bool
    channel: int
    packet_seq: int


def trigger_edges_us(t0_us: int, t1_us: int, rate_hz: float) -> npt.NDArray[np.void]:
    """A 50 %-duty trigger's edges in ``[t0_us, t1_us)``: rising at k/rate, falling half a period later."""
    if rate_hz <= 0:
        return np.empty(0, TRIGGER_DTYPE)
    half_period_us = 0.5e6 / rate_hz
    index = np.arange(int(np.ceil(t0_us / half_period_us)), int(np.ceil(t1_us / half_period_us)))
    edges = np.empty(index.size, TRIGGER_DTYPE)
    edges["t"] = np.round(index * half_period_us).astype(np.int64)
    edges["value"] = (index % 2 == 0).astype(np.uint8)
    edges["id"] = 0
    return edges[(edges["t"] >= t0_us) & (edges["t"] < t1_us)]


class TriggerScanner:
    """Scan consecutive EventPackets of one stream for trigger edges, keeping decoder state."""

    def __init__(self) -> None:
        self._decoder = Evt3Decoder(_MAX_SENSOR_SIZE, _MAX_SENSOR_SIZE)
        # Load the compiled scan now: the first load takes a while, which at the first packet
        # would stall the executor long enough for the subscription queue to overflow.
        self._decoder.scan_triggers(encode_evt3(triggers=trigger_edges_us(0, 100_000, 30.0)))
        self._decoder.reset()

    def reset(self) -> None:
        """Forget the stream (e.g. after the driver restarted: its seq went back)."""
        self._decoder.reset()

    @property
    def time_backwards(self) -> int:
        """Time words so far that set the sensor time earlier than it was."""
        return self._decoder.stats.time_backwards

    @property
    def unknown_words(self) -> int:
        """Words so far of codes EVT 3.0 does not define (a sign of corrupt data)."""
        return self._decoder.stats.unknown_words

    def scan(self, packet: EventPacketView) -> list[TriggerEdge]:
        """Return the edges that ``packet``'s bytes complete, in stream order.

        Args:
            packet: the next EVT3 packet of the stream.
        """
        triggers = self._decoder.scan_triggers(packet.events)
        if triggers.size == 0:
            return []
        times = triggers["t"].astype(np.int64).tolist()
        values = triggers["value"].tolist()
        channels = triggers["id"].tolist()
        return [
            TriggerEdge(packet.stamp_ns, t, value == 1, channel, packet.seq)
            for t, value, channel in zip(times, values, channels, strict=True)
        ]
