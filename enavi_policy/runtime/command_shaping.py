"""What the policy node may send to the base, and when. Pure: no ROS, no model, only time and numbers.

:class:`PolicyCommandCore` decides every command the policy node publishes. It is fed the policy's
actions (:meth:`~PolicyCommandCore.on_action`, with the time the observation behind each one
arrived), teleop's heartbeat (:meth:`~PolicyCommandCore.on_teleop_state`) and enable requests
(:meth:`~PolicyCommandCore.set_enabled`), and asked what to publish (:meth:`~PolicyCommandCore.step`)
when a new action is ready and on every tick of the node's fixed-rate timer. The rules:

- Disabled (the start state unless ``start_enabled``): publish nothing. Disabling while driving
  publishes one zero.
- Observation stale (the newest action's observation arrived more than ``observation_timeout_s``
  ago, or no action yet): publish zero every period. Zero is immediate, not ramped: the policy is
  blind. The first tick that finds the observation stale while the last command moved the robot
  sends the zero at once, even if that tick comes early after the previous command (a tick late
  by a few ms, the next early, used to skip it and delay the zero by a period).
- Fresh action: clamp to ``max_linear_mps`` / ``max_angular_rps`` (NaN or infinite outputs become
  zero), optionally smooth (first-order low-pass, ``smoothing_time_constant_s``), then limit the
  acceleration and deceleration per axis; publish it when it is new and repeat it on any tick
  that finds nothing published for most of a period.
- Teleop (see :class:`TeleopGate`): while the operator holds the deadman, and for
  ``teleop_holdoff_s`` after the release, publish nothing — not even a zero, teleop is driving.
  Afterwards the command ramps up from zero again. With ``require_teleop`` the policy drives only
  while teleop's heartbeat is fresh: it cannot be enabled without one, and when the heartbeat
  stops (teleop died, or its joystick went quiet) it disables itself with one zero and stays
  disabled until enabled again.
- Shutdown while driving: one zero.

Every path out of "driving" therefore ends in either a zero from this core, or teleop in control.
"""

from __future__ import annotations

import dataclasses
import enum

from enavi_common.cli import EnaviError
from enavi_common.driving import ZERO, Velocity, acceleration_limit, clamp_velocity, slew_velocity
from enavi_common.node_support import check_parameters, parameter

__all__ = [
    "CommandConfig",
    "CommandShaper",
    "Decision",
    "EnableResult",
    "GateState",
    "Mode",
    "PolicyCommandCore",
    "PolicyCommandError",
    "TeleopGate",
]

_REPEAT_AFTER_PERIODS = 0.9  # a tick repeats the command when nothing went out for this long


class PolicyCommandError(EnaviError):
    """A refused command-shaping parameter."""


@dataclasses.dataclass(frozen=True)
class CommandConfig:
    """Limits and timing of the policy's commands; every field is a parameter of enavi-policy-node."""

    publish_rate_hz: float = parameter(
        30.0, "rate of the command timer (repeats and zeros), Hz", greater_than=0, maximum=200
    )
    observation_timeout_s: float = parameter(
        0.2,
        "an action whose observation is older than this is not used: zero instead, s",
        greater_than=0,
        maximum=5,
    )
    max_linear_mps: float = parameter(0.5, "largest |forward speed| sent, m/s", greater_than=0, maximum=2)
    max_angular_rps: float = parameter(1.5, "largest |turn rate| sent, rad/s", greater_than=0, maximum=6)
    max_linear_accel_mps2: float = acceleration_limit("max_linear_accel_mps2", 0.8)
    max_linear_decel_mps2: float = acceleration_limit("max_linear_decel_mps2", 1.5)
    max_angular_accel_rps2: float = acceleration_limit("max_angular_accel_rps2", 4.0)
    max_angular_decel_rps2: float = acceleration_limit("max_angular_decel_rps2", 6.0)
    smoothing_time_constant_s: float = parameter(
        0.0, "first-order low-pass on the actions, s; 0 switches it off", minimum=0, maximum=5
    )
    start_enabled: bool = parameter(
        False,
        "enabled from the start, no ~/enable call needed (with require_teleop: silent until a heartbeat)",
    )
    require_teleop: bool = parameter(
        True, "drive only while enavi-teleop's heartbeat is fresh; disable when it stops"
    )
    teleop_timeout_s: float = parameter(
        0.5, "teleop heartbeat older than this: teleop is gone, s", greater_than=0, maximum=10
    )
    teleop_holdoff_s: float = parameter(
        0.5, "stay silent this long after the deadman is released, s", minimum=0, maximum=10
    )

    def __post_init__(self) -> None:
        """Refuse values out of range."""
        check_parameters(self, PolicyCommandError)

    @property
    def period_s(self) -> float:
        """The timer period, s."""
        return 1.0 / self.publish_rate_hz


