"""Does the world teach the right lesson? Measures on decoded episodes (bag + ground truth).

Three measures, the ones the tests and the README state:

- **Expert**: Pearson correlation of the teleop's angular command with the person's bearing, and
  of its linear command with the person's distance, per RGB frame (commands averaged over the
  frame's interval, as the sync labels them), at lag 0 and at the expert's reaction delay.
- **RGB**: OpenCV's HOG people detector (the baseline's classic detector) on the published RGB
  frames: recall = frames whose detections contain the person's true centre (the ground-truth
  box mapped into RGB pixels with the true homography) among frames with the person in view.
  Also the person's contrast-to-noise ratio: |mean inside - mean of a ring around| of the torso
  region over the frame's noise (median absolute Laplacian, a robust per-frame noise estimate).
- **Events**: a detector-free localiser on the frame's event histogram (both polarities, the
  events of (t_rise[i-1], t_rise[i]] in sensor time as the sync windows them): the peak of the
  histogram box-filtered over a person-sized window; recall = frames whose peak lies inside the
  person's true box. Also the ratio of event density inside the box to outside.

``enavi-sim-analysis DIR`` prints them for every episode folder in DIR.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import yaml
from rosbags.rosbag2 import Reader

from enavi_common.cli import command
from enavi_msgs_py import typestore
from enavi_sim.config import SimError
from enavi_sim.episode import GROUND_TRUTH_FILE, METADATA_FILE
from enavi_sync.codec.evt3 import Evt3Decoder

__all__ = [
    "EpisodeData",
    "event_localisation",
    "expert_correlations",
    "read_episode",
    "rgb_detection",
]

FloatArray = npt.NDArray[np.float64]


@dataclasses.dataclass
class EpisodeData:
    """One episode read back from its folder.

    Attributes:
        folder: the episode folder.
        metadata: the metadata sidecar.
        truth: the ground-truth sidecar's arrays.
        image_stamps_ns: header stamps of the published frames.
        images: (N, H, W, 3) uint8 frames (only if asked for).
        cd: decoded CD events (``enavi_sync.codec.evt3.CD_DTYPE``).
        triggers: decoded trigger edges.
        commands: (M, 3) record time ns, linear.x, angular.z of /commands/velocity.
        joy: (K, 1 + axes) header stamp ns and axes of /joy.
        odometry: (L, 3) header stamp ns, twist linear.x, angular.z.
        packet_seqs: EventPacket seq numbers in bag order.
        packet_stamps_ns: EventPacket header stamps in bag order.
        packet_end_sensor_us: the sensor time reached at the end of each packet (decoder clock).
        decoder_stats: the decoder's statistics.
    """

    folder: Path
    metadata: dict[str, Any]
    truth: dict[str, npt.NDArray[Any]]
    image_stamps_ns: npt.NDArray[np.int64]
    images: npt.NDArray[np.uint8] | None
    cd: npt.NDArray[np.void]
    triggers: npt.NDArray[np.void]
    commands: FloatArray
    joy: FloatArray
    odometry: FloatArray
    packet_seqs: npt.NDArray[np.int64]
    packet_stamps_ns: npt.NDArray[np.int64]
    packet_end_sensor_us: npt.NDArray[np.int64]
    decoder_stats: Any


def _stamp(message: Any) -> int:
    return int(message.header.stamp.sec) * 1_000_000_000 + int(message.header.stamp.nanosec)


def read_episode(folder: Path, *, images: bool = True, events: bool = True) -> EpisodeData:  # noqa: PLR0915
    """Read an episode folder: its bag (events decoded with ``Evt3Decoder``) and both sidecars.

    Raises:
        SimError: not an episode folder.
    """
    folder = Path(folder)
    if not (folder / "metadata.yaml").is_file() or not (folder / METADATA_FILE).is_file():
        msg = f"{folder}: not an episode folder (no metadata.yaml or {METADATA_FILE})"
        raise SimError(msg)
    metadata = yaml.safe_load((folder / METADATA_FILE).read_text(encoding="utf-8"))
    with np.load(folder / GROUND_TRUTH_FILE, allow_pickle=False) as npz:
        truth = {key: npz[key] for key in npz.files}
    store = typestore()
    width = metadata["event_sensor"]["width"]
    height = metadata["event_sensor"]["height"]
    decoder = Evt3Decoder(width=width, height=height)
    cds: list[npt.NDArray[np.void]] = []
    triggers: list[npt.NDArray[np.void]] = []
    image_stamps: list[int] = []
    frames: list[npt.NDArray[np.uint8]] = []
    commands: list[tuple[float, float, float]] = []
    joys: list[list[float]] = []
    odometry: list[tuple[float, float, float]] = []
    seqs: list[int] = []
    packet_stamps: list[int] = []
    packet_ends: list[int] = []
    topics = metadata["topics"]
    with Reader(folder) as reader:
        wanted = [c for c in reader.connections if events or c.topic != topics["events"]]
        for connection, record_ns, raw in reader.messages(connections=wanted):
            topic = connection.topic
            message: Any
            if topic == topics["image"] and not images:
                message = None
            else:
                message = store.deserialize_cdr(raw, connection.msgtype)
            if topic == topics["events"]:
                cd, edges = decoder.feed(message.events)
                cds.append(cd)
                triggers.append(edges)
                seqs.append(int(message.seq))
                packet_stamps.append(_stamp(message))
                packet_ends.append(int(decoder.stats.time_us or 0))
            elif topic == topics["image"]:
                if message is not None:
                    image_stamps.append(_stamp(message))
                    frames.append(
                        np.asarray(message.data, np.uint8).reshape(message.height, message.width, 3)
                    )
            elif topic == topics["commands"]:
                commands.append((float(record_ns), message.linear.x, message.angular.z))
            elif topic == topics["joy"]:
                joys.append([float(_stamp(message)), *map(float, message.axes)])
            elif topic == topics["odom"]:
                odometry.append(
                    (float(_stamp(message)), message.twist.twist.linear.x, message.twist.twist.angular.z)
                )
    if not images:
        image_stamps = [int(t) for t in truth["frame_t_host_ns"]]
    empty_cd = decoder.feed(b"")[0][:0]
    return EpisodeData(
        folder=folder,
        metadata=metadata,
        truth=truth,
        image_stamps_ns=np.asarray(image_stamps, np.int64),
        images=np.stack(frames) if frames else None,
        cd=np.concatenate(cds) if cds else empty_cd,
        triggers=np.concatenate(triggers) if triggers else decoder.feed(b"")[1][:0],
        commands=np.asarray(commands, np.float64).reshape(-1, 3),
        joy=np.asarray(joys, np.float64),
        odometry=np.asarray(odometry, np.float64).reshape(-1, 3),
        packet_seqs=np.asarray(seqs, np.int64),
        packet_stamps_ns=np.asarray(packet_stamps, np.int64),
        packet_end_sensor_us=np.asarray(packet_ends, np.int64),
        decoder_stats=decoder.stats,
    )


def _pearson(a: FloatArray, b: FloatArray) -> float:
    ok = np.isfinite(a) & np.isfinite(b)
    if ok.sum() < 3 or np.std(a[ok]) == 0 or np.std(b[ok]) == 0:
        return math.nan
    return float(np.corrcoef(a[ok], b[ok])[0, 1])


def expert_correlations(
    frame_t_ns: npt.NDArray[np.int64],
    bearing_rad: FloatArray,
    distance_m: FloatArray,
    visible: npt.NDArray[np.bool_],
    commands: FloatArray,
    *,
    lag_s: float = 0.0,
) -> dict[str, float]:
    """Correlate the commands with where the person was, per frame.

    Args:
        frame_t_ns: frame times (host ns).
        bearing_rad: the person's bearing at each frame.
        distance_m: the person's distance at each frame.
        visible: frames with the person in view (only those count).
        commands: (M, 3) time ns, linear, angular.
        lag_s: compare each frame's command with the person ``lag_s`` earlier.

    Returns:
        ``angular_vs_bearing`` and ``linear_vs_distance`` Pearson coefficients, and ``frames``.
    """
    if len(frame_t_ns) < 3 or len(commands) == 0:
        return {"angular_vs_bearing": math.nan, "linear_vs_distance": math.nan, "frames": 0}
    t = frame_t_ns.astype(np.float64)
    edges = np.concatenate([[t[0] - (t[1] - t[0])], t])
    index = np.searchsorted(commands[:, 0], edges, side="right")
    linear = np.full(len(t), np.nan)
    angular = np.full(len(t), np.nan)
    for i in range(len(t)):
        window = commands[index[i] : index[i + 1]]
        if len(window):
            linear[i] = window[:, 1].mean()
            angular[i] = window[:, 2].mean()
    shift = round(lag_s / max(np.median(np.diff(t)) / 1e9, 1e-6))
    if shift > 0:
        bearing_rad, distance_m, visible = bearing_rad[:-shift], distance_m[:-shift], visible[:-shift]
        linear, angular = linear[shift:], angular[shift:]
    keep = visible.astype(bool)
    return {
        "angular_vs_bearing": _pearson(angular[keep], bearing_rad[keep]),
        "linear_vs_distance": _pearson(linear[keep], distance_m[keep]),
        "frames": int(keep.sum()),
    }


def _rgb_boxes(bbox_event: FloatArray, homography_rgb_to_event: FloatArray) -> FloatArray:
    """Event-pixel boxes (N, 4) mapped into RGB pixels (N, 4), as the box around the 4 corners."""
    to_rgb = np.linalg.inv(homography_rgb_to_event)
    x0, y0, x1, y1 = bbox_event.T
    corners = np.stack(
        [np.stack([x0, y0]), np.stack([x1, y0]), np.stack([x0, y1]), np.stack([x1, y1])], axis=0
    )  # (4, 2, N)
    homogeneous = np.concatenate([corners, np.ones((4, 1, len(x0)))], axis=1)
    mapped = np.einsum("ij,kjn->kin", to_rgb, homogeneous)
    xy = mapped[:, :2] / mapped[:, 2:3]
    return np.stack([xy[:, 0].min(0), xy[:, 1].min(0), xy[:, 0].max(0), xy[:, 1].max(0)], axis=1)


def rgb_detection(
    images: npt.NDArray[np.uint8],
    bbox_event: FloatArray,
    visible: npt.NDArray[np.bool_],
    homography_rgb_to_event: FloatArray,
    *,
    every: int = 1,
    upscale: float = 2.0,
) -> dict[str, float]:
    """HOG people-detector recall and the person's contrast-to-noise ratio on RGB frames.

    Args:
        images: (N, H, W, 3) rgb8 frames.
        bbox_event: (N, 4) the person's true box in event pixels.
        visible: (N,) frames with the person in view.
        homography_rgb_to_event: the true homography.
        every: test every ``every``-th visible frame (HOG is slow).
        upscale: image scale for the detector (its window is 64x128).

    Returns:
        ``hog_recall``, ``cnr_median`` (contrast-to-noise ratio) and ``frames`` tested.
    """
    hog = cv2.HOGDescriptor()
    hog.setSVMDetector(np.asarray(cv2.HOGDescriptor.getDefaultPeopleDetector(), np.float32))
    boxes = _rgb_boxes(bbox_event, homography_rgb_to_event)
    frames = np.flatnonzero(visible)[::every]
    hits = 0
    ratios: list[float] = []
    for i in frames:
        gray = cv2.cvtColor(images[i], cv2.COLOR_RGB2GRAY)
        x0, y0, x1, y1 = boxes[i]
        centre = ((x0 + x1) / 2, (y0 + y1) / 2)
        big = cv2.resize(gray, None, fx=upscale, fy=upscale, interpolation=cv2.INTER_LINEAR)
        rects, _ = hog.detectMultiScale(big, winStride=(8, 8), padding=(8, 8), scale=1.05)
        for x, y, w, h in np.asarray(rects).reshape(-1, 4) / upscale:
            if x <= centre[0] <= x + w and y <= centre[1] <= y + h:
                hits += 1
                break
        ratios.append(_contrast_to_noise(gray, (x0, y0, x1, y1)))
    count = len(frames)
    return {
        "hog_recall": hits / count if count else math.nan,
        "cnr_median": float(np.median(ratios)) if ratios else math.nan,
        "frames": count,
    }


def _contrast_to_noise(gray: npt.NDArray[np.uint8], box: tuple[float, float, float, float]) -> float:
    """|mean(torso) - mean(ring around it)| / noise; the torso is the box's central upper part."""
    height, width = gray.shape
    x0, y0, x1, y1 = box
    w, h = x1 - x0, y1 - y0
    inner = (x0 + 0.3 * w, y0 + 0.2 * h, x1 - 0.3 * w, y0 + 0.5 * h)
    outer = (x0 - 0.15 * w, inner[1], x1 + 0.15 * w, inner[3])

    def crop(b: tuple[float, float, float, float]) -> npt.NDArray[np.float64]:
        xa, ya = max(int(b[0]), 0), max(int(b[1]), 0)
        xb, yb = min(int(b[2]), width), min(int(b[3]), height)
        return gray[ya:yb, xa:xb].astype(np.float64)

    inside = crop(inner)
    ring_box = crop(outer)
    if inside.size < 4 or ring_box.size <= inside.size:
        return math.nan
    ring_sum = ring_box.sum() - inside.sum()
    ring_mean = ring_sum / (ring_box.size - inside.size)
    laplacian = cv2.Laplacian(gray.astype(np.float32), cv2.CV_32F)
    noise = 1.4826 * float(np.median(np.abs(laplacian))) / math.sqrt(20.0)  # Laplacian gain on white noise
    return float(abs(float(inside.mean()) - ring_mean) / max(noise, 1e-6))


