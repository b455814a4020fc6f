"""enavi-recorder in-process: real publishers, the real node, real bags read back with rosbags."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

pytestmark = pytest.mark.ros
pytest.importorskip("rclpy")

from rosbags.rosbag2 import Reader  # noqa: E402

from enavi_msgs_py import typestore  # noqa: E402
from enavi_recorder.episode import SIDECAR_NAME  # noqa: E402
from enavi_sync.codec.evt3 import Evt3Decoder  # noqa: E402
from enavi_testing.recorder_streams import StreamSpec, synthetic_messages  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parents[1]
TOPICS = {
    "events": "/event_camera/events",
    "image": "/image_raw",
    "camera_info": "/camera_info",
    "odom": "/odom",
    "commands": "/commands/velocity",
    "joy": "/joy",
}
SENSORS = ("events", "image", "camera_info")
TRIGGERS = "/enavi_recorder/triggers"


def _sensor_qos() -> Any:
    from rclpy.qos import qos_profile_sensor_data

    return qos_profile_sensor_data


def _reliable_qos() -> Any:
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    return QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


class Harness:
    """Publishers for the robot topics, a recorder, and ways to drive both."""

    def __init__(self, ros_context: Any, ros_executor: Any, make_node: Callable[..., Any], spin: Any) -> None:
        self.context, self.executor, self.spin = ros_context, ros_executor, spin
        self.node = make_node("robot_drivers")
        self.publishers: dict[str, Any] = {}
        self.published: dict[str, int] = {}
        self.recorders: list[Any] = []

    def publishers_for(self, items: list[tuple[int, str, Any]]) -> None:
        for _, role, message in items:
            if role not in self.publishers:
                self.publisher(role, type(message))

    def publisher(self, role: str, message_type: type, topic: str | None = None) -> Any:
        if role not in self.publishers:
            qos = _sensor_qos() if role in SENSORS else _reliable_qos()
            self.publishers[role] = self.node.create_publisher(message_type, topic or TOPICS[role], qos)
        return self.publishers[role]

    def recorder(self, output: Path, **parameters: Any) -> Any:
        from rclpy.parameter import Parameter

        from enavi_recorder.node import RecorderNode

        # tune_malloc is process-wide: leave the test process's allocator alone (the process tests
        # run the recorder with it).
        values = {
            "output_folder": str(output),
            "min_disk_free_mb": 1.0,
            "fsync": False,
            "tune_malloc": False,
            **parameters,
        }
        node = RecorderNode(
            context=self.context,
            parameter_overrides=[Parameter(name, value=value) for name, value in values.items()],
        )
        self.executor.add_node(node)
        self.recorders.append(node)
        return node

    def wait_subscribed(self, recorder: Any, roles: set[str]) -> None:
        """Wait until the recorder subscribed to ``roles`` and our publishers matched it."""
        assert self.spin(lambda: roles <= set(recorder._subscribed), timeout_s=10.0), recorder._subscribed
        publishers = [self.publishers[role] for role in roles if role in self.publishers]
        assert self.spin(lambda: all(p.get_subscription_count() > 0 for p in publishers), timeout_s=10.0)

    def publish(self, recorder: Any, items: list[tuple[int, str, Any]]) -> dict[str, list[bytes]]:
        """Publish serialized messages one by one; wait until the recorder has each."""
        from rclpy.serialization import serialize_message

        sent: dict[str, list[bytes]] = {}
        for _, role, message in items:
            data = message if isinstance(message, bytes) else serialize_message(message)
            self.publisher(role, type(message)).publish(data)
            sent.setdefault(role, []).append(data)
            count = self.published[role] = self.published.get(role, 0) + 1
            assert self.spin(lambda r=role, n=count: recorder._health._topics[r].received >= n, timeout_s=5.0)
        return sent

    def call(self, service: str) -> Any:
        from std_srvs.srv import Trigger

        client = self.node.create_client(Trigger, service)
        assert self.spin(client.service_is_ready, timeout_s=5.0)
        future = client.call_async(Trigger.Request())
        assert self.spin(future.done, timeout_s=5.0)
        self.node.destroy_client(client)
        return future.result()

    def close(self) -> None:
        for recorder in self.recorders:
            self.executor.remove_node(recorder)
            recorder.destroy_node()


@pytest.fixture
def harness(
    ros_context: Any, ros_executor: Any, make_node: Callable[..., Any], spin: Any
) -> Iterator[Harness]:
    harness = Harness(ros_context, ros_executor, make_node, spin)
    try:
        yield harness
    finally:
        harness.close()


def _bag_messages(folder: Path) -> dict[str, list[bytes]]:
    messages: dict[str, list[bytes]] = {}
    with Reader(folder) as reader:
        for connection, _, data in reader.messages():
            messages.setdefault(connection.topic, []).append(bytes(data))
    return messages


def _sidecar(folder: Path) -> dict[str, Any]:
    return yaml.safe_load((folder / SIDECAR_NAME).read_text())


def _stop_and_flush(harness: Harness, recorder: Any) -> Path:
    response = harness.call("/enavi_recorder/stop_episode")
    assert response.success, response.message
    folder = recorder.episode_folder
    assert recorder.wait_until_written(20.0)
    return folder


def test_recorder_writes_every_message_byte_identical_and_publishes_the_stream_triggers(
    harness: Harness, tmp_path: Path
) -> None:
    from diagnostic_msgs.msg import DiagnosticArray
    from enavi_msgs.msg import RecorderStatus, TriggerEvent
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    spec = StreamSpec(duration_s=1.5, dropped_frames=(7, 30), t0_host_ns=time.time_ns())
    messages = synthetic_messages(spec)
    harness.publishers_for(messages)
    recorder = harness.recorder(tmp_path, **{"episode.map": "office_a", "episode.operator": "ana"})
    harness.wait_subscribed(recorder, set(TOPICS))
    triggers: list[Any] = []
    harness.node.create_subscription(TriggerEvent, TRIGGERS, triggers.append, _reliable_qos())
    statuses: list[Any] = []
    latched = QoSProfile(
        depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
    )
    harness.node.create_subscription(RecorderStatus, "/enavi_recorder/status", statuses.append, latched)
    diagnostics: list[Any] = []
    harness.node.create_subscription(DiagnosticArray, "/diagnostics", diagnostics.append, _reliable_qos())

    response = harness.call("/enavi_recorder/start_episode")
    assert response.success and "office_a-P1-S1-normal-000" in response.message
    sent = harness.publish(recorder, messages)
    folder = _stop_and_flush(harness, recorder)

    recorded = _bag_messages(folder)
    for role, topic in TOPICS.items():
        assert recorded[topic] == sent[role], f"{topic}: bag differs from what was published"

    # The trigger topic carries exactly the edges in the stream, in order.
    decoder = Evt3Decoder(spec.event_width, spec.event_height)
    store = typestore()
    expected = []
    for data in sent["events"]:
        packet = store.deserialize_cdr(data, "event_camera_msgs/msg/EventPacket")
        _, edges = decoder.feed(packet.events)
        expected += [(int(t), bool(v), packet.seq) for t, v in zip(edges["t"], edges["value"], strict=True)]
    assert len(expected) == 2 * 45  # 30 Hz, 50 % duty, 1.5 s
    assert harness.spin(lambda: len(triggers) == len(expected), timeout_s=5.0)
    assert [(m.sensor_time_us, m.rising, m.packet_seq) for m in triggers] == expected
    in_bag = [store.deserialize_cdr(data, "enavi_msgs/msg/TriggerEvent") for data in recorded[TRIGGERS]]
    assert [(m.sensor_time_us, m.rising, m.packet_seq) for m in in_bag] == expected

    sidecar = _sidecar(folder)
    assert sidecar["status"] == "complete" and sidecar["episode"] == folder.name
    assert (sidecar["map"], sidecar["operator"], sidecar["source"]) == ("office_a", "ana", "enavi-recorder")
    assert sidecar["event_sensor"] == {"width": 640, "height": 360}
    assert sidecar["rgb_sensor"] == {"width": 64, "height": 48, "encoding": "rgb8"}
    assert sidecar["topics"]["events"] == "/event_camera/events"
    health = sidecar["recording_health"]
    assert health["trigger_edges_rising"] == 45 and health["event_packet_seq_gaps"] == 0
    assert health["frames_without_trigger"] == 0
    # The two dropped frames: their edges are judged once the stream has moved past them.
    assert health["triggers_without_frame"] == 2

    # Offered QoS recorded as the publishers offered it.
    with Reader(folder) as reader:
        qos = {c.topic: c.ext.offered_qos_profiles[0].reliability.name for c in reader.connections}  # type: ignore[union-attr]
    assert qos["/event_camera/events"] == "BEST_EFFORT" and qos["/odom"] == "RELIABLE"

    def events_counted() -> bool:
        counts = {topic.name: topic.message_count for topic in statuses[-1].topics} if statuses else {}
        return counts.get("/event_camera/events") == len(sent["events"])

    assert harness.spin(events_counted, timeout_s=3.0)
    status = statuses[-1]
    assert status.triggers_without_frame == 2 and status.episode_name == folder.name
    assert status.disk_free_bytes > 0 and status.bytes_written == sum(
        len(data) for topic in recorded.values() for data in topic
    )
    assert abs(status.expected_trigger_rate_hz - 30.0) < 1e-9

    assert harness.spin(lambda: bool(diagnostics), timeout_s=3.0)
    entries = {entry.name: entry for entry in diagnostics[-1].status}
    main = entries["enavi_recorder: recorder"]
    assert {value.key for value in main.values} >= {
        "event_packet_seq_gaps",
        "disk_free_bytes",
        "trigger_rate_hz",
    }
    assert "enavi_recorder: /event_camera/events" in entries


@pytest.fixture(scope="module")
def sim_episode(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One small enavi-sim episode (1 s, with its dropped frames and packets)."""
    from enavi_sim.cli import main as enavi_sim

    out = tmp_path_factory.mktemp("sim")
    arguments = ["--preset", "smoke", "--out", str(out), "--episodes", "1", "--duration-s", "1"]
    arguments += ["--calibration", "0", "--event-size", "320x180", "--rgb-size", "160x128"]
    assert enavi_sim(arguments) == 0
    (episode,) = [path for path in out.iterdir() if path.is_dir()]
    return episode


