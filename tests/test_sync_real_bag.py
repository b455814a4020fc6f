"""The real EVT3 recording: windows between rising trigger edges hold exactly the bag's events."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader

from enavi_msgs_py import typestore
from enavi_sync.codec.event_packet import parse_event_packet, serialize_event_packet
from enavi_sync.codec.evt3 import Evt3Decoder
from enavi_sync.core.event_windows import EventWindower

# ARCHITECTURE.md, "Real data to test against".
OFF_EVENTS, ON_EVENTS = 218_291, 125_183
RISING_EDGES = 2_079


def _raw_packets(bag: Path) -> list[bytes]:
    with AnyReader([bag], default_typestore=typestore()) as reader:
        return [bytes(raw) for _, _, raw in reader.messages()]


def test_event_packet_reader_agrees_with_rosbags(real_evt3_bag: Path) -> None:
    store = typestore()
    for raw in _raw_packets(real_evt3_bag)[::25]:
        view = parse_event_packet(raw)
        message = store.deserialize_cdr(raw, "event_camera_msgs/msg/EventPacket")
        stamp = message.header.stamp.sec * 1_000_000_000 + message.header.stamp.nanosec
        assert (view.stamp_ns, view.seq, view.width, view.height) == (stamp, message.seq, 640, 480)
        assert (view.encoding, view.frame_id, view.time_base) == ("evt3", message.header.frame_id, 0)
        assert bytes(view.events) == message.events.tobytes()
        written = serialize_event_packet(
            stamp_ns=stamp, frame_id=view.frame_id, width=640, height=480, seq=view.seq, events=view.events
        )
        assert written == raw  # byte for byte what the driver's bag holds


def test_windows_between_rising_edges_hold_exactly_the_bags_events(real_evt3_bag: Path) -> None:
    packets = [parse_event_packet(raw).events for raw in _raw_packets(real_evt3_bag)]
    windower = EventWindower(event_size=(640, 480), output_size=(320, 240), edge="rising")
    rising: list[int] = []
    for events in packets:
        edges = windower.feed(events)
        rising += [int(t) for t in edges["t"][edges["value"] == 1]]
    assert len(rising) == RISING_EDGES

    reference = Evt3Decoder(640, 480)
    cd = np.concatenate([reference.feed(events)[0] for events in packets])
    assert cd.size == ON_EVENTS + OFF_EVENTS

    assert windower.start_us is not None
    start = windower.start_us - 1
    on = off = 0
    counts = []
    for end in rising:
        window = windower.take(start, end)
        inside = cd[(cd["t"] > start) & (cd["t"] <= end)]
        expected = np.zeros((240, 320, 2), np.int64)
        np.add.at(expected, (inside["y"] // 2, inside["x"] // 2, 1 - inside["p"].astype(np.int64)), 1)
        np.testing.assert_array_equal(window.histogram, expected, err_msg=f"window ({start}, {end}]")
        on += int(window.histogram[..., 0].sum())
        off += int(window.histogram[..., 1].sum())
        counts.append(window.event_count)
        start = end
    after = cd[cd["t"] > rising[-1]]
    assert windower.events_after_last_window() == after.size
    assert sum(counts) + after.size == ON_EVENTS + OFF_EVENTS
    assert on + int(after["p"].sum()) == ON_EVENTS
    assert off + int((after["p"] == 0).sum()) == OFF_EVENTS
    assert windower.events_discarded == 0 and windower.events_between_windows == 0
