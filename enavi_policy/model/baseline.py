"""The paper's classical baseline: a person detector, then PID control on the detected box.

Per frame a detector gives the person's box ``(x0, y0, x1, y1)`` in output pixels (or none).
Two errors drive two PID controllers:

- heading: ``e_omega = -(box centre x - W/2) / (W/2)`` (positive when the person is left of the
  image centre, so a positive gain turns left, REP-103), controlling ``omega``;
- distance: ``e_v = h_set - box height / H`` (positive when the person is farther than the set
  point, i.e. looks smaller), controlling ``v``.

``u = kp * e + ki * I + kd * D`` with ``I`` the error integrated over time (clamped to
``integral_limit``, reset while the person is not seen) and ``D`` its finite difference between
consecutive frames with a detection. While no person is seen the command is zero. Outputs are
clamped to 1.25 times the largest |v| and |omega| of the training split (the robot's own limits
are not in the data; the margin keeps a fast test episode from being clipped at the training
split's fastest moment).

"Tuned on the training split": for a fixed ``h_set`` the command is linear in the three gains,
so they are fitted by least absolute deviations (iteratively reweighted least squares) against
the expert's actions over all training frames with a detection; ``h_set`` is chosen on a grid. The
fit minimises the same MAE the evaluation reports.

Detectors: ``hog`` (OpenCV 4's HOG + linear SVM people detector, offline), ``yolo``
(ultralytics YOLOv8n, where its weight file exists; offline without it, a one-line error) and
``oracle`` (the simulator's ground truth, which tests the control part alone). Offline the oracle
reads the episode file's ``ground_truth/person_bbox_px`` and ``person_visible``; online (the
policy node's baseline backend) it reads enavi-sim-node's ``enavi_msgs/PersonTruth`` of the same
frame, paired with the observation by stamp (:class:`TruthBoxes`), and maps the box to output
pixels with the function enavi-convert uses (:func:`enavi_sync.core.rgb.event_box_to_output`), so both
see the same box. It exists in simulation only: an observation without its frame's truth (a
robot has none) gets no action, never an older frame's box, and the policy node stops the robot.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np
import numpy.typing as npt

from enavi_policy.errors import PolicyError
from enavi_sync.core.rgb import event_box_to_output
from enavi_sync.formats import episode_file as ef

__all__ = [
    "DETECTORS",
    "GT_PERSON_BBOX",
    "GT_PERSON_VISIBLE",
    "GT_PERSON_XY",
    "MIN_TUNING_FRAMES",
    "Detector",
    "HogDetector",
    "OracleDetector",
    "PidFeatures",
    "PidGains",
    "TruthBoxes",
    "YoloDetector",
    "detect_episode",
    "make_detector",
    "pid_actions",
    "pid_features",
    "tune_pid",
]

GT_PERSON_BBOX = f"{ef.GROUND_TRUTH}/person_bbox_px"
"""Ground truth: (N, 4) float32 x0, y0, x1, y1 in output pixels, NaN when not visible."""
GT_PERSON_VISIBLE = f"{ef.GROUND_TRUTH}/person_visible"
"""Ground truth: (N,) bool, the person is in view and not occluded."""
GT_PERSON_XY = f"{ef.GROUND_TRUTH}/person_xy_m"
"""Ground truth: (N, 2) person position in the robot base frame, m."""

DETECTORS = ("hog", "yolo", "oracle")

MIN_TUNING_FRAMES = 30
"""Fewest training frames with a detection that the gains are fitted to: each controller has three
gains (and the distance controller a set point chosen on a grid), so a handful of frames would fit
them to noise, e.g. a detector that fired on 3 of 1,680 frames gave an integral gain of 843."""

BoxArray = npt.NDArray[np.float64]


class Detector(Protocol):
    """Finds the person in the frames of an episode."""

    name: str

    def boxes(self, episode: ef.open_episode) -> BoxArray:
        """(N, 4) boxes x0, y0, x1, y1 in output pixels, one per row, NaN where none was found."""
        ...


class OracleDetector:
    """The simulator's ground-truth box (the episode file's ``ground_truth/`` group)."""

    name = "oracle"

    def boxes(self, episode: ef.open_episode) -> BoxArray:
        """Ground-truth boxes; NaN where the person is not visible."""
        if GT_PERSON_BBOX not in episode:
            msg = (
                f"{episode.path}: no {GT_PERSON_BBOX} (the oracle detector needs simulated episodes "
                "with ground truth; use --detector hog or yolo)"
            )
            raise PolicyError(msg)
        boxes = np.asarray(episode[GT_PERSON_BBOX][:], dtype=np.float64)
        if GT_PERSON_VISIBLE in episode:
            visible = np.asarray(episode[GT_PERSON_VISIBLE][:], dtype=bool)
            boxes[~visible] = np.nan
        return boxes


class TruthBoxes:
    """The simulator's person box per frame, by frame stamp: the oracle detector online.

    Filled from enavi-sim-node's ``enavi_msgs/PersonTruth`` messages (by the policy node's
    executor thread) and read by the inference thread, hence the lock. A box is handed out only
    for the exact stamp it was published with, so an observation is never paired with another
    frame's box. The newest ``capacity`` frames are kept.
    """

    def __init__(self, capacity: int = 300) -> None:
        self._lock = threading.Lock()
        self._boxes: collections.OrderedDict[int, tuple[bool, npt.NDArray[np.float64], tuple[int, int]]] = (
            collections.OrderedDict()
        )
        self._capacity = capacity

    def put(
        self, stamp_ns: int, visible: bool, bbox_event_px: npt.ArrayLike, event_size: tuple[int, int]
    ) -> None:
        """One frame's truth: ``bbox_event_px`` (x0, y0, x1, y1) on a sensor of ``event_size`` (w, h)."""
        box = np.asarray(bbox_event_px, dtype=np.float64).reshape(4).copy()
        with self._lock:
            self._boxes[int(stamp_ns)] = (bool(visible), box, (int(event_size[0]), int(event_size[1])))
            self._boxes.move_to_end(int(stamp_ns))
            while len(self._boxes) > self._capacity:
                self._boxes.popitem(last=False)

    def box_at(self, stamp_ns: int, output_size: tuple[int, int]) -> npt.NDArray[np.float64]:
        """The person's box in output pixels (``output_size`` (w, h)) for the frame stamped ``stamp_ns``.

        NaN where the person is not visible.

        Raises:
            PolicyError: no truth was received for that frame.
        """
        with self._lock:
            entry = self._boxes.get(int(stamp_ns))
        if entry is None:
            msg = (
                f"oracle: no ground truth for the observation stamped {stamp_ns * 1e-9:.3f} s (the oracle "
                "detector runs only beside enavi-sim-node, which publishes /enavi_sim/person_truth); "
                "not driving on it"
            )
            raise PolicyError(msg)
        visible, box, event_size = entry
        if not visible or not np.isfinite(box).all():
            return np.full(4, np.nan)
        return event_box_to_output(box, event_size, output_size)