class CommandShaper:
    """Clamp, smooth and rate-limit a stream of targets; :meth:`reset` puts it back at rest."""

    def __init__(self, config: CommandConfig) -> None:
        self.config = config
        self.current = ZERO
        """The last command produced."""
        self._smoothed: Velocity | None = None

    def reset(self) -> None:
        """Back to rest: the next command ramps up from zero."""
        self.current = ZERO
        self._smoothed = None

    def step(self, target: Velocity, dt_s: float) -> Velocity:
        """The next command towards ``target``, ``dt_s`` after the previous one.

        Args:
            target: what the policy asks for, in physical units.
            dt_s: time since the previous command, s.

        Returns:
            The command to send.
        """
        cfg = self.config
        wanted = clamp_velocity(target, cfg.max_linear_mps, cfg.max_angular_rps)
        if cfg.smoothing_time_constant_s > 0.0:
            if self._smoothed is None:
                self._smoothed = wanted
            else:
                alpha = dt_s / (cfg.smoothing_time_constant_s + dt_s)
                self._smoothed = Velocity(
                    self._smoothed.linear_mps + alpha * (wanted.linear_mps - self._smoothed.linear_mps),
                    self._smoothed.angular_rps + alpha * (wanted.angular_rps - self._smoothed.angular_rps),
                )
            wanted = self._smoothed
        self.current = slew_velocity(self.current, wanted, cfg, dt_s)
        return self.current


class GateState(enum.Enum):
    """Whether teleop lets the policy drive."""

    CLEAR = "clear"
    """No teleop claim: the policy may drive."""
    TELEOP_ACTIVE = "teleop active"
    """The operator holds the deadman."""
    TELEOP_HOLDOFF = "teleop hold-off"
    """The deadman was released less than ``teleop_holdoff_s`` ago."""
    WAITING_FOR_TELEOP = "waiting for teleop"
    """``require_teleop`` and no heartbeat has arrived yet."""
    TELEOP_LOST = "teleop lost"
    """``require_teleop`` and the heartbeat stopped."""


class TeleopGate:
    """Teleop's heartbeat (``/enavi_teleop/active``) turned into a permission to drive.

    Args:
        timeout_s: a heartbeat older than this is stale.
        holdoff_s: silence kept after the deadman's release.
        required: whether a fresh heartbeat is needed to drive at all.
    """

    def __init__(self, *, timeout_s: float, holdoff_s: float, required: bool) -> None:
        self.timeout_s = timeout_s
        self.holdoff_s = holdoff_s
        self.required = required
        self._last_message_s: float | None = None
        self._active = False
        self._released_s: float | None = None

    def on_state(self, active: bool, now_s: float) -> None:
        """Take one heartbeat: ``active`` is true while the deadman is held."""
        if self._active and not active:
            self._released_s = now_s
        if active:
            self._released_s = None
        self._active = active
        self._last_message_s = now_s

    def heartbeat_age_s(self, now_s: float) -> float | None:
        """Seconds since the last heartbeat, or None if none came."""
        return None if self._last_message_s is None else now_s - self._last_message_s

    def state(self, now_s: float) -> GateState:
        """The gate at ``now_s``."""
        age_s = self.heartbeat_age_s(now_s)
        if age_s is None:
            return GateState.WAITING_FOR_TELEOP if self.required else GateState.CLEAR
        fresh = age_s <= self.timeout_s
        if not fresh:
            if self.required:
                return GateState.TELEOP_LOST
            # Not required: a claim that stopped being confirmed ends at the timeout.
            if self._active:
                ended_s = self._last_message_s + self.timeout_s  # type: ignore[operator]
                return GateState.TELEOP_HOLDOFF if now_s - ended_s < self.holdoff_s else GateState.CLEAR
        if self._active and fresh:
            return GateState.TELEOP_ACTIVE
        if self._released_s is not None and now_s - self._released_s < self.holdoff_s:
            return GateState.TELEOP_HOLDOFF
        return GateState.CLEAR


class Mode(enum.Enum):
    """What the policy node is doing, as reported on /diagnostics."""

    DISABLED = "disabled"
    DRIVING = "driving"
    OBSERVATION_STALE = "observation stale: sending zero"
    TELEOP_ACTIVE = "silent: teleop active"
    TELEOP_HOLDOFF = "silent: teleop hold-off"
    WAITING_FOR_TELEOP = "silent: waiting for the teleop heartbeat"


@dataclasses.dataclass(frozen=True)
class Decision:
    """The outcome of one :meth:`PolicyCommandCore.step`.

    Attributes:
        command: what to publish now; None: publish nothing.
        mode: the state the core is in.
        observation_time_s: arrival time of the observation behind ``command`` when the command
            answers a new action (for latency statistics), else None.
        note: a one-line event worth logging (e.g. "teleop heartbeat lost: policy disabled").
    """

    command: Velocity | None
    mode: Mode
    observation_time_s: float | None = None
    note: str | None = None


@dataclasses.dataclass(frozen=True)
class EnableResult:
    """The answer to an enable or disable request (the ``~/enable`` service's response)."""

    accepted: bool
    message: str
    command: Velocity | None = None
    """A zero to publish at once (disabling while driving), else None."""


@dataclasses.dataclass(frozen=True)
class _Action:
    velocity: Velocity
    observation_time_s: float


