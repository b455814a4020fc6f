"""An eNavi dataset: a folder of episode files plus ``manifest.json`` with seeded episode splits.

The manifest lists every episode (file, map, path, subject, lighting, frames) and the paper's
dataset variants as splits (section 4.B of the paper):

=================  =============================  ======================
split              paths                          lighting trained on
=================  =============================  ======================
``single_normal``  P1                             normal
``single_mixed``   P1                             normal + low
``multi_normal``   P1, P2, P3                     normal
``multi_mixed``    P1, P2, P3                     normal + low
=================  =============================  ======================

Each split has ``train``, ``val`` and ``test`` (episodes of its own lighting) plus
``test_normal`` and ``test_low`` (the held-out episodes of its paths under each lighting, for the
zero-shot low-light study and the paper's Table 3), and ``test_unseen_maps`` (test-assigned
episodes from the maps not trained on, for generalization).

How episodes are assigned: every episode of the training map is given one role — train, val or
test — once for the whole dataset, 80/10/10, seeded, separately within each (path, lighting)
group, with at least one val and one test episode in every group of three or more. Splits then
only filter by path and lighting. So a test episode is a test episode in every split: no split
ever trains on an episode another split tests on. Episodes of other maps are all test episodes.
Calibration episodes are listed but never assigned.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import random
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from enavi_common.cli import EnaviError, atomic_output

__all__ = [
    "MANIFEST_NAME",
    "ROLES",
    "SPLITS",
    "DatasetError",
    "EpisodeEntry",
    "Manifest",
    "assign_roles",
    "build_manifest",
    "load_manifest",
    "save_manifest",
]

MANIFEST_NAME = "manifest.json"
FORMAT_NAME = "enavi-dataset"
FORMAT_VERSION = 1
ROLES = ("train", "val", "test")

SPLITS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    # name: (paths, lightings trained on)
    "single_normal": (("P1",), ("normal",)),
    "single_mixed": (("P1",), ("normal", "low")),
    "multi_normal": (("P1", "P2", "P3"), ("normal",)),
    "multi_mixed": (("P1", "P2", "P3"), ("normal", "low")),
}
"""The paper's four dataset variants."""


class DatasetError(EnaviError):
    """A dataset folder or manifest that cannot be used, with the reason."""


@dataclasses.dataclass
class EpisodeEntry:
    """One episode as the manifest lists it."""

    name: str
    file: str  # relative to the dataset folder
    map: str
    path: str
    subject: str
    lighting: str
    frames: int
    calibration: bool = False
    role: str = ""  # "train", "val", "test" or "" (calibration episodes)


@dataclasses.dataclass
class Manifest:
    """The dataset's manifest: episodes with their roles, and the splits made from them."""

    episodes: list[EpisodeEntry]
    seed: int
    train_map: str
    splits: dict[str, dict[str, list[str]]]

    def episode(self, name: str) -> EpisodeEntry:
        """The entry of episode ``name``."""
        for entry in self.episodes:
            if entry.name == name:
                return entry
        msg = f"no episode named {name!r} in the manifest"
        raise DatasetError(msg)

    def split(self, name: str) -> dict[str, list[str]]:
        """The episode names of split ``name`` by part (``train``, ``val``, ``test``, ...)."""
        if name not in self.splits:
            msg = f"unknown split {name!r}; the manifest has {', '.join(sorted(self.splits))}"
            raise DatasetError(msg)
        return self.splits[name]


def assign_roles(episodes: Sequence[EpisodeEntry], *, seed: int, train_map: str) -> None:
    """Give every non-calibration episode its role in place (module docstring: how)."""
    groups: dict[tuple[str, str], list[EpisodeEntry]] = {}
    for entry in episodes:
        if entry.calibration:
            entry.role = ""
        elif entry.map != train_map:
            entry.role = "test"
        else:
            groups.setdefault((entry.path, entry.lighting), []).append(entry)
    for key in sorted(groups):
        members = sorted(groups[key], key=lambda e: e.name)
        random.Random(f"{seed}:{key[0]}:{key[1]}").shuffle(members)
        count = len(members)
        n_test = max(1, round(0.1 * count)) if count >= 3 else 0
        n_val = max(1, round(0.1 * count)) if count >= 3 else 0
        for index, entry in enumerate(members):
            entry.role = "test" if index < n_test else "val" if index < n_test + n_val else "train"


def _make_splits(episodes: Iterable[EpisodeEntry], train_map: str) -> dict[str, dict[str, list[str]]]:
    episodes = [e for e in episodes if not e.calibration]
    splits: dict[str, dict[str, list[str]]] = {}
    for name, (paths, lightings) in SPLITS.items():
        on_map = [e for e in episodes if e.map == train_map and e.path in paths]
        parts = {
            role: sorted(e.name for e in on_map if e.role == role and e.lighting in lightings)
            for role in ROLES
        }
        for lighting in ("normal", "low"):
            parts[f"test_{lighting}"] = sorted(
                e.name for e in on_map if e.role == "test" and e.lighting == lighting
            )
        parts["test_unseen_maps"] = sorted(e.name for e in episodes if e.map != train_map and e.path in paths)
        splits[name] = parts
    return splits


def build_manifest(
    episodes: Sequence[EpisodeEntry], *, seed: int = 0, train_map: str | None = None
) -> Manifest:
    """Assign roles and make the splits. ``train_map`` defaults to the map with most episodes."""
    candidates = [e for e in episodes if not e.calibration]
    if train_map is None:
        counts: dict[str, int] = {}
        for entry in candidates:
            counts[entry.map] = counts.get(entry.map, 0) + 1
        train_map = max(sorted(counts), key=lambda m: counts[m]) if counts else ""
    assign_roles(episodes, seed=seed, train_map=train_map)
    return Manifest(
        episodes=list(episodes), seed=seed, train_map=train_map, splits=_make_splits(episodes, train_map)
    )


def save_manifest(folder: Path | str, manifest: Manifest) -> Path:
    """Write ``folder/manifest.json`` atomically (replacing an older one); return its path."""
    path = Path(folder) / MANIFEST_NAME
    document: dict[str, Any] = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "created_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "seed": manifest.seed,
        "train_map": manifest.train_map,
        "episodes": [dataclasses.asdict(e) for e in manifest.episodes],
        "splits": manifest.splits,
    }
    with atomic_output(path, overwrite=True) as temporary:
        temporary.write_text(json.dumps(document, indent=1) + "\n", encoding="utf-8")
    return path


def load_manifest(folder: Path | str) -> Manifest:
    """Read ``folder/manifest.json``; :class:`DatasetError` with the reason if it cannot be used."""
    path = Path(folder) / MANIFEST_NAME
    if not path.is_file():
        msg = f"{folder}: no {MANIFEST_NAME} (not an eNavi dataset folder; make one with enavi-convert)"
        raise DatasetError(msg)
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as error:
        msg = f"{path}: unreadable manifest ({error})"
        raise DatasetError(msg) from error
    if document.get("format") != FORMAT_NAME or document.get("format_version") != FORMAT_VERSION:
        msg = f"{path}: not an eNavi dataset manifest of version {FORMAT_VERSION}"
        raise DatasetError(msg)
    try:
        episodes = [EpisodeEntry(**e) for e in document["episodes"]]
        return Manifest(
            episodes=episodes,
            seed=int(document["seed"]),
            train_map=str(document["train_map"]),
            splits={k: {p: list(v) for p, v in parts.items()} for k, parts in document["splits"].items()},
        )
    except (KeyError, TypeError) as error:
        msg = f"{path}: malformed manifest ({error})"
        raise DatasetError(msg) from error
