"""One simulated episode, stepped one trigger period at a time: the world's pure core.

:class:`World` owns everything that moves (person, base, expert or an external driver), the
cameras and the clocks. :meth:`World.step_period` advances from one rising trigger edge to the
next and returns what the robot's drivers would have produced in that time
(:class:`PeriodOutput`): CD events and trigger edges (simulation times; :mod:`enavi_sim.stream`
turns them into EVT3 packets), the RGB frame exposed from this period's rising edge (with its
ground truth), odometry samples, joystick readings and commands. The first period runs from
``t = 0`` to the first rising edge and holds no frame.

Inside a period, physics runs at ``physics_dt_s`` (person, base, joystick and odometry on their
own schedules), then the event camera is rendered at ``n`` sub-frame times spread over the
period, ``n`` chosen from how fast the image moves (robot turn rate and speed, the person's
apparent motion) so that nothing moves more than ``subframe_motion_px`` between sub-frames. The
RGB frame is rendered at mid-exposure.

In closed loop (``external_driver=True``) no expert drives: :meth:`World.command` takes the
velocity commands (from ``/commands/velocity``) and :class:`FollowingMetrics` judge the driving.
No ROS here: the node and the bag writer are shells around this class.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable

import cv2
import numpy as np
import numpy.typing as npt

from enavi_sim.clocks import EpisodeClocks
from enavi_sim.config import EpisodeSpec, WorldConfig
from enavi_sim.event_camera import EventBatch, EventSensor
from enavi_sim.expert import JoyCommand, Perception, Teleoperator
from enavi_sim.maps import MapSpec, get_map, person_textures
from enavi_sim.person import SUBJECTS, PersonState, Walker, body_primitives
from enavi_sim.render import BOARD_FIELDS, SPHERE_FIELDS, CameraView, RenderScratch, SceneArrays, render
from enavi_sim.rgb_camera import RgbCamera
from enavi_sim.rig import CameraRig, make_rig
from enavi_sim.robot import Kobuki, OdometrySample, RobotState, WheelOdometry

__all__ = [
    "BOARD_INNER_CORNERS",
    "FollowingMetrics",
    "FrameOutput",
    "FrameTruth",
    "PeriodOutput",
    "World",
    "make_rig_for",
]

FloatArray = npt.NDArray[np.float64]
Float32Array = npt.NDArray[np.float32]

PERSON_START_AHEAD_M = 1.7
"""The person starts this far along the path ahead of the robot."""
WALK_ALLOWANCE = 1.4
"""An episode that starts along its path leaves the person its duration times the subject's
walking speed times this much path to walk (the walk's own speed varies by up to ~35 %)."""
LOSS_AFTER_S = 1.0
"""Following metrics: the person out of view for this long counts as one loss."""
BOARD_SQUARES = (9, 6)
"""Calibration board: squares along its width and height."""
BOARD_SQUARE_M = 0.07
"""Side of one square, m (a 63 x 42 cm board: squares of about 10 px or more in the default RGB image)."""
BOARD_MARGIN_M = 0.03
BOARD_INNER_CORNERS = (BOARD_SQUARES[0] - 1) * (BOARD_SQUARES[1] - 1)
"""Inner corners of the calibration board (what OpenCV's checkerboard finder reports)."""
BOARD_BLINK_HZ = 4.0
"""The calibration board blinks (lit/dark) at this rate, 50% duty."""
BOARD_HOLD_S = 1.0
"""The board is held still this long at each pose ..."""
BOARD_MOVE_S = 0.3
"""... then moved to the next pose in this long: 2.5 s show two still poses, 6 s all five, 8 s six."""


_NO_EVENTS = EventBatch(
    t_s=np.empty(0), x=np.empty(0, np.uint16), y=np.empty(0, np.uint16), p=np.empty(0, np.uint8)
)


def make_rig_for(config: WorldConfig) -> CameraRig:
    """The camera rig the world's configuration describes."""
    return make_rig(
        event_width=config.event_width,
        event_height=config.event_height,
        event_hfov_deg=config.event_hfov_deg,
        event_cy_fraction=config.event_cy_fraction,
        rgb_width=config.rgb_width,
        rgb_height=config.rgb_height,
        rgb_hfov_deg=config.rgb_hfov_deg,
        rgb_rotation_deg=config.rgb_rotation_deg,
        rgb_principal_offset_px=config.rgb_principal_offset_px,
    )


@dataclasses.dataclass(frozen=True)
class FrameTruth:
    """Ground truth of one RGB frame, at mid-exposure.

    Attributes:
        person_xy_m: person in the robot base frame (x forward, y left); NaN without a person.
        person_distance_m: distance from the base centre.
        person_bearing_rad: bearing, left-positive.
        person_visible: in the event camera's view and not occluded.
        person_bbox_event_px: (x0, y0, x1, y1) in event pixels, NaN when not visible.
        robot_pose: (x, y, yaw) in the map frame.
        board_lit: calibration episodes: the board shows its checkerboard.
        board_corners_event_px: (K, 2) inner corners in event pixels (calibration; else empty).
        board_corners_rgb_px: (K, 2) inner corners in RGB pixels (calibration; else empty).
    """

    person_xy_m: tuple[float, float]
    person_distance_m: float
    person_bearing_rad: float
    person_visible: bool
    person_bbox_event_px: tuple[float, float, float, float]
    robot_pose: tuple[float, float, float]
    board_lit: bool
    board_corners_event_px: FloatArray
    board_corners_rgb_px: FloatArray


@dataclasses.dataclass
class FrameOutput:
    """One RGB exposure.

    Attributes:
        index: index of its rising trigger edge in the episode (0 = first edge).
        exposure_start_s: simulation time of the rising edge.
        exposure_start_sensor_us: the same on the sensor clock.
        stamp_s: simulation time of the host's receipt (the image's header stamp).
        image: (H, W, 3) uint8 rgb8.
        dropped: the frame was lost (never published).
        truth: ground truth at mid-exposure.
    """

    index: int
    exposure_start_s: float
    exposure_start_sensor_us: int
    stamp_s: float
    image: npt.NDArray[np.uint8]
    dropped: bool
    truth: FrameTruth


@dataclasses.dataclass
class PeriodOutput:
    """What the drivers produced in one trigger period ``[start_s, end_s)``.

    Attributes:
        start_s: period start (a rising edge, or 0 for the first period).
        end_s: period end (the next rising edge, or the episode's end).
        events: CD events in ``(start_s, end_s]``, times in simulation seconds.
        triggers: ``(t_s, value)`` trigger edges in the period (value 1 rising, 0 falling).
        frame: the RGB frame exposed from ``start_s`` (None in the first period).
        odometry: odometry samples with their host stamp times (simulation seconds).
        joy: joystick readings (and the teleop's command) with stamp times.
        subframes: sub-frames the event camera was rendered at.
    """

    start_s: float
    end_s: float
    events: EventBatch
    triggers: list[tuple[float, int]]
    frame: FrameOutput | None
    odometry: list[tuple[float, OdometrySample]]
    joy: list[tuple[float, JoyCommand]]
    subframes: int


class FollowingMetrics:
    """How well the base follows the person (closed loop), updated at the joystick rate.

    Args:
        target_distance_m: the distance the follower should keep.
    """

    def __init__(self, target_distance_m: float) -> None:
        self.target_distance_m = target_distance_m
        self.elapsed_s = 0.0
        self.visible_s = 0.0
        self.distance_error_integral = 0.0
        self.distance_integral = 0.0
        self.losses = 0
        self.collisions = 0
        self.travelled_m = 0.0
        self.path_progress = 0.0
        self._unseen_s = 0.0
        self._lost = False
        self._last_xy: tuple[float, float] | None = None

    def update(self, dt_s: float, visible: bool, distance_m: float, robot_xy: tuple[float, float]) -> None:
        """Account ``dt_s`` seconds with the person ``visible`` at ``distance_m``."""
        self.elapsed_s += dt_s
        if visible:
            self.visible_s += dt_s
            self.distance_error_integral += abs(distance_m - self.target_distance_m) * dt_s
            self.distance_integral += distance_m * dt_s
            self._unseen_s = 0.0
            self._lost = False
        else:
            self._unseen_s += dt_s
            if self._unseen_s >= LOSS_AFTER_S and not self._lost:
                self.losses += 1
                self._lost = True
        if self._last_xy is not None:
            self.travelled_m += math.hypot(robot_xy[0] - self._last_xy[0], robot_xy[1] - self._last_xy[1])
        self._last_xy = robot_xy

    def summary(self) -> dict[str, float | int]:
        """The metrics as plain values."""
        seen = max(self.visible_s, 1e-9)
        return {
            "elapsed_s": self.elapsed_s,
            "person_in_view_fraction": self.visible_s / self.elapsed_s if self.elapsed_s > 0 else 0.0,
            "mean_distance_m": self.distance_integral / seen if self.visible_s > 0 else math.nan,
            "mean_distance_error_m": self.distance_error_integral / seen if self.visible_s > 0 else math.nan,
            "target_distance_m": self.target_distance_m,
            "losses": self.losses,
            "collisions": self.collisions,
            "travelled_m": self.travelled_m,
            "path_progress_fraction": self.path_progress,
        }


@dataclasses.dataclass
class _Sample:
    t_s: float
    robot: RobotState
    person: PersonState | None


class World:
    """One episode of the synthetic eNavi world.

    Args:
        config: the world's knobs.
        episode: what to simulate.
        external_driver: closed loop: commands come from :meth:`command`, not the expert.
        sensors: false: physics, expert and ground truth only (no rendering, no events, frames
            without pixels), e.g. to study the expert's behaviour over long runs quickly.
    """

    def __init__(
        self,
        config: WorldConfig,
        episode: EpisodeSpec,
        *,
        external_driver: bool = False,
        sensors: bool = True,
    ) -> None:
        self.config = config
        self.episode = episode
        self.external_driver = external_driver
        seeds = np.random.SeedSequence(episode.seed_sequence_entropy()).spawn(9)
        rngs = [np.random.default_rng(s) for s in seeds]
        (
            self._rng_person,
            self._rng_robot,
            self._rng_expert,
            rng_clock,
            rng_events,
            rng_rgb,
            self._rng_stamp,
            rng_faults,
            self.rng_transport,
        ) = rngs
        self.map: MapSpec = get_map(episode.map)
        self.scene: SceneArrays = self.map.scene_arrays(person_textures())
        self.rig = make_rig_for(config)
        illumination = config.illumination(episode.lighting)
        self.illumination = illumination
        self.clocks = EpisodeClocks.draw(
            config.clock,
            rng_clock,
            episode_index=episode.index,
            rate_hz=config.trigger_rate_hz,
            duty=config.trigger_duty,
        )
        self.edge_count = self.clocks.trigger_count(episode.duration_s)
        self.dropped_frames = self._choose_dropped_frames(rng_faults)
        robot = config.robot
        if episode.calibration:
            x, y, yaw = self.map.calibration_spot
            self.walker: Walker | None = None
        else:
            self.walker, (x, y, yaw) = self._start_walker(episode)
        self.base = Kobuki(robot, self.map, x_m=x, y_m=y, yaw_rad=yaw, rng=self._rng_robot)
        self.odometry = WheelOdometry(robot)
        self.expert = Teleoperator(config.expert, self.map, self._rng_expert)
        self.metrics = FollowingMetrics(config.expert.target_distance_m)
        self.event_sensor = EventSensor(
            config.event_width, config.event_height, config.event, illumination, rng_events
        )
        self.rgb_camera = RgbCamera(
            config.rgb_width,
            config.rgb_height,
            self.rig.canvas_to_rgb,
            params=config.rgb,
            illumination=illumination,
            rng=rng_rgb,
        )
        self._event_scratch = RenderScratch(config.event_width)
        self._event_image = np.zeros((config.event_width, config.event_height, 1), np.float32)
        self._canvas_scratch = RenderScratch(self.rig.canvas.width)
        self._canvas_image = np.zeros((self.rig.canvas.width, self.rig.canvas.height, 3), np.float32)
        self._t_s = 0.0
        self._physics_t_s = 0.0
        self._period = 0
        self._history: list[_Sample] = [
            _Sample(0.0, self.base.state, self.walker.state if self.walker else None)
        ]
        self._joy_period = 1.0 / config.expert.joy_rate_hz
        self._next_joy_s = float(self._rng_stamp.uniform(0.0, self._joy_period))
        self._odom_period = 1.0 / robot.odom_rate_hz
        self._next_odom_s = float(self._rng_stamp.uniform(0.0, self._odom_period))
        self._pending_joy: list[tuple[float, JoyCommand]] = []
        self._pending_odom: list[tuple[float, OdometrySample]] = []
        self._external_command: tuple[float, float] | None = None
        self.sensors = sensors
        self.events_total = 0
        """CD events simulated so far."""
        if sensors:
            self.event_sensor.reset(self._render_event(0.0), 0.0)

    # --- public -------------------------------------------------------------------------------

    @property
    def time_s(self) -> float:
        """Simulation time reached."""
        return self._t_s

    @property
    def done(self) -> bool:
        """The episode's duration has been simulated."""
        return self._t_s >= self.episode.duration_s - 1e-9

    def command(self, v_mps: float, omega_rps: float) -> None:
        """Closed loop: a velocity command arriving now (simulation time :attr:`time_s`)."""
        self.base.command(self._physics_t_s, v_mps, omega_rps)

    def step_period(self) -> PeriodOutput:
        """Simulate up to the next rising trigger edge (or the episode's end)."""
        start = self._t_s
        next_edge = self.clocks.rising_edge_s(self._period)
        end = min(next_edge, self.episode.duration_s)
        frame_index = self._period - 1
        self._advance_physics(end)
        subframes = self._subframe_count(start, end) if self.sensors else 0
        for j in range(1, subframes + 1):
            t = start + (end - start) * j / subframes
            self.event_sensor.feed(t, self._render_event(t))
        events = self.event_sensor.take() if self.sensors else _NO_EVENTS
        self.events_total += len(events)
        triggers: list[tuple[float, int]] = []
        frame = None
        if frame_index >= 0:
            high = self.clocks.trigger_high_s
            if self.episode.faults.trigger_line:
                triggers.append((start, 1))
                if start + high < end:
                    triggers.append((start + high, 0))
            frame = self._expose(frame_index, start)
        odometry = [item for item in self._pending_odom if item[1].t_s < end]
        self._pending_odom = [item for item in self._pending_odom if item[1].t_s >= end]
        joy = [item for item in self._pending_joy if item[1].t_s < end]
        self._pending_joy = [item for item in self._pending_joy if item[1].t_s >= end]
        self._t_s = end
        if end >= next_edge - 1e-12:
            self._period += 1
        return PeriodOutput(start, end, events, triggers, frame, odometry, joy, subframes)

    def run(self, sink: Callable[[PeriodOutput], None]) -> None:
        """Step to the end of the episode, handing each period to ``sink``."""
        while not self.done:
            sink(self.step_period())

    def truth_at(self, t_s: float) -> FrameTruth:
        """Ground truth at simulation time ``t_s`` (within the simulated history)."""
        robot, person = self._state_at(t_s)
        return self._truth(t_s, robot, person)

    # --- physics ------------------------------------------------------------------------------

    def _start_walker(self, episode: EpisodeSpec) -> tuple[Walker, tuple[float, float, float]]:
        """The person's walker and the robot's start pose (x m, y m, yaw rad) on the path."""
        path = self.map.path(episode.path)
        subject = SUBJECTS[episode.subject]
        walk_m = episode.duration_s * subject.speed_mps * WALK_ALLOWANCE
        start_m = episode.start_fraction * max(0.0, path.length_m - PERSON_START_AHEAD_M - walk_m)
        speed_factor = float(self._rng_person.uniform(0.85, 1.15))
        walker = Walker(
            path,
            subject,
            self._rng_person,
            start_s_m=start_m + PERSON_START_AHEAD_M,
            speed_factor=speed_factor,
        )
        return walker, path.at(start_m)

    def _choose_dropped_frames(self, rng: np.random.Generator) -> frozenset[int]:
        wanted = self.episode.faults.dropped_frames
        candidates = np.arange(3, max(self.edge_count - 3, 3))
        if wanted == 0 or len(candidates) == 0:
            return frozenset()
        chosen = rng.choice(candidates, size=min(wanted, len(candidates)), replace=False)
        return frozenset(int(k) for k in chosen)

    def _advance_physics(self, until_s: float) -> None:
        dt = self.config.physics_dt_s
        while self._physics_t_s < until_s:
            t = self._physics_t_s
            person_state = self.walker.state if self.walker else None
            while self._next_joy_s < t + dt:
                self._joystick_tick(self._next_joy_s)
                self._next_joy_s += self._joy_period
            while self._next_odom_s < t + dt:
                sample = self.odometry.sample(self._next_odom_s, self.base.state)
                stamp = self._next_odom_s + self.config.clock.odom_latency_s + self._jitter()
                self._pending_odom.append((stamp, sample))
                self._next_odom_s += self._odom_period
            person_xy = (person_state.x_m, person_state.y_m) if person_state else None
            self.base.step(t, dt, person_xy)
            if self.walker is not None:
                self.walker.step(dt, (self.base.state.x_m, self.base.state.y_m))
                self.metrics.path_progress = self.walker.state.s_m / self.walker._path.length_m  # type: ignore[attr-defined]
            self.metrics.collisions = self.base.collisions
            self._physics_t_s = t + dt
            self._history.append(
                _Sample(self._physics_t_s, self.base.state, self.walker.state if self.walker else None)
            )
        horizon = self._t_s - 0.2
        while len(self._history) > 2 and self._history[1].t_s < horizon:
            self._history.pop(0)

    def _jitter(self) -> float:
        return abs(float(self._rng_stamp.normal(0.0, self.config.clock.stamp_jitter_s)))

    def _joystick_tick(self, t_s: float) -> None:
        robot = self.base.state
        if self.walker is None:
            if not self.external_driver:
                axes = tuple(0.0 for _ in range(self.config.expert.axes_count))
                buttons = tuple(0 for _ in range(self.config.expert.buttons_count))
                command = JoyCommand(t_s, axes, buttons, 0.0, 0.0)
                self._pending_joy.append((t_s + self._jitter(), command))
            return
        person = self.walker.state
        truth = self._person_geometry(robot, person, fov_deg=self.config.rgb_hfov_deg)
        self.metrics.update(
            self._joy_period,
            self._person_geometry(robot, person, fov_deg=self.config.event_hfov_deg)[3],
            truth[1],
            (robot.x_m, robot.y_m),
        )
        if self.external_driver:
            return
        self.expert.observe(Perception(t_s, truth[1], truth[2], truth[3]))
        command = self.expert.act(t_s, (robot.x_m, robot.y_m, robot.yaw_rad))
        stamp = t_s + self._jitter()
        self._pending_joy.append((stamp, command))
        self.base.command(stamp, command.v_mps, command.omega_rps)

    def _person_geometry(
        self, robot: RobotState, person: PersonState, *, fov_deg: float
    ) -> tuple[tuple[float, float], float, float, bool]:
        """Person in the base frame, distance and bearing from the base, and visibility."""
        dx, dy = person.x_m - robot.x_m, person.y_m - robot.y_m
        c, s = math.cos(robot.yaw_rad), math.sin(robot.yaw_rad)
        forward, left = c * dx + s * dy, -s * dx + c * dy
        distance = math.hypot(forward, left)
        bearing = math.atan2(left, forward)
        cam_forward = forward - self.config.robot.camera_forward_m
        camera_bearing = math.atan2(left, cam_forward)
        in_fov = cam_forward > 0.3 and abs(camera_bearing) < math.radians(fov_deg) / 2.0
        visible = False
        if in_fov:
            cam_x = robot.x_m + c * self.config.robot.camera_forward_m
            cam_y = robot.y_m + s * self.config.robot.camera_forward_m
            visible = self.map.line_of_sight(
                (cam_x, cam_y), (person.x_m, person.y_m), self.config.robot.camera_height_m, 1.0
            )
        return (forward, left), distance, bearing, visible

    # --- sensing ------------------------------------------------------------------------------

    def _state_at(self, t_s: float) -> tuple[RobotState, PersonState | None]:
        history = self._history
        if t_s <= history[0].t_s:
            return history[0].robot, history[0].person
        for a, b in itertools.pairwise(history):
            if a.t_s <= t_s <= b.t_s:
                fraction = (t_s - a.t_s) / max(b.t_s - a.t_s, 1e-12)
                person = a.person.interpolate(b.person, fraction) if a.person and b.person else None
                return a.robot.interpolate(b.robot, fraction), person
        return history[-1].robot, history[-1].person

    def _view(self, robot: RobotState, intrinsics: object) -> CameraView:
        forward = self.config.robot.camera_forward_m
        c, s = math.cos(robot.yaw_rad), math.sin(robot.yaw_rad)
        return CameraView(
            x_m=robot.x_m + c * forward,
            y_m=robot.y_m + s * forward,
            yaw_rad=robot.yaw_rad,
            z_m=self.config.robot.camera_height_m,
            fx=intrinsics.fx,  # type: ignore[attr-defined]
            fy=intrinsics.fy,  # type: ignore[attr-defined]
            cx=intrinsics.cx,  # type: ignore[attr-defined]
            cy=intrinsics.cy,  # type: ignore[attr-defined]
            width=intrinsics.width,  # type: ignore[attr-defined]
            height=intrinsics.height,  # type: ignore[attr-defined]
        )

    def _primitives(
        self, t_s: float, person: PersonState | None
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        if self.walker is not None and person is not None:
            prisms, spheres = body_primitives(person, self.walker.subject, self.scene.atlas)
        else:
            prisms = np.zeros((0, self.scene.prisms.shape[1]))
            spheres = np.zeros((0, SPHERE_FIELDS))
        boards = self._board(t_s) if self.episode.calibration else np.zeros((0, BOARD_FIELDS))
        return prisms, spheres, boards

    def _render_event(self, t_s: float) -> Float32Array:
        robot, person = self._state_at(t_s)
        prisms, spheres, boards = self._primitives(t_s, person)
        view = self._view(robot, self.rig.event)
        render(view, self.scene, prisms, spheres, boards, self._event_image, self._event_scratch)
        sigma = self.config.event_lens_blur_px
        if sigma > 0:
            self._event_image[..., 0] = cv2.GaussianBlur(self._event_image[..., 0], (3, 3), sigmaX=sigma)
        return self._event_image

    def _expose(self, index: int, start_s: float) -> FrameOutput:
        mid = start_s + 0.5 * self.clocks.trigger_high_s
        robot, person = self._state_at(mid)
        if self.sensors:
            prisms, spheres, boards = self._primitives(mid, person)
            view = self._view(robot, self.rig.canvas)
            render(view, self.scene, prisms, spheres, boards, self._canvas_image, self._canvas_scratch)
            image = self.rgb_camera.expose(self._canvas_image)
        else:
            image = np.zeros((0, 0, 3), np.uint8)
        clock = self.config.clock
        latency = clock.frame_transfer_s + float(self._rng_stamp.normal(0.0, clock.frame_jitter_s))
        if self._rng_stamp.random() < clock.frame_spike_probability:
            latency += clock.frame_spike_s * float(self._rng_stamp.uniform(0.5, 1.5))
        stamp = start_s + self.clocks.trigger_high_s + max(latency, 0.001)
        return FrameOutput(
            index=index,
            exposure_start_s=start_s,
            exposure_start_sensor_us=self.clocks.sensor_us_scalar(start_s),
            stamp_s=stamp,
            image=image,
            dropped=index in self.dropped_frames,
            truth=self._truth(mid, robot, person),
        )

    def _subframe_count(self, start_s: float, end_s: float) -> int:
        config = self.config
        span = [s for s in self._history if start_s - 1e-9 <= s.t_s <= end_s + 1e-9] or self._history[-1:]
        omega = max(abs(s.robot.omega_rps) for s in span)
        speed = max(abs(s.robot.v_mps) for s in span)
        fx = self.rig.event.fx
        person_term = 0.0
        if span[-1].person is not None:
            person = span[-1].person
            robot = span[-1].robot
            distance = max(math.hypot(person.x_m - robot.x_m, person.y_m - robot.y_m), 0.8)
            person_term = fx * (0.6 + person.speed_mps) / distance
        if self.episode.calibration:
            person_term = fx * 0.3
        motion_px = (end_s - start_s) * (omega * fx * 1.3 + speed * fx * 0.3 + person_term)
        count = math.ceil(motion_px / config.subframe_motion_px)
        return int(min(max(count, config.min_subframes), config.max_subframes))

    # --- ground truth -------------------------------------------------------------------------

    def _truth(self, t_s: float, robot: RobotState, person: PersonState | None) -> FrameTruth:
        nan4 = (math.nan, math.nan, math.nan, math.nan)
        pose = (robot.x_m, robot.y_m, robot.yaw_rad)
        corners_event = np.zeros((0, 2))
        corners_rgb = np.zeros((0, 2))
        lit = False
        if self.episode.calibration:
            board = self._board(t_s)[0]
            lit = bool(board[12] > 0.5)
            corners_event, corners_rgb = self._board_corners(board, robot)
        if person is None or self.walker is None:
            return FrameTruth(
                (math.nan, math.nan), math.nan, math.nan, False, nan4, pose, lit, corners_event, corners_rgb
            )
        xy, distance, bearing, visible = self._person_geometry(
            robot, person, fov_deg=self.config.event_hfov_deg
        )
        bbox = self._person_bbox(xy, self.walker.subject.height_m + 0.05) if visible else None
        if bbox is None:
            visible = False
            bbox = nan4
        return FrameTruth(xy, distance, bearing, visible, bbox, pose, lit, corners_event, corners_rgb)

    def _person_bbox(
        self, xy: tuple[float, float], height_m: float
    ) -> tuple[float, float, float, float] | None:
        """The person's bounding box in event pixels, clipped to the sensor (None if empty)."""
        forward = xy[0] - self.config.robot.camera_forward_m
        left = xy[1]
        radius = 0.32
        distance = math.hypot(forward, left)
        if distance <= radius + 0.05:
            return None
        centre = math.atan2(left, forward)
        half = math.asin(radius / distance)
        event = self.rig.event
        angles = (centre + half, centre - half)
        us = [event.cx - event.fx * math.tan(a) for a in angles if abs(a) < math.pi / 2 - 0.01]
        if len(us) < 2:
            return None
        near = max(forward - radius, 0.2)
        camera_z = self.config.robot.camera_height_m
        v_top = event.cy - event.fy * (height_m - camera_z) / near
        v_bottom = event.cy - event.fy * (0.0 - camera_z) / max(forward - radius, 0.2)
        x0 = max(min(us), 0.0)
        x1 = min(max(us), event.width - 1.0)
        y0 = max(v_top, 0.0)
        y1 = min(v_bottom, event.height - 1.0)
        if x1 <= x0 or y1 <= y0:
            return None
        return (x0, y0, x1, y1)

    # --- calibration board --------------------------------------------------------------------

    def _board(self, t_s: float) -> FloatArray:
        """The calibration board at ``t_s``: held at a few poses in turn, blinking."""
        poses = _BOARD_POSES
        hold_s, move_s = BOARD_HOLD_S, BOARD_MOVE_S
        cycle = hold_s + move_s
        k = int(t_s // cycle)
        phase = t_s - k * cycle
        a = poses[k % len(poses)]
        b = poses[(k + 1) % len(poses)]
        f = 0.0 if phase < hold_s else 0.5 - 0.5 * math.cos(math.pi * (phase - hold_s) / move_s)
        distance, lateral, height, yaw_deg, tilt_deg = (
            pa + f * (pb - pa) for pa, pb in zip(a, b, strict=True)
        )
        robot = self._history[0].robot
        forward = self.config.robot.camera_forward_m + distance
        c, s = math.cos(robot.yaw_rad), math.sin(robot.yaw_rad)
        centre = np.array(
            [robot.x_m + c * forward - s * lateral, robot.y_m + s * forward + c * lateral, height]
        )
        # board axes: u along its width (to the robot's right when facing it), v down its face
        facing = robot.yaw_rad + math.pi + math.radians(yaw_deg)
        u_axis = np.array([-math.sin(facing), math.cos(facing), 0.0])
        tilt = math.radians(tilt_deg)
        normal = np.array([math.cos(facing), math.sin(facing), 0.0])
        v_axis = np.array([0.0, 0.0, -1.0]) * math.cos(tilt) + normal * math.sin(tilt)
        wide = BOARD_SQUARES[0] * BOARD_SQUARE_M
        tall = BOARD_SQUARES[1] * BOARD_SQUARE_M
        origin = centre - 0.5 * wide * u_axis - 0.5 * tall * v_axis
        lit = 1.0 if (t_s * BOARD_BLINK_HZ) % 1.0 < 0.5 else 0.0
        row = np.concatenate(
            [
                origin,
                u_axis,
                v_axis,
                [BOARD_SQUARES[0], BOARD_SQUARES[1], BOARD_SQUARE_M, lit, BOARD_MARGIN_M],
            ]
        )
        return row.reshape(1, BOARD_FIELDS)

    def _board_corners(self, board: FloatArray, robot: RobotState) -> tuple[FloatArray, FloatArray]:
        origin, u_axis, v_axis = board[0:3], board[3:6], board[6:9]
        cols, rows = BOARD_SQUARES
        grid = [(i, j) for j in range(1, rows) for i in range(1, cols)]
        points = np.array(
            [origin + i * BOARD_SQUARE_M * u_axis + j * BOARD_SQUARE_M * v_axis for i, j in grid]
        )
        forward_offset = self.config.robot.camera_forward_m
        c, s = math.cos(robot.yaw_rad), math.sin(robot.yaw_rad)
        cam = np.array([robot.x_m + c * forward_offset, robot.y_m + s * forward_offset])
        dx, dy = points[:, 0] - cam[0], points[:, 1] - cam[1]
        forward = c * dx + s * dy
        left = -s * dx + c * dy
        up = points[:, 2] - self.config.robot.camera_height_m
        event_px = self.rig.project_event(forward, left, up)
        homogeneous = np.column_stack([event_px, np.ones(len(event_px))])
        to_rgb = np.linalg.inv(self.rig.homography_rgb_to_event)
        rgb = (to_rgb @ homogeneous.T).T
        return event_px, rgb[:, :2] / rgb[:, 2:3]


# (distance ahead m, lateral m, centre height m, yaw deg, tilt deg) of the calibration board
_BOARD_POSES = (
    (1.1, 0.0, 0.75, 0.0, 0.0),
    (1.0, -0.35, 0.65, 20.0, 10.0),
    (1.3, 0.35, 0.85, -18.0, -8.0),
    (0.9, 0.15, 0.55, 8.0, 18.0),
    (1.5, -0.2, 0.95, -10.0, -15.0),
)
