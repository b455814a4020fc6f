"""``enavi-sim-node``: the synthetic world live, in closed loop, on simulation time.

The node runs one :class:`enavi_sim.world.World` episode with no expert: it publishes what the
robot's drivers would (``/event_camera/events``, ``/image_raw``, ``/camera_info``, ``/odom``,
with the robot's types and QoS) and ``/clock``, and drives the base with the Twists arriving on
``/commands/velocity`` (the base stops after ``cmd_timeout_s`` without one, as the Kobuki does).
Nodes under test run with ``use_sim_time: true``.

Pacing (``real_time_factor``): 0 runs as fast as the machine allows, 1.0 in real time, 0.5 at half
speed. ``wait_for_command_s`` > 0 makes a fast run lock-step with the driver under test: after
each RGB frame the world waits (up to that long, wall clock) until a new command has arrived.

Every message is published when ``/clock`` passes its record time (its header stamp plus the
transport delay a recorder would see), in time order, so a subscriber sees the same stream as a
bag of the same episode. Following metrics (``enavi_msgs/FollowingMetrics``: time with the person
in view, distance kept, losses, collisions) go out on ``~/metrics`` once per simulated second and
once more, with ``finished: true``, at the end; the node then logs them and stops.
"""

from __future__ import annotations

import collections
import dataclasses
import heapq
import sys
import time
from collections.abc import Callable
from typing import Any

import rclpy
from enavi_msgs.msg import FollowingMetrics
from event_camera_msgs.msg import EventPacket
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.utilities import ok, try_shutdown
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image

from enavi_sim import messages
from enavi_sim.config import LIGHTINGS, EpisodeSpec, SimError, WorldConfig, episode_name
from enavi_sim.maps import MAP_NAMES, PATH_NAMES
from enavi_sim.person import SUBJECTS
from enavi_sim.runtime import set_threads
from enavi_sim.stream import EventStream
from enavi_sim.world import LOSS_AFTER_S, PeriodOutput, World

__all__ = ["SimNode", "SimNodeConfig", "main"]


@dataclasses.dataclass(frozen=True)
class SimNodeConfig:
    """The node's parameters (see ``params/enavi_sim_node.yaml``).

    Attributes:
        map: map name.
        path: the person's path.
        subject: the subject.
        lighting: ``normal`` or ``low``.
        duration_s: simulated time to run.
        seed: episode seed.
        event_width: event sensor width.
        event_height: event sensor height.
        rgb_width: RGB width.
        rgb_height: RGB height.
        real_time_factor: 0 as fast as possible, else simulated seconds per wall second.
        wait_for_command_s: lock-step: after each frame wait this long (wall) for a command.
        command_topic: where the velocity commands come from.
        metrics_period_s: simulated time between metrics messages.
        threads: compute threads.
    """

    map: str = "office_a"
    path: str = "P1"
    subject: str = "S1"
    lighting: str = "normal"
    duration_s: float = 30.0
    seed: int = 0
    event_width: int = 640
    event_height: int = 360
    rgb_width: int = 400
    rgb_height: int = 320
    real_time_factor: float = 0.0
    wait_for_command_s: float = 0.0
    command_topic: str = "/commands/velocity"
    metrics_period_s: float = 1.0
    threads: int = 1

    def __post_init__(self) -> None:
        """Fail fast naming the parameter and its value."""
        for name, value, known in (
            ("map", self.map, MAP_NAMES),
            ("path", self.path, PATH_NAMES),
            ("subject", self.subject, tuple(SUBJECTS)),
            ("lighting", self.lighting, LIGHTINGS),
        ):
            if value not in known:
                msg = f"parameter {name}={value!r} is not one of {', '.join(known)}"
                raise SimError(msg)
        if self.real_time_factor < 0:
            msg = f"parameter real_time_factor={self.real_time_factor} must be >= 0 (0: as fast as possible)"
            raise SimError(msg)
        if self.wait_for_command_s < 0:
            msg = f"parameter wait_for_command_s={self.wait_for_command_s} must be >= 0"
            raise SimError(msg)
        if self.metrics_period_s <= 0:
            msg = f"parameter metrics_period_s={self.metrics_period_s} must be positive"
            raise SimError(msg)
        if not self.command_topic:
            msg = "parameter command_topic must not be empty"
            raise SimError(msg)
        if self.threads < 1:
            msg = f"parameter threads={self.threads} must be >= 1"
            raise SimError(msg)

    def world(self) -> WorldConfig:
        """The world's configuration (sizes validated there)."""
        return dataclasses.replace(
            WorldConfig(),
            event_width=self.event_width,
            event_height=self.event_height,
            rgb_width=self.rgb_width,
            rgb_height=self.rgb_height,
        )

    def episode(self) -> EpisodeSpec:
        """The episode the node runs."""
        return EpisodeSpec(
            name=episode_name(self.map, self.path, self.subject, self.lighting, 0),
            map=self.map,
            path=self.path,
            subject=self.subject,
            lighting=self.lighting,
            duration_s=self.duration_s,
            seed=self.seed,
        )


