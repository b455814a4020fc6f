"""enavi-teleop's core: stick shaping, the deadman state machine, button presses, refused parameters."""

from __future__ import annotations

import dataclasses
import itertools
import math

import pytest

from enavi_common.driving import ZERO, Velocity, slew
from enavi_teleop.core import (
    ButtonAction,
    TeleopConfig,
    TeleopCore,
    TeleopError,
    axis_value,
    button_pressed,
    shape_axis,
)

# Xbox layout (the defaults): LB = 4 deadman, RB = 5 turbo, left stick Y = axis 1, right stick X = 3.
DEADMAN, TURBO, START_EPISODE, STOP_EPISODE, ENABLE, DISABLE = 4, 5, 0, 1, 7, 6
PERIOD_S = 1.0 / 30.0
FAST = {  # acceleration limits high enough that one tick reaches the target
    "max_linear_accel_mps2": 100.0,
    "max_linear_decel_mps2": 100.0,
    "max_angular_accel_rps2": 100.0,
    "max_angular_decel_rps2": 100.0,
}


def joy(linear: float = 0.0, angular: float = 0.0, *pressed: int) -> tuple[list[float], list[int]]:
    axes = [0.0] * 8
    axes[1], axes[3] = linear, angular
    buttons = [0] * 11
    for index in pressed:
        buttons[index] = 1
    return axes, buttons


def test_shape_axis_dead_zone_is_continuous_and_expo_keeps_the_ends() -> None:
    assert shape_axis(0.05, 0.1, 0.0) == 0.0
    assert shape_axis(0.1, 0.1, 0.0) == 0.0
    assert shape_axis(0.1001, 0.1, 0.0) == pytest.approx(0.0, abs=1e-3)
    assert shape_axis(0.55, 0.1, 0.0) == pytest.approx(0.5)
    assert shape_axis(1.0, 0.1, 0.3) == pytest.approx(1.0)
    assert shape_axis(-1.0, 0.1, 0.3) == pytest.approx(-1.0)
    # Expo makes half stick gentler: 0.7 * 0.5 + 0.3 * 0.125
    assert shape_axis(0.5, 0.0, 0.3) == pytest.approx(0.3875)
    assert shape_axis(-0.5, 0.0, 1.0) == pytest.approx(-0.125)


def test_out_of_range_indices_and_nan_read_as_neutral() -> None:
    assert axis_value([0.5, 0.2], 5) == 0.0
    assert axis_value([math.nan], 0) == 0.0
    assert axis_value([3.0], 0) == 1.0
    assert not button_pressed([1, 1], 2)
    assert not button_pressed([1, 1], -1)
    assert button_pressed([0, 1], 1)


def test_slew_limits_speeding_up_and_braking_separately() -> None:
    assert slew(0.0, 1.0, accel=0.6, decel=1.2, dt_s=0.1) == pytest.approx(0.06)
    assert slew(0.5, 0.0, accel=0.6, decel=1.2, dt_s=0.1) == pytest.approx(0.38)
    assert slew(0.05, 0.0, accel=0.6, decel=1.2, dt_s=0.1) == 0.0
    # A reversal brakes to zero first (at the braking limit), then accelerates.
    assert slew(0.05, -1.0, accel=0.6, decel=1.2, dt_s=0.1) == 0.0
    assert slew(0.0, -1.0, accel=0.6, decel=1.2, dt_s=0.1) == pytest.approx(-0.06)
    assert slew(-0.3, -0.3, accel=0.6, decel=1.2, dt_s=0.1) == -0.3


def test_mapping_scales_turbo_and_sign_convention() -> None:
    config = TeleopConfig(dead_zone=0.0, expo=0.0, **FAST)
    core = TeleopCore(config)
    core.on_joy(*joy(1.0, 0.5, DEADMAN), now_s=0.0)
    assert core.tick(0.0).command == Velocity(pytest.approx(0.3), pytest.approx(0.5))
    core.on_joy(*joy(1.0, 0.5, DEADMAN, TURBO), now_s=0.01)
    assert core.tick(0.02).command == Velocity(pytest.approx(0.6), pytest.approx(0.9))
    core.on_joy(*joy(-0.5, -1.0, DEADMAN), now_s=0.03)
    assert core.tick(0.04).command == ZERO  # a reversal stops first, however high the limits
    assert core.tick(0.05).command == Velocity(pytest.approx(-0.15), pytest.approx(-1.0))


