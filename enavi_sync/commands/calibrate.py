"""``enavi-calibrate``: the RGB -> event homography from a blinking-checkerboard episode.

::

    enavi-calibrate BAG --out params/homography.yaml [--params params/sync.yaml]
                    [--pattern 8x5] [--min-views 3] [--overwrite]

The paper calibrates its beam-splitter rig with a blinking checkerboard (section 3.A). A board
that blinks (lit / dark) shows its squares in the event stream each time it switches: the
window of a switch holds events on the white squares only, so its event histogram at sensor
resolution is a checkerboard image. The RGB camera sees the board while it is lit. So:

1. The episode is synchronized as usual (:class:`~enavi_sync.core.synchronizer.Synchronizer`, the
   output size set to the event sensor's): every RGB frame gets its trigger window's events.
2. Corners: in each RGB frame (grey; OpenCV's sector-based finder, which also finds boards whose
   squares are only a few pixels wide and locates their corners more precisely, with the classic
   finder as a fallback), and in each window with many events (ON + OFF counts, blurred by 1 px,
   inverted so that the squares that fired are dark on a light background, then the classic
   finder with sub-pixel refinement: the sector-based one does not take to these images).
3. Poses: consecutive detections of one camera whose corners agree (mean shift within
   0.75 px, no more than 0.5 s apart) are one still pose of the board, seen at least twice, and
   their corners are averaged. Each event pose is paired with the RGB pose that overlaps it most
   in time (within 0.3 s). The corner order of the RGB pose is taken as given or reversed (OpenCV may
   report a board rotated by 180 degrees), whichever the uncalibrated scaling maps closer to the
   event corners: this assumes the two images are not rotated against each other by more than
   90 degrees, as behind a beam splitter with the drivers' flips set.
4. Fit: RANSAC homography (1.5 px) over all corner pairs, refined by least squares on the
   inliers; the RMS reprojection error of the inliers is reported and written.

When the episode comes from ``enavi-sim`` (its ground truth holds the true homography), the fit
is also compared with the truth: the RMS distance, in event pixels, between where the two map a
grid over the part of the RGB frame that lands on the event sensor.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import Any, cast

import cv2
import numpy as np
import numpy.typing as npt

from enavi_common.cli import EnaviError, check_output, command, positive_int
from enavi_msgs_py import typestore
from enavi_sync.codec.event_packet import parse_event_packet
from enavi_sync.core.episode_source import feed_message, load_ground_truth, open_source, raw_messages
from enavi_sync.core.homography import Calibration, save_calibration
from enavi_sync.core.rgb import image_to_rgb, uncalibrated_homography
from enavi_sync.core.sync_params import SyncParams, load_params_file
from enavi_sync.core.synchronizer import ImageData, SyncedFrame, Synchronizer
from enavi_sync.errors import SyncError

__all__ = [
    "CalibrationError",
    "CalibrationResult",
    "calibrate",
    "find_corners",
    "homography_error_px",
    "main",
]

_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 60, 0.005)


class CalibrationError(EnaviError):
    """A calibration that cannot be made, with the reason."""


@dataclasses.dataclass(frozen=True)
class CalibrationResult:
    """A fitted calibration and how it was found.

    Attributes:
        calibration: the homography and its sizes, ready to save.
        views: still board poses seen by both cameras (the views used).
        event_detections: windows in which the board was found.
        rgb_detections: RGB frames in which the board was found.
        truth_rms_px: RMS distance to the true homography (simulated episodes), or None.
    """

    calibration: Calibration
    views: int
    event_detections: int
    rgb_detections: int
    truth_rms_px: float | None


def find_corners(
    gray: npt.NDArray[np.uint8], pattern: tuple[int, int], *, sector_based: bool = False
) -> npt.NDArray[np.float64] | None:
    """Inner corners (K, 2) of a ``pattern`` (columns x rows of inner corners) board, or None.

    Args:
        gray: the image.
        pattern: inner corners along the board's width and height.
        sector_based: try OpenCV's sector-based finder first (camera images: it finds small
            boards the classic finder misses, with less corner error), then the classic one.
    """
    if sector_based:
        sb_flags = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_ACCURACY
        found, corners = cv2.findChessboardCornersSB(gray, pattern, flags=sb_flags)
        if found:
            return cast("npt.NDArray[np.float64]", corners.reshape(-1, 2).astype(np.float64))
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    found, corners = cv2.findChessboardCorners(gray, pattern, flags=flags)
    if not found:
        return None
    points = corners.reshape(-1, 2)
    spacing = float(
        np.min(np.linalg.norm(np.diff(points.reshape(pattern[1], pattern[0], 2), axis=1), axis=2))
    )
    half = int(np.clip(spacing / 3.0, 2, 11))
    refined = cv2.cornerSubPix(gray, corners, (half, half), (-1, -1), _CRITERIA)
    return cast("npt.NDArray[np.float64]", refined.reshape(-1, 2).astype(np.float64))


def event_image(histogram: npt.NDArray[np.uint16]) -> npt.NDArray[np.uint8]:
    """A window's ON + OFF counts as a grey image: fired pixels dark, the rest light."""
    counts = histogram.astype(np.float32).sum(axis=2)
    blurred = cv2.GaussianBlur(counts, (0, 0), 1.0)
    positive = blurred[blurred > 0]
    scale = float(np.percentile(positive, 90)) if positive.size else 1.0
    return cast(
        "npt.NDArray[np.uint8]", (255 - np.clip(blurred / max(scale, 1e-6) * 255, 0, 255)).astype(np.uint8)
    )


