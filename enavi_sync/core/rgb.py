"""RGB frames: ``sensor_msgs/Image`` bytes to rgb8 arrays, warped into the event camera's frame.

Encodings: ``rgb8``, ``bgr8``, ``rgba8``, ``bgra8``, ``mono8``, ``mono16``, ``rgb16``, ``bgr16`` and
the Bayer mosaics ``bayer_rggb8``, ``bayer_bggr8``, ``bayer_gbrg8``, ``bayer_grbg8`` (and their
16-bit forms). 16-bit data is reduced to its high byte; ``is_bigendian`` is honoured; rows may be
padded (``step``). Bayer images are demosaiced by OpenCV's bilinear demosaicing, named by the
pattern of the top-left 2x2 block as ROS names it.

Geometry: the homography ``H`` (from ``enavi-calibrate``) maps RGB pixel coordinates to event
sensor pixel coordinates; :class:`RgbWarper` composes it with the event-sensor -> output scaling
(:func:`event_to_output`) and resamples once, bilinearly, after an area pre-shrink that keeps the
result free of aliasing when the RGB frame is much larger than the output (1280x1024 -> 320x180).
Pixels outside the RGB frame are black. Pixel centres are at integer coordinates (OpenCV's
convention) throughout.

Without a calibration (:func:`uncalibrated_homography`), the beam splitter gives both cameras one
optical axis and, with equal lenses and similar pixel pitch, one horizontal field of view: the
RGB frame is scaled uniformly so that its width spans the event sensor's, centred vertically.
"""

from __future__ import annotations

import math
from typing import cast

import cv2
import numpy as np
import numpy.typing as npt

from enavi_sync.errors import SyncError

_MAX_WARP_SIDE = 32766  # cv2.remap refuses images of SHRT_MAX (32767) pixels or more a side

__all__ = [
    "SUPPORTED_ENCODINGS",
    "RgbWarper",
    "event_box_to_output",
    "event_to_output",
    "image_to_rgb",
    "uncalibrated_homography",
]

_BAYER_CODES = {
    "rggb": cv2.COLOR_BayerRGGB2RGB,
    "bggr": cv2.COLOR_BayerBGGR2RGB,
    "gbrg": cv2.COLOR_BayerGBRG2RGB,
    "grbg": cv2.COLOR_BayerGRBG2RGB,
}
_CHANNELS = {"rgb": 3, "bgr": 3, "rgba": 4, "bgra": 4, "mono": 1}

SUPPORTED_ENCODINGS = tuple(
    [f"{name}{bits}" for name in _CHANNELS for bits in (8, 16)]
    + [f"bayer_{pattern}{bits}" for pattern in _BAYER_CODES for bits in (8, 16)]
)
"""``sensor_msgs/Image`` encodings :func:`image_to_rgb` reads."""


def _split_encoding(encoding: str) -> tuple[str, int]:
    bits = 16 if encoding.endswith("16") else 8 if encoding.endswith("8") else 0
    return encoding[: -2 if bits == 16 else -1], bits


