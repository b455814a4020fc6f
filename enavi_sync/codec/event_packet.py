"""A direct reader of serialized ``event_camera_msgs/EventPacket`` messages (CDR), without copying.

Event packets arrive at hundreds a second (metavision_driver publishes one per SDK buffer delivery,
about every 4 ms on the EVK4 whatever ``event_message_time_threshold`` says; the simulator and the
benchmarks use 1 ms), so the per-message cost of a general deserializer matters: ``rosbags`` takes
~70 µs per packet here, this reader a few. It reads exactly the message's CDR layout (XCDR1, little-
or big-endian as the encapsulation header says, fields aligned to their size relative to the payload
start) and hands out the event bytes as a view into the serialized buffer.
:func:`serialize_event_packet` writes the same layout (for players and benchmarks that publish
serialized messages). Tests check both against ``rosbags`` on the real recording.
"""

from __future__ import annotations

import dataclasses
import struct

from enavi_sync.errors import SyncError

__all__ = ["EventPacketView", "parse_event_packet", "serialize_event_packet"]


@dataclasses.dataclass(frozen=True)
class EventPacketView:
    """The fields of one EventPacket; ``events`` views the serialized buffer."""

    stamp_ns: int
    frame_id: str
    height: int
    width: int
    seq: int
    time_base: int
    encoding: str
    is_bigendian: bool
    events: memoryview


class _Cursor:
    def __init__(self, raw: memoryview, little: bool) -> None:
        self.raw = raw
        self.pos = 4
        self.prefix = "<" if little else ">"

    def take(self, fmt: str, size: int) -> tuple[int, ...]:
        # XCDR1 aligns each primitive to its size, counted from the payload (after the 4-byte header).
        self.pos += (-(self.pos - 4)) % size
        end = self.pos + struct.calcsize(self.prefix + fmt)
        if end > len(self.raw):
            raise IndexError
        values = struct.unpack_from(self.prefix + fmt, self.raw, self.pos)
        self.pos = end
        return values

    def string(self) -> str:
        (length,) = self.take("I", 4)
        end = self.pos + length
        if length == 0 or end > len(self.raw):
            raise IndexError
        text = bytes(self.raw[self.pos : end - 1]).decode("utf-8", errors="replace")
        self.pos = end
        return text

    def octets(self) -> memoryview:
        (length,) = self.take("I", 4)
        end = self.pos + length
        if end > len(self.raw):
            raise IndexError
        view = self.raw[self.pos : end]
        self.pos = end
        return view


def parse_event_packet(raw: bytes | bytearray | memoryview) -> EventPacketView:
    """Read one serialized EventPacket.

    Raises:
        SyncError: the bytes are not a whole EventPacket (truncated, wrong encapsulation).
    """
    view = memoryview(raw).cast("B")
    if len(view) < 4 or view[0] != 0 or view[1] not in (0, 1):
        msg = "not a CDR-serialized message (bad encapsulation header)"
        raise SyncError(msg)
    cursor = _Cursor(view, little=view[1] == 1)
    try:
        sec, nanosec = cursor.take("iI", 4)
        frame_id = cursor.string()
        height, width = cursor.take("II", 4)
        seq, time_base = cursor.take("QQ", 8)
        encoding = cursor.string()
        (is_bigendian,) = cursor.take("B", 1)
        events = cursor.octets()
    except (IndexError, struct.error) as error:
        msg = f"truncated EventPacket ({len(view)} bytes)"
        raise SyncError(msg) from error
    return EventPacketView(
        stamp_ns=sec * 1_000_000_000 + nanosec,
        frame_id=frame_id,
        height=height,
        width=width,
        seq=seq,
        time_base=time_base,
        encoding=encoding,
        is_bigendian=bool(is_bigendian),
        events=events,
    )


def _cdr_string(text: str, offset: int) -> bytes:
    """A CDR string at payload ``offset`` (4-aligned): length with the NUL, bytes, NUL."""
    encoded = text.encode() + b"\0"
    return struct.pack("<I", len(encoded)) + encoded


def serialize_event_packet(
    *,
    stamp_ns: int,
    frame_id: str,
    width: int,
    height: int,
    seq: int,
    events: bytes | bytearray | memoryview,
    encoding: str = "evt3",
    time_base: int = 0,
) -> bytes:
    """One EventPacket serialized as little-endian CDR (what ``rosbags``/rclpy write)."""
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    parts = [b"\x00\x01\x00\x00", struct.pack("<iI", sec, nanosec), _cdr_string(frame_id, 8)]
    size = 8 + len(parts[2])  # payload bytes so far

    def pad(alignment: int) -> None:
        nonlocal size
        extra = (-size) % alignment
        parts.append(b"\0" * extra)
        size += extra

    pad(4)
    parts.append(struct.pack("<II", height, width))
    size += 8
    pad(8)
    parts.append(struct.pack("<QQ", seq, time_base))
    size += 16
    encoded = _cdr_string(encoding, size)
    parts.append(encoded)
    size += len(encoded)
    parts.append(b"\0")  # is_bigendian
    size += 1
    pad(4)
    parts.append(struct.pack("<I", len(events)))
    parts.append(bytes(events))
    return b"".join(parts)
