"""enavi-teleop's core: joystick values in, velocity commands and button actions out. No ROS here.

The operator drives only while holding the deadman (``enable_button``). :class:`TeleopCore` is fed
every ``sensor_msgs/Joy`` message (:meth:`TeleopCore.on_joy`) and asked once per publish period
what to send (:meth:`TeleopCore.tick`):

- deadman held on a live joystick: a command from the sticks, every period;
- deadman released, or the joystick gone quiet for ``joy_timeout_s``: one zero, then nothing
  (silence means stop to the Kobuki, whose own ``cmd_vel_timeout_sec`` halts it, and leaves the
  base to the policy);
- a heartbeat for ``/enavi_teleop/active`` every period while the joystick is live (true while
  the deadman is held), and none while it is not: the policy node reads a missing heartbeat as a
  lost operator link (see README, "Driving").

Sticks: axis value in [-1, 1] (the ``joy`` convention: forward and left positive), dead zone
removed and the rest rescaled so the output starts at 0 at the dead zone's edge, then expo
``(1 - expo) x + expo x^3`` for fine control near the centre, then times the scale (m/s, rad/s),
or the turbo scale while the turbo button is held. Changes are limited to the acceleration and
deceleration limits; the release zero is not (it is a stop).

Buttons act on presses only (released -> pressed between two Joy messages); the first message
after start-up or after a joystick loss sets the baseline, so a button held while the pad
reconnects does nothing. Enabling the policy needs the deadman held too (by default), so the
hand-over is deliberate: hold the deadman, press enable, release the deadman.

Indices out of the message's range read as 0 (axes) and not pressed (buttons); NaN axis values
read as 0. Both are reported by :meth:`TeleopCore.layout_problem`, and counted
(``joy_messages_not_fitting``, ``joy_axes_not_finite``).
"""

from __future__ import annotations

import dataclasses
import enum
import math
from collections.abc import Sequence

from enavi_common.cli import EnaviError
from enavi_common.driving import ZERO, Velocity, acceleration_limit, slew_velocity
from enavi_common.node_support import check_parameters, parameter

__all__ = [
    "ButtonAction",
    "ButtonPress",
    "TeleopConfig",
    "TeleopCore",
    "TeleopError",
    "TickResult",
    "axis_value",
    "button_pressed",
    "shape_axis",
]


class TeleopError(EnaviError):
    """A teleop configuration or device problem a user can act on."""


class ButtonAction(enum.Enum):
    """What a configured button asks for."""

    START_EPISODE = "start_episode"
    STOP_EPISODE = "stop_episode"
    ENABLE_POLICY = "enable_policy"
    DISABLE_POLICY = "disable_policy"


@dataclasses.dataclass(frozen=True)
class ButtonPress:
    """A button action requested by a press; ``refused`` says why it must not be carried out."""

    action: ButtonAction
    refused: str | None = None


@dataclasses.dataclass(frozen=True)
class TickResult:
    """What to publish this period.

    Attributes:
        command: the velocity to publish, or None to publish nothing.
        heartbeat: the value for ``/enavi_teleop/active`` (deadman held), or None to publish
            nothing (joystick not live).
    """

    command: Velocity | None
    heartbeat: bool | None


_BUTTON_FIELDS = {
    "start_episode_button": ButtonAction.START_EPISODE,
    "stop_episode_button": ButtonAction.STOP_EPISODE,
    "enable_policy_button": ButtonAction.ENABLE_POLICY,
    "disable_policy_button": ButtonAction.DISABLE_POLICY,
}
_MAX_INDEX = 63