def event_windows(
    cd: npt.NDArray[np.void], window_end_us: npt.NDArray[np.int64]
) -> Iterator[npt.NDArray[np.void]]:
    """The events of (end[i-1], end[i]] for each i (the first window is as long as the second)."""
    t = cd["t"]
    ends = np.asarray(window_end_us, np.int64)
    starts = np.concatenate(
        [[ends[0] - (ends[1] - ends[0]) if len(ends) > 1 else ends[0] - 33_333], ends[:-1]]
    )
    lo = np.searchsorted(t, starts, side="right")
    hi = np.searchsorted(t, ends, side="right")
    for a, b in zip(lo, hi, strict=True):
        yield cd[a:b]


def event_localisation(
    cd: npt.NDArray[np.void],
    window_end_us: npt.NDArray[np.int64],
    bbox_event: FloatArray,
    visible: npt.NDArray[np.bool_],
    *,
    width: int,
    height: int,
) -> dict[str, float]:
    """Locate the person as the densest person-sized patch of each frame's event histogram.

    Args:
        cd: decoded CD events, time-sorted.
        window_end_us: each frame's rising trigger edge (sensor µs): windows (end[i-1], end[i]].
        bbox_event: (N, 4) true boxes in event pixels.
        visible: (N,) frames with the person in view.
        width: sensor width.
        height: sensor height.

    Returns:
        ``peak_recall`` (peak inside the true box), ``density_ratio_median`` (events per pixel
        inside the box over outside) and ``frames``.
    """
    hits = 0
    ratios: list[float] = []
    count = 0
    patch = (max(width // 10, 3) | 1, max(height // 4, 3) | 1)
    for i, events in enumerate(event_windows(cd, window_end_us)):
        if not visible[i]:
            continue
        count += 1
        histogram = np.zeros((height, width), np.float32)
        np.add.at(histogram, (events["y"], events["x"]), 1.0)
        smooth = cv2.boxFilter(histogram, -1, patch, normalize=True, borderType=cv2.BORDER_CONSTANT)
        py, px = np.unravel_index(int(np.argmax(smooth)), smooth.shape)
        x0, y0, x1, y1 = bbox_event[i]
        if x0 <= px <= x1 and y0 <= py <= y1:
            hits += 1
        xa, ya, xb, yb = int(x0), int(y0), math.ceil(x1) + 1, math.ceil(y1) + 1
        inside = histogram[ya:yb, xa:xb]
        outside_count = histogram.sum() - inside.sum()
        outside_area = histogram.size - inside.size
        if inside.size and outside_area > 0 and outside_count > 0:
            ratios.append(float(inside.mean() / (outside_count / outside_area)))
    return {
        "peak_recall": hits / count if count else math.nan,
        "density_ratio_median": float(np.median(ratios)) if ratios else math.nan,
        "frames": count,
    }


def lesson_report(folder: Path, *, hog_every: int = 3) -> dict[str, Any]:
    """All three measures for one person episode folder."""
    data = read_episode(folder)
    truth = data.truth
    visible = truth["person_visible"]
    expert = expert_correlations(
        truth["frame_t_host_ns"],
        truth["person_bearing_rad"],
        truth["person_distance_m"],
        visible,
        data.commands,
    )
    delay = float(data.metadata["parameters"]["world"]["expert"]["reaction_delay_s"])
    expert_lagged = expert_correlations(
        truth["frame_t_host_ns"],
        truth["person_bearing_rad"],
        truth["person_distance_m"],
        visible,
        data.commands,
        lag_s=delay,
    )
    rgb = (
        rgb_detection(
            data.images,
            truth["person_bbox_event_px"],
            visible,
            truth["homography_rgb_to_event"],
            every=hog_every,
        )
        if data.images is not None
        else {}
    )
    sensor = data.metadata["event_sensor"]
    events = event_localisation(
        data.cd,
        truth["exposure_t_sensor_us"],
        truth["person_bbox_event_px"],
        visible,
        width=sensor["width"],
        height=sensor["height"],
    )
    return {"expert": expert, "expert_at_reaction_delay": expert_lagged, "rgb": rgb, "events": events}


@command("enavi-sim-analysis")
def main(argv: list[str] | None = None) -> int:
    """Print the lesson measures of every person episode under DIR."""
    parser = argparse.ArgumentParser(prog="enavi-sim-analysis", description=__doc__.split("\n")[0])
    parser.add_argument("folder", type=Path, help="an episode folder, or a folder of them")
    parser.add_argument("--hog-every", type=int, default=3, help="run the HOG detector on every n-th frame")
    args = parser.parse_args(argv)
    folders = (
        [args.folder]
        if (args.folder / METADATA_FILE).is_file()
        else sorted(args.folder.glob(f"*/{METADATA_FILE}"))
    )
    folders = [f.parent if f.name == METADATA_FILE else f for f in folders]
    if not folders:
        msg = f"{args.folder}: no episode folders"
        raise SimError(msg)
    for folder in folders:
        metadata = yaml.safe_load((folder / METADATA_FILE).read_text(encoding="utf-8"))
        if metadata.get("calibration"):
            continue
        report = lesson_report(folder, hog_every=args.hog_every)
        print(yaml.safe_dump({folder.name: report}, sort_keys=False, default_flow_style=None), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
