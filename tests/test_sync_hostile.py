"""The synchronizer core and enavi-convert on impossible input: refused or counted, never a crash."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from enavi_sync.codec.evt3_encoder import encode_evt3
from enavi_sync.commands.convert import main as convert_main
from enavi_sync.core.episode_source import open_source
from enavi_sync.core.labels import EMPTY_HOLD, WindowAverager
from enavi_sync.core.sync_params import NodeParams, SyncParams
from enavi_sync.core.synchronizer import Synchronizer
from enavi_sync.errors import SyncError
from enavi_sync.formats import episode_file as ef
from enavi_testing.sync_episodes import EpisodeSpec, write_episode

IMPOSSIBLE = (2**32 - 1, 2**32 - 1)
OUT = (32, 24)


def _words() -> bytes:
    cd = np.zeros(3, dtype=[("t", "<i8"), ("x", "<u2"), ("y", "<u2"), ("p", "u1")])
    cd["t"] = [100, 200, 300]
    cd["x"] = [1, 2, 3]
    return encode_evt3(cd)


def test_an_impossible_sensor_size_is_a_corrupt_packet_while_the_size_is_unknown() -> None:
    """Issue 15, 2: the decoder's ValueError used to escape; now the packet follows corrupt_packets."""
    data = _words()
    failing = Synchronizer(SyncParams(corrupt_packets="fail"))
    with pytest.raises(
        SyncError, match=r"seq 7 is corrupt: its header gives a sensor size 4294967295x4294967295 "
    ):
        failing.add_events(data, 1_000, seq=7, size=IMPOSSIBLE)
    skipping = Synchronizer(SyncParams(corrupt_packets="skip"))
    for size in (IMPOSSIBLE, (0, 0), (2049, 10), (640, 0)):
        assert skipping.add_events(data, 1_000, seq=1, size=size) == []
    assert skipping.counts["corrupt_packets"] == 4 and skipping.event_size is None
    skipping.add_events(data, 2_000, seq=2, size=(64, 48))  # the first packet that can give it
    assert skipping.event_size == (64, 48)
    skipping.add_events(data, 3_000, seq=3, size=IMPOSSIBLE)  # known now: the header is not read
    assert skipping.counts["corrupt_packets"] == 4


def test_a_packet_of_an_odd_byte_count_is_corrupt_and_does_not_shift_the_stream() -> None:
    sync = Synchronizer(SyncParams(corrupt_packets="skip"), event_size=(64, 48))
    sync.add_events(_words() + b"\x01", 1_000, seq=1)
    assert sync.counts["corrupt_packets"] == 1 and sync.windower is None
    with pytest.raises(SyncError, match="3 event bytes, not whole 16-bit EVT3 words"):
        Synchronizer(SyncParams(), event_size=(64, 48)).add_events(b"\x00\x80\x01", 1_000, seq=1)


def test_seq_values_at_the_uint64_limits_are_jumps_not_missing_packets() -> None:
    sync = Synchronizer(SyncParams(corrupt_packets="skip"), event_size=(64, 48))
    for index, seq in enumerate([0, 2**64 - 1, 0, 5, 7, 8 + 1_000_001]):  # the last: a gap of 1e6 + 1
        sync.add_events(_words(), 1_000 * (index + 1), seq=seq)
    assert sync.counts["event_packet_seq_jumps"] == 2
    assert sync.counts["event_packet_seq_backwards"] == 1
    assert sync.counts["event_packets_missing"] == 4 + 1  # 0 -> 5, 5 -> 7


def test_impossible_sizes_from_the_sidecar_the_node_or_the_caller_are_refused(tmp_path: Path) -> None:
    with pytest.raises(SyncError, match=r"the event sensor size 4294967295x4294967295 outside 1\.\.2048"):
        Synchronizer(SyncParams(), event_size=IMPOSSIBLE)
    with pytest.raises(SyncError, match="event_width, event_height = 5000, 5000: at most 2048"):
        NodeParams(event_width=5000, event_height=5000)
    spec = EpisodeSpec(duration_s=0.3, metadata={"event_sensor": {"width": 99_999, "height": 48}})
    write_episode(tmp_path, spec)
    with pytest.raises(SyncError, match=r"enavi_episode\.yaml: event_sensor: sensor size 99999x48 outside"):
        open_source(tmp_path / spec.name, SyncParams())
    spec = EpisodeSpec(name="text", duration_s=0.3, metadata={"event_sensor": {"width": "640", "height": 48}})
    write_episode(tmp_path, spec)
    with pytest.raises(SyncError, match="sensor size 640x48 outside"):
        open_source(tmp_path / spec.name, SyncParams())


def test_labels_drop_samples_that_are_not_finite() -> None:
    averager = WindowAverager(empty_rule=EMPTY_HOLD)
    for t_ns, value in enumerate([0.5, math.nan, math.inf, 1e300, -1e39, 0.7]):
        averager.add(10 + t_ns, value, 0.0)
    assert (averager.received, averager.not_finite, len(averager)) == (6, 4, 2)
    average = averager.average(0, 100)
    assert average.known and average.value.tolist() == [pytest.approx(0.6), 0.0]


def _params(tmp_path: Path, **values: object) -> Path:
    path = tmp_path / "sync.yaml"
    lines = ["/**:", "  ros__parameters:", f"    output_width: {OUT[0]}", f"    output_height: {OUT[1]}"]
    lines += [f"    {key}: {json.dumps(value)}" for key, value in values.items()]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_convert_a_bag_whose_packets_give_an_impossible_size(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Offline, issue 15, 2: one line naming the episode and the reason (fail), or counted (skip)."""
    spec = EpisodeSpec(
        name="impossible-size",
        duration_s=0.6,
        impossible_size_packets=frozenset({0, 1, 2}),
        metadata={"event_sensor": {}},  # no size in the sidecar: the packets must give it
    )
    write_episode(tmp_path / "bags", spec)
    assert (
        "width"
        not in (
            yaml.safe_load((tmp_path / "bags" / spec.name / "enavi_episode.yaml").read_text())["event_sensor"]
        )
    )
    args = [str(tmp_path / "bags"), "--out", str(tmp_path / "out")]
    assert convert_main([*args, "--params", str(_params(tmp_path))]) == 1
    errors = capsys.readouterr().err.splitlines()
    assert errors == [
        "enavi-convert: impossible-size: event packet seq 1 is corrupt: its header gives a sensor size "
        "4294967295x4294967295 outside 1..2048 (corrupt_packets: fail)"
    ]
    assert not (tmp_path / "out" / "impossible-size.h5").exists()
    assert convert_main([*args, "--params", str(_params(tmp_path, corrupt_packets="skip"))]) == 0
    header = ef.read_header(tmp_path / "out" / "impossible-size.h5")
    assert header.repairs["corrupt_packets"] == 3 and header.frames > 10