@dataclasses.dataclass(frozen=True)
class TeleopConfig:
    """The mapping from a joystick to commands; every field is a ROS parameter of enavi-teleop.

    The defaults are the Linux joystick layout of an Xbox 360/One pad on the ``xpad`` driver
    (``params/teleop_xbox.yaml``). Button and axis indices are those of ``sensor_msgs/Joy``;
    ``-1`` switches an optional button off.
    """

    publish_rate_hz: float = parameter(
        30.0, "rate of the command timer while the deadman is held, Hz", greater_than=0, maximum=200
    )
    joy_timeout_s: float = parameter(
        0.5,
        "no Joy message for this long: the joystick is lost (one zero, heartbeat stops), s",
        greater_than=0,
        maximum=10,
    )
    enable_button: int = parameter(
        4, "deadman button index: commands only while held", minimum=0, maximum=_MAX_INDEX
    )
    turbo_button: int = parameter(
        5, "button index for the turbo scales while held; -1: none", minimum=-1, maximum=_MAX_INDEX
    )
    axis_linear: int = parameter(
        1, "axis index for forward speed (positive forward)", minimum=0, maximum=_MAX_INDEX
    )
    axis_angular: int = parameter(
        3, "axis index for turn rate (positive left)", minimum=0, maximum=_MAX_INDEX
    )
    scale_linear_mps: float = parameter(
        0.3, "forward speed at full stick, m/s (negative flips the axis)", minimum=-2.0, maximum=2.0
    )
    scale_angular_rps: float = parameter(
        1.0, "turn rate at full stick, rad/s (negative flips the axis)", minimum=-6.0, maximum=6.0
    )
    turbo_scale_linear_mps: float = parameter(
        0.6, "forward speed at full stick with turbo held, m/s", minimum=-2.0, maximum=2.0
    )
    turbo_scale_angular_rps: float = parameter(
        1.8, "turn rate at full stick with turbo held, rad/s", minimum=-6.0, maximum=6.0
    )
    dead_zone: float = parameter(
        0.1, "stick deflection (fraction of full) that reads as zero", minimum=0.0, maximum=0.9
    )
    expo: float = parameter(0.3, "expo curve: 0 linear, 1 cubic", minimum=0.0, maximum=1.0)
    max_linear_accel_mps2: float = acceleration_limit("max_linear_accel_mps2", 0.6)
    max_linear_decel_mps2: float = acceleration_limit("max_linear_decel_mps2", 1.2)
    max_angular_accel_rps2: float = acceleration_limit("max_angular_accel_rps2", 4.0)
    max_angular_decel_rps2: float = acceleration_limit("max_angular_decel_rps2", 6.0)
    start_episode_button: int = parameter(
        0, "button index that starts a recorder episode; -1: none", minimum=-1, maximum=_MAX_INDEX
    )
    stop_episode_button: int = parameter(
        1, "button index that stops the recorder episode; -1: none", minimum=-1, maximum=_MAX_INDEX
    )
    enable_policy_button: int = parameter(
        7, "button index that enables the policy node; -1: none", minimum=-1, maximum=_MAX_INDEX
    )
    disable_policy_button: int = parameter(
        6, "button index that disables the policy node; -1: none", minimum=-1, maximum=_MAX_INDEX
    )
    enable_policy_needs_deadman: bool = parameter(
        True, "the enable-policy button works only while the deadman is held"
    )

    def __post_init__(self) -> None:
        """Refuse out-of-range values and buttons or axes given two jobs."""
        check_parameters(self, TeleopError)
        if self.axis_linear == self.axis_angular:
            msg = (
                f"parameter axis_angular = {self.axis_angular}: the same axis as axis_linear; "
                "give each its own axis"
            )
            raise TeleopError(msg)
        owners: dict[int, str] = {}
        for name in ["enable_button", "turbo_button", *_BUTTON_FIELDS]:
            index = getattr(self, name)
            if index < 0:
                continue
            if index in owners:
                msg = f"parameter {name} = {index}: button {index} is already {owners[index]}"
                raise TeleopError(msg)
            owners[index] = name

    @property
    def period_s(self) -> float:
        """The publish period, s."""
        return 1.0 / self.publish_rate_hz


def axis_value(axes: Sequence[float], index: int) -> float:
    """Axis ``index`` of a Joy message, clipped to [-1, 1]; 0 when out of range or not a number."""
    if not 0 <= index < len(axes):
        return 0.0
    value = float(axes[index])
    if not math.isfinite(value):
        return 0.0
    return min(1.0, max(-1.0, value))


def button_pressed(buttons: Sequence[int], index: int) -> bool:
    """Whether button ``index`` of a Joy message is pressed; False when out of range or -1."""
    return 0 <= index < len(buttons) and buttons[index] != 0


def shape_axis(value: float, dead_zone: float, expo: float) -> float:
    """Dead zone removed (output continuous from 0 at its edge), then the expo curve.

    Args:
        value: stick deflection in [-1, 1].
        dead_zone: deflection below which the output is 0, in [0, 1).
        expo: 0 keeps the response linear, 1 makes it cubic.

    Returns:
        The shaped deflection in [-1, 1], same sign as ``value``.
    """
    magnitude = abs(value)
    if magnitude <= dead_zone:
        return 0.0
    magnitude = (magnitude - dead_zone) / (1.0 - dead_zone)
    magnitude = (1.0 - expo) * magnitude + expo * magnitude**3
    return math.copysign(min(1.0, magnitude), value)


