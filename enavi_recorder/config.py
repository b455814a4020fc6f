"""The recorder's configuration: which topics it records, how it writes them, what it watches.

Everything here is plain Python (no rclpy): the node reads its ROS parameters into
:class:`RecorderConfig` once, and the dataclass's ``__post_init__`` refuses a bad value with the
parameter's name and the value, so the node exits before it records anything wrong.

Topics are organised by *role*: each role has a default topic name, the message type eNavi
expects on it, and what health checks apply to it. A role whose topic name is empty is not
recorded. ``extra_topics`` adds topics outside the roles (any type, recorded as they are).
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Mapping
from typing import Any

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

    Attributes:
        map: where it is recorded (e.g. ``office_a``).
        path: the person's route (``P1`` simple, ``P2``, ``P3``).
        subject: who walks (``S1``, ``S2``).
        lighting: ``normal`` or ``low``.
        operator: who drives.
        notes: free text.
        calibration: true for a blinking-checkerboard calibration episode.
    """

    map: str = "lab"
    path: str = "P1"
    subject: str = "S1"
    lighting: str = "normal"
    operator: str = ""
    notes: str = ""
    calibration: bool = False

    def __post_init__(self) -> None:
        """Refuse names that cannot be part of an episode folder name."""
        for name in ("map", "path", "subject"):
            value = getattr(self, name)
            if not _TOKEN.match(value):
                msg = f"episode.{name}={value!r}: use letters, digits, '_' or '.' only"
                raise RecorderError(msg)
        if self.lighting not in LIGHTINGS:
            msg = f"episode.lighting={self.lighting!r}: expected one of {', '.join(LIGHTINGS)}"
            raise RecorderError(msg)

    @classmethod
    def from_parameters(cls, values: Mapping[str, Any]) -> EpisodeInfo:
        """Build it from ROS parameter values (``map`` ... ``calibration``), types checked.

        Raises:
            RecorderError: a value of the wrong type or unfit for a folder name.
        """
        defaults = cls()
        return cls(
            **{
                name: _coerce(f"episode.{name}", value, getattr(defaults, name))
                for name, value in values.items()
            }
        )

    @property
    def name_prefix(self) -> str:
        """The episode folder name without its index, e.g. ``office_a-P1-S1-normal``."""
        return f"{self.map}-{self.path}-{self.subject}-{self.lighting}"


def _coerce(name: str, value: object, default: object) -> Any:
    """``value`` as the type of ``default`` (an integer is a fine float); refuse anything else."""
    accepted: dict[type, tuple[type, ...]] = {bool: (bool,), float: (int, float), int: (int,), str: (str,)}
    kind = type(default)
    if kind is tuple:
        if isinstance(value, (list, tuple)) and all(isinstance(item, str) for item in value):
            return tuple(value)
        expected = "a list of strings"
    else:
        if isinstance(value, accepted[kind]) and (kind is bool or not isinstance(value, bool)):
            return float(value) if kind is float else value  # type: ignore[arg-type]
        expected = kind.__name__
    msg = f"{name}={value!r}: expected {expected}"
    raise RecorderError(msg)


def _require(condition: bool, name: str, value: object, reason: str) -> None:
    if not condition:
        msg = f"{name}={value!r}: {reason}"
        raise RecorderError(msg)


