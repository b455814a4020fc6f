"""enavi-train: real learning on synthetic episodes, resume, divergence, DDP, the sweep, the CLI."""

from __future__ import annotations

import csv
import io
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from enavi_policy.errors import PolicyError
from enavi_policy.model.checkpoint import load_model, load_policy
from enavi_policy.model.configuration import RECIPES, PolicyConfig, TrainConfig
from enavi_policy.training.data import split_episodes
from enavi_policy.training.evaluate import constant_mean_method, evaluate, policy_method
from enavi_policy.training.sweep import run_sweep, write_table2
from enavi_policy.training.train import TrainingDivergedError, main, train_policy
from enavi_testing.policy_episodes import write_blob_dataset

H, W = 32, 48


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("blob")
    write_blob_dataset(folder, episodes_per_group=12, frames=24, height=H, width=W, nan_action_every=11)
    return folder


def _model(modality: str = "event", **changes) -> PolicyConfig:
    return PolicyConfig(modality=modality, input_height=H, input_width=W, rgb_weights="none", **changes)  # type: ignore[arg-type]


def _recipe(**changes) -> TrainConfig:
    values = {
        "split": "single_normal",
        "batch_size": 16,
        "learning_rate": 1e-3,
        "num_workers": 0,
        "batchnorm_momentum": 0.1,
        **changes,
    }
    return TrainConfig(**values)


def _log(run: Path) -> list[dict[str, str]]:
    with (run / "log.csv").open() as stream:
        return list(csv.DictReader(stream))


@pytest.mark.slow
@pytest.mark.parametrize("modality", ["event", "fusion"])
def test_policies_learn_to_beat_the_constant_mean(data: Path, tmp_path: Path, modality: str) -> None:
    result = train_policy(
        data,
        tmp_path / "run",
        _model(modality),
        _recipe(max_epochs=8),
        log=io.StringIO(),
    )
    assert result.epochs_run == 8 and 1 <= result.best_epoch <= 8
    assert result.rgb_features_cached == (modality == "fusion")
    assert "skipped (action NaN/inf" in result.train_rows
    test = split_episodes(data, "single_normal", "test_normal")
    train = split_episodes(data, "single_normal", "train")
    policy = load_policy(tmp_path / "run")
    scores, _ = evaluate([policy_method(policy), constant_mean_method(train)], test)
    learned, constant = scores[0], scores[1]
    assert learned.total_mae < 0.5 * constant.total_mae, (learned, constant)
    log = _log(tmp_path / "run")
    assert [int(r["epoch"]) for r in log] == list(range(1, 9))
    assert float(log[-1]["train_loss"]) < float(log[0]["train_loss"])
    saved = json.loads((tmp_path / "run" / "best" / "train_config.json").read_text())
    assert saved["learning_rate"] == 1e-3 and saved["split"] == "single_normal"


def test_resume_continues_exactly_where_the_run_stopped(data: Path, tmp_path: Path) -> None:
    recipe = _recipe(max_batches_per_epoch=3)
    quiet = io.StringIO()
    train_policy(data, tmp_path / "straight", _model(), recipe.replace(max_epochs=3), log=quiet)
    train_policy(data, tmp_path / "resumed", _model(), recipe.replace(max_epochs=2), log=quiet)
    saved = json.loads((tmp_path / "resumed" / "last" / "trainer_state.json").read_text())
    first_session_s = saved["trainer"]["wall_time_s"]
    result = train_policy(
        data,
        tmp_path / "resumed",
        _model(),
        recipe.replace(max_epochs=3),
        resume=True,
        explicit_train_fields={"max_epochs"},
        log=quiet,
    )
    assert result.epochs_run == 3
    assert 0 < first_session_s < result.wall_time_s  # the summary counts both sessions
    straight = load_model(tmp_path / "straight" / "last").state_dict()
    resumed = load_model(tmp_path / "resumed" / "last").state_dict()
    for key, value in straight.items():
        assert torch.equal(resumed[key], value), key
    columns = ("epoch", "train_loss", "val_mae_total", "best_val_mae_total")
    assert [[r[c] for c in columns] for r in _log(tmp_path / "resumed")] == [
        [r[c] for c in columns] for r in _log(tmp_path / "straight")
    ]
    with pytest.raises(PolicyError, match=r"--resume: learning_rate=0\.5 differs"):
        train_policy(
            data,
            tmp_path / "resumed",
            _model(),
            recipe.replace(max_epochs=4, learning_rate=0.5),
            resume=True,
            explicit_train_fields={"learning_rate"},
            log=quiet,
        )


