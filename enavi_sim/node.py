"""``enavi-sim-node``: the synthetic world live, in closed loop, on simulation time.

The node runs one :class:`enavi_sim.world.World` episode with no expert: it publishes what the
robot's drivers would (``/event_camera/events``, ``/image_raw``, ``/camera_info``, ``/odom``,
with the robot's types and QoS) and ``/clock``, and drives the base with the Twists arriving on
``/commands/velocity`` (the base stops after ``cmd_timeout_s`` without one, as the Kobuki does).
Nodes under test run with ``use_sim_time: true``. With ``expert_drives: true`` the simulated
teleoperator drives instead (commands are ignored): the live stream of the episode enavi-sim would
write for the same parameters, frame for frame.

Ground truth, for the simulator only: with each published RGB frame, ``~/person_truth``
(``/enavi_sim/person_truth``, ``enavi_msgs/PersonTruth``, reliable) says where the person is (the
box in event-sensor pixels, as the episode's ``enavi_ground_truth.npz`` records it), stamped with
the frame's image stamp. The detector+PID baseline's ``oracle`` detector reads it
(enavi-policy-node, ``baseline_detector: oracle``); a robot has no such topic.

Pacing (``real_time_factor``): 0 runs as fast as the machine allows, 1.0 in real time, 0.5 at half
speed. ``wait_for_command_s`` > 0 makes a fast run lock-step with the driver under test: after
each RGB frame the world waits (up to that long, wall clock) until a new command has arrived.

Every message is published when ``/clock`` passes its record time (its header stamp plus the
transport delay a recorder would see), in time order, so a subscriber sees the same stream as a
bag of the same episode. Following metrics (``enavi_msgs/FollowingMetrics``: time with the person
in view, distance kept, losses, collisions) go out on ``~/metrics`` once per simulated second and
once more, with ``finished: true``, at the end; the node then logs them, writes them to
``metrics_file`` (YAML) when one is named, and stops (the ``enavi-sim-node`` command exits with
status 0 half a wall second later). Stopped early (Ctrl-C, SIGTERM, ``destroy_node``), it
publishes, logs and writes the metrics so far with ``finished: false``.
"""

from __future__ import annotations

import collections
import dataclasses
import heapq
import math
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml
from enavi_msgs.msg import FollowingMetrics, PersonTruth
from event_camera_msgs.msg import EventPacket
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rclpy.clock import Clock as RosClock
from rclpy.clock_type import ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image

from enavi_common.cli import atomic_output, command
from enavi_common.node_support import check_parameters, declare_config, parameter, parameter_help, run_node
from enavi_sim import messages
from enavi_sim.config import (
    LIGHTINGS,
    MAX_EVENT_SIZE,
    MAX_RGB_SIZE,
    MIN_EVENT_SIZE,
    MIN_RGB_SIZE,
    EpisodeSpec,
    SimError,
    WorldConfig,
    episode_name,
)
from enavi_sim.maps import MAP_NAMES, PATH_NAMES
from enavi_sim.person import SUBJECTS
from enavi_sim.runtime import set_threads
from enavi_sim.stream import EventStream
from enavi_sim.world import LOSS_AFTER_S, PeriodOutput, World

__all__ = ["METRICS_FILE_FORMAT", "SimNode", "SimNodeConfig", "main"]

METRICS_FILE_FORMAT = "enavi-sim-metrics"
"""``format`` of the YAML file that the ``metrics_file`` parameter names."""
_LINGER_S = 0.5
"""Wall time a finished run stays up (``exit_when_finished``) so that its final metrics are delivered."""