def homography_error_px(
    estimate: npt.NDArray[np.float64],
    truth: npt.NDArray[np.float64],
    rgb_size: tuple[int, int],
    event_size: tuple[int, int],
    step_px: int = 4,
) -> float:
    """RMS distance (event pixels) between two homographies' images of the RGB frame.

    Measured on a grid over the RGB pixels that the true homography puts inside the event
    sensor: the pixels the warped RGB image is made of.
    """
    xs, ys = np.meshgrid(np.arange(0, rgb_size[0], step_px), np.arange(0, rgb_size[1], step_px))
    points = np.stack([xs.ravel(), ys.ravel(), np.ones(xs.size)]).astype(np.float64)
    a = estimate @ points
    b = truth @ points
    a, b = a[:2] / a[2], b[:2] / b[2]
    inside = (b[0] >= -0.5) & (b[0] <= event_size[0] - 0.5) & (b[1] >= -0.5) & (b[1] <= event_size[1] - 0.5)
    difference = a[:, inside] - b[:, inside]
    return float(np.sqrt(np.mean(np.sum(difference**2, axis=0))))


@dataclasses.dataclass
class _Detection:
    t_host_ns: int
    corners: npt.NDArray[np.float64]


@dataclasses.dataclass
class _Pose:
    """A board held still, as one camera saw it: consecutive detections that agree."""

    start_ns: int
    end_ns: int
    detections: list[npt.NDArray[np.float64]]

    @property
    def corners(self) -> npt.NDArray[np.float64]:
        """The detections' mean corners (averaging out detection noise)."""
        return cast("npt.NDArray[np.float64]", np.mean(self.detections, axis=0))


def _poses(detections: list[_Detection], static_px: float, max_gap_ns: int = 500_000_000) -> list[_Pose]:
    """Group detections into still poses (mean corner shift within ``static_px``); keep those seen twice."""
    poses: list[_Pose] = []
    for detection in detections:
        current = poses[-1] if poses else None
        if (
            current is not None
            and detection.t_host_ns - current.end_ns <= max_gap_ns
            and float(np.mean(np.linalg.norm(detection.corners - current.detections[0], axis=1))) <= static_px
        ):
            current.detections.append(detection.corners)
            current.end_ns = detection.t_host_ns
        else:
            poses.append(_Pose(detection.t_host_ns, detection.t_host_ns, [detection.corners]))
    return [pose for pose in poses if len(pose.detections) >= 2]


