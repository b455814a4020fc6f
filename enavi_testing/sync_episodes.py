"""Synthetic episodes with a known answer, for the synchronizer's tests and ``enavi-bench sync``.

:func:`write_episode` writes an episode folder exactly as the robot's recorder lays it out (a
rosbag2 with ``/event_camera/events``, ``/image_raw``, ``/odom``, ``/commands/velocity`` and the
``enavi_episode.yaml`` sidecar) from a seeded random world that is simple on purpose: uniformly
random CD events at a set rate, a 30 Hz 50 %-duty trigger in the EVT3 stream, RGB frames stamped
a latency after their rising edge, odometry at 50 Hz and commands at 20 Hz following smooth
velocity profiles. The sensor clock runs at an offset and a drift from the host clock, packet
stamps lag by a jittered transfer delay. Faults can be switched on: frames, trigger edges or
packets dropped, no trigger at all, a corrupt packet. The returned :class:`EpisodeTruth` holds
what a correct synchronizer must find.

Unlike ``enavi-sim`` (a rendered world whose events mean something), nothing here looks like a
scene; it is for checking windows, clocks and labels exactly and for timing at any resolution.
"""

from __future__ import annotations

import dataclasses
import datetime
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import yaml
from rosbags.rosbag2 import StoragePlugin, Writer

from enavi_msgs_py import typestore
from enavi_sync.codec.evt3 import CD_DTYPE, TRIGGER_DTYPE
from enavi_testing.evt3_streams import driver_packets

__all__ = ["EpisodeSpec", "EpisodeTruth", "odometry_twist", "packet_stream", "write_episode"]

HOST0_NS = 1_765_000_000_000_000_000
"""Host time of sensor time ``t0_us`` (a date in December 2025)."""


def odometry_twist(t_s: npt.ArrayLike) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """The executed twist at host seconds ``t_s`` since the episode start: (v m/s, omega rad/s)."""
    t = np.asarray(t_s, dtype=np.float64)
    return 0.3 + 0.2 * np.sin(2 * np.pi * t / 5.0), 0.5 * np.sin(2 * np.pi * t / 3.0)