def test_replayed_sim_episode_is_recorded_byte_identical_with_its_faults_reported(
    harness: Harness, tmp_path: Path, sim_episode: Path
) -> None:
    from enavi_msgs.msg import TriggerEvent
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    store = typestore()
    with Reader(sim_episode) as reader:
        qos = {c.topic: c.ext.offered_qos_profiles[0] for c in reader.connections}  # type: ignore[union-attr]
        bag = [(c.topic, c.msgtype, bytes(data)) for c, _, data in reader.messages()]
    role_of = {topic: role for role, topic in TOPICS.items()}
    for topic, msgtype, _ in bag:
        role = role_of[topic]
        if role not in harness.publishers:
            package, _, name = msgtype.split("/")
            message_type = getattr(__import__(f"{package}.msg", fromlist=[name]), name)
            reliable = qos[topic].reliability.name == "RELIABLE"
            profile = QoSProfile(
                depth=1000,
                reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            )
            harness.publishers[role] = harness.node.create_publisher(message_type, topic, profile)
    recorder = harness.recorder(tmp_path)
    harness.wait_subscribed(recorder, set(TOPICS))
    triggers: list[Any] = []
    harness.node.create_subscription(TriggerEvent, TRIGGERS, triggers.append, _reliable_qos())
    assert harness.call("/enavi_recorder/start_episode").success
    sent = harness.publish(recorder, [(0, role_of[topic], data) for topic, _, data in bag])
    folder = _stop_and_flush(harness, recorder)

    recorded = _bag_messages(folder)
    for role, topic in TOPICS.items():
        assert recorded[topic] == sent[role], topic

    # What the sim put in the stream (and left out of it), as the recorder must report it.
    decoder = Evt3Decoder(320, 180)
    seqs, rising = [], []
    for data in sent["events"]:
        packet = store.deserialize_cdr(data, "event_camera_msgs/msg/EventPacket")
        seqs.append(packet.seq)
        _, edges = decoder.feed(packet.events)
        rising += [int(t) for t, value in zip(edges["t"], edges["value"], strict=True) if value]
    truth = np.load(sim_episode / "enavi_ground_truth.npz", allow_pickle=False)
    exposures = set(truth["exposure_t_sensor_us"].tolist())
    assert harness.spin(lambda: sum(m.rising for m in triggers) == len(rising), timeout_s=5.0)
    assert [m.sensor_time_us for m in triggers if m.rising] == rising
    health = _sidecar(folder)["recording_health"]
    assert health["event_packet_seq_gaps"] == seqs[-1] - seqs[0] + 1 - len(seqs) > 0
    assert health["trigger_edges_rising"] == len(rising)
    assert health["triggers_without_frame"] == len(set(rising) - exposures) > 0  # the dropped frames
    assert health["frames_without_trigger"] == len(exposures - set(rising))  # edges lost with packets

    # Both writers write the same sidecar format.
    ours, theirs = _sidecar(folder), _sidecar(sim_episode)
    assert [key for key in ours if key in theirs] == list(theirs)
    assert (theirs["source"], ours["source"]) == ("enavi-sim", "enavi-recorder")
    assert ours["event_sensor"] == theirs["event_sensor"] and ours["rgb_sensor"] == theirs["rgb_sensor"]


