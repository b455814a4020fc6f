"""enavi-policy-node as a real node, in-process, running real ONNX models with onnxruntime."""

from __future__ import annotations

import dataclasses
import itertools
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray
from enavi_msgs.msg import PersonTruth, SyncedObservation
from geometry_msgs.msg import Twist, TwistStamped
from message_recorder import Recorder
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Bool
from std_srvs.srv import SetBool

from enavi_common.driving_node import COMMAND_QOS
from enavi_policy.runtime.command_shaping import CommandConfig, PolicyCommandError
from enavi_policy.runtime.policy_node import ORACLE_TRUTH_QOS, PolicyNode, PolicyNodeConfig, main
from enavi_policy.runtime.policy_runner import OnnxPolicyRunner, PolicyRunnerError
from enavi_teleop.node import ACTIVE_QOS, TeleopNode
from enavi_testing.tiny_onnx import build_tiny_policy, tiny_policy_reference

pytestmark = pytest.mark.ros

REPO_ROOT = Path(__file__).resolve().parents[1]
HEIGHT, WIDTH = 18, 32
PERIOD_S = 1.0 / 30.0
FAST = {
    "max_linear_accel_mps2": 100.0,
    "max_linear_decel_mps2": 100.0,
    "max_angular_accel_rps2": 100.0,
    "max_angular_decel_rps2": 100.0,
}
WEIGHTS = [[0.5, -1.0], [0.2, 0.1], [-0.1, 0.3]]  # fusion: rgb mean, events ON, events OFF
RGB = np.full((HEIGHT, WIDTH, 3), 102, np.uint8)  # mean 0.4 after /255
EVENTS = np.stack([np.full((HEIGHT, WIDTH), 2), np.ones((HEIGHT, WIDTH))], axis=-1).astype(np.uint16)
EXPECTED = tiny_policy_reference(RGB, EVENTS, weights=WEIGHTS)  # about [0.20, -0.52]
SENSOR_QOS = QoSProfile(depth=2, reliability=ReliabilityPolicy.BEST_EFFORT)


def observation(rgb: np.ndarray, events: np.ndarray, stamp: Any = None) -> SyncedObservation:
    message = SyncedObservation()
    if stamp is not None:
        message.header.stamp = stamp
    height, width = rgb.shape[:2]
    message.rgb.height, message.rgb.width, message.rgb.encoding = height, width, "rgb8"
    message.rgb.step = width * 3
    message.rgb.data = rgb.tobytes()
    message.events.height, message.events.width, message.events.encoding = height, width, "16UC2"
    message.events.step = width * 4
    message.events.data = events.tobytes()
    return message


class Feed:
    """Publishes the same observation at 30 Hz, like enavi-sync-node, while ``running``."""

    def __init__(self, node: Any, rgb: np.ndarray = RGB, events: np.ndarray = EVENTS) -> None:
        self.node = node
        self.publisher = node.create_publisher(SyncedObservation, "/enavi/observation", SENSOR_QOS)
        self.rgb, self.events = rgb, events
        self.running = True
        node.create_timer(PERIOD_S, self.publish)

    def publish(self) -> None:
        if self.running:
            stamp = self.node.get_clock().now().to_msg()
            self.publisher.publish(observation(self.rgb, self.events, stamp))


class Heartbeat:
    """Publishes /enavi_teleop/active at 30 Hz like enavi-teleop, while ``running``."""

    def __init__(self, node: Any) -> None:
        self.publisher = node.create_publisher(Bool, "/enavi_teleop/active", ACTIVE_QOS)
        self.active = False
        self.running = True
        node.create_timer(PERIOD_S, self.publish)

    def publish(self) -> None:
        if self.running:
            self.publisher.publish(Bool(data=self.active))


@pytest.fixture(scope="module")
def fusion_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("models")
    return build_tiny_policy(
        folder / "fusion.onnx", modality="fusion", height=HEIGHT, width=WIDTH, weights=WEIGHTS
    )


