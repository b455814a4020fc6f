"""enavi-sim's episodes read back as the sync will read them: bags, sidecars, clocks, faults, lesson."""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from enavi_sim.analysis import EpisodeData, event_localisation, read_episode, rgb_detection
from enavi_sim.cli import RUN_FILE, main
from enavi_sim.config import EpisodeSpec, FaultSpec, WorldConfig
from enavi_sim.episode import GROUND_TRUTH_FILE, METADATA_FILE, write_episode
from enavi_sync.codec.evt3 import Evt3Decoder

SMALL = dataclasses.replace(WorldConfig(), event_width=160, event_height=90, rgb_width=128, rgb_height=96)
CONTRACT_METADATA_KEYS = {
    "format", "format_version", "episode", "source", "map", "path", "subject", "lighting", "operator",
    "notes", "calibration", "started_utc", "duration_s", "software", "status", "status_reason", "topics",
    "event_sensor", "rgb_sensor", "trigger_rate_hz", "parameters",
}  # fmt: skip
CONTRACT_TRUTH_KEYS = {
    "frame_t_host_ns", "exposure_t_sensor_us", "person_xy_m", "person_distance_m", "person_bearing_rad",
    "person_visible", "person_bbox_event_px", "robot_pose", "homography_rgb_to_event",
}  # fmt: skip


