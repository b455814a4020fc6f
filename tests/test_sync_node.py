"""enavi-sync-node in-process: a bag played into it gives exactly enavi-convert's rows."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from enavi_sync.commands.convert import main as convert_main
from enavi_sync.core.episode_source import open_source, raw_messages
from enavi_sync.core.sync_params import SyncParams
from enavi_sync.formats import episode_file as ef
from enavi_testing.sync_episodes import EpisodeSpec, write_episode

pytestmark = pytest.mark.ros

OUT = (32, 24)


def _params_file(tmp_path: Path, **values: object) -> Path:
    path = tmp_path / "sync.yaml"
    lines = ["/**:", "  ros__parameters:", f"    output_width: {OUT[0]}", f"    output_height: {OUT[1]}"]
    lines += [f"    {key}: {json.dumps(value)}" for key, value in values.items()]
    path.write_text("\n".join(lines) + "\n")
    return path


class _Player:
    """Publishes a bag's serialized messages one at a time, /clock first, each one taken before the next."""

    def __init__(self, make_node: Any, spin: Any, sync_node: Any, observations: list[Any]) -> None:
        from enavi_msgs.msg import SyncedObservation
        from event_camera_msgs.msg import EventPacket
        from geometry_msgs.msg import Twist
        from nav_msgs.msg import Odometry
        from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import Image

        self.node = make_node("bag_player")
        self.spin = spin
        self.sync_node = sync_node
        reliable = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        self.publishers = {
            "events": self.node.create_publisher(
                EventPacket, "/event_camera/events", qos_profile_sensor_data
            ),
            "image": self.node.create_publisher(Image, "/image_raw", qos_profile_sensor_data),
            "odom": self.node.create_publisher(Odometry, "/odom", reliable),
            "commands": self.node.create_publisher(Twist, "/commands/velocity", reliable),
        }
        self.clock = self.node.create_publisher(Clock, "/clock", 10)
        self.clock_type = Clock
        best_effort = QoSProfile(depth=200, reliability=ReliabilityPolicy.BEST_EFFORT)
        self.node.create_subscription(
            SyncedObservation, "/enavi/observation", observations.append, best_effort
        )
        connected = spin(
            lambda: (
                all(p.get_subscription_count() >= 1 for p in [*self.publishers.values(), self.clock])
                and self.sync_node.count_subscribers("/enavi/observation") >= 1
                and self.sync_node._publisher.get_subscription_count() >= 1
            ),
            timeout_s=10.0,
        )
        assert connected, "player and node did not discover each other"

    def advance_clock(self, log_ns: int) -> None:
        clock = self.clock_type()
        clock.clock.sec, clock.clock.nanosec = divmod(log_ns, 1_000_000_000)
        self.clock.publish(clock)
        assert self.spin(lambda: self.sync_node.get_clock().now().nanoseconds == log_ns, timeout_s=5.0)

    def play(self, role: str, log_ns: int, raw: bytes) -> None:
        self.advance_clock(log_ns)
        before = self.sync_node.received[role]
        self.publishers[role].publish(bytes(raw))
        assert self.spin(lambda: self.sync_node.received[role] > before, timeout_s=5.0), f"{role} lost"


