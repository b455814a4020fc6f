"""The Linux joystick API (``/dev/input/js*``) without the ``joy`` driver: parse, keep state, read.

Each read from a joystick device returns whole ``struct js_event`` records (linux/joystick.h),
8 bytes each, in the machine's byte order (little-endian on x86_64 and aarch64)::

    struct js_event {
        __u32 time;     /* event timestamp in milliseconds */
        __s16 value;    /* axis position -32767..32767, or button 0/1 */
        __u8 type;      /* JS_EVENT_BUTTON 0x01, JS_EVENT_AXIS 0x02, | JS_EVENT_INIT 0x80 */
        __u8 number;    /* axis or button number */
    };

On open the driver first sends one synthetic event per axis and button with ``JS_EVENT_INIT`` set,
giving the current state. :func:`parse_js_events` is the pure parser (it keeps a partial record
for the next call); :class:`JoystickState` applies events and gives ``sensor_msgs/Joy`` values in
the ``joy`` driver's convention: axes in [-1, 1] with the sign inverted, so that stick forward and
stick left are positive (the kernel reports them negative), buttons 0/1. No dead zone is applied
here; enavi-teleop applies its own. Triggers, as in ``joy_linux``, rest at +1 and read -1 when
fully pressed.

:class:`JoystickDevice` opens a device (or any file that yields such records, e.g. a FIFO in
tests) non-blocking and reads what is there; it asks the driver for its axis and button counts
(``JSIOCGAXES``, ``JSIOCGBUTTONS``) and name (``JSIOCGNAME``) where the file supports them, and
otherwise grows the state as numbers appear.
"""

from __future__ import annotations

import dataclasses
import errno
import fcntl
import os
import struct
from collections.abc import Iterable

from enavi_teleop.core import TeleopError

__all__ = [
    "JS_EVENT_AXIS",
    "JS_EVENT_BUTTON",
    "JS_EVENT_INIT",
    "JS_EVENT_SIZE",
    "JoystickDevice",
    "JoystickState",
    "JsEvent",
    "parse_js_events",
]

JS_EVENT_BUTTON = 0x01
"""``type`` bit: a button changed."""
JS_EVENT_AXIS = 0x02
"""``type`` bit: an axis moved."""
JS_EVENT_INIT = 0x80
"""``type`` bit: synthetic event giving the initial state after open."""
JS_EVENT_SIZE = 8
"""Bytes per ``struct js_event``."""

_JS_EVENT = struct.Struct("=IhBB")  # native byte order, standard sizes, no padding
_AXIS_FULL_SCALE = 32767.0
# ioctl numbers from linux/joystick.h: _IOR('j', 0x11, __u8), _IOR('j', 0x12, __u8),
# _IOC(_IOC_READ, 'j', 0x13, len).
_JSIOCGAXES = 0x80016A11
_JSIOCGBUTTONS = 0x80016A12
_JSIOCGNAME_BASE = 0x80006A13
_NAME_LENGTH = 128
_MAX_NUMBER = 255


@dataclasses.dataclass(frozen=True)
class JsEvent:
    """One ``struct js_event``.

    Attributes:
        time_ms: driver timestamp, ms (wraps at 2^32).
        value: axis position (-32767..32767) or button state (0/1).
        type: the raw type byte (``JS_EVENT_*`` bits).
        number: axis or button number.
    """

    time_ms: int
    value: int
    type: int
    number: int

    @property
    def is_init(self) -> bool:
        """Whether this is a synthetic initial-state event."""
        return bool(self.type & JS_EVENT_INIT)

    @property
    def is_axis(self) -> bool:
        """Whether an axis moved."""
        return (self.type & ~JS_EVENT_INIT) == JS_EVENT_AXIS

    @property
    def is_button(self) -> bool:
        """Whether a button changed."""
        return (self.type & ~JS_EVENT_INIT) == JS_EVENT_BUTTON


def parse_js_events(
    data: bytes | bytearray | memoryview, pending: bytes = b""
) -> tuple[list[JsEvent], bytes]:
    """Parse a chunk of a joystick device's byte stream.

    Args:
        data: bytes as read from the device (any length).
        pending: the incomplete record left over by the previous call.

    Returns:
        The complete events, in order, and the bytes of a trailing incomplete record (pass them
        as ``pending`` next time).
    """
    buffer = pending + bytes(data)
    whole = len(buffer) - len(buffer) % JS_EVENT_SIZE
    events = [JsEvent(*fields) for fields in _JS_EVENT.iter_unpack(buffer[:whole])]
    return events, buffer[whole:]


