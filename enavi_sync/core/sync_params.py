"""The synchronizer's parameters: one frozen dataclass, read from ``params/sync.yaml``.

``enavi-convert`` and ``enavi-sync-node`` read the same file (the ROS parameter-file shape,
``/**: ros__parameters: {...}``), so a dataset and the robot's live observations are made with the
same settings. Only the keys that change the synchronized output are hashed into an episode's
``sync_params_sha256`` (:meth:`SyncParams.output_params`); topic names, the episode files'
compression and the node's buffering and timing keys are not.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from enavi_common.cli import read_yaml_file
from enavi_sync.errors import SyncError

__all__ = [
    "NODE_PARAMETERS",
    "OUTPUT_KEYS",
    "NodeParams",
    "SyncParams",
    "field_descriptions",
    "load_params_file",
]


WINDOW_MODES = ("between_triggers", "fixed_duration")
TRIGGER_EDGES = ("rising", "falling")
CORRUPT_PACKET_POLICIES = ("fail", "skip")
COMPRESSIONS = ("deflate", "blosc-lz4")  # enavi_sync.formats.episode_file.COMPRESSIONS (no h5py import here)
_MAX_SENSOR_SIZE = 2048  # enavi_sync.codec.evt3.MAX_SENSOR_SIZE (not imported: this module stays light)


@dataclasses.dataclass(frozen=True)
class SyncParams:
    """How bags and live streams are turned into synchronized frames.

    Attributes:
        output_width: width of the output images (RGB and event histogram), pixels.
        output_height: height of the output images, pixels.
        homography_file: YAML written by ``enavi-calibrate`` (RGB pixels -> event pixels); empty:
            no calibration, the RGB frame is scaled onto the event frame (``rgb_calibrated`` false).
        window_mode: ``between_triggers`` (the paper's (t_{i-1}, t_i]) or ``fixed_duration``
            ((t_i - fixed_window_us, t_i], never reaching back before the previous window's end).
        fixed_window_us: window length in ``fixed_duration`` mode, µs.
        max_window_us: a window never reaches back further than this (the first window, a
            window after a long camera gap); older events are left out and counted.
        trigger_edge: which trigger edge marks a frame (``rising``: exposure start).
        trigger_channel: EXT_TRIGGER channel id of the camera trigger (0 on the EVK4).
        min_trigger_interval_us: an edge closer than this to the previous one is a duplicate.
        frame_latency_min_us: least time from a frame's trigger edge to its host stamp; a frame
            is first matched to the latest edge at least this long before its stamp.
        frame_latency_us: nominal trigger-to-host-stamp latency of RGB frames, relative to the
            clock map; used for host-time windows (no trigger edges). Episodes with triggers
            report the measured value as ``frame_latency_median_us`` in their repairs (enavi-sim:
            about 22.3 ms: 16.7 ms exposure + 6.5 ms transfer - the packet stamps' own delay).
        match_tolerance_us: how far a frame's expected trigger time may be from an edge, µs.
        max_interpolated_periods: a missing edge is filled in from the previous edge and the
            trigger period when at most this many periods away; farther, a host-time window.
        trigger_wait_s: sensor time with no trigger edge (while frames arrive) after which host-time
            windows are used.
        clock_bucket_us: the clock map keeps one (lowest-offset) sample per bucket of sensor time.
        clock_window_buckets: buckets the clock map's fit uses (the most recent ones).
        odom_max_gap_s: a window with no odometry sample gets the twist interpolated between its
            neighbours when they are at most this far apart; otherwise its action is unknown.
        command_hold_s: a window with no command gets the latest earlier command when it is at most
            this old at the window's end (the base keeps executing it); otherwise NaN.
        corrupt_packets: ``fail`` (the episode fails with the packet named) or ``skip`` (counted).
        max_repaired_fraction: an episode whose dropped/duplicate/interpolated/host-time frames
            exceed this fraction of its frames fails instead of passing as a dataset episode.
        compression: how enavi-convert compresses the episode files' images: ``deflate`` (any HDF5
            reader opens them) or ``blosc-lz4`` (faster, larger, needs the Blosc plugin to read);
            the node ignores it.
        events_topic: EventPacket topic (the episode sidecar's topics win offline).
        image_topic: sensor_msgs/Image topic.
        odom_topic: nav_msgs/Odometry topic.
        commands_topic: geometry_msgs/Twist topic.
    """

    output_width: int = 320
    output_height: int = 180
    homography_file: str = ""
    window_mode: str = "between_triggers"
    fixed_window_us: int = 33_333
    max_window_us: int = 1_000_000
    trigger_edge: str = "rising"
    trigger_channel: int = 0
    min_trigger_interval_us: int = 5_000
    frame_latency_min_us: int = 0
    frame_latency_us: int = 22_300
    match_tolerance_us: int = 14_000
    max_interpolated_periods: int = 3
    trigger_wait_s: float = 1.0
    clock_bucket_us: int = 100_000
    clock_window_buckets: int = 600
    odom_max_gap_s: float = 0.1
    command_hold_s: float = 0.6
    corrupt_packets: str = "fail"
    max_repaired_fraction: float = 0.5
    compression: str = "deflate"
    events_topic: str = "/event_camera/events"
    image_topic: str = "/image_raw"
    odom_topic: str = "/odom"
    commands_topic: str = "/commands/velocity"

    def __post_init__(self) -> None:
        """Refuse a bad value, naming the parameter."""
        positive = (
            "output_width",
            "output_height",
            "fixed_window_us",
            "max_window_us",
            "min_trigger_interval_us",
            "match_tolerance_us",
            "clock_bucket_us",
            "clock_window_buckets",
        )
        for name in positive:
            if getattr(self, name) <= 0:
                self._bad(name, "must be positive")
        non_negative = (
            "frame_latency_min_us",
            "frame_latency_us",
            "max_interpolated_periods",
            "trigger_wait_s",
            "odom_max_gap_s",
            "command_hold_s",
            "trigger_channel",
        )
        for name in non_negative:
            if getattr(self, name) < 0:
                self._bad(name, "must not be negative")
        choices = {
            "window_mode": WINDOW_MODES,
            "trigger_edge": TRIGGER_EDGES,
            "corrupt_packets": CORRUPT_PACKET_POLICIES,
            "compression": COMPRESSIONS,
        }
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                self._bad(name, f"must be one of {', '.join(allowed)}")
        if not 0.0 <= self.max_repaired_fraction <= 1.0:
            self._bad("max_repaired_fraction", "must be within [0, 1]")
        if self.trigger_channel > 15:
            self._bad("trigger_channel", "must be an EXT_TRIGGER channel id, 0..15")

    def _bad(self, name: str, reason: str) -> None:
        msg = f"sync parameter {name} = {getattr(self, name)!r} {reason}"
        raise SyncError(msg)

    @property
    def output_size(self) -> tuple[int, int]:
        """(width, height) of the output images."""
        return self.output_width, self.output_height

    def output_params(self) -> dict[str, Any]:
        """The parameters that shape the synchronized output (hashed into episode files)."""
        return {key: getattr(self, key) for key in OUTPUT_KEYS}

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any], *, source: str = "parameters") -> SyncParams:
        """Build from a mapping of parameter names; unknown keys are refused, naming ``source``."""
        fields = {field.name: field for field in dataclasses.fields(cls)}
        unknown = sorted(set(values) - set(fields))
        if unknown:
            msg = f"{source}: unknown sync parameter(s) {', '.join(unknown)}"
            raise SyncError(msg)
        converted: dict[str, Any] = {}
        for key, value in values.items():
            default = fields[key].default
            try:
                converted[key] = _coerce(value, type(default))
            except (TypeError, ValueError) as error:
                msg = f"{source}: sync parameter {key} = {value!r} is not a {type(default).__name__}"
                raise SyncError(msg) from error
        return cls(**converted)


OUTPUT_KEYS = tuple(
    field.name
    for field in dataclasses.fields(SyncParams)
    if not field.name.endswith("_topic")
    and field.name not in ("max_repaired_fraction", "corrupt_packets", "compression")
)
"""Keys of :class:`SyncParams` that change the synchronized rows (topics, policies, compression do not)."""


@dataclasses.dataclass(frozen=True)
class NodeParams:
    """The node's own parameters (the sync parameters are :class:`SyncParams`).

    Attributes:
        observation_topic: where observations are published.
        odom_timeout_s: how long after a window's end a frame waits for odometry (late-odometry policy).
        expire_period_s: how often late frames are looked for.
        diagnostics_period_s: how often ``/diagnostics`` is published.
        events_qos_depth: queue depth of the best-effort event subscription (packets).
        image_qos_depth: queue depth of the best-effort image subscription (frames).
        event_width: event sensor width (at most 2048); 0: from the packets.
        event_height: event sensor height (at most 2048); 0: from the packets.
    """

    observation_topic: str = "/enavi/observation"
    odom_timeout_s: float = 0.1
    expire_period_s: float = 0.02
    diagnostics_period_s: float = 1.0
    events_qos_depth: int = 1000
    image_qos_depth: int = 10
    event_width: int = 0
    event_height: int = 0

    def __post_init__(self) -> None:
        """Refuse a bad value, naming the parameter."""
        for name in ("odom_timeout_s", "expire_period_s", "diagnostics_period_s"):
            if getattr(self, name) <= 0:
                msg = f"parameter {name} = {getattr(self, name)} must be positive"
                raise SyncError(msg)
        for name in ("events_qos_depth", "image_qos_depth"):
            if getattr(self, name) < 1:
                msg = f"parameter {name} = {getattr(self, name)} must be at least 1"
                raise SyncError(msg)
        width, height = self.event_width, self.event_height
        if (width == 0) != (height == 0) or min(width, height) < 0:
            msg = f"parameters event_width, event_height = {width}, {height}: both 0 or both positive"
            raise SyncError(msg)
        if max(width, height) > _MAX_SENSOR_SIZE:
            msg = (
                f"parameters event_width, event_height = {width}, {height}: at most "
                f"{_MAX_SENSOR_SIZE} (EVT 3.0 has 11-bit addresses)"
            )
            raise SyncError(msg)


NODE_PARAMETERS = tuple(field.name for field in dataclasses.fields(NodeParams))
"""Keys of ``params/sync.yaml`` that belong to the node, not to the synchronizer."""


def _coerce(value: Any, kind: type) -> Any:
    if kind is bool or isinstance(value, bool):
        if not isinstance(value, bool):
            raise TypeError(value)
        return value
    if kind is int:
        if isinstance(value, float) and not value.is_integer():
            raise ValueError(value)
        return int(value)
    if kind is float:
        return float(value)
    if kind is str:
        if not isinstance(value, str):
            raise TypeError(value)
        return value
    raise TypeError(kind)


def load_params_file(path: Path | str, *, ignore: tuple[str, ...] = NODE_PARAMETERS) -> SyncParams:
    """Read the sync parameters from a ROS parameter file (``/**: ros__parameters:``) or a flat YAML.

    Args:
        path: the YAML file, e.g. ``params/sync.yaml``.
        ignore: keys in the file that belong to something else (by default the node's own keys).

    Raises:
        SyncError: the file is missing, not YAML, or holds an unknown or bad parameter.
    """
    path = Path(path)
    document = read_yaml_file(path, "the sync parameters", SyncError)
    if document is None:
        document = {}
    if not isinstance(document, dict):
        msg = f"{path}: expected a mapping of parameters"
        raise SyncError(msg)
    if len(document) == 1:
        (only,) = document.values()
        if isinstance(only, dict) and "ros__parameters" in only:
            document = only["ros__parameters"] or {}
    values = {key: value for key, value in document.items() if key not in ignore}
    params = SyncParams.from_mapping(values, source=str(path))
    if params.homography_file and not Path(params.homography_file).is_absolute():
        # Relative to the working directory first (how ROS resolves it), else to the file.
        candidate = Path(params.homography_file)
        if not candidate.exists() and (path.parent / candidate).exists():
            params = dataclasses.replace(params, homography_file=str(path.parent / candidate))
    return params


def field_descriptions(cls: type) -> dict[str, str]:
    """Each attribute's description from a Google-style class docstring (for ROS parameter descriptors)."""
    descriptions: dict[str, str] = {}
    lines = (cls.__doc__ or "").splitlines()
    try:
        start = next(i for i, line in enumerate(lines) if line.strip() == "Attributes:")
    except StopIteration:
        return descriptions
    current = ""
    for line in lines[start + 1 :]:
        stripped = line.strip()
        if not stripped:
            break
        name, colon, text = stripped.partition(": ")
        if colon and name.isidentifier() and len(line) - len(line.lstrip()) <= 8:
            current = name
            descriptions[current] = text
        elif current:
            descriptions[current] += " " + stripped
    return descriptions
