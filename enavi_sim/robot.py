"""The Kobuki base: unicycle kinematics with limits, collisions, and its wheel odometry.

The base takes ``(v, omega)`` commands, stops when none came for ``cmd_timeout_s`` (as
kobuki_ros does), limits speed and acceleration (its velocity smoother) and follows the smoothed
command with a first-order motor lag. Motion is a unicycle: ``x' = v cos(yaw)``,
``y' = v sin(yaw)``, ``yaw' = omega``. A move that would bring the footprint into a wall, a piece
of furniture or the person is refused and the base stops (its bumper); each new contact counts
as one collision.

Odometry (:class:`WheelOdometry`) is what the Kobuki reports at ~50 Hz: wheel travel measured in
whole encoder ticks (with a little slip noise on each wheel), the twist from tick differences
over the sample interval (base frame: ``linear.x``, ``angular.z``) and the pose integrated from
them, so it drifts from the truth as real odometry does. These twists are the labels the policy
learns from.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from enavi_sim.config import RobotParams
from enavi_sim.maps import MapSpec

__all__ = ["Kobuki", "OdometrySample", "RobotState", "WheelOdometry"]

PERSON_RADIUS_M = 0.25
"""The person's footprint for collisions."""


@dataclasses.dataclass(frozen=True)
class RobotState:
    """The base's true state.

    Attributes:
        x_m: position x in the map frame.
        y_m: position y.
        yaw_rad: heading (unwrapped).
        v_mps: executed forward speed.
        omega_rps: executed turn rate.
        left_travel_m: total travel of the left wheel (with slip).
        right_travel_m: total travel of the right wheel.
    """

    x_m: float
    y_m: float
    yaw_rad: float
    v_mps: float
    omega_rps: float
    left_travel_m: float
    right_travel_m: float

    def interpolate(self, other: RobotState, fraction: float) -> RobotState:
        """The state a ``fraction`` of the way to ``other`` (linear)."""
        f = fraction
        return RobotState(
            *(
                a + f * (b - a)
                for a, b in zip(dataclasses.astuple(self), dataclasses.astuple(other), strict=True)
            )
        )


