"""EVT 3.0 codec properties against a plain-Python reference decoder (hypothesis).

The reference below is the decoding rules of ``enavi_sync.codec.evt3`` written as simply as possible,
one word at a time; the numba kernels must agree with it on any word sequence, including
hostile ones, split anywhere, decoded to arrays, scanned, or counted into histograms window by
window.
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from enavi_sync.codec.evt3 import CD_DTYPE, TRIGGER_DTYPE, Evt3Decoder
from enavi_sync.codec.evt3_encoder import Evt3Encoder, encode_evt3, readout_order
from enavi_sync.codec.pixel_map import PixelMap

SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@dataclasses.dataclass
class Reference:
    """EVT 3.0 decoding, one word at a time, as the module docstring states the rules."""

    width: int
    height: int
    started: bool = False
    high: int = 0
    loops: int = 0
    t: int = 0
    y: int = 0
    base: int = 0
    pol: int = 0
    edge_limit: int | None = None  # window end found at a trigger edge
    skipped: int = 0
    out_of_bounds: int = 0
    backwards: int = 0

    def time_after(self, word: int) -> int | None:
        """The time a word would set (TIME_LOW / TIME_HIGH), without applying it."""
        kind, payload = word >> 12, word & 0xFFF
        if not self.started:
            return None
        if kind == 0x6:
            return (self.loops << 24) | (self.high << 12) | payload
        if kind == 0x8:
            loops = self.loops + (1 if self.high >= payload + 2048 else 0)
            low = (self.t & 0xFFF) if payload == self.high else 0
            return (loops << 24) | (payload << 12) | low
        return None

    def step(self, word: int) -> list[tuple[str, int, int, int, int]]:
        """Apply one word; return what it emitted: ("cd", t, x, y, p) / ("trigger", t, value, id, 0)."""
        kind, payload = word >> 12, word & 0xFFF
        if not self.started:
            if kind == 0x8:
                self.started, self.high, self.t = True, payload, payload << 12
            else:
                self.skipped += 1
            return []
        emitted: list[tuple[str, int, int, int, int]] = []
        new_t = self.time_after(word)
        if new_t is not None:
            if new_t < self.t:
                self.backwards += 1
            if kind == 0x8:
                if self.high >= payload + 2048:
                    self.loops += 1
                self.high = payload
            self.t = new_t
        elif kind == 0x0:
            self.y = payload & 0x7FF
        elif kind == 0x2:
            emitted += self._event(payload & 0x7FF, payload >> 11)
        elif kind == 0x3:
            self.base, self.pol = payload & 0x7FF, payload >> 11
        elif kind in (0x4, 0x5):
            bits = 12 if kind == 0x4 else 8
            for k in range(bits):
                if (payload >> k) & 1:
                    emitted += self._event(self.base + k, self.pol)
            self.base += bits
        elif kind == 0xA:
            emitted.append(("trigger", self.t, payload & 1, (payload >> 8) & 0xF, 0))
        return emitted

    def _event(self, x: int, p: int) -> list[tuple[str, int, int, int, int]]:
        if x < self.width and self.y < self.height:
            return [("cd", self.t, x, self.y, p)]
        self.out_of_bounds += 1
        return []


def reference_decode(words: list[int], width: int, height: int) -> tuple[np.ndarray, np.ndarray, Reference]:
    ref = Reference(width, height)
    cd, triggers = [], []
    for word in words:
        for item in ref.step(word):
            (cd if item[0] == "cd" else triggers).append(item[1:])
    cd_array = np.zeros(len(cd), CD_DTYPE)
    for i, (t, x, y, p, *_rest) in enumerate(cd):
        cd_array[i] = (t, x, y, p)
    trigger_array = np.zeros(len(triggers), TRIGGER_DTYPE)
    for i, (t, value, channel, _) in enumerate(triggers):
        trigger_array[i] = (t, value, channel)
    return cd_array, trigger_array, ref


def _payload(kind: int) -> st.SearchStrategy[int]:
    return st.integers(0, 0xFFF).map(lambda payload: (kind << 12) | payload)


def _small_coordinate(kind: int, limit: int) -> st.SearchStrategy[int]:
    # Mostly in bounds of a small sensor, sometimes not, polarity/system bit random.
    return st.tuples(st.integers(0, limit), st.integers(0, 1)).map(
        lambda v: (kind << 12) | (v[1] << 11) | v[0]
    )


WORDS = st.lists(
    st.one_of(
        _small_coordinate(0x0, 40),  # ADDR_Y
        _small_coordinate(0x2, 40),  # ADDR_X
        _small_coordinate(0x2, 40),
        _small_coordinate(0x3, 40),  # VECT_BASE_X
        _payload(0x4),  # VECT_12
        _payload(0x5),  # VECT_8
        st.integers(0, 40).map(lambda low: 0x6000 | low),  # TIME_LOW, small: steps back happen
        _payload(0x6),
        st.sampled_from([0x8000, 0x8001, 0x8002, 0x8FFF, 0x8800, 0x8400]),  # TIME_HIGH, wraps
        st.sampled_from([0xA000, 0xA001, 0xA600, 0xA601]),  # EXT_TRIGGER
        st.integers(0, 0xFFFF),  # anything, unknown codes included
    ),
    max_size=300,
)


def _as_input(piece: bytes, form: int) -> object:
    if form == 1:
        return bytearray(piece)
    if form == 2:
        return memoryview(piece)
    if form == 3:
        return np.frombuffer(piece, np.uint8)
    if form == 4 and len(piece) % 2 == 0:
        return np.frombuffer(piece, "<u2").copy()
    return piece


def _check_stats_consistent(decoder: Evt3Decoder, cd: np.ndarray, triggers: np.ndarray, n_bytes: int) -> None:
    stats = decoder.stats
    assert stats.bytes_fed == n_bytes
    assert stats.words == n_bytes // 2
    assert stats.words == stats.skipped_words + sum(stats.words_by_type.values())
    assert stats.cd_events == cd.size
    assert stats.trigger_edges == triggers.size
    assert stats.pending_bytes == n_bytes % 2


@SETTINGS
@given(words=WORDS, width=st.integers(1, 48), height=st.integers(1, 48))
def test_any_word_sequence_decodes_as_the_reference(words: list[int], width: int, height: int) -> None:
    data = np.array(words, dtype="<u2").tobytes()
    decoder = Evt3Decoder(width, height)
    cd, triggers = decoder.feed(data)
    ref_cd, ref_triggers, ref = reference_decode(words, width, height)
    assert np.array_equal(cd, ref_cd)
    assert np.array_equal(triggers, ref_triggers)
    stats = decoder.stats
    assert stats.skipped_words == ref.skipped
    assert stats.out_of_bounds == ref.out_of_bounds
    assert stats.time_backwards == ref.backwards
    assert stats.time_loops == ref.loops
    assert stats.time_us == (ref.t if ref.started else None)
    _check_stats_consistent(decoder, cd, triggers, len(data))
    assert np.all(cd["x"] < width)
    assert np.all(cd["y"] < height)


@SETTINGS
@given(
    words=WORDS,
    cuts=st.lists(st.integers(0, 600), max_size=12),
    forms=st.lists(st.integers(0, 4), min_size=13, max_size=13),
    odd_tail=st.booleans(),
)
def test_splitting_at_any_byte_gives_the_whole_buffer_result(
    words: list[int], cuts: list[int], forms: list[int], odd_tail: bool
) -> None:
    data = np.array(words, dtype="<u2").tobytes() + (b"\xa6" if odd_tail else b"")
    whole = Evt3Decoder(40, 30)
    whole_cd, whole_triggers = whole.feed(data)
    bounds = sorted({min(c, len(data)) for c in cuts} | {0, len(data)})
    decoder = Evt3Decoder(40, 30)
    parts = [
        decoder.feed(_as_input(data[a:b], forms[i])) for i, (a, b) in enumerate(itertools.pairwise(bounds))
    ]
    cd = np.concatenate([whole_cd[:0], *[p[0] for p in parts]])
    triggers = np.concatenate([whole_triggers[:0], *[p[1] for p in parts]])
    assert np.array_equal(cd, whole_cd)
    assert np.array_equal(triggers, whole_triggers)
    assert decoder.stats == whole.stats


@SETTINGS
@given(words=WORDS, cuts=st.lists(st.integers(0, 600), max_size=6))
def test_trigger_scan_matches_feed(words: list[int], cuts: list[int]) -> None:
    data = np.array(words, dtype="<u2").tobytes()
    fed = Evt3Decoder(40, 30)
    _, triggers = fed.feed(data)
    scanned = Evt3Decoder(40, 30)
    bounds = sorted({min(c, len(data)) for c in cuts} | {0, len(data)})
    found = [scanned.scan_triggers(data[a:b]) for a, b in itertools.pairwise(bounds)]
    assert np.array_equal(np.concatenate([triggers[:0], *found]), triggers)
    assert scanned.stats == fed.stats


# Streams whose rows stay on the sensor: the scan's block path (masks and bit counts), not its
# word-by-word fallback for rows outside. Triggers are frequent, so that some blocks hold more
# possible edges than the scan's output has room for.
ON_SENSOR_WORDS = st.lists(
    st.one_of(
        _small_coordinate(0x0, 29),  # ADDR_Y inside 30 rows
        _small_coordinate(0x2, 60),  # ADDR_X, inside 40 columns or not
        _small_coordinate(0x2, 60),
        _small_coordinate(0x3, 60),  # VECT_BASE_X
        _payload(0x4),
        _payload(0x5),
        st.integers(0, 6).map(lambda low: 0x6000 | low),  # TIME_LOW: repeats and steps back
        st.integers(0, 6).map(lambda low: 0x6000 | low),
        _payload(0x6),
        st.sampled_from([0x8000, 0x8001, 0x8FFF, 0x8800]),  # TIME_HIGH: re-sent, new, wraps
        st.sampled_from([0x8000, 0x8000, 0x8000, 0x8001]),
        st.sampled_from([0xA000, 0xA001, 0xA601]),  # EXT_TRIGGER
        st.sampled_from([0x1000, 0x7123, 0xB001, 0xE014, 0xF555]),  # other and unknown codes
    ),
    min_size=64,
    max_size=700,
)


@SETTINGS
@given(words=ON_SENSOR_WORDS, cuts=st.lists(st.integers(0, 1400), max_size=6))
def test_trigger_scan_matches_feed_when_rows_stay_on_the_sensor(words: list[int], cuts: list[int]) -> None:
    data = np.array(words, dtype="<u2").tobytes()
    fed = Evt3Decoder(40, 30)
    _, triggers = fed.feed(data)
    scanned = Evt3Decoder(40, 30)
    bounds = sorted({min(c, len(data)) for c in cuts} | {0, len(data)})
    found = [scanned.scan_triggers(data[a:b]) for a, b in itertools.pairwise(bounds)]
    assert np.array_equal(np.concatenate([triggers[:0], *found]), triggers)
    assert scanned.stats == fed.stats


@st.composite
def event_streams(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray]:
    """Events in stream order: row runs (vectors), single events, small steps back, wraps."""
    t = draw(st.sampled_from([0, 5_000, (1 << 24) - 3_000, (3 << 24) - 50]))
    t_start = t
    running_max = t
    rows = []
    for _ in range(draw(st.integers(0, 25))):
        step = draw(st.one_of(st.integers(0, 3), st.integers(0, 20_000), st.integers(-6, -1)))
        candidate = t + step
        if candidate < running_max and (
            candidate < 0 or running_max - candidate > (1 << 22) or candidate >> 24 != running_max >> 24
        ):
            candidate = running_max
        t = candidate
        running_max = max(running_max, t)
        y = draw(st.integers(0, 719))
        p = draw(st.integers(0, 1))
        x0 = draw(st.integers(0, 1279))
        length = draw(st.sampled_from([1, 1, 2, 5, 12, 32, 40]))
        xs = [x for x in range(x0, x0 + length) if x < 1280 and draw(st.integers(0, 4)) > 0]
        rows += [(t, x, y, p) for x in xs]
    cd = np.zeros(len(rows), CD_DTYPE)
    for i, row in enumerate(rows):
        cd[i] = row
    edge_times = sorted(draw(st.lists(st.integers(max(0, t_start - 100), running_max + 100), max_size=6)))
    triggers = np.zeros(len(edge_times), TRIGGER_DTYPE)
    for i, edge_t in enumerate(edge_times):
        triggers[i] = (edge_t, draw(st.integers(0, 1)), draw(st.integers(0, 15)))
    return cd, triggers


@SETTINGS
@given(
    stream=event_streams(),
    period=st.sampled_from([0, 16, 1000]),
    vector_min=st.sampled_from([0, 1, 4]),
    erc=st.booleans(),
    chunks=st.integers(1, 4),
)
def test_encode_then_decode_gives_the_events_back(
    stream: tuple[np.ndarray, np.ndarray], period: int, vector_min: int, erc: bool, chunks: int
) -> None:
    cd, triggers = stream
    encoder = Evt3Encoder(time_high_period_us=period, vector_min_events=vector_min, erc_counters=erc)
    # Streamed in pieces: each edge goes with the piece holding the first event not before it,
    # which is where a one-call encoding would put it.
    bounds = np.linspace(0, cd.size, chunks + 1).astype(int)
    first_not_before = [next((i for i in range(cd.size) if cd["t"][i] >= t), cd.size) for t in triggers["t"]]
    owner = np.minimum(np.searchsorted(bounds, first_not_before, side="right") - 1, chunks - 1)
    data = b"".join(
        encoder.encode(cd[bounds[k] : bounds[k + 1]], triggers[owner == k]) for k in range(chunks)
    )
    decoder = Evt3Decoder(1280, 720)
    got_cd, got_triggers = decoder.feed(data)
    assert np.array_equal(got_cd, cd)
    assert np.array_equal(got_triggers, triggers)
    assert decoder.stats.skipped_words == 0
    assert decoder.stats.unknown_words == 0


def test_encoder_writes_evk4_words() -> None:
    cd = np.zeros(3, CD_DTYPE)
    cd[0] = (100, 5, 5, 1)
    cd[1] = (100_100, 6, 5, 0)  # 100 ms of idle time in between
    cd[2] = (100_100, 7, 5, 0)
    triggers = np.zeros(1, TRIGGER_DTYPE)
    triggers[0] = (50_000, 1, 0)
    words = np.frombuffer(encode_evt3(cd, triggers, erc_counters=True), "<u2")
    kinds = words >> 12
    # A TIME_HIGH every 16 µs through the idle time, as the EVK4 sends them.
    assert abs(int(np.count_nonzero(kinds == 0x8)) - 100_000 // 16) <= 2
    assert np.count_nonzero(kinds == 0xA) == 1
    others = words[kinds == 0xE] & 0xFFF
    assert set(others.tolist()) == {0x014, 0x016}
    assert np.count_nonzero(kinds == 0xF) == 2 * others.size


def test_readout_order_sorts_by_time_row_polarity_x() -> None:
    cd = np.zeros(4, CD_DTYPE)
    cd[0], cd[1], cd[2], cd[3] = (2, 1, 1, 0), (1, 9, 3, 1), (1, 2, 3, 0), (1, 8, 3, 1)
    assert readout_order(cd).tolist() == [(1, 2, 3, 0), (1, 8, 3, 1), (1, 9, 3, 1), (2, 1, 1, 0)]


# --- the fused histogram path ------------------------------------------------------------------


def _reference_map(kind: str, width: int, height: int, seed: int) -> tuple[PixelMap, np.ndarray]:
    """A pixel map and the same mapping as a (height, width) table of flat output cells or -1."""
    rng = np.random.default_rng(seed)
    if kind == "binned":
        out_w, out_h = width // 2, height // 2
        cells = (np.arange(height)[:, None] // 2) * out_w + np.arange(width)[None, :] // 2
        return PixelMap.binned(width, height, out_w, out_h), cells
    out_w, out_h = 7, 5
    if kind == "separable":
        columns = rng.integers(-1, out_w, width)
        rows = rng.integers(-1, out_h, height)
        cells = np.where(
            (rows[:, None] >= 0) & (columns[None, :] >= 0), rows[:, None] * out_w + columns[None, :], -1
        )
        return PixelMap.separable(columns, rows, out_w, out_h), cells
    lut = rng.integers(-1, out_w * out_h, (height, width))
    return PixelMap.from_lut(lut, out_w, out_h), lut


def _reference_histogram(cd: np.ndarray, cells: np.ndarray, n_cells: int) -> np.ndarray:
    hist = np.zeros((n_cells, 2), np.int64)
    cell = cells[cd["y"].astype(np.intp), cd["x"].astype(np.intp)] if cd.size else np.zeros(0, np.intp)
    keep = cell >= 0
    np.add.at(hist, (cell[keep], 1 - cd["p"][keep].astype(np.intp)), 1)
    return hist


def _as_cells(histogram: np.ndarray, channels_last: bool) -> np.ndarray:
    flat = histogram.reshape(-1, 2) if channels_last else histogram.reshape(2, -1).T
    return flat.astype(np.int64)


@SETTINGS
@given(
    words=WORDS,
    map_kind=st.sampled_from(["binned", "separable", "lut"]),
    channels_last=st.booleans(),
    dtype=st.sampled_from([np.uint16, np.uint32]),
    window_ends=st.lists(st.integers(0, 1 << 25), max_size=5),
    edge=st.sampled_from([None, "rising", "falling", "any"]),
    cuts=st.lists(st.integers(0, 600), max_size=5),
    seed=st.integers(0, 1000),
)
def test_fused_windows_match_the_reference(
    words: list[int],
    map_kind: str,
    channels_last: bool,
    dtype: type,
    window_ends: list[int],
    edge: str | None,
    cuts: list[int],
    seed: int,
) -> None:
    width, height = 40, 30
    pixel_map, cells = _reference_map(map_kind, width, height, seed)
    n_cells = pixel_map.out_width * pixel_map.out_height
    shape = (
        (pixel_map.out_height, pixel_map.out_width, 2)
        if channels_last
        else (2, pixel_map.out_height, pixel_map.out_width)
    )
    data = np.array(words, dtype="<u2").tobytes()
    decoder = Evt3Decoder(width, height)
    bounds = sorted({min(c, len(data)) for c in cuts} | {0, len(data)})
    for a, b in itertools.pairwise(bounds):
        decoder.push(data[a:b])

    ref = Reference(width, height)
    position = 0
    ends = [*sorted(window_ends), None]
    for end in ends:
        histogram = np.zeros(shape, dtype)
        result = decoder.decode_window(histogram, pixel_map, end_t_us=end, end_at_edge=edge)
        # The reference window: consume words until one would set the time beyond the limit.
        expected_cd, expected_triggers, closing = [], [], None
        while position < len(words) and not ref.started:
            ref.step(words[position])
            position += 1
        limit = min(
            end if end is not None else 1 << 62, ref.edge_limit if ref.edge_limit is not None else 1 << 62
        )
        complete = ref.started and ref.t > limit
        while not complete and position < len(words):
            new_t = ref.time_after(words[position])
            if new_t is not None and new_t > limit:
                complete = True
                break
            for item in ref.step(words[position]):
                if item[0] == "cd":
                    expected_cd.append(item[1:])
                else:
                    expected_triggers.append(item[1:4])
                    if edge == "any" or (edge is not None and (edge == "rising") == bool(item[2])):
                        limit = min(limit, item[1])
                        ref.edge_limit = limit
                        if closing is None:
                            closing = len(expected_triggers) - 1
            position += 1
        if complete:
            ref.edge_limit = None
        expected = np.zeros(len(expected_cd), CD_DTYPE)
        for i, row in enumerate(expected_cd):
            expected[i] = row
        assert result.complete == complete
        assert result.closing_edge == closing
        assert [tuple(r) for r in result.triggers.tolist()] == expected_triggers
        want = _reference_histogram(expected, cells, n_cells)
        assert np.array_equal(_as_cells(histogram, channels_last), want)
        assert result.events == int(want.sum())
    stats = decoder.stats
    assert stats.out_of_bounds == ref.out_of_bounds
    assert stats.time_backwards == ref.backwards
    assert stats.words == position  # consumed words; the rest waits for the next window
    assert stats.pending_bytes == 2 * (len(words) - position)


@SETTINGS
@given(stream=event_streams(), n_windows=st.integers(1, 6), cut=st.integers(0, 10_000))
def test_fused_window_is_the_histogram_of_events_in_t0_t1(
    stream: tuple[np.ndarray, np.ndarray], n_windows: int, cut: int
) -> None:
    """For streams whose time never steps back: window (t0, t1] holds exactly those events."""
    cd, triggers = stream
    cd = cd[np.argsort(cd["t"], kind="stable")]
    data = encode_evt3(cd, triggers)
    width, height = 1280, 720
    pixel_map = PixelMap.binned(width, height, 320, 180)
    cells = (np.arange(height)[:, None] // 4) * 320 + np.arange(width)[None, :] // 4
    t_last = int(cd["t"].max()) if cd.size else 0
    ends = np.linspace(0, t_last + 10, n_windows).astype(np.int64)
    decoder = Evt3Decoder(width, height)
    decoder.push(data[:cut])
    decoder.push(data[cut:])
    t0 = -1
    for t1 in ends:
        histogram = np.zeros((180, 320, 2), np.uint16)
        result = decoder.decode_window(histogram, pixel_map, end_t_us=int(t1))
        inside = cd[(cd["t"] > t0) & (cd["t"] <= t1)]
        assert np.array_equal(_as_cells(histogram, True), _reference_histogram(inside, cells, 320 * 180))
        assert result.events == inside.size
        t0 = int(t1)


# --- hostile input ----------------------------------------------------------------------------------


@settings(max_examples=100, deadline=None)
@given(data=st.binary(max_size=4000), width=st.integers(1, 2048), height=st.integers(1, 2048))
def test_random_bytes_never_break_the_decoder(data: bytes, width: int, height: int) -> None:
    decoder = Evt3Decoder(width, height)
    cd, triggers = decoder.feed(data)
    _check_stats_consistent(decoder, cd, triggers, len(data))
    assert np.all(cd["x"] < width)
    assert np.all(cd["y"] < height)
    histogram = np.zeros((8, 8, 2), np.uint16)
    again = Evt3Decoder(width, height)
    result = again.decode_window(
        histogram, PixelMap.separable(np.arange(width) % 8, np.arange(height) % 8, 8, 8), data=data
    )
    assert result.events == cd.size == int(histogram.sum())


def test_a_megabyte_of_noise_is_counted_not_trusted() -> None:
    data = np.random.default_rng(7).integers(0, 256, 1 << 20, dtype=np.uint8).tobytes()
    decoder = Evt3Decoder(1280, 720)
    cd, triggers = decoder.feed(data)
    _check_stats_consistent(decoder, cd, triggers, len(data))
    stats = decoder.stats
    assert stats.unknown_words > 0
    assert stats.out_of_bounds > 0  # 11-bit addresses beyond 1280 x 720
    assert stats.time_backwards > 0
    assert np.all(cd["x"] < 1280)
    assert np.all(cd["y"] < 720)


@pytest.mark.parametrize("size", [(1280, 720), (2048, 2048)])
def test_a_megabyte_of_noise_scans_as_it_decodes(size: tuple[int, int]) -> None:
    """Rows off the sensor (1280 x 720) or never (2048 x 2048, the recorder's scanner)."""
    data = np.random.default_rng(8).integers(0, 256, 1 << 20, dtype=np.uint8).tobytes()
    fed = Evt3Decoder(*size)
    _, triggers = fed.feed(data)
    scanned = Evt3Decoder(*size)
    found = [scanned.scan_triggers(data[start : start + 4099]) for start in range(0, len(data), 4099)]
    assert np.array_equal(np.concatenate(found), triggers)
    assert triggers.size > 1000
    assert scanned.stats == fed.stats


def test_empty_and_odd_inputs() -> None:
    decoder = Evt3Decoder(64, 64)
    cd, triggers = decoder.feed(b"")
    assert cd.dtype == CD_DTYPE and cd.size == 0
    assert triggers.dtype == TRIGGER_DTYPE and triggers.size == 0
    data = np.array([0x8001, 0x6005, 0x0003, 0x2804], "<u2").tobytes()
    for byte in data:  # one byte at a time: every other call completes a word
        cd_piece, _ = decoder.feed(bytes([byte]))
        cd = np.concatenate([cd, cd_piece])
    assert cd.tolist() == [((1 << 12) | 5, 4, 3, 1)]
    assert decoder.stats.pending_bytes == 0


def test_uint16_histogram_saturates_uint32_does_not() -> None:
    words = np.array([0x8000, 0x6001, 0x0002] + [0x2803] * 70_000, "<u2").tobytes()
    pixel_map = PixelMap.binned(16, 16, 16, 16)
    small = np.zeros((16, 16, 2), np.uint16)
    large = np.zeros((16, 16, 2), np.uint32)
    Evt3Decoder(16, 16).decode_window(small, pixel_map, data=words)
    result = Evt3Decoder(16, 16).decode_window(large, pixel_map, data=words)
    assert small[2, 3, 0] == 65_535
    assert large[2, 3, 0] == 70_000
    assert result.events == 70_000


def test_bad_histograms_and_maps_are_refused() -> None:
    decoder = Evt3Decoder(64, 48)
    pixel_map = PixelMap.binned(64, 48, 16, 12)
    with pytest.raises(ValueError, match="neither"):
        decoder.decode_window(np.zeros((12, 16), np.uint16), pixel_map)
    with pytest.raises(TypeError, match="uint16 or uint32"):
        decoder.decode_window(np.zeros((12, 16, 2), np.float32), pixel_map)
    with pytest.raises(ValueError, match="C-contiguous"):
        decoder.decode_window(np.zeros((16, 12, 2), np.uint16).transpose(1, 0, 2), pixel_map)
    with pytest.raises(ValueError, match="64x48 sensor"):
        Evt3Decoder(640, 480).decode_window(np.zeros((12, 16, 2), np.uint16), pixel_map)
    with pytest.raises(ValueError, match="end_at_edge"):
        decoder.decode_window(np.zeros((12, 16, 2), np.uint16), pixel_map, end_at_edge="up")
    with pytest.raises(ValueError, match="integer factors"):
        PixelMap.binned(640, 480, 320, 180)
    with pytest.raises(ValueError, match="flat index"):
        PixelMap.from_lut(np.full((4, 4), 99), 3, 3)
    with pytest.raises(TypeError, match="uint8 or uint16"):
        decoder.feed(np.zeros(4, np.float64))


@pytest.mark.parametrize(
    ("width", "height", "error", "text"),
    [
        (1.5, 2, TypeError, "width must be an integer, not float 1.5"),
        ("640", "360", TypeError, "width must be an integer, not str '640'"),
        (640, 360.0, TypeError, "height must be an integer, not float 360.0"),
        (True, 2, TypeError, "width must be an integer, not bool True"),
        (0, 2, ValueError, r"sensor size 0x2 outside 1\.\.2048"),
        (4294967295, 4294967295, ValueError, r"sensor size 4294967295x4294967295 outside 1\.\.2048"),
    ],
)
def test_sensor_sizes_that_are_not_whole_pixels_are_refused(
    width: object, height: object, error: type[Exception], text: str
) -> None:
    with pytest.raises(error, match=text):
        Evt3Decoder(width, height)  # type: ignore[arg-type]
    with pytest.raises(error, match=text):
        PixelMap(width, height, 2, 2, lut=np.zeros((2, 2), np.int64))  # type: ignore[arg-type]


def test_numpy_integer_sizes_are_sizes() -> None:
    decoder = Evt3Decoder(np.uint32(64), np.int64(48))  # what a message field or an array gives
    assert (decoder.width, decoder.height) == (64, 48)
    assert type(decoder.width) is int


def test_window_ends_beyond_the_sensor_clock_are_handled_not_overflowed() -> None:
    # A TIME_HIGH, a TIME_LOW at 5, one event, then the time moves on to 4096 + 9 and one more.
    words = np.array([0x8000, 0x6005, 0x0002, 0x2803, 0x8001, 0x6009, 0x2804], "<u2").tobytes()
    pixel_map = PixelMap.binned(16, 16, 16, 16)
    far = Evt3Decoder(16, 16)
    result = far.decode_window(np.zeros((16, 16, 2), np.uint16), pixel_map, end_t_us=2**70, data=words)
    whole = Evt3Decoder(16, 16).decode_window(np.zeros((16, 16, 2), np.uint16), pixel_map, data=words)
    assert (
        (result.events, result.complete, result.end_t_us)
        == (whole.events, whole.complete, None)
        == (2, False, None)
    )
    early = Evt3Decoder(16, 16)
    before = early.decode_window(np.zeros((16, 16, 2), np.uint16), pixel_map, end_t_us=-(2**70), data=words)
    at_minus_one = Evt3Decoder(16, 16).decode_window(
        np.zeros((16, 16, 2), np.uint16), pixel_map, end_t_us=-1, data=words
    )
    assert (before.events, before.complete, before.t_us) == (
        at_minus_one.events,
        at_minus_one.complete,
        at_minus_one.t_us,
    )
    assert before.events == 0 and before.complete
    with pytest.raises(TypeError, match="end_t_us must be an integer, not float"):
        far.decode_window(np.zeros((16, 16, 2), np.uint16), pixel_map, end_t_us=1e30)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="end_t_us must be an integer"):
        far.decode_window(np.zeros((16, 16, 2), np.uint16), pixel_map, end_t_us="9")  # type: ignore[arg-type]
