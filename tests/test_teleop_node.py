"""enavi-teleop as a real node, in-process: Joy in, Twists, heartbeat and service calls out."""

from __future__ import annotations

import dataclasses
import os
import signal
import struct
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml

pytest.importorskip("rclpy")

from geometry_msgs.msg import Twist, TwistStamped
from message_recorder import Recorder
from sensor_msgs.msg import Joy
from std_msgs.msg import Bool
from std_srvs.srv import SetBool, Trigger

from enavi_common.driving_node import COMMAND_QOS
from enavi_teleop.core import TeleopConfig, TeleopError
from enavi_teleop.node import ACTIVE_QOS, TeleopNode, TeleopNodeConfig, main

pytestmark = pytest.mark.ros

REPO_ROOT = Path(__file__).resolve().parents[1]
DEADMAN, TURBO, START_EPISODE, STOP_EPISODE, ENABLE, DISABLE = 4, 5, 0, 1, 7, 6
FAST = {
    "max_linear_accel_mps2": 100.0,
    "max_linear_decel_mps2": 100.0,
    "max_angular_accel_rps2": 100.0,
    "max_angular_decel_rps2": 100.0,
    "dead_zone": 0.0,
    "expo": 0.0,
}
PERIOD_S = 1.0 / 30.0


class FakePad:
    """A joystick driver stand-in: publishes its current state on /joy at 20 Hz, like joy's autorepeat."""

    def __init__(self, node: Any) -> None:
        self.publisher = node.create_publisher(Joy, "joy", COMMAND_QOS)
        self.axes = [0.0] * 8
        self.buttons = [0] * 11
        self.running = True
        node.create_timer(0.05, self.publish)

    def set(self, linear: float = 0.0, angular: float = 0.0, *pressed: int) -> None:
        self.axes = [0.0] * 8
        self.axes[1], self.axes[3] = linear, angular
        self.buttons = [1 if i in pressed else 0 for i in range(11)]
        self.publish()

    def publish(self) -> None:
        if self.running:
            self.publisher.publish(Joy(axes=self.axes, buttons=self.buttons))


@pytest.fixture
def make_teleop(ros_context: Any, ros_executor: Any) -> Iterator[Callable[..., TeleopNode]]:
    nodes: list[TeleopNode] = []

    def _make(**overrides: Any) -> TeleopNode:
        node = TeleopNode(context=ros_context, parameter_overrides=overrides)
        ros_executor.add_node(node)
        nodes.append(node)
        return node

    try:
        yield _make
    finally:
        for node in nodes:
            ros_executor.remove_node(node)
            node.destroy_node()


@pytest.fixture
def rig(make_node: Callable[..., Any]) -> tuple[Any, FakePad, Recorder, Recorder]:
    """A helper node with a fake pad and recorders for /commands/velocity and /enavi_teleop/active."""
    node = make_node("teleop_test_rig")
    twists, active = Recorder(), Recorder()
    node.create_subscription(Twist, "commands/velocity", twists, COMMAND_QOS)
    node.create_subscription(Bool, "/enavi_teleop/active", active, ACTIVE_QOS)
    return node, FakePad(node), twists, active


def test_deadman_drives_and_release_sends_one_zero_then_silence(
    make_teleop: Callable[..., TeleopNode], rig: Any, spin: Callable[..., bool]
) -> None:
    _, pad, twists, active = rig
    make_teleop(**FAST)
    pad.set(0.0, 0.0)
    assert spin(lambda: len(active.messages) >= 3)
    assert not any(m.data for _, m in active.messages)
    assert twists.messages == []  # deadman released: nothing is published

    pad.set(1.0, -0.5, DEADMAN)
    assert spin(lambda: len(twists.messages) >= 15)
    held = [m for _, m in twists.messages[1:]]
    assert all(m.linear.x == pytest.approx(0.3) for m in held)
    assert all(m.angular.z == pytest.approx(-0.5) for m in held)  # right stick right: turn right
    assert all(m.data for m in active.since(twists.messages[1][0]))
    times = [t for t, _ in twists.messages]
    assert (times[-1] - times[0]) / (len(times) - 1) == pytest.approx(PERIOD_S, rel=0.35)

    pad.set(1.0, -0.5)  # deadman released, stick still deflected
    released_at = time.monotonic()
    assert spin(lambda: any(m.linear.x == 0.0 for m in twists.since(released_at)))
    spin(lambda: False, timeout_s=0.5)
    after = twists.since(released_at)
    # At most one command that was already on its way, then exactly one zero, then nothing.
    assert [m.linear.x for m in after][-1] == 0.0
    assert sum(m.linear.x == 0.0 for m in after) == 1
    assert len(after) <= 2
    assert active.messages[-1][1].data is False