def test_latched_messages_are_in_every_episode(harness: Harness, tmp_path: Path) -> None:
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    latched = QoSProfile(
        depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
    )
    publisher = harness.node.create_publisher(String, "/robot_description_version", latched)
    publisher.publish(String(data="v7"))  # once, long before any episode (like /tf_static)
    recorder = harness.recorder(tmp_path, extra_topics=["/robot_description_version:std_msgs/msg/String"])
    assert harness.spin(lambda: recorder._health._topics["/robot_description_version"].received == 1)
    for _ in range(2):
        assert harness.call("/enavi_recorder/start_episode").success
        assert harness.call("/enavi_recorder/stop_episode").success
    assert recorder.wait_until_written(10.0)
    store = typestore()
    for folder in sorted(tmp_path.iterdir()):
        (data,) = _bag_messages(folder)["/robot_description_version"]
        assert store.deserialize_cdr(data, "std_msgs/msg/String").data == "v7"


def test_a_best_effort_publisher_joining_a_reliable_topic_is_heard(harness: Harness, tmp_path: Path) -> None:
    from nav_msgs.msg import Odometry
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    reliable = harness.publisher("odom", Odometry)
    recorder = harness.recorder(tmp_path, discovery_period_s=0.1)
    harness.wait_subscribed(recorder, {"odom"})
    assert recorder._subscribed["odom"].reliable
    best_effort = harness.node.create_publisher(
        Odometry, "/odom", QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
    )
    assert harness.spin(lambda: not recorder._subscribed["odom"].reliable, timeout_s=5.0)
    assert harness.spin(
        lambda: best_effort.get_subscription_count() > 0 and reliable.get_subscription_count() > 0
    )
    before = recorder._health._topics["odom"].received
    best_effort.publish(Odometry())
    reliable.publish(Odometry())
    assert harness.spin(lambda: recorder._health._topics["odom"].received == before + 2, timeout_s=5.0)