def _collect(
    bag: Path, params: SyncParams, pattern: tuple[int, int]
) -> tuple[list[_Detection], list[_Detection], tuple[int, int], tuple[int, int]]:
    """Synchronize the episode at sensor resolution; detect the board in both cameras."""
    source = open_source(bag, params, need_odometry=False)
    event_size = source.event_size
    messages = list(raw_messages(source))
    if event_size is None:
        first = next((raw for role, _, raw, _ in messages if role == "events"), None)
        if first is None:
            msg = f"{bag}: no event packets"
            raise CalibrationError(msg)
        view = parse_event_packet(first)
        event_size = (view.width, view.height)
    sensor_params = dataclasses.replace(params, output_width=event_size[0], output_height=event_size[1])
    sync = Synchronizer(sensor_params, event_size=event_size)
    images: dict[int, npt.NDArray[np.uint8]] = {}
    rgb_size: tuple[int, int] | None = None
    event_found: list[_Detection] = []
    rgb_found: list[_Detection] = []
    frames: list[SyncedFrame] = []
    fed = 0
    for role, log_ns, raw, msgtype in messages:
        if role == "image":
            message: Any = typestore().deserialize_cdr(raw, msgtype)
            rgb = image_to_rgb(
                message.data,
                width=int(message.width),
                height=int(message.height),
                encoding=str(message.encoding),
                step=int(message.step),
                is_bigendian=bool(message.is_bigendian),
            )
            rgb_size = (rgb.shape[1], rgb.shape[0])
            images[fed] = rgb
            fed += 1
            stamp = int(message.header.stamp.sec) * 1_000_000_000 + int(message.header.stamp.nanosec)
            frames += sync.add_image(stamp, ImageData(rgb, rgb.shape[1], rgb.shape[0], "rgb8"))
        elif role in ("events", "commands", "odom"):
            frames += feed_message(sync, role, log_ns, raw, msgtype)
        for frame in frames:
            _detect(frame, images.pop(frame.frame_index), pattern, event_found, rgb_found)
        frames.clear()
    for frame in sync.finish():
        _detect(frame, images.pop(frame.frame_index), pattern, event_found, rgb_found)
    if rgb_size is None:
        msg = f"{bag}: no RGB frames"
        raise CalibrationError(msg)
    return event_found, rgb_found, event_size, rgb_size


def _detect(
    frame: SyncedFrame,
    rgb: npt.NDArray[np.uint8],
    pattern: tuple[int, int],
    event_found: list[_Detection],
    rgb_found: list[_Detection],
) -> None:
    gray = cast("npt.NDArray[np.uint8]", cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY))
    corners = find_corners(gray, pattern, sector_based=True)
    if corners is not None:
        rgb_found.append(_Detection(frame.t_host_ns, corners))
    # A switch of the board fires most of its white squares: far more events than a quiet window.
    if frame.event_count >= 0.02 * frame.events.shape[0] * frame.events.shape[1]:
        corners = find_corners(event_image(frame.events), pattern)
        if corners is not None:
            event_found.append(_Detection(frame.t_host_ns, corners))