_DESCRIPTIONS: dict[str, tuple[str, Any]] = {
    "map": (f"map: {', '.join(MAP_NAMES)}", None),
    "path": (f"the person's path: {', '.join(PATH_NAMES)}", None),
    "subject": (f"subject: {', '.join(SUBJECTS)}", None),
    "lighting": (f"lighting: {', '.join(LIGHTINGS)}", None),
    "duration_s": ("simulated seconds to run", FloatingPointRange(from_value=0.2, to_value=3600.0)),
    "seed": ("episode seed", IntegerRange(from_value=0, to_value=2**31 - 1)),
    "event_width": ("event sensor width, pixels", IntegerRange(from_value=64, to_value=1280)),
    "event_height": ("event sensor height, pixels", IntegerRange(from_value=36, to_value=720)),
    "rgb_width": ("RGB width, pixels", IntegerRange(from_value=64, to_value=1280)),
    "rgb_height": ("RGB height, pixels", IntegerRange(from_value=48, to_value=1024)),
    "real_time_factor": (
        "0: as fast as possible; else simulated s per wall s",
        FloatingPointRange(from_value=0.0, to_value=100.0),
    ),
    "wait_for_command_s": (
        "lock-step: wall seconds to wait for a command after each frame (0: off)",
        FloatingPointRange(from_value=0.0, to_value=10.0),
    ),
    "command_topic": ("velocity commands (geometry_msgs/Twist) driving the base", None),
    "metrics_period_s": (
        "simulated seconds between FollowingMetrics messages",
        FloatingPointRange(from_value=0.05, to_value=3600.0),
    ),
    "threads": ("compute threads (1 is best on a shared machine)", IntegerRange(from_value=1, to_value=64)),
}


def _sensor_qos(depth: int) -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.VOLATILE,
    )


def _reliable_qos(depth: int, *, transient_local: bool = False) -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if transient_local else DurabilityPolicy.VOLATILE,
    )


