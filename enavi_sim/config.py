"""What a simulated episode is made of: the world's knobs, the episode specs and the presets.

:class:`WorldConfig` holds every knob of the world (sensor sizes, optics, light levels, pixel
models, robot, expert, clocks); it is written in full into each episode's metadata sidecar
(``parameters``). :class:`EpisodeSpec` names one episode: map, path, subject, light, duration,
seed, faults. :func:`preset` gives the ``smoke``, ``demo`` and ``study`` sets.

Every dataclass checks itself in ``__post_init__`` and raises :class:`SimError` naming the field
and its value, so a bad command line ends in one line before any work is done.
"""

from __future__ import annotations

import dataclasses
import itertools
import zlib
from collections.abc import Sequence
from typing import Any

from enavi_sim.errors import SimError
from enavi_sim.event_camera import EventCameraParams
from enavi_sim.maps import MAP_NAMES, PATH_NAMES
from enavi_sim.person import SUBJECTS
from enavi_sim.rgb_camera import RgbCameraParams

__all__ = [
    "LIGHTINGS",
    "MAX_EVENT_SIZE",
    "MAX_RGB_SIZE",
    "PRESETS",
    "STARTS",
    "ClockParams",
    "EpisodeSpec",
    "ExpertParams",
    "FaultSpec",
    "RobotParams",
    "SimError",
    "WorldConfig",
    "episode_name",
    "preset",
]

LIGHTINGS = ("normal", "low")
"""Light conditions: ``normal`` (a lit room) and ``low`` (lights off, a little light from outside)."""
MAX_EVENT_SIZE = (1280, 720)
"""The IMX636's full resolution: the largest event sensor the world simulates."""
MIN_EVENT_SIZE = (64, 36)
MAX_RGB_SIZE = (1280, 1024)
"""The Blackfly S (Python1300) full resolution."""
MIN_RGB_SIZE = (64, 48)
PRESETS = ("smoke", "demo", "study")
STARTS_ORIGIN = "origin"
STARTS_SPREAD = "spread"
STARTS = (STARTS_ORIGIN, STARTS_SPREAD)
"""Where a preset's person episodes start on their paths (:func:`preset`)."""
_GOLDEN_FRACTION = (5**0.5 - 1) / 2


def _check_range(owner: str, name: str, value: float, low: float, high: float) -> None:
    if not low <= value <= high:
        msg = f"{owner} {name} must be in [{low}, {high}], got {value}"
        raise SimError(msg)


@dataclasses.dataclass(frozen=True)
class RobotParams:
    """The Kobuki base and where the cameras sit on it.

    Attributes:
        max_linear_mps: speed limit.
        max_angular_rps: turn-rate limit.
        accel_linear_mps2: acceleration limit (the base's velocity smoother).
        accel_angular_rps2: angular acceleration limit.
        motor_time_constant_s: first-order lag of the wheels behind the smoothed command.
        cmd_timeout_s: the base stops when no command came for this long.
        command_latency_s: delay from a published command to the base acting on it.
        radius_m: the base's footprint radius (collisions).
        wheel_radius_m: wheel radius.
        wheel_base_m: distance between the wheels.
        ticks_per_rev: encoder ticks per wheel revolution.
        wheel_slip_sigma: relative wheel-travel noise (slip) per odometry interval.
        odom_rate_hz: odometry publication rate.
        camera_forward_m: camera optical centre ahead of the base centre.
        camera_height_m: camera optical centre above the floor.
    """

    max_linear_mps: float = 0.7
    max_angular_rps: float = 2.0
    accel_linear_mps2: float = 0.8
    accel_angular_rps2: float = 3.0
    motor_time_constant_s: float = 0.08
    cmd_timeout_s: float = 0.6
    command_latency_s: float = 0.004
    radius_m: float = 0.177
    wheel_radius_m: float = 0.035
    wheel_base_m: float = 0.230
    ticks_per_rev: float = 2578.33
    wheel_slip_sigma: float = 0.03
    odom_rate_hz: float = 50.0
    camera_forward_m: float = 0.08
    camera_height_m: float = 0.55

    def __post_init__(self) -> None:
        """Refuse impossible values."""
        for name in (
            "max_linear_mps",
            "max_angular_rps",
            "accel_linear_mps2",
            "accel_angular_rps2",
            "motor_time_constant_s",
            "cmd_timeout_s",
            "radius_m",
            "wheel_radius_m",
            "wheel_base_m",
            "ticks_per_rev",
            "camera_height_m",
        ):
            if not getattr(self, name) > 0:
                msg = f"robot {name} must be positive, got {getattr(self, name)}"
                raise SimError(msg)
        _check_range("robot", "odom_rate_hz", self.odom_rate_hz, 1.0, 500.0)
        _check_range("robot", "wheel_slip_sigma", self.wheel_slip_sigma, 0.0, 0.5)
        _check_range("robot", "command_latency_s", self.command_latency_s, 0.0, 0.5)


