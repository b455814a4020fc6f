"""Recorded episodes as the synchronizer's input: a rosbag2 folder, its sidecars, its messages.

An episode folder (``docs/CONTRACTS.md``, "Episode folder") holds the rosbag2 (MCAP or sqlite3,
read with ``rosbags``), the metadata sidecar ``enavi_episode.yaml`` and, for simulated episodes,
``enavi_ground_truth.npz``. A bag without a sidecar (e.g. a foreign recording) is read with the
topic names of the sync parameters and the folder name as its episode name.

:func:`synchronize_episode` plays an episode's messages in log-time order into a
:class:`~enavi_sync.core.synchronizer.Synchronizer`; it is the whole of offline synchronization, and
what the online node does with the same messages arriving live.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from rosbags.highlevel import AnyReader, AnyReaderError

from enavi_common.cli import read_yaml_file
from enavi_msgs_py import typestore
from enavi_sync.codec.event_packet import parse_event_packet
from enavi_sync.codec.pixel_map import sensor_size_problem
from enavi_sync.core.sync_params import SyncParams
from enavi_sync.core.synchronizer import (
    EventPacketIn,
    ImageData,
    SyncedFrame,
    Synchronizer,
)
from enavi_sync.errors import SyncError

__all__ = [
    "GROUND_TRUTH_FILE",
    "ROLES",
    "SIDECAR_FILE",
    "EpisodeSource",
    "GroundTruth",
    "event_packet_in",
    "feed_message",
    "find_episodes",
    "load_ground_truth",
    "open_source",
    "raw_messages",
    "synchronize_episode",
]

SIDECAR_FILE = "enavi_episode.yaml"
GROUND_TRUTH_FILE = "enavi_ground_truth.npz"
ROLES = ("events", "image", "odom", "commands")
"""The topics the synchronizer reads, by role (the sidecar's ``topics`` keys)."""

_TYPES = {
    "events": "event_camera_msgs/msg/EventPacket",
    "image": "sensor_msgs/msg/Image",
    "odom": "nav_msgs/msg/Odometry",
    "commands": "geometry_msgs/msg/Twist",
}
_REQUIRED = ("events", "image")


@dataclasses.dataclass(frozen=True)
class EpisodeSource:
    """One episode folder, checked and ready to read.

    Attributes:
        path: the bag folder.
        name: the episode's name (sidecar ``episode``, else the folder name).
        metadata: the sidecar's contents ({} without one).
        topics: topic by role for the roles the bag has.
        missing: roles whose topic the bag lacks (only optional ones; required ones fail).
        event_size: (width, height) from the sidecar, or None.
        ground_truth: the ground-truth sidecar, or None.
        calibration: whether this is a calibration episode.
    """

    path: Path
    name: str
    metadata: dict[str, Any]
    topics: dict[str, str]
    missing: tuple[str, ...]
    event_size: tuple[int, int] | None
    ground_truth: Path | None
    calibration: bool


def find_episodes(paths: Iterable[Path | str]) -> list[Path]:
    """Expand arguments into episode folders: a bag folder itself, or the bag folders below a folder.

    Raises:
        SyncError: an argument that does not exist or holds no bag.
    """
    found: list[Path] = []
    for argument in paths:
        path = Path(argument)
        if not path.exists():
            msg = f"{path}: no such file or folder"
            raise SyncError(msg)
        if (path / "metadata.yaml").is_file():
            found.append(path)
            continue
        below = sorted(p.parent for p in path.rglob("metadata.yaml") if not p.parent.name.startswith("."))
        if not below:
            msg = f"{path}: not a rosbag2 folder and holds none (no metadata.yaml)"
            raise SyncError(msg)
        found.extend(below)
    unique: dict[Path, None] = {}
    for path in found:
        unique.setdefault(path.resolve(), None)
    return list(unique)


def _read_sidecar(path: Path) -> dict[str, Any]:
    sidecar = path / SIDECAR_FILE
    if not sidecar.is_file():
        return {}
    document = read_yaml_file(sidecar, "the episode sidecar", SyncError)
    if not isinstance(document, dict) or document.get("format") != "enavi-episode-metadata":
        msg = f"{sidecar}: not an eNavi episode sidecar (format is not enavi-episode-metadata)"
        raise SyncError(msg)
    return document


def _open_reader(path: Path) -> Any:
    if not path.exists():
        msg = f"{path}: no such file or folder"
        raise SyncError(msg)
    if path.is_dir() and not (path / "metadata.yaml").is_file():
        msg = f"{path}: not a rosbag2 folder (no metadata.yaml)"
        raise SyncError(msg)
    try:
        reader = AnyReader([path], default_typestore=typestore())
        reader.open()
    except (AnyReaderError, OSError, ValueError, KeyError) as error:
        msg = f"{path}: unreadable bag ({str(error).splitlines()[0] if str(error) else type(error).__name__})"
        raise SyncError(msg) from error
    return reader


def open_source(path: Path | str, params: SyncParams, *, need_odometry: bool | None = None) -> EpisodeSource:
    """Check an episode folder: sidecar, status, topics and their types.

    Args:
        path: the episode (bag) folder.
        params: the sync parameters (topic names, where the sidecar gives none).
        need_odometry: whether a missing odometry topic is an error; default: except in
            calibration episodes.

    Raises:
        SyncError: unreadable bag or sidecar, a broken episode, a missing or mistyped topic, a
            sidecar event sensor size outside 1..2048.
    """
    path = Path(path)
    metadata = _read_sidecar(path)
    if metadata.get("status") == "broken":
        reason = metadata.get("status_reason") or "no reason given"
        msg = f"{path}: the recording is marked broken ({reason})"
        raise SyncError(msg)
    wanted = {
        "events": params.events_topic,
        "image": params.image_topic,
        "odom": params.odom_topic,
        "commands": params.commands_topic,
    }
    sidecar_topics = metadata.get("topics") or {}
    if isinstance(sidecar_topics, dict):
        for role in ROLES:
            if sidecar_topics.get(role):
                wanted[role] = str(sidecar_topics[role])
    reader = _open_reader(path)
    try:
        types = {connection.topic: connection.msgtype for connection in reader.connections}
    finally:
        reader.close()
    calibration = bool(metadata.get("calibration", False))
    if need_odometry is None:
        need_odometry = not calibration
    required = (*_REQUIRED, "odom") if need_odometry else _REQUIRED
    topics, missing = _resolve_topics(path, wanted, types, required)
    sensor = metadata.get("event_sensor") or {}
    event_size = None
    if isinstance(sensor, dict) and sensor.get("width") and sensor.get("height"):
        event_size = (sensor["width"], sensor["height"])
        problem = sensor_size_problem(event_size)
        if problem:
            msg = f"{path / SIDECAR_FILE}: event_sensor: {problem}"
            raise SyncError(msg)
    ground_truth = path / GROUND_TRUTH_FILE
    return EpisodeSource(
        path=path,
        name=str(metadata.get("episode") or path.name),
        metadata=metadata,
        topics=topics,
        missing=tuple(missing),
        event_size=event_size,
        ground_truth=ground_truth if ground_truth.is_file() else None,
        calibration=calibration,
    )


def _resolve_topics(
    path: Path, wanted: dict[str, str], types: dict[str, str], required: tuple[str, ...]
) -> tuple[dict[str, str], list[str]]:
    """Topic by role for the roles the bag has, and the optional roles it lacks."""
    topics: dict[str, str] = {}
    missing: list[str] = []
    for role in ROLES:
        topic = wanted[role]
        if topic not in types and role == "commands" and "/cmd_vel" in types:
            topic = "/cmd_vel"
        if topic not in types:
            if role in required:
                present = ", ".join(sorted(types)) or "none"
                msg = f"{path}: no {role} topic {topic} in the bag (topics: {present})"
                raise SyncError(msg)
            missing.append(role)
            continue
        if types[topic] != _TYPES[role]:
            msg = f"{path}: topic {topic} is {types[topic]}, expected {_TYPES[role]}"
            raise SyncError(msg)
        topics[role] = topic
    return topics, missing


def raw_messages(source: EpisodeSource) -> Iterator[tuple[str, int, bytes, str]]:
    """The episode's messages of the roles it has, in log-time order: (role, log ns, CDR bytes, type)."""
    roles = {topic: role for role, topic in source.topics.items()}
    reader = _open_reader(source.path)
    try:
        connections = [c for c in reader.connections if c.topic in roles]
        try:
            for connection, log_ns, raw in reader.messages(connections=connections):
                yield roles[connection.topic], int(log_ns), raw, connection.msgtype
        except Exception as error:  # rosbags raises many types on a damaged file
            if isinstance(error, SyncError):
                raise
            msg = f"{source.path}: bag unreadable part-way ({type(error).__name__}: {error})"
            raise SyncError(msg) from error
    finally:
        reader.close()


def _stamp_ns(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def feed_message(sync: Synchronizer, role: str, log_ns: int, raw: bytes, msgtype: str) -> list[SyncedFrame]:
    """Deserialize one CDR message of a role and feed it to ``sync``; return frames completed.

    Raises:
        SyncError: a message that cannot be decoded (event packets follow ``corrupt_packets``).
    """
    if role == "events":
        packet = event_packet_in(sync, raw)
        return [] if packet is None else sync.add_event_packets([packet])
    try:
        message: Any = typestore().deserialize_cdr(raw, msgtype)
    except Exception as error:  # a damaged message can fail in many ways inside rosbags
        msg = f"a {role} message at log time {log_ns} ns cannot be deserialized ({type(error).__name__})"
        raise SyncError(msg) from error
    if role == "image":
        image = ImageData(
            message.data,
            int(message.width),
            int(message.height),
            str(message.encoding),
            int(message.step),
            bool(message.is_bigendian),
        )
        return sync.add_image(_stamp_ns(message.header), image)
    if role == "odom":
        twist = message.twist.twist
        return sync.add_odometry(_stamp_ns(message.header), float(twist.linear.x), float(twist.angular.z))
    return sync.add_command(log_ns, float(message.linear.x), float(message.angular.z))


def event_packet_in(sync: Synchronizer, raw: bytes | memoryview) -> EventPacketIn | None:
    """Read a serialized EventPacket for ``sync``; None (counted, or raised by policy) if corrupt."""
    try:
        view = parse_event_packet(raw)
    except SyncError as error:
        sync.corrupt_packet(str(error))
        return None
    return EventPacketIn(view.events, view.stamp_ns, view.seq, view.encoding, (view.width, view.height))


_EVENT_BATCH = 64


def synchronize_episode(
    source: EpisodeSource,
    sync: Synchronizer,
    on_frame: Callable[[SyncedFrame], None],
    *,
    on_message: Callable[[int], None] | None = None,
) -> None:
    """Play every message of ``source`` into ``sync`` in log order; call ``on_frame`` per frame.

    Consecutive event packets are fed together (:meth:`Synchronizer.add_event_packets`), which
    changes nothing in the result and saves most of the per-packet cost.
    """
    batch: list[EventPacketIn] = []

    def flush() -> None:
        if batch:
            for frame in sync.add_event_packets(batch):
                on_frame(frame)
            if on_message is not None:
                on_message(len(batch))
            batch.clear()

    for role, log_ns, raw, msgtype in raw_messages(source):
        if role == "events":
            try:
                view = parse_event_packet(raw)
            except SyncError as error:
                flush()
                sync.corrupt_packet(str(error))
                continue
            batch.append(
                EventPacketIn(view.events, view.stamp_ns, view.seq, view.encoding, (view.width, view.height))
            )
            if len(batch) >= _EVENT_BATCH:
                flush()
            continue
        flush()
        for frame in feed_message(sync, role, log_ns, raw, msgtype):
            on_frame(frame)
        if on_message is not None:
            on_message(1)
    flush()
    for frame in sync.finish():
        on_frame(frame)


@dataclasses.dataclass(frozen=True)
class GroundTruth:
    """The ground-truth sidecar's rows (see docs/CONTRACTS.md), by frame host stamp."""

    frame_t_host_ns: npt.NDArray[np.int64]
    person_xy_m: npt.NDArray[np.float64]
    person_visible: npt.NDArray[np.bool_]
    person_bbox_event_px: npt.NDArray[np.float64]
    person_distance_m: npt.NDArray[np.float64]
    person_bearing_rad: npt.NDArray[np.float64]
    homography_rgb_to_event: npt.NDArray[np.float64] | None

    def row_of(self, t_host_ns: int) -> int:
        """Index of the row for a frame stamp, or -1 when the sidecar has none."""
        index = int(np.searchsorted(self.frame_t_host_ns, t_host_ns))
        if index < self.frame_t_host_ns.size and self.frame_t_host_ns[index] == t_host_ns:
            return index
        return -1


def load_ground_truth(path: Path) -> GroundTruth:
    """Read ``enavi_ground_truth.npz``; :class:`SyncError` if it lacks the keys the sync maps."""
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {key: data[key] for key in data.files}
    except (OSError, ValueError) as error:
        msg = f"{path}: unreadable ground truth ({error})"
        raise SyncError(msg) from error
    needed = ("frame_t_host_ns", "person_xy_m", "person_visible", "person_bbox_event_px")
    absent = [key for key in needed if key not in arrays]
    if absent:
        msg = f"{path}: ground truth lacks {', '.join(absent)}"
        raise SyncError(msg)
    stamps = np.asarray(arrays["frame_t_host_ns"], dtype=np.int64)
    order = np.argsort(stamps, kind="stable")
    rows = stamps.size
    nan = np.full(rows, np.nan)

    def column(key: str, fallback: npt.NDArray[Any]) -> npt.NDArray[Any]:
        return np.asarray(arrays.get(key, fallback))[order]

    return GroundTruth(
        frame_t_host_ns=stamps[order],
        person_xy_m=column("person_xy_m", np.zeros((rows, 2))).astype(np.float64),
        person_visible=column("person_visible", np.zeros(rows, bool)).astype(bool),
        person_bbox_event_px=column("person_bbox_event_px", np.zeros((rows, 4))).astype(np.float64),
        person_distance_m=column("person_distance_m", nan).astype(np.float64),
        person_bearing_rad=column("person_bearing_rad", nan).astype(np.float64),
        homography_rgb_to_event=(
            np.asarray(arrays["homography_rgb_to_event"], dtype=np.float64)
            if "homography_rgb_to_event" in arrays
            else None
        ),
    )
