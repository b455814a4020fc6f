"""The demo's plans (its two sizes), its settings and the layout of a demo folder."""

from __future__ import annotations

import dataclasses
import hashlib
import json

from enavi_policy.errors import PolicyError

__all__ = [
    "PLANS",
    "PLAN_FILE",
    "DemoError",
    "DemoPlan",
    "DemoSettings",
]


PLAN_FILE = "enavi_demo.json"
"""The plan a demo folder was made with (``DIR/enavi_demo.json``)."""
MODALITY_TITLES = {"rgb": "ENP-RGB", "event": "ENP-Event", "fusion": "ENP-Fusion"}


class DemoError(PolicyError):
    """A demo that cannot run, with the reason."""


@dataclasses.dataclass(frozen=True)
class DemoPlan:
    """How big a demo is.

    Attributes:
        name: ``"default"`` or ``"quick"``.
        train_paths: person paths on the training map (``office_a``).
        train_episodes: person episodes on the training map, cycling through paths x subjects
            (S1, S2) x lightings (normal, low); at least 3 per (path, lighting) so that the
            manifest gives each group a validation and a test episode.
        other_maps: held-out maps (generalization test): one episode per map and lighting, of
            the first training path and subject S2.
        other_lightings: the lightings of the held-out maps' episodes.
        episode_duration_s: simulated seconds per person episode.
        calibration_duration_s: simulated seconds of the calibration episode.
        output_width: width of the synchronized images the policies see, pixels.
        output_height: height of the synchronized images, pixels.
        split: the manifest split trained on (normal light).
        max_epochs: most training epochs per policy.
        patience: early-stopping patience, epochs.
        batch_size: training batch size.
        closed_loop_duration_s: simulated seconds of the closed-loop episode.
        starts: where the person episodes start on their paths (``enavi-sim --starts``):
            ``origin`` (each path's first straight) or ``spread`` (along the path, turns included).
    """

    name: str
    train_paths: tuple[str, ...]
    train_episodes: int
    other_maps: tuple[str, ...]
    other_lightings: tuple[str, ...]
    episode_duration_s: float
    calibration_duration_s: float
    output_width: int
    output_height: int
    split: str
    max_epochs: int
    patience: int
    batch_size: int
    closed_loop_duration_s: float
    starts: str = "origin"

    def fingerprint(self) -> str:
        """A short hash of the plan: markers of another plan never count."""
        text = json.dumps(dataclasses.asdict(self), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


PLANS = {
    "default": DemoPlan(
        name="default",
        train_paths=("P1", "P2", "P3"),
        train_episodes=36,
        other_maps=("lab_b", "hallway_c"),
        other_lightings=("normal", "low"),
        episode_duration_s=8.0,
        calibration_duration_s=6.0,
        output_width=128,
        output_height=72,
        split="multi_normal",
        max_epochs=15,
        patience=8,
        batch_size=32,
        closed_loop_duration_s=12.0,
    ),
    "quick": DemoPlan(
        name="quick",
        train_paths=("P1",),
        train_episodes=8,
        other_maps=("lab_b",),
        other_lightings=("normal",),
        episode_duration_s=3.0,
        calibration_duration_s=6.0,
        output_width=128,
        output_height=72,
        split="single_normal",
        max_epochs=3,
        patience=3,
        batch_size=32,
        closed_loop_duration_s=5.0,
    ),
}
"""The two demo sizes: the default and ``--quick``."""

# Folder layout inside the demo folder.
BAGS_TRAIN = "bags/train_map"
BAGS_OTHER = "bags/other_maps"
BAGS_CALIBRATION = "bags/calibration"
CALIBRATION = "calibration"
DATASET = "dataset"
RUNS = "runs"
EVALUATION = "evaluation"
EVALUATION_UNSEEN = "evaluation_unseen_maps"
MODELS = "models"
REPLAY = "replay"
CLOSED_LOOP = "closed_loop"
REPORT = "report"
LOGS = "logs"


@dataclasses.dataclass(frozen=True)
class DemoSettings:
    """What the command line chose besides the plan.

    Attributes:
        plan: the demo's size.
        threads: CPU threads for the torch stages.
        progress: force progress bars even when stderr is not a terminal.
        rgb_weights: the RGB encoder's initialisation (``imagenet`` where torchvision's weights are
            cached, ``none`` otherwise).
    """

    plan: DemoPlan
    threads: int
    progress: bool
    rgb_weights: str
