"""Event windows from EVT3 packets: exactly the events of (start, end], however the stream is cut."""

from __future__ import annotations

import numpy as np
import pytest

from enavi_sync.codec.evt3 import CD_DTYPE, TRIGGER_DTYPE
from enavi_sync.codec.evt3_encoder import encode_evt3
from enavi_sync.core.event_windows import EventWindower

WIDTH, HEIGHT = 64, 48
OUT = (32, 24)
T0_US = 3_000_000
PERIOD_US = 33_333


def _stream(seconds: float = 0.6, rate_hz: float = 400_000.0, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    count = int(seconds * rate_hz)
    cd = np.zeros(count, dtype=CD_DTYPE)
    cd["t"] = np.sort(rng.integers(T0_US, T0_US + int(seconds * 1e6), count))
    cd["x"] = rng.integers(0, WIDTH, count)
    cd["y"] = rng.integers(0, HEIGHT, count)
    cd["p"] = rng.integers(0, 2, count)
    rising = np.arange(T0_US + 10_000, T0_US + int(seconds * 1e6) - 20_000, PERIOD_US)
    triggers = np.zeros(2 * rising.size, dtype=TRIGGER_DTYPE)
    triggers["t"][0::2] = rising
    triggers["value"][0::2] = 1
    triggers["t"][1::2] = rising + PERIOD_US // 2
    return cd, triggers


def _reference(cd: np.ndarray, start_us: int, end_us: int) -> np.ndarray:
    inside = cd[(cd["t"] > start_us) & (cd["t"] <= end_us)]
    histogram = np.zeros((OUT[1], OUT[0], 2), np.int64)
    np.add.at(histogram, (inside["y"] // 2, inside["x"] // 2, 1 - inside["p"].astype(np.int64)), 1)
    return histogram


def _packets(data: bytes, seed: int) -> list[bytes]:
    rng = np.random.default_rng(seed)
    cuts = np.sort(rng.integers(0, len(data), len(data) // 3000))
    return [data[a:b] for a, b in zip([0, *cuts], [*cuts, len(data)], strict=True)]


@pytest.mark.parametrize("seed", [0, 1])
def test_windows_between_rising_edges_hold_exactly_their_events(seed: int) -> None:
    cd, triggers = _stream(seed=seed)
    windower = EventWindower(event_size=(WIDTH, HEIGHT), output_size=OUT, edge="rising")
    edges = []
    for packet in _packets(encode_evt3(cd, triggers), seed):  # packets cut at arbitrary bytes
        found = windower.feed(packet)
        edges += [int(t) for t, value in zip(found["t"], found["value"], strict=True) if value == 1]
    assert edges == triggers["t"][0::2].tolist()
    start = windower.start_us - 1
    total = 0
    for end in edges:
        window = windower.take(start, end)
        np.testing.assert_array_equal(window.histogram, _reference(cd, start, end))
        assert window.event_count == _reference(cd, start, end).sum()
        total += window.event_count
        start = end
    assert total + windower.events_after_last_window() == cd.size


def test_windows_ending_between_edges_are_split_exactly() -> None:
    cd, triggers = _stream(seed=2)
    windower = EventWindower(
        event_size=(WIDTH, HEIGHT), output_size=OUT, edge="rising", segment_max_us=20_000
    )
    packets = _packets(encode_evt3(cd, triggers), 2)
    # Ends that are not edges (filled-in triggers, host-time windows), some two in one segment.
    ends = [T0_US + 5_000, T0_US + 21_000, T0_US + 29_000, T0_US + 43_343, T0_US + 200_001, T0_US + 201_000]
    start = windower.start_us
    taken = []
    for packet in packets:
        windower.feed(packet)
        if start is None:
            start = windower.start_us - 1
        while ends and windower.ready(ends[0]):
            taken.append((start, ends[0], windower.take(start, ends[0])))
            start = ends.pop(0)
    assert not ends
    for begin, end, window in taken:
        np.testing.assert_array_equal(window.histogram, _reference(cd, begin, end))


def test_fixed_duration_windows_leave_the_gaps_out_and_count_them() -> None:
    cd, triggers = _stream(seed=3)
    windower = EventWindower(event_size=(WIDTH, HEIGHT), output_size=OUT, edge="rising")
    for packet in _packets(encode_evt3(cd, triggers), 3):
        windower.feed(packet)
    total = 0
    for end in triggers["t"][0::2]:
        window = windower.take(int(end) - 10_000, int(end))
        np.testing.assert_array_equal(window.histogram, _reference(cd, int(end) - 10_000, int(end)))
        total += window.event_count
    first_start = int(triggers["t"][0]) - 10_000
    before = int(np.count_nonzero(cd["t"] <= first_start))
    assert windower.events_discarded == before
    assert total + windower.events_between_windows + before + windower.events_after_last_window() == cd.size


def test_counts_clip_at_65535_and_the_clip_is_counted() -> None:
    count = 70_000
    cd = np.zeros(count, dtype=CD_DTYPE)
    cd["t"] = T0_US + np.arange(count) // 100
    cd["x"], cd["y"], cd["p"] = 5, 7, 1
    windower = EventWindower(event_size=(WIDTH, HEIGHT), output_size=OUT, edge=None, segment_max_us=100)
    windower.feed(encode_evt3(cd, np.zeros(0, TRIGGER_DTYPE)) + encode_evt3(cd[:0]))
    windower.feed(encode_evt3(np.array([(T0_US + 10_000, 0, 0, 0)], dtype=CD_DTYPE)))
    window = windower.take(T0_US - 1, T0_US + 800)
    assert window.histogram[3, 2, 0] == 65535 and window.clipped_bins == 1
    assert window.event_count == count