@pytest.fixture(scope="module")
def saturating_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("models")
    return build_tiny_policy(
        folder / "fast.onnx",
        modality="fusion",
        height=HEIGHT,
        width=WIDTH,
        bias=(5.0, -5.0),
        action_scale=(2.0, 4.0),
    )


@pytest.fixture
def make_policy(ros_context: Any, ros_executor: Any) -> Iterator[Callable[..., PolicyNode]]:
    nodes: list[PolicyNode] = []

    def _make(runner: Any = None, **overrides: Any) -> PolicyNode:
        node = PolicyNode(context=ros_context, parameter_overrides=overrides, runner=runner)
        ros_executor.add_node(node)
        nodes.append(node)
        return node

    try:
        yield _make
    finally:
        for node in nodes:
            if node.handle is not None:
                ros_executor.remove_node(node)
                node.destroy_node()


@pytest.fixture
def rig(make_node: Callable[..., Any]) -> tuple[Any, Feed, Recorder]:
    node = make_node("policy_test_rig")
    twists = Recorder()
    node.create_subscription(Twist, "commands/velocity", twists, COMMAND_QOS)
    return node, Feed(node), twists


def call_enable(node: Any, spin: Callable[..., bool], enable: bool) -> Any:
    client = node.create_client(SetBool, "/enavi_policy_node/enable")
    assert spin(client.service_is_ready)
    future = client.call_async(SetBool.Request(data=enable))
    assert spin(future.done)
    return future.result()


def test_observations_become_the_models_twists(
    make_policy: Callable[..., PolicyNode], rig: Any, fusion_model: Path, spin: Callable[..., bool]
) -> None:
    _, _, twists = rig
    policy = make_policy(model_path=str(fusion_model), require_teleop=False, start_enabled=True, **FAST)

    def driving() -> list[Any]:
        return [m for _, m in twists.messages if m.linear.x != 0.0]

    assert spin(lambda: policy.counters["inferences"] >= 15 and len(driving()) >= 15)
    # The first action after the start-up zeros is ramped in by the acceleration limit (100 m/s^2
    # here, the parameter's maximum: an action a few ms after a zero is only partly there);
    # every later one is exactly the model's output.
    messages = driving()
    for message in messages[:2]:
        assert 0.0 < message.linear.x / float(EXPECTED[0]) <= 1.0 + 1e-5
        assert 0.0 < message.angular.z / float(EXPECTED[1]) <= 1.0 + 1e-5
    for message in messages[2:]:
        assert message.linear.x == pytest.approx(float(EXPECTED[0]), abs=1e-5)
        assert message.angular.z == pytest.approx(float(EXPECTED[1]), abs=1e-5)
    stats = policy.statistics()
    assert stats["inferences"] >= 15
    assert stats["observations_rejected"] == 0
    assert stats["latency_receive_to_publish_ms_p50"] > 0
    assert stats["inference_ms_p99"] > 0


def test_twists_stay_within_the_limits(
    make_policy: Callable[..., PolicyNode], rig: Any, saturating_model: Path, spin: Callable[..., bool]
) -> None:
    _, _, twists = rig
    make_policy(model_path=str(saturating_model), require_teleop=False, start_enabled=True)
    assert spin(lambda: len(twists.messages) >= 45, timeout_s=8.0)
    values = [(m.linear.x, m.angular.z) for _, m in twists.messages]
    assert all(abs(v) <= 0.5 + 1e-9 and abs(w) <= 1.5 + 1e-9 for v, w in values)
    assert values[-1] == (pytest.approx(0.5), pytest.approx(-1.5))  # the model asks for 2 m/s, -4 rad/s
    steps = [b[0] - a[0] for a, b in itertools.pairwise(values)]
    assert max(steps) <= 0.8 * 2 * PERIOD_S + 1e-9  # acceleration limit (late steps at most two periods)


