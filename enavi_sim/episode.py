"""One simulated episode written as the robot would record it: a rosbag2 folder plus two sidecars.

The folder (docs/CONTRACTS.md, "Episode folder")::

    <out>/<episode>/
        metadata.yaml, <episode>_0.mcap     # the rosbag2 (or <episode>_0.db3 with sqlite3)
        enavi_episode.yaml                  # metadata sidecar, as enavi-recorder writes it
        enavi_ground_truth.npz              # per published frame: where the person was, ...

Topics, types and QoS are the robot's (:data:`enavi_sim.messages.TOPICS`); every message's bag
time is its record time, a little after its header stamp, as a recorder would see it. Messages
are written in record-time order. Nothing depends on the wall clock or the temporary folder's
name, so the same episode and seed give byte-identical files. The folder is written under a
temporary name and renamed into place only when complete (``enavi_common.cli.atomic_output``).
"""

from __future__ import annotations

import dataclasses
import datetime
import heapq
import importlib.metadata
import io
import time
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import yaml
from rosbags.rosbag2 import StoragePlugin, Writer

from enavi_common.cli import atomic_output
from enavi_msgs_py import typestore
from enavi_sim import messages
from enavi_sim.config import EpisodeSpec, SimError, WorldConfig
from enavi_sim.stream import EventStream
from enavi_sim.world import FrameOutput, World

__all__ = [
    "GROUND_TRUTH_FILE",
    "METADATA_FILE",
    "STORAGES",
    "EpisodeResult",
    "write_episode",
    "write_npz",
]

METADATA_FILE = "enavi_episode.yaml"
GROUND_TRUTH_FILE = "enavi_ground_truth.npz"
STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
_STORAGE_SUFFIX = {"mcap": ".mcap", "sqlite3": ".db3"}
_FLUSH_MARGIN_NS = 20_000_000
"""Messages are held this long behind the simulation before being written in order."""


@dataclasses.dataclass(frozen=True)
class EpisodeResult:
    """What writing one episode produced.

    Attributes:
        name: the episode.
        path: its folder.
        duration_s: simulated time.
        wall_s: wall-clock time it took.
        cpu_s: process CPU time it took.
        frames: RGB frames published.
        dropped_frames: frames dropped on purpose.
        packets: EventPackets recorded.
        dropped_packets: packets dropped on purpose.
        events: CD events simulated.
        bytes: size of the bag's storage file.
    """

    name: str
    path: Path
    duration_s: float
    wall_s: float
    cpu_s: float
    frames: int
    dropped_frames: int
    packets: int
    dropped_packets: int
    events: int
    bytes: int