def test_cached_rgb_features_train_the_same_model(data: Path, tmp_path: Path) -> None:
    quiet = io.StringIO()
    recipe = _recipe(max_epochs=2, max_batches_per_epoch=4)
    cached = train_policy(
        data, tmp_path / "cached", _model("rgb"), recipe.replace(cache_rgb_features="on"), log=quiet
    )
    plain = train_policy(
        data, tmp_path / "plain", _model("rgb"), recipe.replace(cache_rgb_features="off"), log=quiet
    )
    assert cached.rgb_features_cached and not plain.rgb_features_cached
    for a, b in zip(_log(tmp_path / "cached"), _log(tmp_path / "plain"), strict=True):
        assert float(a["train_loss"]) == pytest.approx(float(b["train_loss"]), rel=1e-4)
        assert float(a["val_mae_total"]) == pytest.approx(float(b["val_mae_total"]), rel=1e-4)
    with pytest.raises(PolicyError, match="cache_rgb_features=on is impossible: augmentation"):
        train_policy(
            data,
            tmp_path / "aug",
            _model("rgb"),
            recipe.replace(cache_rgb_features="on", augment_hflip=True),
            log=quiet,
        )


def test_a_diverging_loss_stops_with_a_reason(data: Path, tmp_path: Path) -> None:
    with pytest.raises(
        TrainingDivergedError, match=r"epoch 1, batch \d+: the loss is nan .*no checkpoint was written"
    ):
        train_policy(
            data,
            tmp_path / "run",
            _model(),
            _recipe(learning_rate=1e30, max_epochs=2),
            log=io.StringIO(),
        )


def test_cli_failures_are_one_line(data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "taken").mkdir()
    (tmp_path / "taken" / "something").write_text("x")
    cases = [
        (
            [
                "--data",
                str(tmp_path),
                "--split",
                "single_normal",
                "--modality",
                "event",
                "--out",
                str(tmp_path / "o"),
            ],
            "no manifest.json",
        ),
        (
            [
                "--data",
                str(data),
                "--split",
                "single_normal",
                "--modality",
                "event",
                "--out",
                str(tmp_path / "taken"),
                "--rgb-weights",
                "none",
            ],
            "exists already (use --resume",
        ),
        (
            [
                "--data",
                str(data),
                "--split",
                "single_normal",
                "--modality",
                "event",
                "--out",
                str(tmp_path / "o"),
                "--batch-size",
                "0",
            ],
            "batch_size=0",
        ),
    ]
    for argv, expected in cases:
        assert main(argv) == 1
        err = capsys.readouterr().err.strip()
        assert err.startswith("enavi-train: ") and expected in err and "\n" not in err, err
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_ddp_with_two_processes_follows_one_process(data: Path, tmp_path: Path) -> None:
    """Same global batches, gradients averaged: the losses agree (frozen BatchNorm: exactly)."""
    config = tmp_path / "config.yaml"
    config.write_text("model:\n  dropout: 0.0\n  attention_dropout: 0.0\n  head_dropout: 0.0\n")
    torchrun = Path(sys.executable).parent / "torchrun"
    logs = {}
    for processes in (1, 2):
        out = tmp_path / f"ddp{processes}"
        command = [str(torchrun), "--nproc-per-node", str(processes), "-m", "enavi_policy.training.train"]
        command += ["--data", str(data), "--split", "single_normal", "--modality", "rgb", "--out", str(out)]
        command += ["--rgb-weights", "none", "--epochs", "2", "--batch-size", "16", "--num-workers", "0"]
        command += ["--config", str(config), "--lr", "1e-3"]
        env = {**os.environ, "OMP_NUM_THREADS": "1"}
        done = subprocess.run(command, capture_output=True, text=True, timeout=240, env=env, check=False)
        assert done.returncode == 0, done.stderr[-3000:]
        logs[processes] = _log(out)
    for one, two in zip(logs[1], logs[2], strict=True):
        for key in ("train_loss", "val_mae_total"):
            assert float(two[key]) == pytest.approx(float(one[key]), rel=1e-4), key