@dataclasses.dataclass(frozen=True)
class SimNodeConfig:
    """The node's parameters (see ``params/enavi_sim_node.yaml``); each field is one ROS parameter.

    Attributes:
        map: map name.
        path: the person's path.
        subject: the subject.
        lighting: ``normal`` or ``low``.
        duration_s: simulated time to run.
        start_fraction: where along the path the episode starts (``EpisodeSpec.start_fraction``).
        seed: episode seed.
        event_width: event sensor width.
        event_height: event sensor height.
        rgb_width: RGB width.
        rgb_height: RGB height.
        real_time_factor: 0 as fast as possible, else simulated seconds per wall second.
        wait_for_command_s: lock-step: after each frame wait this long (wall) for a command.
        command_topic: where the velocity commands come from.
        metrics_period_s: simulated time between metrics messages.
        metrics_file: where the final metrics are written as YAML at exit (empty: nowhere).
        threads: compute threads.
        expert_drives: the simulated teleoperator drives (commands are ignored).
    """

    map: str = parameter(
        "office_a", "floor plan (office_a for training; lab_b, hallway_c held out)", choices=MAP_NAMES
    )
    path: str = parameter("P1", "the person's path (P1 simple, P2/P3 more turns)", choices=PATH_NAMES)
    subject: str = parameter(
        "S1", "the person (S1 tall, dark jacket; S2 shorter, striped shirt)", choices=tuple(SUBJECTS)
    )
    lighting: str = parameter("normal", "light (low: 1/300 of normal)", choices=LIGHTINGS)
    duration_s: float = parameter(
        30.0, "simulated seconds to run, then the final metrics", minimum=0.2, maximum=3600.0
    )
    start_fraction: float = parameter(
        0.0,
        "where along its path the episode starts (0: the path's start; 1: as far as leaves the person "
        "the whole episode to walk)",
        minimum=0.0,
        maximum=1.0,
    )
    seed: int = parameter(0, "episode seed (same seed, same world)", minimum=0, maximum=2**31 - 1)
    event_width: int = parameter(
        640, "event sensor width, pixels", minimum=MIN_EVENT_SIZE[0], maximum=MAX_EVENT_SIZE[0]
    )
    event_height: int = parameter(
        360, "event sensor height, pixels", minimum=MIN_EVENT_SIZE[1], maximum=MAX_EVENT_SIZE[1]
    )
    rgb_width: int = parameter(400, "RGB width, pixels", minimum=MIN_RGB_SIZE[0], maximum=MAX_RGB_SIZE[0])
    rgb_height: int = parameter(320, "RGB height, pixels", minimum=MIN_RGB_SIZE[1], maximum=MAX_RGB_SIZE[1])
    real_time_factor: float = parameter(
        0.0, "0: as fast as possible; else simulated s per wall s", minimum=0.0, maximum=100.0
    )
    wait_for_command_s: float = parameter(
        0.0,
        "lock-step: wall seconds to wait for a command after each frame (0: off)",
        minimum=0.0,
        maximum=10.0,
    )
    command_topic: str = parameter(
        "/commands/velocity", "velocity commands (geometry_msgs/Twist) driving the base"
    )
    metrics_period_s: float = parameter(
        1.0, "simulated seconds between FollowingMetrics messages", minimum=0.05, maximum=3600.0
    )
    metrics_file: str = parameter(
        "", "write the final following metrics here as YAML at exit (empty: nowhere)"
    )
    threads: int = parameter(1, "compute threads (1 is best on a shared machine)", minimum=1, maximum=64)
    expert_drives: bool = parameter(
        False, "the simulated teleoperator drives, as in enavi-sim's episodes (commands are ignored)"
    )

    def __post_init__(self) -> None:
        """Fail fast naming the parameter and its value."""
        check_parameters(self, SimError)
        if not self.command_topic:
            msg = "parameter command_topic = '': must not be empty"
            raise SimError(msg)
        if self.metrics_file and not Path(self.metrics_file).parent.is_dir():
            msg = f"parameter metrics_file = {self.metrics_file!r}: its folder does not exist"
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
            start_fraction=self.start_fraction,
        )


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
        node_name: the node's name (its metrics topic follows it: ``/<name>/metrics``).
        parameter_overrides: parameter values by name, e.g. ``{"lighting": "low"}`` (a list of
            ``rclpy.parameter.Parameter`` is accepted too).
        exit_when_finished: shut the node's context down :data:`_LINGER_S` (wall) after the
            episode's final metrics went out, which ends :func:`enavi_common.node_support.run_node`
            (the console script); in-process users leave it false and watch :attr:`finished`.
        step_gate: in-process lock-step (enavi-closed-loop): the world steps to the next frame only
            while this returns true (e.g. once the nodes under test have answered the last one).
        **kwargs: passed to ``rclpy.node.Node`` (``context``, ``cli_args``, ``namespace``).

    Raises:
        SimError: a parameter is refused (one line naming it and its value).
    """

    def __init__(
        self,
        node_name: str = "enavi_sim",
        *,
        parameter_overrides: Mapping[str, Any] | Sequence[Parameter] | None = None,
        exit_when_finished: bool = False,
        step_gate: Callable[[], bool] | None = None,
        **kwargs: Any,
    ) -> None:
        if isinstance(parameter_overrides, Mapping):
            overrides = [Parameter(name, value=value) for name, value in parameter_overrides.items()]
        else:
            overrides = list(parameter_overrides or [])
        super().__init__(node_name, parameter_overrides=overrides, **kwargs)
        self.config = declare_config(self, SimNodeConfig, SimError)
        self._exit_when_finished = exit_when_finished
        self._step_gate = step_gate
        self.published: collections.Counter[str] = collections.Counter()
        """Messages published so far per topic role (events, image, camera_info, odom)."""
        self._finished_wall_s: float | None = None
        set_threads(self.config.threads)
        self.world = World(
            self.config.world(), self.config.episode(), external_driver=not self.config.expert_drives
        )
        self._stream = EventStream(self.world.clocks, self.world.rng_transport)
        self._topic_publishers = {
            "events": self.create_publisher(EventPacket, messages.TOPICS["events"].name, _sensor_qos(1000)),
            "image": self.create_publisher(Image, messages.TOPICS["image"].name, _sensor_qos(5)),
            "camera_info": self.create_publisher(
                CameraInfo, messages.TOPICS["camera_info"].name, _sensor_qos(5)
            ),
            "odom": self.create_publisher(Odometry, messages.TOPICS["odom"].name, _reliable_qos(10)),
            # ground truth (simulator only): each frame's person box, for the baseline's oracle
            "person_truth": self.create_publisher(PersonTruth, "~/person_truth", _reliable_qos(30)),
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
        """True once the episode's time has been simulated and the final metrics went out."""
        self.final_metrics: dict[str, float | int] | None = None
        """The final :meth:`enavi_sim.world.FollowingMetrics.summary` (None until finished)."""
        # the world's own stepping runs on the wall clock: it is what moves /clock, so a node
        # started with use_sim_time (as every node of a closed-loop launch may be) must not wait for it
        self._step_timer = self.create_timer(
            0.001, self._tick, clock=RosClock(clock_type=ClockType.STEADY_TIME)
        )
        config = self.config
        self.get_logger().info(
            f"enavi-sim-node: {config.map} {config.path} {config.subject} {config.lighting} light, "
            f"{config.duration_s:.1f} s, events {config.event_width}x{config.event_height}, "
            f"RGB {config.rgb_width}x{config.rgb_height}, "
            f"{'as fast as possible' if config.real_time_factor == 0 else f'{config.real_time_factor}x real time'}"  # noqa: E501
            f"{f', lock-step ({config.wait_for_command_s} s)' if config.wait_for_command_s > 0 else ''}, "
            f"commands from {config.command_topic}"
        )

    def _on_command(self, message: Twist) -> None:
        if self.config.expert_drives:
            return
        self.world.command(float(message.linear.x), float(message.angular.z))
        self._commands_seen += 1

    def _tick(self) -> None:
        if self.finished:
            if (
                self._exit_when_finished
                and self._finished_wall_s is not None
                and time.monotonic() - self._finished_wall_s >= _LINGER_S
            ):
                self._finished_wall_s = None
                self.context.try_shutdown()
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
            self._finished_wall_s = time.monotonic()
            self.final_metrics = self.world.metrics.summary()
            self._report(finished=True)

    def _report(self, *, finished: bool) -> None:
        """Log the metrics and write ``metrics_file`` (at the end, or when stopped early)."""
        summary = self.world.metrics.summary()
        self.get_logger().info(
            ("following metrics: " if finished else "following metrics (stopped early): ")
            + ", ".join(
                f"{key} {value:.3f}" if isinstance(value, float) else f"{key} {value}"
                for key, value in summary.items()
            )
        )
        if not self.config.metrics_file:
            return
        record = {
            "format": METRICS_FILE_FORMAT,
            "format_version": 1,
            "episode": self.world.episode.name,
            "map": self.config.map,
            "path": self.config.path,
            "subject": self.config.subject,
            "lighting": self.config.lighting,
            "seed": self.config.seed,
            "duration_s": self.config.duration_s,
            "finished": finished,
            "loss_after_s": LOSS_AFTER_S,
            **{key: (None if isinstance(v, float) and math.isnan(v) else v) for key, v in summary.items()},
        }
        with atomic_output(Path(self.config.metrics_file), overwrite=True) as temporary:
            temporary.write_text(yaml.safe_dump(record, sort_keys=False), encoding="utf-8")

    def destroy_node(self) -> None:
        """Stopped before the episode's end: publish and report the metrics so far, then destroy."""
        if not self.finished and self.context.ok():
            self._publish_metrics(finished=False)
            self._report(finished=False)
        super().destroy_node()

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
            self._add(
                clocks.host_ns(frame.stamp_s + delay),
                "person_truth",
                messages.person_truth(
                    stamp_ns, frame.truth, world.config.event_width, world.config.event_height
                ),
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


@command("enavi-sim-node")
def main(argv: list[str] | None = None) -> int:
    """Run one closed-loop episode: ``enavi-sim-node --ros-args --params-file params/enavi_sim_node.yaml``.

    The node exits by itself (status 0) after the episode's final metrics; Ctrl-C or SIGTERM stop
    it early, still publishing and reporting the metrics so far.

    Args:
        argv: command-line arguments, ROS arguments included (None: ``sys.argv``).

    Returns:
        The exit status.
    """
    return run_node(
        lambda: SimNode(exit_when_finished=True),
        argv,
        prog="enavi-sim-node",
        usage=parameter_help(SimNodeConfig),
        error=SimError,
    )


if __name__ == "__main__":
    import sys

    sys.exit(main())
