"""``enavi-sync-node``: the synchronizer live, one ``SyncedObservation`` per RGB frame.

Subscribes to the event packets (``events_topic``, best-effort, taken serialized and read
directly), the RGB frames (``image_topic``, best-effort), odometry (``odom_topic``, reliable) and
commands (``commands_topic``, reliable, stamped on arrival with the node's clock, as the recorder
stamps them in a bag), feeds them to :class:`enavi_sync.core.synchronizer.Synchronizer` (the core
``enavi-convert`` uses) and publishes each finished frame on ``/enavi/observation``
(best-effort). So a bag played into this node gives the rows ``enavi-convert`` writes for it.

Late odometry: a frame waits for an odometry sample later than its window's end; if none has come
``odom_timeout_s`` after that end (on the node's clock), the frame is published with the samples it
has (the label rules of :mod:`enavi_sync.core.labels` apply; ``late_odometry_frames`` counts it), and
samples that arrive for a published window are counted and left out. Buffers are bounded: the
event history (``max_window_us`` + ``trigger_wait_s`` + 1 s), 300 frames waiting for events, 10 000
label samples. A stream the synchronizer cannot go on with (sensor time jumping back, frames
without events) is logged as an error and the synchronizer restarts from the next message;
``/diagnostics`` (every ``diagnostics_period_s``) reports counts, repairs, the clock fit, the
publish latency (p50/p99 from the arrival of a frame's last input) and warnings.

Hostile input never ends the node (``docs/hostile-input.md``): a message the synchronizer refuses
(an undecodable or impossible event packet under ``corrupt_packets: fail``, an image it cannot
convert) restarts it, counted per input in ``refused_*``, with the frames it held in
``frames_lost_in_restarts``; any other error, a bug, is counted in ``internal_errors`` too.
"""

from __future__ import annotations

import array
import collections
import dataclasses
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any, cast

import numpy as np
import numpy.typing as npt
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from enavi_msgs.msg import SyncedObservation
from event_camera_msgs.msg import EventPacket
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image

from enavi_common.cli import command
from enavi_common.node_support import run_node
from enavi_sync.core.episode_source import event_packet_in
from enavi_sync.core.homography import load_calibration
from enavi_sync.core.sync_params import NodeParams, SyncParams, field_descriptions
from enavi_sync.core.synchronizer import (
    SYNC_FIXED_WINDOW,
    SYNC_HOST_TIME,
    ImageData,
    SyncedFrame,
    Synchronizer,
)
from enavi_sync.errors import SyncError

__all__ = ["SyncNode", "main", "observation_arrays", "observation_message", "parameters_help"]

_SYNC_MODES = {
    SYNC_HOST_TIME: SyncedObservation.SYNC_HOST_TIME,
    SYNC_FIXED_WINDOW: SyncedObservation.SYNC_FIXED_WINDOW,
}


def _image(array_hwc: npt.NDArray[Any], encoding: str, stamp: Any, frame_id: str) -> Image:
    image = Image()
    image.header.stamp = stamp
    image.header.frame_id = frame_id
    image.height, image.width = int(array_hwc.shape[0]), int(array_hwc.shape[1])
    image.encoding = encoding
    image.is_bigendian = 0
    image.step = int(array_hwc.shape[1] * array_hwc.shape[2] * array_hwc.dtype.itemsize)
    # Little-endian rows (both machines eNavi runs on are little-endian; is_bigendian says so).
    image.data = array.array("B", np.ascontiguousarray(array_hwc).tobytes())
    return image


def _twist(value: npt.NDArray[np.float32], known: bool) -> Twist:
    twist = Twist()
    if known:
        twist.linear.x = float(value[0])
        twist.angular.z = float(value[1])
    return twist


def observation_message(frame: SyncedFrame, frame_id: str) -> SyncedObservation:
    """The ``SyncedObservation`` of one synchronized frame."""
    message = SyncedObservation()
    message.header.stamp.sec = frame.t_host_ns // 1_000_000_000
    message.header.stamp.nanosec = frame.t_host_ns % 1_000_000_000
    message.header.frame_id = frame_id
    message.frame_index = frame.frame_index
    message.sync_mode = _SYNC_MODES.get(frame.sync_mode, SyncedObservation.SYNC_TRIGGER)
    message.window_start_us, message.window_end_us = frame.window_us
    message.event_count = frame.event_count
    message.rgb = _image(frame.rgb, "rgb8", message.header.stamp, frame_id)
    message.events = _image(frame.events, "16UC2", message.header.stamp, frame_id)
    message.action = _twist(frame.action, frame.action_known)
    message.action_known = frame.action_known
    message.command = _twist(frame.cmd, frame.cmd_known)
    message.command_known = frame.cmd_known
    return message


