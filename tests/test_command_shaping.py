"""The policy node's command rules, without ROS: limits, staleness, teleop's claim, enable/disable."""

from __future__ import annotations

import dataclasses
import math

import pytest

from enavi_common.driving import ZERO, Velocity, clamp_velocity
from enavi_policy.runtime.command_shaping import (
    CommandConfig,
    CommandShaper,
    GateState,
    Mode,
    PolicyCommandCore,
    PolicyCommandError,
    TeleopGate,
)

PERIOD_S = 1.0 / 30.0
FAST = {
    "max_linear_accel_mps2": 100.0,
    "max_linear_decel_mps2": 100.0,
    "max_angular_accel_rps2": 100.0,
    "max_angular_decel_rps2": 100.0,
}


def core_with(**changes: object) -> PolicyCommandCore:
    return PolicyCommandCore(dataclasses.replace(CommandConfig(), **changes))


def test_clamp_limits_each_axis_and_zeroes_non_numbers() -> None:
    assert clamp_velocity(Velocity(2.0, -9.0), 0.5, 1.5) == Velocity(0.5, -1.5)
    assert clamp_velocity(Velocity(math.nan, math.inf), 0.5, 1.5) == ZERO
    assert clamp_velocity(Velocity(0.2, 0.3), 0.5, 1.5) == Velocity(0.2, 0.3)


def test_shaper_ramps_within_the_acceleration_limit() -> None:
    shaper = CommandShaper(CommandConfig())
    outputs = [shaper.step(Velocity(0.5, 1.5), PERIOD_S) for _ in range(40)]
    steps = [b.linear_mps - a.linear_mps for a, b in zip([ZERO, *outputs], outputs, strict=False)]
    assert max(steps) == pytest.approx(0.8 * PERIOD_S)
    assert outputs[-1] == Velocity(pytest.approx(0.5), pytest.approx(1.5))
    braking = shaper.step(Velocity(0.0, 0.0), PERIOD_S)
    assert braking.linear_mps == pytest.approx(0.5 - 1.5 * PERIOD_S)


def test_smoothing_is_a_first_order_low_pass() -> None:
    config = dataclasses.replace(CommandConfig(), smoothing_time_constant_s=0.1, **FAST)
    shaper = CommandShaper(config)
    assert shaper.step(Velocity(0.1, 0.0), 0.1) == Velocity(0.1, 0.0)  # starts at the first target
    out = shaper.step(Velocity(0.3, 0.0), 0.1)  # alpha = 0.1 / (0.1 + 0.1) = 0.5
    assert out.linear_mps == pytest.approx(0.2)


def test_gate_follows_the_heartbeat_with_a_holdoff() -> None:
    gate = TeleopGate(timeout_s=0.5, holdoff_s=0.3, required=True)
    assert gate.state(0.0) is GateState.WAITING_FOR_TELEOP
    gate.on_state(False, 0.0)
    assert gate.state(0.1) is GateState.CLEAR
    gate.on_state(True, 0.2)
    assert gate.state(0.25) is GateState.TELEOP_ACTIVE
    gate.on_state(False, 0.3)  # released
    assert gate.state(0.5) is GateState.TELEOP_HOLDOFF
    gate.on_state(False, 0.55)
    assert gate.state(0.61) is GateState.CLEAR
    assert gate.state(1.1) is GateState.TELEOP_LOST  # no heartbeat for more than 0.5 s


def test_gate_without_requirement_lets_a_stale_claim_expire() -> None:
    gate = TeleopGate(timeout_s=0.5, holdoff_s=0.3, required=False)
    assert gate.state(0.0) is GateState.CLEAR  # no teleop in this system
    gate.on_state(True, 1.0)
    assert gate.state(1.4) is GateState.TELEOP_ACTIVE
    assert gate.state(1.6) is GateState.TELEOP_HOLDOFF  # teleop went quiet while claiming
    assert gate.state(1.81) is GateState.CLEAR