@dataclasses.dataclass(frozen=True)
class RecorderConfig:
    """The recorder's resolved configuration (one field per ROS parameter, same names).

    Attributes:
        output_folder: root folder; each episode is a subfolder (a rosbag2 bag plus sidecar).
        storage: ``mcap`` (default) or ``sqlite3``.
        flush_interval_s: the bag is made durable at least this often: the open segment file is
            closed (complete, indexed, fsynced when ``fsync``) and listed in ``metadata.yaml``.
            A hard kill loses at most this much plus what waits in the writer queue.
        fsync: fsync each finished segment and metadata file (survives power loss, not just a
            killed process).
        writer_queue_max_mb: messages waiting for the writer thread, at most this many MB; a
            message that does not fit is dropped and counted per topic (never silently).
        max_episode_duration_s: split episodes automatically after this long (0: never).
        min_disk_free_mb: refuse to start, and end the open episode, below this much free space.
        auto_start: start an episode as soon as the node is up.
        tune_malloc: keep large buffers (images) on glibc's heap instead of fresh mmaps
            (``mallopt``: mmap threshold 32 MB, trim threshold 1 GB): about half the writer's
            CPU time, and no page faults on every new image while the page cache is full.
        topics: role -> topic name (empty: role not recorded).
        types: role -> expected message type.
        extra_topics: further topics, ``/name`` or ``/name:pkg/msg/Type``.
        subscription_depth: KeepLast depth of every subscription but the events'.
        events_subscription_depth: KeepLast depth of the EventPacket subscription: 1000 packets
            are four seconds of the EVK4's ~4 ms packets (one second at 1 kHz) the executor may
            fall behind without losing any.
        start_button: ``/joy`` button index that starts an episode (-1: none).
        stop_button: ``/joy`` button index that stops the episode (-1: none).
        expected_trigger_rate_hz: the camera trigger's rate (30 Hz on the robot).
        trigger_rate_tolerance: warn when the measured rising-edge rate is off by more than
            this fraction of the expected rate.
        frame_latency_s: nominal delay from a rising edge's EventPacket stamp to its RGB frame's
            stamp (exposure + readout + transfer); the recorder then follows the measured delay.
            Frames pair with edges within half a trigger period of this delay.
        quiet_timeout_s: a watched topic that had been flowing is reported quiet after this long.
        status_rate_hz: rate of ``~/status`` and ``/diagnostics``.
        discovery_period_s: how often the ROS graph is searched for configured topics.
        warning_throttle_s: the same warning is logged at most once per this interval.
    """

    output_folder: str = "~/enavi_recordings"
    storage: str = "mcap"
    flush_interval_s: float = 1.0
    fsync: bool = True
    writer_queue_max_mb: float = 512.0
    max_episode_duration_s: float = 0.0
    min_disk_free_mb: float = 2048.0
    auto_start: bool = False
    tune_malloc: bool = True
    topics: Mapping[str, str] = dataclasses.field(
        default_factory=lambda: {role.role: role.default_topic for role in ROLES}
    )
    types: Mapping[str, str] = dataclasses.field(
        default_factory=lambda: {role.role: role.default_type for role in ROLES}
    )
    extra_topics: tuple[str, ...] = ()
    subscription_depth: int = 100
    events_subscription_depth: int = 1000
    start_button: int = -1
    stop_button: int = -1
    expected_trigger_rate_hz: float = 30.0
    trigger_rate_tolerance: float = 0.1
    frame_latency_s: float = 0.025
    quiet_timeout_s: float = 1.0
    status_rate_hz: float = 1.0
    discovery_period_s: float = 0.5
    warning_throttle_s: float = 5.0

    def __post_init__(self) -> None:
        """Fail fast, naming the parameter and its value."""
        _require(bool(self.output_folder), "output_folder", self.output_folder, "must not be empty")
        _require(self.storage in STORAGES, "storage", self.storage, f"expected one of {STORAGES}")
        for name, low, high in (
            ("flush_interval_s", 0.05, 600.0),
            ("writer_queue_max_mb", 1.0, 65536.0),
            ("max_episode_duration_s", 0.0, 86400.0),
            ("min_disk_free_mb", 0.0, 1e9),
            ("expected_trigger_rate_hz", 0.1, 10000.0),
            ("trigger_rate_tolerance", 0.0, 1.0),
            ("frame_latency_s", 0.0, 10.0),
            ("quiet_timeout_s", 0.05, 3600.0),
            ("status_rate_hz", 0.05, 100.0),
            ("discovery_period_s", 0.05, 60.0),
            ("warning_throttle_s", 0.0, 3600.0),
        ):
            value = getattr(self, name)
            _require(math.isfinite(value) and low <= value <= high, name, value, f"expected {low}..{high}")
        for name in ("subscription_depth", "events_subscription_depth"):
            value = getattr(self, name)
            _require(1 <= value <= 100000, name, value, "expected 1..100000")
        for name in ("start_button", "stop_button"):
            _require(getattr(self, name) >= -1, name, getattr(self, name), "expected -1 (none) or >= 0")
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

    @classmethod
    def from_parameters(cls, values: Mapping[str, Any]) -> RecorderConfig:
        """Build the configuration from flat ROS parameter values (``topics.events`` etc.).

        Args:
            values: parameter name -> value; names absent keep their defaults.

        Returns:
            The validated configuration.

        Raises:
            RecorderError: an unknown parameter name or a bad value.
        """
        defaults = {
            field.name: field.default
            for field in dataclasses.fields(cls)
            if field.name not in ("topics", "types", "extra_topics")
        }
        defaults["extra_topics"] = ()
        kwargs: dict[str, Any] = {}
        topics = {role.role: role.default_topic for role in ROLES}
        types = {role.role: role.default_type for role in ROLES}
        for name, value in values.items():
            group, _, role = name.partition(".")
            if group == "topics" and role:
                topics[role] = _coerce(name, value, "")
            elif group == "types" and role:
                types[role] = _coerce(name, value, "")
            elif name in defaults:
                kwargs[name] = _coerce(name, value, defaults[name])
            else:
                msg = f"{name}={value!r}: not a recorder parameter"
                raise RecorderError(msg)
        return cls(topics=topics, types=types, **kwargs)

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
