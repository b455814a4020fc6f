"""The Linux joystick API reader: struct js_event parsing, state, and reading a real file stream."""

from __future__ import annotations

import os
import struct
from pathlib import Path

import pytest

from enavi_teleop.core import TeleopError
from enavi_teleop.joystick_device import (
    JS_EVENT_AXIS,
    JS_EVENT_BUTTON,
    JS_EVENT_INIT,
    JoystickDevice,
    JoystickState,
    JsEvent,
    parse_js_events,
)


def js_event(time_ms: int, value: int, kind: int, number: int) -> bytes:
    """One struct js_event as the kernel writes it (native byte order: little-endian here)."""
    return struct.pack("<IhBB", time_ms, value, kind, number)


def test_the_layout_is_that_of_linux_joystick_h() -> None:
    # 0x01020304 ms, value -2 (0xfffe), axis, number 7 — laid out field by field.
    raw = bytes([0x04, 0x03, 0x02, 0x01, 0xFE, 0xFF, 0x02, 0x07])
    events, rest = parse_js_events(raw)
    assert events == [JsEvent(time_ms=0x01020304, value=-2, type=JS_EVENT_AXIS, number=7)]
    assert rest == b""


def test_partial_records_are_carried_to_the_next_chunk() -> None:
    stream = js_event(10, 1, JS_EVENT_BUTTON, 3) + js_event(11, -32767, JS_EVENT_AXIS, 1)
    first, pending = parse_js_events(stream[:11])
    assert [e.number for e in first] == [3]
    assert len(pending) == 3
    second, pending = parse_js_events(stream[11:], pending)
    assert second == [JsEvent(11, -32767, JS_EVENT_AXIS, 1)]
    assert pending == b""
    assert parse_js_events(b"") == ([], b"")


def test_state_follows_the_joy_sign_convention_and_init_events() -> None:
    state = JoystickState(axis_count=8, button_count=11)
    state.apply(
        [
            JsEvent(0, 0, JS_EVENT_AXIS | JS_EVENT_INIT, 0),
            JsEvent(0, -32767, JS_EVENT_AXIS | JS_EVENT_INIT, 2),  # LT at rest
            JsEvent(0, 1, JS_EVENT_BUTTON | JS_EVENT_INIT, 4),
            JsEvent(5, -32767, JS_EVENT_AXIS, 1),  # left stick pushed fully forward
            JsEvent(6, -16384, JS_EVENT_AXIS, 3),  # right stick half left
            JsEvent(7, -32768, JS_EVENT_AXIS, 0),  # the extreme value still reads within [-1, 1]
        ]
    )
    assert JsEvent(0, 0, JS_EVENT_AXIS | JS_EVENT_INIT, 0).is_init
    assert state.axes[1] == pytest.approx(1.0)
    assert state.axes[3] == pytest.approx(0.5, abs=1e-4)
    assert state.axes[2] == pytest.approx(1.0)
    assert state.axes[0] == 1.0
    assert state.buttons[4] == 1
    state.apply([JsEvent(8, 0, JS_EVENT_BUTTON, 4)])
    assert state.buttons[4] == 0


def test_numbers_beyond_known_counts_are_ignored_and_counted() -> None:
    state = JoystickState(axis_count=2, button_count=2)
    state.apply(
        [JsEvent(0, 100, JS_EVENT_AXIS, 5), JsEvent(0, 1, JS_EVENT_BUTTON, 2), JsEvent(0, 1, 0x04, 0)]
    )
    assert state.axes == [0.0, 0.0]
    assert state.buttons == [0, 0]
    assert state.ignored_events == 3


def test_unknown_counts_grow_with_the_numbers_seen() -> None:
    state = JoystickState()
    state.apply([JsEvent(0, 1, JS_EVENT_BUTTON, 5), JsEvent(0, 32767, JS_EVENT_AXIS, 2)])
    assert state.buttons == [0, 0, 0, 0, 0, 1]
    assert state.axes == [0.0, 0.0, pytest.approx(-1.0)]


def test_device_reads_a_fifo_without_blocking(tmp_path: Path) -> None:
    fifo = tmp_path / "js0"
    os.mkfifo(fifo)
    device = JoystickDevice(str(fifo))  # a FIFO answers no joystick ioctl: counts grow
    writer = os.open(fifo, os.O_WRONLY)
    try:
        assert device.read() == 0
        payload = js_event(1, 1, JS_EVENT_BUTTON | JS_EVENT_INIT, 4) + js_event(2, -32767, JS_EVENT_AXIS, 1)
        os.write(writer, payload[:5])
        assert device.read() == 0  # only part of a record so far
        os.write(writer, payload[5:])
        assert device.read() == 2
        assert device.state.buttons[4] == 1
        assert device.state.axes[1] == pytest.approx(1.0)
        assert device.name == ""
    finally:
        os.close(writer)
    with pytest.raises(OSError, match="end of the event stream"):
        device.read()  # the writer went away: to the reader, the device is gone
    assert not device.is_open
    device.close()


def test_a_missing_device_is_refused_in_one_line(tmp_path: Path) -> None:
    with pytest.raises(
        TeleopError, match=r"^joystick_device .*js9: cannot open \(No such file or directory\)$"
    ):
        JoystickDevice(str(tmp_path / "js9"))
