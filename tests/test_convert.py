"""enavi-convert on synthetic episodes with a known answer: windows, histograms, labels, repairs."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from enavi_sync.commands.convert import main as convert_main
from enavi_sync.formats import dataset
from enavi_sync.formats import episode_file as ef
from enavi_testing.sync_episodes import EpisodeSpec, EpisodeTruth, write_episode

OUT = (32, 24)  # output size for 64x48 synthetic sensors (binning by 2)


def _params(tmp_path: Path, **values: object) -> Path:
    path = tmp_path / "sync.yaml"
    lines = ["/**:", "  ros__parameters:", f"    output_width: {OUT[0]}", f"    output_height: {OUT[1]}"]
    lines += [f"    {key}: {json.dumps(value)}" for key, value in values.items()]
    path.write_text("\n".join(lines) + "\n")
    return path


def _reference_histogram(truth: EpisodeTruth, start_us: int, end_us: int) -> np.ndarray:
    events = truth.events[(truth.events["t"] > start_us) & (truth.events["t"] <= end_us)]
    histogram = np.zeros((OUT[1], OUT[0], 2), np.int64)
    np.add.at(histogram, (events["y"] // 2, events["x"] // 2, 1 - events["p"].astype(np.int64)), 1)
    return histogram


def _reference_action(truth: EpisodeTruth, spec: EpisodeSpec, start_us: int, end_us: int) -> np.ndarray:
    delay_ns = spec.packet_delay_us * 1000  # the clock map follows the least-delayed packet stamps
    lo, hi = spec.host_ns(start_us) + delay_ns, spec.host_ns(end_us) + delay_ns
    inside = (truth.odom_t_host_ns > lo) & (truth.odom_t_host_ns <= hi)
    return truth.odom[inside].mean(axis=0)


def _convert(tmp_path: Path, *inputs: Path, params: Path | None = None, extra: tuple[str, ...] = ()) -> int:
    args = [str(p) for p in inputs] + ["--out", str(tmp_path / "out")]
    if params is not None:
        args += ["--params", str(params)]
    return convert_main([*args, *extra])


def test_clean_episode_rows_are_exactly_right(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    spec = EpisodeSpec(duration_s=1.5, ground_truth=True)
    truth = write_episode(tmp_path / "bags", spec)
    assert _convert(tmp_path, tmp_path / "bags", params=_params(tmp_path)) == 0
    out = capsys.readouterr()
    assert "1 converted, 0 up to date, 0 failed" in out.out
    assert "only scaled onto the event frame" in out.err  # no calibration: said once
    with ef.open_episode(tmp_path / "out" / f"{spec.name}.h5") as episode:
        header = episode.header
        assert (header.sync_mode, header.rgb_calibrated, header.frames) == (
            "trigger",
            False,
            len(truth.frames),
        )
        windows = episode[ef.WINDOW_US][:]
        np.testing.assert_array_equal(windows[:, 1], truth.frame_edges_us)
        np.testing.assert_array_equal(windows[1:, 0], windows[:-1, 1])
        for index, (start, end) in enumerate(windows):
            reference = _reference_histogram(truth, int(start), int(end))
            np.testing.assert_array_equal(episode[ef.EVENTS][index], reference)
            assert episode[ef.EVENT_COUNT][index] == reference.sum()
        actions = episode[ef.ACTION][:]
        expected = np.array([_reference_action(truth, spec, int(a), int(b)) for a, b in windows])
        np.testing.assert_allclose(actions, expected, atol=0.01)
        assert np.mean(np.all(np.abs(actions - expected) < 1e-5, axis=1)) > 0.9
        assert np.isfinite(episode[ef.CMD][:]).all()  # 20 Hz commands, held across 30 Hz frames
        assert (episode[ef.FLAGS][:] == 0).all()
        # RGB: the synthetic frame (80x64) scaled by 0.8 onto 64x48 and binned to 32x24.
        rgb = episode[ef.RGB][5].astype(np.int64)
        assert rgb.shape == (OUT[1], OUT[0], 3)
        assert abs(rgb[12, :, 0].mean() - truth.frames[5][32, :, 0].mean()) < 6
        visible = episode["ground_truth/person_visible"][:]
        bbox = episode["ground_truth/person_bbox_px"][:]
        assert visible.tolist() == [i % 5 != 0 for i in range(len(truth.frames))]
        assert np.isnan(bbox[~visible]).all() and np.isfinite(bbox[visible]).all()
        assert bbox[visible][:, 2].max() <= OUT[0] + 1e-3  # output pixels, not sensor pixels
        assert episode["ground_truth/person_xy_m"].shape == (len(truth.frames), 2)
    manifest = dataset.load_manifest(tmp_path / "out")
    assert [e.name for e in manifest.episodes] == [spec.name]
    repairs = header.repairs
    counted = repairs["events_in_windows"] + repairs["events_after_last_frame"] + repairs["events_discarded"]
    assert counted == truth.events.size == repairs["cd_events"]


def test_converted_episodes_are_skipped_and_stale_ones_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    write_episode(tmp_path / "bags", EpisodeSpec(duration_s=0.6))
    params = _params(tmp_path)
    assert _convert(tmp_path, tmp_path / "bags", params=params) == 0
    capsys.readouterr()
    assert _convert(tmp_path, tmp_path / "bags", params=params) == 0
    assert "0 converted, 1 up to date, 0 failed" in capsys.readouterr().out
    other = _params(tmp_path, match_tolerance_us=9000)
    assert _convert(tmp_path, tmp_path / "bags", params=other) == 1
    assert "with other sync parameters (use --overwrite)" in capsys.readouterr().err
    assert _convert(tmp_path, tmp_path / "bags", params=other, extra=("--overwrite",)) == 0


def test_faults_are_repaired_counted_and_labels_stay_right(tmp_path: Path) -> None:
    spec = EpisodeSpec(
        duration_s=2.0,
        drift_ppm=80.0,
        drop_frames=frozenset({10, 11, 40}),
        drop_edges=frozenset({20, 33}),
        drop_packets=frozenset(range(700, 712)),
        seed=4,
    )
    truth = write_episode(tmp_path / "bags", spec)
    assert _convert(tmp_path, tmp_path / "bags", params=_params(tmp_path)) == 0
    with ef.open_episode(tmp_path / "out" / f"{spec.name}.h5") as episode:
        repairs = episode.header.repairs
        assert repairs["dropped_frames"] == 3
        assert repairs["interpolated_triggers"] == 3  # edges 20 and 33, and 21 lost with the packets
        assert repairs["event_packets_missing"] == 12
        assert repairs["clock_drift_ppm"] == pytest.approx(80.0, abs=15.0)
        flags = episode[ef.FLAGS][:]
        index = episode[ef.FRAME_INDEX][:]
        windows = episode[ef.WINDOW_US][:]
        assert np.all(np.abs(windows[:, 1] - truth.frame_edges_us) <= 2)  # filled-in edges within 2 µs
        after_drop = np.flatnonzero(flags & ef.FLAG_AFTER_DROPPED_FRAME)
        assert len(after_drop) == 2
        interpolated = np.flatnonzero(flags & ef.FLAG_INTERPOLATED_TRIGGER)
        assert len(interpolated) == 3
        for row in after_drop:  # the window spans the lost frames' periods: no event is lost
            assert windows[row, 1] - windows[row, 0] > 1.9 * 33_333
        for row in range(len(windows)):
            reference = _reference_histogram(truth, int(windows[row, 0]), int(windows[row, 1]))
            np.testing.assert_array_equal(episode[ef.EVENTS][row], reference)
        expected = np.array([_reference_action(truth, spec, int(a), int(b)) for a, b in windows])
        np.testing.assert_allclose(episode[ef.ACTION][:], expected, atol=0.012)
        assert len(set(index.tolist())) == len(index)


def test_without_triggers_windows_come_from_host_stamps_and_say_so(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    spec = EpisodeSpec(duration_s=2.0, no_trigger=True, frame_latency_us=21_000, frame_jitter_us=500)
    truth = write_episode(tmp_path / "bags", spec)
    # Latency relative to the clock map, which follows packet stamps (300 µs late): 21 - 0.3 ms.
    params = _params(tmp_path, frame_latency_us=20_700, trigger_wait_s=0.5)
    assert _convert(tmp_path, tmp_path / "bags", params=params) == 0
    assert "no trigger edges in the event stream" in capsys.readouterr().err
    with ef.open_episode(tmp_path / "out" / f"{spec.name}.h5") as episode:
        assert episode.header.sync_mode == "host_time"
        assert (episode[ef.FLAGS][:] & ef.FLAG_HOST_TIME_WINDOW).all()
        ends = episode[ef.WINDOW_US][:, 1]
        assert np.abs(ends - truth.frame_edges_us).max() < 700  # the stamp jitter (±0.5 ms) and little more
        windows = episode[ef.WINDOW_US][:]
        for row in (3, 20, 40):
            reference = _reference_histogram(truth, int(windows[row, 0]), int(windows[row, 1]))
            np.testing.assert_array_equal(episode[ef.EVENTS][row], reference)


def test_bad_episodes_fail_with_reasons_while_good_ones_finish(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bags = tmp_path / "bags"
    write_episode(bags, EpisodeSpec(name="good", duration_s=0.6))
    write_episode(bags, EpisodeSpec(name="corrupt", duration_s=0.6, corrupt_packet=100))
    write_episode(
        bags, EpisodeSpec(name="backwards", duration_s=0.6, time_jump_packet=300, time_jump_us=1_500_000)
    )
    write_episode(bags, EpisodeSpec(name="no-odom", duration_s=0.6, odom_topic=False))
    write_episode(bags, EpisodeSpec(name="truncated", duration_s=0.6))
    mcap = next((bags / "truncated").glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 3])
    (bags / "not-a-bag").mkdir()
    (bags / "not-a-bag" / "metadata.yaml").write_text("rosbag2_bagfile_information: {version: 99}\n")
    rc = _convert(tmp_path, bags, params=_params(tmp_path), extra=("--jobs", "2"))
    assert rc == 1
    err = capsys.readouterr().err.splitlines()
    reasons = {
        line.split(":")[1].strip(): line
        for line in err
        if line.startswith("enavi-convert: ") and "warning" not in line
    }
    assert set(reasons) == {"corrupt", "backwards", "no-odom", "truncated", "not-a-bag"}
    assert "is corrupt: encoding 'mono', not evt3" in reasons["corrupt"]
    assert "sensor time went back by" in reasons["backwards"]
    assert "no odom topic /odom in the bag" in reasons["no-odom"]
    assert "unreadable" in reasons["truncated"]
    assert "unreadable bag" in reasons["not-a-bag"]
    written = sorted(p.name for p in (tmp_path / "out").iterdir())
    assert written == ["good.h5", "manifest.json"]  # nothing else, not even a partial file


def test_skip_policy_counts_corrupt_packets(tmp_path: Path) -> None:
    spec = EpisodeSpec(name="corrupt", duration_s=0.6, corrupt_packet=100)
    write_episode(tmp_path / "bags", spec)
    assert _convert(tmp_path, tmp_path / "bags", params=_params(tmp_path, corrupt_packets="skip")) == 0
    header = ef.read_header(tmp_path / "out" / "corrupt.h5")
    assert header.repairs["corrupt_packets"] == 1


def test_fixed_duration_windows(tmp_path: Path) -> None:
    spec = EpisodeSpec(duration_s=0.8)
    truth = write_episode(tmp_path / "bags", spec)
    params = _params(tmp_path, window_mode="fixed_duration", fixed_window_us=10_000)
    assert _convert(tmp_path, tmp_path / "bags", params=params) == 0
    with ef.open_episode(tmp_path / "out" / f"{spec.name}.h5") as episode:
        assert episode.header.sync_mode == "fixed_window"
        windows = episode[ef.WINDOW_US][:]
        assert (windows[:, 1] - windows[:, 0] == 10_000).all()
        for row in (0, 7):
            reference = _reference_histogram(truth, int(windows[row, 0]), int(windows[row, 1]))
            np.testing.assert_array_equal(episode[ef.EVENTS][row], reference)


def test_calibrated_homography_is_used_and_recorded(tmp_path: Path) -> None:
    from enavi_sync.core.homography import Calibration, save_calibration

    spec = EpisodeSpec(duration_s=0.6)
    write_episode(tmp_path / "bags", spec)
    homography = np.array([[0.8, 0.0, 0.0], [0.0, 0.75, 0.0], [0.0, 0.0, 1.0]])
    save_calibration(tmp_path / "h.yaml", Calibration(homography, (80, 64), (64, 48)))
    params = _params(tmp_path, homography_file=str(tmp_path / "h.yaml"))
    assert _convert(tmp_path, tmp_path / "bags", params=params) == 0
    header = ef.read_header(tmp_path / "out" / f"{spec.name}.h5")
    assert header.rgb_calibrated
    scale = np.array([[0.5, 0, -0.25], [0, 0.5, -0.25], [0, 0, 1.0]])
    np.testing.assert_allclose(header.homography, scale @ homography)
    wrong = dataclasses.replace(Calibration(homography, (100, 64), (64, 48)))
    save_calibration(tmp_path / "h.yaml", wrong, overwrite=True)
    shutil.rmtree(tmp_path / "out")
    assert _convert(tmp_path, tmp_path / "bags", params=params) == 1


def test_every_camera_encoding_gives_the_same_rows(tmp_path: Path) -> None:
    """bgr8, mono8 and bayer_rggb8 frames of one scene convert to the rgb8 episode's rows."""
    encodings = ("rgb8", "bgr8", "mono8", "bayer_rggb8")
    for encoding in encodings:
        write_episode(tmp_path / "bags", EpisodeSpec(name=encoding, duration_s=0.6, rgb_encoding=encoding))
    assert _convert(tmp_path, tmp_path / "bags", params=_params(tmp_path)) == 0
    rows = {}
    for encoding in encodings:
        with ef.open_episode(tmp_path / "out" / f"{encoding}.h5") as episode:
            rows[encoding] = {key: episode[key][:] for key in (ef.RGB, ef.EVENTS, ef.ACTION, ef.WINDOW_US)}
    reference = rows["rgb8"]
    assert len(reference[ef.RGB]) >= 15
    for encoding in encodings[1:]:
        for key in (ef.EVENTS, ef.ACTION, ef.WINDOW_US):
            np.testing.assert_array_equal(rows[encoding][key], reference[key])
    np.testing.assert_array_equal(rows["bgr8"][ef.RGB], reference[ef.RGB])
    mono = rows["mono8"][ef.RGB]  # grey (the green channel written) in all three channels
    for channel in range(3):
        np.testing.assert_array_equal(mono[..., channel], reference[ef.RGB][..., 1])
    # Demosaicing loses a little at the synthetic frame's sharp square: close, not identical.
    bayer_error = np.abs(rows["bayer_rggb8"][ef.RGB].astype(int) - reference[ef.RGB].astype(int))
    assert bayer_error.mean() < 3.0 and np.percentile(bayer_error, 99) < 40


def test_progress_bars_and_the_summary_table(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    spec = EpisodeSpec(duration_s=0.6, drop_frames=frozenset({5}))
    write_episode(tmp_path / "bags", spec)
    assert _convert(tmp_path, tmp_path / "bags", params=_params(tmp_path), extra=("--progress",)) == 0
    out = capsys.readouterr()
    assert "episodes: 100%" in out.err and f"{spec.name}:" in out.err  # the run's bar and the episode's
    header, row = out.out.splitlines()[:2]
    assert header.split() == [
        "episode", "status", "frames", "dropped", "interp", "host-time", "dup", "empty", "Mev/s", "wall", "s",
    ]  # fmt: skip
    cells = row.split()
    frames = ef.read_header(tmp_path / "out" / f"{spec.name}.h5").frames
    assert cells[:4] == [spec.name, "converted", str(frames), "1"]
    assert float(cells[8]) == pytest.approx(spec.event_rate_hz / 1e6, rel=0.15)