def observation_arrays(message: SyncedObservation) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.uint16]]:
    """``(rgb (H, W, 3) uint8, events (H, W, 2) uint16)`` of an observation, as in an episode file row."""
    rgb = np.frombuffer(message.rgb.data, np.uint8).reshape(message.rgb.height, message.rgb.width, 3)
    events = np.frombuffer(message.events.data, "<u2").reshape(message.events.height, message.events.width, 2)
    return rgb, events.astype(np.uint16)


def _descriptor(name: str, default: Any, description: str) -> ParameterDescriptor:
    descriptor = ParameterDescriptor(name=name, description=description, read_only=True)
    if isinstance(default, bool):
        return descriptor
    if isinstance(default, int):
        descriptor.integer_range = [IntegerRange(from_value=0, to_value=2**62, step=0)]
    elif isinstance(default, float):
        descriptor.floating_point_range = [FloatingPointRange(from_value=0.0, to_value=1e9, step=0.0)]
    return descriptor


class SyncNode(Node):
    """The live synchronizer (module docstring: topics, policies, diagnostics)."""

    def __init__(self, **kwargs: Any) -> None:
        # The parameters are read once and logged; parameter services would add six entities to
        # every wait of the executor, which wakes for every event packet (about 250 a second from
        # the EVK4's driver, 1000 in the 1 ms stress case).
        kwargs.setdefault("start_parameter_services", False)
        super().__init__("enavi_sync_node", **kwargs)
        self.params, self.node_params = self._declare_parameters()
        calibration = load_calibration(self.params.homography_file) if self.params.homography_file else None
        self._calibration = calibration
        self._sync = self._new_synchronizer()
        self._frame_id = "event_camera"
        self._latencies_ns: collections.deque[int] = collections.deque(maxlen=10_000)
        self.published = 0
        """Observations published."""
        self.received: collections.Counter[str] = collections.Counter()
        """Messages taken per input (events, image, odom, commands)."""
        self.restarts = 0
        """Times the synchronizer was restarted after an error."""
        self.refused: collections.Counter[str] = collections.Counter()
        """Messages per input (events, image, odom, commands) whose handling ended in an error."""
        self.frames_lost_in_restarts = 0
        """Frames received and not yet published when the synchronizer restarted (never published)."""
        self.internal_errors = 0
        """Errors other than :class:`SyncError` met while handling a message or a timer (a bug)."""
        self.last_internal_error = ""
        """The latest of them: where, what, and the line it was raised at."""
        self._last_error = ""
        self._warned = 0  # warnings of the synchronizer logged so far
        sensor_qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=self.node_params.events_qos_depth,
            reliability=ReliabilityPolicy.BEST_EFFORT,
        )
        image_qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=self.node_params.image_qos_depth,
            reliability=ReliabilityPolicy.BEST_EFFORT,
        )
        reliable = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.RELIABLE
        )
        commands_qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE
        )
        observation_qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.BEST_EFFORT
        )
        # No default QoS-event handlers: each is one more entity the executor rebuilds its wait
        # set with on every message (up to 1000 event packets a second).
        quiet_pub = PublisherEventCallbacks(use_default_callbacks=False)
        quiet_sub = SubscriptionEventCallbacks(use_default_callbacks=False)
        self._publisher = self.create_publisher(
            SyncedObservation, self.node_params.observation_topic, observation_qos, event_callbacks=quiet_pub
        )
        self._diagnostics = self.create_publisher(
            DiagnosticArray, "/diagnostics", 10, event_callbacks=quiet_pub
        )
        inputs: list[tuple[str, Any, str, Callable[[Any, dict[str, int]], None], QoSProfile, bool]] = [
            ("events", EventPacket, self.params.events_topic, self._on_events, sensor_qos, True),
            ("image", Image, self.params.image_topic, self._on_image, image_qos, False),
            ("odom", Odometry, self.params.odom_topic, self._on_odom, reliable, False),
            ("commands", Twist, self.params.commands_topic, self._on_command, commands_qos, False),
        ]
        for role, kind, topic, callback, qos, raw in inputs:
            self.create_subscription(
                kind, topic, self._guarded(role, callback), qos, raw=raw, event_callbacks=quiet_sub
            )
        self.create_timer(self.node_params.expire_period_s, self._guarded_timer(self._on_expire))
        self.create_timer(
            self.node_params.diagnostics_period_s,
            self._guarded_timer(self._publish_diagnostics, restart=False),
        )
        self.get_logger().info(
            f"synchronizing {self.params.events_topic} + {self.params.image_topic} + {self.params.odom_topic}"
            f" + {self.params.commands_topic} -> {self.node_params.observation_topic}: output "
            f"{self.params.output_width}x{self.params.output_height}, window {self.params.window_mode}, "
            f"{self.params.trigger_edge} edges, RGB "
            + ("calibrated (" + self.params.homography_file + ")" if calibration else "uncalibrated (scaled)")
            + f", odom timeout {self.node_params.odom_timeout_s} s"
        )

    def _declare_parameters(self) -> tuple[SyncParams, NodeParams]:
        values: dict[str, dict[str, Any]] = {}
        for cls in (SyncParams, NodeParams):
            descriptions = field_descriptions(cls)
            defaults = cls()
            read: dict[str, Any] = {}
            for field in dataclasses.fields(cls):
                default = getattr(defaults, field.name)
                descriptor = _descriptor(field.name, default, descriptions.get(field.name, ""))
                read[field.name] = self.declare_parameter(field.name, default, descriptor).value
            values[cls.__name__] = read
        return SyncParams.from_mapping(values["SyncParams"], source="enavi-sync-node"), NodeParams(
            **values["NodeParams"]
        )

    def _new_synchronizer(self) -> Synchronizer:
        calibration = self._calibration
        size = (self.node_params.event_width, self.node_params.event_height)
        return Synchronizer(
            self.params,
            homography=None if calibration is None else calibration.homography,
            calibrated_rgb_size=None if calibration is None else calibration.rgb_size,
            event_size=size if size[0] else (calibration.event_size if calibration else None),
        )

    @property
    def synchronizer(self) -> Synchronizer:
        """The synchronizer in use (replaced after an error)."""
        return self._sync

    def _guarded(self, role: str, callback: Callable[[Any, dict[str, int]], None]) -> Callable[[Any], None]:
        """Wrap a callback: an error restarts the synchronizer instead of ending the node.

        A :class:`SyncError` is input the synchronizer cannot go on with; any other exception
        is a bug some input met, counted in ``internal_errors``. Either way the message is
        counted in ``refused``, the error logged (throttled) and reported on ``/diagnostics``,
        and the node goes on from the next message. The wrapper takes (message, message info):
        rclpy passes the info (with the middleware's ``received_timestamp``) to callbacks of two
        parameters.
        """

        def run(message: Any, info: dict[str, int]) -> None:
            try:
                callback(message, info)
            except SyncError as error:
                self.refused[role] += 1
                self._restart(str(error))
            except Exception as error:  # a node never dies on a message
                self.refused[role] += 1
                self._internal_error(f"a {role} message", error)

        return cast("Callable[[Any], None]", run)

    def _guarded_timer(self, callback: Callable[[], None], *, restart: bool = True) -> Callable[[], None]:
        """Wrap a timer callback like :meth:`_guarded` (no message is refused).

        With ``restart`` false (the diagnostics), a bug is counted and logged and the
        synchronizer keeps its frames.
        """

        def run() -> None:
            try:
                callback()
            except SyncError as error:
                self._restart(str(error))
            except Exception as error:  # the timers must not end the node either
                self._internal_error(callback.__name__, error, restart=restart)

        return run

    def _internal_error(self, where: str, error: Exception, *, restart: bool = True) -> None:
        """A bug met on some input: counted, logged with where it happened (own throttle), restart."""
        self.internal_errors += 1
        frame = traceback.extract_tb(error.__traceback__)[-1]
        self.last_internal_error = (
            f"{where}: {type(error).__name__}: {error} ({Path(frame.filename).name}:{frame.lineno})"
        )
        self.get_logger().error(f"internal error on {self.last_internal_error}", throttle_duration_sec=5.0)
        if restart:
            self._restart(f"internal error on {where} ({type(error).__name__}: {error})")

    def _restart(self, reason: str) -> None:
        """Start again with a new synchronizer; what the old one held is lost and counted."""
        self._last_error = reason
        self.restarts += 1
        self.frames_lost_in_restarts += self._sync.pending_frames
        self.get_logger().error(f"synchronization restarts: {reason}", throttle_duration_sec=1.0)
        self._sync = self._new_synchronizer()
        self._warned = 0

    def _publish(self, frames: list[SyncedFrame], received_ns: int) -> None:
        for frame in frames:
            self._publisher.publish(observation_message(frame, self._frame_id))
            self.published += 1
            if received_ns:
                self._latencies_ns.append(time.time_ns() - received_ns)
        if len(self._sync.warnings) > self._warned:
            # rclpy's logger inspects the caller's stack on every call, even a suppressed one:
            # each warning is logged once here instead of through once=True.
            for warning in self._sync.warnings[self._warned :]:
                self.get_logger().warning(warning)
            self._warned = len(self._sync.warnings)

    def _on_events(self, raw: bytes, info: dict[str, int]) -> None:
        self.received["events"] += 1
        packet = event_packet_in(self._sync, raw)
        if packet is None:
            return
        self._publish(self._sync.add_event_packets([packet]), info.get("received_timestamp", 0))

    def _on_image(self, message: Image, info: dict[str, int]) -> None:
        self.received["image"] += 1
        stamp = message.header.stamp.sec * 1_000_000_000 + message.header.stamp.nanosec
        image = ImageData(
            np.frombuffer(message.data, np.uint8),
            int(message.width),
            int(message.height),
            str(message.encoding),
            int(message.step),
            bool(message.is_bigendian),
        )
        self._publish(self._sync.add_image(stamp, image), info.get("received_timestamp", 0))

    def _on_odom(self, message: Odometry, info: dict[str, int]) -> None:
        self.received["odom"] += 1
        stamp = message.header.stamp.sec * 1_000_000_000 + message.header.stamp.nanosec
        twist = message.twist.twist
        frames = self._sync.add_odometry(stamp, twist.linear.x, twist.angular.z)
        self._publish(frames, info.get("received_timestamp", 0))

    def _on_command(self, message: Twist, info: dict[str, int]) -> None:
        self.received["commands"] += 1
        now_ns = self.get_clock().now().nanoseconds
        frames = self._sync.add_command(now_ns, message.linear.x, message.angular.z)
        self._publish(frames, info.get("received_timestamp", 0))

    def _on_expire(self) -> None:
        now_ns = self.get_clock().now().nanoseconds
        frames = self._sync.expire(now_ns, round(self.node_params.odom_timeout_s * 1e9))
        if frames:
            self.get_logger().warning(
                f"{len(frames)} frame(s) published without their odometry (late by over "
                f"{self.node_params.odom_timeout_s} s)",
                throttle_duration_sec=5.0,
            )
        self._publish(frames, 0)

    def latency_percentiles_ms(self) -> tuple[float, float, float]:
        """(p50, p99, max) publish latency in ms since the arrival of each frame's last input."""
        if not self._latencies_ns:
            return (float("nan"),) * 3
        values = np.asarray(self._latencies_ns, dtype=np.float64) / 1e6
        return float(np.percentile(values, 50)), float(np.percentile(values, 99)), float(values.max())

    def _publish_diagnostics(self) -> None:
        repairs = self._sync.repairs()
        p50, p99, worst = self.latency_percentiles_ms()
        status = DiagnosticStatus()
        status.name = "enavi_sync_node: synchronization"
        status.hardware_id = self._frame_id
        warnings = list(self._sync.warnings)
        if repairs.get("late_odometry_frames"):
            warnings.append(f"{repairs['late_odometry_frames']} frames published without their odometry")
        if self._last_error:
            status.level = DiagnosticStatus.ERROR
            status.message = self._last_error
            self._last_error = ""
        elif warnings:
            status.level = DiagnosticStatus.WARN
            status.message = "; ".join(warnings)
        else:
            status.level = DiagnosticStatus.OK
            status.message = f"{self.published} observations, sync_mode {repairs.get('sync_mode')}"
        values = {
            "published": self.published,
            "restarts": self.restarts,
            "frames_lost_in_restarts": self.frames_lost_in_restarts,
            "internal_errors": self.internal_errors,
            "last_internal_error": self.last_internal_error,
            **{f"refused_{key}": count for key, count in self.refused.items()},
            "pending_frames": self._sync.pending_frames,
            "latency_p50_ms": round(p50, 3),
            "latency_p99_ms": round(p99, 3),
            "latency_max_ms": round(worst, 3),
            **{f"received_{key}": count for key, count in self.received.items()},
            **repairs,
        }
        status.values = [KeyValue(key=str(key), value=str(value)) for key, value in values.items()]
        message = DiagnosticArray()
        message.header.stamp = self.get_clock().now().to_msg()
        message.status = [status]
        self._diagnostics.publish(message)


def parameters_help() -> str:
    """One line per parameter of the node (sync parameters, then the node's own): default and meaning."""
    lines = []
    for cls in (SyncParams, NodeParams):
        descriptions = field_descriptions(cls)
        defaults = cls()
        for field in dataclasses.fields(cls):
            default = getattr(defaults, field.name)
            lines.append(f"  {field.name} = {default!r}: {descriptions.get(field.name, '')}")
    return "\n".join(lines)


@command("enavi-sync-node")
def main(args: list[str] | None = None) -> int:
    """Run the node until shut down (``enavi-sync-node --ros-args --params-file params/sync.yaml``).

    Args:
        args: command-line arguments, program name first, ROS arguments included (None: ``sys.argv``).

    Returns:
        0 after Ctrl-C, SIGTERM or ``--help``; 1 (with a one-line reason on stderr) when the
        parameters are unusable.
    """
    return run_node(SyncNode, args, prog="enavi-sync-node", usage=parameters_help(), error=SyncError)