def test_services_refuse_what_makes_no_sense(harness: Harness, tmp_path: Path) -> None:
    recorder = harness.recorder(tmp_path)
    response = harness.call("/enavi_recorder/stop_episode")
    assert not response.success and response.message == "not recording"
    assert harness.call("/enavi_recorder/start_episode").success
    response = harness.call("/enavi_recorder/start_episode")
    assert not response.success and response.message.startswith("already recording lab-P1-S1-normal-000")
    assert harness.call("/enavi_recorder/stop_episode").success
    assert harness.call("/enavi_recorder/start_episode").success
    assert recorder.episode_folder.name == "lab-P1-S1-normal-001"  # never overwrites


def test_joystick_buttons_start_and_stop_episodes_on_the_press_edge(harness: Harness, tmp_path: Path) -> None:
    from sensor_msgs.msg import Joy

    recorder = harness.recorder(tmp_path, start_button=7, stop_button=6)
    harness.publisher("joy", Joy)
    harness.wait_subscribed(recorder, {"joy"})

    def joy(*pressed: int) -> tuple[int, str, Any]:
        message = Joy()
        message.buttons = [1 if index in pressed else 0 for index in range(11)]
        return (0, "joy", message)

    harness.publish(recorder, [joy(), joy(7)])
    assert recorder.recording
    first = recorder.episode_folder
    harness.publish(recorder, [joy(7), joy(7), joy()])  # held: no second start
    assert recorder.episode_folder == first
    harness.publish(recorder, [joy(6)])
    assert not recorder.recording
    harness.publish(recorder, [joy(), joy(7), joy(), joy(6)])
    assert recorder.wait_until_written(10.0)
    episodes = sorted(path.name for path in tmp_path.iterdir())
    assert episodes == ["lab-P1-S1-normal-000", "lab-P1-S1-normal-001"]
    # Each bag holds the Joy messages after its start press, up to and including its stop press.
    assert [len(_bag_messages(tmp_path / name)["/joy"]) for name in episodes] == [4, 2]