def test_stale_joystick_stops_the_robot_and_the_heartbeat(
    make_teleop: Callable[..., TeleopNode], rig: Any, spin: Callable[..., bool]
) -> None:
    _, pad, twists, active = rig
    make_teleop(joy_timeout_s=0.3, **FAST)
    pad.set(1.0, 0.0, DEADMAN)
    assert spin(lambda: len(twists.messages) >= 5)
    pad.running = False  # the radio drops out: no more Joy
    silent_from = time.monotonic()
    assert spin(lambda: any(m.linear.x == 0.0 for m in twists.since(silent_from)), timeout_s=2.0)
    zero_at = next(t for t, m in twists.messages if t >= silent_from and m.linear.x == 0.0)
    assert zero_at - silent_from <= 0.3 + PERIOD_S + 0.15  # joy_timeout + one period + scheduling
    spin(lambda: False, timeout_s=0.4)
    assert twists.messages[-1][1].linear.x == 0.0
    assert len(twists.since(zero_at + 0.01)) == 0
    assert len(active.since(zero_at + 0.1)) == 0  # heartbeat stopped: the operator link is gone


def test_buttons_call_the_recorder_and_policy_services(
    make_teleop: Callable[..., TeleopNode], rig: Any, spin: Callable[..., bool]
) -> None:
    node, pad, _, _ = rig
    calls: list[str] = []

    def trigger(name: str) -> Callable[[Any, Any], Any]:
        def serve(request: Any, response: Any) -> Any:
            calls.append(name)
            response.success = True
            return response

        return serve

    def set_bool(request: Any, response: Any) -> Any:
        calls.append(f"enable={request.data}")
        response.success = True
        return response

    node.create_service(Trigger, "/enavi_recorder/start_episode", trigger("start"))
    node.create_service(Trigger, "/enavi_recorder/stop_episode", trigger("stop"))
    node.create_service(SetBool, "/enavi_policy_node/enable", set_bool)
    teleop = make_teleop()
    assert spin(lambda: teleop._episode_start.service_is_ready() and teleop._policy_enable.service_is_ready())

    def press(*buttons: int) -> None:
        pad.set(0.0, 0.0, *buttons)
        spin(lambda: False, timeout_s=0.15)
        pad.set(0.0, 0.0)
        spin(lambda: False, timeout_s=0.15)

    pad.set()
    spin(lambda: teleop.core.joy_messages > 0)
    press(START_EPISODE)
    assert spin(lambda: calls == ["start"])
    press(STOP_EPISODE)
    assert spin(lambda: calls == ["start", "stop"])
    press(ENABLE)  # without the deadman: refused, no call
    spin(lambda: False, timeout_s=0.2)
    assert calls == ["start", "stop"]
    press(DEADMAN, ENABLE)
    assert spin(lambda: calls == ["start", "stop", "enable=True"])
    press(DISABLE)
    assert spin(lambda: calls == ["start", "stop", "enable=True", "enable=False"])
    assert teleop._last_service_result == "disable policy: done"


def test_stamped_commands_carry_the_frame(
    make_teleop: Callable[..., TeleopNode], make_node: Callable[..., Any], spin: Callable[..., bool]
) -> None:
    node = make_node("teleop_stamped_rig")
    pad, stamped = FakePad(node), Recorder()
    node.create_subscription(TwistStamped, "commands/velocity", stamped, COMMAND_QOS)
    make_teleop(stamped=True, frame_id="base_footprint", **FAST)
    pad.set(0.5, 0.0, DEADMAN)
    assert spin(lambda: len(stamped.messages) >= 3)
    message = stamped.messages[-1][1]
    assert message.header.frame_id == "base_footprint"
    assert message.twist.linear.x == pytest.approx(0.15)
    assert message.header.stamp.sec > 0


def test_shutdown_while_driving_sends_a_zero(
    ros_context: Any, ros_executor: Any, rig: Any, spin: Callable[..., bool]
) -> None:
    _, pad, twists, _ = rig
    teleop = TeleopNode(context=ros_context, parameter_overrides=FAST)
    ros_executor.add_node(teleop)
    pad.set(1.0, 0.0, DEADMAN)
    assert spin(lambda: len(twists.messages) >= 3)
    ros_executor.remove_node(teleop)
    teleop.destroy_node()
    count = len(twists.messages)
    assert spin(lambda: len(twists.messages) > count)
    assert twists.messages[-1][1].linear.x == 0.0


def js_event(value: int, kind: int, number: int) -> bytes:
    return struct.pack("=IhBB", 0, value, kind, number)


