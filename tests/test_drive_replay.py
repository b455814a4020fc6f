"""enavi-replay: a bag through the real sync and policy nodes scores as enavi-eval scores its episode file."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import pytest

from enavi_apps.replay import main as replay_main
from enavi_policy.model.configuration import PolicyConfig, TrainConfig
from enavi_policy.training.evaluate import main as eval_main
from enavi_policy.training.train import train_policy
from enavi_sync.commands.convert import main as convert_main
from enavi_testing.policy_episodes import write_blob_dataset
from enavi_testing.sync_episodes import EpisodeSpec, write_episode

pytestmark = [pytest.mark.ros, pytest.mark.usefixtures("one_torch_thread")]

OUT_WIDTH, OUT_HEIGHT = 48, 32
SPEC = EpisodeSpec(duration_s=1.2, packet_us=2_000, ground_truth=False, seed=11)


@pytest.fixture(scope="module")
def episode(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    """(bag folder, sync params file, the dataset enavi-convert made of it)."""
    folder = tmp_path_factory.mktemp("episode")
    params = folder / "sync.yaml"
    params.write_text(
        f"/**:\n  ros__parameters:\n    output_width: {OUT_WIDTH}\n    output_height: {OUT_HEIGHT}\n"
    )
    write_episode(folder / "bags", SPEC)
    assert convert_main([str(folder / "bags"), "--out", str(folder / "data"), "--params", str(params)]) == 0
    return folder / "bags" / SPEC.name, params, folder / "data"


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small ENP-Fusion trained for one epoch at the episode's output size."""
    blob = tmp_path_factory.mktemp("blob")
    write_blob_dataset(blob, episodes_per_group=3, frames=16, height=OUT_HEIGHT, width=OUT_WIDTH)
    run = tmp_path_factory.mktemp("run") / "fusion"
    config = PolicyConfig(
        modality="fusion", input_height=OUT_HEIGHT, input_width=OUT_WIDTH, rgb_weights="none"
    )
    recipe = TrainConfig(split="single_normal", batch_size=16, max_epochs=1, num_workers=0)
    train_policy(blob, run, config, recipe, log=io.StringIO())
    return run / "best"


def test_replay_mae_matches_enavi_eval_on_the_converted_episode(
    episode: tuple[Path, Path, Path],
    checkpoint: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    bag, params, data = episode
    report = tmp_path / "report"
    argv = ["--checkpoint", str(checkpoint), "--data", str(data), "--report", str(report)]
    assert eval_main([*argv, "--split", "train", "--manifest-split", "single_normal", "--no-plots"]) == 0
    rows = list(csv.DictReader((report / "episodes.csv").open()))
    (row,) = [r for r in rows if r["method"] == "ENP-Fusion"]
    capsys.readouterr()

    result_file = tmp_path / "replay.json"
    argv = [str(bag), "--model", str(checkpoint), "--params", str(params), "--json", str(result_file)]
    assert replay_main(argv) == 0
    printed = capsys.readouterr().out
    result = json.loads(result_file.read_text())
    assert "MAE vs expert, model output" in printed and "observation->Twist ms" in printed
    # Every frame enavi-convert wrote became an observation, and the policy answered each one.
    assert result["observations"] == int(row["frames"]) == result["answered"]
    assert result["scored_frames"] == int(row["scored_frames"])
    assert result["model_mae"]["linear_mps"] == pytest.approx(float(row["linear_mae_mps"]), rel=1e-4)
    assert result["model_mae"]["angular_rps"] == pytest.approx(float(row["angular_mae_rps"]), rel=1e-4)
    assert result["model_mae"]["total"] == pytest.approx(float(row["total_mae"]), rel=1e-4)
    assert result["twists"] >= result["answered"]
    assert result["rejected"] == 0 and result["inference_errors"] == 0
    latency = result["latency_ms"]["observation_to_twist"]
    assert 0 < latency["p50"] <= latency["p99"] <= latency["max"]
    assert result["latency_ms"]["inference"]["p50"] > 0


def test_replay_refuses_bad_input_in_one_line(
    episode: tuple[Path, Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag, _, _ = episode
    model = tmp_path / "tiny.onnx"
    from enavi_testing.tiny_onnx import build_tiny_policy

    build_tiny_policy(model, modality="event", height=OUT_HEIGHT, width=OUT_WIDTH)
    existing = tmp_path / "exists.json"
    existing.write_text("{}")
    broken = tmp_path / "broken.yaml"
    broken.write_text("/**:\n  ros__parameters:\n    output_width: [unclosed\n")
    cases = [
        ([str(tmp_path / "nowhere"), "--model", str(model)], "nowhere"),
        ([str(bag), "--model", str(tmp_path / "missing.onnx")], "missing.onnx: no such file"),
        ([str(bag), "--model", str(model), "--json", str(existing)], "exists already"),
        ([str(bag), "--model", str(model), "--params", str(broken)], "broken.yaml"),
        (
            [str(bag), "--model", str(model), "--policy-params", str(tmp_path / "p.yaml")],
            "p.yaml: no such file",
        ),
        ([str(bag), "--model", str(model)], "the model takes 48x32"),  # default output 320x180
    ]
    for argv, reason in cases:
        assert replay_main(argv) == 1, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert err[-1].startswith("enavi-replay: ") and reason in err[-1], (argv, err)
    assert existing.read_text() == "{}"