class JoystickState:
    """The current axes and buttons of one joystick, in ``sensor_msgs/Joy`` form.

    Args:
        axis_count: number of axes, if known (the ``JSIOCGAXES`` answer); otherwise the state
            grows to the highest axis number seen.
        button_count: number of buttons, if known; otherwise grown likewise.
    """

    def __init__(self, axis_count: int | None = None, button_count: int | None = None) -> None:
        self._fixed_axes = axis_count is not None
        self._fixed_buttons = button_count is not None
        self.axes: list[float] = [0.0] * (axis_count or 0)
        """Axis values in [-1, 1], forward/left positive."""
        self.buttons: list[int] = [0] * (button_count or 0)
        """Button states, 0 or 1."""
        self.ignored_events = 0
        """Events for numbers beyond the known counts, or of an unknown type."""

    def apply(self, events: Iterable[JsEvent]) -> None:
        """Apply events in order (initial-state events like any other)."""
        for event in events:
            if event.is_axis:
                if not self._fit(self.axes, event.number, self._fixed_axes, 0.0):
                    continue
                self.axes[event.number] = max(-1.0, min(1.0, -event.value / _AXIS_FULL_SCALE))
            elif event.is_button:
                if not self._fit(self.buttons, event.number, self._fixed_buttons, 0):
                    continue
                self.buttons[event.number] = 1 if event.value else 0
            else:
                self.ignored_events += 1

    def _fit(self, values: list[float] | list[int], number: int, fixed: bool, fill: float) -> bool:
        if number < len(values):
            return True
        if fixed or number > _MAX_NUMBER:
            self.ignored_events += 1
            return False
        values.extend([fill] * (number + 1 - len(values)))  # type: ignore[list-item]
        return True


class JoystickDevice:
    """A joystick device opened non-blocking; :meth:`read` applies whatever is waiting.

    Args:
        path: e.g. ``/dev/input/js0``.

    Raises:
        TeleopError: the device cannot be opened (missing, no permission).
    """

    def __init__(self, path: str) -> None:
        self.path = path
        try:
            self._fd: int | None = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
        except OSError as error:
            msg = f"joystick_device {path}: cannot open ({error.strerror})"
            raise TeleopError(msg) from error
        self.name = self._ioctl_name()
        self.state = JoystickState(self._ioctl_count(_JSIOCGAXES), self._ioctl_count(_JSIOCGBUTTONS))
        self._pending = b""

    @property
    def is_open(self) -> bool:
        """False once the device has gone (unplugged) or was closed."""
        return self._fd is not None

    def read(self) -> int:
        """Read and apply every waiting event without blocking.

        Returns:
            The number of events applied.

        Raises:
            OSError: the device failed (e.g. ``ENODEV`` when unplugged) or its stream ended; the
                device is closed.
        """
        if self._fd is None:
            return 0
        applied = 0
        while True:
            try:
                chunk = os.read(self._fd, 64 * JS_EVENT_SIZE)
            except BlockingIOError:
                return applied
            except OSError:
                self.close()
                raise
            if not chunk:  # end of file (a FIFO's writer went away): the device is gone
                self.close()
                raise OSError(errno.ENODEV, "end of the event stream")
            events, self._pending = parse_js_events(chunk, self._pending)
            self.state.apply(events)
            applied += len(events)

    def close(self) -> None:
        """Close the device (idempotent)."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def _ioctl_count(self, request: int) -> int | None:
        try:
            answer = fcntl.ioctl(self._fd, request, b"\0")  # type: ignore[arg-type]
        except OSError as error:
            if error.errno in (errno.ENOTTY, errno.EINVAL):  # not a joystick device (e.g. a FIFO)
                return None
            raise
        return answer[0]

    def _ioctl_name(self) -> str:
        request = _JSIOCGNAME_BASE | (_NAME_LENGTH << 16)
        try:
            answer = fcntl.ioctl(self._fd, request, b"\0" * _NAME_LENGTH)  # type: ignore[arg-type]
        except OSError:
            return ""
        return answer.split(b"\0", 1)[0].decode("utf-8", "replace")