@dataclasses.dataclass(frozen=True)
class ExpertParams:
    """The simulated teleoperator (a person with a joystick watching the RGB feed).

    Attributes:
        target_distance_m: the distance the operator keeps to the person.
        reaction_delay_s: perception-to-stick delay.
        gain_linear_per_m: forward speed per metre of distance error, m/s per m.
        gain_opening: forward speed per m/s at which the gap to the person opens.
        gain_angular_per_rad: turn rate per radian of bearing, rad/s per rad.
        stick_time_constant_s: how fast the hand moves the stick.
        jitter: standard deviation of the hand's tremor on each axis (stick units).
        deadzone: the joystick driver's dead zone (stick units).
        perception_noise_rad: bearing misjudgement (slowly varying), rad.
        perception_noise_fraction: relative distance misjudgement (slowly varying).
        search_rate_rps: turn rate while the person is out of view (towards where they left).
        scale_linear_mps: teleop scale: full stick forward = this speed.
        scale_angular_rps: teleop scale: full stick sideways = this turn rate.
        joy_rate_hz: /joy (and /commands/velocity) rate.
        axis_linear: index of the forward/back stick axis in ``Joy.axes``.
        axis_angular: index of the turn axis.
        deadman_button: index of the deadman button (held throughout).
        axes_count: number of axes the joystick reports.
        buttons_count: number of buttons.
    """

    target_distance_m: float = 1.7
    reaction_delay_s: float = 0.25
    gain_linear_per_m: float = 1.0
    gain_opening: float = 0.6
    gain_angular_per_rad: float = 1.8
    stick_time_constant_s: float = 0.12
    jitter: float = 0.02
    deadzone: float = 0.05
    perception_noise_rad: float = 0.02
    perception_noise_fraction: float = 0.04
    search_rate_rps: float = 0.6
    scale_linear_mps: float = 0.7
    scale_angular_rps: float = 1.5
    joy_rate_hz: float = 50.0
    axis_linear: int = 1
    axis_angular: int = 3
    deadman_button: int = 4
    axes_count: int = 8
    buttons_count: int = 11

    def __post_init__(self) -> None:
        """Refuse impossible values."""
        _check_range("expert", "target_distance_m", self.target_distance_m, 0.5, 5.0)
        _check_range("expert", "reaction_delay_s", self.reaction_delay_s, 0.0, 2.0)
        _check_range("expert", "deadzone", self.deadzone, 0.0, 0.9)
        _check_range("expert", "jitter", self.jitter, 0.0, 0.5)
        _check_range("expert", "joy_rate_hz", self.joy_rate_hz, 1.0, 500.0)
        for name in ("stick_time_constant_s", "scale_linear_mps", "scale_angular_rps"):
            if not getattr(self, name) > 0:
                msg = f"expert {name} must be positive, got {getattr(self, name)}"
                raise SimError(msg)
        for name in ("axis_linear", "axis_angular"):
            if not 0 <= getattr(self, name) < self.axes_count:
                msg = f"expert {name} {getattr(self, name)} is not an axis of {self.axes_count}"
                raise SimError(msg)
        if not 0 <= self.deadman_button < self.buttons_count:
            msg = f"expert deadman_button {self.deadman_button} is not a button of {self.buttons_count}"
            raise SimError(msg)


