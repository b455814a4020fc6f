"""RGB conversion and warping: encodings, Bayer patterns, the homography into the output frame."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from enavi_sync.core.rgb import RgbWarper, event_to_output, image_to_rgb, uncalibrated_homography
from enavi_sync.errors import SyncError


def _smooth_image(height: int = 64, width: int = 96) -> np.ndarray:
    ys, xs = np.mgrid[0:height, 0:width]
    red = 40 + 3 * xs
    green = 60 + 2 * ys
    blue = 200 - xs - ys
    return np.clip(np.stack([red, green, blue], axis=2), 0, 255).astype(np.uint8)


def _mosaic(rgb: np.ndarray, pattern: str) -> np.ndarray:
    channel = {"r": 0, "g": 1, "b": 2}
    raw = np.empty(rgb.shape[:2], dtype=np.uint8)
    for index, name in enumerate(pattern):
        dy, dx = divmod(index, 2)
        raw[dy::2, dx::2] = rgb[dy::2, dx::2, channel[name]]
    return raw


@pytest.mark.parametrize("pattern", ["rggb", "bggr", "gbrg", "grbg"])
def test_bayer_patterns_demosaic_to_the_right_colours(pattern: str) -> None:
    rgb = _smooth_image()
    raw = _mosaic(rgb, pattern)
    out = image_to_rgb(raw.tobytes(), width=96, height=64, encoding=f"bayer_{pattern}8")
    inner = (slice(4, -4), slice(4, -4))
    error = np.abs(out[inner].astype(int) - rgb[inner].astype(int))
    assert error.max() <= 4, f"{pattern}: worst channel error {error.max()}"


def test_byte_encodings_padding_and_16_bit() -> None:
    rgb = _smooth_image(8, 10)
    step = 10 * 3 + 6  # padded rows
    padded = np.zeros((8, step), np.uint8)
    padded[:, :30] = rgb.reshape(8, 30)
    np.testing.assert_array_equal(
        image_to_rgb(padded.tobytes(), width=10, height=8, encoding="rgb8", step=step), rgb
    )
    bgr = np.ascontiguousarray(rgb[:, :, ::-1])
    np.testing.assert_array_equal(image_to_rgb(bgr.tobytes(), width=10, height=8, encoding="bgr8"), rgb)
    mono = rgb[:, :, 1].copy()
    np.testing.assert_array_equal(
        image_to_rgb(mono.tobytes(), width=10, height=8, encoding="mono8")[:, :, 2], mono
    )
    wide = rgb.astype(np.uint16) * 256 + 17
    np.testing.assert_array_equal(
        image_to_rgb(wide.astype("<u2").tobytes(), width=10, height=8, encoding="rgb16"), rgb
    )
    np.testing.assert_array_equal(
        image_to_rgb(wide.astype(">u2").tobytes(), width=10, height=8, encoding="rgb16", is_bigendian=True),
        rgb,
    )


def test_bad_images_are_refused_with_a_reason() -> None:
    with pytest.raises(SyncError, match="encoding 'yuv422' is not supported"):
        image_to_rgb(b"\0" * 100, width=5, height=5, encoding="yuv422")
    with pytest.raises(SyncError, match="needs 75 bytes, the message has 74"):
        image_to_rgb(b"\0" * 74, width=5, height=5, encoding="rgb8")


def test_a_huge_step_costs_nothing_and_the_last_row_needs_no_padding() -> None:
    """A 120 kB message with step 2**32 - 1 once made the converter allocate 8 GB (hostile input)."""
    import tracemalloc

    data = np.arange(120_000, dtype=np.int64).astype(np.uint8)
    tracemalloc.start()
    try:
        out = image_to_rgb(data, width=1, height=1, encoding="rgb8", step=2**32 - 1)
        peak_bytes = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert out.tolist() == [[[0, 1, 2]]] and peak_bytes < 1_000_000
    # Two padded rows and a last row that ends with its pixels: 13 + 13 + 12 bytes.
    rows = image_to_rgb(data[:38], width=4, height=3, encoding="rgb8", step=13)
    assert rows[:, :, 0].tolist() == [[0, 3, 6, 9], [13, 16, 19, 22], [26, 29, 32, 35]]


@pytest.mark.parametrize("size", [(1, 1), (2, 1), (32766, 1), (1, 32766), (40, 3)])
def test_frames_of_any_shape_opencv_takes_are_warped(size: tuple[int, int]) -> None:
    """One row or one column tall: the area pre-shrink once shrank them to nothing (an OpenCV error)."""
    warper = RgbWarper(
        uncalibrated_homography(size, (64, 48)), rgb_size=size, event_size=(64, 48), output_size=(32, 24)
    )
    assert warper(np.full((size[1], size[0], 3), 7, np.uint8)).shape == (24, 32, 3)


def test_frames_too_large_for_opencv_are_refused_with_a_reason() -> None:
    with pytest.raises(SyncError, match="RGB frames of 40000x1: OpenCV warps at most 32766 pixels a side"):
        RgbWarper(np.eye(3), rgb_size=(40000, 1), event_size=(64, 48), output_size=(32, 24))


def test_warp_puts_rgb_points_where_the_homography_says() -> None:
    rgb_size, event_size, output_size = (640, 512), (640, 360), (320, 180)
    homography = np.array([[0.97, 0.02, 12.0], [-0.015, 0.96, -60.0], [1e-6, 0.0, 1.0]])
    warper = RgbWarper(homography, rgb_size=rgb_size, event_size=event_size, output_size=output_size)
    frame = np.zeros((512, 640, 3), np.uint8)
    points = [(200.0, 150.0), (420.0, 300.0), (320.0, 250.0)]
    for x, y in points:
        cv2.circle(frame, (round(x * 16), round(y * 16)), 6 * 16, (255, 255, 255), -1, cv2.LINE_AA, shift=4)
    out = warper(frame)[:, :, 0].astype(np.float64)
    expected = warper.to_output @ np.array([[x, y, 1.0] for x, y in points]).T
    expected = (expected[:2] / expected[2]).T
    for ex, ey in expected:
        x0, y0 = round(ex), round(ey)
        patch = out[y0 - 6 : y0 + 7, x0 - 6 : x0 + 7]
        ys, xs = np.mgrid[y0 - 6 : y0 + 7, x0 - 6 : x0 + 7]
        centroid = ((patch * xs).sum() / patch.sum(), (patch * ys).sum() / patch.sum())
        assert abs(centroid[0] - ex) < 0.15 and abs(centroid[1] - ey) < 0.15


def test_uncalibrated_keeps_the_optical_axis_and_the_width() -> None:
    homography = uncalibrated_homography((1280, 1024), (1280, 720))
    centre = homography @ np.array([639.5, 511.5, 1.0])
    np.testing.assert_allclose(centre[:2], [639.5, 359.5])
    np.testing.assert_allclose((homography @ [1279, 0, 1])[0] - (homography @ [0, 0, 1])[0], 1279)
    scale = event_to_output((1280, 720), (320, 180))
    # Sensor pixels 0..3 form output pixel 0: their centre 1.5 maps to 0.
    np.testing.assert_allclose((scale @ [1.5, 1.5, 1.0])[:2], [0.0, 0.0])
