"""Dataset manifests: the paper's splits, seeded per episode, test episodes never trained on."""

from __future__ import annotations

import itertools
from pathlib import Path

import pytest

from enavi_sync.formats.dataset import (
    SPLITS,
    DatasetError,
    EpisodeEntry,
    build_manifest,
    load_manifest,
    save_manifest,
)


def _episodes() -> list[EpisodeEntry]:
    entries = []
    for map_name, path, lighting, k in itertools.product(
        ("office_a", "lab_b"), ("P1", "P2", "P3"), ("normal", "low"), range(10)
    ):
        if map_name == "lab_b" and k >= 2:
            continue
        name = f"{map_name}_{path}_{lighting}_{k}"
        entries.append(EpisodeEntry(name, f"{name}.h5", map_name, path, "S1", lighting, frames=100))
    entries.append(EpisodeEntry("calib", "calib.h5", "office_a", "", "", "normal", 50, calibration=True))
    return entries


def test_roles_are_80_10_10_per_group_and_seeded() -> None:
    manifest = build_manifest(_episodes(), seed=3)
    assert manifest.train_map == "office_a"
    group = [e for e in manifest.episodes if e.map == "office_a" and e.path == "P2" and e.lighting == "low"]
    assert sorted(e.role for e in group).count("train") == 8
    assert [e.role for e in group].count("test") == 1
    again = build_manifest(_episodes(), seed=3)
    assert [e.role for e in again.episodes] == [e.role for e in manifest.episodes]
    other = build_manifest(_episodes(), seed=4)
    assert [e.role for e in other.episodes] != [e.role for e in manifest.episodes]
    assert manifest.episode("calib").role == ""


def test_no_split_trains_on_any_test_episode() -> None:
    manifest = build_manifest(_episodes(), seed=0)
    tested = {
        n for parts in manifest.splits.values() for k, v in parts.items() if k.startswith("test") for n in v
    }
    trained = {n for parts in manifest.splits.values() for n in parts["train"] + parts["val"]}
    assert tested and trained
    assert not tested & trained


def test_splits_filter_paths_and_lighting() -> None:
    manifest = build_manifest(_episodes(), seed=0)
    assert set(manifest.splits) == set(SPLITS)
    single_normal = manifest.split("single_normal")
    assert all("_P1_normal_" in n for n in single_normal["train"] + single_normal["test"])
    assert single_normal["test_low"] and all("_P1_low_" in n for n in single_normal["test_low"])
    multi_mixed = manifest.split("multi_mixed")
    assert {n.split("_")[2] for n in multi_mixed["train"]} == {"P1", "P2", "P3"}
    assert {n.split("_")[3] for n in multi_mixed["train"]} == {"normal", "low"}
    assert all(n.startswith("lab_b") for n in multi_mixed["test_unseen_maps"])
    with pytest.raises(DatasetError, match="unknown split 'nope'"):
        manifest.split("nope")


def test_manifest_round_trips_and_bad_folders_are_refused(tmp_path: Path) -> None:
    manifest = build_manifest(_episodes(), seed=1)
    save_manifest(tmp_path, manifest)
    loaded = load_manifest(tmp_path)
    assert loaded.splits == manifest.splits
    assert loaded.episodes == manifest.episodes
    with pytest.raises(DatasetError, match=r"no manifest\.json"):
        load_manifest(tmp_path / "empty")
    (tmp_path / "manifest.json").write_text("{broken")
    with pytest.raises(DatasetError, match="unreadable manifest"):
        load_manifest(tmp_path)