def test_a_bag_played_into_the_node_gives_the_converters_rows(
    tmp_path: Path, ros_context: Any, ros_executor: Any, make_node: Any, spin: Any
) -> None:
    from enavi_sync.node import SyncNode, observation_arrays

    spec = EpisodeSpec(
        duration_s=1.2,
        packet_us=2_000,
        drop_frames=frozenset({9}),
        drop_edges=frozenset({20}),
        drop_packets=frozenset({300}),
        ground_truth=False,
        seed=7,
    )
    write_episode(tmp_path / "bags", spec)
    params = _params_file(tmp_path)
    assert (
        convert_main([str(tmp_path / "bags"), "--out", str(tmp_path / "out"), "--params", str(params)]) == 0
    )

    node = SyncNode(
        context=ros_context,
        cli_args=["--ros-args", "--params-file", str(params), "-p", "use_sim_time:=true"],
    )
    ros_executor.add_node(node)
    observations: list[Any] = []
    try:
        player = _Player(make_node, spin, node, observations)
        source = open_source(tmp_path / "bags" / spec.name, SyncParams())
        last_ns = 0
        for role, log_ns, raw, _ in raw_messages(source):
            player.play(role, log_ns, raw)
            last_ns = log_ns
        # The bag is over: no odometry follows the last windows. Once the node's clock is past the
        # late-odometry timeout (0.1 s) it publishes them with the samples they have, as the
        # converter does at the end of the bag.
        player.advance_clock(last_ns + 500_000_000)
        spin(lambda: False, timeout_s=0.3)  # the last observations in flight
    finally:
        ros_executor.remove_node(node)
        node.destroy_node()

    with ef.open_episode(tmp_path / "out" / f"{spec.name}.h5") as episode:
        rows = len(episode)
        assert rows >= 30
        assert len(observations) == rows  # every frame, none twice
        for row, message in enumerate(observations):
            rgb, events = observation_arrays(message)
            assert message.frame_index == episode[ef.FRAME_INDEX][row]
            assert (message.window_start_us, message.window_end_us) == tuple(episode[ef.WINDOW_US][row])
            assert message.event_count == episode[ef.EVENT_COUNT][row]
            np.testing.assert_array_equal(events, episode[ef.EVENTS][row])
            np.testing.assert_array_equal(rgb, episode[ef.RGB][row])
            action = episode[ef.ACTION][row]
            assert message.action_known == bool(np.isfinite(action).all())
            assert np.float32(message.action.linear.x) == action[0]
            assert np.float32(message.action.angular.z) == action[1]
            cmd = episode[ef.CMD][row]
            assert message.command_known == bool(np.isfinite(cmd).all())
            if message.command_known:
                assert (np.float32(message.command.linear.x), np.float32(message.command.angular.z)) == tuple(
                    cmd
                )
            stamp = message.header.stamp.sec * 1_000_000_000 + message.header.stamp.nanosec
            assert stamp == episode[ef.T_HOST_NS][row]
        flags = episode[ef.FLAGS][: len(observations)]
        assert (flags & ef.FLAG_AFTER_DROPPED_FRAME).any() and (flags & ef.FLAG_INTERPOLATED_TRIGGER).any()
    assert node.restarts == 0


def test_node_publishes_diagnostics_and_refuses_bad_parameters(
    tmp_path: Path, ros_context: Any, ros_executor: Any, make_node: Any, spin: Any
) -> None:
    from diagnostic_msgs.msg import DiagnosticArray

    from enavi_sync.errors import SyncError
    from enavi_sync.node import SyncNode

    with pytest.raises(SyncError, match="window_mode = 'sometimes' must be one of"):
        SyncNode(context=ros_context, cli_args=["--ros-args", "-p", "window_mode:=sometimes"])
    node = SyncNode(
        context=ros_context,
        cli_args=[
            "--ros-args",
            "--params-file",
            str(_params_file(tmp_path)),
            "-p",
            "diagnostics_period_s:=0.1",
        ],
    )
    ros_executor.add_node(node)
    received: list[Any] = []
    listener = make_node("diagnostics_listener")
    listener.create_subscription(DiagnosticArray, "/diagnostics", received.append, 10)
    try:
        assert spin(lambda: bool(received), timeout_s=5.0)
    finally:
        ros_executor.remove_node(node)
        node.destroy_node()
    status = received[-1].status[0]
    values = {kv.key: kv.value for kv in status.values}
    assert status.name == "enavi_sync_node: synchronization"
    assert values["published"] == "0" and "dropped_frames" in values and "latency_p99_ms" in values


def test_params_file_keys_are_all_declared_and_give_the_defaults(ros_context: Any) -> None:
    import yaml

    from enavi_sync.core.sync_params import NodeParams, load_params_file
    from enavi_sync.node import SyncNode

    path = Path(__file__).resolve().parent.parent / "params" / "sync.yaml"
    keys = set(yaml.safe_load(path.read_text())["/**"]["ros__parameters"])
    node = SyncNode(context=ros_context, cli_args=["--ros-args", "--params-file", str(path)])
    try:
        builtin = {"use_sim_time", "start_type_description_service"}
        declared = {name for name in node._parameters if name not in builtin}
        assert keys == declared
        assert node.params == SyncParams() and node.node_params == NodeParams()
    finally:
        node.destroy_node()
    assert load_params_file(path) == SyncParams()


