"""``enavi-recorder``: the trigger-aware rosbag2 recorder node (the ROS shell around the cores).

Run it with ``enavi-recorder --ros-args --params-file params/recorder.yaml``.

Interfaces (node name ``enavi_recorder``):

- subscribes, raw (serialized bytes, never deserialized for recording), to every configured
  topic once a publisher appears on the graph, with QoS adapted to the publishers
  (:mod:`enavi_recorder.qos`); a topic whose publishers offer a type other than the configured
  one is reported and not recorded, the others go on;
- ``~/start_episode``, ``~/stop_episode`` (``std_srvs/Trigger``), and optionally two ``/joy``
  buttons (``start_button``, ``stop_button``, edge-triggered) do the same;
- ``~/triggers`` (``enavi_msgs/TriggerEvent``, reliable): one message per trigger edge found in
  the EVT3 stream; recorded in the bag as its own topic;
- ``~/status`` (``enavi_msgs/RecorderStatus``, reliable + transient_local) and
  ``/diagnostics`` at ``status_rate_hz``.

Threads: the executor thread runs every callback; it only parses the few header fields it needs
(:mod:`enavi_recorder.cdr`), scans EventPackets for trigger edges and queues the bytes. A
writer thread (:class:`enavi_recorder.writer.EpisodeWriter`) does all disk I/O. Bag timestamps
are the messages' receive times (rmw ``received_timestamp``), or the node clock under
``use_sim_time``.

Hostile input never ends the node (``docs/hostile-input.md``): every message is recorded as
received; what the scan cannot use is counted (``corrupt_event_packets``, seq gaps and jumps,
saturating at the status message's uint64), and an error met while handling a message or a timer
(a bug) is logged (throttled), counted (``internal_errors`` on ``/diagnostics``) and reported in
``~/status`` while the node goes on.

On SIGINT/SIGTERM the open episode is ended (``interrupted``), the queue is written out, the bag
closed and the sidecar written. After SIGKILL the bag folder holds every segment flushed before
(at most ``flush_interval_s`` plus the queue are lost; see :mod:`enavi_recorder.bag`).
"""

from __future__ import annotations

import collections
import dataclasses
import importlib
import time
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from enavi_msgs.msg import RecorderStatus, TopicStatus, TriggerEvent
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import Joy
from std_srvs.srv import Trigger

from enavi_common.cli import command
from enavi_common.node_support import declare_config, parameter_help, read_config, run_node
from enavi_msgs_py import typestore
from enavi_recorder.cdr import CdrError, parse_event_packet, parse_image_info
from enavi_recorder.config import EVENTS, IMAGE, EpisodeInfo, RecorderConfig, TopicSpec
from enavi_recorder.episode import (
    STATUS_COMPLETE,
    STATUS_INTERRUPTED,
    Sidecar,
    disk_free_bytes,
    next_episode_name,
)
from enavi_recorder.errors import RecorderError
from enavi_recorder.health import UINT64_MAX, StreamHealth, WarningThrottle
from enavi_recorder.memory import tune_malloc
from enavi_recorder.qos import offered_qos, subscription_qos
from enavi_recorder.triggers import TriggerScanner
from enavi_recorder.writer import EpisodeWriter
from enavi_sync.codec.pixel_map import sensor_size_problem

if TYPE_CHECKING:
    from collections.abc import Sequence

    from rclpy.subscription import Subscription
    from rclpy.topic_endpoint_info import TopicEndpointInfo
    from rosbags.interfaces import Qos

__all__ = ["RecorderNode", "main"]

NODE_NAME = "enavi_recorder"
TRIGGERS_KEY = "triggers"
TRIGGER_TYPE = "enavi_msgs/msg/TriggerEvent"
TRIGGER_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
STATUS_QOS = QoSProfile(
    depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
)
DIAGNOSTICS_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
_DRAIN_BATCH = 64  # messages taken per callback beyond the one the executor delivered


def _shortened(text: str, limit: int = 40) -> str:
    """``text`` cut to ``limit`` characters for a log line (a hostile field may be megabytes)."""
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


def _uint64(count: int) -> int:
    """A count as a uint64 status field holds it (saturated; never negative)."""
    return max(0, min(UINT64_MAX, int(count)))