def write_npz(path: Path, arrays: dict[str, npt.NDArray[Any]]) -> None:
    """Write ``arrays`` as an uncompressed ``.npz`` with fixed zip timestamps (reproducible bytes)."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_STORED) as archive:
        for key, value in arrays.items():
            buffer = io.BytesIO()
            np.lib.format.write_array(buffer, np.asanyarray(value), allow_pickle=False)
            info = zipfile.ZipInfo(f"{key}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            archive.writestr(info, buffer.getvalue())


class _OrderedBag:
    """Writes messages in record-time order, holding them until nothing earlier can come."""

    def __init__(self, writer: Writer) -> None:
        store = typestore()
        self._writer = writer
        self._connections = {
            key: writer.add_connection(
                topic.name, topic.msgtype, typestore=store, offered_qos_profiles=[topic.qos]
            )
            for key, topic in messages.TOPICS.items()
        }
        self._heap: list[tuple[int, int, str, bytes]] = []
        self._order = 0
        self._last_ns = dict.fromkeys(messages.TOPICS, 0)
        self.counts = dict.fromkeys(messages.TOPICS, 0)

    def add(self, record_ns: int, key: str, data: bytes) -> None:
        # one publisher's messages reach the recorder in the order they were sent
        record_ns = max(record_ns, self._last_ns[key])
        self._last_ns[key] = record_ns
        heapq.heappush(self._heap, (record_ns, self._order, key, data))
        self._order += 1

    def flush(self, before_ns: int | None = None) -> None:
        while self._heap and (before_ns is None or self._heap[0][0] < before_ns):
            record_ns, _, key, data = heapq.heappop(self._heap)
            self._writer.write(self._connections[key], record_ns, data)
            self.counts[key] += 1


def _software() -> str:
    try:
        return f"enavi {importlib.metadata.version('enavi')}"
    except importlib.metadata.PackageNotFoundError:
        return "enavi (not installed)"


def write_episode(  # noqa: PLR0915 - the recording loop reads best in one piece
    config: WorldConfig,
    spec: EpisodeSpec,
    folder: Path,
    *,
    storage: str = "mcap",
    overwrite: bool = False,
    on_period: Callable[[float], None] | None = None,
) -> EpisodeResult:
    """Simulate ``spec`` and write it to ``folder`` (a new rosbag2 folder with its sidecars).

    Args:
        config: the world's knobs.
        spec: the episode.
        folder: the episode folder to create.
        storage: ``mcap`` (default) or ``sqlite3``.
        overwrite: replace an existing ``folder``.
        on_period: called with the simulated time after each trigger period (progress).

    Returns:
        Counts and timings.

    Raises:
        SimError: unknown storage.
        EnaviError: ``folder`` exists and ``overwrite`` is false.
    """
    if storage not in STORAGES:
        msg = f"unknown storage {storage!r} (storages: {', '.join(STORAGES)})"
        raise SimError(msg)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    with atomic_output(folder, overwrite=overwrite) as temporary:
        # rosbags names the storage file after the bag folder and records that name inside the
        # bag: write it as "<name>_0" (the rosbag2 recorder's file name), then move it up
        temporary.mkdir()
        bag_folder = temporary / f"{folder.name}_0"
        world = World(config, spec)
        stream = EventStream(
            world.clocks, world.rng_transport, dropped_packet_fraction=spec.faults.dropped_packet_fraction
        )
        rng = world.rng_transport
        clocks = world.clocks
        delay_s = config.clock.record_delay_s
        frames: list[FrameOutput] = []
        dropped_packet_seqs: list[int] = []
        events = 0
        rising_edges_us: list[int] = []
        with Writer(bag_folder, version=8, storage_plugin=STORAGES[storage]) as writer:
            bag = _OrderedBag(writer)

            def record_ns(t_s: float) -> int:
                return clocks.host_ns(t_s + float(rng.exponential(delay_s)))

            while not world.done:
                period = world.step_period()
                events += len(period.events)
                for packet in stream.push(period.start_s, period.events, period.triggers, final=world.done):
                    if packet.dropped:
                        dropped_packet_seqs.append(packet.seq)
                        continue
                    data = messages.event_packet(
                        clocks.host_ns(packet.stamp_s),
                        packet.seq,
                        config.event_width,
                        config.event_height,
                        packet.data,
                    )
                    bag.add(record_ns(packet.publish_s), "events", data)
                if period.frame is not None:
                    frame = period.frame
                    rising_edges_us.append(frame.exposure_start_sensor_us)
                    if not frame.dropped:
                        stamp_ns = clocks.host_ns(frame.stamp_s)
                        bag.add(record_ns(frame.stamp_s), "image", messages.image(stamp_ns, frame.image))
                        bag.add(
                            record_ns(frame.stamp_s),
                            "camera_info",
                            messages.camera_info(stamp_ns, world.rig.rgb),
                        )
                        frame.image = np.empty((0, 0, 3), np.uint8)  # keep the truth, not the pixels
                    frames.append(frame)
                for stamp_s, sample in period.odometry:
                    bag.add(record_ns(stamp_s), "odom", messages.odometry(clocks.host_ns(stamp_s), sample))
                for stamp_s, command in period.joy:
                    bag.add(record_ns(stamp_s), "joy", messages.joy(clocks.host_ns(stamp_s), command))
                    if any(command.buttons):  # teleop publishes only while the deadman is held
                        bag.add(
                            record_ns(stamp_s + 0.0005),
                            "commands",
                            messages.twist(command.v_mps, command.omega_rps),
                        )
                bag.flush(clocks.host_ns(period.start_s) - _FLUSH_MARGIN_NS)
                if on_period is not None:
                    on_period(world.time_s)
            bag.flush()
            counts = dict(bag.counts)
        for item in sorted(bag_folder.iterdir()):
            item.rename(temporary / item.name)
        bag_folder.rmdir()
        storage_file = temporary / f"{folder.name}_0{_STORAGE_SUFFIX[storage]}"
        published = [f for f in frames if not f.dropped]
        _write_ground_truth(temporary / GROUND_TRUTH_FILE, world, published, frames, rising_edges_us)
        metadata = _metadata(
            config=config,
            spec=spec,
            world=world,
            counts=counts,
            published=published,
            frames=frames,
            dropped_packet_seqs=dropped_packet_seqs,
            stream=stream,
            events=events,
            storage=storage,
        )
        (temporary / METADATA_FILE).write_text(
            yaml.safe_dump(metadata, sort_keys=False, width=110), encoding="utf-8"
        )
        size = storage_file.stat().st_size
    return EpisodeResult(
        name=spec.name,
        path=folder,
        duration_s=world.time_s,
        wall_s=time.perf_counter() - wall0,
        cpu_s=time.process_time() - cpu0,
        frames=len(published),
        dropped_frames=len(frames) - len(published),
        packets=counts["events"],
        dropped_packets=len(dropped_packet_seqs),
        events=events,
        bytes=size,
    )


def _write_ground_truth(
    path: Path,
    world: World,
    published: list[FrameOutput],
    frames: list[FrameOutput],
    rising_edges_us: list[int],
) -> None:
    clocks = world.clocks
    truths = [f.truth for f in published]
    arrays: dict[str, npt.NDArray[Any]] = {
        "frame_t_host_ns": np.array([clocks.host_ns(f.stamp_s) for f in published], np.int64),
        "exposure_t_sensor_us": np.array([f.exposure_start_sensor_us for f in published], np.int64),
        "frame_index": np.array([f.index for f in published], np.int64),
        "person_xy_m": np.array([t.person_xy_m for t in truths], np.float64).reshape(-1, 2),
        "person_distance_m": np.array([t.person_distance_m for t in truths], np.float64),
        "person_bearing_rad": np.array([t.person_bearing_rad for t in truths], np.float64),
        "person_visible": np.array([t.person_visible for t in truths], bool),
        "person_bbox_event_px": np.array([t.person_bbox_event_px for t in truths], np.float64).reshape(-1, 4),
        "robot_pose": np.array([t.robot_pose for t in truths], np.float64).reshape(-1, 3),
        "homography_rgb_to_event": world.rig.homography_rgb_to_event,
        "event_camera_matrix": world.rig.event.matrix,
        "rgb_camera_matrix": world.rig.rgb.matrix,
        "trigger_rising_t_sensor_us": np.array(rising_edges_us, np.int64),
        "dropped_frame_index": np.array([f.index for f in frames if f.dropped], np.int64),
    }
    if world.episode.calibration:
        arrays["board_lit"] = np.array([t.board_lit for t in truths], bool)
        arrays["board_corners_event_px"] = np.array([t.board_corners_event_px for t in truths], np.float64)
        arrays["board_corners_rgb_px"] = np.array([t.board_corners_rgb_px for t in truths], np.float64)
    write_npz(path, arrays)


def _metadata(
    *,
    config: WorldConfig,
    spec: EpisodeSpec,
    world: World,
    counts: dict[str, int],
    published: list[FrameOutput],
    frames: list[FrameOutput],
    dropped_packet_seqs: list[int],
    stream: EventStream,
    events: int,
    storage: str,
) -> dict[str, Any]:
    started = datetime.datetime.fromtimestamp(world.clocks.host_start_ns / 1e9, tz=datetime.timezone.utc)
    topics = {key: topic.name for key, topic in messages.TOPICS.items() if key != "camera_info"}
    topics["camera_info"] = messages.TOPICS["camera_info"].name
    return {
        "format": "enavi-episode-metadata",
        "format_version": 1,
        "episode": spec.name,
        "source": "enavi-sim",
        "map": spec.map,
        "path": spec.path,
        "subject": spec.subject,
        "lighting": spec.lighting,
        "operator": "" if spec.calibration else "expert-sim",
        "notes": "blinking checkerboard calibration episode" if spec.calibration else "",
        "calibration": spec.calibration,
        "started_utc": started.isoformat(timespec="seconds"),
        "duration_s": round(world.time_s, 6),
        "software": _software(),
        "status": "complete",
        "status_reason": "",
        "topics": {
            "events": topics["events"],
            "image": topics["image"],
            "camera_info": topics["camera_info"],
            "odom": topics["odom"],
            "commands": topics["commands"],
            "joy": topics["joy"],
        },
        "event_sensor": {"width": config.event_width, "height": config.event_height},
        "rgb_sensor": {"width": config.rgb_width, "height": config.rgb_height, "encoding": "rgb8"},
        "trigger_rate_hz": config.trigger_rate_hz,
        "parameters": {
            "storage": storage,
            "episode": {
                "seed": spec.seed,
                "index": spec.index,
                "duration_s": spec.duration_s,
                "start_fraction": spec.start_fraction,
                "faults": dataclasses.asdict(spec.faults),
            },
            "world": config.as_dict(),
            "clocks": world.clocks.as_dict(),
            "faults": {
                "trigger_line": spec.faults.trigger_line,
                "dropped_frame_indices": sorted(f.index for f in frames if f.dropped),
                "dropped_packet_seqs": dropped_packet_seqs,
            },
            "counts": {
                "messages": counts,
                "trigger_rising_edges": len(frames),
                "frames_published": len(published),
                "cd_events": events,
                "event_packets": stream.packets,
                "events_dropped_by_readout": world.event_sensor.dropped_total,
                "collisions": world.base.collisions,
            },
        },
    }