class HogDetector:
    """OpenCV 4's HOG people detector (Dalal-Triggs, 64x128 window); the strongest box per frame.

    Args:
        upscale: images are enlarged by this factor first, since the detector's window is 128
            pixels tall and a person at 180x320 often is not (more where the image would
            otherwise be smaller than one window).
        hit_threshold: SVM score a window must exceed.
        min_weight: a detection weaker than this counts as none.
    """

    name = "hog"

    def __init__(self, *, upscale: float = 2.0, hit_threshold: float = 0.0, min_weight: float = 0.3) -> None:
        if not hasattr(cv2, "HOGDescriptor_getDefaultPeopleDetector"):
            msg = (
                f"OpenCV {cv2.__version__} has no HOG people detector (OpenCV 5 removed it; install opencv<5)"
            )
            raise PolicyError(msg)
        self._hog = cv2.HOGDescriptor()
        self._hog.setSVMDetector(cv2.HOGDescriptor_getDefaultPeopleDetector())
        self.upscale = upscale
        self.hit_threshold = hit_threshold
        self.min_weight = min_weight

    def detect(self, rgb: npt.NDArray[np.uint8]) -> npt.NDArray[np.float64]:
        """The strongest person box in one RGB image, (4,), NaN when none."""
        # The image must hold at least one 64x128 window (OpenCV crashes on smaller ones).
        scale = max(self.upscale, 128 / rgb.shape[0], 64 / rgb.shape[1])
        image: npt.NDArray[Any] = np.ascontiguousarray(rgb)
        if scale != 1.0:
            image = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_LINEAR)
        found, weights = self._hog.detectMultiScale(
            image, hitThreshold=self.hit_threshold, winStride=(8, 8), padding=(8, 8), scale=1.05
        )
        if len(found) == 0:
            return np.full(4, np.nan)
        best = int(np.argmax(np.asarray(weights).reshape(-1)))
        if float(np.asarray(weights).reshape(-1)[best]) < self.min_weight:
            return np.full(4, np.nan)
        x, y, w, h = (float(v) / scale for v in found[best])
        return np.array([x, y, x + w, y + h])

    def boxes(self, episode: ef.open_episode) -> BoxArray:
        """One detection per RGB row."""
        return (
            np.stack([self.detect(rgb) for rgb in episode.rows(ef.RGB)]) if len(episode) else np.zeros((0, 4))
        )