def test_acceleration_limit_ramps_full_stick() -> None:
    core = TeleopCore(TeleopConfig(dead_zone=0.0, expo=0.0))
    speeds = []
    for i in range(20):
        core.on_joy(*joy(1.0, 0.0, DEADMAN), now_s=i * PERIOD_S)
        speeds.append(core.tick(i * PERIOD_S).command.linear_mps)  # type: ignore[union-attr]
    assert speeds[0] == pytest.approx(0.6 * PERIOD_S)
    assert all(b - a <= 0.6 * PERIOD_S + 1e-9 for a, b in itertools.pairwise(speeds))
    assert speeds[-1] == pytest.approx(0.3)  # reached full-stick speed after 0.5 s


def test_late_tick_does_not_allow_a_bigger_step() -> None:
    core = TeleopCore(TeleopConfig(dead_zone=0.0, expo=0.0))
    core.on_joy(*joy(1.0, 0.0, DEADMAN), now_s=0.0)
    first = core.tick(0.0).command.linear_mps  # type: ignore[union-attr]
    core.on_joy(*joy(1.0, 0.0, DEADMAN), now_s=0.3)
    late = core.tick(0.4).command.linear_mps  # type: ignore[union-attr]
    assert late - first == pytest.approx(0.6 * 2 * PERIOD_S)


def test_release_gives_one_zero_then_silence_and_the_heartbeat_follows_the_deadman() -> None:
    core = TeleopCore(TeleopConfig(**FAST))
    nothing_yet = core.tick(0.0)  # no Joy yet: no command, no heartbeat
    assert nothing_yet.command is None
    assert nothing_yet.heartbeat is None
    core.on_joy(*joy(1.0, 0.0, DEADMAN), now_s=0.1)
    held = core.tick(0.1)
    assert held.heartbeat is True
    assert held.command is not None
    assert held.command.linear_mps > 0
    core.on_joy(*joy(1.0, 0.0), now_s=0.15)  # stick still forward, deadman released
    released = core.tick(0.2)
    assert released.command == ZERO
    assert released.heartbeat is False
    for i in range(5):
        core.on_joy(*joy(1.0, 0.0), now_s=0.2 + i * PERIOD_S)
        later = core.tick(0.21 + i * PERIOD_S)
        assert later.command is None
        assert later.heartbeat is False


def test_stale_joystick_gives_one_zero_and_stops_the_heartbeat() -> None:
    core = TeleopCore(TeleopConfig(joy_timeout_s=0.5, **FAST))
    core.on_joy(*joy(0.5, 0.0, DEADMAN), now_s=0.0)
    assert core.tick(0.4).command is not None  # still fresh
    lost = core.tick(0.51)
    assert lost.command == ZERO
    assert lost.heartbeat is None
    assert not core.deadman_held(0.51)
    assert core.tick(0.6).command is None


def test_buttons_act_on_press_edges_after_a_baseline() -> None:
    core = TeleopCore(TeleopConfig())
    # First message: a button already held is the baseline, not a press.
    assert core.on_joy(*joy(0, 0, START_EPISODE), now_s=0.0) == []
    assert core.on_joy(*joy(0, 0, START_EPISODE), now_s=0.05) == []
    assert core.on_joy(*joy(0, 0), now_s=0.1) == []
    presses = core.on_joy(*joy(0, 0, STOP_EPISODE), now_s=0.15)
    assert [p.action for p in presses] == [ButtonAction.STOP_EPISODE]
    assert core.on_joy(*joy(0, 0, STOP_EPISODE), now_s=0.2) == []  # held: no repeat
    presses = core.on_joy(*joy(0, 0, START_EPISODE, DISABLE), now_s=0.25)
    assert {p.action for p in presses} == {ButtonAction.START_EPISODE, ButtonAction.DISABLE_POLICY}
    assert all(p.refused is None for p in presses)


