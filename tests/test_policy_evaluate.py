"""enavi-eval and the detector+PID baseline: Table 3 per lighting, per-episode rows, plots."""

from __future__ import annotations

import csv
import dataclasses
import io
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from enavi_policy.errors import PolicyError
from enavi_policy.model.baseline import (
    MIN_TUNING_FRAMES,
    HogDetector,
    OracleDetector,
    PidGains,
    YoloDetector,
    detect_episode,
    pid_actions,
    pid_features,
    tune_pid,
)
from enavi_policy.model.configuration import PolicyConfig, TrainConfig
from enavi_policy.training.data import split_episodes
from enavi_policy.training.evaluate import baseline_method, gains_from_report, mae, main
from enavi_policy.training.train import train_policy
from enavi_sync.formats import episode_file as ef
from enavi_testing.policy_episodes import (
    BLOB_GAIN_OMEGA_RPS,
    BLOB_GAIN_V_MPS,
    BLOB_HEIGHT_SETPOINT,
    write_blob_dataset,
    write_blob_episode,
)

H, W = 32, 48


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("blob")
    write_blob_dataset(folder, episodes_per_group=5, frames=20, height=H, width=W, nan_action_every=7)
    return folder


@pytest.fixture(scope="module")
def checkpoint(data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    run = tmp_path_factory.mktemp("run") / "event"
    config = PolicyConfig(modality="event", input_height=H, input_width=W, rgb_weights="none")
    recipe = TrainConfig(split="single_normal", batch_size=16, max_epochs=1, num_workers=0)
    train_policy(data, run, config, recipe, log=io.StringIO())
    return run


def test_oracle_pid_tuned_on_training_episodes_recovers_the_expert(data: Path) -> None:
    detector = OracleDetector()
    tuning = []
    for ref in split_episodes(data, "single_normal", "train"):
        boxes, t_s, width, height = detect_episode(detector, ref.path)
        with ef.open_episode(ref.path) as episode:
            tuning.append((pid_features(boxes, t_s, width, height), episode[ef.ACTION][:]))
    gains = tune_pid(tuning)
    assert gains.kp_omega == pytest.approx(BLOB_GAIN_OMEGA_RPS, rel=0.05)
    assert gains.kp_v == pytest.approx(BLOB_GAIN_V_MPS, rel=0.05)
    assert gains.height_setpoint == pytest.approx(BLOB_HEIGHT_SETPOINT, abs=0.021)
    test = split_episodes(data, "single_normal", "test_normal")[0]
    boxes, t_s, width, height = detect_episode(detector, test.path)
    with ef.open_episode(test.path) as episode:
        expert = episode[ef.ACTION][:]
    linear, angular, scored = mae(pid_actions(pid_features(boxes, t_s, width, height), gains), expert)
    assert scored == len(expert) - len(expert) // 7
    assert linear < 0.02 and angular < 0.02  # the labels' own noise is 0.005


def test_too_few_detections_are_not_tuned_on(data: Path) -> None:
    tuning = []
    for ref in split_episodes(data, "single_normal", "train"):
        boxes, t_s, width, height = detect_episode(OracleDetector(), ref.path)
        with ef.open_episode(ref.path) as episode:
            tuning.append((pid_features(boxes, t_s, width, height), episode[ef.ACTION][:]))
    seen = [np.flatnonzero(f.visible & np.isfinite(a).all(axis=1)) for f, a in tuning]
    assert sum(len(rows) for rows in seen) >= MIN_TUNING_FRAMES
    per_episode = (MIN_TUNING_FRAMES - 1) // len(seen)  # a detector that fires this often
    kept = [rows[:per_episode] for rows in seen]
    assert 3 <= sum(len(rows) for rows in kept) < MIN_TUNING_FRAMES  # enough for 3 gains, not for sense
    sparse = []
    for (features, actions), rows in zip(tuning, kept, strict=True):
        visible = np.zeros_like(features.visible)
        visible[rows] = True
        sparse.append((dataclasses.replace(features, visible=visible), actions))
    with pytest.raises(PolicyError, match=rf"only \d+ training frames .*at least {MIN_TUNING_FRAMES}"):
        tune_pid(sparse)


def test_pid_commands_zero_while_nobody_is_seen() -> None:
    boxes = np.array([[10, 5, 20, 30], [np.nan] * 4, [12, 5, 22, 30]], dtype=float)
    features = pid_features(boxes, np.array([0.0, 1 / 30, 2 / 30]), 48, 32)
    gains = PidGains(1.0, 0.5, 0.1, 1.0, 0.0, 0.0, 0.8, 1.0, 0.5, 1.0)
    action = pid_actions(features, gains)
    assert np.array_equal(action[1], [0.0, 0.0])
    assert action[0, 1] > 0  # person left of centre: turn left (REP-103, positive omega)
    assert 0 < action[0, 0] <= 0.5  # far (small box): forward, clamped to v_max


def _draw_person(height: int = 360, width: int = 640, cx: int = 320) -> np.ndarray:
    image = np.full((height, width, 3), 200, np.uint8)
    top = 60
    cv2.circle(image, (cx, top + 18), 16, (60, 50, 40), -1)
    cv2.rectangle(image, (cx - 24, top + 36), (cx + 24, top + 140), (40, 40, 90), -1)
    for dx, length in ((-40, 130), (40, 130)):
        cv2.line(image, (cx + dx // 2 + dx // 4, top + 40), (cx + dx, top + length), (40, 40, 90), 12)
    for dx in (-1, 1):
        cv2.line(image, (cx + 12 * dx, top + 140), (cx + 20 * dx, top + 250), (30, 30, 30), 16)
    return image


def test_hog_finds_a_drawn_person() -> None:
    box = HogDetector(upscale=1.0).detect(_draw_person(cx=380))
    assert np.isfinite(box).all()
    assert box[0] < 380 < box[2] and box[1] < 100 and box[3] > 250
    assert not np.isfinite(HogDetector(upscale=1.0).detect(np.full((360, 640, 3), 200, np.uint8))).any()


def test_yolo_without_its_weights_says_so_in_one_line(tmp_path: Path) -> None:
    with pytest.raises(PolicyError) as raised:
        YoloDetector(tmp_path / "yolov8n.pt")
    message = str(raised.value)
    assert "\n" not in message
    assert "ultralytics" in message or "cannot be downloaded offline" in message


def test_oracle_needs_ground_truth(tmp_path: Path) -> None:
    path = tmp_path / "plain.h5"
    attrs = {"episode": "plain", "metadata": {"lighting": "normal"}}
    with ef.EpisodeWriter(path, height=H, width=W, attrs=attrs) as writer:
        writer.append(
            rgb=np.zeros((H, W, 3), np.uint8),
            events=np.zeros((H, W, 2), np.uint16),
            action=np.zeros(2, np.float32),
            cmd=np.zeros(2, np.float32),
            t_host_ns=0,
            window_us=(0, 1),
            event_count=0,
            frame_index=0,
        )
    with pytest.raises(PolicyError, match="no ground_truth/person_bbox_px"):
        detect_episode(OracleDetector(), path)


def test_enavi_eval_writes_table3_per_lighting_with_episode_rows(
    data: Path, checkpoint: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    report = tmp_path / "report"
    argv = ["--checkpoint", str(checkpoint), "--data", str(data), "--report", str(report)]
    argv += ["--baseline", "detector-pid", "--detector", "oracle"]
    assert main(argv) == 0
    table = (report / "table3.md").read_text()
    assert capsys.readouterr().out == table
    header = table.splitlines()[0]
    assert "Normal-Light Linear MAE" in header and "Low-Light Total MAE" in header
    assert [line.split(" | ")[0] for line in table.splitlines()[2:6]] == [
        "| ENP-Event",
        "| Oracle + PID",
        "| Constant mean (train)",
        "| Constant median (train)",
    ]
    episodes = list(csv.DictReader((report / "episodes.csv").open()))
    test_names = {r.name for r in split_episodes(data, "single_normal", "test_normal")}
    test_names |= {r.name for r in split_episodes(data, "single_normal", "test_low")}
    assert {r["episode"] for r in episodes} == test_names
    assert {r["lighting"] for r in episodes} == {"normal", "low"}
    # Every per-episode figure follows from the trajectory written beside it.
    for row in episodes:
        with (report / "trajectories" / f"{row['episode']}.csv").open() as stream:
            trajectory = list(csv.DictReader(stream))
        expert = np.array([[float(r["expert_v_mps"]), float(r["expert_omega_rps"])] for r in trajectory])
        predicted = np.array(
            [[float(r[f"{row['method']} v_mps"]), float(r[f"{row['method']} omega_rps"])] for r in trajectory]
        )
        linear, angular, scored = mae(predicted, expert)
        assert int(row["scored_frames"]) == scored < int(row["frames"])  # the NaN labels are left out
        assert float(row["linear_mae_mps"]) == pytest.approx(linear, rel=1e-5)
        assert float(row["angular_mae_rps"]) == pytest.approx(angular, rel=1e-5)
    summary = list(csv.DictReader((report / "summary.csv").open()))
    oracle = {r["lighting"]: r for r in summary if r["method"] == "Oracle + PID"}
    constant = {r["lighting"]: r for r in summary if r["method"] == "Constant mean (train)"}
    for lighting in ("normal", "low"):
        assert float(oracle[lighting]["total_mae"]) < 0.3 * float(constant[lighting]["total_mae"])
    train = split_episodes(data, "single_normal", "train")
    known_rows = []
    for ref in train:
        with ef.open_episode(ref.path) as episode:
            known_rows.append(episode[ef.ACTION][:])
    known = np.concatenate(known_rows)
    known = known[np.isfinite(known).all(axis=1)]
    methods = json.loads((report / "report.json").read_text())["methods"]
    medians = [m["median_action"] for m in methods if "median_action" in m]
    np.testing.assert_allclose(medians, [np.median(known, axis=0)], rtol=1e-6)
    plots = sorted(p.name for p in (report / "plots").iterdir())
    assert plots == sorted(f"{n}.png" for n in test_names)
    assert (report / "plots" / plots[0]).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    document = json.loads((report / "report.json").read_text())
    assert document["manifest_split"] == "single_normal" and document["split"] == "test"
    assert gains_from_report(report) is not None


def test_enavi_eval_refuses_bad_input_in_one_line(
    data: Path, checkpoint: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "taken").mkdir()
    cases = [
        (
            ["--checkpoint", str(tmp_path / "nope"), "--data", str(data), "--report", str(tmp_path / "r")],
            "no such checkpoint",
        ),
        (
            ["--checkpoint", str(checkpoint), "--data", str(data), "--report", str(tmp_path / "taken")],
            "exists already",
        ),
        (
            [
                "--checkpoint",
                str(checkpoint),
                "--data",
                str(data),
                "--report",
                str(tmp_path / "r"),
                "--split",
                "tset",
            ],
            "has no part 'tset'",
        ),
        (
            [
                *("--baseline", "detector-pid", "--detector", "yolo", "--manifest-split", "single_normal"),
                *(
                    "--data",
                    str(data),
                    "--report",
                    str(tmp_path / "r"),
                    "--yolo-weights",
                    str(tmp_path / "no.pt"),
                ),
            ],
            "yolo",
        ),
    ]
    for argv, expected in cases:
        assert main(argv) == 1
        err = capsys.readouterr().err.strip()
        assert err.startswith("enavi-eval: ") and expected in err and "\n" not in err, err
    assert not (tmp_path / "r").exists()


def test_hog_runs_over_an_episode(tmp_path: Path) -> None:
    path = tmp_path / "ep.h5"
    write_blob_episode(path, frames=3, height=H, width=W)
    boxes, t_s, width, height = detect_episode(HogDetector(), path)
    assert boxes.shape == (3, 4) and (width, height) == (W, H)
    assert t_s == pytest.approx([0.0, 1 / 30, 2 / 30], abs=1e-6)


def test_a_detector_that_never_fires_gives_an_untuned_standing_baseline(data: Path) -> None:
    warnings: list[str] = []
    train = split_episodes(data, "single_normal", "train")
    method = baseline_method("hog", train, warn=warnings.append)  # HOG sees no person in a blob
    assert method.name == "HOG + PID (untuned)"
    assert method.details["train_detection_rate"] == 0.0
    assert len(warnings) == 1 and "stands still" in warnings[0]
    test = split_episodes(data, "single_normal", "test_normal")[0]
    assert not method.predict(test.path).any()