def test_disabled_by_default_and_silent() -> None:
    core = core_with(require_teleop=False)
    core.on_action(Velocity(0.3, 0.0), observation_time_s=0.0)
    assert core.step(0.01, new_action=True).command is None
    assert core.step(0.02).command is None
    assert core.step(0.02).mode is Mode.DISABLED


def test_fresh_actions_drive_and_stale_ones_give_zero_every_period() -> None:
    core = core_with(require_teleop=False, start_enabled=True, **FAST)
    core.on_action(Velocity(0.3, -0.2), observation_time_s=1.0)
    decision = core.step(1.01, new_action=True)
    assert decision.command == Velocity(pytest.approx(0.3), pytest.approx(-0.2))
    assert decision.observation_time_s == 1.0
    # The timer right after: nothing new, nothing due.
    assert core.step(1.02).command is None
    # A period later with no new action: the command repeats while the observation is fresh.
    repeat = core.step(1.01 + PERIOD_S)
    assert repeat.command == decision.command
    assert repeat.observation_time_s is None
    # Past observation_timeout_s (0.2): zero, on every period.
    stale = [core.step(1.21 + i * PERIOD_S) for i in range(3)]
    assert all(d.command == ZERO for d in stale)
    assert all(d.mode is Mode.OBSERVATION_STALE for d in stale)


def test_the_first_stale_tick_stops_the_robot_even_when_it_comes_early() -> None:
    """Ticks jitter: one late, the next early. The tick that first finds the observation stale
    sends zero even though it comes less than 0.9 periods after the last command (it used to be
    skipped, and the zero came a period late: seen in test_drive_pipeline on the simulated clock)."""
    core = core_with(require_teleop=False, start_enabled=True, **FAST)
    core.on_action(Velocity(0.3, 0.0), observation_time_s=1.0)
    assert core.step(1.0, new_action=True).command == Velocity(pytest.approx(0.3), 0.0)
    late = 1.0 + 5 * PERIOD_S + 0.006  # driving still: the observation is 0.173 s old
    assert core.step(late).command == Velocity(pytest.approx(0.3), 0.0)
    early = late + 0.88 * PERIOD_S  # 0.202 s: stale now, and early after the last command
    assert early - 1.0 > 0.2
    assert core.step(early).command == ZERO
    # Zeros then follow the period (none at once after the first).
    assert core.step(early + 0.5 * PERIOD_S).command is None
    assert core.step(early + PERIOD_S).command == ZERO


def test_a_slow_inference_result_is_not_used() -> None:
    core = core_with(require_teleop=False, start_enabled=True, **FAST)
    # The observation arrived at t = 0; inference finished 0.5 s later: too old to act on.
    core.on_action(Velocity(0.4, 0.0), observation_time_s=0.0)
    assert core.step(0.5, new_action=True).command == ZERO


def test_older_results_never_replace_newer_ones() -> None:
    core = core_with(require_teleop=False, start_enabled=True, **FAST)
    core.on_action(Velocity(0.2, 0.0), observation_time_s=2.0)
    core.on_action(Velocity(0.4, 0.0), observation_time_s=1.9)
    assert core.step(2.01, new_action=True).command == Velocity(pytest.approx(0.2), 0.0)


def test_limits_apply_to_what_the_model_asks() -> None:
    core = core_with(require_teleop=False, start_enabled=True)
    core.on_action(Velocity(3.0, -5.0), observation_time_s=0.0)
    first = core.step(0.0, new_action=True).command
    assert first == Velocity(pytest.approx(0.8 * PERIOD_S), pytest.approx(-4.0 * PERIOD_S))
    for i in range(1, 60):
        core.on_action(Velocity(3.0, -5.0), observation_time_s=i * PERIOD_S)
        last = core.step(i * PERIOD_S, new_action=True).command
    assert last == Velocity(0.5, -1.5)