_GATE_MODES = {
    GateState.TELEOP_ACTIVE: Mode.TELEOP_ACTIVE,
    GateState.TELEOP_HOLDOFF: Mode.TELEOP_HOLDOFF,
    GateState.WAITING_FOR_TELEOP: Mode.WAITING_FOR_TELEOP,
}


class PolicyCommandCore:
    """The policy node's command state machine; fed from one thread, times in seconds.

    Args:
        config: limits and timing.
    """

    def __init__(self, config: CommandConfig) -> None:
        self.config = config
        self.shaper = CommandShaper(config)
        self.gate = TeleopGate(
            timeout_s=config.teleop_timeout_s,
            holdoff_s=config.teleop_holdoff_s,
            required=config.require_teleop,
        )
        self._enabled = config.start_enabled
        self._publishing = False  # a command went out since the core last fell silent
        self._last_publish_s: float | None = None
        self._last_moved = False  # the last command published was not zero
        self._action: _Action | None = None
        self._action_is_new = False

    @property
    def enabled(self) -> bool:
        """Whether the policy is enabled."""
        return self._enabled

    def on_teleop_state(self, active: bool, now_s: float) -> None:
        """Take one teleop heartbeat."""
        self.gate.on_state(active, now_s)

    def on_action(self, velocity: Velocity, observation_time_s: float) -> None:
        """Take the policy's action for the observation that arrived at ``observation_time_s``."""
        if self._action is None or observation_time_s >= self._action.observation_time_s:
            self._action = _Action(velocity, observation_time_s)
            self._action_is_new = True

    def set_enabled(self, enable: bool, now_s: float) -> EnableResult:
        """Enable or disable the policy (the ``~/enable`` service).

        Args:
            enable: the request.
            now_s: the time of the request.

        Returns:
            Whether it was accepted, a message for the caller, and a zero to publish if disabling
            stopped the robot.
        """
        if not enable:
            if not self._enabled:
                return EnableResult(True, "already disabled")
            self._enabled = False
            return EnableResult(True, "disabled", self._fall_silent())
        gate = self.gate.state(now_s)
        if gate in (GateState.WAITING_FOR_TELEOP, GateState.TELEOP_LOST):
            age_s = self.gate.heartbeat_age_s(now_s)
            heard = "never" if age_s is None else f"{age_s:.1f} s ago"
            return EnableResult(
                False, f"refused: require_teleop is true and the teleop heartbeat was last heard {heard}"
            )
        if self._enabled:
            return EnableResult(True, "already enabled")
        self._enabled = True
        self.shaper.reset()
        return EnableResult(True, "enabled" if gate is GateState.CLEAR else f"enabled ({gate.value})")

    def step(self, now_s: float, *, new_action: bool = False) -> Decision:
        """Decide what to publish now.

        Args:
            now_s: the current time.
            new_action: called because an action has just been delivered (publish it at once),
                rather than from the timer (publish only if nothing went out for most of a period).

        Returns:
            The command to publish, if any, and the mode.
        """
        gate = self.gate.state(now_s)
        if self._enabled and gate is GateState.TELEOP_LOST:
            self._enabled = False
            age_s = self.gate.heartbeat_age_s(now_s) or 0.0
            note = f"teleop heartbeat lost ({age_s:.2f} s without one): policy disabled"
            return Decision(self._fall_silent(), Mode.DISABLED, note=note)
        if not self._enabled:
            return Decision(None, Mode.DISABLED)
        if gate in _GATE_MODES:
            # Teleop drives (or is about to): say nothing, and start from rest afterwards.
            self._publishing = False
            self._last_moved = False
            self.shaper.reset()
            return Decision(None, _GATE_MODES[gate])

        action = self._action
        fresh = action is not None and now_s - action.observation_time_s <= self.config.observation_timeout_s
        answering = new_action and self._action_is_new and fresh
        due = (
            answering
            or self._last_publish_s is None
            or now_s - self._last_publish_s >= _REPEAT_AFTER_PERIODS * self.config.period_s
            or (not fresh and self._last_moved)  # blind now: stop at once
        )
        if not due:
            return Decision(None, Mode.DRIVING if fresh else Mode.OBSERVATION_STALE)
        if self._publishing and self._last_publish_s is not None:
            dt_s = min(max(now_s - self._last_publish_s, 0.0), 2.0 * self.config.period_s)
        else:
            dt_s = self.config.period_s
        self._publishing = True
        self._last_publish_s = now_s
        if not fresh or action is None:
            self.shaper.reset()
            self._last_moved = False
            return Decision(ZERO, Mode.OBSERVATION_STALE)
        command = self.shaper.step(action.velocity, dt_s)
        self._last_moved = command != ZERO
        observation_time_s = None
        if answering:
            self._action_is_new = False
            observation_time_s = action.observation_time_s
        return Decision(command, Mode.DRIVING, observation_time_s=observation_time_s)

    def shutdown(self) -> Velocity | None:
        """The last command before the node goes away: one zero if it was publishing, else None."""
        return self._fall_silent()

    def _fall_silent(self) -> Velocity | None:
        was_publishing = self._publishing
        self._publishing = False
        self._last_publish_s = None
        self._last_moved = False
        self.shaper.reset()
        return ZERO if was_publishing else None