def _import_message_class(type_name: str) -> Any:
    package, _, name = type_name.split("/")
    module = importlib.import_module(f"{package}.msg")
    return getattr(module, name)


def _offered(info: TopicEndpointInfo) -> Qos:
    return _profile_qos(info.qos_profile)


def _profile_qos(profile: QoSProfile) -> Qos:
    return offered_qos(
        history=int(profile.history),
        depth=int(profile.depth),
        reliability=int(profile.reliability),
        durability=int(profile.durability),
        deadline_ns=profile.deadline.nanoseconds,
        lifespan_ns=profile.lifespan.nanoseconds,
        liveliness=int(profile.liveliness),
        liveliness_lease_duration_ns=profile.liveliness_lease_duration.nanoseconds,
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions),
    )


@dataclasses.dataclass
class _Subscribed:
    spec: TopicSpec
    type_name: str
    subscription: Subscription
    reliable: bool


class RecorderNode(Node):
    """The recorder: raw subscriptions, episodes, trigger scan, stream health, status.

    Args:
        **kwargs: passed to :class:`rclpy.node.Node` (``context``, ``parameter_overrides``,
            ``cli_args``, ...).

    Raises:
        RecorderError: a parameter has a bad value (named in the message).
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.config = declare_config(self, RecorderConfig, RecorderError)
        declare_config(self, EpisodeInfo, RecorderError)  # the episode description, checked now too
        config = self.config
        if config.tune_malloc and not tune_malloc():
            self.get_logger().warning("tune_malloc: mallopt is not available here (not glibc); left as is")
        self._output_folder = Path(config.output_folder).expanduser()
        self._use_sim_time = bool(self.get_parameter("use_sim_time").value)
        self._specs = {spec.key: spec for spec in config.topic_specs()}
        self._health = StreamHealth(config, time.monotonic())
        self._throttle = WarningThrottle(config.warning_throttle_s)
        self._scanner = TriggerScanner()
        self._writer = EpisodeWriter(
            typestore=typestore(),
            storage=config.storage,
            fsync=config.fsync,
            flush_interval_s=config.flush_interval_s,
            max_queue_bytes=int(config.writer_queue_max_mb * 1e6),
        )
        self._subscribed: dict[str, _Subscribed] = {}
        self._latched: dict[str, collections.deque[tuple[int, bytes]]] = {}  # transient_local topics
        self._reported_problems: dict[str, str] = {}
        self._recording = False
        self._closed = False
        self._episode_name = ""
        self._episode_folder: Path | None = None
        self._episode_started_s = 0.0
        self._event_sensor: dict[str, int] | None = None
        self._rgb_sensor: dict[str, Any] | None = None
        self._joy_buttons: list[int] = []
        self._disk_free_bytes = disk_free_bytes(self._output_folder)
        self.internal_errors = 0
        """Errors met while handling a message or a timer (bugs; the node went on)."""
        self._internal_errors_at_report = 0
        self._last_internal_error = ""

        self._trigger_publisher = self.create_publisher(TriggerEvent, "~/triggers", TRIGGER_QOS)
        self._status_publisher = self.create_publisher(RecorderStatus, "~/status", STATUS_QOS)
        self._diagnostics_publisher = self.create_publisher(DiagnosticArray, "/diagnostics", DIAGNOSTICS_QOS)
        self._writer.add_topic(
            TRIGGERS_KEY,
            self._trigger_publisher.topic_name,
            TRIGGER_TYPE,
            [self._own_offered_qos(TRIGGER_QOS)],
        )
        self.create_service(Trigger, "~/start_episode", self._on_start_service)
        self.create_service(Trigger, "~/stop_episode", self._on_stop_service)
        self.create_timer(config.discovery_period_s, self._guarded("discovery", self._discover))
        self.create_timer(1.0 / config.status_rate_hz, self._guarded("status", self._publish_status))
        self._discover()
        self.get_logger().info(
            f"recording to {self._output_folder} ({config.storage}, flush every "
            f"{config.flush_interval_s:g} s, queue {config.writer_queue_max_mb:g} MB); topics: "
            + ", ".join(f"{spec.key}={spec.topic}" for spec in self._specs.values())
        )
        if config.auto_start:
            ok, message = self.start_episode()
            self._log_outcome(ok, message)

    # -- parameters -------------------------------------------------------------------------

    def _episode_info(self) -> EpisodeInfo:
        """The ``episode.*`` parameters as they are now (they may change between episodes)."""
        return read_config(self, EpisodeInfo, RecorderError)

    @staticmethod
    def _own_offered_qos(profile: QoSProfile) -> Qos:
        return _profile_qos(profile)

    # -- episodes ---------------------------------------------------------------------------

    @property
    def recording(self) -> bool:
        """True while an episode is open."""
        return self._recording

    @property
    def episode_folder(self) -> Path | None:
        """Folder of the open (or last) episode."""
        return self._episode_folder

    def start_episode(self) -> tuple[bool, str]:
        """Open a new episode; return whether it started and a one-line message."""
        if self._closed:
            return False, "the recorder is shutting down"
        if self._recording:
            return False, f"already recording {self._episode_name}"
        try:
            info = self._episode_info()
        except RecorderError as error:
            return False, f"not started: {error}"
        free = disk_free_bytes(self._output_folder)
        self._disk_free_bytes = free
        if free < self.config.min_disk_free_mb * 1e6:
            return False, (
                f"not started: {free / 1e6:.0f} MB free on {self._output_folder}, "
                f"below min_disk_free_mb={self.config.min_disk_free_mb:g}"
            )
        try:
            folder = self._reserve_episode_folder(info.name_prefix)
        except OSError as error:
            return False, f"not started: cannot create a folder in {self._output_folder} ({error.strerror})"
        name = folder.name
        sidecar = Sidecar(
            folder=folder,
            info=info,
            started_utc=Sidecar.now_utc(),
            topics={spec.key: spec.topic for spec in self._specs.values() if spec.role is not None},
            expected_trigger_rate_hz=self.config.expected_trigger_rate_hz,
            parameters={**self.config.as_dict(), "episode": dataclasses.asdict(info)},
            fsync=self.config.fsync,
        )
        if self._event_sensor:
            sidecar.event_sensor = dict(self._event_sensor)
        if self._rgb_sensor:
            sidecar.rgb_sensor = dict(self._rgb_sensor)
        self._health.reset_counts(time.monotonic())
        self._writer.begin_episode(folder, sidecar)
        for key, cached in self._latched.items():
            # Latched messages (/tf_static) arrive once, when we subscribe: every episode needs them.
            for timestamp_ns, data in cached:
                self._writer.submit(key, timestamp_ns, data)
        self._recording = True
        self._episode_name = name
        self._episode_folder = folder
        self._episode_started_s = time.monotonic()
        return True, f"recording {name} into {folder}"

    def _reserve_episode_folder(self, prefix: str) -> Path:
        """Create the next episode folder now, so that its name is taken before the writer runs."""
        self._output_folder.mkdir(parents=True, exist_ok=True)
        while True:
            folder = self._output_folder / next_episode_name(self._output_folder, prefix)
            try:
                folder.mkdir()
            except FileExistsError:  # another recorder took it in between: take the next one
                continue
            return folder

    def stop_episode(self, status: str = STATUS_COMPLETE, reason: str = "") -> tuple[bool, str]:
        """End the open episode; return whether one was open and a one-line message."""
        if not self._recording:
            return False, "not recording"
        self._writer.end_episode(status, reason, self._health.counters())
        self._recording = False
        return True, f"stopped {self._episode_name} ({status}{': ' + reason if reason else ''})"

    def _log_outcome(self, ok: bool, message: str) -> None:
        # rclpy fixes a logging call site's severity at its first call: one site per severity.
        if ok:
            self.get_logger().info(message)
        else:
            self.get_logger().warning(message)

    def _on_start_service(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        response.success, response.message = self.start_episode()
        self._log_outcome(response.success, response.message)
        return response

    def _on_stop_service(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        response.success, response.message = self.stop_episode()
        self._log_outcome(response.success, response.message)
        return response

    def _split_if_due(self, now_s: float) -> None:
        limit = self.config.max_episode_duration_s
        if self._recording and limit > 0 and now_s - self._episode_started_s >= limit:
            previous = self._episode_name
            self.stop_episode(STATUS_COMPLETE, f"split after max_episode_duration_s={limit:g}")
            ok, message = self.start_episode()
            self.get_logger().info(f"episode {previous} split: {message}")
            if not ok:
                self.get_logger().error(message)

    # -- discovery and subscriptions ----------------------------------------------------------

    def _discover(self) -> None:
        for key, spec in self._specs.items():
            publishers = self.get_publishers_info_by_topic(spec.topic)
            if not publishers:
                continue
            subscribed = self._subscribed.get(key)
            if subscribed is not None:
                self._check_publishers(subscribed, publishers)
                continue
            types = sorted({info.topic_type for info in publishers})
            if spec.expected_type and types != [spec.expected_type]:
                self._problem(
                    key,
                    "/".join(types),
                    f"{spec.topic} has type {', '.join(types)}, expected {spec.expected_type}: not recorded",
                )
                continue
            if len(types) > 1:
                self._problem(
                    key, "/".join(types), f"{spec.topic} has several types ({', '.join(types)}): not recorded"
                )
                continue
            self._subscribe(spec, types[0], publishers)

    def _problem(self, key: str, type_name: str, text: str) -> None:
        self._health.set_graph_type(key, type_name, text)
        if self._reported_problems.get(key) != text:
            self._reported_problems[key] = text
            self.get_logger().error(text)

    def _subscribe(self, spec: TopicSpec, type_name: str, publishers: Sequence[TopicEndpointInfo]) -> None:
        try:
            message_class = _import_message_class(type_name)
        except (ImportError, AttributeError, ValueError):
            self._problem(
                spec.key, type_name, f"{spec.topic}: type {type_name} is not installed here: not recorded"
            )
            return
        if type_name not in typestore().fielddefs:
            self._problem(
                spec.key, type_name, f"{spec.topic}: type {type_name} unknown to the bag writer: not recorded"
            )
            return
        offered = [_offered(info) for info in publishers]
        chosen = subscription_qos(offered, latched=spec.latched)
        subscription = self.create_subscription(
            message_class,
            spec.topic,
            partial(self._on_message, spec.key),
            self._subscription_profile(spec.key, chosen.reliable, chosen.transient_local),
            raw=True,
        )
        self._subscribed[spec.key] = _Subscribed(spec, type_name, subscription, chosen.reliable)
        if chosen.transient_local:
            self._latched[spec.key] = collections.deque(maxlen=self.config.subscription_depth)
        self._health.set_graph_type(spec.key, type_name)
        self._writer.add_topic(spec.key, spec.topic, type_name, offered)
        self.get_logger().info(
            f"recording {spec.topic} ({type_name}, {'reliable' if chosen.reliable else 'best effort'}"
            f"{', transient_local' if chosen.transient_local else ''}, {len(publishers)} publisher(s))"
        )

    def _subscription_profile(self, key: str, reliable: bool, transient_local: bool) -> QoSProfile:
        config = self.config
        return QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=config.events_subscription_depth if key == EVENTS else config.subscription_depth,
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if transient_local else DurabilityPolicy.VOLATILE,
        )

    def _check_publishers(self, subscribed: _Subscribed, publishers: Sequence[TopicEndpointInfo]) -> None:
        spec = subscribed.spec
        types = sorted({info.topic_type for info in publishers})
        if types != [subscribed.type_name]:
            self._problem(
                spec.key,
                subscribed.type_name,
                f"{spec.topic}: a publisher of {', '.join(t for t in types if t != subscribed.type_name)} "
                f"appeared beside {subscribed.type_name}; only {subscribed.type_name} is recorded",
            )
        if subscribed.reliable and not subscription_qos([_offered(info) for info in publishers]).reliable:
            # A best-effort publisher appeared: a reliable subscription would never hear it.
            self.destroy_subscription(subscribed.subscription)
            subscribed.subscription = self.create_subscription(
                _import_message_class(subscribed.type_name),
                spec.topic,
                partial(self._on_message, spec.key),
                self._subscription_profile(spec.key, reliable=False, transient_local=False),
                raw=True,
            )
            subscribed.reliable = False
            self.get_logger().warning(
                f"{spec.topic}: a best-effort publisher appeared; now subscribed best effort"
            )

    # -- messages ---------------------------------------------------------------------------

    def _guarded(self, what: str, callback: Any) -> Any:
        """``callback`` that counts and logs an exception instead of ending the node with it."""

        def run() -> None:
            try:
                callback()
            except Exception as error:  # a node never dies on its input
                self._internal_error(what, error)

        return run

    def _internal_error(self, what: str, error: Exception) -> None:
        self.internal_errors += 1
        self._last_internal_error = f"{what}: {type(error).__name__}: {error}"
        self.get_logger().error(
            f"internal error ({self._last_internal_error}); going on", throttle_duration_sec=5.0
        )

    def _on_message(self, key: str, data: bytes, info: dict[str, Any]) -> None:
        self._handle_safely(key, data, info)
        # Take what else is waiting on this subscription now: one executor wake-up per burst
        # instead of one per message (the executor's per-callback cost dominates at high packet
        # rates: the 1 kHz stress case, four times the EVK4's ~4 ms packets).
        subscribed = self._subscribed.get(key)
        if subscribed is None:
            return
        subscription = subscribed.subscription
        for _ in range(_DRAIN_BATCH):
            with subscription.handle:
                taken = subscription.handle.take_message(subscription.msg_type, subscription.raw)
            if taken is None:
                return
            self._handle_safely(key, taken[0], taken[1])

    def _handle_safely(self, key: str, data: bytes, info: dict[str, Any]) -> None:
        try:
            self._handle_message(key, data, info)
        except Exception as error:  # a node never dies on a message
            self._internal_error(f"a {key} message", error)

    def _handle_message(self, key: str, data: bytes, info: dict[str, Any]) -> None:
        now_s = time.monotonic()
        if self._use_sim_time:
            timestamp_ns = self.get_clock().now().nanoseconds
        else:
            timestamp_ns = int(info.get("received_timestamp") or time.time_ns())
        self._health.on_message(key, len(data), now_s)
        if key in self._latched:
            self._latched[key].append((timestamp_ns, data))
        if self._recording:
            self._split_if_due(now_s)
            self._writer.submit(key, timestamp_ns, data)
        if key == EVENTS:
            self._on_event_packet(data, timestamp_ns, now_s)
        elif key == IMAGE:
            self._on_image(data)
        elif key == "joy":
            self._on_joy(data)

    def _on_event_packet(self, data: bytes, timestamp_ns: int, now_s: float) -> None:
        try:
            packet = parse_event_packet(data)
        except CdrError as error:
            self._health.on_corrupt_packet(str(error))
            return
        restarts = self._health.seq_restarts
        self._health.on_event_packet(packet.seq)
        if self._health.seq_restarts != restarts:
            self._scanner.reset()  # seq went back: a new stream, nothing of the old one carries over
        if packet.encoding != "evt3":
            self._health.on_corrupt_packet(f"encoding {_shortened(packet.encoding)!r}, expected 'evt3'")
            return
        if packet.is_bigendian:
            self._health.on_corrupt_packet("is_bigendian is set; EVT3 words are little-endian")
            return
        size_problem = sensor_size_problem((packet.width, packet.height))
        if size_problem is not None:
            self._health.on_corrupt_packet(size_problem)
            return
        if len(packet.events) % 2:
            # Scanned, its odd byte would shift every later packet's words by one byte.
            self._health.on_corrupt_packet(f"{len(packet.events)} event bytes: not whole 16-bit EVT3 words")
            return
        if self._event_sensor is None:
            self._event_sensor = {"width": packet.width, "height": packet.height}
            if self._recording:
                self._writer.update_sidecar(event_sensor=dict(self._event_sensor))
        edges = self._scanner.scan(packet)
        self._health.on_trigger_edges(edges, now_s)
        self._health.on_packet_stamp(packet.stamp_ns)
        for edge in edges:
            message = TriggerEvent()
            message.header.stamp.sec, message.header.stamp.nanosec = divmod(edge.t_host_ns, 1_000_000_000)
            message.header.frame_id = packet.frame_id
            message.sensor_time_us = edge.t_sensor_us
            message.rising = edge.rising
            message.channel = edge.channel
            message.packet_seq = edge.packet_seq
            self._trigger_publisher.publish(message)
            if self._recording:
                self._writer.submit(TRIGGERS_KEY, timestamp_ns, serialize_message(message))

    def _on_image(self, data: bytes) -> None:
        try:
            image = parse_image_info(data)
        except CdrError:
            return  # recorded as received; the sync reports unusable frames
        self._health.on_frame(image.stamp_ns)
        if self._rgb_sensor is None:
            self._rgb_sensor = {"width": image.width, "height": image.height, "encoding": image.encoding}
            if self._recording:
                self._writer.update_sidecar(rgb_sensor=dict(self._rgb_sensor))

    def _on_joy(self, data: bytes) -> None:
        try:
            joy = deserialize_message(data, Joy)
        except Exception:  # a malformed Joy is recorded as received, not acted on
            return
        buttons = list(joy.buttons)
        previous, self._joy_buttons = self._joy_buttons, buttons

        def pressed(index: int) -> bool:
            if not 0 <= index < len(buttons):
                return False
            was = index < len(previous) and bool(previous[index])
            return bool(buttons[index]) and not was

        for index, action, label in (
            (self.config.start_button, self.start_episode, "start"),
            (self.config.stop_button, self.stop_episode, "stop"),
        ):
            if pressed(index):
                ok, message = action()
                self._log_outcome(ok, f"{label} button: {message}")

    def _log_writer_events(self) -> None:
        logger = self.get_logger()
        for event in self._writer.drain_events():
            if event.kind == "broken":
                logger.error(event.text)
            elif event.kind == "closed":
                logger.info(event.text)
            else:
                logger.debug(event.text)

    # -- status -----------------------------------------------------------------------------

    def _publish_status(self) -> None:
        now_s = time.monotonic()
        logger = self.get_logger()
        self._log_writer_events()
        stats = self._writer.stats()
        self._disk_free_bytes = disk_free_bytes(self._output_folder)
        if self._recording and stats.broken_reason and stats.episode == self._episode_name:
            self.stop_episode(STATUS_INTERRUPTED, stats.broken_reason)
        if self._recording and self._disk_free_bytes < self.config.min_disk_free_mb * 1e6:
            _, message = self.stop_episode(
                STATUS_INTERRUPTED, f"disk nearly full ({self._disk_free_bytes / 1e6:.0f} MB free)"
            )
            logger.error(message)
        report = self._health.report(
            now_s=now_s,
            written_messages=stats.written_messages,
            written_bytes=stats.written_bytes,
            dropped=stats.dropped,
            disk_free_bytes=self._disk_free_bytes,
            broken_reason=stats.broken_reason if stats.episode == self._episode_name else "",
            events_topic_recorded=EVENTS in self._specs,
        )
        new_internal_errors = self.internal_errors - self._internal_errors_at_report
        self._internal_errors_at_report = self.internal_errors
        if new_internal_errors:
            report.warnings.append(
                (
                    "internal_error",
                    f"{new_internal_errors} internal error(s) in the last period "
                    f"(last: {self._last_internal_error})",
                )
            )
        for kind, text in report.warnings:
            if self._throttle.due(kind, now_s):
                logger.warning(text)

        status = RecorderStatus()
        status.header.stamp = self.get_clock().now().to_msg()
        status.recording = self._recording
        status.episode_name = self._episode_name
        status.episode_path = str(self._episode_folder or "")
        status.episode_duration_s = now_s - self._episode_started_s if self._recording else 0.0
        status.bytes_written = _uint64(sum(stats.written_bytes.values()))
        status.write_rate_bytes_per_s = report.write_rate_bytes_per_s
        status.disk_free_bytes = _uint64(self._disk_free_bytes)
        for topic in report.topics:
            entry = TopicStatus()
            entry.name = topic.name
            entry.type = topic.type
            entry.message_count = _uint64(topic.message_count)
            entry.bytes_recorded = _uint64(topic.bytes_recorded)
            entry.rate_hz = topic.rate_hz
            entry.seconds_since_last = topic.seconds_since_last
            entry.healthy = topic.healthy
            status.topics.append(entry)
        status.trigger_rate_hz = report.trigger_rate_hz
        status.expected_trigger_rate_hz = self.config.expected_trigger_rate_hz
        status.trigger_edges_rising = _uint64(report.trigger_edges_rising)
        status.trigger_edges_falling = _uint64(report.trigger_edges_falling)
        status.frames_without_trigger = _uint64(report.frames_without_trigger)
        status.triggers_without_frame = _uint64(report.triggers_without_frame)
        status.event_packet_seq_gaps = _uint64(report.event_packet_seq_gaps)
        status.corrupt_event_packets = _uint64(report.corrupt_event_packets)
        status.healthy = report.healthy
        status.warnings = [text for _, text in report.warnings]
        self._status_publisher.publish(status)
        self._diagnostics_publisher.publish(self._diagnostics(status, stats.dropped))

    def _diagnostics(self, status: RecorderStatus, dropped: dict[str, int]) -> DiagnosticArray:
        array = DiagnosticArray()
        array.header.stamp = status.header.stamp
        main = DiagnosticStatus()
        main.name = f"{self.get_name()}: recorder"
        main.hardware_id = self.get_name()
        broken = any(
            text.startswith("episode broken") or text.startswith("disk nearly full")
            for text in status.warnings
        )
        main.level = (
            DiagnosticStatus.ERROR
            if broken
            else (DiagnosticStatus.OK if status.healthy else DiagnosticStatus.WARN)
        )
        state = f"recording {status.episode_name}" if status.recording else "idle"
        main.message = state if status.healthy else f"{state}; {status.warnings[0]}"
        main.values = [
            KeyValue(key=key, value=str(value))
            for key, value in (
                ("recording", status.recording),
                ("episode", status.episode_name),
                ("bytes_written", status.bytes_written),
                ("write_rate_bytes_per_s", round(status.write_rate_bytes_per_s)),
                ("disk_free_bytes", status.disk_free_bytes),
                ("trigger_rate_hz", round(status.trigger_rate_hz, 2)),
                ("frames_without_trigger", status.frames_without_trigger),
                ("triggers_without_frame", status.triggers_without_frame),
                ("event_packet_seq_gaps", status.event_packet_seq_gaps),
                ("event_packet_seq_jumps", self._health.seq_jumps),
                ("event_packet_seq_restarts", self._health.seq_restarts),
                ("corrupt_event_packets", status.corrupt_event_packets),
                ("messages_dropped_queue_full", sum(dropped.values())),
                ("internal_errors", self.internal_errors),
            )
        ]
        array.status.append(main)
        for topic in status.topics:
            entry = DiagnosticStatus()
            entry.name = f"{self.get_name()}: {topic.name}"
            entry.hardware_id = self.get_name()
            entry.level = DiagnosticStatus.OK if topic.healthy else DiagnosticStatus.WARN
            entry.message = f"{topic.rate_hz:.1f} Hz" if topic.healthy else "not healthy"
            entry.values = [
                KeyValue(key="type", value=topic.type),
                KeyValue(key="message_count", value=str(topic.message_count)),
                KeyValue(key="rate_hz", value=f"{topic.rate_hz:.2f}"),
                KeyValue(key="seconds_since_last", value=f"{topic.seconds_since_last:.2f}"),
            ]
            array.status.append(entry)
        return array

    # -- shutdown ---------------------------------------------------------------------------

    def close(self, timeout_s: float = 60.0) -> None:
        """End the open episode (``interrupted``), write out the queue, close the bag. Idempotent."""
        if self._closed:
            return
        if self._recording:
            _, message = self.stop_episode(STATUS_INTERRUPTED, "recorder shut down while recording")
            self.get_logger().info(message)
        self._closed = True
        if not self._writer.close(timeout_s):
            self.get_logger().error(f"the writer did not finish within {timeout_s:g} s")
        self._log_writer_events()

    def wait_until_written(self, timeout_s: float = 10.0) -> bool:
        """Wait until everything queued so far is handled by the writer (tests, tools)."""
        return self._writer.wait_until_idle(timeout_s)

    def destroy_node(self) -> None:
        """Close the recording, then destroy the node."""
        self.close()
        super().destroy_node()


@command("enavi-recorder")
def main(args: list[str] | None = None) -> int:
    """Run the recorder node until SIGINT or SIGTERM, which end the episode cleanly.

    :func:`enavi_common.node_support.run_node` keeps the context valid until the episode is closed
    (so the closing messages still reach ``/rosout``) and ignores further signals meanwhile.
    """
    return run_node(
        RecorderNode,
        args,
        prog="enavi-recorder",
        usage=parameter_help(RecorderConfig, EpisodeInfo),
        error=RecorderError,
    )
