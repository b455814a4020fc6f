"""A tiny synthetic person-following task in real episode files, for tests and benchmarks.

A bright "person" (a rectangle with a head) walks left and right in front of a textured wall and
comes nearer and goes farther. The expert turns towards it (``omega`` proportional to the box's
horizontal offset, left-positive) and drives faster the smaller (farther) it is (``v`` from the
box height). Both the RGB image and the event histogram show where the person is: the RGB image as
a bright figure, the events as ON/OFF counts at its outline and at the edges it moved across. In
low light the RGB image is dark and noisy and the events carry more noise, as on the robot.

The files are real :mod:`enavi_sync.formats.episode_file` episodes with a real manifest
(:mod:`enavi_sync.formats.dataset`), including the ``ground_truth/`` group the simulator writes
(``person_bbox_px``, ``person_visible``, ``person_xy_m``), so every reader runs on them
unchanged. The mapping from image to action is simple and exact, so a model that learns anything
beats the constant-mean predictor within seconds; that is what the tests check.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt

from enavi_sync.formats import episode_file as ef
from enavi_sync.formats.dataset import EpisodeEntry, Manifest, build_manifest, save_manifest

__all__ = [
    "BLOB_GAIN_OMEGA_RPS",
    "BLOB_GAIN_V_MPS",
    "BLOB_HEIGHT_SETPOINT",
    "blob_expert_action",
    "write_blob_dataset",
    "write_blob_episode",
]

BLOB_GAIN_OMEGA_RPS = 0.8
"""Expert: omega = -gain * horizontal offset of the box centre, offset in [-1, 1] (right positive)."""
BLOB_GAIN_V_MPS = 0.9
"""Expert: v = gain * (setpoint - box height / image height), clipped at 0."""
BLOB_HEIGHT_SETPOINT = 0.8
"""Expert: the box height (fraction of the image) at which it stops."""

FRAME_PERIOD_NS = 33_333_333
FRAME_PERIOD_US = 33_333


def blob_expert_action(bbox_px: npt.NDArray[np.float64], width: int, height: int) -> npt.NDArray[np.float32]:
    """The expert's ``[v m/s, omega rad/s]`` for a person box ``(x0, y0, x1, y1)`` in pixels."""
    x0, y0, x1, y1 = bbox_px
    offset = ((x0 + x1) / 2 - width / 2) / (width / 2)
    v = max(0.0, BLOB_GAIN_V_MPS * (BLOB_HEIGHT_SETPOINT - (y1 - y0) / height))
    return np.array([v, -BLOB_GAIN_OMEGA_RPS * offset], dtype=np.float32)