def test_observations_stop_then_zero_within_timeout_plus_one_period(
    make_policy: Callable[..., PolicyNode], rig: Any, fusion_model: Path, spin: Callable[..., bool]
) -> None:
    _, feed, twists = rig
    make_policy(model_path=str(fusion_model), require_teleop=False, start_enabled=True, **FAST)
    assert spin(lambda: sum(m.linear.x != 0.0 for _, m in twists.messages) >= 5)
    feed.running = False
    last_observation_s = time.monotonic()
    assert spin(lambda: any(m.linear.x == 0.0 for m in twists.since(last_observation_s)), timeout_s=2.0)
    first_zero_s = next(t for t, m in twists.messages if t >= last_observation_s and m.linear.x == 0.0)
    assert first_zero_s - last_observation_s <= 0.2 + PERIOD_S + 0.05
    spin(lambda: False, timeout_s=0.3)
    later = twists.since(first_zero_s)
    assert len(later) >= 5  # zero keeps coming, once per period
    assert all(m.linear.x == 0.0 and m.angular.z == 0.0 for m in later)


def test_the_policy_is_silent_while_the_deadman_is_held(
    make_policy: Callable[..., PolicyNode], rig: Any, fusion_model: Path, spin: Callable[..., bool]
) -> None:
    node, _, twists = rig
    heartbeat = Heartbeat(node)
    make_policy(model_path=str(fusion_model), teleop_holdoff_s=0.3, **FAST)
    spin(lambda: False, timeout_s=0.2)  # let heartbeats arrive
    assert call_enable(node, spin, True).success
    assert spin(lambda: len(twists.messages) >= 5)
    heartbeat.active = True
    claimed_s = time.monotonic()
    spin(lambda: False, timeout_s=0.6)
    # Anything already on its way when the claim was made may land; after that, silence.
    assert twists.since(claimed_s + 0.1) == []
    heartbeat.active = False
    released_s = time.monotonic()
    assert spin(lambda: len(twists.since(released_s)) >= 3, timeout_s=2.0)
    first_back_s = next(t for t, _ in twists.messages if t >= released_s)
    assert first_back_s - released_s >= 0.3 - 0.05  # the hold-off


def test_a_lost_teleop_heartbeat_disables_the_policy_with_one_zero(
    make_policy: Callable[..., PolicyNode], rig: Any, fusion_model: Path, spin: Callable[..., bool]
) -> None:
    node, _, twists = rig
    heartbeat = Heartbeat(node)
    policy = make_policy(model_path=str(fusion_model), **FAST)
    assert spin(lambda: policy.core.gate.heartbeat_age_s(policy._now_s()) is not None)
    assert call_enable(node, spin, True).success
    assert spin(lambda: len(twists.messages) >= 5)
    heartbeat.running = False  # teleop dies
    lost_s = time.monotonic()
    assert spin(lambda: not policy.core.enabled, timeout_s=2.0)
    spin(lambda: False, timeout_s=0.3)
    after = twists.since(lost_s + 0.05)
    assert after
    assert after[-1].linear.x == 0.0
    assert sum(m.linear.x == 0.0 for m in after) == 1
    response = call_enable(node, spin, True)
    assert not response.success
    assert "teleop heartbeat was last heard" in response.message