@dataclasses.dataclass(frozen=True)
class ClockParams:
    """Clocks as on the robot: sensor and host differ by an offset, drift and stamping jitter.

    Per-episode values are drawn from the episode's generator within these bounds.

    Attributes:
        sensor_start_max_s: the sensor clock reads U(1 s, this) at the episode's start (the
            camera was started before recording; the 24-bit counter wraps every 16.78 s).
        sensor_drift_ppm_max: sensor clock drift vs host, U(-x, x) ppm.
        trigger_drift_ppm_max: the trigger oscillator's drift vs host, U(-x, x) ppm.
        host_epoch_ns: host time at the first episode's start (a fixed date: no wall clock).
        episode_spacing_s: host time between the starts of consecutive episodes of a run.
        usb_latency_s: event buffer transfer latency to the host.
        usb_jitter_s: mean of its exponential jitter.
        sdk_buffer_bytes: the SDK hands over a buffer after this many bytes ...
        sdk_buffer_timeout_s: ... or this long after the buffer's first word.
        packet_time_threshold_s: the driver's ``event_message_time_threshold``. On the EVK4
            metavision_driver's packets come about every 4 ms whatever it says: the SDK hands its
            buffers over at that pace (``sdk_buffer_timeout_s: 0.004`` with a large
            ``sdk_buffer_bytes`` models it). The defaults give packets of 1-2 ms, more of them:
            the harder case for the nodes.
        frame_transfer_s: RGB frame transfer and driver latency after the exposure ends.
        frame_jitter_s: its standard deviation.
        frame_spike_probability: chance of a late frame (USB hiccup).
        frame_spike_s: how late such a frame is.
        odom_latency_s: odometry stamping latency.
        stamp_jitter_s: standard deviation of host stamping jitter (odometry, joy).
        record_delay_s: mean bag record time after the header stamp (transport).
    """

    sensor_start_max_s: float = 16.0
    sensor_drift_ppm_max: float = 40.0
    trigger_drift_ppm_max: float = 20.0
    host_epoch_ns: int = 1_772_442_000_000_000_000  # 2026-03-02T09:00:00Z
    episode_spacing_s: float = 120.0
    usb_latency_s: float = 0.0004
    usb_jitter_s: float = 0.00015
    sdk_buffer_bytes: int = 4096
    sdk_buffer_timeout_s: float = 0.0005
    packet_time_threshold_s: float = 0.001
    frame_transfer_s: float = 0.0065
    frame_jitter_s: float = 0.0006
    frame_spike_probability: float = 0.01
    frame_spike_s: float = 0.008
    odom_latency_s: float = 0.002
    stamp_jitter_s: float = 0.0004
    record_delay_s: float = 0.0003

    def __post_init__(self) -> None:
        """Refuse impossible values."""
        _check_range("clock", "sensor_start_max_s", self.sensor_start_max_s, 1.0, 1e5)
        _check_range("clock", "sensor_drift_ppm_max", self.sensor_drift_ppm_max, 0.0, 1000.0)
        _check_range("clock", "trigger_drift_ppm_max", self.trigger_drift_ppm_max, 0.0, 1000.0)
        _check_range("clock", "packet_time_threshold_s", self.packet_time_threshold_s, 1e-5, 1.0)
        _check_range("clock", "sdk_buffer_bytes", self.sdk_buffer_bytes, 64, 1 << 24)
        _check_range("clock", "frame_spike_probability", self.frame_spike_probability, 0.0, 1.0)


