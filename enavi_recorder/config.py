"""The recorder's configuration: which topics it records, how it writes them, what it watches.

Everything here is plain Python (no rclpy). Both dataclasses are made of
:func:`enavi_common.node_support.parameter` fields: that is where each parameter is declared, once
(its default, meaning and bounds; ``enavi-recorder --help``, ``ros2 param describe`` and
docs/REFERENCE.md show them from there). The node reads :class:`RecorderConfig` once and
:class:`EpisodeInfo` (the ``episode.*`` parameters) at each episode start; their ``__post_init__``
refuses a bad value with the parameter's name and the value, so the node exits before it records
anything wrong.

Topics are organised by *role*: each role has a default topic name, the message type eNavi
expects on it, and what health checks apply to it. A role whose topic name is empty is not
recorded. ``extra_topics`` adds topics outside the roles (any type, recorded as they are).
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Mapping
from typing import Any, ClassVar

from enavi_common.node_support import check_parameters, parameter, parameter_map
from enavi_recorder.errors import RecorderError

__all__ = [
    "EVENTS",
    "IMAGE",
    "LIGHTINGS",
    "ROLES",
    "STORAGES",
    "EpisodeInfo",
    "RecorderConfig",
    "TopicRole",
    "TopicSpec",
]

EVENTS = "events"
"""Role of the event camera's EventPacket stream (trigger-scanned, seq-checked)."""
IMAGE = "image"
"""Role of the RGB camera's image stream (frames matched to rising trigger edges)."""

STORAGES = ("mcap", "sqlite3")
"""rosbag2 storage plugins the recorder can write."""
LIGHTINGS = ("normal", "low")
"""The lighting conditions of the eNavi protocol."""

_TOKEN = re.compile(r"^[A-Za-z0-9_.]+$")
_TYPE_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*/msg/[A-Za-z][A-Za-z0-9_]*$")


@dataclasses.dataclass(frozen=True)
class TopicRole:
    """One kind of stream the recorder knows.

    Attributes:
        role: the role's key, used in parameter names (``topics.<role>``, ``types.<role>``) and
            in the sidecar's ``topics`` map.
        default_topic: topic name on the robot.
        default_type: the ROS type eNavi expects there.
        watch_quiet: warn when the topic stops while it had been flowing (streams that never
            pause on purpose: sensors and odometry; not commands, which stop with the deadman).
        optional: recorded when present; its absence is normal and not reported.
        latched: publishers keep their last message (``transient_local``, e.g. ``/tf_static``);
            subscribed that way even before a publisher is seen.
    """

    role: str
    default_topic: str
    default_type: str
    watch_quiet: bool = False
    optional: bool = False
    latched: bool = False


ROLES: tuple[TopicRole, ...] = (
    TopicRole(EVENTS, "/event_camera/events", "event_camera_msgs/msg/EventPacket", watch_quiet=True),
    TopicRole(IMAGE, "/image_raw", "sensor_msgs/msg/Image", watch_quiet=True),
    TopicRole("camera_info", "/camera_info", "sensor_msgs/msg/CameraInfo", watch_quiet=True),
    TopicRole("odom", "/odom", "nav_msgs/msg/Odometry", watch_quiet=True),
    TopicRole("commands", "/commands/velocity", "geometry_msgs/msg/Twist"),
    TopicRole("joy", "/joy", "sensor_msgs/msg/Joy"),
    TopicRole("tf", "/tf", "tf2_msgs/msg/TFMessage", optional=True),
    TopicRole("tf_static", "/tf_static", "tf2_msgs/msg/TFMessage", optional=True, latched=True),
)
"""The roles, in the order the status message lists them."""


@dataclasses.dataclass(frozen=True)
class TopicSpec:
    """One topic the recorder is configured to record.

    Attributes:
        key: the role name, or the topic name itself for an extra topic.
        topic: fully qualified topic name.
        expected_type: the type the recorder accepts; empty: whatever the publishers offer
            (extra topics without a stated type).
        role: the role's definition; ``None`` for an extra topic.
    """

    key: str
    topic: str
    expected_type: str
    role: TopicRole | None

    @property
    def watch_quiet(self) -> bool:
        """True when the topic going silent is a problem worth a warning."""
        return self.role is not None and self.role.watch_quiet

    @property
    def optional(self) -> bool:
        """True when the topic may be absent without a warning."""
        return self.role is not None and self.role.optional

    @property
    def latched(self) -> bool:
        """True when publishers are expected to be ``transient_local``."""
        return self.role is not None and self.role.latched


