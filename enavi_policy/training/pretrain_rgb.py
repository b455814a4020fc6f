"""``enavi-pretrain-rgb``: a pretrained MobileNetV3-Small for the frozen RGB encoder, made here.

::

    enavi-pretrain-rgb --train DIR [--test DIR] --out rgb_backbone.pth [--epochs N] [--seed S]

The ENP policies keep their RGB encoder frozen, so what it was pretrained on decides what ENP-RGB
and the RGB half of ENP-Fusion can see. The paper's encoder is ImageNet's; where torchvision's
ImageNet file is not cached and cannot be downloaded, a random frozen encoder would make every RGB
result meaningless. This command pretrains the same network on a perception task that is not the
control task: from one RGB frame, is the person in view, and where is their box. The labels are
the simulator's ground truth (``ground_truth/person_visible`` and ``ground_truth/person_bbox_px``
of the episode files). The policies never see that ground truth.

- ``--train``: folders of episode files; only normal-light episodes are used, so the low-light
  test of the policies stays zero-shot for the encoder too. A low-light episode in ``--train`` is
  refused rather than skipped, so that nobody trains on it by accident.
- ``--test``: folders of held-out episode files, any light: the report gives, per lighting,
  presence accuracy and the box IoU on frames with the person in view, beside the IoU of always
  predicting the training set's mean box (what an encoder that saw nothing would reach).
- The episodes must be ones that no policy trains or is tested on (the demo simulates its own set
  with other seeds); the command cannot know that, the caller must.

The network is torchvision's ``mobilenet_v3_small`` trunk (``features.*``), global average pooling
and a Linear(576, 5) head (presence logit; box centre x, y, width, height as fractions of the
image, through a sigmoid). The input is normalised as the policies normalise RGB (ImageNet mean
and std, :class:`~enavi_policy.model.processor.ENPProcessor`), so the features it learns are the ones the
frozen encoder will compute. Loss: binary cross-entropy on presence plus L1 on the box of frames
with the person in view; AdamW with a cosine schedule; BatchNorm trains, and its running
statistics are computed exactly over the training frames at the end
(:func:`recalibrate_batchnorm`).

Outputs, each written atomically: ``--out`` holds the trunk's state_dict in torchvision's layout
(``features.*`` keys only; :func:`torch.load` with ``weights_only=True`` reads it, and
``enavi-train --rgb-weights PATH`` takes it), and ``<out>.json`` says what it was trained on and how
well it does (:data:`REPORT_SUFFIX`).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
import torchvision
from torch import nn

from enavi_common.cli import atomic_output, command
from enavi_common.version import software_version
from enavi_policy.errors import PolicyError
from enavi_policy.model.configuration import IMAGENET_MEAN, IMAGENET_STD
from enavi_policy.model.modeling import BACKBONE_FEATURES
from enavi_sync.formats import episode_file as ef

__all__ = [
    "REPORT_SUFFIX",
    "BoxNet",
    "LightingQuality",
    "PerceptionFrames",
    "box_iou",
    "load_perception_frames",
    "main",
    "pretrain",
    "recalibrate_batchnorm",
]

REPORT_SUFFIX = ".json"
"""The report's name is the weight file's name plus this suffix (``rgb.pth`` -> ``rgb.pth.json``)."""

GT_VISIBLE = f"{ef.GROUND_TRUTH}/person_visible"
GT_BOX = f"{ef.GROUND_TRUTH}/person_bbox_px"
MIN_BOX_SIDE_PX = 2.0
"""A box narrower or lower than this (in output pixels) counts as the person not in view."""


@dataclasses.dataclass
class PerceptionFrames:
    """RGB frames with presence and box targets, held in memory.

    Attributes:
        rgb: ``uint8 (N, H, W, 3)`` frames as the episode files store them.
        present: ``bool (N,)`` the person is in view with a box of at least :data:`MIN_BOX_SIDE_PX`.
        box: ``float32 (N, 4)`` centre x, centre y, width, height as fractions of the image (NaN
            where not present).
        lighting: ``(N,)`` each frame's episode lighting.
        episodes: the names of the episodes the frames came from.
    """

    rgb: npt.NDArray[np.uint8]
    present: npt.NDArray[np.bool_]
    box: npt.NDArray[np.float32]
    lighting: npt.NDArray[np.str_]
    episodes: list[str]

    def __len__(self) -> int:
        """Number of frames."""
        return int(self.rgb.shape[0])

    def subset(self, keep: npt.NDArray[np.bool_] | npt.NDArray[np.int64]) -> PerceptionFrames:
        """The frames selected by a boolean mask or an index array."""
        return PerceptionFrames(
            self.rgb[keep], self.present[keep], self.box[keep], self.lighting[keep], self.episodes
        )


def _episode_files(folders: Sequence[Path]) -> list[Path]:
    files: list[Path] = []
    for folder in folders:
        if not folder.is_dir():
            msg = f"{folder}: no such folder of episode files"
            raise PolicyError(msg)
        found = sorted(folder.glob("*.h5"))
        if not found:
            msg = f"{folder}: holds no episode files (*.h5)"
            raise PolicyError(msg)
        files.extend(found)
    return files


def _targets(
    visible: npt.NDArray[np.bool_], boxes_px: npt.NDArray[np.float32], height: int, width: int
) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.float32]]:
    """Presence and (cx, cy, w, h) fractions from ground-truth visibility and (x0, y0, x1, y1) px."""
    x0 = np.clip(boxes_px[:, 0], 0, width - 1)
    y0 = np.clip(boxes_px[:, 1], 0, height - 1)
    x1 = np.clip(boxes_px[:, 2], 0, width - 1)
    y1 = np.clip(boxes_px[:, 3], 0, height - 1)
    with np.errstate(invalid="ignore"):
        present = (
            visible
            & np.all(np.isfinite(boxes_px), axis=1)
            & (x1 - x0 >= MIN_BOX_SIDE_PX)
            & (y1 - y0 >= MIN_BOX_SIDE_PX)
        )
    box = np.stack([(x0 + x1) / 2 / width, (y0 + y1) / 2 / height, (x1 - x0) / width, (y1 - y0) / height], 1)
    box = np.where(present[:, None], box, np.nan).astype(np.float32)
    return present, box


def load_perception_frames(
    folders: Sequence[Path], *, normal_light_only: bool, max_frames: int, seed: int
) -> PerceptionFrames:
    """Read the frames and ground truth of every episode file in ``folders``.

    Args:
        folders: folders of episode files.
        normal_light_only: refuse an episode whose lighting is not ``normal`` (training data).
        max_frames: keep at most this many frames, an even spread over all of them (seeded).
        seed: seeds the choice of frames when there are more than ``max_frames``.

    Raises:
        PolicyError: a folder without episode files, an episode without ground truth, a low-light
            episode where only normal light is allowed, or frames of different sizes.
    """
    rgb_parts, present_parts, box_parts, light_parts, names = [], [], [], [], []
    size: tuple[int, int] | None = None
    for path in _episode_files(folders):
        with ef.open_episode(path) as episode:
            header = episode.header
            if normal_light_only and header.lighting != "normal":
                msg = (
                    f"{path}: lighting {header.lighting!r}; the RGB encoder is pretrained on normal light "
                    "only (give low-light episodes to --test)"
                )
                raise PolicyError(msg)
            if GT_VISIBLE not in episode or GT_BOX not in episode:
                msg = f"{path}: no ground truth (person_visible, person_bbox_px): not a simulated episode"
                raise PolicyError(msg)
            if size is None:
                size = (header.height, header.width)
            elif size != (header.height, header.width):
                msg = f"{path}: frames {header.width}x{header.height}, the others {size[1]}x{size[0]}"
                raise PolicyError(msg)
            present, box = _targets(
                episode[GT_VISIBLE][:].astype(bool),
                episode[GT_BOX][:].astype(np.float32),
                header.height,
                header.width,
            )
            rgb_parts.append(episode[ef.RGB][:])
            present_parts.append(present)
            box_parts.append(box)
            light_parts.append(np.full(len(present), header.lighting))
            names.append(header.episode)
    frames = PerceptionFrames(
        np.concatenate(rgb_parts),
        np.concatenate(present_parts),
        np.concatenate(box_parts),
        np.concatenate(light_parts),
        names,
    )
    if len(frames) > max_frames:
        keep = np.sort(np.random.default_rng(seed).choice(len(frames), size=max_frames, replace=False))
        frames = frames.subset(keep)
    return frames


class BoxNet(nn.Module):
    """MobileNetV3-Small trunk, average pooling and a presence + box head.

    Attributes:
        features: torchvision's ``mobilenet_v3_small().features`` (what the weight file holds).
        head: Linear(576, 5): presence logit, then the box's centre x, y, width, height logits.
    """

    rgb_gain: torch.Tensor
    rgb_offset: torch.Tensor

    def __init__(self) -> None:
        super().__init__()
        self.features = torchvision.models.mobilenet_v3_small(weights=None).features
        self.pool = nn.AdaptiveAvgPool2d(1)
        self.head = nn.Linear(BACKBONE_FEATURES, 5)
        mean = torch.tensor(IMAGENET_MEAN, dtype=torch.float32).view(1, 3, 1, 1)
        std = torch.tensor(IMAGENET_STD, dtype=torch.float32).view(1, 3, 1, 1)
        self.register_buffer("rgb_gain", 1.0 / (255.0 * std), persistent=False)
        self.register_buffer("rgb_offset", -mean / std, persistent=False)

    def forward(self, rgb: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``uint8 (B, H, W, 3)`` -> (presence logits ``(B,)``, boxes ``(B, 4)`` in [0, 1])."""
        x = rgb.permute(0, 3, 1, 2).to(torch.float32) * self.rgb_gain + self.rgb_offset
        out = self.head(self.pool(self.features(x)).flatten(1))
        return out[:, 0], torch.sigmoid(out[:, 1:])