class YoloDetector:
    """ultralytics YOLO (YOLOv8n in the paper), class 0 (person), the most confident box.

    Args:
        weights: the ``.pt`` weight file. It must exist: offline, ultralytics cannot download it.
        confidence: detections below this confidence are ignored.
        device: torch device string for ultralytics (``"cpu"``, ``"0"``, ...).
    """

    name = "yolo"

    def __init__(
        self, weights: Path | str = "yolov8n.pt", *, confidence: float = 0.25, device: str = "cpu"
    ) -> None:
        path = Path(weights)
        try:
            import ultralytics  # noqa: PLC0415 - optional dependency (the 'baseline' extra)
        except ImportError as error:
            msg = "the yolo detector needs ultralytics (pip install 'enavi[baseline]'); or use --detector hog"
            raise PolicyError(msg) from error
        if not path.is_file():
            msg = (
                f"yolo: weight file {path} not found, and it cannot be downloaded offline; pass "
                "--yolo-weights PATH to an existing file, or use --detector hog|oracle"
            )
            raise PolicyError(msg)
        self._model: Any = ultralytics.YOLO(str(path))
        self.confidence = confidence
        self.device = device

    def detect(self, rgb: npt.NDArray[np.uint8]) -> npt.NDArray[np.float64]:
        """The most confident person box in one RGB image, (4,), NaN when none."""
        bgr = np.ascontiguousarray(rgb[..., ::-1])  # ultralytics takes numpy images as BGR
        result = self._model.predict(
            bgr, classes=[0], conf=self.confidence, verbose=False, device=self.device
        )[0]
        if result.boxes is None or len(result.boxes) == 0:
            return np.full(4, np.nan)
        confidences = result.boxes.conf.cpu().numpy()
        return np.asarray(result.boxes.xyxy.cpu().numpy()[int(np.argmax(confidences))], dtype=np.float64)

    def boxes(self, episode: ef.open_episode) -> BoxArray:
        """One detection per RGB row."""
        return (
            np.stack([self.detect(rgb) for rgb in episode.rows(ef.RGB)]) if len(episode) else np.zeros((0, 4))
        )