def test_enable_policy_needs_the_deadman_by_default() -> None:
    core = TeleopCore(TeleopConfig())
    core.on_joy(*joy(), now_s=0.0)
    (press,) = core.on_joy(*joy(0, 0, ENABLE), now_s=0.05)
    assert press.action is ButtonAction.ENABLE_POLICY
    assert press.refused is not None
    assert "deadman" in press.refused
    core.on_joy(*joy(0, 0, DEADMAN), now_s=0.1)
    (press,) = core.on_joy(*joy(0, 0, DEADMAN, ENABLE), now_s=0.15)
    assert press.refused is None
    relaxed = TeleopCore(TeleopConfig(enable_policy_needs_deadman=False))
    relaxed.on_joy(*joy(), now_s=0.0)
    (press,) = relaxed.on_joy(*joy(0, 0, ENABLE), now_s=0.05)
    assert press.refused is None


def test_a_joystick_loss_resets_the_button_baseline() -> None:
    core = TeleopCore(TeleopConfig(joy_timeout_s=0.5))
    core.on_joy(*joy(), now_s=0.0)
    # The pad comes back after a loss with A held: that is a new baseline, not a press.
    assert core.on_joy(*joy(0, 0, START_EPISODE), now_s=2.0) == []


def test_short_messages_are_reported_and_never_drive() -> None:
    core = TeleopCore(TeleopConfig(**FAST))
    core.on_joy([1.0, 1.0], [1, 1], now_s=0.0)  # too few axes and buttons for the defaults
    assert core.tick(0.0).command is None  # the deadman (index 4) reads as released
    problem = core.layout_problem()
    assert problem is not None
    assert "axis_angular = 3 but the Joy message has 2 axes" in problem
    assert "enable_button = 4 but the Joy message has 2 buttons" in problem
    core.on_joy(*joy(), now_s=0.1)
    assert core.layout_problem() is None


def test_messages_read_as_neutral_are_counted() -> None:
    core = TeleopCore(TeleopConfig(**FAST))
    core.on_joy([1.0, 1.0], [1, 1], now_s=0.0)  # too short for the layout
    axes, buttons = joy(0.5, 0.0, 4)
    axes[1] = math.nan  # the linear stick
    core.on_joy(axes, buttons, now_s=0.1)
    axes[1], axes[3] = 0.5, -math.inf
    core.on_joy(axes, buttons, now_s=0.2)
    axes[3], axes[0] = 0.0, math.nan  # an axis no command uses
    core.on_joy(axes, buttons, now_s=0.3)
    assert (core.joy_messages, core.joy_messages_not_fitting, core.joy_axes_not_finite) == (4, 1, 2)


def test_shutdown_sends_a_zero_only_while_driving() -> None:
    core = TeleopCore(TeleopConfig(**FAST))
    assert core.shutdown() is None
    core.on_joy(*joy(0.5, 0, DEADMAN), now_s=0.0)
    core.tick(0.0)
    assert core.shutdown() == ZERO
    assert core.shutdown() is None


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"enable_button": -1}, "parameter enable_button = -1: must be >= 0"),
        ({"publish_rate_hz": 0.0}, "parameter publish_rate_hz = 0.0: must be > 0 and <= 200"),
        ({"dead_zone": 0.95}, "parameter dead_zone = 0.95: must be >= 0 and <= 0.9"),
        ({"expo": float("nan")}, "parameter expo = nan: must be a finite number"),
        ({"max_linear_accel_mps2": 0.0}, "parameter max_linear_accel_mps2 = 0.0: must be > 0"),
        ({"axis_angular": 1}, "parameter axis_angular = 1: the same axis as axis_linear"),
        (
            {"start_episode_button": 4},
            "parameter start_episode_button = 4: button 4 is already enable_button",
        ),
        ({"turbo_button": 64}, "parameter turbo_button = 64: must be >= -1 and <= 63"),
    ],
)
def test_bad_parameters_are_refused_in_one_line(changes: dict[str, object], message: str) -> None:
    with pytest.raises(TeleopError) as refused:
        dataclasses.replace(TeleopConfig(), **changes)
    assert str(refused.value).startswith(message)
    assert "\n" not in str(refused.value)


def test_optional_buttons_can_be_switched_off() -> None:
    config = TeleopConfig(turbo_button=-1, start_episode_button=-1, stop_episode_button=-1)
    core = TeleopCore(dataclasses.replace(config, **FAST, dead_zone=0.0, expo=0.0))
    core.on_joy(*joy(1.0, 0.0, DEADMAN), now_s=0.0)
    assert core.tick(0.0).command == Velocity(pytest.approx(0.3), 0.0)