def test_builtin_reader_drives_from_a_device_stream(
    make_teleop: Callable[..., TeleopNode],
    make_node: Callable[..., Any],
    spin: Callable[..., bool],
    tmp_path: Path,
) -> None:
    device = tmp_path / "js0"
    os.mkfifo(device)
    node = make_node("teleop_reader_rig")
    twists, joys = Recorder(), Recorder()
    node.create_subscription(Twist, "commands/velocity", twists, COMMAND_QOS)
    node.create_subscription(Joy, "joy", joys, COMMAND_QOS)
    make_teleop(joystick_device=str(device), joy_timeout_s=0.3, **FAST)
    writer = os.open(device, os.O_WRONLY)
    try:
        # Initial state as the kernel sends it, then the stick pushed forward with LB held.
        init = b"".join(js_event(0, 0x82, axis) for axis in range(8))
        init += b"".join(js_event(0, 0x81, button) for button in range(11))
        os.write(writer, init + js_event(1, 0x01, DEADMAN) + js_event(-32767, 0x02, 1))
        assert spin(lambda: len(twists.messages) >= 3)
        assert twists.messages[-1][1].linear.x == pytest.approx(0.3)
        assert joys.messages
        assert joys.messages[-1][1].buttons[DEADMAN] == 1
        assert len(joys.messages[-1][1].axes) == 8
    finally:
        os.close(writer)  # the device goes away
    gone_at = time.monotonic()
    assert spin(lambda: any(m.linear.x == 0.0 for m in twists.since(gone_at)), timeout_s=2.0)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"enable_button": -3}, "parameter enable_button = -3: must be >= 0 and <= 63"),
        ({"scale_linear_mps": "fast"}, "parameter scale_linear_mps = 'fast': must be a number"),
        ({"stamped": 1}, "parameter stamped = 1: must be true or false"),
        ({"velocity_topic": " "}, "parameter velocity_topic = '': must name a topic or service"),
    ],
)
def test_bad_parameters_refuse_to_start(ros_context: Any, overrides: dict[str, Any], message: str) -> None:
    with pytest.raises(TeleopError) as refused:
        TeleopNode(context=ros_context, parameter_overrides=overrides)
    assert str(refused.value) == message or str(refused.value).startswith(message)


def test_main_exits_non_zero_with_the_parameter_and_its_value(capsys: pytest.CaptureFixture[str]) -> None:
    status = main(["enavi-teleop", "--ros-args", "-p", "dead_zone:=1.5"])
    assert status == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == "enavi-teleop: parameter dead_zone = 1.5: must be >= 0 and <= 0.9"