def make_detector(name: str, *, yolo_weights: Path | str = "yolov8n.pt", device: str = "cpu") -> Detector:
    """The detector called ``name`` (``hog``, ``yolo`` or ``oracle``)."""
    if name == "oracle":
        return OracleDetector()
    if name == "hog":
        return HogDetector()
    if name == "yolo":
        return YoloDetector(yolo_weights, device=device)
    msg = f"unknown detector {name!r}; choose from {', '.join(DETECTORS)}"
    raise PolicyError(msg)


def detect_episode(
    detector: Detector, path: Path | str
) -> tuple[BoxArray, npt.NDArray[np.float64], int, int]:
    """Run ``detector`` over an episode file.

    Returns:
        ``(boxes (N, 4), t_s (N,), width, height)``: boxes NaN where none, frame times in seconds
        from the first frame.
    """
    with ef.open_episode(path) as episode:
        boxes = detector.boxes(episode)
        t_ns = np.asarray(episode[ef.T_HOST_NS][:], dtype=np.int64)
        width, height = episode.header.width, episode.header.height
    t_s = (t_ns - t_ns[0]).astype(np.float64) * 1e-9 if len(t_ns) else np.zeros(0)
    return boxes, t_s, width, height


@dataclasses.dataclass(frozen=True)
class PidFeatures:
    """The per-frame inputs of the two controllers, before their gains.

    Attributes:
        visible: (N,) a box was found.
        heading_error: (N,) ``e_omega``, 0 where not visible.
        box_height: (N,) box height / image height, NaN where not visible.
        t_s: (N,) frame times, seconds.
    """

    visible: npt.NDArray[np.bool_]
    heading_error: npt.NDArray[np.float64]
    box_height: npt.NDArray[np.float64]
    t_s: npt.NDArray[np.float64]


@dataclasses.dataclass(frozen=True)
class PidGains:
    """Gains of the two PID controllers and the distance set point (module docstring)."""

    kp_omega: float
    ki_omega: float
    kd_omega: float
    kp_v: float
    ki_v: float
    kd_v: float
    height_setpoint: float
    integral_limit: float
    v_max_mps: float
    omega_max_rps: float


def pid_features(boxes: BoxArray, t_s: npt.NDArray[np.float64], width: int, height: int) -> PidFeatures:
    """Turn detected boxes into controller inputs."""
    boxes = np.asarray(boxes, dtype=np.float64)
    visible: npt.NDArray[np.bool_] = np.asarray(np.isfinite(boxes).all(axis=1))
    centre = (boxes[:, 0] + boxes[:, 2]) / 2
    heading = np.where(visible, -(centre - width / 2) / (width / 2), 0.0)
    box_height = np.where(visible, (boxes[:, 3] - boxes[:, 1]) / height, np.nan)
    return PidFeatures(
        visible=visible, heading_error=heading, box_height=box_height, t_s=np.asarray(t_s, float)
    )


def _pid_terms(
    error: npt.NDArray[np.float64], features: PidFeatures, integral_limit: float
) -> npt.NDArray[np.float64]:
    """(N, 3) columns e, I, D of one controller (zeros where not visible)."""
    n = len(error)
    terms = np.zeros((n, 3))
    integral = 0.0
    previous: float | None = None
    for i in range(n):
        if not features.visible[i]:
            integral, previous = 0.0, None
            continue
        dt = features.t_s[i] - features.t_s[i - 1] if i > 0 else 1 / 30
        dt = dt if dt > 0 else 1 / 30
        integral = float(np.clip(integral + error[i] * dt, -integral_limit, integral_limit))
        derivative = (error[i] - previous) / dt if previous is not None else 0.0
        terms[i] = (error[i], integral, derivative)
        previous = float(error[i])
    return terms


