"""The fused decode-to-histogram path, window by window, on small readable streams."""

from __future__ import annotations

import numpy as np
import pytest

from enavi_sync.codec.evt3 import CD_DTYPE, TRIGGER_DTYPE, Evt3Decoder
from enavi_sync.codec.evt3_encoder import encode_evt3
from enavi_sync.codec.pixel_map import PixelMap

WIDTH, HEIGHT = 64, 48
FULL = PixelMap.binned(WIDTH, HEIGHT, WIDTH, HEIGHT)


def _stream(events: list[tuple[int, int, int, int]], edges: list[tuple[int, int]] = ()) -> bytes:
    cd = np.zeros(len(events), CD_DTYPE)
    for i, row in enumerate(events):
        cd[i] = row
    triggers = np.zeros(len(edges), TRIGGER_DTYPE)
    for i, (t, value) in enumerate(edges):
        triggers[i] = (t, value, 0)
    return encode_evt3(cd, triggers)


def _histogram() -> np.ndarray:
    return np.zeros((HEIGHT, WIDTH, 2), np.uint16)


def test_window_end_is_inclusive_and_the_rest_waits_for_the_next_window() -> None:
    data = _stream([(100, 1, 1, 1), (200, 2, 1, 0), (201, 3, 1, 1), (300, 4, 1, 1)])
    decoder = Evt3Decoder(WIDTH, HEIGHT)
    decoder.push(data)
    first = _histogram()
    result = decoder.decode_window(first, FULL, end_t_us=200)
    assert result.complete
    assert result.events == 2
    assert result.end_t_us == 200
    assert first[1, 1, 0] == 1  # ON at t=100
    assert first[1, 2, 1] == 1  # OFF at t=200: the end microsecond is in
    assert first[1, 3].sum() == 0
    second = _histogram()
    result = decoder.decode_window(second, FULL, end_t_us=1000)
    assert second[1, 3, 0] == 1 and second[1, 4, 0] == 1
    assert result.events == 2
    assert not result.complete  # the input ran out before the time passed 1000


def test_a_window_whose_end_is_past_consumes_nothing() -> None:
    decoder = Evt3Decoder(WIDTH, HEIGHT)
    decoder.push(_stream([(500, 1, 1, 1), (900, 2, 2, 1)]))
    assert decoder.decode_window(_histogram(), FULL, end_t_us=600).complete
    result = decoder.decode_window(_histogram(), FULL, end_t_us=550)
    assert result.complete
    assert result.events == 0
    assert decoder.decode_window(_histogram(), FULL).events == 1


def test_a_rising_edge_ends_the_window_after_its_microsecond() -> None:
    events = [(100, 1, 1, 1), (150, 2, 1, 1), (150, 3, 1, 1), (151, 4, 1, 1), (400, 5, 1, 1)]
    data = _stream(events, edges=[(120, 0), (150, 1), (300, 0), (350, 1)])
    decoder = Evt3Decoder(WIDTH, HEIGHT)
    decoder.push(data)
    histogram = _histogram()
    result = decoder.decode_window(histogram, FULL, end_at_edge="rising")
    assert result.complete
    assert result.end_t_us == 150
    assert result.triggers.tolist() == [(120, 0, 0), (150, 1, 0)]
    assert result.closing_edge == 1
    assert result.events == 3  # t=100 and both events of t=150, which follow the edge
    assert histogram[1, 4].sum() == 0
    result = decoder.decode_window(_histogram(), FULL, end_at_edge="rising")
    assert result.end_t_us == 350
    assert result.events == 1  # t=151
    assert [edge[0] for edge in result.triggers.tolist()] == [300, 350]


def test_an_edge_found_before_the_input_ran_out_still_ends_the_window() -> None:
    data = _stream([(100, 1, 1, 1), (150, 2, 1, 1), (150, 3, 1, 1), (160, 4, 1, 1)], edges=[(150, 1)])
    words = np.frombuffer(data, "<u2")
    edge_at = int(np.flatnonzero((words >> 12) == 0xA)[0])
    decoder = Evt3Decoder(WIDTH, HEIGHT)
    histogram = _histogram()
    first = decoder.decode_window(histogram, FULL, end_at_edge="rising", data=words[: edge_at + 1])
    assert not first.complete
    assert first.closing_edge == 0
    assert first.end_t_us == 150
    second = decoder.decode_window(histogram, FULL, end_at_edge="rising", data=words[edge_at + 1 :])
    assert second.complete
    assert second.closing_edge is None  # reported once, by the call that met it
    assert second.end_t_us == 150
    assert first.events + second.events == 3
    assert histogram[1, 4].sum() == 0


