"""The RGB -> event camera calibration file (``params/homography.yaml``), written by ``enavi-calibrate``.

Format (YAML)::

    format: enavi-homography
    format_version: 1
    homography_rgb_to_event:          # 3x3, RGB pixel (x, y, 1) -> event sensor pixel, row-major
      - [h00, h01, h02]
      - [h10, h11, h12]
      - [h20, h21, h22]
    rgb_size: {width: 1280, height: 1024}
    event_size: {width: 1280, height: 720}
    rms_error_px: 0.21                # reprojection error of the inliers, event pixels
    inliers: 412
    correspondences: 420
    source_bag: /data/calib-000
    created_utc: 2026-12-14T13:00:00+00:00

Pixel coordinates have pixel centres at integers (OpenCV's convention).
"""

from __future__ import annotations

import dataclasses
import datetime
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import yaml

from enavi_common.cli import atomic_output, read_yaml_file
from enavi_sync.errors import SyncError

__all__ = ["Calibration", "load_calibration", "save_calibration"]

FORMAT_NAME = "enavi-homography"
FORMAT_VERSION = 1


@dataclasses.dataclass(frozen=True)
class Calibration:
    """An RGB -> event homography with the sizes it holds for and how well it fits.

    Attributes:
        homography: 3x3, RGB pixel -> event sensor pixel.
        rgb_size: (width, height) of the RGB frames.
        event_size: (width, height) of the event sensor.
        rms_error_px: RMS reprojection error of the inliers, event pixels.
        inliers: correspondences the fit kept.
        correspondences: correspondences offered to the fit.
        source_bag: the calibration recording.
    """

    homography: npt.NDArray[np.float64]
    rgb_size: tuple[int, int]
    event_size: tuple[int, int]
    rms_error_px: float = float("nan")
    inliers: int = 0
    correspondences: int = 0
    source_bag: str = ""


def save_calibration(path: Path | str, calibration: Calibration, *, overwrite: bool = False) -> Path:
    """Write ``calibration`` to ``path`` atomically; refuse an existing file unless ``overwrite``."""
    path = Path(path)
    document: dict[str, Any] = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "homography_rgb_to_event": [[float(v) for v in row] for row in calibration.homography],
        "rgb_size": {"width": calibration.rgb_size[0], "height": calibration.rgb_size[1]},
        "event_size": {"width": calibration.event_size[0], "height": calibration.event_size[1]},
        "rms_error_px": float(calibration.rms_error_px),
        "inliers": int(calibration.inliers),
        "correspondences": int(calibration.correspondences),
        "source_bag": calibration.source_bag,
        "created_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    }
    with atomic_output(path, overwrite=overwrite) as temporary:
        temporary.write_text(yaml.safe_dump(document, sort_keys=False), encoding="utf-8")
    return path


def _size(value: Any, key: str, path: Path) -> tuple[int, int]:
    try:
        width, height = int(value["width"]), int(value["height"])
    except (TypeError, KeyError, ValueError) as error:
        msg = f"{path}: {key} must be a mapping with width and height"
        raise SyncError(msg) from error
    if width <= 0 or height <= 0:
        msg = f"{path}: {key} {width}x{height} is not positive"
        raise SyncError(msg)
    return width, height


def load_calibration(path: Path | str) -> Calibration:
    """Read a calibration file; :class:`SyncError` naming the file and the problem if unusable."""
    path = Path(path)
    document = read_yaml_file(path, "the calibration", SyncError)
    if not isinstance(document, dict) or document.get("format") != FORMAT_NAME:
        msg = f"{path}: not an eNavi homography file (no 'format: {FORMAT_NAME}')"
        raise SyncError(msg)
    if document.get("format_version") != FORMAT_VERSION:
        msg = f"{path}: homography format version {document.get('format_version')}, expected {FORMAT_VERSION}"
        raise SyncError(msg)
    try:
        matrix = np.asarray(document["homography_rgb_to_event"], dtype=np.float64)
    except (KeyError, TypeError, ValueError) as error:
        msg = f"{path}: homography_rgb_to_event must be a 3x3 list of numbers"
        raise SyncError(msg) from error
    if matrix.shape != (3, 3) or not np.all(np.isfinite(matrix)) or abs(np.linalg.det(matrix)) < 1e-12:
        msg = f"{path}: homography_rgb_to_event must be a finite, invertible 3x3 matrix"
        raise SyncError(msg)
    return Calibration(
        homography=matrix,
        rgb_size=_size(document.get("rgb_size"), "rgb_size", path),
        event_size=_size(document.get("event_size"), "event_size", path),
        rms_error_px=float(document.get("rms_error_px", float("nan"))),
        inliers=int(document.get("inliers", 0)),
        correspondences=int(document.get("correspondences", 0)),
        source_bag=str(document.get("source_bag", "")),
    )