@dataclasses.dataclass(frozen=True)
class WorldConfig:
    """Every knob of the world, written in full into each episode's metadata.

    Attributes:
        event_width: event sensor width, pixels (at most 1280).
        event_height: event sensor height, pixels (at most 720).
        rgb_width: RGB image width, pixels (at most 1280).
        rgb_height: RGB image height, pixels (at most 1024).
        event_hfov_deg: event camera horizontal field of view.
        event_cy_fraction: event principal point row / height (more than 0.5 shows more above
            the horizon).
        rgb_hfov_deg: RGB horizontal field of view.
        rgb_rotation_deg: RGB camera (roll, pitch, yaw) relative to the event camera.
        rgb_principal_offset_px: RGB principal point offset from its image centre.
        low_light_illumination: scene illumination of ``low`` relative to ``normal``.
        trigger_rate_hz: the camera trigger's rate.
        trigger_duty: its duty cycle (the RGB exposure is the high time).
        subframe_motion_px: most image motion allowed between event sub-frames, pixels.
        min_subframes: fewest sub-frames per trigger period.
        max_subframes: most sub-frames per trigger period.
        physics_dt_s: physics step.
        event_lens_blur_px: optical blur of the event camera, pixels (Gaussian sigma).
        event: the event pixel model.
        rgb: the RGB sensor model.
        robot: the base.
        expert: the teleoperator.
        clock: the clocks.
    """

    event_width: int = 640
    event_height: int = 360
    rgb_width: int = 400
    rgb_height: int = 320
    event_hfov_deg: float = 75.0
    event_cy_fraction: float = 0.58
    rgb_hfov_deg: float = 82.0
    rgb_rotation_deg: tuple[float, float, float] = (1.3, 2.0, -0.8)
    rgb_principal_offset_px: tuple[float, float] = (5.0, -3.0)
    low_light_illumination: float = 1.0 / 300.0
    trigger_rate_hz: float = 30.0
    trigger_duty: float = 0.5
    subframe_motion_px: float = 3.0
    min_subframes: int = 3
    max_subframes: int = 16
    physics_dt_s: float = 0.005
    event_lens_blur_px: float = 0.6
    event: EventCameraParams = dataclasses.field(default_factory=EventCameraParams)
    rgb: RgbCameraParams = dataclasses.field(default_factory=RgbCameraParams)
    robot: RobotParams = dataclasses.field(default_factory=RobotParams)
    expert: ExpertParams = dataclasses.field(default_factory=ExpertParams)
    clock: ClockParams = dataclasses.field(default_factory=ClockParams)

    def __post_init__(self) -> None:
        """Refuse impossible sizes and values, naming the field."""
        if not (MIN_EVENT_SIZE[0] <= self.event_width <= MAX_EVENT_SIZE[0]) or not (
            MIN_EVENT_SIZE[1] <= self.event_height <= MAX_EVENT_SIZE[1]
        ):
            msg = (
                f"event sensor {self.event_width}x{self.event_height} is impossible: "
                f"width {MIN_EVENT_SIZE[0]}..{MAX_EVENT_SIZE[0]}, "
                f"height {MIN_EVENT_SIZE[1]}..{MAX_EVENT_SIZE[1]}"
            )
            raise SimError(msg)
        if not (MIN_RGB_SIZE[0] <= self.rgb_width <= MAX_RGB_SIZE[0]) or not (
            MIN_RGB_SIZE[1] <= self.rgb_height <= MAX_RGB_SIZE[1]
        ):
            msg = (
                f"RGB camera {self.rgb_width}x{self.rgb_height} is impossible: "
                f"width {MIN_RGB_SIZE[0]}..{MAX_RGB_SIZE[0]}, height {MIN_RGB_SIZE[1]}..{MAX_RGB_SIZE[1]}"
            )
            raise SimError(msg)
        _check_range("world", "event_hfov_deg", self.event_hfov_deg, 20.0, 150.0)
        _check_range("world", "rgb_hfov_deg", self.rgb_hfov_deg, 20.0, 150.0)
        _check_range("world", "event_cy_fraction", self.event_cy_fraction, 0.2, 0.8)
        _check_range("world", "low_light_illumination", self.low_light_illumination, 1e-5, 1.0)
        _check_range("world", "trigger_rate_hz", self.trigger_rate_hz, 1.0, 240.0)
        _check_range("world", "trigger_duty", self.trigger_duty, 0.05, 0.95)
        _check_range("world", "subframe_motion_px", self.subframe_motion_px, 0.1, 50.0)
        _check_range("world", "physics_dt_s", self.physics_dt_s, 1e-4, 0.01)
        _check_range("world", "event_lens_blur_px", self.event_lens_blur_px, 0.0, 5.0)
        if not 1 <= self.min_subframes <= self.max_subframes <= 256:
            msg = (
                f"world subframes must satisfy 1 <= min ({self.min_subframes}) "
                f"<= max ({self.max_subframes}) <= 256"
            )
            raise SimError(msg)

    def illumination(self, lighting: str) -> float:
        """Scene illumination of ``lighting`` relative to normal light."""
        return 1.0 if lighting == "normal" else self.low_light_illumination

    def as_dict(self) -> dict[str, Any]:
        """Plain nested values (for YAML)."""
        plain: dict[str, Any] = _plain(dataclasses.asdict(self))
        return plain


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


@dataclasses.dataclass(frozen=True)
class FaultSpec:
    """Faults an episode asks for, to exercise the sync's repairs.

    Attributes:
        dropped_frames: RGB frames (chosen at random, away from the ends) never published.
        dropped_packet_fraction: fraction of EventPackets never recorded (``seq`` gaps).
        trigger_line: false: the event camera's trigger input is unplugged (no EXT_TRIGGER words;
            the RGB camera is still triggered).
    """

    dropped_frames: int = 0
    dropped_packet_fraction: float = 0.0
    trigger_line: bool = True

    def __post_init__(self) -> None:
        """Refuse impossible values."""
        if self.dropped_frames < 0:
            msg = f"dropped frames must not be negative, got {self.dropped_frames}"
            raise SimError(msg)
        _check_range("faults", "dropped_packet_fraction", self.dropped_packet_fraction, 0.0, 0.5)