def box_iou(a: npt.NDArray[np.floating[Any]], b: npt.NDArray[np.floating[Any]]) -> npt.NDArray[np.float64]:
    """Intersection over union of boxes given as (cx, cy, w, h), row by row."""
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    a_low, a_high = a[:, :2] - a[:, 2:] / 2, a[:, :2] + a[:, 2:] / 2
    b_low, b_high = b[:, :2] - b[:, 2:] / 2, b[:, :2] + b[:, 2:] / 2
    overlap = np.clip(np.minimum(a_high, b_high) - np.maximum(a_low, b_low), 0, None)
    inter = overlap[:, 0] * overlap[:, 1]
    union = a[:, 2] * a[:, 3] + b[:, 2] * b[:, 3] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


@dataclasses.dataclass
class LightingQuality:
    """How well the pretrained network does on the held-out frames of one lighting."""

    lighting: str
    frames: int
    frames_with_person: int
    presence_accuracy: float
    box_iou_mean: float
    box_iou_above_half: float
    mean_box_iou_mean: float
    """The IoU of always predicting the training frames' mean box: the no-information baseline."""


def _predict(model: BoxNet, rgb: npt.NDArray[np.uint8], batch_size: int) -> tuple[np.ndarray, np.ndarray]:
    model.eval()
    logits, boxes = [], []
    with torch.inference_mode():
        for start in range(0, len(rgb), batch_size):
            logit, box = model(torch.from_numpy(rgb[start : start + batch_size]))
            logits.append(logit.numpy())
            boxes.append(box.numpy())
    return np.concatenate(logits), np.concatenate(boxes)