def pid_actions(features: PidFeatures, gains: PidGains) -> npt.NDArray[np.float32]:
    """The baseline's ``[v, omega]`` per frame, (N, 2) float32; zero where no person is seen."""
    omega_terms = _pid_terms(features.heading_error, features, gains.integral_limit)
    distance_error = np.where(features.visible, gains.height_setpoint - features.box_height, 0.0)
    v_terms = _pid_terms(distance_error, features, gains.integral_limit)
    omega = omega_terms @ np.array([gains.kp_omega, gains.ki_omega, gains.kd_omega])
    v = v_terms @ np.array([gains.kp_v, gains.ki_v, gains.kd_v])
    action = np.stack(
        [
            np.clip(v, -gains.v_max_mps, gains.v_max_mps),
            np.clip(omega, -gains.omega_max_rps, gains.omega_max_rps),
        ],
        axis=1,
    )
    action[~features.visible] = 0.0
    return action.astype(np.float32)


def _l1_fit(
    terms: npt.NDArray[np.float64], target: npt.NDArray[np.float64], iterations: int = 30
) -> npt.NDArray[np.float64]:
    """Least absolute deviations by iteratively reweighted least squares (no intercept)."""
    scale = np.maximum(np.abs(terms).max(axis=0), 1e-9)  # condition the columns
    x = terms / scale
    weights = np.ones(len(target))
    coefficients = np.zeros(terms.shape[1])
    for _ in range(iterations):
        sqrt_w = np.sqrt(weights)[:, None]
        coefficients, *_ = np.linalg.lstsq(x * sqrt_w, target * sqrt_w[:, 0], rcond=None)
        residual = np.abs(target - x @ coefficients)
        weights = 1.0 / np.maximum(residual, 1e-4)
    return coefficients / scale  # type: ignore[no-any-return]


def tune_pid(
    episodes: Sequence[tuple[PidFeatures, npt.NDArray[np.float32]]],
    *,
    integral_limit: float = 1.0,
    setpoints: npt.NDArray[np.float64] | None = None,
    limit_margin: float = 1.25,
) -> PidGains:
    """Fit the gains and the distance set point to the expert's actions (module docstring).

    Args:
        episodes: per training episode, its features and the expert's actions (N, 2) (NaN rows
            are ignored).
        integral_limit: clamp of the integrators, error-seconds.
        setpoints: candidate box-height set points (default 0.02 .. 1.00 in steps of 0.02).
        limit_margin: the output limits are the training split's largest |v| and |omega| times this.
    """
    if not episodes:
        msg = "no training episodes to tune the PID gains on"
        raise PolicyError(msg)
    expert = np.concatenate([a for _, a in episodes]).astype(np.float64)
    known = np.isfinite(expert).all(axis=1)
    visible = np.concatenate([f.visible for f, _ in episodes]) & known
    if visible.sum() < MIN_TUNING_FRAMES:
        found = int(visible.sum())
        msg = (
            f"only {found} training frames with a detected person and a known action "
            f"(at least {MIN_TUNING_FRAMES} are needed): cannot tune PID"
        )
        raise PolicyError(msg)
    v_max = float(np.abs(expert[known, 0]).max()) * limit_margin
    omega_max = float(np.abs(expert[known, 1]).max()) * limit_margin
    omega_terms = np.concatenate([_pid_terms(f.heading_error, f, integral_limit) for f, _ in episodes])
    k_omega = _l1_fit(omega_terms[visible], expert[visible, 1])
    best: tuple[float, float, npt.NDArray[np.float64]] = (math.inf, 0.0, np.zeros(3))
    for setpoint in np.arange(0.02, 1.0001, 0.02) if setpoints is None else setpoints:
        v_terms = np.concatenate(
            [
                _pid_terms(np.where(f.visible, setpoint - f.box_height, 0.0), f, integral_limit)
                for f, _ in episodes
            ]
        )
        k_v = _l1_fit(v_terms[visible], expert[visible, 0])
        mae = float(np.abs(np.clip(v_terms[visible] @ k_v, -v_max, v_max) - expert[visible, 0]).mean())
        if mae < best[0]:
            best = (mae, float(setpoint), k_v)
    _, setpoint, k_v = best
    return PidGains(
        kp_omega=float(k_omega[0]),
        ki_omega=float(k_omega[1]),
        kd_omega=float(k_omega[2]),
        kp_v=float(k_v[0]),
        ki_v=float(k_v[1]),
        kd_v=float(k_v[2]),
        height_setpoint=setpoint,
        integral_limit=integral_limit,
        v_max_mps=v_max,
        omega_max_rps=omega_max,
    )