def image_to_rgb(
    data: bytes | bytearray | memoryview | npt.NDArray[np.uint8],
    *,
    width: int,
    height: int,
    encoding: str,
    step: int = 0,
    is_bigendian: bool = False,
) -> npt.NDArray[np.uint8]:
    """Convert one image message's pixel bytes to an (height, width, 3) rgb8 array.

    Args:
        data: the message's ``data``.
        width: ``width`` field.
        height: ``height`` field.
        encoding: ``encoding`` field (one of :data:`SUPPORTED_ENCODINGS`).
        step: ``step`` field, bytes per row (0: packed rows).
        is_bigendian: ``is_bigendian`` field (16-bit encodings).

    Raises:
        SyncError: unknown encoding, or data too short for the stated size.
    """
    name, bits = _split_encoding(encoding.lower())
    pattern = name[len("bayer_") :] if name.startswith("bayer_") else ""
    if bits == 0 or (name not in _CHANNELS and pattern not in _BAYER_CODES):
        msg = f"image encoding {encoding!r} is not supported (supported: {', '.join(SUPPORTED_ENCODINGS)})"
        raise SyncError(msg)
    channels = 1 if pattern else _CHANNELS[name]
    bytes_per_pixel = channels * bits // 8
    row_bytes = width * bytes_per_pixel
    step = step or row_bytes
    raw = np.frombuffer(data, dtype=np.uint8) if not isinstance(data, np.ndarray) else data.reshape(-1)
    if width <= 0 or height <= 0 or step < row_bytes or raw.size < step * (height - 1) + row_bytes:
        msg = (
            f"image of {width}x{height} {encoding} with step {step} needs "
            f"{step * max(height - 1, 0) + row_bytes} bytes, the message has {raw.size}"
        )
        raise SyncError(msg)
    # The rows, read in place (step >= row_bytes: they never overlap, and the check above keeps the
    # last one inside the data). The last row may end right after its pixels, and a step of
    # gigabytes costs nothing: padding the data up to step * height once took 8 GB and 22 s for a
    # 120 kB message.
    rows = np.lib.stride_tricks.as_strided(raw, shape=(height, row_bytes), strides=(step, 1))
    if bits == 16:
        # The high byte of each little- or big-endian sample.
        high = rows.reshape(height, width * channels, 2)[:, :, 0 if is_bigendian else 1]
        pixels = np.ascontiguousarray(high).reshape(height, width, channels)
    else:
        pixels = np.ascontiguousarray(rows).reshape(height, width, channels)
    if pattern:
        demosaiced = cast("npt.NDArray[np.uint8]", cv2.cvtColor(pixels[:, :, 0], _BAYER_CODES[pattern]))
        return demosaiced
    if name == "rgb":
        return pixels
    if name == "bgr":
        return np.ascontiguousarray(pixels[:, :, ::-1])
    if name == "rgba":
        return np.ascontiguousarray(pixels[:, :, :3])
    if name == "bgra":
        return np.ascontiguousarray(pixels[:, :, 2::-1])
    return np.repeat(pixels, 3, axis=2)


def event_to_output(event_size: tuple[int, int], output_size: tuple[int, int]) -> npt.NDArray[np.float64]:
    """The 3x3 map from event-sensor pixel coordinates to output pixel coordinates.

    Output pixel ``u`` gathers the events of sensor columns ``[u * W / w, (u + 1) * W / w)`` (the
    histogram's binning), so its centre sits at sensor coordinate ``(u + 0.5) * W / w - 0.5``.

    Args:
        event_size: (width, height) of the event sensor.
        output_size: (width, height) of the output.
    """
    sx = output_size[0] / event_size[0]
    sy = output_size[1] / event_size[1]
    return np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])


def event_box_to_output(
    bbox_event_px: npt.ArrayLike, event_size: tuple[int, int], output_size: tuple[int, int]
) -> npt.NDArray[np.float64]:
    """A box ``(x0, y0, x1, y1)`` in event-sensor pixels as output pixels (:func:`event_to_output`).

    The corners are pixel centres, mapped as the histogram bins them. This is how the ground truth
    of simulated episodes reaches the output image, offline (``ground_truth/person_bbox_px`` of
    enavi-convert) and online (enavi-policy-node's oracle detector), so the two agree. NaN stays NaN.
    """
    box = np.asarray(bbox_event_px, dtype=np.float64).reshape(4)
    sx = output_size[0] / event_size[0]
    sy = output_size[1] / event_size[1]
    return np.array(
        [
            box[0] * sx + 0.5 * sx - 0.5,
            box[1] * sy + 0.5 * sy - 0.5,
            box[2] * sx + 0.5 * sx - 0.5,
            box[3] * sy + 0.5 * sy - 0.5,
        ]
    )


def uncalibrated_homography(
    rgb_size: tuple[int, int], event_size: tuple[int, int]
) -> npt.NDArray[np.float64]:
    """RGB -> event pixels without a calibration: widths matched, optical axes on each other."""
    scale = event_size[0] / rgb_size[0]
    rgb_centre = ((rgb_size[0] - 1) / 2.0, (rgb_size[1] - 1) / 2.0)
    event_centre = ((event_size[0] - 1) / 2.0, (event_size[1] - 1) / 2.0)
    return np.array(
        [
            [scale, 0.0, event_centre[0] - scale * rgb_centre[0]],
            [0.0, scale, event_centre[1] - scale * rgb_centre[1]],
            [0.0, 0.0, 1.0],
        ]
    )