def evaluate(
    model: BoxNet, frames: PerceptionFrames, mean_box: npt.NDArray[np.float32], batch_size: int
) -> list[LightingQuality]:
    """Presence accuracy and box IoU of ``model`` on ``frames``, one entry per lighting."""
    logits, boxes = _predict(model, frames.rgb, batch_size)
    results = []
    for lighting in sorted(set(frames.lighting.tolist())):
        mask = frames.lighting == lighting
        present = frames.present[mask]
        accuracy = float(np.mean((logits[mask] > 0) == present))
        target = frames.box[mask][present]
        iou = box_iou(boxes[mask][present], target) if len(target) else np.zeros(0)
        baseline = box_iou(np.broadcast_to(mean_box, target.shape), target) if len(target) else np.zeros(0)
        results.append(
            LightingQuality(
                lighting=lighting,
                frames=int(mask.sum()),
                frames_with_person=int(present.sum()),
                presence_accuracy=accuracy,
                box_iou_mean=float(iou.mean()) if len(iou) else math.nan,
                box_iou_above_half=float(np.mean(iou > 0.5)) if len(iou) else math.nan,
                mean_box_iou_mean=float(baseline.mean()) if len(baseline) else math.nan,
            )
        )
    return results


def pretrain(
    frames: PerceptionFrames, *, epochs: int, batch_size: int, learning_rate: float, seed: int
) -> tuple[BoxNet, list[float]]:
    """Train a :class:`BoxNet` on ``frames``; return it and the mean training loss of each epoch.

    Frames are flipped left-right at random (the box with them): the person walks either way.
    """
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    model = BoxNet()
    optimiser = torch.optim.AdamW(model.parameters(), lr=learning_rate, weight_decay=1e-4)
    steps = epochs * math.ceil(len(frames) / batch_size)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, T_max=max(steps, 1))
    presence_loss = nn.BCEWithLogitsLoss()
    losses = []
    for _ in range(epochs):
        model.train()
        order = rng.permutation(len(frames))
        total, count = 0.0, 0
        for start in range(0, len(order), batch_size):
            index = np.sort(order[start : start + batch_size])
            rgb = frames.rgb[index]
            present = frames.present[index]
            box = frames.box[index].copy()
            flip = rng.random(len(index)) < 0.5
            rgb = np.where(flip[:, None, None, None], rgb[:, :, ::-1], rgb)
            box[flip, 0] = 1.0 - box[flip, 0]
            logit, predicted = model(torch.from_numpy(np.ascontiguousarray(rgb)))
            loss = presence_loss(logit, torch.from_numpy(present.astype(np.float32)))
            if present.any():
                target = torch.from_numpy(box[present])
                loss = loss + (predicted[torch.from_numpy(present)] - target).abs().mean() * 4.0
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
            schedule.step()
            total += float(loss.detach()) * len(index)
            count += len(index)
        losses.append(total / count)
    recalibrate_batchnorm(model, frames, batch_size, seed)
    return model, losses


