"""EVT 3.0 codec: the real recording, round trips and streaming (enavi_sync.codec.evt3)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import Reader

from enavi_msgs_py import typestore
from enavi_sync.codec.evt3 import CD_DTYPE, TRIGGER_DTYPE, Evt3Decoder, Evt3Error
from enavi_sync.codec.evt3_encoder import encode_evt3, readout_order
from enavi_testing.evt3_streams import Evt3Packetizer, split_packets


def _real_packets(bag: Path) -> list[bytes]:
    store = typestore()
    packets = []
    with Reader(bag) as reader:
        for connection, _, raw in reader.messages():
            message = store.deserialize_cdr(raw, connection.msgtype)
            assert message.encoding == "evt3"
            assert not message.is_bigendian
            packets.append(bytes(message.events))
    return packets


@pytest.fixture(scope="module")
def real_packets(real_evt3_bag: Path) -> list[bytes]:
    return _real_packets(real_evt3_bag)


def test_real_bag_packet_by_packet_reproduces_upstream_figures(real_packets: list[bytes]) -> None:
    decoder = Evt3Decoder(width=640, height=480)
    results = [decoder.feed(packet) for packet in real_packets]
    cd = np.concatenate([r[0] for r in results])
    triggers = np.concatenate([r[1] for r in results])
    assert int(np.count_nonzero(cd["p"] == 0)) == 218_291
    assert int(np.count_nonzero(cd["p"] == 1)) == 125_183
    assert triggers.size == 4_157
    assert int(np.count_nonzero(triggers["value"] == 0)) == 2_078
    assert int(np.count_nonzero(triggers["value"] == 1)) == 2_079
    assert int(cd["t"].sum()) + int(triggers["t"].sum()) == 2_885_601_049_874
    assert int(cd["t"][0]) == 7_139_845
    stats = decoder.stats
    assert stats.cd_events == cd.size
    assert stats.trigger_edges == 4_157
    assert stats.out_of_bounds == 0
    assert stats.words == sum(len(p) for p in real_packets) // 2
    assert stats.words == stats.skipped_words + sum(stats.words_by_type.values())


def test_real_bag_decoded_per_packet_without_state_loses_events(real_packets: list[bytes]) -> None:
    """Why the decoder keeps state: packets start at arbitrary words."""
    fresh_total = sum(Evt3Decoder(640, 480).feed(packet)[0].size for packet in real_packets)
    assert fresh_total < 343_474


def test_real_bag_whole_buffer_equals_packet_by_packet(real_packets: list[bytes]) -> None:
    whole_cd, whole_triggers = Evt3Decoder(640, 480).feed(b"".join(real_packets))
    decoder = Evt3Decoder(640, 480)
    parts = [decoder.feed(packet) for packet in real_packets]
    assert np.array_equal(whole_cd, np.concatenate([p[0] for p in parts]))
    assert np.array_equal(whole_triggers, np.concatenate([p[1] for p in parts]))


def test_real_bag_reencoded_decodes_to_the_same_events(real_packets: list[bytes]) -> None:
    cd, triggers = Evt3Decoder(640, 480).feed(b"".join(real_packets))
    again_cd, again_triggers = Evt3Decoder(640, 480).feed(encode_evt3(cd, triggers))
    assert np.array_equal(again_cd, cd)
    assert np.array_equal(again_triggers, triggers)


def _events(rows: list[tuple[int, int, int, int]]) -> np.ndarray:
    cd = np.zeros(len(rows), CD_DTYPE)
    for i, row in enumerate(rows):
        cd[i] = row
    return cd


def test_round_trip_with_vectors_triggers_and_the_wrap() -> None:
    t_wrap = 1 << 24
    rows = [(t_wrap - 5, 3, 7, 1), (t_wrap - 5, 10, 7, 0)]
    rows += [(t_wrap + 2, x, 100, 1) for x in range(64, 96) if x % 3]  # a vector group
    rows += [(t_wrap + 2, x, 100, 1) for x in range(96, 110)]  # continued without a new base
    rows += [(3 * t_wrap + 17, 1279, 719, 0)]  # two more wraps, across idle time
    cd = _events(rows)
    triggers = np.zeros(2, TRIGGER_DTYPE)
    triggers[0] = (t_wrap - 5, 1, 0)
    triggers[1] = (t_wrap + 1000, 0, 0)
    data = encode_evt3(cd, triggers, time_high_period_us=0)
    words = np.frombuffer(data, "<u2")
    assert np.count_nonzero((words >> 12) == 0x3) >= 1  # VECT_BASE_X
    assert np.count_nonzero((words >> 12) == 0x4) >= 2  # VECT_12
    decoder = Evt3Decoder(1280, 720)
    got_cd, got_triggers = decoder.feed(data)
    assert np.array_equal(got_cd, cd)
    assert np.array_equal(got_triggers, triggers)
    assert decoder.stats.time_loops == 3


def test_readout_order_makes_vectors() -> None:
    rng = np.random.default_rng(1)
    cd = _events([(50, x, 9, 1) for x in rng.permutation(np.arange(200, 232))])
    unsorted_words = len(encode_evt3(cd)) // 2
    sorted_cd = readout_order(cd)
    sorted_words = len(encode_evt3(sorted_cd)) // 2
    assert sorted_words < unsorted_words / 2  # 2 vector groups instead of 32 ADDR_X
    assert np.array_equal(Evt3Decoder(1280, 720).feed(encode_evt3(sorted_cd))[0], sorted_cd)


def test_encoder_refuses_what_evt3_cannot_carry() -> None:
    with pytest.raises(Evt3Error, match=r"x must lie in 0\.\.2047"):
        encode_evt3(_events([(0, 2048, 0, 1)]))
    with pytest.raises(Evt3Error, match="negative"):
        encode_evt3(_events([(-1, 0, 0, 1)]))
    with pytest.raises(Evt3Error, match=r"2\^24"):
        encode_evt3(_events([((1 << 24) + 5, 0, 0, 1), ((1 << 24) - 5, 0, 0, 1)]))


def test_packetizer_cuts_about_every_millisecond_at_arbitrary_words() -> None:
    rng = np.random.default_rng(5)
    n = 60_000
    cd = np.zeros(n, CD_DTYPE)
    cd["t"] = np.sort(rng.integers(1_000, 201_000, n))
    cd["x"] = rng.integers(0, 1280, n)
    cd["y"] = rng.integers(0, 720, n)
    cd["p"] = rng.integers(0, 2, n)
    data = encode_evt3(readout_order(cd))
    packets = split_packets(data, 1000, seed=1)
    assert b"".join(p.data for p in packets) == data
    assert 195 <= len(packets) <= 202
    spans = np.array([p.t_end_us - p.t_start_us for p in packets[1:-1]])
    assert np.all(np.abs(spans - 1000) <= 50)  # cut at the first time word past each boundary
    assert abs(spans.mean() - 1000) < 2
    first_types = {int(np.frombuffer(p.data[:2], "<u2")[0]) >> 12 for p in packets}
    assert {0x0, 0x2} <= first_types  # packets also start at ADDR_Y and ADDR_X words
    assert split_packets(data, 1000, seed=1) == packets  # seeded: reproducible
    decoder = Evt3Decoder(1280, 720)
    assert np.array_equal(np.concatenate([decoder.feed(p.data)[0] for p in packets]), readout_order(cd))


def test_streaming_packetizer_equals_one_shot() -> None:
    cd = np.zeros(3000, CD_DTYPE)
    cd["t"] = np.arange(3000) * 3
    cd["x"] = np.arange(3000) % 1280
    data = encode_evt3(cd)
    packetizer = Evt3Packetizer(500, seed=4)
    streamed = []
    for start in range(0, len(data), 1001):  # odd piece sizes: a byte waits for the next piece
        streamed += packetizer.push(data[start : start + 1001])
    streamed += packetizer.flush()
    assert b"".join(p.data for p in streamed) == data
    assert [p.data for p in streamed] == [p.data for p in split_packets(data, 500, seed=4)]


def test_real_bag_trigger_scan_equals_feed(real_packets: list[bytes]) -> None:
    fed = Evt3Decoder(640, 480)
    fed_triggers = np.concatenate([fed.feed(packet)[1] for packet in real_packets])
    scanned = Evt3Decoder(640, 480)
    found = np.concatenate([scanned.scan_triggers(packet) for packet in real_packets])
    assert np.array_equal(found, fed_triggers)
    assert scanned.stats == fed.stats


def test_vector_stream_trigger_scan_equals_feed() -> None:
    rng = np.random.default_rng(3)
    rows = []
    for t in range(0, 40_000, 7):  # 32-pixel runs (vector groups) and single events
        y = int(rng.integers(0, 720))
        x0 = int(rng.integers(0, 1280))
        rows += [(t, x, y, 1) for x in range(x0, min(x0 + int(rng.integers(1, 40)), 1280))]
    cd = _events(rows)
    triggers = np.zeros(40, TRIGGER_DTYPE)
    triggers["t"] = np.arange(40) * 1000 + 3
    triggers["value"] = np.arange(40) % 2
    data = encode_evt3(cd, triggers, erc_counters=True)
    fed = Evt3Decoder(1280, 720)
    got_cd, got_triggers = fed.feed(data)
    assert np.array_equal(got_cd, cd)
    assert np.array_equal(got_triggers, triggers)
    scanned = Evt3Decoder(1280, 720)
    assert np.array_equal(scanned.scan_triggers(data), triggers)
    assert scanned.stats == fed.stats
    assert scanned.stats.words_by_type["VECT_12"] > 1000