@dataclasses.dataclass(frozen=True)
class EpisodeSpec:
    """One episode to simulate.

    Attributes:
        name: folder name, e.g. ``office_a-P1-S1-normal-000``.
        map: map name.
        path: ``P1``..``P3`` (empty for calibration episodes).
        subject: ``S1`` or ``S2`` (empty for calibration episodes).
        lighting: ``normal`` or ``low``.
        duration_s: simulated duration.
        seed: the episode's seed (everything random in it derives from this).
        index: position in its run (host start time = epoch + index * spacing).
        calibration: a blinking-checkerboard calibration episode (no person, robot still).
        faults: faults to inject.
        start_fraction: where along its path the episode starts, as a fraction of the stretch
            that still leaves the person the whole episode to walk (the robot at that arc length,
            the person 1.7 m further on); 0 is the path's start. Episodes that start at the path's
            start see its first straight only; starting along it puts its turns in short episodes.
    """

    name: str
    map: str
    path: str
    subject: str
    lighting: str
    duration_s: float
    seed: int
    index: int = 0
    calibration: bool = False
    faults: FaultSpec = dataclasses.field(default_factory=FaultSpec)
    start_fraction: float = 0.0

    def __post_init__(self) -> None:
        """Refuse unknown maps, paths, subjects, lights and impossible durations."""
        if self.map not in MAP_NAMES:
            msg = f"unknown map {self.map!r} (maps: {', '.join(MAP_NAMES)})"
            raise SimError(msg)
        if self.lighting not in LIGHTINGS:
            msg = f"unknown light {self.lighting!r} (lights: {', '.join(LIGHTINGS)})"
            raise SimError(msg)
        if not self.calibration:
            if self.path not in PATH_NAMES:
                msg = f"unknown path {self.path!r} (paths: {', '.join(PATH_NAMES)})"
                raise SimError(msg)
            if self.subject not in SUBJECTS:
                msg = f"unknown subject {self.subject!r} (subjects: {', '.join(SUBJECTS)})"
                raise SimError(msg)
        _check_range("episode", "duration_s", self.duration_s, 0.2, 3600.0)
        _check_range("episode", "start_fraction", self.start_fraction, 0.0, 1.0)
        if self.seed < 0:
            msg = f"seed must not be negative, got {self.seed}"
            raise SimError(msg)

    def seed_sequence_entropy(self) -> list[int]:
        """Entropy for ``numpy.random.SeedSequence``: the seed plus a hash of the name."""
        return [self.seed, zlib.crc32(self.name.encode())]


def episode_name(
    map_name: str, path: str, subject: str, lighting: str, index: int, *, calibration: bool = False
) -> str:
    """The folder name of an episode (``office_a-P1-S1-normal-000``, ``lab_b-calibration-normal-003``)."""
    if calibration:
        return f"{map_name}-calibration-{lighting}-{index:03d}"
    return f"{map_name}-{path}-{subject}-{lighting}-{index:03d}"


@dataclasses.dataclass(frozen=True)
class _PresetRecipe:
    maps: tuple[str, ...]
    paths: tuple[str, ...]
    subjects: tuple[str, ...]
    lightings: tuple[str, ...]
    duration_s: float
    repeats: int
    calibration_maps: tuple[str, ...]
    calibration_duration_s: float
    first_episode_faults: FaultSpec


_RECIPES: dict[str, _PresetRecipe] = {
    "smoke": _PresetRecipe(
        maps=("office_a",),
        paths=("P1",),
        subjects=("S1",),
        lightings=("normal", "low"),
        duration_s=3.0,
        repeats=1,
        calibration_maps=("office_a",),
        calibration_duration_s=2.5,
        first_episode_faults=FaultSpec(dropped_frames=2, dropped_packet_fraction=0.01),
    ),
    "demo": _PresetRecipe(
        maps=("office_a",),
        paths=PATH_NAMES,
        subjects=("S1", "S2"),
        lightings=LIGHTINGS,
        duration_s=14.0,
        repeats=1,
        calibration_maps=("office_a",),
        calibration_duration_s=6.0,
        first_episode_faults=FaultSpec(),
    ),
    "study": _PresetRecipe(
        maps=MAP_NAMES,
        paths=PATH_NAMES,
        subjects=("S1", "S2"),
        lightings=LIGHTINGS,
        duration_s=30.0,
        repeats=1,
        calibration_maps=MAP_NAMES,
        calibration_duration_s=8.0,
        first_episode_faults=FaultSpec(),
    ),
}


