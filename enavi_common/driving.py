"""The base-driving contract both drivers of the base share (enavi-teleop, enavi-policy-node). No ROS.

A command is a :class:`Velocity` (REP-103: x forward, yaw left-positive); :data:`ZERO` stops the
base. Commands are clipped to their speed limits with :func:`clamp_velocity` and changed at most
at the acceleration limits with :func:`slew_velocity` (per axis :func:`slew`: a growing magnitude
by the acceleration limit, a shrinking one by the deceleration limit); both drivers' configurations
declare the four limits as parameters with :func:`acceleration_limit`. The ROS side (the command
QoS, the Twist message, the last zero at shutdown) is :mod:`enavi_common.driving_node`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Protocol

from enavi_common.node_support import parameter

__all__ = [
    "ACCELERATION_LIMIT_NAMES",
    "ZERO",
    "AccelerationLimits",
    "Velocity",
    "acceleration_limit",
    "clamp_velocity",
    "slew",
    "slew_velocity",
]


@dataclasses.dataclass(frozen=True)
class Velocity:
    """A planar velocity command (REP-103: x forward, yaw left-positive)."""

    linear_mps: float = 0.0
    angular_rps: float = 0.0


ZERO = Velocity()
"""The stop command."""


class AccelerationLimits(Protocol):
    """What :func:`slew_velocity` reads: the four limits, as both drivers' configurations name them."""

    @property
    def max_linear_accel_mps2(self) -> float:
        """Largest increase of |forward speed|, m/s^2."""

    @property
    def max_linear_decel_mps2(self) -> float:
        """Largest decrease of |forward speed| while driving, m/s^2."""

    @property
    def max_angular_accel_rps2(self) -> float:
        """Largest increase of |turn rate|, rad/s^2."""

    @property
    def max_angular_decel_rps2(self) -> float:
        """Largest decrease of |turn rate| while driving, rad/s^2."""


_ACCELERATION_LIMITS = {
    "max_linear_accel_mps2": "largest increase of |forward speed|, m/s^2",
    "max_linear_decel_mps2": "largest decrease of |forward speed| while driving, m/s^2",
    "max_angular_accel_rps2": "largest increase of |turn rate|, rad/s^2",
    "max_angular_decel_rps2": "largest decrease of |turn rate| while driving, rad/s^2",
}
_LARGEST_LIMIT = 100.0  # per second squared; far beyond any base, small enough to catch a typo

ACCELERATION_LIMIT_NAMES = tuple(_ACCELERATION_LIMITS)
"""The four fields :class:`AccelerationLimits` reads, in the order the configurations list them."""


def acceleration_limit(name: str, default: float) -> Any:
    """The node parameter for one of the four acceleration limits (a dataclass field).

    Args:
        name: one of :data:`ACCELERATION_LIMIT_NAMES`, the field's own name.
        default: the driver's default, in the field's unit.

    Returns:
        A :func:`enavi_common.node_support.parameter` field, > 0 and <= 100.
    """
    return parameter(default, _ACCELERATION_LIMITS[name], greater_than=0, maximum=_LARGEST_LIMIT)


def slew(current: float, target: float, accel: float, decel: float, dt_s: float) -> float:
    """Move ``current`` towards ``target`` within the acceleration limits over ``dt_s``.

    Growing ``|value|`` is limited by ``accel``, shrinking it (towards zero, and down to zero
    before a sign change) by ``decel``, both per second.

    Args:
        current: the value now.
        target: the value wanted.
        accel: largest rate of increase of the magnitude, units/s.
        decel: largest rate of decrease of the magnitude, units/s.
        dt_s: time step, s (>= 0).

    Returns:
        The next value.
    """
    if target == current:
        return current
    if current != 0.0 and (target * current < 0.0 or abs(target) < abs(current)):
        stop_at = 0.0 if target * current < 0.0 else target
        step = decel * dt_s
        if abs(stop_at - current) > step:
            return current - math.copysign(step, current)
        return stop_at
    step = accel * dt_s
    return current + max(-step, min(step, target - current))


def slew_velocity(current: Velocity, target: Velocity, limits: AccelerationLimits, dt_s: float) -> Velocity:
    """The next command from ``current`` towards ``target``, each axis within its limits over ``dt_s``."""
    return Velocity(
        slew(
            current.linear_mps,
            target.linear_mps,
            limits.max_linear_accel_mps2,
            limits.max_linear_decel_mps2,
            dt_s,
        ),
        slew(
            current.angular_rps,
            target.angular_rps,
            limits.max_angular_accel_rps2,
            limits.max_angular_decel_rps2,
            dt_s,
        ),
    )


def clamp_velocity(velocity: Velocity, max_linear_mps: float, max_angular_rps: float) -> Velocity:
    """Clip each axis to its limit; NaN or infinite values become 0."""

    def clip(value: float, limit: float) -> float:
        if not math.isfinite(value):
            return 0.0
        return max(-limit, min(limit, value))

    return Velocity(clip(velocity.linear_mps, max_linear_mps), clip(velocity.angular_rps, max_angular_rps))
