"""enavi-sim episodes with faults, and its calibration episode: the sync repairs, labels, homography."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from enavi_sim.config import EpisodeSpec, FaultSpec, WorldConfig
from enavi_sim.episode import write_episode
from enavi_sync.codec.event_packet import parse_event_packet
from enavi_sync.codec.evt3 import Evt3Decoder
from enavi_sync.commands.calibrate import main as calibrate_main
from enavi_sync.commands.convert import main as convert_main
from enavi_sync.core.episode_source import open_source, raw_messages
from enavi_sync.core.homography import load_calibration
from enavi_sync.core.sync_params import SyncParams
from enavi_sync.formats import episode_file as ef

pytestmark = pytest.mark.slow

SMALL = WorldConfig(event_width=320, event_height=180, rgb_width=200, rgb_height=160)


@pytest.fixture(scope="module")
def sim_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two 2 s episodes: dropped frames and packets; no trigger line. Converted to 160x90."""
    root = tmp_path_factory.mktemp("sim")
    episodes = {
        "office_a-P1-S1-normal-000": FaultSpec(dropped_frames=3, dropped_packet_fraction=0.03),
        "office_a-P2-S2-low-001": FaultSpec(trigger_line=False),
    }
    for index, (name, faults) in enumerate(episodes.items()):
        _, path, subject, light, _ = name.split("-")
        spec = EpisodeSpec(
            name, "office_a", path, subject, light, 2.0, seed=20 + index, index=index, faults=faults
        )
        write_episode(SMALL, spec, root / "bags" / name)
    params = root / "sync.yaml"
    params.write_text("/**:\n  ros__parameters:\n    output_width: 160\n    output_height: 90\n")
    assert (
        convert_main([str(root / "bags"), "--out", str(root / "out"), "--params", str(params), "--jobs", "2"])
        == 0
    )
    return root


def _sidecar(root: Path, name: str) -> dict[str, Any]:
    return yaml.safe_load((root / "bags" / name / "enavi_episode.yaml").read_text())["parameters"]


def _true_host_ns(clocks: dict[str, Any], t_sensor_us: np.ndarray) -> np.ndarray:
    seconds = (t_sensor_us - clocks["sensor_start_us"]) / 1e6 / (1 + clocks["sensor_drift_ppm"] * 1e-6)
    return clocks["host_start_ns"] + np.round(seconds * 1e9).astype(np.int64)


def _odometry(root: Path, name: str) -> tuple[np.ndarray, np.ndarray]:
    from enavi_msgs_py import typestore

    source = open_source(root / "bags" / name, SyncParams())
    stamps, twists = [], []
    for role, _, raw, msgtype in raw_messages(source):
        if role == "odom":
            message = typestore().deserialize_cdr(raw, msgtype)
            stamps.append(message.header.stamp.sec * 1_000_000_000 + message.header.stamp.nanosec)
            twists.append((message.twist.twist.linear.x, message.twist.twist.angular.z))
    return np.array(stamps), np.array(twists)


def _labels_match(root: Path, name: str, episode: ef.open_episode, latency_ns: int) -> None:
    """Odometry means over the true host windows (shifted by the packet-stamp delay) match the file."""
    clocks = _sidecar(root, name)["clocks"]
    stamps, twists = _odometry(root, name)
    windows = episode[ef.WINDOW_US][:]
    actions = episode[ef.ACTION][:]
    for row in range(1, len(windows)):
        lo, hi = _true_host_ns(clocks, windows[row]) + latency_ns
        inside = (stamps > lo) & (stamps <= hi)
        if inside.any():
            np.testing.assert_allclose(actions[row], twists[inside].mean(axis=0), atol=0.03)


