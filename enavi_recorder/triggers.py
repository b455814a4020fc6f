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

from enavi_sync.evt3 import Evt3Decoder

if TYPE_CHECKING:
    from enavi_recorder.cdr import EventPacketView

__all__ = ["TriggerEdge", "TriggerScanner"]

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


class TriggerScanner:
    """Scan consecutive EventPackets of one stream for trigger edges, keeping decoder state."""

    def __init__(self) -> None:
        self._decoder = Evt3Decoder(_MAX_SENSOR_SIZE, _MAX_SENSOR_SIZE)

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