class SimNode(Node):
    """The closed-loop world as a ROS node (see the module docstring).

    Args:
        node_name: the node's name.
        step_gate: in-process lock-step (enavi-closed-loop): the world steps to the next frame only
            while this returns true (e.g. once the nodes under test have answered the last one).
        **kwargs: passed to ``rclpy.node.Node`` (``context``, ``cli_args``, ``parameter_overrides``).
    """

    def __init__(
        self, node_name: str = "enavi_sim", *, step_gate: Callable[[], bool] | None = None, **kwargs: Any
    ) -> None:
        super().__init__(node_name, **kwargs)
        self._step_gate = step_gate
        self.published: collections.Counter[str] = collections.Counter()
        """Messages published so far per topic role (events, image, camera_info, odom)."""
        self.config = self._read_parameters()
        set_threads(self.config.threads)
        self.world = World(self.config.world(), self.config.episode(), external_driver=True)
        self._stream = EventStream(self.world.clocks, self.world.rng_transport)
        self._topic_publishers = {
            "events": self.create_publisher(EventPacket, messages.TOPICS["events"].name, _sensor_qos(1000)),
            "image": self.create_publisher(Image, messages.TOPICS["image"].name, _sensor_qos(5)),
            "camera_info": self.create_publisher(
                CameraInfo, messages.TOPICS["camera_info"].name, _sensor_qos(5)
            ),
            "odom": self.create_publisher(Odometry, messages.TOPICS["odom"].name, _reliable_qos(10)),
        }
        self._clock_publisher = self.create_publisher(Clock, "/clock", _reliable_qos(1))
        self._metrics_publisher = self.create_publisher(
            FollowingMetrics, "~/metrics", _reliable_qos(1, transient_local=True)
        )
        self.create_subscription(Twist, self.config.command_topic, self._on_command, _reliable_qos(10))
        self._outbox: list[tuple[int, int, str, bytes]] = []
        self._order = 0
        self._commands_seen = 0
        self._commands_at_frame = 0
        self._waiting_since: float | None = None
        self._next_metrics_s = self.config.metrics_period_s
        self._wall_start = time.monotonic()
        self.finished = False
        self.final_metrics: dict[str, float | int] | None = None
        self._step_timer = self.create_timer(0.001, self._tick)
        config = self.config
        self.get_logger().info(
            f"enavi-sim-node: {config.map} {config.path} {config.subject} {config.lighting} light, "
            f"{config.duration_s:.1f} s, events {config.event_width}x{config.event_height}, "
            f"RGB {config.rgb_width}x{config.rgb_height}, "
            f"{'as fast as possible' if config.real_time_factor == 0 else f'{config.real_time_factor}x real time'}"  # noqa: E501
            f"{f', lock-step ({config.wait_for_command_s} s)' if config.wait_for_command_s > 0 else ''}, "
            f"commands from {config.command_topic}"
        )

    def _read_parameters(self) -> SimNodeConfig:
        defaults = SimNodeConfig()
        values: dict[str, Any] = {}
        for field in dataclasses.fields(SimNodeConfig):
            description, value_range = _DESCRIPTIONS[field.name]
            descriptor = ParameterDescriptor(description=description, read_only=True)
            if isinstance(value_range, FloatingPointRange):
                descriptor.floating_point_range = [value_range]
            elif isinstance(value_range, IntegerRange):
                descriptor.integer_range = [value_range]
            values[field.name] = self.declare_parameter(
                field.name, getattr(defaults, field.name), descriptor
            ).value
        return SimNodeConfig(**values)

    def _on_command(self, message: Twist) -> None:
        self.world.command(float(message.linear.x), float(message.angular.z))
        self._commands_seen += 1

    def _tick(self) -> None:
        if self.finished:
            return
        if self._step_gate is not None and not self._step_gate():
            return
        config = self.config
        if config.wait_for_command_s > 0 and self._commands_seen == self._commands_at_frame:
            if self._waiting_since is None:
                self._waiting_since = time.monotonic()
            if time.monotonic() - self._waiting_since < config.wait_for_command_s:
                return
        self._waiting_since = None
        if config.real_time_factor > 0:
            allowed_s = (time.monotonic() - self._wall_start) * config.real_time_factor
            if self.world.time_s > allowed_s:
                return
        period = self.world.step_period()
        self._enqueue(period)
        now_ns = self.world.clocks.host_ns(self.world.time_s)
        self._publish_until(now_ns)
        self._clock_publisher.publish(messages.clock(now_ns))
        if period.frame is not None:
            self._commands_at_frame = self._commands_seen
        if self.world.time_s >= self._next_metrics_s - 1e-9 and not self.world.done:
            self._publish_metrics(finished=False)
            self._next_metrics_s += config.metrics_period_s
        if self.world.done:
            self._publish_until(None)
            self._publish_metrics(finished=True)
            self.finished = True
            summary = self.world.metrics.summary()
            self.final_metrics = summary
            self.get_logger().info(
                "following metrics: "
                + ", ".join(
                    f"{key} {value:.3f}" if isinstance(value, float) else f"{key} {value}"
                    for key, value in summary.items()
                )
            )

    def _add(self, publish_ns: int, key: str, data: bytes) -> None:
        heapq.heappush(self._outbox, (publish_ns, self._order, key, data))
        self._order += 1

    def _enqueue(self, period: PeriodOutput) -> None:
        clocks = self.world.clocks
        world = self.world
        delay = world.config.clock.record_delay_s
        for packet in self._stream.push(period.start_s, period.events, period.triggers, final=world.done):
            data = messages.event_packet(
                clocks.host_ns(packet.stamp_s),
                packet.seq,
                world.config.event_width,
                world.config.event_height,
                packet.data,
            )
            self._add(clocks.host_ns(packet.publish_s + delay), "events", data)
        frame = period.frame
        if frame is not None and not frame.dropped:
            stamp_ns = clocks.host_ns(frame.stamp_s)
            self._add(clocks.host_ns(frame.stamp_s + delay), "image", messages.image(stamp_ns, frame.image))
            self._add(
                clocks.host_ns(frame.stamp_s + delay),
                "camera_info",
                messages.camera_info(stamp_ns, world.rig.rgb),
            )
        for stamp_s, sample in period.odometry:
            self._add(
                clocks.host_ns(stamp_s + delay), "odom", messages.odometry(clocks.host_ns(stamp_s), sample)
            )

    def _publish_until(self, now_ns: int | None) -> None:
        while self._outbox and (now_ns is None or self._outbox[0][0] <= now_ns):
            _, _, key, data = heapq.heappop(self._outbox)
            self._topic_publishers[key].publish(data)
            self.published[key] += 1

    def _publish_metrics(self, *, finished: bool) -> None:
        now_ns = self.world.clocks.host_ns(self.world.time_s)
        data = messages.following_metrics(
            now_ns,
            self.config.map,
            self.world.episode.name,
            self.world.metrics.summary(),
            loss_after_s=LOSS_AFTER_S,
            finished=finished,
        )
        self._metrics_publisher.publish(data)


def main(args: list[str] | None = None) -> None:
    """Run the node until its episode ends (or Ctrl-C)."""
    rclpy.init(args=args)
    node: SimNode | None = None
    try:
        node = SimNode()
        while ok() and not node.finished:
            rclpy.spin_once(node, timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except SimError as error:
        sys.stderr.write(f"enavi-sim-node: {error}\n")
        raise SystemExit(1) from error
    finally:
        if node is not None:
            node.destroy_node()
        try_shutdown()


if __name__ == "__main__":
    main()