def _wall(rng: np.random.Generator, height: int, width: int) -> npt.NDArray[np.float64]:
    coarse = rng.uniform(60, 140, size=(height // 8 + 2, width // 8 + 2, 3))
    wall = np.kron(coarse, np.ones((8, 8, 1)))[:height, :width]
    return wall + rng.normal(0, 4, size=(height, width, 3))


def _figure_mask(bbox: tuple[float, float, float, float], height: int, width: int) -> npt.NDArray[np.bool_]:
    x0, y0, x1, y1 = bbox
    ys, xs = np.mgrid[0:height, 0:width]
    head_h = 0.2 * (y1 - y0)
    body = (xs >= x0) & (xs < x1) & (ys >= y0 + head_h) & (ys < y1)
    cx, cy, r = (x0 + x1) / 2, y0 + head_h / 2, head_h / 2
    head = (xs - cx) ** 2 + (ys - cy) ** 2 <= r**2
    return body | head  # type: ignore[no-any-return]


def _outline(mask: npt.NDArray[np.bool_]) -> npt.NDArray[np.bool_]:
    inner = mask.copy()
    inner[1:, :] &= mask[:-1, :]
    inner[:-1, :] &= mask[1:, :]
    inner[:, 1:] &= mask[:, :-1]
    inner[:, :-1] &= mask[:, 1:]
    return mask & ~inner


def write_blob_episode(
    path: Path | str,
    *,
    frames: int,
    height: int,
    width: int,
    lighting: str = "normal",
    route: str = "P1",
    map_name: str = "blob_world",
    seed: int = 0,
    nan_action_every: int = 0,
    label_noise: float = 0.005,
) -> EpisodeEntry:
    """Write one synthetic episode file; return its manifest entry.

    Args:
        path: the episode file to write.
        frames: rows.
        height: image height in pixels.
        width: image width in pixels.
        lighting: ``"normal"`` or ``"low"``.
        route: the path name recorded in the metadata (``"P1"``..``"P3"``).
        map_name: the map name recorded in the metadata.
        seed: seeds the wall, the walk and the noise.
        nan_action_every: make every n-th action label NaN (unknown), to exercise skipping.
        label_noise: standard deviation of the noise added to the expert's labels.
    """
    path = Path(path)
    rng = np.random.default_rng(seed)
    wall = _wall(rng, height, width)
    low = lighting == "low"
    phase, speed = rng.uniform(0, 2 * math.pi), rng.uniform(0.6, 1.4)
    depth_phase = rng.uniform(0, 2 * math.pi)
    attrs = {
        "episode": path.stem,
        "source_bag": "",
        "metadata": {"map": map_name, "path": route, "subject": "S1", "lighting": lighting},
        "sync_mode": "trigger",
        "software": "enavi synthetic blob task",
    }
    ground_truth = {
        "person_bbox_px": ((4,), np.float32),
        "person_visible": ((), np.bool_),
        "person_xy_m": ((2,), np.float32),
    }
    previous: npt.NDArray[np.bool_] | None = None
    with ef.EpisodeWriter(path, height=height, width=width, attrs=attrs, ground_truth=ground_truth) as writer:
        for i in range(frames):
            t = i / 30.0
            box_h = height * (0.45 + 0.25 * math.sin(0.9 * speed * t + depth_phase))
            box_w = 0.35 * box_h
            cx = width / 2 + 0.38 * width * math.sin(1.7 * speed * t + phase)
            y1 = height * 0.95
            bbox = (cx - box_w / 2, y1 - box_h, cx + box_w / 2, y1)
            mask = _figure_mask(bbox, height, width)
            image = wall.copy()
            image[mask] = (230.0, 60.0, 50.0)
            if low:
                image = image * 0.06 + rng.normal(0, 5, size=image.shape)
            rgb = np.clip(np.rint(image), 0, 255).astype(np.uint8)
            events = rng.poisson(0.15 if low else 0.03, size=(height, width, 2)).astype(np.uint16)
            edge = _outline(mask)
            events[..., 0] += (edge * rng.poisson(2.0, size=edge.shape)).astype(np.uint16)
            if previous is not None:
                events[..., 0] += (mask & ~previous).astype(np.uint16) * 2
                events[..., 1] += (previous & ~mask).astype(np.uint16) * 2
            previous = mask
            action = blob_expert_action(np.asarray(bbox), width, height)
            action = action + rng.normal(0, label_noise, size=2).astype(np.float32)
            if nan_action_every and i % nan_action_every == nan_action_every - 1:
                action = np.full(2, np.nan, np.float32)
            distance_m = 1.7 * 0.5 * height / box_h
            bearing = -math.atan2(cx - width / 2, width)
            writer.append(
                rgb=rgb,
                events=events,
                action=action.astype(np.float32),
                cmd=action.astype(np.float32),
                t_host_ns=1_700_000_000_000_000_000 + i * FRAME_PERIOD_NS,
                window_us=(i * FRAME_PERIOD_US, (i + 1) * FRAME_PERIOD_US),
                event_count=int(events.sum()),
                frame_index=i,
                ground_truth={
                    "person_bbox_px": np.asarray(bbox, np.float32),
                    "person_visible": np.bool_(True),
                    "person_xy_m": np.array(
                        [distance_m * math.cos(bearing), distance_m * math.sin(bearing)], np.float32
                    ),
                },
            )
    return EpisodeEntry(
        name=path.stem,
        file=path.name,
        map=map_name,
        path=route,
        subject="S1",
        lighting=lighting,
        frames=frames,
    )


def write_blob_dataset(
    folder: Path | str,
    *,
    episodes_per_group: int = 5,
    frames: int = 60,
    height: int = 48,
    width: int = 64,
    routes: Sequence[str] = ("P1",),
    lightings: Sequence[str] = ("normal", "low"),
    seed: int = 0,
    nan_action_every: int = 0,
) -> Manifest:
    """Write a dataset folder of synthetic episodes plus its manifest (seeded 80/10/10 roles).

    Returns:
        The manifest written to ``folder/manifest.json``.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    entries = []
    for route_index, route in enumerate(routes):
        for light_index, lighting in enumerate(lightings):
            for k in range(episodes_per_group):
                name = f"blob-{route}-{lighting}-{k:03d}"
                entries.append(
                    write_blob_episode(
                        folder / f"{name}.h5",
                        frames=frames,
                        height=height,
                        width=width,
                        lighting=lighting,
                        route=route,
                        seed=seed * 10_000 + route_index * 1000 + light_index * 100 + k,
                        nan_action_every=nan_action_every,
                    )
                )
    manifest = build_manifest(entries, seed=seed)
    save_manifest(folder, manifest)
    return manifest