def test_a_topic_of_the_wrong_type_is_reported_and_the_others_recorded(
    harness: Harness, tmp_path: Path
) -> None:
    from std_msgs.msg import String

    spec = StreamSpec(duration_s=0.3, t0_host_ns=time.time_ns())
    messages = [item for item in synthetic_messages(spec) if item[1] != "odom"]
    harness.publishers_for(messages)
    wrong = harness.publisher("odom", String)
    recorder = harness.recorder(tmp_path, status_rate_hz=10.0)
    harness.wait_subscribed(recorder, set(TOPICS) - {"odom"})
    assert harness.call("/enavi_recorder/start_episode").success
    sent = harness.publish(recorder, messages)
    wrong.publish(String(data="not odometry"))
    folder = _stop_and_flush(harness, recorder)
    recorded = _bag_messages(folder)
    assert "/odom" not in recorded
    for role in set(TOPICS) - {"odom"}:
        assert recorded[TOPICS[role]] == sent[role]
    report = recorder._health.report(
        now_s=time.monotonic(), written_messages={}, written_bytes={}, dropped={}, disk_free_bytes=10**12
    )
    assert (
        "topic:/odom",
        "/odom has type std_msgs/msg/String, expected nav_msgs/msg/Odometry: not recorded",
    ) in report.warnings


def test_corrupt_event_packets_are_counted_recorded_and_do_not_stop_the_rest(
    harness: Harness, tmp_path: Path
) -> None:
    from event_camera_msgs.msg import EventPacket

    spec = StreamSpec(duration_s=0.5, t0_host_ns=time.time_ns())
    messages = synthetic_messages(spec)
    harness.publishers_for(messages)
    recorder = harness.recorder(tmp_path)
    harness.wait_subscribed(recorder, set(TOPICS))
    assert harness.call("/enavi_recorder/start_episode").success
    wrong_encoding = EventPacket(encoding="mono8", seq=10_000, events=b"\x00" * 64)
    # Cut through the CDR after the header: a message no EventPacket parser can read.
    from rclpy.serialization import serialize_message

    truncated = serialize_message(EventPacket(encoding="evt3", seq=10_001, events=b"\x01" * 64))[:30]
    half = len(messages) // 2
    items = [*messages[:half], (0, "events", wrong_encoding), (0, "events", truncated), *messages[half:]]
    sent = harness.publish(recorder, items)
    folder = _stop_and_flush(harness, recorder)
    recorded = _bag_messages(folder)
    for role, topic in TOPICS.items():
        assert recorded[topic] == sent[role]  # the corrupt packets too: recorded as received
    assert recorder._health.corrupt_packets == 2
    assert "EventPacket: truncated" in recorder._health.last_corrupt_reason
    assert _sidecar(folder)["recording_health"]["corrupt_event_packets"] == 2