def test_main_refuses_a_missing_device(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    status = main(["enavi-teleop", "--ros-args", "-p", f"joystick_device:={tmp_path}/js7"])
    assert status == 1
    assert (
        capsys.readouterr()
        .err.strip()
        .splitlines()[-1]
        .endswith("js7: cannot open (No such file or directory)")
    )


@pytest.mark.parametrize("name", ["teleop_xbox.yaml", "teleop_f710.yaml", "teleop_game_controller.yaml"])
def test_controller_files_load_and_every_key_is_declared(ros_context: Any, name: str) -> None:
    path = REPO_ROOT / "params" / name
    values = yaml.safe_load(path.read_text())["/**"]["ros__parameters"]
    teleop = TeleopNode(context=ros_context, cli_args=["--ros-args", "--params-file", str(path)])
    try:
        declared = {
            f.name for f in [*dataclasses.fields(TeleopConfig), *dataclasses.fields(TeleopNodeConfig)]
        }
        assert set(values) == declared  # ROS would silently ignore a key no node declares
        assert all(teleop.has_parameter(key) for key in values)
        for key, value in values.items():
            assert teleop.get_parameter(key).value == value, key
    finally:
        teleop.destroy_node()


def test_help_lists_every_parameter_and_stray_arguments_are_refused(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["enavi-teleop", "--help"]) == 0
    out = capsys.readouterr().out
    for field in [*dataclasses.fields(TeleopConfig), *dataclasses.fields(TeleopNodeConfig)]:
        assert f"  {field.name} = " in out
    assert main(["enavi-teleop", "params/teleop_xbox.yaml"]) == 1
    assert capsys.readouterr().err.strip() == (
        "enavi-teleop: unexpected argument 'params/teleop_xbox.yaml': "
        "parameters go after --ros-args as -p name:=value"
    )


@pytest.mark.slow
def test_ctrl_c_while_driving_still_sends_the_last_zero(
    make_node: Callable[..., Any], spin: Callable[..., bool]
) -> None:
    node = make_node("teleop_sigint_rig")
    pad, twists = FakePad(node), Recorder()
    node.create_subscription(Twist, "commands/velocity", twists, COMMAND_QOS)
    environment = {k: v for k, v in os.environ.items() if k != "_ROS_WHEELS_BOOTSTRAP_COMPLETE"}
    process = subprocess.Popen(
        [sys.executable, "-c", "import sys; from enavi_teleop.node import main; sys.exit(main())"],
        env=environment,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        pad.set(1.0, 0.0, DEADMAN)
        assert spin(lambda: sum(m.linear.x > 0.0 for _, m in twists.messages) >= 5, timeout_s=30.0)
        process.send_signal(signal.SIGINT)
        _, stderr = process.communicate(timeout=10)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 0, stderr[-2000:]
    spin(lambda: twists.messages[-1][1].linear.x == 0.0, timeout_s=2.0)
    assert twists.messages[-1][1].linear.x == 0.0


def test_hostile_joy_messages_never_give_a_bad_command_and_the_pad_still_drives(
    make_teleop: Callable[..., TeleopNode], rig: Any, spin: Callable[..., bool]
) -> None:
    """Joy messages of any length with NaN, infinite, huge and random values, buttons at the int32
    limits, for seconds: every command finite and within the scales, the robot stops when they end,
    a good pad drives afterwards, and the counts say what was read as neutral."""
    import math

    import numpy as np
    from hostile_messages import extreme_float, extreme_int, hostile_message

    node, pad, twists, active = rig
    pad.running = False
    joy = node.create_publisher(Joy, "joy", COMMAND_QOS)
    teleop = make_teleop(**FAST)
    assert spin(lambda: joy.get_subscription_count() >= 1)
    rng = np.random.default_rng(3)
    deadline = time.monotonic() + 2.5
    sent = 0
    while time.monotonic() < deadline:
        if rng.random() < 0.5:
            message = hostile_message(Joy, rng)
        else:  # the configured layout, the deadman mostly held, values anywhere
            axes = [extreme_float(rng, 3.4e38) for _ in range(8)]
            buttons = [extreme_int(rng, -(2**31), 2**31 - 1) for _ in range(11)]
            buttons[DEADMAN] = 1 if rng.random() < 0.8 else 0
            message = Joy(axes=axes, buttons=buttons)
        joy.publish(message)
        sent += 1
        spin(lambda: False, timeout_s=0.005)
    assert spin(lambda: teleop.core.joy_messages >= sent, timeout_s=5.0)
    stopped_s = time.monotonic()
    assert spin(lambda: not teleop.core.joystick_live(teleop._now_s()), timeout_s=2.0)
    spin(lambda: False, timeout_s=0.3)
    commands = [(m.linear.x, m.angular.z) for _, m in twists.messages]
    assert len(commands) > 20 and any(v != 0.0 for v, _ in commands)  # it did drive meanwhile
    assert all(math.isfinite(v) and math.isfinite(w) and abs(v) <= 0.6 and abs(w) <= 1.8 for v, w in commands)
    assert commands[-1] == (0.0, 0.0)  # the joystick went quiet: the robot stops
    assert not twists.since(stopped_s + 0.5 + 2 * PERIOD_S)  # and nothing after the zero
    assert teleop.core.joy_axes_not_finite > 0 and teleop.core.joy_messages_not_fitting > 0
    assert teleop.internal_errors == 0

    pad.running = True
    pad.set(1.0, 0.0, DEADMAN)
    back_s = time.monotonic()
    assert spin(
        lambda: sum(m.linear.x == pytest.approx(0.3) for m in twists.since(back_s)) >= 5, timeout_s=3.0
    )
    assert active.messages[-1][1].data is True


def test_a_failing_tick_sends_zero_and_is_counted(
    make_teleop: Callable[..., TeleopNode], rig: Any, spin: Callable[..., bool]
) -> None:
    """Should deciding a command ever raise (a bug), the timer goes on and sends zero."""
    _, pad, twists, _ = rig
    teleop = make_teleop(**FAST)
    pad.set(1.0, 0.0, DEADMAN)
    assert spin(lambda: sum(m.linear.x != 0.0 for _, m in twists.messages) >= 3)

    def broken_tick(now_s: float) -> Any:
        raise ZeroDivisionError("injected")

    teleop.core.tick = broken_tick  # type: ignore[method-assign]
    broken_s = time.monotonic()
    assert spin(lambda: len(twists.since(broken_s + 0.05)) >= 5)
    assert all(m.linear.x == 0.0 and m.angular.z == 0.0 for m in twists.since(broken_s + 0.05))
    assert teleop.internal_errors >= 5