@dataclasses.dataclass(frozen=True)
class EpisodeInfo:
    """What the operator says about the next episode (the sidecar's descriptive fields).

    Each field is the parameter ``episode.<field>``, which may be changed between episodes
    (``ros2 param set``): the node reads them at each start.
    """

    PARAMETER_PREFIX: ClassVar[str] = "episode."

    map: str = parameter("lab", "where the episode is recorded (part of its folder name)", read_only=False)
    path: str = parameter("P1", "the person's route: P1 (simple), P2, P3", read_only=False)
    subject: str = parameter("S1", "who walks", read_only=False)
    lighting: str = parameter("normal", "the lighting condition", choices=LIGHTINGS, read_only=False)
    operator: str = parameter("", "who drives", read_only=False)
    notes: str = parameter("", "free text for the sidecar", read_only=False)
    calibration: bool = parameter(False, "a blinking-checkerboard calibration episode", read_only=False)

    def __post_init__(self) -> None:
        """Refuse names that cannot be part of an episode folder name."""
        check_parameters(self, RecorderError)
        for name in ("map", "path", "subject"):
            value = getattr(self, name)
            _require(
                bool(_TOKEN.match(value)), f"episode.{name}", value, "use letters, digits, '_' or '.' only"
            )

    @property
    def name_prefix(self) -> str:
        """The episode folder name without its index, e.g. ``office_a-P1-S1-normal``."""
        return f"{self.map}-{self.path}-{self.subject}-{self.lighting}"


def _require(condition: bool, name: str, value: object, reason: str) -> None:
    if not condition:
        msg = f"parameter {name} = {value!r}: {reason}"
        raise RecorderError(msg)


