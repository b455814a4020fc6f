"""enavi-dataset split / stats / preview on a small converted dataset."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from enavi_sync.commands.convert import main as convert_main
from enavi_sync.commands.dataset import main as dataset_main
from enavi_sync.formats import dataset
from enavi_testing.sync_episodes import EpisodeSpec, write_episode


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("dataset")
    index = 0
    for map_name, count in (("office_a", 6), ("lab_b", 2)):
        for k in range(count):
            lighting = "low" if k % 2 else "normal"
            path = ("P1", "P2")[k // 2 % 2]
            metadata = {"map": map_name, "path": path, "lighting": lighting, "subject": "S1"}
            name = f"{map_name}-{path}-S1-{lighting}-{index:03d}"
            write_episode(
                root / "bags", EpisodeSpec(name=name, duration_s=0.4, metadata=metadata, seed=index)
            )
            index += 1
    params = root / "sync.yaml"
    params.write_text("/**:\n  ros__parameters:\n    output_width: 32\n    output_height: 24\n")
    assert convert_main([str(root / "bags"), "--out", str(root / "out"), "--params", str(params)]) == 0
    return root / "out"


def test_split_remakes_the_manifest_with_the_seed_and_map(
    small_dataset: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert dataset_main(["split", str(small_dataset), "--seed", "5", "--train-map", "office_a"]) == 0
    table = capsys.readouterr().out
    assert "multi_mixed" in table and "train map office_a, seed 5" in table
    manifest = dataset.load_manifest(small_dataset)
    assert manifest.seed == 5 and manifest.train_map == "office_a"
    for split in manifest.splits.values():
        tested = set(split["test"]) | set(split["test_low"]) | set(split["test_normal"])
        for other in manifest.splits.values():
            assert not tested & set(other["train"])  # a test episode is never trained on
        assert all(name.startswith("lab_b") for name in split["test_unseen_maps"])
    assert dataset_main(["split", str(small_dataset), "--train-map", "moon"]) == 1
    assert "--train-map 'moon' has no episodes" in capsys.readouterr().err


def test_stats_counts_episodes_frames_and_labels(
    small_dataset: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert dataset_main(["stats", str(small_dataset), "--json"]) == 0
    stats = json.loads(capsys.readouterr().out)
    assert stats["episodes"] == 8
    assert stats["by"]["map"] == {"lab_b": 2, "office_a": 6}
    assert stats["frames"] == sum(e.frames for e in dataset.load_manifest(small_dataset).episodes)
    assert 0.1 < stats["action_v_mps"]["mean"] < 0.5  # the synthetic profile: 0.3 +- 0.2 m/s
    assert stats["repairs"]["dropped_frames"] == 0


def test_preview_writes_a_png_strip(
    small_dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from PIL import Image

    episode = sorted(small_dataset.glob("*.h5"))[0]
    out = tmp_path / "preview.png"
    assert dataset_main(["preview", str(episode), "--out", str(out), "--frames", "4"]) == 0
    assert "frames 0, 2, 4, 6" in capsys.readouterr().out
    with Image.open(out) as image:
        pixels = np.asarray(image.convert("RGB"))
    assert pixels.shape[1] > pixels.shape[0] and pixels.std() > 10
    assert dataset_main(["preview", str(episode), "--out", str(out)]) == 1  # exists
    assert dataset_main(["preview", str(tmp_path / "nope.h5"), "--out", str(tmp_path / "x.png")]) == 1
    assert "no such episode file" in capsys.readouterr().err


def test_preview_writes_an_mp4_video_of_every_frame(
    small_dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import cv2

    from enavi_sync.commands.dataset import event_overlay
    from enavi_sync.formats import episode_file as ef

    episode = sorted(small_dataset.glob("*.h5"))[0]
    out = tmp_path / "preview.mp4"
    assert dataset_main(["preview", str(episode), "--out", str(out), "--start", "2"]) == 0
    with ef.open_episode(episode) as opened:
        count = len(opened)
        rgb, events = opened[ef.RGB][2], opened[ef.EVENTS][2]
    assert f"({count - 2} frames, 2 to {count - 1})" in capsys.readouterr().out
    assert not [p for p in tmp_path.iterdir() if p.name != "preview.mp4"]  # no temporary left
    video = cv2.VideoCapture(str(out))
    assert int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == count - 2
    assert video.get(cv2.CAP_PROP_FPS) == pytest.approx(30.0, abs=0.5)
    ok, first = video.read()
    video.release()
    assert ok
    height, width = rgb.shape[:2]
    assert first.shape == (height + 24, 2 * width, 3)
    first = cv2.cvtColor(first, cv2.COLOR_BGR2RGB).astype(np.float32)
    # Lossy video (4:2:0 chroma, 8x8 blocks): compared at a quarter of the size, the frame and the
    # overlay come back close to what was drawn, side by side.

    def coarse(image: np.ndarray) -> np.ndarray:
        return cv2.resize(image.astype(np.float32), (width // 4, height // 4), interpolation=cv2.INTER_AREA)

    assert np.abs(coarse(first[:height, :width]) - coarse(rgb)).mean() < 10
    assert np.abs(coarse(first[:height, width:]) - coarse(event_overlay(rgb, events))).mean() < 10
    assert np.abs(coarse(first[:height, width:]) - coarse(rgb)).mean() > 20  # and not swapped
    assert dataset_main(["preview", str(episode), "--out", str(tmp_path / "x.gif")]) == 1
    assert "a preview is a .png strip or an .mp4 video" in capsys.readouterr().err