def test_dropped_frames_and_packets_are_repaired_and_counted(sim_dataset: Path) -> None:
    name = "office_a-P1-S1-normal-000"
    faults = _sidecar(sim_dataset, name)["faults"]
    truth = np.load(sim_dataset / "bags" / name / "enavi_ground_truth.npz")
    decoder, edges = Evt3Decoder(320, 180), []
    for role, _, raw, _ in raw_messages(open_source(sim_dataset / "bags" / name, SyncParams())):
        if role == "events":
            found = decoder.scan_triggers(parse_event_packet(raw).events)
            edges += found["t"][found["value"] == 1].tolist()
    lost_edges = set(truth["exposure_t_sensor_us"].tolist()) - set(edges)
    with ef.open_episode(sim_dataset / "out" / f"{name}.h5") as episode:
        repairs = episode.header.repairs
        assert repairs["dropped_frames"] == len(faults["dropped_frame_indices"]) == 3
        assert repairs["event_packets_missing"] == len(faults["dropped_packet_seqs"]) > 0
        assert repairs["interpolated_triggers"] == len(lost_edges)
        windows = episode[ef.WINDOW_US][:]
        assert len(windows) == len(truth["exposure_t_sensor_us"])
        assert np.abs(windows[:, 1] - truth["exposure_t_sensor_us"]).max() <= 2
        flags = episode[ef.FLAGS][:]
        assert np.count_nonzero(flags & ef.FLAG_AFTER_DROPPED_FRAME) == 3
        assert np.count_nonzero(flags & ef.FLAG_INTERPOLATED_TRIGGER) == len(lost_edges)
        _labels_match(sim_dataset, name, episode, latency_ns=500_000)
        visible = episode["ground_truth/person_visible"][:]
        np.testing.assert_array_equal(visible, truth["person_visible"])
        bbox = episode["ground_truth/person_bbox_px"][:]
        expected = truth["person_bbox_event_px"][visible] * 0.5 - 0.25  # 320 -> 160 pixel centres
        np.testing.assert_allclose(bbox[visible], expected, atol=1e-4)


def test_no_trigger_line_gives_host_time_windows_and_right_labels(sim_dataset: Path) -> None:
    name = "office_a-P2-S2-low-001"
    truth = np.load(sim_dataset / "bags" / name / "enavi_ground_truth.npz")
    with ef.open_episode(sim_dataset / "out" / f"{name}.h5") as episode:
        assert episode.header.sync_mode == "host_time"
        assert (episode[ef.FLAGS][:] & ef.FLAG_HOST_TIME_WINDOW).all()
        error_us = np.abs(episode[ef.WINDOW_US][:, 1] - truth["exposure_t_sensor_us"])
        assert np.median(error_us) < 1_000 and np.percentile(error_us, 95) < 2_500
        _labels_match(sim_dataset, name, episode, latency_ns=500_000)


def test_calibration_recovers_the_true_homography(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    name = "office_a-calibration-normal-000"
    spec = EpisodeSpec(name, "office_a", "", "", "normal", 8.0, seed=11, calibration=True)
    # 8 s: the board is held still at four poses (1.4 s each, 2 s apart), 0.9 to 1.3 m away; at
    # 1.3 m its squares are about 8 RGB pixels wide.
    write_episode(WorldConfig(), spec, tmp_path / name)
    out = tmp_path / "homography.yaml"
    assert calibrate_main([str(tmp_path / name), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    truth_rms = float(printed.split("true homography: RMS ")[1].split()[0])
    views = int(printed.split("enavi-calibrate: ")[1].split()[0])
    assert truth_rms < 1.0
    calibration = load_calibration(out)
    assert calibration.rms_error_px < 1.0
    # Every pose is seen by both cameras, each contributing its 40 corners, and RANSAC keeps
    # nearly all of them: more than three poses' worth.
    assert views >= 4 and calibration.correspondences == 40 * views
    assert calibration.inliers > 3 * 40 and calibration.inliers >= 0.85 * calibration.correspondences
    assert (calibration.rgb_size, calibration.event_size) == ((400, 320), (640, 360))
    assert calibrate_main([str(tmp_path / name), "--out", str(out)]) == 1  # exists: refused