def recalibrate_batchnorm(model: BoxNet, frames: PerceptionFrames, batch_size: int, seed: int) -> None:
    """Set every BatchNorm's running statistics to the exact mean and variance over ``frames``.

    torchvision's MobileNetV3 updates its running statistics with momentum 0.01, so after a few
    hundred steps they are still mostly their initial values (mean 0, variance 1), and the network
    in eval mode (which is how the frozen encoder runs) computes something else than it learnt.
    One pass without gradients with a cumulative average (momentum ``None``) fixes that. The
    batches are shuffled (seeded), as in training: batches of one episode's consecutive frames
    would each see one scene and under-estimate the variance.
    """
    norms = [m for m in model.modules() if isinstance(m, nn.BatchNorm2d)]
    momenta = [m.momentum for m in norms]
    for norm in norms:
        norm.reset_running_stats()
        norm.momentum = None
    order = np.random.default_rng(seed).permutation(len(frames))
    model.train()
    with torch.no_grad():
        for start in range(0, len(order), batch_size):
            model(torch.from_numpy(frames.rgb[np.sort(order[start : start + batch_size])]))
    for norm, momentum in zip(norms, momenta, strict=True):
        norm.momentum = momentum
    model.eval()


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        msg = f"must be at least 1, got {value}"
        raise argparse.ArgumentTypeError(msg)
    return value


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="enavi-pretrain-rgb",
        description=(
            "Pretrain the frozen RGB encoder (MobileNetV3-Small) on the person's presence and box, "
            "from the simulator's ground truth, where ImageNet's weights are not at hand."
        ),
    )
    parser.add_argument(
        "--train", type=Path, nargs="+", required=True, help="folders of normal-light episode files"
    )
    parser.add_argument(
        "--test", type=Path, nargs="*", default=[], help="folders of held-out episode files, any light"
    )
    parser.add_argument("--out", type=Path, required=True, help="weight file to write (.pth)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out and its report")
    parser.add_argument("--epochs", type=_positive_int, default=4, help="passes over the training frames")
    parser.add_argument("--batch-size", type=_positive_int, default=32, help="frames per step")
    parser.add_argument("--lr", type=float, default=2e-3, help="AdamW learning rate (cosine decay)")
    parser.add_argument(
        "--max-frames", type=_positive_int, default=3000, help="training frames kept in memory (spread)"
    )
    parser.add_argument("--seed", type=int, default=0, help="seeds the initialisation, order and flips")
    parser.add_argument("--threads", type=_positive_int, default=None, help="torch CPU threads")
    return parser