def test_start_is_refused_below_the_disk_free_threshold(harness: Harness, tmp_path: Path) -> None:
    harness.recorder(tmp_path / "out", min_disk_free_mb=1e9)  # a petabyte
    response = harness.call("/enavi_recorder/start_episode")
    assert not response.success
    assert "MB free" in response.message and "below min_disk_free_mb=1e+09" in response.message
    assert not (tmp_path / "out").exists()


def test_episodes_split_automatically_and_lose_nothing_at_the_split(harness: Harness, tmp_path: Path) -> None:
    from nav_msgs.msg import Odometry

    recorder = harness.recorder(tmp_path, max_episode_duration_s=0.4, flush_interval_s=0.1, auto_start=True)
    harness.publisher("odom", Odometry)
    harness.wait_subscribed(recorder, {"odom"})
    sent: list[bytes] = []
    deadline = time.monotonic() + 1.5
    count = 0
    while time.monotonic() < deadline:
        message = Odometry()
        message.pose.pose.position.x = float(count)
        count += 1
        sent += harness.publish(recorder, [(0, "odom", message)])["odom"]
        harness.spin(lambda: False, timeout_s=0.01)
    recorder.stop_episode()
    assert recorder.wait_until_written(10.0)
    episodes = sorted(path for path in tmp_path.iterdir())
    assert len(episodes) >= 3
    assert [_sidecar(path)["status"] for path in episodes] == ["complete"] * len(episodes)
    assert "split after max_episode_duration_s=0.4" in _sidecar(episodes[0])["status_reason"]
    recorded = [data for path in episodes for data in _bag_messages(path).get("/odom", [])]
    assert recorded == sent


def test_missing_trigger_line_tells_the_operator_what_to_set(harness: Harness, tmp_path: Path) -> None:
    spec = StreamSpec(duration_s=1.2, trigger_rate_hz=0.0, t0_host_ns=time.time_ns())
    messages = [item for item in synthetic_messages(spec) if item[1] in ("events", "image")]
    recorder = harness.recorder(tmp_path, status_rate_hz=20.0, warning_throttle_s=100.0)
    harness.publishers_for(messages)
    harness.wait_subscribed(recorder, {"events", "image"})
    start = time.monotonic()
    for t_ns, role, message in messages:  # in real time: the warning needs a second without edges
        while time.monotonic() - start < (t_ns - spec.t0_host_ns) * 1e-9:
            harness.spin(lambda: False, timeout_s=0.002)
        harness.publish(recorder, [(t_ns, role, message)])
    report = recorder._health.report(
        now_s=time.monotonic(), written_messages={}, written_bytes={}, dropped={}, disk_free_bytes=10**12
    )
    warning = dict(report.warnings)["trigger_missing"]
    assert "set the event camera driver's trigger_in_mode to external" in warning
    assert recorder._health.rising == 0


def test_params_file_loads_and_every_key_is_declared(harness: Harness, tmp_path: Path) -> None:
    from enavi_recorder.node import RecorderNode

    params_file = REPO_ROOT / "params" / "recorder.yaml"
    node = RecorderNode(
        context=harness.context,
        cli_args=[
            "--ros-args",
            "--params-file",
            str(params_file),
            "-p",
            f"output_folder:={tmp_path}",
            "-p",
            "tune_malloc:=false",
        ],
    )
    try:
        keys = yaml.safe_load(params_file.read_text())["/**"]["ros__parameters"]

        def flatten(tree: dict[str, Any], prefix: str = "") -> list[str]:
            names = []
            for key, value in tree.items():
                names += flatten(value, f"{prefix}{key}.") if isinstance(value, dict) else [prefix + key]
            return names

        def flatten_values(tree: dict[str, Any]) -> list[Any]:
            values = []
            for value in tree.values():
                values += flatten_values(value) if isinstance(value, dict) else [value]
            return values

        undeclared = [name for name in flatten(keys) if not node.has_parameter(name)]
        assert undeclared == []
        file_values = dict(zip(flatten(keys), flatten_values(keys), strict=True))
        overridden = {"output_folder", "tune_malloc"}
        not_read = {
            name: value
            for name, value in file_values.items()
            if name not in overridden and node.get_parameter(name).value != value
        }
        assert not_read == {}
        assert node.config.storage == "mcap" and node.config.flush_interval_s == 1.0
    finally:
        node.destroy_node()


