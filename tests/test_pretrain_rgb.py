"""enavi-pretrain-rgb: a frozen-encoder file made from the simulator's ground truth."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from enavi_policy.model.modeling import load_backbone_weights
from enavi_policy.training.pretrain_rgb import box_iou, main
from enavi_testing.policy_episodes import write_blob_episode

HEIGHT, WIDTH = 48, 64


def _episodes(folder: Path, lighting: str, seeds: range, frames: int) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for seed in seeds:
        write_blob_episode(
            folder / f"{lighting}_{seed}.h5",
            frames=frames,
            height=HEIGHT,
            width=WIDTH,
            lighting=lighting,
            seed=seed,
        )
    return folder


def test_box_iou_of_known_boxes() -> None:
    a = np.array([[0.5, 0.5, 0.2, 0.2], [0.5, 0.5, 0.2, 0.2], [0.1, 0.1, 0.1, 0.1]])
    b = np.array([[0.5, 0.5, 0.2, 0.2], [0.6, 0.5, 0.2, 0.2], [0.9, 0.9, 0.1, 0.1]])
    np.testing.assert_allclose(box_iou(a, b), [1.0, 0.1 * 0.2 / (0.08 - 0.02), 0.0])


@pytest.mark.slow
def test_pretrained_encoder_finds_the_person_and_loads_as_rgb_weights(tmp_path: Path, capsys) -> None:
    train = _episodes(tmp_path / "train", "normal", range(6), frames=60)
    test = _episodes(tmp_path / "test", "normal", range(100, 102), frames=40)
    _episodes(tmp_path / "test", "low", range(200, 202), frames=40)
    out = tmp_path / "rgb.pth"

    status = main(
        ["--train", str(train), "--test", str(test), "--out", str(out), "--epochs", "8", "--batch-size", "16"]
    )

    assert status == 0
    report = json.loads((tmp_path / "rgb.pth.json").read_text())
    assert "not ImageNet" in report["what"]
    assert report["training_frames"] == 360
    quality = {q["lighting"]: q for q in report["test"]}
    assert set(quality) == {"normal", "low"}
    normal = quality["normal"]
    assert normal["frames"] == 80
    # It has learnt where the person is: well beyond always guessing the mean box.
    assert normal["box_iou_mean"] > normal["mean_box_iou_mean"] + 0.15
    assert normal["box_iou_mean"] > 0.3
    assert "box IoU" in capsys.readouterr().out

    state, sha256 = load_backbone_weights(str(out))
    assert state is not None and sha256 == report["weights_sha256"]
    assert all(key.startswith("features.") for key in state)
    saved = torch.load(out, weights_only=True)
    assert set(saved) == set(state)


def test_low_light_training_episodes_are_refused(tmp_path: Path, capsys) -> None:
    train = _episodes(tmp_path / "train", "low", range(1), frames=5)
    status = main(["--train", str(train), "--out", str(tmp_path / "rgb.pth")])
    assert status == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("enavi-pretrain-rgb: ") and "normal light only" in err and "\n" not in err
    assert not (tmp_path / "rgb.pth").exists()


def test_a_folder_without_episodes_is_one_line(tmp_path: Path, capsys) -> None:
    (tmp_path / "empty").mkdir()
    assert main(["--train", str(tmp_path / "empty"), "--out", str(tmp_path / "rgb.pth")]) == 1
    assert "holds no episode files" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--train", str(tmp_path), "--out", str(tmp_path / "x.pth"), "--epochs", "0"])
    assert "must be at least 1" in capsys.readouterr().err