@command("enavi-pretrain-rgb")
def main(argv: list[str] | None = None) -> int:
    """Pretrain the RGB encoder; see the module docstring."""
    args = _parser().parse_args(argv)
    report_path = args.out.with_name(args.out.name + REPORT_SUFFIX)
    for path in (args.out, report_path):
        if path.exists() and not args.overwrite:
            msg = f"{path} exists already (use --overwrite to replace it)"
            raise PolicyError(msg)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    started = time.perf_counter()
    train = load_perception_frames(
        args.train, normal_light_only=True, max_frames=args.max_frames, seed=args.seed
    )
    if not train.present.any():
        msg = f"{', '.join(map(str, args.train))}: the person is in view in none of the training frames"
        raise PolicyError(msg)
    test = (
        load_perception_frames(args.test, normal_light_only=False, max_frames=1 << 62, seed=args.seed)
        if args.test
        else None
    )
    print(
        f"enavi-pretrain-rgb: {len(train)} training frames from {len(train.episodes)} normal-light episodes "
        f"({int(train.present.sum())} with the person in view)"
    )
    model, losses = pretrain(
        train, epochs=args.epochs, batch_size=args.batch_size, learning_rate=args.lr, seed=args.seed
    )
    mean_box = np.nanmean(train.box[train.present], axis=0).astype(np.float32)
    quality = evaluate(model, test, mean_box, args.batch_size) if test is not None else []
    with atomic_output(args.out, overwrite=args.overwrite) as temporary:
        torch.save({f"features.{k}": v for k, v in model.features.state_dict().items()}, temporary)
    report: dict[str, Any] = {
        "what": (
            "MobileNetV3-Small trunk pretrained by enavi-pretrain-rgb on the simulator's person presence "
            "and box (normal-light RGB), not ImageNet"
        ),
        "weights_file": args.out.name,
        "weights_sha256": _sha256(args.out),
        "software": software_version(),
        "training_episodes": train.episodes,
        "training_frames": len(train),
        "training_frames_with_person": int(train.present.sum()),
        "epochs": args.epochs,
        "batch_size": args.batch_size,
        "learning_rate": args.lr,
        "seed": args.seed,
        "epoch_losses": losses,
        "test_episodes": test.episodes if test is not None else [],
        "test": [dataclasses.asdict(q) for q in quality],
        "wall_s": round(time.perf_counter() - started, 1),
    }
    with atomic_output(report_path, overwrite=args.overwrite) as temporary:
        temporary.write_text(json.dumps(report, indent=2) + "\n")
    for q in quality:
        print(
            f"  {q.lighting}: presence accuracy {q.presence_accuracy:.3f}, box IoU {q.box_iou_mean:.3f} "
            f"(mean-box baseline {q.mean_box_iou_mean:.3f}), IoU > 0.5 on {q.box_iou_above_half:.0%} "
            f"of {q.frames_with_person} frames with the person"
        )
    print(f"{args.out}: MobileNetV3-Small features, torchvision layout; report {report_path}")
    return 0