def test_a_bad_parameter_is_refused_with_its_name(harness: Harness, tmp_path: Path) -> None:
    from enavi_recorder.errors import RecorderError

    with pytest.raises(RecorderError, match="parameter storage = 'tape'"):
        harness.recorder(tmp_path, storage="tape")
    with pytest.raises(RecorderError, match="parameter storage = 5: must be a string"):
        harness.recorder(tmp_path, storage=5)
    with pytest.raises(RecorderError, match=r"parameter flush_interval_s = -1.0: must be >= 0.05 and <= 600"):
        harness.recorder(tmp_path, flush_interval_s=-1.0)
    assert harness.recorder(tmp_path, flush_interval_s=2).config.flush_interval_s == 2.0  # YAML "2"
    with pytest.raises(RecorderError, match=r"parameter episode\.lighting = 'dusk'"):
        harness.recorder(tmp_path, **{"episode.lighting": "dusk"})
    with pytest.raises(RecorderError, match="parameter extra_topics = 5: must be a list of strings"):
        harness.recorder(tmp_path, extra_topics=5)
    extra = harness.recorder(tmp_path, extra_topics=["/battery:sensor_msgs/msg/BatteryState"])
    assert extra.config.extra_topics == ("/battery:sensor_msgs/msg/BatteryState",)
    assert harness.recorder(tmp_path).config.extra_topics == ()  # unset: none


def _statuses(harness: Harness) -> list[Any]:
    from enavi_msgs.msg import RecorderStatus
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    statuses: list[Any] = []
    latched = QoSProfile(
        depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
    )
    harness.node.create_subscription(RecorderStatus, "/enavi_recorder/status", statuses.append, latched)
    return statuses


def test_seq_alternating_between_0_and_uint64_max_does_not_stop_the_recorder(
    harness: Harness, tmp_path: Path
) -> None:
    """Issue 15, 1: the lost-packet count once outgrew the status message's uint64 and the node died."""
    from rclpy.serialization import serialize_message

    spec = StreamSpec(duration_s=0.4, t0_host_ns=time.time_ns())
    packets = [message for _, role, message in synthetic_messages(spec) if role == "events"]
    recorder = harness.recorder(tmp_path, status_rate_hz=20.0, auto_start=True)
    harness.publisher("events", type(packets[0]))
    harness.wait_subscribed(recorder, {"events"})
    statuses = _statuses(harness)
    items = []
    for index, packet in enumerate(packets):
        packet.seq = 0 if index % 2 == 0 else 2**64 - 1
        items.append((0, "events", serialize_message(packet)))
    harness.publish(recorder, items)
    count = len(statuses)
    assert harness.spin(lambda: len(statuses) >= count + 3, timeout_s=5.0)  # the status timer goes on
    status = statuses[-1]
    assert status.recording and status.event_packet_seq_gaps == 0
    assert any("seq jump" in warning for past in statuses for warning in past.warnings)
    assert recorder._health.seq_jumps == len(packets) // 2
    assert recorder.internal_errors == 0
    folder = _stop_and_flush(harness, recorder)
    assert _sidecar(folder)["status"] == "complete"  # not interrupted: the node never stopped
    assert _sidecar(folder)["recording_health"]["event_packet_seq_jumps"] == len(packets) // 2
    assert len(_bag_messages(folder)[TOPICS["events"]]) == len(packets)


