"""The expert: a human teleoperator following the person with a joystick, watching the RGB feed.

What the operator does, at the joystick's rate:

- perceive: the person's distance and bearing as seen ``reaction_delay_s`` ago, misjudged by a
  slowly varying error; only while the person is in the camera's view (the operator drives from
  the first-person feed);
- decide: forward stick proportional to the distance error beyond ``target_distance_m`` plus a
  share of how fast the gap is opening (never backwards by more than a nudge), turn stick proportional to the bearing; when the person is out
  of view, no forward stick and a slow turn towards where they were last seen; a short look at
  obstacles right ahead slows down and steers away;
- act: the hand moves the stick with a first-order lag and a tremor (jitter); the joystick driver
  applies its dead zone (``|a| < deadzone`` reads 0, the rest is rescaled to reach 1);
- publish: ``sensor_msgs/Joy`` (axes, deadman button held) and the teleop's Twist computed from
  exactly those axes (``linear.x = axes[axis_linear] * scale_linear_mps``,
  ``angular.z = axes[axis_angular] * scale_angular_rps``), so /joy and /commands/velocity agree.

The angular command is thus explained by the person's bearing and the linear one by the distance,
through a delay and the hand's dynamics: the lesson the policies have to learn from images.
"""

from __future__ import annotations

import collections
import dataclasses
import math

import numpy as np

from enavi_sim.config import ExpertParams
from enavi_sim.maps import MapSpec

__all__ = ["JoyCommand", "Perception", "Teleoperator"]


@dataclasses.dataclass(frozen=True)
class Perception:
    """What the operator can see of the person at one instant.

    Attributes:
        t_s: simulation time.
        distance_m: distance from the camera to the person.
        bearing_rad: bearing of the person, left-positive.
        visible: the person is in the camera's view and not occluded.
    """

    t_s: float
    distance_m: float
    bearing_rad: float
    visible: bool


@dataclasses.dataclass(frozen=True)
class JoyCommand:
    """One joystick message and the Twist the teleop derives from it.

    Attributes:
        t_s: simulation time of the joystick reading.
        axes: the joystick's axes after the driver's dead zone, in [-1, 1].
        buttons: the joystick's buttons (deadman held).
        v_mps: the teleop's linear.x.
        omega_rps: the teleop's angular.z.
    """

    t_s: float
    axes: tuple[float, ...]
    buttons: tuple[int, ...]
    v_mps: float
    omega_rps: float


def apply_deadzone(value: float, deadzone: float) -> float:
    """The joystick driver's dead zone: small deflections read 0, the rest is rescaled to [-1, 1]."""
    if abs(value) < deadzone:
        return 0.0
    return math.copysign((abs(value) - deadzone) / (1.0 - deadzone), value)


class Teleoperator:
    """The human-like expert.

    Args:
        params: the operator's habits and the joystick mapping.
        world_map: the map (for a look at obstacles right ahead).
        rng: seeded generator (misjudgement, tremor).
    """

    def __init__(self, params: ExpertParams, world_map: MapSpec, rng: np.random.Generator) -> None:
        self.params = params
        self._map = world_map
        self._rng = rng
        self._history: collections.deque[Perception] = collections.deque()
        self._stick = [0.0, 0.0]  # linear, angular (intended deflection)
        self._bearing_error = 0.0
        self._distance_error = 0.0
        self._last_seen_bearing = 0.0
        self._last_t: float | None = None

    def observe(self, perception: Perception) -> None:
        """Record what is in view now (the operator reacts to it after the delay)."""
        self._history.append(perception)
        horizon = perception.t_s - self.params.reaction_delay_s - 1.0
        while len(self._history) > 2 and self._history[1].t_s < horizon:
            self._history.popleft()

    def _perceived(self, t_s: float) -> Perception | None:
        wanted = t_s - self.params.reaction_delay_s
        seen = None
        for item in self._history:
            if item.t_s <= wanted:
                seen = item
            else:
                break
        return seen

    def act(self, t_s: float, robot_pose: tuple[float, float, float]) -> JoyCommand:
        """Move the stick for the joystick reading at ``t_s``; ``robot_pose`` is (x, y, yaw)."""
        p = self.params
        rng = self._rng
        dt = 1.0 / p.joy_rate_hz if self._last_t is None else max(t_s - self._last_t, 1e-4)
        self._last_t = t_s
        self._bearing_error += (
            -self._bearing_error / 1.5 * dt
            + p.perception_noise_rad * math.sqrt(2 * dt / 1.5) * rng.standard_normal()
        )
        self._distance_error += (
            -self._distance_error / 2.0 * dt
            + p.perception_noise_fraction * math.sqrt(dt) * rng.standard_normal()
        )
        seen = self._perceived(t_s)
        if seen is not None and seen.visible:
            bearing = seen.bearing_rad + self._bearing_error
            distance = seen.distance_m * (1.0 + self._distance_error)
            self._last_seen_bearing = bearing
            # how fast the gap opens, judged over the last half second of what was seen
            earlier = self._perceived(t_s - 0.5)
            opening = 0.0
            if earlier is not None and earlier.visible and seen.t_s > earlier.t_s:
                opening = (seen.distance_m - earlier.distance_m) / (seen.t_s - earlier.t_s)
            want_v = p.gain_linear_per_m * (distance - p.target_distance_m) + p.gain_opening * opening
            want_v = max(want_v, -0.1)
            want_omega = p.gain_angular_per_rad * bearing
        else:
            want_v = 0.0
            want_omega = (
                math.copysign(p.search_rate_rps, self._last_seen_bearing) if seen is not None else 0.0
            )
        want_v, want_omega = self._mind_obstacles(robot_pose, want_v, want_omega)
        intended = (want_v / p.scale_linear_mps, want_omega / p.scale_angular_rps)
        follow = min(1.0, dt / p.stick_time_constant_s)
        axes = [0.0] * p.axes_count
        for k, target in enumerate(intended):
            self._stick[k] += follow * (max(-1.0, min(1.0, target)) - self._stick[k])
            deflection = self._stick[k] + p.jitter * rng.standard_normal()
            deflection = max(-1.0, min(1.0, deflection))
            # the driver reports 16-bit axes
            axes[p.axis_linear if k == 0 else p.axis_angular] = (
                round(apply_deadzone(deflection, p.deadzone) * 32767.0) / 32767.0
            )
        buttons = [0] * p.buttons_count
        buttons[p.deadman_button] = 1
        v = axes[p.axis_linear] * p.scale_linear_mps
        omega = axes[p.axis_angular] * p.scale_angular_rps
        return JoyCommand(t_s=t_s, axes=tuple(axes), buttons=tuple(buttons), v_mps=v, omega_rps=omega)

    def _mind_obstacles(
        self, pose: tuple[float, float, float], v: float, omega: float
    ) -> tuple[float, float]:
        x, y, yaw = pose
        probes = []
        for lateral in (0.22, -0.22):
            probes.append(
                (
                    x + 0.45 * math.cos(yaw) - lateral * math.sin(yaw),
                    y + 0.45 * math.sin(yaw) + lateral * math.cos(yaw),
                )
            )
        left, right = self._map.clearance(np.asarray(probes))
        nearest = min(left, right)
        if nearest < 0.35 and v > 0:
            v *= max(0.0, (nearest - 0.15) / 0.2)
            omega += 0.8 if left > right else -0.8
        return v, omega