class OnlinePid:
    """:func:`pid_actions` one frame at a time, for a robot that sees frames as they come.

    Fed the frames of an episode in order, it returns exactly what :func:`pid_actions` returns for
    them (the same integrators, resets and finite differences), so the baseline drives as it is
    scored. The first frame's time step is 1/30 s, as there.
    """

    def __init__(self, gains: PidGains) -> None:
        self.gains = gains
        self._previous_t_s: float | None = None
        self._integral = [0.0, 0.0]  # omega, v
        self._previous_error: list[float | None] = [None, None]

    def step(
        self, box: npt.NDArray[np.float64], t_s: float, width: int, height: int
    ) -> npt.NDArray[np.float32]:
        """The action ``[v, omega]`` (float32) for one frame's box (NaN: nobody seen) at time ``t_s``."""
        features = pid_features(np.asarray(box, np.float64).reshape(1, 4), np.array([t_s]), width, height)
        dt = t_s - self._previous_t_s if self._previous_t_s is not None else 1 / 30
        dt = dt if dt > 0 else 1 / 30
        self._previous_t_s = t_s
        if not features.visible[0]:
            self._integral = [0.0, 0.0]
            self._previous_error = [None, None]
            return np.zeros(2, np.float32)
        gains = self.gains
        errors = (float(features.heading_error[0]), gains.height_setpoint - float(features.box_height[0]))
        outputs = []
        for axis, (error, (kp, ki, kd)) in enumerate(
            zip(
                errors,
                ((gains.kp_omega, gains.ki_omega, gains.kd_omega), (gains.kp_v, gains.ki_v, gains.kd_v)),
                strict=True,
            )
        ):
            self._integral[axis] = float(
                np.clip(self._integral[axis] + error * dt, -gains.integral_limit, gains.integral_limit)
            )
            previous = self._previous_error[axis]
            derivative = (error - previous) / dt if previous is not None else 0.0
            self._previous_error[axis] = error
            outputs.append(np.array([error, self._integral[axis], derivative]) @ np.array([kp, ki, kd]))
        omega, v = outputs
        return np.array(
            [
                np.clip(v, -gains.v_max_mps, gains.v_max_mps),
                np.clip(omega, -gains.omega_max_rps, gains.omega_max_rps),
            ],
            dtype=np.float32,
        )


def load_gains(path: Path | str) -> PidGains:
    """The baseline's gains from an ``enavi-eval`` report (folder or its ``report.json``) or a JSON file.

    A plain JSON file holds the :class:`PidGains` fields as one object.

    Raises:
        PolicyError: the file is missing, not JSON, or holds no complete set of gains.
    """
    import json  # noqa: PLC0415 - only the loaders need it

    path = Path(path)
    file = path / "report.json" if path.is_dir() else path
    try:
        document = json.loads(file.read_text(encoding="utf-8"))
    except OSError as error:
        msg = f"baseline gains {file}: cannot read it ({error.strerror or error})"
        raise PolicyError(msg) from error
    except json.JSONDecodeError as error:
        msg = f"baseline gains {file}: not JSON ({error})"
        raise PolicyError(msg) from error
    candidates: list[Any] = [document]
    if isinstance(document, dict):
        candidates += [m.get("gains") for m in document.get("methods", []) if isinstance(m, dict)]
    names = [field.name for field in dataclasses.fields(PidGains)]
    for candidate in candidates:
        if isinstance(candidate, dict) and all(name in candidate for name in names):
            try:
                return PidGains(**{name: float(candidate[name]) for name in names})
            except (TypeError, ValueError) as error:
                msg = f"baseline gains {file}: a gain is not a number ({error})"
                raise PolicyError(msg) from error
    msg = (
        f"baseline gains {file}: no detector+PID gains in it (expected an enavi-eval report with a baseline)"
    )
    raise PolicyError(msg)