class TeleopCore:
    """The teleop state machine; one instance per node, fed from one thread.

    Times are seconds on one monotonic clock (the node's), passed in by the caller.
    """

    def __init__(self, config: TeleopConfig) -> None:
        self.config = config
        self._axes: tuple[float, ...] = ()
        self._buttons: tuple[int, ...] = ()
        self._previous_buttons: tuple[int, ...] | None = None
        self._last_joy_s: float | None = None
        self._last_tick_s: float | None = None
        self._driving = False
        self._command = ZERO
        self.joy_messages = 0
        """Joy messages received."""
        self.joy_messages_not_fitting = 0
        """Joy messages too short for a configured axis or button (those read as 0, not pressed)."""
        self.joy_axes_not_finite = 0
        """Joy messages whose stick axis (linear or angular) was NaN or infinite (read as 0)."""

    def joystick_live(self, now_s: float) -> bool:
        """Whether a Joy message arrived within ``joy_timeout_s`` of ``now_s``."""
        return self._last_joy_s is not None and now_s - self._last_joy_s <= self.config.joy_timeout_s

    def deadman_held(self, now_s: float) -> bool:
        """Whether the deadman is held on a live joystick."""
        return self.joystick_live(now_s) and button_pressed(self._buttons, self.config.enable_button)

    @property
    def driving(self) -> bool:
        """Whether the last tick published a command from the sticks."""
        return self._driving

    def on_joy(self, axes: Sequence[float], buttons: Sequence[int], now_s: float) -> list[ButtonPress]:
        """Take one Joy message; return the button actions it asks for (presses only).

        Args:
            axes: ``Joy.axes``.
            buttons: ``Joy.buttons``.
            now_s: arrival time, s.

        Returns:
            One :class:`ButtonPress` per configured button that went from released to pressed.
        """
        if not self.joystick_live(now_s):
            self._previous_buttons = None  # a new baseline after start-up or a loss
        self._axes = tuple(axes)
        self._buttons = tuple(int(b) for b in buttons)
        self._last_joy_s = now_s
        self.joy_messages += 1
        if self.layout_problem() is not None:
            self.joy_messages_not_fitting += 1
        cfg = self.config
        if any(
            0 <= index < len(self._axes) and not math.isfinite(float(self._axes[index]))
            for index in (cfg.axis_linear, cfg.axis_angular)
        ):
            self.joy_axes_not_finite += 1
        previous = self._previous_buttons
        self._previous_buttons = self._buttons
        if previous is None:
            return []
        presses = []
        for name, action in _BUTTON_FIELDS.items():
            index = getattr(self.config, name)
            if button_pressed(self._buttons, index) and not button_pressed(previous, index):
                refused = None
                if (
                    action is ButtonAction.ENABLE_POLICY
                    and self.config.enable_policy_needs_deadman
                    and not button_pressed(self._buttons, self.config.enable_button)
                ):
                    refused = "hold the deadman while pressing enable-policy"
                presses.append(ButtonPress(action, refused))
        return presses

    def target(self) -> Velocity:
        """The command the sticks ask for now, before the acceleration limits."""
        cfg = self.config
        turbo = button_pressed(self._buttons, cfg.turbo_button)
        linear_scale = cfg.turbo_scale_linear_mps if turbo else cfg.scale_linear_mps
        angular_scale = cfg.turbo_scale_angular_rps if turbo else cfg.scale_angular_rps
        linear = shape_axis(axis_value(self._axes, cfg.axis_linear), cfg.dead_zone, cfg.expo)
        angular = shape_axis(axis_value(self._axes, cfg.axis_angular), cfg.dead_zone, cfg.expo)
        return Velocity(linear * linear_scale, angular * angular_scale)

    def tick(self, now_s: float) -> TickResult:
        """Decide what to publish this period.

        Args:
            now_s: the time of this tick, s.

        Returns:
            The command (None: publish nothing) and the heartbeat (None: publish nothing).
        """
        cfg = self.config
        live = self.joystick_live(now_s)
        if not live:
            self._previous_buttons = None
        held = live and button_pressed(self._buttons, cfg.enable_button)
        previous_tick_s, self._last_tick_s = self._last_tick_s, now_s
        heartbeat = held if live else None
        if held:
            if not self._driving or previous_tick_s is None:
                dt_s = cfg.period_s
            else:  # a late tick may not buy a larger step than two periods' worth
                dt_s = min(max(now_s - previous_tick_s, 0.0), 2.0 * cfg.period_s)
            wanted = self.target()
            self._command = slew_velocity(self._command, wanted, cfg, dt_s)
            self._driving = True
            return TickResult(self._command, heartbeat)
        return TickResult(self._stop(), heartbeat)

    def shutdown(self) -> Velocity | None:
        """The last command before the node goes away: one zero if it was driving, else None."""
        return self._stop()

    def _stop(self) -> Velocity | None:
        self._command = ZERO
        if self._driving:
            self._driving = False
            return ZERO
        return None

    def layout_problem(self) -> str | None:
        """Why the configured indices do not fit the last Joy message, or None when they do."""
        cfg = self.config
        problems = [
            f"{name} = {getattr(cfg, name)} but the Joy message has {len(self._axes)} axes"
            for name in ("axis_linear", "axis_angular")
            if getattr(cfg, name) >= len(self._axes)
        ]
        problems += [
            f"{name} = {getattr(cfg, name)} but the Joy message has {len(self._buttons)} buttons"
            for name in ("enable_button", "turbo_button", *_BUTTON_FIELDS)
            if getattr(cfg, name) >= len(self._buttons)
        ]
        return "; ".join(problems) or None
