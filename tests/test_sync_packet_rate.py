"""The synchronizer at the packet rate of the robot's driver: metavision_driver's ~4 ms EVK4 packets.

The clock map takes a (sensor time, stamp) pair every 8 packets or 8 ms of stamps, whichever comes
first, and frames are decided only as far as the last pair: with 4 ms packets, pairs every 8
packets (32 ms) held frames back by up to 32 ms of stream time.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from enavi_sync.core.episode_source import feed_message, open_source, raw_messages, synchronize_episode
from enavi_sync.core.sync_params import SyncParams
from enavi_sync.core.synchronizer import SyncedFrame, Synchronizer
from enavi_testing.sync_episodes import EpisodeSpec, write_episode

PARAMS = SyncParams(output_width=32, output_height=24)


def _delays_ms(path: Path) -> np.ndarray:
    """For each frame: log time of the message that completed it minus the frame's stamp, ms."""
    source = open_source(path, PARAMS)
    sync = Synchronizer(PARAMS, event_size=source.event_size)
    delays = []
    for role, log_ns, raw, msgtype in raw_messages(source):
        delays += [
            (log_ns - frame.t_host_ns) / 1e6 for frame in feed_message(sync, role, log_ns, raw, msgtype)
        ]
    return np.asarray(delays)


@pytest.mark.parametrize("packet_us", [1_000, 4_000])
def test_frames_are_decided_within_a_few_ms_of_their_arrival_whatever_the_packet_period(
    tmp_path: Path, packet_us: int
) -> None:
    spec = EpisodeSpec(duration_s=2.0, packet_us=packet_us, seed=1)
    write_episode(tmp_path, spec)
    delays = _delays_ms(tmp_path / spec.name)
    assert delays.size >= 55
    assert np.percentile(delays, 90) <= 4.5 and delays.max() <= 8.5  # 4 ms packets: once 22 and 32


def test_the_rows_do_not_depend_on_how_packets_are_grouped_into_calls(tmp_path: Path) -> None:
    """One packet per call (the node) or 64 (enavi-convert): the same frames, with 4 ms packets
    and dropped packets (stamp gaps that reach the 8 ms rule before the 8-packet one)."""
    spec = EpisodeSpec(duration_s=1.5, packet_us=4_000, drop_packets=frozenset({30, 31, 32, 90}), seed=4)
    write_episode(tmp_path, spec)
    source = open_source(tmp_path / spec.name, PARAMS)
    batched: list[SyncedFrame] = []
    synchronize_episode(source, Synchronizer(PARAMS, event_size=source.event_size), batched.append)
    single = Synchronizer(PARAMS, event_size=source.event_size)
    one_by_one = [
        frame
        for role, log_ns, raw, msgtype in raw_messages(source)
        for frame in feed_message(single, role, log_ns, raw, msgtype)
    ]
    one_by_one += single.finish()
    assert len(batched) == len(one_by_one) >= 35
    for a, b in zip(batched, one_by_one, strict=True):
        assert (a.frame_index, a.window_us, a.window_host_ns, a.flags) == (
            b.frame_index,
            b.window_us,
            b.window_host_ns,
            b.flags,
        )
        np.testing.assert_array_equal(a.events, b.events)
        np.testing.assert_array_equal(a.action, b.action)
