"""Read the few fields the recorder needs straight out of serialized (CDR) messages.

The recorder subscribes with ``raw=True`` and writes the bytes it receives; deserializing every
4 MB image or every EventPacket into Python objects only to read a stamp would cost a copy and
an allocation per message. These functions read XCDR1 (the encoding ROS 2 uses on every RMW)
directly: a 4-byte encapsulation header (``00 01`` little-endian, ``00 00`` big-endian), then
the fields, each aligned to its own size relative to the end of that header.

They never copy the event bytes: :func:`parse_event_packet` returns a ``memoryview`` into the
message. Malformed input raises :class:`CdrError` with what was wrong.
"""

from __future__ import annotations

import dataclasses
import struct
from typing import NoReturn

from enavi_recorder.errors import RecorderError

__all__ = ["CdrError", "EventPacketView", "ImageInfo", "parse_event_packet", "parse_image_info"]

_ENCAPSULATION_LE = b"\x00\x01"
_ENCAPSULATION_BE = b"\x00\x00"
_HEADER_BYTES = 4


class CdrError(RecorderError):
    """A serialized message that does not decode as its type."""


@dataclasses.dataclass(frozen=True)
class EventPacketView:
    """The fields of one ``event_camera_msgs/msg/EventPacket`` the recorder uses.

    Attributes:
        stamp_ns: ``header.stamp`` in ns (host time of the packet's first buffer).
        frame_id: ``header.frame_id``.
        width: sensor width in pixels.
        height: sensor height in pixels.
        seq: the driver's message counter (+1 per packet).
        time_base: 0 for EVT3.
        encoding: e.g. ``evt3``.
        is_bigendian: byte order of the event words.
        events: the packet's event bytes, a view into the message (no copy).
    """

    stamp_ns: int
    frame_id: str
    width: int
    height: int
    seq: int
    time_base: int
    encoding: str
    is_bigendian: bool
    events: memoryview


@dataclasses.dataclass(frozen=True)
class ImageInfo:
    """The fields of one ``sensor_msgs/msg/Image`` the recorder uses (not the pixels).

    Attributes:
        stamp_ns: ``header.stamp`` in ns.
        width: image width in pixels.
        height: image height in pixels.
        encoding: pixel encoding, e.g. ``rgb8``.
    """

    stamp_ns: int
    width: int
    height: int
    encoding: str


class _Cursor:
    """Sequential reader over one CDR buffer."""

    def __init__(self, data: bytes | memoryview, type_name: str) -> None:
        self.view = memoryview(data).cast("B")
        self.type_name = type_name
        if len(self.view) < _HEADER_BYTES:
            self.fail(f"{len(self.view)} bytes, shorter than the CDR header")
        kind = bytes(self.view[:2])
        if kind == _ENCAPSULATION_LE:
            self.order = "<"
        elif kind == _ENCAPSULATION_BE:
            self.order = ">"
        else:
            self.fail(f"unknown CDR encapsulation {kind.hex()}")
        self.position = 0  # relative to the end of the encapsulation header

    def fail(self, reason: str) -> NoReturn:
        msg = f"{self.type_name}: {reason}"
        raise CdrError(msg)

    def _take(self, size: int, align: int) -> int:
        self.position += -self.position % align
        start = _HEADER_BYTES + self.position
        if start + size > len(self.view):
            self.fail(f"truncated at byte {start} ({len(self.view)} bytes)")
        self.position += size
        return start

    def scalar(self, code: str) -> int:
        size = struct.calcsize(code)
        start = self._take(size, size)
        value: int = struct.unpack_from(self.order + code, self.view, start)[0]
        return value

    def string(self) -> str:
        length = self.scalar("I")
        if length == 0:
            self.fail("a string without its terminating NUL")
        start = self._take(length, 1)
        raw = bytes(self.view[start : start + length - 1])
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError:
            self.fail("a string that is not UTF-8")

    def byte_sequence(self) -> memoryview:
        length = self.scalar("I")
        start = self._take(length, 1)
        return self.view[start : start + length]

    def stamp_ns(self) -> int:
        seconds = self.scalar("i")
        nanoseconds = self.scalar("I")
        if nanoseconds >= 1_000_000_000:
            self.fail(f"header.stamp.nanosec={nanoseconds} is not below 1e9")
        return seconds * 1_000_000_000 + nanoseconds


def parse_event_packet(data: bytes | memoryview) -> EventPacketView:
    """Read an ``event_camera_msgs/msg/EventPacket`` from its CDR bytes, without copying events.

    Args:
        data: the serialized message as a raw subscription delivers it.

    Returns:
        The packet's fields; ``events`` is a view into ``data``.

    Raises:
        CdrError: the bytes are not an EventPacket (truncated, bad header, bad strings).
    """
    cursor = _Cursor(data, "EventPacket")
    stamp_ns = cursor.stamp_ns()
    frame_id = cursor.string()
    height = cursor.scalar("I")
    width = cursor.scalar("I")
    seq = cursor.scalar("Q")
    time_base = cursor.scalar("Q")
    encoding = cursor.string()
    is_bigendian = cursor.scalar("B")
    events = cursor.byte_sequence()
    return EventPacketView(
        stamp_ns=stamp_ns,
        frame_id=frame_id,
        width=width,
        height=height,
        seq=seq,
        time_base=time_base,
        encoding=encoding,
        is_bigendian=bool(is_bigendian),
        events=events,
    )


def parse_image_info(data: bytes | memoryview) -> ImageInfo:
    """Read the stamp, size and encoding of a ``sensor_msgs/msg/Image`` from its CDR bytes.

    Args:
        data: the serialized message.

    Returns:
        The image's stamp, size and encoding (the pixels are not touched).

    Raises:
        CdrError: the bytes are not an Image.
    """
    cursor = _Cursor(data, "Image")
    stamp_ns = cursor.stamp_ns()
    cursor.string()  # frame_id
    height = cursor.scalar("I")
    width = cursor.scalar("I")
    encoding = cursor.string()
    return ImageInfo(stamp_ns=stamp_ns, width=width, height=height, encoding=encoding)