def test_with_the_real_teleop_node_the_operator_takes_over(
    make_policy: Callable[..., PolicyNode],
    make_node: Callable[..., Any],
    ros_context: Any,
    ros_executor: Any,
    fusion_model: Path,
    spin: Callable[..., bool],
) -> None:
    from sensor_msgs.msg import Joy

    node = make_node("takeover_rig")
    Feed(node)
    twists = Recorder()
    node.create_subscription(Twist, "commands/velocity", twists, COMMAND_QOS)
    joy = node.create_publisher(Joy, "joy", COMMAND_QOS)
    pad = {"axes": [0.0] * 8, "buttons": [0] * 11}
    node.create_timer(0.05, lambda: joy.publish(Joy(axes=pad["axes"], buttons=pad["buttons"])))
    teleop = TeleopNode(context=ros_context, parameter_overrides={"dead_zone": 0.0, "expo": 0.0, **FAST})
    ros_executor.add_node(teleop)
    try:
        make_policy(model_path=str(fusion_model), teleop_holdoff_s=0.3, **FAST)
        assert spin(lambda: teleop.core.joy_messages > 3)
        pad["buttons"] = [1 if i in (4, 7) else 0 for i in range(11)]  # deadman + enable policy
        assert spin(lambda: teleop._last_service_result.startswith("enable policy: done"))
        # While the deadman is held, only teleop speaks (stick centred: its commands are zero).
        held_s = time.monotonic()
        spin(lambda: False, timeout_s=0.4)
        assert all(m.linear.x == 0.0 for m in twists.since(held_s + 0.1))
        pad["buttons"] = [0] * 11  # hand over
        released_s = time.monotonic()
        assert spin(lambda: any(m.linear.x != 0.0 for m in twists.since(released_s)), timeout_s=2.0)
        policy_twist = next(m for m in twists.since(released_s) if m.linear.x != 0.0)
        assert policy_twist.linear.x == pytest.approx(float(EXPECTED[0]), abs=1e-5)
        # Take back: deadman and full stick; only teleop's 0.3 m/s appears after the claim.
        pad["axes"] = [0.0, 1.0] + [0.0] * 6
        pad["buttons"] = [1 if i == 4 else 0 for i in range(11)]
        taken_s = time.monotonic()
        spin(lambda: False, timeout_s=0.5)
        speeds = {round(m.linear.x, 6) for m in twists.since(taken_s + 0.15)}
        assert speeds == {0.3}
    finally:
        ros_executor.remove_node(teleop)
        teleop.destroy_node()


def test_disable_sends_one_zero_then_silence(
    make_policy: Callable[..., PolicyNode], rig: Any, fusion_model: Path, spin: Callable[..., bool]
) -> None:
    node, _, twists = rig
    make_policy(model_path=str(fusion_model), require_teleop=False, **FAST)
    spin(lambda: False, timeout_s=0.3)
    assert twists.messages == []  # starts disabled
    assert call_enable(node, spin, True).message == "enabled"
    assert spin(lambda: len(twists.messages) >= 5)
    response = call_enable(node, spin, False)
    assert response.success
    disabled_s = time.monotonic()
    spin(lambda: False, timeout_s=0.4)
    after = twists.since(disabled_s - 0.05)
    assert after[-1].linear.x == 0.0
    assert twists.since(disabled_s + 0.05) == []


def test_shutdown_sends_one_zero(
    ros_context: Any, ros_executor: Any, rig: Any, fusion_model: Path, spin: Callable[..., bool]
) -> None:
    _, _, twists = rig
    policy = PolicyNode(
        context=ros_context,
        parameter_overrides={"model_path": str(fusion_model), "require_teleop": False, "start_enabled": True},
    )
    ros_executor.add_node(policy)
    assert spin(lambda: sum(m.linear.x != 0.0 for _, m in twists.messages) >= 3)
    ros_executor.remove_node(policy)
    policy.destroy_node()
    count = len(twists.messages)
    assert spin(lambda: len(twists.messages) > count)
    assert twists.messages[-1][1].linear.x == 0.0


def test_a_slow_model_never_holds_the_safety_timer(
    make_policy: Callable[..., PolicyNode], rig: Any, fusion_model: Path, spin: Callable[..., bool]
) -> None:
    _, _, twists = rig

    class Slow:  # the real model, delayed as a model too big for the CPU would be
        def __init__(self, runner: OnnxPolicyRunner) -> None:
            self.runner, self.modality, self.input_hw = runner, runner.modality, runner.input_hw
            self.description = "slow " + runner.description

        def predict(self, rgb: Any, events: Any) -> Any:
            time.sleep(0.4)
            return self.runner.predict(rgb, events)

    policy = make_policy(Slow(OnnxPolicyRunner(fusion_model)), require_teleop=False, start_enabled=True)
    spin(lambda: False, timeout_s=1.5)
    times = [t for t, _ in twists.messages]
    assert all(m.linear.x == 0.0 for _, m in twists.messages)  # every action arrives too late
    assert len(times) >= 30  # the timer kept its rate meanwhile
    assert max(b - a for a, b in itertools.pairwise(times)) < 4 * PERIOD_S
    assert policy.statistics()["observations_skipped_busy"] > 0