@pytest.mark.slow
def test_sweep_writes_table_2(data: Path, tmp_path: Path) -> None:
    quiet = io.StringIO()
    recipe = _recipe(max_epochs=2, max_batches_per_epoch=2)
    results = run_sweep(
        data,
        tmp_path / "sweep",
        splits=["single_normal", "single_mixed"],
        modalities=["event", "rgb"],
        model_config=_model(),
        train_config=recipe,
        log=quiet,
    )
    assert [(r.split, r.modality) for r in results] == [
        ("single_normal", "event"),
        ("single_normal", "rgb"),
        ("single_mixed", "event"),
        ("single_mixed", "rgb"),
    ]
    table = (tmp_path / "sweep" / "table2.md").read_text()
    assert table.count("| single_mixed |") == 2 and "| Variation | Modal | Train* | Best | MAE |" in table
    rows = list(csv.DictReader((tmp_path / "sweep" / "table2.csv").open()))
    assert [int(r["epochs_run"]) for r in rows] == [2, 2, 2, 2]
    assert all(np.isfinite(float(r["best_val_mae_total"])) for r in rows)
    again = run_sweep(
        data,
        tmp_path / "sweep",
        splits=["single_normal"],
        modalities=["event"],
        model_config=_model(),
        train_config=recipe,
        log=quiet,
    )
    assert again[0] == results[0]  # finished variants are read back, not retrained


def test_the_authors_recipe_runs_every_epoch_without_amp(data: Path, tmp_path: Path) -> None:
    out = tmp_path / "authors"
    argv = ["--data", str(data), "--split", "single_normal", "--modality", "event", "--out", str(out)]
    argv += ["--rgb-weights", "none", "--recipe", "authors", "--epochs", "3", "--num-workers", "0"]
    argv += ["--max-batches-per-epoch", "1"]
    assert main(argv) == 0
    saved = json.loads((out / "train_config.json").read_text())
    assert (saved["batch_size"], saved["amp"], saved["early_stopping_patience"]) == (64, False, 0)
    assert saved["max_epochs"] == 3  # an explicit flag overrides the recipe's 50
    summary = json.loads((out / "summary.json").read_text())
    assert summary["epochs_run"] == 3 and summary["stopped"] == "reached max_epochs=3"
    defaults = TrainConfig.from_dict(RECIPES["authors"])
    assert (defaults.batch_size, defaults.max_epochs, defaults.amp, defaults.early_stopping_patience) == (
        64,
        50,
        False,
        0,
    )


def test_patience_zero_never_stops_early(data: Path, tmp_path: Path) -> None:
    # ENP-RGB (its encoder frozen, BatchNorm included) with a learning rate too small to change
    # anything: the validation MAE never improves after epoch 1, so patience 1 stops after epoch
    # 2, and patience 0 runs them all.
    recipe = _recipe(learning_rate=1e-12, max_batches_per_epoch=1, max_epochs=4)
    quiet = io.StringIO()
    stopping = train_policy(
        data, tmp_path / "p1", _model("rgb"), recipe.replace(early_stopping_patience=1), log=quiet
    )
    never = train_policy(
        data, tmp_path / "p0", _model("rgb"), recipe.replace(early_stopping_patience=0), log=quiet
    )
    assert stopping.epochs_run == 2 and stopping.stopped.startswith("early stopping")
    assert never.epochs_run == 4 and never.stopped == "reached max_epochs=4"
    write_table2(tmp_path, [never], train_config=recipe.replace(early_stopping_patience=0))
    assert "Train*: epochs run (no early stopping, at most 4)" in (tmp_path / "table2.md").read_text()
