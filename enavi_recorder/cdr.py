"""Read the few fields the recorder needs straight out of serialized (CDR) messages.

The recorder subscribes with ``raw=True`` and writes the bytes it receives; deserializing every
4 MB image or every EventPacket into Python objects only to read a stamp would cost a copy and
an allocation per message. These functions read XCDR1 (the encoding ROS 2 uses on every RMW)
directly: a 4-byte encapsulation header (``00 01`` little-endian, ``00 00`` big-endian), then
the fields, each aligned to its own size relative to the end of that header.

They never copy the event bytes: :func:`parse_event_packet` (enavi_sync's EventPacket reader)
returns a ``memoryview`` into the message. Malformed input raises :class:`CdrError` with what was
wrong.
"""

from __future__ import annotations

import dataclasses
import struct
from typing import NoReturn

from enavi_recorder.errors import RecorderError
from enavi_sync.codec.event_packet import EventPacketView
from enavi_sync.codec.event_packet import parse_event_packet as read_event_packet
from enavi_sync.errors import SyncError

__all__ = ["CdrError", "EventPacketView", "ImageInfo", "parse_event_packet", "parse_image_info"]

_ENCAPSULATION_LE = b"\x00\x01"
_ENCAPSULATION_BE = b"\x00\x00"
_HEADER_BYTES = 4


class CdrError(RecorderError):
    """A serialized message that does not decode as its type."""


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

    The reader is enavi_sync's (:func:`enavi_sync.codec.event_packet.parse_event_packet`, one for
    the whole project); here its refusal becomes the recorder's :class:`CdrError`.

    Args:
        data: the serialized message as a raw subscription delivers it.

    Returns:
        The packet's fields; ``events`` is a view into ``data``.

    Raises:
        CdrError: the bytes are not an EventPacket (truncated, bad header).
    """
    try:
        return read_event_packet(data)
    except SyncError as error:
        msg = f"EventPacket: {error}"
        raise CdrError(msg) from None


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