def test_stamped_commands_and_diagnostics(
    make_policy: Callable[..., PolicyNode],
    make_node: Callable[..., Any],
    fusion_model: Path,
    spin: Callable[..., bool],
) -> None:
    node = make_node("policy_stamped_rig")
    Feed(node)
    stamped, diagnostics = Recorder(), Recorder()
    node.create_subscription(TwistStamped, "commands/velocity", stamped, COMMAND_QOS)
    node.create_subscription(DiagnosticArray, "/diagnostics", diagnostics, COMMAND_QOS)
    make_policy(
        model_path=str(fusion_model),
        require_teleop=False,
        start_enabled=True,
        stamped=True,
        frame_id="base_footprint",
        diagnostics_period_s=0.3,
        **FAST,
    )
    assert spin(lambda: len(stamped.messages) >= 10 and len(diagnostics.messages) >= 2)
    message = stamped.messages[-1][1]
    assert message.header.frame_id == "base_footprint"
    assert message.twist.linear.x == pytest.approx(float(EXPECTED[0]), abs=1e-5)
    (status,) = diagnostics.messages[-1][1].status
    values = {kv.key: kv.value for kv in status.values}
    assert status.message == "driving"
    for key in ("inference_ms_p99", "latency_receive_to_publish_ms_p99", "latency_stamp_to_publish_ms_p99"):
        assert float(values[key]) > 0
    assert values["enabled"] == "true"


def test_observations_of_the_wrong_size_are_refused_and_the_robot_stops(
    make_policy: Callable[..., PolicyNode],
    make_node: Callable[..., Any],
    fusion_model: Path,
    spin: Callable[..., bool],
) -> None:
    node = make_node("policy_size_rig")
    Feed(node, rgb=np.zeros((9, 16, 3), np.uint8), events=np.zeros((9, 16, 2), np.uint16))
    twists = Recorder()
    node.create_subscription(Twist, "commands/velocity", twists, COMMAND_QOS)
    policy = make_policy(model_path=str(fusion_model), require_teleop=False, start_enabled=True)
    assert spin(lambda: policy.counters["observations_rejected"] >= 3 and len(twists.messages) >= 3)
    assert all(m.linear.x == 0.0 for _, m in twists.messages)
    assert "the model takes 32x18" in policy._last_error