def test_end_time_and_edge_together_take_the_earlier() -> None:
    data = _stream([(100, 1, 1, 1), (200, 2, 1, 1), (300, 3, 1, 1)], edges=[(250, 1)])
    decoder = Evt3Decoder(WIDTH, HEIGHT)
    decoder.push(data)
    result = decoder.decode_window(_histogram(), FULL, end_t_us=150, end_at_edge="rising")
    assert (result.end_t_us, result.events, result.closing_edge) == (150, 1, None)
    result = decoder.decode_window(_histogram(), FULL, end_t_us=1000, end_at_edge="rising")
    assert (result.end_t_us, result.events, result.closing_edge) == (250, 1, 0)


def test_windows_resume_mid_packet_and_add_up_to_the_whole() -> None:
    rng = np.random.default_rng(3)
    n = 5000
    cd = np.zeros(n, CD_DTYPE)
    cd["t"] = np.sort(rng.integers(0, 100_000, n))
    cd["x"] = rng.integers(0, WIDTH, n)
    cd["y"] = rng.integers(0, HEIGHT, n)
    cd["p"] = rng.integers(0, 2, n)
    edges = np.zeros(6, TRIGGER_DTYPE)
    edges["t"] = np.arange(6) * 16_667
    edges["value"] = 1
    data = encode_evt3(cd, edges)
    whole = _histogram()
    Evt3Decoder(WIDTH, HEIGHT).decode_window(whole, FULL, data=data)
    decoder = Evt3Decoder(WIDTH, HEIGHT)
    for start in range(0, len(data), 777):  # packets that start at arbitrary bytes
        decoder.push(data[start : start + 777])
    total = _histogram()
    ends = []
    while True:
        window = _histogram()
        result = decoder.decode_window(window, FULL, end_at_edge="rising")
        total += window
        if not result.complete:
            break
        ends.append(result.end_t_us)
        inside = cd[(cd["t"] <= result.end_t_us) & (cd["t"] > (ends[-2] if len(ends) > 1 else -1))]
        assert result.events == inside.size
    assert ends == edges["t"].tolist()
    assert np.array_equal(total, whole)


def test_channel_first_layout_and_a_crop() -> None:
    data = _stream([(10, 20, 30, 1), (10, 21, 30, 0), (10, 5, 5, 1)])
    columns = np.where((np.arange(WIDTH) >= 16) & (np.arange(WIDTH) < 32), (np.arange(WIDTH) - 16) // 2, -1)
    rows = np.where((np.arange(HEIGHT) >= 24) & (np.arange(HEIGHT) < 40), (np.arange(HEIGHT) - 24) // 2, -1)
    crop = PixelMap.separable(columns, rows, 8, 8)
    histogram = np.zeros((2, 8, 8), np.uint32)
    decoder = Evt3Decoder(WIDTH, HEIGHT)
    result = decoder.decode_window(histogram, crop, data=data)
    assert result.events == 2
    assert histogram[0, 3, 2] == 1  # ON at (20, 30) -> column 2, row 3
    assert histogram[1, 3, 2] == 1  # OFF at (21, 30) -> the same cell
    assert decoder.stats.unmapped_events == 1  # (5, 5) is outside the crop


def test_feed_after_an_unfinished_window_decodes_the_rest() -> None:
    data = _stream([(100, 1, 1, 1), (200, 2, 1, 1), (300, 3, 1, 1)])
    decoder = Evt3Decoder(WIDTH, HEIGHT)
    decoder.push(data)
    assert decoder.decode_window(_histogram(), FULL, end_t_us=150).events == 1
    assert decoder.stats.pending_bytes > 0
    cd, _ = decoder.feed()
    assert cd["t"].tolist() == [200, 300]
    assert decoder.stats.pending_bytes == 0


def test_push_copies_mutable_buffers() -> None:
    data = bytearray(_stream([(100, 1, 1, 1), (200, 2, 1, 1)]))
    decoder = Evt3Decoder(WIDTH, HEIGHT)
    decoder.push(data)
    data[:] = b"\x00" * len(data)  # the caller reuses its buffer
    assert decoder.decode_window(_histogram(), FULL).events == 2


@pytest.mark.parametrize("layout", ["hwc", "chw"])
def test_lut_map_counts_where_the_table_says(layout: str) -> None:
    data = _stream([(10, 3, 4, 1), (10, 4, 4, 0), (11, 63, 47, 1)])
    lut = np.full((HEIGHT, WIDTH), -1)
    lut[4, 3] = 5  # row 0, column 5 of a 3x6 output
    lut[4, 4] = 5
    lut[47, 63] = 17  # row 2, column 5
    histogram = np.zeros((3, 6, 2) if layout == "hwc" else (2, 3, 6), np.uint16)
    Evt3Decoder(WIDTH, HEIGHT).decode_window(histogram, PixelMap.from_lut(lut, 6, 3), data=data)
    on, off = (histogram[..., 0], histogram[..., 1]) if layout == "hwc" else (histogram[0], histogram[1])
    assert on[0, 5] == 1 and off[0, 5] == 1 and on[2, 5] == 1
    assert histogram.sum() == 3
