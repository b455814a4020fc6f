"""The camera rig behind the beam splitter: intrinsics of both cameras and their homography.

Both cameras look through one cube beam splitter, so they share an optical centre and differ only
in intrinsics (sensor size, resolution, principal point) and a small rotation (mounting
tolerance). For cameras with one optical centre the map between their images is a homography,
exactly, for every scene depth:

    p_event ~ K_event R^T K_rgb^-1 p_rgb

with ``R`` the rotation from the event camera's frame to the RGB camera's. ``R`` and the
intrinsics are never the identity, so calibration matters (``enavi-calibrate`` estimates this
matrix from blinking-checkerboard episodes; the truth goes into the ground-truth sidecar).

The event camera is the ideal camera of :mod:`enavi_sim.render` (horizontal axis, no roll) with its
principal point below the image centre (the sensor sees more above the horizon than below, as a
camera on a low robot tilted up would; here a lens shift, which keeps vertical lines vertical).
The RGB camera is rendered as an ideal camera on a slightly larger canvas and warped into its own
rotated image with ``K_rgb R K_canvas^-1``. Pixel centres are at integer coordinates (OpenCV).
Image frame: x right, y down, z forward.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import numpy.typing as npt

__all__ = ["CameraRig", "Intrinsics", "make_rig", "rotation_matrix"]

FloatArray = npt.NDArray[np.float64]


@dataclasses.dataclass(frozen=True)
class Intrinsics:
    """A pinhole camera's intrinsics (OpenCV convention, pixel centres at integers).

    Attributes:
        width: image width, pixels.
        height: image height, pixels.
        fx: focal length, pixels (x).
        fy: focal length, pixels (y).
        cx: principal point x.
        cy: principal point y.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @property
    def matrix(self) -> FloatArray:
        """The 3x3 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


def rotation_matrix(roll_rad: float, pitch_rad: float, yaw_rad: float) -> FloatArray:
    """Rotation in the image frame: roll about z (optical axis), pitch about x, yaw about y."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    roll = np.array([[cr, -sr, 0.0], [sr, cr, 0.0], [0.0, 0.0, 1.0]])
    pitch = np.array([[1.0, 0.0, 0.0], [0.0, cp, -sp], [0.0, sp, cp]])
    yaw = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
    return roll @ pitch @ yaw


@dataclasses.dataclass(frozen=True)
class CameraRig:
    """Both cameras and how to render and relate them.

    Attributes:
        event: the event sensor's intrinsics (rendered directly).
        rgb: the RGB camera's intrinsics (published in ``/camera_info``).
        rotation: ``R``, event-camera frame to RGB-camera frame.
        canvas: the ideal camera the RGB image is rendered in before warping.
        canvas_to_rgb: 3x3 homography canvas pixels -> RGB pixels (for ``cv2.warpPerspective``).
        homography_rgb_to_event: the true 3x3 homography RGB pixels -> event pixels.
    """

    event: Intrinsics
    rgb: Intrinsics
    rotation: FloatArray
    canvas: Intrinsics
    canvas_to_rgb: FloatArray
    homography_rgb_to_event: FloatArray

    def project_event(self, forward_m: FloatArray, left_m: FloatArray, up_m: FloatArray) -> FloatArray:
        """Event-sensor pixel (N, 2) of points given in the camera's forward/left/up frame."""
        forward = np.maximum(np.asarray(forward_m, dtype=np.float64), 1e-6)
        u = self.event.cx - self.event.fx * np.asarray(left_m) / forward
        v = self.event.cy - self.event.fy * np.asarray(up_m) / forward
        return np.stack([u, v], axis=-1)


def make_rig(
    *,
    event_width: int,
    event_height: int,
    event_hfov_deg: float,
    event_cy_fraction: float,
    rgb_width: int,
    rgb_height: int,
    rgb_hfov_deg: float,
    rgb_rotation_deg: tuple[float, float, float],
    rgb_principal_offset_px: tuple[float, float],
) -> CameraRig:
    """Build the rig from sizes, fields of view and the RGB camera's mounting error.

    Args:
        event_width: event sensor width, pixels.
        event_height: event sensor height, pixels.
        event_hfov_deg: event camera horizontal field of view.
        event_cy_fraction: principal point row as a fraction of the height (0.5 centred; more
            shows more above the horizon).
        rgb_width: RGB image width, pixels.
        rgb_height: RGB image height, pixels.
        rgb_hfov_deg: RGB camera horizontal field of view (a little wider than the event
            camera's, so that the RGB frame covers the event frame after warping).
        rgb_rotation_deg: (roll, pitch, yaw) of the RGB camera relative to the event camera.
        rgb_principal_offset_px: (x, y) offset of the RGB principal point from its image centre.
    """
    fx_e = (event_width / 2.0) / math.tan(math.radians(event_hfov_deg) / 2.0)
    event = Intrinsics(
        event_width, event_height, fx_e, fx_e, (event_width - 1) / 2.0, event_cy_fraction * (event_height - 1)
    )
    fx_r = (rgb_width / 2.0) / math.tan(math.radians(rgb_hfov_deg) / 2.0)
    rgb = Intrinsics(
        rgb_width,
        rgb_height,
        fx_r,
        fx_r,
        (rgb_width - 1) / 2.0 + rgb_principal_offset_px[0],
        (rgb_height - 1) / 2.0 + rgb_principal_offset_px[1],
    )
    rotation = rotation_matrix(*(math.radians(a) for a in rgb_rotation_deg))
    # the canvas: an ideal camera with the RGB focal length whose image holds every RGB pixel
    corners = np.array(
        [[0, 0, 1], [rgb_width - 1, 0, 1], [0, rgb_height - 1, 1], [rgb_width - 1, rgb_height - 1, 1]], float
    )
    directions = (rotation.T @ np.linalg.inv(rgb.matrix) @ corners.T).T
    plane = directions[:, :2] / directions[:, 2:3] * fx_r
    margin = 2.0
    x0, y0 = plane.min(axis=0) - margin
    x1, y1 = plane.max(axis=0) + margin
    canvas = Intrinsics(int(math.ceil(x1 - x0)) + 1, int(math.ceil(y1 - y0)) + 1, fx_r, fx_r, -x0, -y0)
    canvas_to_rgb = rgb.matrix @ rotation @ np.linalg.inv(canvas.matrix)
    homography = event.matrix @ rotation.T @ np.linalg.inv(rgb.matrix)
    homography /= homography[2, 2]
    return CameraRig(
        event=event,
        rgb=rgb,
        rotation=rotation,
        canvas=canvas,
        canvas_to_rgb=canvas_to_rgb,
        homography_rgb_to_event=homography,
    )