def preset(
    name: str,
    *,
    seed: int = 0,
    maps: Sequence[str] | None = None,
    paths: Sequence[str] | None = None,
    subjects: Sequence[str] | None = None,
    lightings: Sequence[str] | None = None,
    duration_s: float | None = None,
    episodes: int | None = None,
    calibration_episodes: int | None = None,
    faults: FaultSpec | None = None,
    starts: str = STARTS_ORIGIN,
) -> list[EpisodeSpec]:
    """The episodes of preset ``name``, with any explicit choice replacing the preset's own.

    ``starts``: ``origin`` (every episode at its path's start) or ``spread`` (person episode ``k``
    at ``start_fraction = frac(k * 0.618...)``, the golden-ratio sequence, so that any number of
    consecutive episodes covers the path evenly, its turns included).

    Person episodes are the product maps x paths x subjects x lights (in that order), repeated to
    ``episodes`` in total when given. Calibration episodes (one per calibration map unless
    ``calibration_episodes`` says otherwise) come last. Each episode's seed derives from ``seed``
    and its index.

    Raises:
        SimError: unknown preset, map, path, subject or light, or impossible counts.
    """
    if name not in _RECIPES:
        msg = f"unknown preset {name!r} (presets: {', '.join(PRESETS)})"
        raise SimError(msg)
    if seed < 0:
        msg = f"seed must not be negative, got {seed}"
        raise SimError(msg)
    recipe = _RECIPES[name]
    chosen_maps = tuple(maps) if maps else recipe.maps
    chosen_paths = tuple(paths) if paths else recipe.paths
    chosen_subjects = tuple(subjects) if subjects else recipe.subjects
    chosen_lightings = tuple(lightings) if lightings else recipe.lightings
    for value, known, what in (
        (chosen_maps, MAP_NAMES, "map"),
        (chosen_paths, PATH_NAMES, "path"),
        (chosen_subjects, tuple(SUBJECTS), "subject"),
        (chosen_lightings, LIGHTINGS, "light"),
    ):
        for item in value:
            if item not in known:
                msg = f"unknown {what} {item!r} ({what}s: {', '.join(known)})"
                raise SimError(msg)
    combos = (
        list(itertools.product(chosen_maps, chosen_paths, chosen_subjects, chosen_lightings)) * recipe.repeats
    )
    if episodes is not None:
        if episodes < 0:
            msg = f"--episodes must not be negative, got {episodes}"
            raise SimError(msg)
        combos = [combos[k % len(combos)] for k in range(episodes)]
    if calibration_episodes is not None and calibration_episodes < 0:
        msg = f"--calibration must not be negative, got {calibration_episodes}"
        raise SimError(msg)
    if starts not in STARTS:
        msg = f"unknown starts {starts!r} (starts: {', '.join(STARTS)})"
        raise SimError(msg)
    duration = recipe.duration_s if duration_s is None else duration_s
    specs: list[EpisodeSpec] = []
    for index, (map_name, path, subject, lighting) in enumerate(combos):
        episode_faults = (
            faults if faults is not None else (recipe.first_episode_faults if index == 0 else FaultSpec())
        )
        specs.append(
            EpisodeSpec(
                name=episode_name(map_name, path, subject, lighting, index),
                map=map_name,
                path=path,
                subject=subject,
                lighting=lighting,
                duration_s=duration,
                seed=seed * 100_003 + index,
                index=index,
                faults=episode_faults,
                start_fraction=(index * _GOLDEN_FRACTION) % 1.0 if starts == STARTS_SPREAD else 0.0,
            )
        )
    calibration_maps = recipe.calibration_maps if maps is None else chosen_maps
    count = len(calibration_maps) if calibration_episodes is None else calibration_episodes
    calibration_duration = recipe.calibration_duration_s if duration_s is None else duration_s
    for k in range(count):
        index = len(specs)
        map_name = calibration_maps[k % len(calibration_maps)]
        specs.append(
            EpisodeSpec(
                name=episode_name(map_name, "", "", "normal", index, calibration=True),
                map=map_name,
                path="",
                subject="",
                lighting="normal",
                duration_s=calibration_duration,
                seed=seed * 100_003 + index,
                index=index,
                calibration=True,
            )
        )
    if not specs:
        msg = "nothing to simulate: no person episodes and no calibration episodes"
        raise SimError(msg)
    return specs