def calibrate(
    bag: Path,
    params: SyncParams,
    *,
    pattern: tuple[int, int] = (8, 5),
    min_views: int = 2,
    pair_s: float = 0.3,
    static_px: float = 0.75,
) -> CalibrationResult:
    """Fit the RGB -> event homography of a calibration episode (module docstring: how).

    Raises:
        CalibrationError: too few views of the board in both cameras, or a degenerate fit.
    """
    event_found, rgb_found, event_size, rgb_size = _collect(bag, params, pattern)
    prior = uncalibrated_homography(rgb_size, event_size)
    rgb_poses = _poses(rgb_found, static_px)
    rgb_points: list[npt.NDArray[np.float64]] = []
    event_points: list[npt.NDArray[np.float64]] = []
    slack_ns = round(pair_s * 1e9)
    for pose in _poses(event_found, static_px):
        overlaps = [
            min(pose.end_ns, other.end_ns) - max(pose.start_ns, other.start_ns) for other in rgb_poses
        ]
        if not overlaps or max(overlaps) < -slack_ns:
            continue
        rgb_corners = rgb_poses[int(np.argmax(overlaps))].corners
        event_corners = pose.corners
        mapped = cv2.perspectiveTransform(rgb_corners.reshape(-1, 1, 2), prior).reshape(-1, 2)
        forward = np.linalg.norm(mapped - event_corners, axis=1).mean()
        backward = np.linalg.norm(mapped[::-1] - event_corners, axis=1).mean()
        rgb_points.append(rgb_corners if forward <= backward else rgb_corners[::-1])
        event_points.append(event_corners)
    views = len(rgb_points)
    if views < min_views:
        msg = (
            f"{bag}: the board was seen in both cameras, held still, in {views} pose(s), {min_views} are "
            f"needed (board found in {len(event_found)} event windows, {len(rgb_found)} RGB frames; "
            "is this a blinking-checkerboard episode, and is --pattern right?)"
        )
        raise CalibrationError(msg)
    source = np.concatenate(rgb_points)
    target = np.concatenate(event_points)
    homography, mask = cv2.findHomography(source, target, cv2.RANSAC, 1.5)
    if homography is None:
        msg = f"{bag}: no homography fits the {source.shape[0]} corner pairs"
        raise CalibrationError(msg)
    inliers = mask.ravel().astype(bool)
    refined, _ = cv2.findHomography(source[inliers], target[inliers], 0)
    homography = refined if refined is not None else homography
    homography = homography / homography[2, 2]
    projected = cv2.perspectiveTransform(source[inliers].reshape(-1, 1, 2), homography).reshape(-1, 2)
    rms = float(np.sqrt(np.mean(np.sum((projected - target[inliers]) ** 2, axis=1))))
    truth_rms = None
    ground_truth = bag / "enavi_ground_truth.npz"
    if ground_truth.is_file():
        truth = load_ground_truth(ground_truth).homography_rgb_to_event
        if truth is not None:
            truth_rms = homography_error_px(homography, truth, rgb_size, event_size)
    calibration = Calibration(
        homography=homography,
        rgb_size=rgb_size,
        event_size=event_size,
        rms_error_px=rms,
        inliers=int(inliers.sum()),
        correspondences=int(source.shape[0]),
        source_bag=str(bag.resolve()),
    )
    return CalibrationResult(calibration, views, len(event_found), len(rgb_found), truth_rms)


def _pattern(text: str) -> tuple[int, int]:
    try:
        columns, rows = (int(part) for part in text.lower().split("x"))
    except ValueError:
        msg = f"--pattern {text!r}: expected COLUMNSxROWS of inner corners, e.g. 8x5"
        raise EnaviError(msg) from None
    if columns < 2 or rows < 2:
        msg = f"--pattern {text!r}: at least 2x2 inner corners"
        raise EnaviError(msg)
    return columns, rows


@command("enavi-calibrate")
def main(argv: list[str] | None = None) -> int:
    """Calibrate from one blinking-checkerboard episode and write the homography file."""
    parser = argparse.ArgumentParser(
        prog="enavi-calibrate",
        description="Fit the RGB -> event camera homography from a blinking-checkerboard episode.",
    )
    parser.add_argument("bag", type=Path, help="the calibration episode folder")
    parser.add_argument("--out", required=True, type=Path, help="homography file to write (YAML)")
    parser.add_argument("--params", type=Path, help="sync parameters (topics, trigger); default built-in")
    parser.add_argument("--pattern", default="8x5", help="inner corners of the board, COLUMNSxROWS")
    parser.add_argument(
        "--min-views", type=positive_int, default=2, help="fewest board poses seen by both cameras"
    )
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    args = parser.parse_args(argv)
    check_output(args.out, overwrite=args.overwrite)
    params = load_params_file(args.params) if args.params else SyncParams()
    try:
        result = calibrate(args.bag, params, pattern=_pattern(args.pattern), min_views=args.min_views)
    except SyncError as error:
        raise CalibrationError(str(error)) from error
    save_calibration(args.out, result.calibration, overwrite=args.overwrite)
    calibration = result.calibration
    print(
        f"enavi-calibrate: {result.views} views ({result.event_detections} event windows, "
        f"{result.rgb_detections} RGB frames with the board), {calibration.inliers}/"
        f"{calibration.correspondences} corner pairs kept, reprojection RMS {calibration.rms_error_px:.3f} px"
    )
    if result.truth_rms_px is not None:
        print(f"enavi-calibrate: against the simulator's true homography: RMS {result.truth_rms_px:.3f} px")
    print(f"enavi-calibrate: wrote {args.out}", file=sys.stderr)
    return 0