class RgbWarper:
    """Warp rgb8 frames of one size into the event frame at the output size, with fixed maps.

    Args:
        homography: RGB pixel -> event sensor pixel (3x3).
        rgb_size: (width, height) of the RGB frames.
        event_size: (width, height) of the event sensor.
        output_size: (width, height) of the output.
    """

    def __init__(
        self,
        homography: npt.ArrayLike,
        *,
        rgb_size: tuple[int, int],
        event_size: tuple[int, int],
        output_size: tuple[int, int],
    ) -> None:
        matrix = np.asarray(homography, dtype=np.float64)
        if matrix.shape != (3, 3) or not np.all(np.isfinite(matrix)) or abs(np.linalg.det(matrix)) < 1e-12:
            msg = f"homography must be a finite, invertible 3x3 matrix, got {matrix.tolist()}"
            raise SyncError(msg)
        if max(rgb_size) > _MAX_WARP_SIDE:
            size = f"{rgb_size[0]}x{rgb_size[1]}"
            msg = f"RGB frames of {size}: OpenCV warps at most {_MAX_WARP_SIDE} pixels a side"
            raise SyncError(msg)
        self.rgb_size = rgb_size
        self.output_size = output_size
        self.to_output = event_to_output(event_size, output_size) @ matrix
        """RGB pixels -> output pixels (3x3): the episode file's ``homography`` attribute."""
        # Area pre-shrink by an integer factor, leaving at least 1.5 source pixels per output pixel.
        corners = np.array(
            [
                [0, 0, 1],
                [rgb_size[0] - 1, 0, 1],
                [0, rgb_size[1] - 1, 1],
                [rgb_size[0] - 1, rgb_size[1] - 1, 1],
            ],
            dtype=np.float64,
        ).T
        mapped = self.to_output @ corners
        mapped = mapped[:2] / mapped[2]
        span = max(
            (rgb_size[0] - 1) / max(np.ptp(mapped[0]), 1e-9), (rgb_size[1] - 1) / max(np.ptp(mapped[1]), 1e-9)
        )
        # Never below one pixel a side (a frame one row tall has no y extent to measure).
        self._shrink = max(1, min(math.floor(span / 1.5), *rgb_size))
        shrink_map = np.array(
            [
                [self._shrink, 0.0, 0.5 * self._shrink - 0.5],
                [0.0, self._shrink, 0.5 * self._shrink - 0.5],
                [0.0, 0.0, 1.0],
            ]
        )
        self._shrunk_size = (rgb_size[0] // self._shrink, rgb_size[1] // self._shrink)
        # Output pixel -> shrunk RGB pixel.
        inverse = np.linalg.inv(self.to_output @ shrink_map)
        xs, ys = np.meshgrid(np.arange(output_size[0]), np.arange(output_size[1]))
        points = inverse @ np.stack([xs.ravel(), ys.ravel(), np.ones(xs.size)])
        map_x = (points[0] / points[2]).reshape(output_size[1], output_size[0]).astype(np.float32)
        map_y = (points[1] / points[2]).reshape(output_size[1], output_size[0]).astype(np.float32)
        self._map1, self._map2 = cv2.convertMaps(map_x, map_y, cv2.CV_16SC2)

    def __call__(self, rgb: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
        """Warp one (H, W, 3) uint8 frame of ``rgb_size`` to the output size."""
        if rgb.shape[1::-1] != self.rgb_size:
            made_for = f"{self.rgb_size[0]}x{self.rgb_size[1]}"
            msg = f"RGB frame of {rgb.shape[1]}x{rgb.shape[0]}, the warper was made for {made_for}"
            raise SyncError(msg)
        source: npt.NDArray[np.uint8] = rgb
        if self._shrink > 1:
            cropped = rgb[: self._shrunk_size[1] * self._shrink, : self._shrunk_size[0] * self._shrink]
            source = cast(
                "npt.NDArray[np.uint8]", cv2.resize(cropped, self._shrunk_size, interpolation=cv2.INTER_AREA)
            )
        warped = cv2.remap(
            source, self._map1, self._map2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0
        )
        return cast("npt.NDArray[np.uint8]", warped)