class BaselineRunner:
    """The detector+PID baseline as a model the policy node can run (its ``baseline`` backend).

    ``predict_at(rgb, events, stamp_ns)`` finds the person in the observation (the detector on its
    RGB image; the oracle: the simulator's box for the frame with that stamp, from :attr:`truth`)
    and steps :class:`OnlinePid` at the observation's stamp. It keeps state between observations,
    so one runner serves one stream.

    Args:
        gains_path: an ``enavi-eval`` report (folder or ``report.json``) or a gains JSON file.
        detector: ``hog``, ``yolo`` or ``oracle`` (simulation only: the policy node feeds
            :attr:`truth` from enavi-sim-node's ``/enavi_sim/person_truth``; without it every
            observation is refused, and the robot stays stopped).
        yolo_weights: the YOLO weight file (detector ``yolo``).
    """

    modality = "rgb"
    input_hw: tuple[int, int] | None = None
    BOXES_KEPT = 120_000
    """Most ``(stamp_ns, box)`` pairs :attr:`boxes_seen` keeps (over an hour at 30 Hz)."""

    def __init__(
        self, gains_path: Path | str, *, detector: str = "hog", yolo_weights: Path | str = "yolov8n.pt"
    ) -> None:
        self.gains = load_gains(gains_path)
        self.detector_name = detector
        self.truth: TruthBoxes | None = None
        """The oracle's boxes by frame stamp (detector ``oracle``; None otherwise)."""
        self.detector: HogDetector | YoloDetector | None = None
        if detector == "oracle":
            self.truth = TruthBoxes()
        else:
            made = make_detector(detector, yolo_weights=yolo_weights)
            assert isinstance(made, HogDetector | YoloDetector)
            self.detector = made
        self.pid = OnlinePid(self.gains)
        self.boxes_seen: collections.deque[tuple[int, npt.NDArray[np.float64]]] = collections.deque(
            maxlen=self.BOXES_KEPT
        )
        """``(stamp_ns, box in output pixels)`` per observation answered (NaN: nobody found)."""
        self._first_stamp_ns: int | None = None
        self._last_stamp_ns: int | None = None
        self.description = f"{Path(gains_path).name} (baseline, {detector} + PID)"

    def predict_at(
        self, rgb: npt.NDArray[np.uint8] | None, events: npt.NDArray[np.uint16] | None, stamp_ns: int
    ) -> npt.NDArray[np.float32]:
        """The action for the observation stamped ``stamp_ns`` (ns).

        Raises:
            PolicyError: no RGB image, or (oracle) no ground truth for this frame.
        """
        if rgb is None:
            msg = "the baseline needs the observation's RGB image"
            raise PolicyError(msg)
        width, height = int(rgb.shape[1]), int(rgb.shape[0])
        if self.truth is not None:
            box = self.truth.box_at(stamp_ns, (width, height))
        else:
            assert self.detector is not None
            box = self.detector.detect(rgb)
        if self._first_stamp_ns is None:
            self._first_stamp_ns = stamp_ns
        self._last_stamp_ns = stamp_ns
        self.boxes_seen.append((int(stamp_ns), box))
        t_s = (stamp_ns - self._first_stamp_ns) * 1e-9
        return self.pid.step(box, t_s, width, height)

    def predict(
        self, rgb: npt.NDArray[np.uint8] | None, events: npt.NDArray[np.uint16] | None
    ) -> npt.NDArray[np.float32]:
        """The action for an observation without a stamp: one nominal frame (1/30 s) after the last."""
        stamp_ns = 0 if self._last_stamp_ns is None else self._last_stamp_ns + 33_333_333
        return self.predict_at(rgb, events, stamp_ns)