@dataclasses.dataclass(frozen=True)
class RecorderConfig:
    """The recorder's resolved configuration: one field per ROS parameter, same names.

    Each field's :func:`parameter` says what it means; what a line cannot say:

    - ``flush_interval_s``: the open segment file is closed (complete, indexed, fsynced when
      ``fsync``) and listed in ``metadata.yaml``; a hard kill loses at most this much plus what
      waits in the writer queue (``writer_queue_max_mb``, whose overflow is counted per topic).
    - ``tune_malloc``: ``mallopt`` with an mmap threshold of 32 MB and a trim threshold of 1 GB:
      about half the writer's CPU time, and no page faults on every new image while the page
      cache is full.
    - ``topics``/``types``: one parameter per role (``topics.events``, ``types.events``, ...);
      an empty topic switches the role off.
    - ``events_subscription_depth``: 1000 packets are four seconds of the EVK4's ~4 ms packets
      (one second at 1 kHz) the executor may fall behind without losing any.
    - ``frame_latency_s``: exposure + readout + transfer; the recorder then follows the measured
      delay, and frames pair with edges within half a trigger period of it.
    """

    output_folder: str = parameter(
        "~/enavi_recordings", "root folder; one subfolder (bag + sidecar) per episode"
    )
    storage: str = parameter("mcap", "rosbag2 storage plugin", choices=STORAGES)
    flush_interval_s: float = parameter(
        1.0,
        "the bag is made durable and readable at least this often (a hard kill loses at most this), s",
        minimum=0.05,
        maximum=600.0,
    )
    fsync: bool = parameter(True, "fsync finished segments, metadata.yaml and the sidecar")
    writer_queue_max_mb: float = parameter(
        512.0,
        "bound of the writer queue, MB; messages that do not fit are counted as dropped",
        minimum=1.0,
        maximum=65536.0,
    )
    max_episode_duration_s: float = parameter(
        0.0, "split episodes automatically after this long, s (0: never)", minimum=0.0, maximum=86400.0
    )
    min_disk_free_mb: float = parameter(
        2048.0,
        "refuse to start (and end the open episode) below this much free disk, MB",
        minimum=0.0,
        maximum=1e9,
    )
    auto_start: bool = parameter(False, "start an episode as soon as the node is up")
    tune_malloc: bool = parameter(True, "keep large buffers on glibc's heap (mallopt): less CPU per image")
    topics: Mapping[str, str] = parameter_map(
        {role.role: role.default_topic for role in ROLES}, "topic of the {key} role ('': off)"
    )
    types: Mapping[str, str] = parameter_map(
        {role.role: role.default_type for role in ROLES}, "expected type of the {key} role"
    )
    extra_topics: tuple[str, ...] = parameter((), "further topics to record: /name or /name:pkg/msg/Type")
    subscription_depth: int = parameter(
        100, "KeepLast depth of every subscription but the events'", minimum=1, maximum=100000
    )
    events_subscription_depth: int = parameter(
        1000, "KeepLast depth of the EventPacket subscription", minimum=1, maximum=100000
    )
    start_button: int = parameter(-1, "/joy button index that starts an episode (-1: none)", minimum=-1)
    stop_button: int = parameter(-1, "/joy button index that stops the episode (-1: none)", minimum=-1)
    expected_trigger_rate_hz: float = parameter(
        30.0, "the camera trigger rate, Hz", minimum=0.1, maximum=10000.0
    )
    trigger_rate_tolerance: float = parameter(
        0.1,
        "warn when the rising-edge rate is off by more than this fraction",
        minimum=0.0,
        maximum=1.0,
    )
    frame_latency_s: float = parameter(
        0.025,
        "nominal delay from a rising edge's EventPacket stamp to its RGB frame's stamp (then measured), s",
        minimum=0.0,
        maximum=10.0,
    )
    quiet_timeout_s: float = parameter(
        1.0, "a sensor or odometry topic silent for this long is reported, s", minimum=0.05, maximum=3600.0
    )
    status_rate_hz: float = parameter(
        1.0, "rate of ~/status and /diagnostics, Hz", minimum=0.05, maximum=100.0
    )
    discovery_period_s: float = parameter(
        0.5, "how often the graph is searched for configured topics, s", minimum=0.05, maximum=60.0
    )
    warning_throttle_s: float = parameter(
        5.0, "the same warning is logged at most once per this interval, s", minimum=0.0, maximum=3600.0
    )

    def __post_init__(self) -> None:
        """Fail fast, naming the parameter and its value."""
        check_parameters(self, RecorderError)
        _require(bool(self.output_folder), "output_folder", self.output_folder, "must not be empty")
        _require(
            self.start_button < 0 or self.start_button != self.stop_button,
            "stop_button",
            self.stop_button,
            "must differ from start_button",
        )
        known = {role.role for role in ROLES}
        for role, topic in self.topics.items():
            _require(role in known, f"topics.{role}", topic, "not a recorder role")
            _require(not topic or topic.startswith("/"), f"topics.{role}", topic, "use an absolute name")
        for role, type_name in self.types.items():
            _require(role in known, f"types.{role}", type_name, "not a recorder role")
            _require(bool(_TYPE_NAME.match(type_name)), f"types.{role}", type_name, "expected pkg/msg/Name")
        for entry in self.extra_topics:
            topic, _, type_name = entry.partition(":")
            _require(topic.startswith("/"), "extra_topics", entry, "expected /name or /name:pkg/msg/Type")
            _require(
                not type_name or bool(_TYPE_NAME.match(type_name)),
                "extra_topics",
                entry,
                "the type must be pkg/msg/Name",
            )
        names = [spec.topic for spec in self.topic_specs()]
        duplicates = sorted({name for name in names if names.count(name) > 1})
        _require(not duplicates, "topics", duplicates, "a topic is configured twice")

    def topic_specs(self) -> list[TopicSpec]:
        """Every topic to record: the enabled roles, then the extra topics."""
        specs = [
            TopicSpec(role.role, self.topics.get(role.role, ""), self.types.get(role.role, ""), role)
            for role in ROLES
            if self.topics.get(role.role, "")
        ]
        for entry in self.extra_topics:
            topic, _, type_name = entry.partition(":")
            specs.append(TopicSpec(topic, topic, type_name, None))
        return specs

    def as_dict(self) -> dict[str, Any]:
        """The configuration as plain data, for the sidecar's ``parameters``."""
        data = dataclasses.asdict(self)
        data["topics"] = dict(self.topics)
        data["types"] = dict(self.types)
        data["extra_topics"] = list(self.extra_topics)
        return data