class Kobuki:
    """The base, stepped at a fixed physics rate.

    Args:
        params: limits and geometry.
        world_map: obstacles for collisions.
        x_m: start position x.
        y_m: start position y.
        yaw_rad: start heading.
        rng: seeded generator (wheel slip).
    """

    def __init__(
        self,
        params: RobotParams,
        world_map: MapSpec,
        x_m: float,
        y_m: float,
        yaw_rad: float,
        rng: np.random.Generator,
    ) -> None:
        self.params = params
        self._map = world_map
        self._segments = world_map.segments()
        self._rng = rng
        self.state = RobotState(x_m, y_m, yaw_rad, 0.0, 0.0, 0.0, 0.0)
        self._smoothed_v = 0.0
        self._smoothed_omega = 0.0
        self._command = (0.0, 0.0)
        self._command_time_s = -math.inf
        self._pending: list[tuple[float, float, float]] = []
        self._slip_left = 0.0
        self._slip_right = 0.0
        self.collisions = 0
        self.in_contact = False

    def command(self, t_s: float, v_mps: float, omega_rps: float) -> None:
        """A velocity command published at ``t_s``; the base acts on it after its latency."""
        self._pending.append((t_s + self.params.command_latency_s, v_mps, omega_rps))

    def step(self, t_s: float, dt_s: float, person_xy: tuple[float, float] | None) -> RobotState:
        """Advance from ``t_s`` by ``dt_s``; ``person_xy`` is an obstacle too (None: no person)."""
        p = self.params
        while self._pending and self._pending[0][0] <= t_s:
            _, v, omega = self._pending.pop(0)
            self._command = (v, omega)
            self._command_time_s = t_s
        if t_s - self._command_time_s > p.cmd_timeout_s:
            self._command = (0.0, 0.0)
        target_v = max(-p.max_linear_mps, min(p.max_linear_mps, self._command[0]))
        target_omega = max(-p.max_angular_rps, min(p.max_angular_rps, self._command[1]))
        step_v = p.accel_linear_mps2 * dt_s
        step_omega = p.accel_angular_rps2 * dt_s
        self._smoothed_v += max(-step_v, min(step_v, target_v - self._smoothed_v))
        self._smoothed_omega += max(-step_omega, min(step_omega, target_omega - self._smoothed_omega))
        lag = min(1.0, dt_s / p.motor_time_constant_s)
        st = self.state
        v = st.v_mps + lag * (self._smoothed_v - st.v_mps)
        omega = st.omega_rps + lag * (self._smoothed_omega - st.omega_rps)
        yaw_mid = st.yaw_rad + 0.5 * omega * dt_s
        x = st.x_m + v * math.cos(yaw_mid) * dt_s
        y = st.y_m + v * math.sin(yaw_mid) * dt_s
        yaw = st.yaw_rad + omega * dt_s
        blocked = self._blocked(x, y, person_xy)
        if blocked:
            if not self.in_contact:
                self.collisions += 1
            self.in_contact = True
            x, y = st.x_m, st.y_m
            v = 0.0
            self._smoothed_v = 0.0
        else:
            self.in_contact = False
        # wheels: left/right travel from the executed motion, with slowly varying slip
        self._slip_left += (-self._slip_left / 0.5) * dt_s + p.wheel_slip_sigma * math.sqrt(
            dt_s
        ) * self._rng.standard_normal()
        self._slip_right += (-self._slip_right / 0.5) * dt_s + p.wheel_slip_sigma * math.sqrt(
            dt_s
        ) * self._rng.standard_normal()
        half_base = 0.5 * p.wheel_base_m
        left = (v - omega * half_base) * dt_s * (1.0 + self._slip_left)
        right = (v + omega * half_base) * dt_s * (1.0 + self._slip_right)
        self.state = RobotState(x, y, yaw, v, omega, st.left_travel_m + left, st.right_travel_m + right)
        return self.state

    def _blocked(self, x: float, y: float, person_xy: tuple[float, float] | None) -> bool:
        radius = self.params.radius_m
        if (
            person_xy is not None
            and math.hypot(x - person_xy[0], y - person_xy[1]) < radius + PERSON_RADIUS_M
        ):
            return True
        return bool(self._map.clearance(np.array([[x, y]]))[0] < radius)


@dataclasses.dataclass(frozen=True)
class OdometrySample:
    """One odometry message's content.

    Attributes:
        t_s: simulation time of the sample.
        x_m: integrated pose x in the odom frame.
        y_m: integrated pose y.
        yaw_rad: integrated heading.
        v_mps: twist linear.x (base frame).
        omega_rps: twist angular.z.
    """

    t_s: float
    x_m: float
    y_m: float
    yaw_rad: float
    v_mps: float
    omega_rps: float


class WheelOdometry:
    """Wheel odometry from encoder ticks, sampled at the base's rate.

    Args:
        params: wheel geometry and encoder resolution.
    """

    def __init__(self, params: RobotParams) -> None:
        self._metres_per_tick = 2.0 * math.pi * params.wheel_radius_m / params.ticks_per_rev
        self._wheel_base = params.wheel_base_m
        self._last: tuple[float, int, int] | None = None
        self._pose = (0.0, 0.0, 0.0)

    def sample(self, t_s: float, state: RobotState) -> OdometrySample:
        """The odometry message for the wheel travel in ``state`` at ``t_s``."""
        left_ticks = math.floor(state.left_travel_m / self._metres_per_tick)
        right_ticks = math.floor(state.right_travel_m / self._metres_per_tick)
        if self._last is None:
            self._last = (t_s, left_ticks, right_ticks)
            return OdometrySample(t_s, *self._pose, 0.0, 0.0)
        last_t, last_left, last_right = self._last
        dt = max(t_s - last_t, 1e-6)
        left = (left_ticks - last_left) * self._metres_per_tick
        right = (right_ticks - last_right) * self._metres_per_tick
        distance = 0.5 * (left + right)
        turn = (right - left) / self._wheel_base
        x, y, yaw = self._pose
        x += distance * math.cos(yaw + 0.5 * turn)
        y += distance * math.sin(yaw + 0.5 * turn)
        yaw += turn
        self._pose = (x, y, yaw)
        self._last = (t_s, left_ticks, right_ticks)
        return OdometrySample(t_s, x, y, yaw, distance / dt, turn / dt)