def test_the_oracle_baseline_drives_only_on_its_frames_ground_truth(
    make_policy: Callable[..., PolicyNode],
    make_node: Callable[..., Any],
    spin: Callable[..., bool],
    tmp_path: Path,
) -> None:
    """Without enavi-sim-node's truth (a robot) the oracle refuses every observation and the robot
    stays stopped; with the truth of the observation's own frame it drives; it never reuses the
    truth of an earlier frame."""
    gains = tmp_path / "gains.json"
    gains.write_text(
        '{"kp_omega": 1.0, "ki_omega": 0, "kd_omega": 0, "kp_v": 2.0, "ki_v": 0, "kd_v": 0, '
        '"height_setpoint": 0.9, "integral_limit": 1.0, "v_max_mps": 0.5, "omega_max_rps": 1.0}'
    )
    node = make_node("oracle_rig")
    twists = Recorder()
    node.create_subscription(Twist, "commands/velocity", twists, COMMAND_QOS)
    observations = node.create_publisher(SyncedObservation, "/enavi/observation", SENSOR_QOS)
    truths = node.create_publisher(PersonTruth, "/enavi_sim/person_truth", ORACLE_TRUTH_QOS)
    policy = make_policy(
        model_path=str(gains),
        backend="baseline",
        baseline_detector="oracle",
        require_teleop=False,
        start_enabled=True,
        **FAST,
    )
    assert spin(lambda: observations.get_subscription_count() >= 1 and truths.get_subscription_count() >= 1)
    frame = itertools.count(1)

    def publish(*, with_truth: bool) -> None:
        stamp = node.get_clock().now().to_msg()
        stamp.nanosec = (stamp.nanosec // 1000) * 1000 + next(frame) % 1000  # a stamp of its own
        if with_truth:  # on a 64x36 sensor: a box left of centre, 20 of 36 rows tall (the person far)
            truth = PersonTruth(visible=True, event_width=64, event_height=36, distance_m=3.0)
            truth.header.stamp = stamp
            truth.bbox_event_px = [5.0, 0.0, 15.0, 20.0]
            received = policy.counters["oracle_truths_received"]
            truths.publish(truth)
            assert spin(lambda: policy.counters["oracle_truths_received"] == received + 1)
        observations.publish(observation(RGB, EVENTS, stamp))

    # a robot: observations, no truth. Every one is refused; nothing but zeros goes out.
    for count in range(1, 6):
        publish(with_truth=False)
        assert spin(lambda: policy.counters["inference_errors"] >= count)  # noqa: B023 - used at once
    assert spin(lambda: len(twists.messages) >= 3)
    assert all(m.linear.x == 0.0 and m.angular.z == 0.0 for _, m in twists.messages)
    assert "oracle: no ground truth for the observation stamped" in policy.last_error
    # the simulator: each observation with its own frame's truth -> forward and turning left
    for count in range(1, 6):
        publish(with_truth=True)
        assert spin(lambda: policy.counters["inferences"] >= count)  # noqa: B023 - used at once
    assert spin(lambda: any(m.linear.x > 0.1 and m.angular.z > 0.1 for _, m in twists.messages))
    # the truth stops (a new frame without it): refused, although older frames' truth is still held
    errors = policy.counters["inference_errors"]
    publish(with_truth=False)
    assert spin(lambda: policy.counters["inference_errors"] == errors + 1)
    assert policy.counters["inferences"] == 5


@pytest.mark.parametrize(
    ("overrides", "error", "message"),
    [
        (
            {},
            PolicyRunnerError,
            "parameter model_path = '': name an exported .onnx file or a checkpoint folder",
        ),
        ({"model_path": "x.onnx", "backend": "tflite"}, PolicyCommandError, "parameter backend = 'tflite'"),
        (
            {"model_path": "x.onnx", "max_angular_rps": 0},
            PolicyCommandError,
            "parameter max_angular_rps = 0.0",
        ),
        (
            {"model_path": "x.onnx", "providers": ["cuda"]},
            PolicyRunnerError,
            "model_path x.onnx: no such file",
        ),
    ],
)
def test_bad_parameters_refuse_to_start(
    ros_context: Any, overrides: dict[str, Any], error: type[Exception], message: str
) -> None:
    with pytest.raises(error) as refused:
        PolicyNode(context=ros_context, parameter_overrides=overrides)
    assert str(refused.value).startswith(message)


def test_unavailable_providers_are_refused_by_main(
    fusion_model: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    status = main(
        ["enavi-policy-node", "--ros-args", "-p", f"model_path:={fusion_model}", "-p", "providers:=[cuda]"]
    )
    assert status == 1
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert line.startswith("enavi-policy-node: none of the execution providers ['cuda'] is available")


def test_params_file_loads_and_every_key_is_declared(ros_context: Any, fusion_model: Path) -> None:
    path = REPO_ROOT / "params" / "policy_node.yaml"
    values = yaml.safe_load(path.read_text())["/**"]["ros__parameters"]
    declared = {f.name for f in [*dataclasses.fields(CommandConfig), *dataclasses.fields(PolicyNodeConfig)]}
    assert set(values) == declared
    policy = PolicyNode(
        context=ros_context,
        cli_args=["--ros-args", "--params-file", str(path), "-p", f"model_path:={fusion_model}"],
    )
    try:
        for key, value in values.items():
            if key != "model_path":
                assert policy.get_parameter(key).value == value, key
    finally:
        policy.destroy_node()


@pytest.mark.slow
def test_sigterm_still_sends_the_last_zero(
    fusion_model: Path, make_node: Callable[..., Any], spin: Callable[..., bool]
) -> None:
    node = make_node("policy_sigterm_rig")
    Feed(node)
    twists = Recorder()
    node.create_subscription(Twist, "commands/velocity", twists, COMMAND_QOS)
    environment = {k: v for k, v in os.environ.items() if k != "_ROS_WHEELS_BOOTSTRAP_COMPLETE"}
    process = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys; from enavi_policy.runtime.policy_node import main; sys.exit(main())",
            "--ros-args",
            "-p",
            f"model_path:={fusion_model}",
            "-p",
            "require_teleop:=false",
            "-p",
            "start_enabled:=true",
        ],
        env=environment,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert spin(lambda: sum(m.linear.x != 0.0 for _, m in twists.messages) >= 5, timeout_s=30.0)
        process.send_signal(signal.SIGTERM)
        _, stderr = process.communicate(timeout=10)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 0, stderr[-2000:]
    spin(lambda: twists.messages[-1][1].linear.x == 0.0, timeout_s=2.0)
    assert twists.messages[-1][1].linear.x == 0.0


@pytest.mark.parametrize("backend", ["onnx", "oracle"])
def test_hostile_traffic_on_every_input_never_gives_a_bad_command_and_the_node_answers(
    backend: str,
    make_policy: Callable[..., PolicyNode],
    make_node: Callable[..., Any],
    fusion_model: Path,
    spin: Callable[..., bool],
    tmp_path: Path,
) -> None:
    """Random and extreme values on every subscribed topic (observations, the teleop heartbeat, the
    oracle's truth) for seconds: every command stays finite and within the limits, zeros come when
    the observations stop, and a good observation is answered afterwards."""
    from hostile_messages import extreme_int, hostile_message

    node = make_node("policy_hostile_rig")
    twists = Recorder()
    node.create_subscription(Twist, "commands/velocity", twists, COMMAND_QOS)
    observations = node.create_publisher(SyncedObservation, "/enavi/observation", SENSOR_QOS)
    heartbeat = node.create_publisher(Bool, "/enavi_teleop/active", ACTIVE_QOS)
    truths = node.create_publisher(PersonTruth, "/enavi_sim/person_truth", ORACLE_TRUTH_QOS)
    if backend == "oracle":
        gains = tmp_path / "gains.json"
        gains.write_text(
            '{"kp_omega": 1.0, "ki_omega": 0, "kd_omega": 0, "kp_v": 2.0, "ki_v": 0, "kd_v": 0, '
            '"height_setpoint": 0.9, "integral_limit": 1.0, "v_max_mps": 0.5, "omega_max_rps": 1.0}'
        )
        overrides: dict[str, Any] = {
            "model_path": str(gains),
            "backend": "baseline",
            "baseline_detector": "oracle",
        }
    else:
        overrides = {"model_path": str(fusion_model)}
    policy = make_policy(require_teleop=False, start_enabled=True, teleop_holdoff_s=0.1, **overrides, **FAST)
    subscribed = [observations, heartbeat] + ([truths] if backend == "oracle" else [])
    assert spin(lambda: all(p.get_subscription_count() >= 1 for p in subscribed))
    rng = np.random.default_rng(7)

    def near_valid() -> SyncedObservation:
        """The model's sizes and encodings, random pixels, an extreme stamp."""
        rgb = rng.integers(0, 256, (HEIGHT, WIDTH, 3), dtype=np.uint8)
        events = rng.integers(0, 65536, (HEIGHT, WIDTH, 2), dtype=np.int64).astype(np.uint16)
        message = observation(rgb, events)
        message.header.stamp.sec = extreme_int(rng, -(2**31), 2**31 - 1)
        message.header.stamp.nanosec = extreme_int(rng, 0, 2**32 - 1)
        return message

    deadline = time.monotonic() + 2.5
    sent = 0
    while time.monotonic() < deadline:
        message = (
            near_valid() if rng.random() < 0.4 else hostile_message(SyncedObservation, rng, max_bytes=5000)
        )
        observations.publish(message)
        sent += 1
        if rng.random() < 0.3:
            heartbeat.publish(hostile_message(Bool, rng))
        if backend == "oracle":
            truth = hostile_message(PersonTruth, rng)
            if rng.random() < 0.5:
                truth.header.stamp = message.header.stamp  # the observation's own frame
            truths.publish(truth)
        spin(lambda: False, timeout_s=0.005)
    assert spin(lambda: policy.counters["observations_received"] >= sent - 5, timeout_s=5.0)
    assert policy.counters["internal_errors"] == 0, policy.last_error
    assert policy.counters["observations_rejected"] > 0
    if backend == "oracle":
        assert 0 < policy.counters["oracle_truths_rejected"] < policy.counters["oracle_truths_received"]

    # The observations stop (and the heartbeat is silent): zeros, at the timer's rate.
    stopped_s = time.monotonic()
    assert spin(
        lambda: sum(m.linear.x == 0.0 and m.angular.z == 0.0 for m in twists.since(stopped_s)) >= 10, 3.0
    )
    last = twists.since(stopped_s)[-5:]
    assert all(m.linear.x == 0.0 and m.angular.z == 0.0 for m in last)

    # Good observations are still answered.
    answered = policy.counters["inferences"]
    for _ in range(10):
        stamp = node.get_clock().now().to_msg()
        if backend == "oracle":
            truth = PersonTruth(visible=True, event_width=64, event_height=36, distance_m=3.0)
            truth.header.stamp = stamp
            truth.bbox_event_px = [5.0, 0.0, 15.0, 20.0]
            truths.publish(truth)
            spin(lambda: False, timeout_s=0.02)
        observations.publish(observation(RGB, EVENTS, stamp))
        spin(lambda: False, timeout_s=PERIOD_S)
    assert spin(lambda: policy.counters["inferences"] >= answered + 5, timeout_s=3.0)
    assert spin(lambda: any(m.linear.x != 0.0 for m in twists.since(stopped_s)), timeout_s=2.0)
    if backend == "onnx":
        assert spin(
            lambda: twists.messages[-1][1].linear.x == pytest.approx(float(EXPECTED[0]), abs=1e-5),
            timeout_s=2.0,
        )
    commands = [(m.linear.x, m.angular.z) for _, m in twists.messages]
    assert all(np.isfinite(v) and np.isfinite(w) and abs(v) <= 0.5 and abs(w) <= 1.5 for v, w in commands)
    assert policy.counters["internal_errors"] == 0, policy.last_error


def test_a_failing_command_decision_sends_zeros_and_is_counted(
    make_policy: Callable[..., PolicyNode], rig: Any, fusion_model: Path, spin: Callable[..., bool]
) -> None:
    """The safety net of the safety net: should deciding a command ever raise (a bug), the timer
    still runs and sends zero instead of ending the node."""
    _, _, twists = rig
    policy = make_policy(model_path=str(fusion_model), require_teleop=False, start_enabled=True, **FAST)
    assert spin(lambda: sum(m.linear.x != 0.0 for _, m in twists.messages) >= 3)

    def broken_step(now_s: float, *, new_action: bool = False) -> Any:
        raise ZeroDivisionError("injected")

    policy.core.step = broken_step  # type: ignore[method-assign]
    broken_s = time.monotonic()
    assert spin(lambda: len(twists.since(broken_s + 0.05)) >= 5)
    assert all(m.linear.x == 0.0 and m.angular.z == 0.0 for m in twists.since(broken_s + 0.05))
    assert policy.counters["internal_errors"] >= 5
    assert "ZeroDivisionError: injected" in policy.last_error
