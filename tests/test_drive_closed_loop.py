"""enavi-closed-loop: the sim, sync and policy nodes in one process, in lock-step, judged by their metrics."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from enavi_apps.closed_loop import EpisodeSetup, expert_metrics, main, run_closed_loop
from enavi_policy.errors import PolicyError
from enavi_policy.model.baseline import (
    GT_PERSON_BBOX,
    BaselineRunner,
    OnlinePid,
    PidGains,
    load_gains,
    pid_actions,
    pid_features,
)
from enavi_sync.formats import episode_file as ef
from enavi_testing.tiny_onnx import build_tiny_policy

SMALL_SIM = {"event_width": 160, "event_height": 90, "rgb_width": 128, "rgb_height": 96}
GAINS = PidGains(
    kp_omega=0.8,
    ki_omega=0.1,
    kd_omega=0.05,
    kp_v=1.5,
    ki_v=0.2,
    kd_v=0.1,
    height_setpoint=0.6,
    integral_limit=1.0,
    v_max_mps=0.7,
    omega_max_rps=1.0,
)

ORACLE_GAINS = PidGains(  # set by hand: turn towards the box, drive while it looks small (far)
    kp_omega=1.5,
    ki_omega=0.0,
    kd_omega=0.0,
    kp_v=6.0,
    ki_v=0.0,
    kd_v=0.0,
    height_setpoint=0.95,
    integral_limit=1.0,
    v_max_mps=0.7,
    omega_max_rps=1.0,
)


def _gains_file(path: Path, gains: PidGains) -> Path:
    path.write_text(json.dumps(dataclasses.asdict(gains)))
    return path


def _constant_model(path: Path, bias_v: float) -> Path:
    """A fusion model whose output ignores the observation: v = 0.5 tanh(bias_v) m/s, no turning."""
    return build_tiny_policy(
        path, modality="fusion", height=180, width=320, weights=[[0, 0]] * 3, bias=(bias_v, 0.0)
    )


@pytest.mark.ros
def test_the_policy_drives_the_simulated_base_and_the_metrics_follow(tmp_path: Path) -> None:
    setup = EpisodeSetup(duration_s=1.5)
    forward = run_closed_loop(
        setup, model=_constant_model(tmp_path / "forward.onnx", 1.0), sim_overrides=SMALL_SIM
    )
    still = run_closed_loop(
        setup, model=_constant_model(tmp_path / "still.onnx", 0.0), sim_overrides=SMALL_SIM
    )
    for result in (forward, still):
        assert result.metrics["finished"] and result.metrics["elapsed_s"] == pytest.approx(1.5, abs=0.05)
        assert 40 <= result.frames <= 46  # one observation per frame at 30 Hz
        assert result.answered == result.frames  # lock-step: every frame answered before the next
        assert result.answer_timeouts == 0 and not any(result.lost.values())
    # 0.5 tanh(1) = 0.38 m/s after the acceleration limits (0.8 m/s^2) and the base's own ramp.
    assert 0.25 < forward.metrics["travelled_m"] < 0.57
    assert still.metrics["travelled_m"] < 0.01
    assert forward.metrics["mean_distance_m"] < still.metrics["mean_distance_m"]
    latency = forward.latency_ms["observation_to_twist"]
    assert 0 < latency["p50"] <= latency["p99"]


@pytest.mark.ros
def test_enavi_closed_loop_drives_with_the_baseline_and_writes_json(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    gains = tmp_path / "gains.json"
    gains.write_text(json.dumps(dataclasses.asdict(GAINS)))
    out = tmp_path / "run.json"
    argv = [
        "--baseline",
        str(gains),
        "--duration-s",
        "1.0",
        "--light",
        "low",
        "--seed",
        "3",
        "--json",
        str(out),
    ]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    result = json.loads(out.read_text())
    assert result["driver"]["kind"] == "baseline" and "hog + PID" in result["driver"]["model"]
    assert result["episode"] == {
        "map": "office_a",
        "path": "P1",
        "subject": "S1",
        "lighting": "low",
        "duration_s": 1.0,
        "seed": 3,
        "event_width": 640,
        "event_height": 360,
        "rgb_width": 400,
        "rgb_height": 320,
        "start_fraction": 0.0,
    }
    # HOG is slow: when a step releases two frames at once, the first answer may be overtaken
    # by the second before the executor takes it (counted as superseded, not answered).
    assert result["metrics"]["finished"] and result["frames"] >= 25
    assert result["frames"] - 2 <= result["answered"] <= result["frames"]
    assert f"travelled {result['metrics']['travelled_m']:.2f} m" in printed


def test_enavi_closed_loop_refuses_bad_input_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    model = _constant_model(tmp_path / "m.onnx", 0.0)
    existing = tmp_path / "exists.json"
    existing.write_text("{}")
    not_gains = tmp_path / "not_gains.json"
    not_gains.write_text('{"kp_omega": 1}')
    cases = [
        (["--model", str(tmp_path / "missing.onnx")], "missing.onnx: no such file"),
        (
            ["--model", str(model), "--light", "dusk"],
            "parameter lighting = 'dusk': must be one of normal, low",
        ),
        (["--model", str(model), "--json", str(existing)], "exists already"),
        (["--baseline", str(not_gains)], "no detector+PID gains in it"),
        (["--model", str(model), "--params", str(tmp_path / "none.yaml")], "none.yaml: no such file"),
        (["--model", str(model), "--duration-s", "0"], "--duration-s 0.0"),
        (["--model", str(model), "--event-size", "640"], "--event-size '640': expected WIDTHxHEIGHT"),
        (["--model", str(model), "--rgb-size", "8x8"], "parameter rgb_width = 8: must be >="),
        (["--model", str(model), "--start-fraction", "1.5"], "--start-fraction 1.5: must be in 0..1"),
    ]
    for argv, reason in cases:
        assert main(argv) == 1, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert err[-1].startswith("enavi-closed-loop: ") and reason in err[-1], (argv, err)
    assert existing.read_text() == "{}"


def test_online_pid_gives_the_offline_baselines_actions() -> None:
    rng = np.random.default_rng(4)
    n, width, height = 60, 320, 180
    centre = 160 + 60 * np.sin(np.arange(n) / 7)
    tall = 60 + 30 * np.cos(np.arange(n) / 11)
    boxes = np.stack([centre - 20, 100 - tall / 2, centre + 20, 100 + tall / 2], axis=1)
    boxes[rng.random(n) < 0.15] = np.nan  # frames where nobody is seen
    t_s = np.cumsum(rng.uniform(0.03, 0.04, n))
    offline = pid_actions(pid_features(boxes, t_s - t_s[0], width, height), GAINS)
    pid = OnlinePid(GAINS)
    online = np.stack([pid.step(box, t - t_s[0], width, height) for box, t in zip(boxes, t_s, strict=True)])
    np.testing.assert_allclose(online, offline, atol=1e-6)
    assert np.abs(offline).max() > 0.05 and (offline[np.isnan(boxes[:, 0])] == 0).all()


def test_baseline_gains_come_from_an_eval_report_or_a_file(tmp_path: Path) -> None:
    report = tmp_path / "report"
    report.mkdir()
    document = {"methods": [{"name": "ENP-Event"}, {"name": "HOG + PID", "gains": dataclasses.asdict(GAINS)}]}
    (report / "report.json").write_text(json.dumps(document))
    assert load_gains(report) == GAINS == load_gains(report / "report.json")
    runner = BaselineRunner(report)
    assert runner.modality == "rgb" and "hog + PID" in runner.description
    blank = np.zeros((180, 320, 3), np.uint8)
    assert runner.predict_at(blank, None, 1_000_000_000).tolist() == [0.0, 0.0]  # nobody seen: stand still
    oracle = BaselineRunner(report, detector="oracle")
    assert oracle.truth is not None and "oracle + PID" in oracle.description
    with pytest.raises(PolicyError, match=r"no ground truth for the observation stamped 1\.000 s"):
        oracle.predict_at(blank, None, 1_000_000_000)  # no truth for that frame: no action at all
    with pytest.raises(PolicyError, match="not JSON"):
        (tmp_path / "bad.json").write_text("{")
        load_gains(tmp_path / "bad.json")


def test_the_expert_reference_drives_the_same_episode_without_ros(tmp_path: Path) -> None:
    out = tmp_path / "expert.json"
    assert main(["--expert", "--duration-s", "3", "--light", "low", "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["driver"]["kind"] == "expert" and result["episode"]["lighting"] == "low"
    metrics = result["metrics"]
    assert metrics["finished"] and metrics["elapsed_s"] == pytest.approx(3.0, abs=0.05)
    assert metrics["travelled_m"] > 0.5 and metrics["person_in_view_fraction"] > 0.9


def test_an_episode_can_start_along_its_path(tmp_path: Path) -> None:
    runs = {}
    for fraction in ("0", "0.6"):
        out = tmp_path / f"expert-{fraction}.json"
        assert main(["--expert", "--duration-s", "2", "--start-fraction", fraction, "--json", str(out)]) == 0
        runs[fraction] = json.loads(out.read_text())
    assert runs["0.6"]["episode"]["start_fraction"] == 0.6
    progress = {k: r["metrics"]["path_progress_fraction"] for k, r in runs.items()}
    assert progress["0"] < 0.15 < 0.4 < progress["0.6"] < 0.9, progress
    assert runs["0.6"]["metrics"]["person_in_view_fraction"] > 0.9


@pytest.mark.ros
def test_the_oracle_baseline_follows_the_person_in_closed_loop(tmp_path: Path) -> None:
    """The simulator's truth box drives the PID through the policy node: the robot goes after the person."""
    gains = _gains_file(tmp_path / "oracle.json", ORACLE_GAINS)
    setup = EpisodeSetup(duration_s=3.0)
    result = run_closed_loop(setup, baseline=gains, detector="oracle", sim_overrides=SMALL_SIM)
    assert result.driver["kind"] == "baseline" and "oracle + PID" in result.driver["model"]
    assert result.answered == result.frames and result.answer_timeouts == 0 and not any(result.lost.values())
    assert (
        result.detections() == len(result.baseline_boxes) == result.frames
    )  # it sees the person in every frame
    metrics = result.metrics
    assert metrics["travelled_m"] > 1.0  # it follows: the person walks away at about 1 m/s
    assert metrics["person_in_view_fraction"] > 0.95 and metrics["losses"] == 0 and metrics["collisions"] == 0
    assert metrics["mean_distance_m"] < 2.6  # standing still it would fall far behind