def test_command_line_help_and_a_refused_parameter() -> None:
    import subprocess
    import sys

    import yaml

    script = "import sys; from enavi_sync.node import main; sys.exit(main(sys.argv))"
    shown = subprocess.run(
        [sys.executable, "-c", script, "--help"], capture_output=True, text=True, timeout=60, check=False
    )
    assert shown.returncode == 0
    path = Path(__file__).resolve().parent.parent / "params" / "sync.yaml"
    for key in yaml.safe_load(path.read_text())["/**"]["ros__parameters"]:
        assert f"\n  {key} = " in shown.stdout
    refused = subprocess.run(
        [sys.executable, "-c", script, "--ros-args", "-p", "output_width:=0"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert refused.returncode == 1
    assert refused.stderr.strip().splitlines() == [
        "enavi-sync-node: sync parameter output_width = 0 must be positive"
    ]


def _raw_publishers(make_node: Any) -> tuple[Any, dict[str, Any]]:
    from event_camera_msgs.msg import EventPacket
    from geometry_msgs.msg import Twist
    from nav_msgs.msg import Odometry
    from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from sensor_msgs.msg import Image

    node = make_node("hostile_player")
    reliable = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
    deep_sensor = QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT)
    publishers = {
        "events": node.create_publisher(EventPacket, "/event_camera/events", deep_sensor),
        "image": node.create_publisher(Image, "/image_raw", qos_profile_sensor_data),
        "odom": node.create_publisher(Odometry, "/odom", reliable),
        "commands": node.create_publisher(Twist, "/commands/velocity", reliable),
    }
    return node, publishers


def test_an_impossible_sensor_size_restarts_the_synchronization_and_the_node_goes_on(
    tmp_path: Path, ros_context: Any, ros_executor: Any, make_node: Any, spin: Any
) -> None:
    """Issue 15, 2: at start-up and after a restart, a 4294967295x4294967295 packet ended the node."""
    from enavi_sync.codec.event_packet import serialize_event_packet
    from enavi_sync.node import SyncNode

    node = SyncNode(
        context=ros_context, cli_args=["--ros-args", "--params-file", str(_params_file(tmp_path))]
    )
    ros_executor.add_node(node)
    try:
        _, publishers = _raw_publishers(make_node)
        assert spin(lambda: publishers["events"].get_subscription_count() >= 1, timeout_s=10.0)
        events = publishers["events"]
        words = b"\x00\x80\x05\x60\x02\x00\x03\x28"  # TIME_HIGH, TIME_LOW, ADDR_Y, ADDR_X: one event

        def packet(seq: int, width: int, height: int) -> bytes:
            return serialize_event_packet(
                stamp_ns=1_000_000 * seq, frame_id="cam", width=width, height=height, seq=seq, events=words
            )

        for seq in (1, 2):  # at start-up, then after the restart the first one caused
            events.publish(packet(seq, 2**32 - 1, 2**32 - 1))
            assert spin(lambda s=seq: node.received["events"] == s and node.restarts == s, timeout_s=5.0)
        assert node.refused["events"] == 2 and node.internal_errors == 0
        assert "its header gives a sensor size 4294967295x4294967295 outside 1..2048" in node._last_error
        events.publish(packet(3, 64, 48))
        assert spin(lambda: node.received["events"] == 3, timeout_s=5.0)
        assert node.synchronizer.event_size == (64, 48) and node.restarts == 2
    finally:
        ros_executor.remove_node(node)
        node.destroy_node()


def test_hostile_traffic_on_every_input_and_the_node_still_synchronizes(
    tmp_path: Path, ros_context: Any, ros_executor: Any, make_node: Any, spin: Any
) -> None:
    """Random and extreme values (and bytes that are no message) on all four inputs for seconds,
    then a good episode: its frames come out, and the counters say what was refused."""
    import time

    from enavi_msgs.msg import SyncedObservation
    from event_camera_msgs.msg import EventPacket
    from geometry_msgs.msg import Twist
    from hostile_messages import extreme_int, garbage_bytes, hostile_message
    from nav_msgs.msg import Odometry
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import Image

    from enavi_sync.codec.event_packet import serialize_event_packet
    from enavi_sync.node import SyncNode

    spec = EpisodeSpec(duration_s=1.0, packet_us=4_000, ground_truth=False, seed=5)  # the EVK4's 4 ms
    write_episode(tmp_path / "bags", spec)
    good = list(raw_messages(open_source(tmp_path / "bags" / spec.name, SyncParams())))
    good_packets = [raw for role, _, raw, _ in good if role == "events"]
    node = SyncNode(
        context=ros_context, cli_args=["--ros-args", "--params-file", str(_params_file(tmp_path))]
    )
    ros_executor.add_node(node)
    observations: list[Any] = []
    try:
        player, publishers = _raw_publishers(make_node)
        player.create_subscription(
            SyncedObservation,
            "/enavi/observation",
            observations.append,
            QoSProfile(depth=200, reliability=ReliabilityPolicy.BEST_EFFORT),
        )
        assert spin(lambda: all(p.get_subscription_count() >= 1 for p in publishers.values()), timeout_s=10.0)
        rng = np.random.default_rng(2)
        types = {"events": EventPacket, "image": Image, "odom": Odometry, "commands": Twist}

        def near_valid(role: str) -> bytes:
            if role == "events":
                from enavi_sync.codec.event_packet import parse_event_packet

                events = parse_event_packet(good_packets[int(rng.integers(len(good_packets)))]).events
                choice = rng.random()
                # Random words cost the windower most (each time jump opens segments, about 0.1 s
                # per 5 kB, docs/hostile-input.md): short ones keep the traffic going.
                garbage = garbage_bytes(rng, max_size=200) + (b"\x01" if choice < 0.7 else b"")
                data = bytes(events) if choice < 0.5 else garbage
                return serialize_event_packet(
                    stamp_ns=extreme_int(rng, -(2**31) * 10**9, (2**31 - 1) * 10**9),
                    frame_id="event_camera",
                    width=extreme_int(rng, 0, 2**32 - 1) if rng.random() < 0.5 else 64,
                    height=extreme_int(rng, 0, 2**32 - 1) if rng.random() < 0.5 else 48,
                    seq=extreme_int(rng, 0, 2**64 - 1),
                    events=data,
                )
            image = Image(
                encoding=str(rng.choice(["rgb8", "bgr8", "mono8", "bayer_rggb8", "rgba8", "16UC1"]))
            )
            image.width, image.height = (
                int(rng.choice([0, 1, 2, 3, 80, 40_000, 2**32 - 1])) for _ in range(2)
            )
            image.step = int(rng.choice([0, image.width, 3 * image.width, 2**32 - 1])) % 2**32
            image.data = rng.integers(
                0, 256, int(rng.choice([0, 1, 3 * 80 * 64, 120_000])), np.uint8
            ).tobytes()
            image.header.stamp.sec = extreme_int(rng, -(2**31), 2**31 - 1)
            return serialize_message(image)

        sent = dict.fromkeys(types, 0)
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:
            for role, message_type in types.items():
                kind = rng.random()
                if kind < 0.4 and role in ("events", "image"):
                    data = near_valid(role)
                elif kind < 0.85 or role == "commands":  # Twist is bounded: DDS sends no more bytes
                    # Random event bytes are the slow case (above): at most 2 kB of them here.
                    size = 2_000 if role == "events" else 20_000
                    data = serialize_message(hostile_message(message_type, rng, max_bytes=size))
                else:
                    data = garbage_bytes(rng)
                publishers[role].publish(data)
                sent[role] += 1
            spin(lambda: False, timeout_s=0.002)
        spin(
            lambda: node.received["odom"] + node.received["commands"] >= sent["odom"] + sent["commands"] - 60,
            5.0,
        )
        assert node.internal_errors == 0, node.last_internal_error
        assert node.restarts > 0 and node.refused["events"] > 0 and node.refused["image"] > 0

        # A good episode after it: the node synchronizes it (a restart may take the first frames).
        published = node.published
        for role, _, raw, _ in good:
            before = node.received[role]
            publishers[role].publish(bytes(raw))
            assert spin(lambda r=role, b=before: node.received[r] > b, timeout_s=5.0), f"{role} lost"
        assert spin(lambda: node.published - published >= 15, timeout_s=5.0), node.synchronizer.repairs()
        assert node.internal_errors == 0, node.last_internal_error
        good_rows = [m for m in observations if m.rgb.width == OUT[0] and m.event_count > 0]
        assert len(good_rows) >= 15
    finally:
        ros_executor.remove_node(node)
        node.destroy_node()