def test_hostile_traffic_on_every_topic_leaves_the_recorder_recording_and_counting(
    harness: Harness, tmp_path: Path
) -> None:
    """Random and extreme field values, and bytes that are no message, on every subscribed topic."""
    from event_camera_msgs.msg import EventPacket
    from geometry_msgs.msg import Twist
    from hostile_messages import extreme_int, garbage_bytes, hostile_message
    from nav_msgs.msg import Odometry
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import CameraInfo, Image, Joy

    types = {"events": EventPacket, "image": Image, "camera_info": CameraInfo, "odom": Odometry}
    types |= {"commands": Twist, "joy": Joy}
    for role, message_type in types.items():
        harness.publisher(role, message_type)
    # Joy buttons 0 and 1 start and stop episodes: hostile Joy presses them at random.
    recorder = harness.recorder(tmp_path, auto_start=True, start_button=0, stop_button=1, status_rate_hz=10.0)
    harness.wait_subscribed(recorder, set(TOPICS))
    statuses = _statuses(harness)
    rng = np.random.default_rng(15)
    spec = StreamSpec(duration_s=0.5, t0_host_ns=time.time_ns())
    evt3 = [m.events for _, role, m in synthetic_messages(spec) if role == "events"]

    def near_valid_packet() -> EventPacket:
        """An evt3 packet with real or random event bytes and extreme header fields."""
        packet = EventPacket(encoding="evt3")
        packet.header.stamp.sec = extreme_int(rng, -(2**31), 2**31 - 1)
        packet.header.stamp.nanosec = extreme_int(rng, 0, 999_999_999)
        packet.width, packet.height = (extreme_int(rng, 0, 2**32 - 1) for _ in range(2))
        if rng.random() < 0.5:
            packet.width, packet.height = 640, 360
        packet.seq = extreme_int(rng, 0, 2**64 - 1)
        packet.time_base = extreme_int(rng, 0, 2**64 - 1)
        packet.events = evt3[int(rng.integers(len(evt3)))] if rng.random() < 0.5 else garbage_bytes(rng)
        return packet

    sent = 0
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline:
        for role, message_type in types.items():
            kind = rng.random()
            if role == "events" and kind < 0.4:
                data = serialize_message(near_valid_packet())
            elif kind < 0.8 or role == "commands":  # Twist is bounded: DDS refuses to send more bytes
                data = serialize_message(hostile_message(message_type, rng, max_bytes=20_000))
            else:
                data = garbage_bytes(rng)
            harness.publishers[role].publish(data)
            sent += 1
        harness.spin(lambda: False, timeout_s=0.002)
    harness.spin(lambda: sum(topic.received for topic in recorder._health._topics.values()) >= sent, 5.0)

    # Alive and answering: status goes on, a service call works, good packets still give triggers.
    count = len(statuses)
    assert harness.spin(lambda: len(statuses) >= count + 2, timeout_s=5.0)
    assert recorder.internal_errors == 0
    recorder.stop_episode()
    assert recorder.wait_until_written(20.0)
    # Every episode the Joy buttons opened was closed with its counts; together they say what the
    # trigger scan could not use.
    episodes = sorted(tmp_path.iterdir())
    sidecars = [_sidecar(folder) for folder in episodes]
    assert len(episodes) > 1 and {sidecar["status"] for sidecar in sidecars} == {"complete"}
    totals = {
        key: sum(sidecar["recording_health"][key] for sidecar in sidecars)
        for key in ("corrupt_event_packets", "event_packet_seq_jumps")
    }
    assert totals["corrupt_event_packets"] > 0 and totals["event_packet_seq_jumps"] > 0
    assert all(0 <= status.event_packet_seq_gaps <= 2**64 - 1 for status in statuses)
    assert harness.call("/enavi_recorder/start_episode").success
    from enavi_msgs.msg import TriggerEvent
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    triggers: list[Any] = []
    deep = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    harness.node.create_subscription(TriggerEvent, TRIGGERS, triggers.append, deep)
    assert harness.spin(lambda: recorder._trigger_publisher.get_subscription_count() > 0, timeout_s=5.0)
    good = StreamSpec(duration_s=0.5, t0_host_ns=time.time_ns(), seed=3)  # its seq starts again at 0
    harness.publish(recorder, [item for item in synthetic_messages(good) if item[1] == "events"])
    assert harness.spin(lambda: sum(m.rising for m in triggers) == 15, timeout_s=5.0)  # 0.5 s at 30 Hz
    folder = _stop_and_flush(harness, recorder)
    assert _sidecar(folder)["status"] == "complete"
    assert _bag_messages(folder)[TOPICS["events"]]
    assert recorder.internal_errors == 0