@dataclasses.dataclass(frozen=True)
class EpisodeSpec:
    """What to generate.

    Attributes:
        name: episode (folder) name.
        duration_s: length of the event stream, seconds.
        event_size: (width, height) of the event sensor.
        rgb_size: (width, height) of the RGB frames.
        rgb_encoding: ``rgb8``, ``bgr8``, ``mono8`` or ``bayer_rggb8``.
        event_rate_hz: mean CD event rate.
        trigger_rate_hz: camera trigger rate (rising edges).
        t0_us: sensor time at the stream's start.
        drift_ppm: host clock gain over the sensor clock.
        packet_us: sensor time per EventPacket.
        packet_delay_us: least delay of a packet stamp behind its first event.
        frame_latency_us: rising edge to RGB host stamp.
        frame_jitter_us: uniform +- jitter of the RGB stamps.
        odom_rate_hz: odometry rate.
        cmd_rate_hz: command rate (0: no commands topic).
        odom_topic: write the odometry topic.
        first_frame: index of the first edge with a frame (edges before it come before the camera).
        drop_frames: edge indices whose frame is not published.
        drop_edges: rising-edge indices missing from the event stream.
        drop_packets: packet indices not published (their ``seq`` is skipped).
        corrupt_packet: index of a packet published with a wrong ``encoding``, or -1.
        impossible_size_packets: indices of packets whose header gives the sensor size
            4294967295x4294967295 (their events are the stream's).
        no_trigger: write no trigger edges at all.
        time_jump_packet: from this packet on, sensor time is ``time_jump_us`` earlier (-1: never).
        time_jump_us: how far sensor time jumps back.
        ground_truth: also write ``enavi_ground_truth.npz`` (a made-up person track).
        metadata: sidecar keys to override (map, path, lighting, ...).
        seed: random seed.
    """

    name: str = "synthetic-P1-S1-normal-000"
    duration_s: float = 2.0
    event_size: tuple[int, int] = (64, 48)
    rgb_size: tuple[int, int] = (80, 64)
    rgb_encoding: str = "rgb8"
    event_rate_hz: float = 200_000.0
    trigger_rate_hz: float = 30.0
    t0_us: int = 5_000_000
    drift_ppm: float = 30.0
    packet_us: int = 1_000
    packet_delay_us: int = 300
    frame_latency_us: int = 21_000
    frame_jitter_us: int = 1_000
    odom_rate_hz: float = 50.0
    cmd_rate_hz: float = 20.0
    odom_topic: bool = True
    first_frame: int = 1
    drop_frames: frozenset[int] = frozenset()
    drop_edges: frozenset[int] = frozenset()
    drop_packets: frozenset[int] = frozenset()
    corrupt_packet: int = -1
    impossible_size_packets: frozenset[int] = frozenset()
    no_trigger: bool = False
    time_jump_packet: int = -1
    time_jump_us: int = 2_000_000
    ground_truth: bool = False
    metadata: dict[str, Any] = dataclasses.field(default_factory=dict)
    seed: int = 0

    def host_ns(self, t_us: npt.ArrayLike) -> npt.NDArray[np.int64]:
        """True host time of sensor times."""
        rel = np.asarray(t_us, dtype=np.float64) - self.t0_us
        return HOST0_NS + np.round(rel * 1000.0 * (1.0 + self.drift_ppm * 1e-6)).astype(np.int64)

    def rising_edges_us(self) -> npt.NDArray[np.int64]:
        """Every rising edge the trigger produced (before any is dropped)."""
        period = 1e6 / self.trigger_rate_hz
        count = int((self.duration_s * 1e6 - 20_000) // period)
        return self.t0_us + 10_000 + np.round(np.arange(count) * period).astype(np.int64)


@dataclasses.dataclass
class EpisodeTruth:
    """What was written.

    Attributes:
        path: the episode folder.
        edges_us: rising edges in the stream (after drops).
        frame_edges_us: for each published frame, the rising edge of its exposure.
        frame_t_host_ns: each published frame's host stamp.
        frames: RGB frames as written (rgb8, before encoding).
        odom_t_host_ns: odometry stamps; ``odom`` their (v, omega).
        cmd_t_host_ns: command log times; ``cmd`` their (v, omega).
        events: every CD event written (in published packets).
        events_in_dropped_packets: CD events lost with dropped packets.
        packets: packets published.
    """

    path: Path
    edges_us: npt.NDArray[np.int64]
    frame_edges_us: npt.NDArray[np.int64]
    frame_t_host_ns: npt.NDArray[np.int64]
    frames: list[npt.NDArray[np.uint8]]
    odom_t_host_ns: npt.NDArray[np.int64]
    odom: npt.NDArray[np.float64]
    cmd_t_host_ns: npt.NDArray[np.int64]
    cmd: npt.NDArray[np.float64]
    events: npt.NDArray[np.void]
    events_in_dropped_packets: int
    packets: int


def _triggers(spec: EpisodeSpec) -> npt.NDArray[np.void]:
    if spec.no_trigger:
        return np.zeros(0, TRIGGER_DTYPE)
    rising = spec.rising_edges_us()
    keep = np.array([i not in spec.drop_edges for i in range(rising.size)], dtype=bool)
    period = 1e6 / spec.trigger_rate_hz
    edges = np.zeros(2 * rising.size, TRIGGER_DTYPE)
    edges["t"][0::2] = rising
    edges["value"][0::2] = 1
    edges["t"][1::2] = rising + round(period / 2)
    kept: npt.NDArray[np.void] = edges[np.repeat(keep, 2)]
    return kept


def packet_stream(
    spec: EpisodeSpec, rng: np.random.Generator
) -> Iterator[tuple[int, int, bytes, npt.NDArray[np.void]]]:
    """Yield (packet index, nominal start µs, EVT3 bytes, CD events) per ``packet_us`` of the stream.

    Events are uniformly random in each packet's period. The nominal start is the packet's place
    on the sensor clock before any ``time_jump``: what its host stamp follows. At the jump the
    camera restarts: a new stream, as from a new encoder, ``time_jump_us`` earlier.
    """
    width, height = spec.event_size
    packets = int(spec.duration_s * 1e6 // spec.packet_us)
    per_packet = spec.event_rate_hz * spec.packet_us / 1e6

    def uniform_events(rng: np.random.Generator, t0_us: int, t1_us: int) -> npt.NDArray[np.void]:
        count = int(rng.poisson(per_packet))
        cd = np.zeros(count, CD_DTYPE)
        cd["t"] = np.sort(rng.integers(t0_us, t1_us, count))
        cd["x"] = rng.integers(0, width, count)
        cd["y"] = rng.integers(0, height, count)
        cd["p"] = rng.integers(0, 2, count)
        return cd

    jump = spec.time_jump_packet if 0 <= spec.time_jump_packet < packets else packets
    segments = [(0, jump, 0), (jump, packets, spec.time_jump_us)]
    for first, end, back_us in segments:
        for packet in driver_packets(
            uniform_events,
            _triggers(spec),
            start_us=spec.t0_us + first * spec.packet_us - back_us,
            count=end - first,
            rng=rng,
            period_us=spec.packet_us,
            first_index=first,
        ):
            yield packet.index, spec.t0_us + packet.index * spec.packet_us, packet.data, packet.cd


def _frame_image(spec: EpisodeSpec, index: int) -> npt.NDArray[np.uint8]:
    width, height = spec.rgb_size
    ys, xs = np.mgrid[0:height, 0:width]
    image = np.stack(
        [
            (xs * 255 // max(width - 1, 1)),
            (ys * 255 // max(height - 1, 1)),
            np.full_like(xs, (index * 7) % 256),
        ],
        axis=2,
    ).astype(np.uint8)
    side = max(2, min(width, height) // 6)
    x0 = (index * 3) % max(1, width - side)
    image[side : 2 * side, x0 : x0 + side] = 255
    return image


def _encode_image(rgb: npt.NDArray[np.uint8], encoding: str) -> bytes:
    if encoding == "rgb8":
        return rgb.tobytes()
    if encoding == "bgr8":
        return np.ascontiguousarray(rgb[:, :, ::-1]).tobytes()
    if encoding == "mono8":
        return np.ascontiguousarray(rgb[:, :, 1]).tobytes()
    if encoding == "bayer_rggb8":
        raw = np.empty(rgb.shape[:2], np.uint8)
        raw[0::2, 0::2] = rgb[0::2, 0::2, 0]
        raw[0::2, 1::2] = rgb[0::2, 1::2, 1]
        raw[1::2, 0::2] = rgb[1::2, 0::2, 1]
        raw[1::2, 1::2] = rgb[1::2, 1::2, 2]
        return raw.tobytes()
    msg = f"synthetic episodes write rgb8, bgr8, mono8 or bayer_rggb8, not {encoding}"
    raise ValueError(msg)


def _sidecar(spec: EpisodeSpec) -> dict[str, Any]:
    document: dict[str, Any] = {
        "format": "enavi-episode-metadata",
        "format_version": 1,
        "episode": spec.name,
        "source": "enavi-sim",
        "map": "synthetic",
        "path": "P1",
        "subject": "S1",
        "lighting": "normal",
        "operator": "synthetic",
        "notes": "enavi_testing.sync_episodes",
        "calibration": False,
        "started_utc": datetime.datetime.fromtimestamp(HOST0_NS / 1e9, datetime.UTC).isoformat(),
        "duration_s": spec.duration_s,
        "software": "enavi synthetic",
        "status": "complete",
        "status_reason": "",
        "topics": {
            "events": "/event_camera/events",
            "image": "/image_raw",
            "camera_info": "/camera_info",
            "odom": "/odom",
            "commands": "/commands/velocity",
            "joy": "/joy",
        },
        "event_sensor": {"width": spec.event_size[0], "height": spec.event_size[1]},
        "rgb_sensor": {"width": spec.rgb_size[0], "height": spec.rgb_size[1], "encoding": spec.rgb_encoding},
        "trigger_rate_hz": spec.trigger_rate_hz,
        "parameters": {},
    }
    document.update(spec.metadata)
    return document


class _Messages:
    """Builds the episode's messages (log ns, topic, message) with the rosbags typestore."""

    def __init__(self, spec: EpisodeSpec) -> None:
        self.spec = spec
        self.types = typestore().types
        self.items: list[tuple[int, str, Any]] = []

    def header(self, t_ns: int, frame_id: str) -> Any:
        stamp = self.types["builtin_interfaces/msg/Time"](
            sec=int(t_ns // 1_000_000_000), nanosec=int(t_ns % 1_000_000_000)
        )
        return self.types["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)

    def twist(self, linear_mps: float, angular_rps: float) -> Any:
        vector3 = self.types["geometry_msgs/msg/Vector3"]
        return self.types["geometry_msgs/msg/Twist"](
            linear=vector3(x=float(linear_mps), y=0.0, z=0.0),
            angular=vector3(x=0.0, y=0.0, z=float(angular_rps)),
        )

    def packets(
        self, rng: np.random.Generator, source: Iterable[tuple[int, int, bytes, npt.NDArray[np.void]]] | None
    ) -> tuple[list[npt.NDArray[np.void]], int, int]:
        spec, kind = self.spec, self.types["event_camera_msgs/msg/EventPacket"]
        events: list[npt.NDArray[np.void]] = []
        lost = published = 0
        for index, start, data, cd in packet_stream(spec, rng) if source is None else source:
            if index in spec.drop_packets:
                lost += cd.size
                continue
            t_ns = int(spec.host_ns(start)) + (spec.packet_delay_us + int(rng.exponential(100.0))) * 1000
            impossible = index in spec.impossible_size_packets
            packet = kind(
                header=self.header(t_ns, "event_camera"),
                height=2**32 - 1 if impossible else spec.event_size[1],
                width=2**32 - 1 if impossible else spec.event_size[0],
                seq=index + 1,
                time_base=0,
                encoding="mono" if index == spec.corrupt_packet else "evt3",
                is_bigendian=False,
                events=np.frombuffer(data, np.uint8),
            )
            self.items.append((t_ns, "/event_camera/events", packet))
            events.append(cd)
            published += 1
        return events, lost, published

    def images(self, frame_ids: list[int], stamps_ns: npt.NDArray[np.int64]) -> list[npt.NDArray[np.uint8]]:
        spec = self.spec
        channels = 1 if spec.rgb_encoding in ("mono8", "bayer_rggb8") else 3
        frames = []
        for i in frame_ids:
            rgb = _frame_image(spec, i)
            frames.append(rgb)
            image = self.types["sensor_msgs/msg/Image"](
                header=self.header(int(stamps_ns[i]), "camera"),
                height=spec.rgb_size[1],
                width=spec.rgb_size[0],
                encoding=spec.rgb_encoding,
                is_bigendian=0,
                step=spec.rgb_size[0] * channels,
                data=np.frombuffer(_encode_image(rgb, spec.rgb_encoding), np.uint8),
            )
            self.items.append((int(stamps_ns[i]), "/image_raw", image))
        return frames

    def odometry(self, end_ns: int) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]]:
        spec, types = self.spec, self.types
        stamps = np.arange(HOST0_NS + 7_000_000, end_ns, round(1e9 / spec.odom_rate_hz), dtype=np.int64)
        v, w = odometry_twist((stamps - HOST0_NS) / 1e9)
        pose = types["geometry_msgs/msg/PoseWithCovariance"](
            pose=types["geometry_msgs/msg/Pose"](
                position=types["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
                orientation=types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            ),
            covariance=np.zeros(36),
        )
        if spec.odom_topic:
            for t_ns, lin, ang in zip(stamps, v, w, strict=True):
                odom = types["nav_msgs/msg/Odometry"](
                    header=self.header(int(t_ns), "odom"),
                    child_frame_id="base_footprint",
                    pose=pose,
                    twist=types["geometry_msgs/msg/TwistWithCovariance"](
                        twist=self.twist(lin, ang), covariance=np.zeros(36)
                    ),
                )
                self.items.append((int(t_ns) + 1_000_000, "/odom", odom))  # logged 1 ms after its stamp
        return stamps, np.stack([v, w], axis=1)

    def commands(self, end_ns: int) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]]:
        spec = self.spec
        if spec.cmd_rate_hz <= 0:
            return np.zeros(0, np.int64), np.zeros((0, 2))
        stamps = np.arange(HOST0_NS + 3_000_000, end_ns, round(1e9 / spec.cmd_rate_hz), dtype=np.int64)
        v, w = odometry_twist((stamps - HOST0_NS) / 1e9 + 0.1)  # the base follows 0.1 s behind
        for t_ns, lin, ang in zip(stamps, v, w, strict=True):
            self.items.append((int(t_ns), "/commands/velocity", self.twist(lin, ang)))
        return stamps, np.stack([v, w], axis=1)

    def write(self, path: Path) -> None:
        topic_types = {
            "/event_camera/events": "event_camera_msgs/msg/EventPacket",
            "/image_raw": "sensor_msgs/msg/Image",
            "/odom": "nav_msgs/msg/Odometry",
            "/commands/velocity": "geometry_msgs/msg/Twist",
        }
        if self.spec.cmd_rate_hz <= 0:
            del topic_types["/commands/velocity"]
        if not self.spec.odom_topic:
            del topic_types["/odom"]
        store = typestore()
        self.items.sort(key=lambda item: item[0])
        with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
            connections = {
                topic: writer.add_connection(topic, kind, typestore=store)
                for topic, kind in topic_types.items()
            }
            for t_ns, topic, message in self.items:
                writer.write(connections[topic], t_ns, store.serialize_cdr(message, topic_types[topic]))


def write_episode(
    root: Path | str,
    spec: EpisodeSpec,
    *,
    packets: Iterable[tuple[int, int, bytes, npt.NDArray[np.void]]] | None = None,
) -> EpisodeTruth:
    """Write ``root/spec.name`` (rosbag2, MCAP, plus sidecar) and return its truth.

    Args:
        root: folder to write the episode folder into.
        spec: what to generate.
        packets: the event packets to write instead of :func:`packet_stream`'s, as (index,
            nominal start µs, EVT3 bytes, CD events); their trigger edges must be the spec's.
    """
    rng = np.random.default_rng(spec.seed)
    path = Path(root) / spec.name
    edges = spec.rising_edges_us()
    kept_edges = np.array([t for i, t in enumerate(edges) if i not in spec.drop_edges], np.int64)
    frame_ids = [i for i in range(spec.first_frame, edges.size) if i not in spec.drop_frames]
    jitter = rng.integers(-spec.frame_jitter_us, spec.frame_jitter_us + 1, edges.size) * 1000
    frame_stamps = spec.host_ns(edges) + spec.frame_latency_us * 1000 + jitter
    messages = _Messages(spec)
    events, lost, published = messages.packets(rng, packets)
    frames = messages.images(frame_ids, frame_stamps)
    end_ns = int(spec.host_ns(spec.t0_us + spec.duration_s * 1e6))
    odom_stamps, odom = messages.odometry(end_ns)
    cmd_stamps, cmd = messages.commands(end_ns)
    messages.write(path)
    if spec.ground_truth:
        _write_ground_truth(path, spec, edges[frame_ids], frame_stamps[frame_ids])
    (path / "enavi_episode.yaml").write_text(
        yaml.safe_dump(_sidecar(spec), sort_keys=False), encoding="utf-8"
    )
    return EpisodeTruth(
        path=path,
        edges_us=kept_edges if not spec.no_trigger else np.zeros(0, np.int64),
        frame_edges_us=edges[frame_ids],
        frame_t_host_ns=frame_stamps[frame_ids],
        frames=frames,
        odom_t_host_ns=odom_stamps,
        odom=odom,
        cmd_t_host_ns=cmd_stamps,
        cmd=cmd,
        events=np.concatenate(events) if events else np.zeros(0, CD_DTYPE),
        events_in_dropped_packets=lost,
        packets=published,
    )


def _write_ground_truth(
    path: Path, spec: EpisodeSpec, exposure_us: npt.NDArray[np.int64], stamps_ns: npt.NDArray[np.int64]
) -> None:
    """A person walking ahead, visible in 4 of 5 frames, boxed in event-sensor pixels."""
    rows = exposure_us.size
    t = (exposure_us - spec.t0_us) / 1e6
    xy = np.stack([2.0 + 0.5 * np.sin(t), 0.3 * np.cos(t)], axis=1)
    visible = np.arange(rows) % 5 != 0
    width, height = spec.event_size
    centre = width / 2 + xy[:, 1] * width / 2
    half = width / (4 * xy[:, 0])
    bbox = np.stack([centre - half, 0.2 * height + 0 * t, centre + half, 0.9 * height + 0 * t], axis=1)
    bbox[~visible] = np.nan
    np.savez(
        path / "enavi_ground_truth.npz",
        frame_t_host_ns=stamps_ns.astype(np.int64),
        exposure_t_sensor_us=exposure_us.astype(np.int64),
        person_xy_m=xy,
        person_distance_m=np.hypot(xy[:, 0], xy[:, 1]),
        person_bearing_rad=np.arctan2(xy[:, 1], xy[:, 0]),
        person_visible=visible,
        person_bbox_event_px=bbox,
        robot_pose=np.zeros((rows, 3)),
        homography_rgb_to_event=np.eye(3),
    )