def test_disable_sends_one_zero_only_when_driving() -> None:
    core = core_with(require_teleop=False, start_enabled=True, **FAST)
    core.on_action(Velocity(0.3, 0.0), observation_time_s=0.0)
    core.step(0.0, new_action=True)
    result = core.set_enabled(False, 0.01)
    assert result.accepted
    assert result.command == ZERO
    assert core.step(0.05).command is None
    again = core.set_enabled(False, 0.06)
    assert again.command is None
    assert again.message == "already disabled"


def test_teleop_claim_silences_without_a_zero_and_resumes_from_rest() -> None:
    core = core_with(start_enabled=True, teleop_holdoff_s=0.3)
    core.on_teleop_state(False, 0.0)
    core.on_action(Velocity(0.5, 0.0), observation_time_s=0.0)
    assert core.step(0.0, new_action=True).command is not None
    core.on_teleop_state(True, 0.05)
    for i in range(10):
        t = 0.06 + i * PERIOD_S
        core.on_teleop_state(True, t)
        core.on_action(Velocity(0.5, 0.0), observation_time_s=t)
        decision = core.step(t, new_action=True)
        assert decision.command is None
        assert decision.mode is Mode.TELEOP_ACTIVE
    core.on_teleop_state(False, 0.4)  # released
    core.on_action(Velocity(0.5, 0.0), observation_time_s=0.5)
    assert core.step(0.5, new_action=True).mode is Mode.TELEOP_HOLDOFF
    core.on_teleop_state(False, 0.71)
    core.on_action(Velocity(0.5, 0.0), observation_time_s=0.71)
    resumed = core.step(0.71, new_action=True)
    assert resumed.mode is Mode.DRIVING
    assert resumed.command == Velocity(pytest.approx(0.8 * PERIOD_S), 0.0)  # from rest


def test_lost_heartbeat_disables_with_one_zero_and_enable_is_refused() -> None:
    core = core_with(start_enabled=True, teleop_timeout_s=0.5)
    core.on_teleop_state(False, 0.0)
    core.on_action(Velocity(0.3, 0.0), observation_time_s=0.1)
    assert core.step(0.1, new_action=True).command is not None
    lost = core.step(0.6)
    assert lost.command == ZERO
    assert lost.mode is Mode.DISABLED
    assert lost.note is not None
    assert "teleop heartbeat lost" in lost.note
    assert not core.enabled
    assert core.step(0.7).command is None
    refused = core.set_enabled(True, 0.8)
    assert not refused.accepted
    assert "last heard 0.8 s ago" in refused.message
    core.on_teleop_state(False, 0.9)  # teleop is back: enabling works again
    assert core.set_enabled(True, 0.9).accepted


def test_required_teleop_refuses_enable_before_any_heartbeat() -> None:
    core = core_with()
    refused = core.set_enabled(True, 0.0)
    assert not refused.accepted
    assert "never" in refused.message
    started = core_with(start_enabled=True)
    assert started.step(0.0).mode is Mode.WAITING_FOR_TELEOP


def test_shutdown_sends_one_zero_only_while_publishing() -> None:
    core = core_with(require_teleop=False, start_enabled=True, **FAST)
    assert core.shutdown() is None
    core.step(0.0)  # stale: a zero goes out, so the core is publishing
    assert core.shutdown() == ZERO
    assert core.shutdown() is None


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"observation_timeout_s": 0.0}, "parameter observation_timeout_s = 0.0: must be > 0 and <= 5"),
        ({"max_linear_mps": -0.1}, "parameter max_linear_mps = -0.1: must be > 0 and <= 2"),
        ({"teleop_holdoff_s": -1.0}, "parameter teleop_holdoff_s = -1.0: must be >= 0 and <= 10"),
    ],
)
def test_bad_limits_are_refused(changes: dict[str, object], message: str) -> None:
    with pytest.raises(PolicyCommandError, match=f"^{message}$"):
        dataclasses.replace(CommandConfig(), **changes)