@pytest.mark.ros
def test_the_online_oracle_box_is_the_offline_one(tmp_path: Path) -> None:
    """The same episode (the simulated teleoperator driving) written by enavi-sim and converted by
    enavi-convert, and streamed live by enavi-sim-node through the sync and policy nodes: the box the
    online oracle steers by equals ``ground_truth/person_bbox_px`` of the same frame (by stamp)."""
    from enavi_sim.episode import write_episode
    from enavi_sim.node import SimNodeConfig
    from enavi_sync.commands.convert import convert_episode
    from enavi_sync.core.sync_params import SyncParams

    setup = EpisodeSetup(duration_s=2.0)
    sim_values = {**dataclasses.asdict(setup), **SMALL_SIM, "expert_drives": True}
    config = SimNodeConfig(**sim_values)
    bag = tmp_path / "bags" / config.episode().name
    write_episode(config.world(), config.episode(), bag)
    converted = convert_episode(str(bag), str(tmp_path / "data"), SyncParams(), None)
    assert converted.status == "converted", converted.reason
    with ef.open_episode(converted.file) as episode:
        offline = dict(
            zip(episode[ef.T_HOST_NS][:].tolist(), np.asarray(episode[GT_PERSON_BBOX][:], float), strict=True)
        )
    online = run_closed_loop(
        setup,
        baseline=_gains_file(tmp_path / "oracle.json", ORACLE_GAINS),
        detector="oracle",
        sim_overrides={**SMALL_SIM, "expert_drives": True},
    )
    boxes = {item["stamp_ns"]: np.asarray(item["box_px"], float) for item in online.baseline_boxes}
    common = sorted(set(boxes) & set(offline))
    # the live sync node holds back the stream's last frame (enavi-replay's note); all others pair up
    assert len(common) >= len(offline) - 1 >= 30
    assert np.isfinite(np.stack([offline[s] for s in common])).all()  # the person is in view throughout
    np.testing.assert_allclose(
        np.stack([boxes[s] for s in common]), np.stack([offline[s] for s in common]), atol=1e-4
    )
    # the world was the teleoperator's, not the baseline's: it drove as the expert reference does
    expert = expert_metrics(setup, sim_overrides=SMALL_SIM)
    assert (
        online.metrics["travelled_m"] == pytest.approx(expert["travelled_m"], abs=1e-9)
        and expert["travelled_m"] > 0.2
    )