@pytest.fixture(scope="session")
def smoke_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The smoke preset, generated once per test session through the command line."""
    out = tmp_path_factory.mktemp("sim") / "smoke"
    assert main(["--preset", "smoke", "--out", str(out), "--seed", "3"]) == 0
    return out


@pytest.fixture(scope="session")
def normal(smoke_run: Path) -> EpisodeData:
    return read_episode(smoke_run / "office_a-P1-S1-normal-000")


@pytest.fixture(scope="session")
def low(smoke_run: Path) -> EpisodeData:
    return read_episode(smoke_run / "office_a-P1-S1-low-001")


@pytest.fixture(scope="session")
def calibration(smoke_run: Path) -> EpisodeData:
    return read_episode(smoke_run / "office_a-calibration-normal-002")


def _sha(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


# --- folder and sidecars -----------------------------------------------------------------------


def test_smoke_run_writes_one_complete_bag_folder_per_episode(smoke_run: Path) -> None:
    run = yaml.safe_load((smoke_run / RUN_FILE).read_text())
    names = [e["name"] for e in run["episodes"]]
    assert names == ["office_a-P1-S1-normal-000", "office_a-P1-S1-low-001", "office_a-calibration-normal-002"]
    assert sorted(p.name for p in smoke_run.iterdir()) == sorted([*names, RUN_FILE])
    for name in names:
        files = sorted(p.name for p in (smoke_run / name).iterdir())
        assert files == sorted(["metadata.yaml", f"{name}_0.mcap", METADATA_FILE, GROUND_TRUTH_FILE])


def test_metadata_sidecar_follows_the_contract(normal: EpisodeData, calibration: EpisodeData) -> None:
    meta = normal.metadata
    assert set(meta) >= CONTRACT_METADATA_KEYS
    assert meta["format"] == "enavi-episode-metadata" and meta["source"] == "enavi-sim"
    assert (meta["map"], meta["path"], meta["subject"], meta["lighting"]) == (
        "office_a",
        "P1",
        "S1",
        "normal",
    )
    assert meta["status"] == "complete" and meta["calibration"] is False
    assert meta["event_sensor"] == {"width": 640, "height": 360}
    assert meta["rgb_sensor"] == {"width": 400, "height": 320, "encoding": "rgb8"}
    assert meta["topics"]["events"] == "/event_camera/events"
    assert meta["started_utc"].startswith("2026-03-02T09:00")
    assert calibration.metadata["calibration"] is True


def test_ground_truth_rows_match_the_published_frames(normal: EpisodeData) -> None:
    truth = normal.truth
    assert set(truth) >= CONTRACT_TRUTH_KEYS
    assert all(array.dtype != object for array in truth.values())
    frames = len(normal.image_stamps_ns)
    assert np.array_equal(truth["frame_t_host_ns"], normal.image_stamps_ns)
    for key in ("person_xy_m", "person_distance_m", "person_visible", "person_bbox_event_px", "robot_pose"):
        assert len(truth[key]) == frames, key
    visible = truth["person_visible"]
    assert visible.mean() > 0.9
    assert np.isfinite(truth["person_bbox_event_px"][visible]).all()
    distance = np.hypot(*truth["person_xy_m"].T)
    assert np.allclose(distance, truth["person_distance_m"])
    h = truth["homography_rgb_to_event"]
    assert h.shape == (3, 3) and not np.allclose(h, np.eye(3), atol=1e-2)


# --- the sync's expectations -------------------------------------------------------------------


def test_triggers_come_at_30_hz_with_50_percent_duty(normal: EpisodeData, low: EpisodeData) -> None:
    for data in (normal, low):
        triggers = data.triggers
        rising = triggers["t"][triggers["value"] == 1]
        falling = triggers["t"][triggers["value"] == 0]
        period_us = float(np.median(np.diff(rising)))
        assert abs(1e6 / period_us - 30.0) < 0.01, f"trigger rate {1e6 / period_us:.4f} Hz"
        # a crystal: every interval is a whole number of periods, to the microsecond
        cycles = np.diff(rising) / period_us
        assert np.abs(cycles - np.round(cycles)).max() * period_us <= 2.0
        high_us = np.array(
            [f - r for r in rising for f in falling[(falling > r) & (falling < r + period_us)]]
        )
        assert abs(np.median(high_us) / period_us - 0.5) < 0.001, f"duty {np.median(high_us) / period_us:.4f}"
        # the decoded edges are the true ones, except those that were inside dropped packets
        truth = data.truth["trigger_rising_t_sensor_us"]
        assert set(rising.tolist()) <= set(truth.tolist())
        lost = len(truth) - len(rising)
        assert lost <= len(data.metadata["parameters"]["faults"]["dropped_packet_seqs"])
    assert len(low.triggers["t"][low.triggers["value"] == 1]) == len(low.truth["trigger_rising_t_sensor_us"])


def test_one_rgb_frame_per_rising_edge_except_the_dropped_ones(normal: EpisodeData) -> None:
    truth = normal.truth
    rising = truth["trigger_rising_t_sensor_us"]
    dropped = truth["dropped_frame_index"]
    assert len(dropped) == 2, "the smoke preset's first episode drops two frames"
    assert len(normal.image_stamps_ns) + len(dropped) == len(rising)
    published = np.setdiff1d(np.arange(len(rising)), dropped)
    assert np.array_equal(truth["frame_index"], published)
    assert np.array_equal(truth["exposure_t_sensor_us"], rising[published])
    # each frame is stamped after its exposure (16.7 ms) plus transfer, on the host clock; the
    # packets' stamps against the sensor time they carry give the sensor -> host clock map
    clock = _fit_sensor_to_host(normal.packet_end_sensor_us, normal.packet_stamps_ns)
    latency_ms = (normal.image_stamps_ns - clock(rising[published])) / 1e6
    assert 18.0 < np.median(latency_ms) < 30.0, f"frame latency {np.median(latency_ms):.1f} ms"


def _fit_sensor_to_host(sensor_us: np.ndarray, host_ns: np.ndarray) -> Any:
    slope, offset = np.polyfit(sensor_us.astype(np.float64), host_ns.astype(np.float64), 1)
    return lambda t: slope * np.asarray(t, np.float64) + offset


def test_sensor_and_host_clocks_differ_by_an_offset_a_drift_and_jitter(low: EpisodeData) -> None:
    """Packet stamps (host) against the sensor time they carry: offset, tens of ppm, jitter."""
    sensor = low.packet_end_sensor_us.astype(np.float64)
    host = low.packet_stamps_ns.astype(np.float64)
    slope, offset = np.polyfit(sensor, host, 1)
    drift_ppm = (1.0 - slope / 1000.0) * 1e6  # sensor clock rate error relative to the host
    residual_ms = (host - (slope * sensor + offset)) / 1e6
    drawn = low.metadata["parameters"]["clocks"]["sensor_drift_ppm"]
    assert abs(drift_ppm - drawn) < 15.0, f"fitted sensor drift {drift_ppm:.1f} ppm, drawn {drawn:.1f} ppm"
    assert abs(drawn) <= 40.0
    assert 0.05 < residual_ms.std() < 2.0, f"stamping jitter {residual_ms.std():.2f} ms"
    assert offset > 1.7e18, "host stamps are epoch nanoseconds while the sensor counts from its start"


def test_odometry_runs_at_50_hz_with_base_frame_twists(normal: EpisodeData) -> None:
    stamps = normal.odometry[:, 0]
    rate_hz = 1e9 / np.median(np.diff(stamps))
    assert abs(rate_hz - 50.0) < 0.5, f"odometry at {rate_hz:.2f} Hz"
    assert normal.odometry[-30:, 1].mean() > 0.1, "the base drives forward while following"


def test_event_packets_count_up_carry_the_drops_asked_for_and_start_anywhere(
    normal: EpisodeData, smoke_run: Path
) -> None:
    seqs = normal.packet_seqs
    assert np.all(np.diff(seqs) >= 1)
    missing = np.setdiff1d(np.arange(seqs[0], seqs[-1] + 1), seqs)
    dropped = normal.metadata["parameters"]["faults"]["dropped_packet_seqs"]
    assert missing.tolist() == [s for s in dropped if seqs[0] <= s <= seqs[-1]]
    assert 0.002 < len(dropped) / (len(seqs) + len(dropped)) < 0.03, "about 1% of packets dropped"
    assert np.all(np.diff(normal.packet_stamps_ns) > 0), "packet stamps (first buffer's arrival) increase"
    # packets are cut at arbitrary words: their first words are of many kinds, not only TIME_HIGH
    from rosbags.rosbag2 import Reader

    from enavi_msgs_py import typestore

    store, first_types, independent = typestore(), set(), 0
    with Reader(smoke_run / "office_a-P1-S1-low-001") as reader:
        for connection, _, raw in reader.messages():
            if connection.topic != "/event_camera/events":
                continue
            packet = store.deserialize_cdr(raw, connection.msgtype)
            assert (packet.encoding, packet.time_base, packet.is_bigendian) == ("evt3", 0, False)
            first_types.add(int(np.frombuffer(packet.events.tobytes()[:2], "<u2")[0]) >> 12)
            independent += len(Evt3Decoder(640, 360).feed(packet.events)[0])
    assert len(first_types) >= 3, f"packets start with word types {sorted(first_types)}"
    low_cd = len(read_episode(smoke_run / "office_a-P1-S1-low-001", images=False).cd)
    assert independent < low_cd, "decoding packets one by one loses events: state must carry across packets"


def test_decoded_events_are_the_simulated_ones_and_wrap_at_24_bits(
    normal: EpisodeData, smoke_run: Path
) -> None:
    run = {e["name"]: e for e in yaml.safe_load((smoke_run / RUN_FILE).read_text())["episodes"]}
    simulated = run["office_a-P1-S1-normal-000"]["cd_events"]
    decoded = len(normal.cd)
    lost = (
        run["office_a-P1-S1-normal-000"]["dropped_packets"]
        / run["office_a-P1-S1-normal-000"]["event_packets"]
    )
    assert decoded <= simulated
    assert decoded >= simulated * (1.0 - 3 * lost - 0.01), f"decoded {decoded} of {simulated} events"
    stats = normal.decoder_stats
    assert stats.out_of_bounds == 0 and stats.unknown_words == 0
    start_us = normal.metadata["parameters"]["clocks"]["sensor_start_us"]
    assert normal.cd["t"].min() >= start_us - 1
    if start_us + 3_000_000 > 1 << 24:
        assert stats.time_loops == 1, "the 24-bit sensor clock wrapped inside this episode"
    assert normal.cd["t"].max() > start_us + 2_900_000
    assert np.mean(np.diff(normal.cd["t"]) < 0) < 1e-3, "events come in time order"


# --- the lesson --------------------------------------------------------------------------------


@pytest.mark.slow
def test_low_light_hides_the_person_from_rgb_but_not_from_events(
    normal: EpisodeData, low: EpisodeData
) -> None:
    numbers = {}
    for name, data in (("normal", normal), ("low", low)):
        truth = data.truth
        assert data.images is not None
        rgb = rgb_detection(
            data.images,
            truth["person_bbox_event_px"],
            truth["person_visible"],
            truth["homography_rgb_to_event"],
            every=4,
        )
        events = event_localisation(
            data.cd,
            truth["exposure_t_sensor_us"],
            truth["person_bbox_event_px"],
            truth["person_visible"],
            width=640,
            height=360,
        )
        numbers[name] = (
            rgb["hog_recall"],
            rgb["cnr_median"],
            events["peak_recall"],
            events["density_ratio_median"],
        )
    report = ", ".join(
        f"{name}: HOG recall {r:.2f}, RGB contrast/noise {c:.1f}, "
        f"event peak recall {e:.2f}, event density ratio {d:.1f}"
        for name, (r, c, e, d) in numbers.items()
    )
    assert numbers["normal"][0] >= 0.4, report
    assert numbers["low"][0] <= 0.1, report
    assert numbers["normal"][1] > 5.0 > 2.0 > numbers["low"][1], report
    assert numbers["normal"][2] >= 0.7 and numbers["low"][2] >= 0.7, report
    assert numbers["low"][3] > 2.0, report


# --- calibration -------------------------------------------------------------------------------


def test_calibration_episode_shows_a_blinking_checkerboard_to_both_cameras(calibration: EpisodeData) -> None:
    import cv2

    truth = calibration.truth
    lit = truth["board_lit"]
    assert 0.3 < lit.mean() < 0.7, "the board blinks with a 50% duty"
    assert calibration.images is not None
    found = 0
    for i in np.flatnonzero(lit)[::6]:
        gray = cv2.cvtColor(calibration.images[i], cv2.COLOR_RGB2GRAY)
        ok, corners = cv2.findChessboardCorners(gray, (8, 5))
        if not ok:
            continue
        found += 1
        detected = corners.reshape(-1, 2)
        expected = truth["board_corners_rgb_px"][i]
        # OpenCV may order the grid from either end
        error = min(np.abs(detected - expected).max(), np.abs(detected[::-1] - expected).max())
        assert error < 1.5, f"checkerboard corner {error:.2f} px from its true RGB position"
    assert found >= 2, "OpenCV finds the checkerboard in the lit RGB frames"
    h = truth["homography_rgb_to_event"]
    rgb = np.concatenate([truth["board_corners_rgb_px"][0], np.ones((40, 1))], axis=1)
    mapped = (h @ rgb.T).T
    assert np.abs(mapped[:, :2] / mapped[:, 2:] - truth["board_corners_event_px"][0]).max() < 1e-6
    # events flash on the board when it blinks: most events of a blink window fall inside its corners
    windows = truth["exposure_t_sensor_us"]
    changes = np.flatnonzero(np.diff(lit.astype(int)) != 0) + 1
    inside = []
    for i in changes[:6]:
        events = calibration.cd[(calibration.cd["t"] > windows[i - 1]) & (calibration.cd["t"] <= windows[i])]
        corners = truth["board_corners_event_px"][i]
        x0, y0 = corners.min(axis=0) - 40
        x1, y1 = corners.max(axis=0) + 40
        on_board = (events["x"] >= x0) & (events["x"] <= x1) & (events["y"] >= y0) & (events["y"] <= y1)
        inside.append(on_board.mean())
    assert np.median(inside) > 0.5, f"only {np.median(inside):.0%} of the blink's events on the board"


@pytest.mark.slow
def test_enavi_calibrate_recovers_the_homography_from_the_smoke_calibration_episode(
    smoke_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The shortest preset calibration episode (2.5 s) already holds two still poses of the board."""
    from enavi_sync.commands.calibrate import main as calibrate_main
    from enavi_sync.core.homography import load_calibration

    out = tmp_path / "homography.yaml"
    capsys.readouterr()
    assert calibrate_main([str(smoke_run / "office_a-calibration-normal-002"), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    views = int(printed.split("enavi-calibrate: ")[1].split()[0])
    truth_rms = float(printed.split("true homography: RMS ")[1].split()[0])
    calibration = load_calibration(out)
    assert views >= 2 and calibration.inliers >= 70, printed
    # two poses near the centre: the fit extrapolates to the frame's edges (8 s: < 1 px, test_sync_sim)
    assert calibration.rms_error_px < 1.0 and truth_rms < 2.5, printed


# --- reproducibility, storage, faults ----------------------------------------------------------


def _small_episode(name: str = "office_a-P2-S2-normal-000", **changes: Any) -> EpisodeSpec:
    fields: dict[str, Any] = {
        "name": name,
        "map": "office_a",
        "path": "P2",
        "subject": "S2",
        "lighting": "normal",
        "duration_s": 1.0,
        "seed": 11,
    }
    fields.update(changes)
    return EpisodeSpec(**fields)


def test_same_seed_gives_byte_identical_episodes(tmp_path: Path) -> None:
    spec = _small_episode()
    write_episode(SMALL, spec, tmp_path / "a" / spec.name)
    write_episode(SMALL, spec, tmp_path / "b" / spec.name)
    write_episode(SMALL, dataclasses.replace(spec, seed=12), tmp_path / "c" / spec.name)
    first, second, other = (_sha(tmp_path / run / spec.name) for run in ("a", "b", "c"))
    assert first == second
    assert first[f"{spec.name}_0.mcap"] != other[f"{spec.name}_0.mcap"]


def test_sqlite3_bags_read_back_and_mcap_bags_read_with_an_independent_reader(tmp_path: Path) -> None:
    spec = _small_episode(duration_s=0.5)
    write_episode(SMALL, spec, tmp_path / "sql" / spec.name, storage="sqlite3")
    write_episode(SMALL, spec, tmp_path / "mcap" / spec.name)
    assert (tmp_path / "sql" / spec.name / f"{spec.name}_0.db3").is_file()
    sql = read_episode(tmp_path / "sql" / spec.name)
    mcap = read_episode(tmp_path / "mcap" / spec.name)
    assert len(sql.cd) == len(mcap.cd) > 0
    assert np.array_equal(sql.image_stamps_ns, mcap.image_stamps_ns)

    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    counts: dict[str, int] = {}
    with (tmp_path / "mcap" / spec.name / f"{spec.name}_0.mcap").open("rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _, channel, _, message in reader.iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == "/image_raw":
                assert (message.width, message.height, message.encoding) == (128, 96, "rgb8")
    assert counts["/image_raw"] == len(mcap.image_stamps_ns)
    assert set(counts) == {
        "/event_camera/events",
        "/image_raw",
        "/camera_info",
        "/odom",
        "/commands/velocity",
        "/joy",
    }


def test_missing_trigger_line_leaves_no_trigger_words_but_frames_keep_coming(tmp_path: Path) -> None:
    spec = _small_episode(faults=FaultSpec(trigger_line=False))
    write_episode(SMALL, spec, tmp_path / spec.name)
    data = read_episode(tmp_path / spec.name)
    assert len(data.triggers) == 0
    rate_hz = 1e9 / np.median(np.diff(data.image_stamps_ns))
    assert abs(rate_hz - 30.0) < 1.0, f"frames at {rate_hz:.2f} Hz without the trigger line"
    assert data.metadata["parameters"]["faults"]["trigger_line"] is False


def test_an_interrupted_episode_leaves_nothing_behind(tmp_path: Path) -> None:
    def interrupt(t_s: float) -> None:
        if t_s > 0.3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_episode(SMALL, _small_episode(), tmp_path / "episode", on_period=interrupt)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("argv", "reason"),
    [
        (["--preset", "tiny"], "unknown preset 'tiny'"),
        (["--preset", "smoke", "--event-size", "2000x720"], "event sensor 2000x720 is impossible"),
        (["--preset", "smoke", "--event-size", "640by360"], "expected WIDTHxHEIGHT"),
        (["--preset", "smoke", "--storage", "zip"], "unknown storage 'zip'"),
        (["--preset", "smoke", "--light", "dusk"], "unknown light 'dusk'"),
    ],
)
def test_bad_input_is_one_line_and_exit_1_and_writes_nothing(
    argv: list[str], reason: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    assert main([*argv, "--out", str(out)]) == 1
    error = capsys.readouterr().err.strip()
    assert error.startswith("enavi-sim: ") and reason in error and "\n" not in error, error
    assert not out.exists()


def test_an_existing_output_is_refused_without_overwrite(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    assert main(["--preset", "smoke", "--out", str(out)]) == 1
    assert "exists and is not empty (use --overwrite" in capsys.readouterr().err
    assert [p.name for p in out.iterdir()] == ["keep.txt"]


def test_explicit_command_line_choices_shape_every_episode_and_overwrite_reproduces_them(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    argv = [
        "--preset", "demo", "--out", str(out), "--seed", "7", "--storage", "sqlite3",
        "--map", "lab_b", "hallway_c", "--path", "P3", "--subject", "S2", "--light", "low",
        "--duration-s", "0.5", "--episodes", "2", "--calibration", "1",
        "--event-size", "160x90", "--rgb-size", "128x96",
    ]  # fmt: skip
    assert main(argv) == 0
    expected = {
        "lab_b-P3-S2-low-000": ("lab_b", "P3", "S2", "low"),
        "hallway_c-P3-S2-low-001": ("hallway_c", "P3", "S2", "low"),
        "lab_b-calibration-normal-002": ("lab_b", "", "", "normal"),
    }
    assert sorted(p.name for p in out.iterdir()) == sorted([*expected, RUN_FILE])
    for index, (name, choice) in enumerate(expected.items()):
        meta = yaml.safe_load((out / name / METADATA_FILE).read_text())
        assert (meta["map"], meta["path"], meta["subject"], meta["lighting"]) == choice, name
        assert meta["event_sensor"] == {"width": 160, "height": 90}
        assert meta["rgb_sensor"] == {"width": 128, "height": 96, "encoding": "rgb8"}
        assert meta["duration_s"] == pytest.approx(0.5)
        assert meta["parameters"]["storage"] == "sqlite3"
        assert meta["parameters"]["episode"]["seed"] == 7 * 100_003 + index
        assert (out / name / f"{name}_0.db3").is_file() and not list((out / name).glob("*.mcap"))
    data = read_episode(out / "hallway_c-P3-S2-low-001")
    assert data.images is not None and data.images.shape[1:] == (96, 128, 3)
    assert 14 <= len(data.image_stamps_ns) <= 16, "0.5 s at 30 Hz"
    assert len(data.cd) > 0 and data.cd["x"].max() < 160 and data.cd["y"].max() < 90
    before = {name: _sha(out / name) for name in expected}
    capsys.readouterr()
    assert main(argv) == 1
    assert "exists and is not empty (use --overwrite" in capsys.readouterr().err
    assert main([*argv, "--overwrite"]) == 0
    assert {name: _sha(out / name) for name in expected} == before, "same seed, same bytes (sqlite3 too)"


@pytest.mark.parametrize(
    ("argv", "reason"),
    [
        (["--seed", "-1"], "--seed must not be negative, got -1"),
        (["--duration-s", "0"], "duration_s must be in [0.2, 3600.0], got 0.0"),
        (["--episodes", "0", "--calibration", "0"], "nothing to simulate"),
        (["--subject", "S9"], "unknown subject 'S9'"),
        (["--rgb-size", "32x24"], "RGB camera 32x24 is impossible"),
        (["--drop-packets", "0.9"], "dropped_packet_fraction must be in"),
    ],
)
def test_more_bad_choices_are_refused_before_any_work(
    argv: list[str], reason: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    assert main(["--preset", "smoke", "--out", str(out), *argv]) == 1
    error = capsys.readouterr().err.strip()
    assert error.startswith("enavi-sim: ") and reason in error and "\n" not in error, error
    assert not out.exists()


def test_an_output_that_cannot_be_created_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    assert main(["--preset", "smoke", "--out", str(blocker / "run")]) == 1
    error = capsys.readouterr().err.strip()
    assert error == f"enavi-sim: cannot create {blocker / 'run'}: Not a directory", error
