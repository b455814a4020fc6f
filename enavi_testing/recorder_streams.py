"""Robot-like input streams for testing and benchmarking the recorder, made with the EVT3 encoder.

What the robot's drivers publish, in miniature or at full size: EVT3 ``EventPacket`` s of about
``packet_period_us`` of sensor time each (1 ms by default, four times the rate of
metavision_driver's ~4 ms EVK4 packets: the harder case), cut at arbitrary words, numbered by
``seq``, whose stream carries the 30 Hz trigger's edges (50 % duty), an RGB ``Image`` plus
``CameraInfo`` per rising edge (stamped ``frame_latency_ms`` after it, optionally with frames
dropped), ``Odometry`` at 50 Hz, ``Twist`` commands and ``Joy`` at 20 Hz. Host time = ``t0_host_ns``
+ sensor time (no drift).

CD events come in short row runs (1..6 neighbouring pixels at one time), which the encoder
writes as vector words the way the EVK4 does; the byte rate is then about 2.5 bytes per event,
close to the ~2.8 of real recordings at high rates.

It builds rclpy message objects, so it needs the ROS interface packages (not a running ROS).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import numpy.typing as npt
from event_camera_msgs.msg import EventPacket
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from sensor_msgs.msg import CameraInfo, Image, Joy

from enavi_recorder.triggers import trigger_edges_us
from enavi_testing.evt3_streams import driver_packets, synthetic_cd_events

__all__ = ["EventPacketData", "StreamSpec", "event_packets", "synthetic_messages"]

_NS_PER_US = 1000


@dataclasses.dataclass(frozen=True)
class StreamSpec:
    """What :func:`synthetic_messages` produces.

    Attributes:
        duration_s: sensor time covered.
        packet_period_us: sensor time per EventPacket (metavision_driver: about 4000 on the
            EVK4, whatever its ``event_message_time_threshold``).
        events_per_s: CD event rate.
        event_width: event sensor width, pixels.
        event_height: event sensor height, pixels.
        trigger_rate_hz: camera trigger rate; 0: no trigger edges in the stream (driver not
            in ``trigger_in_mode: external``), frames then come free-running at 30 Hz.
        image_width: RGB width, pixels.
        image_height: RGB height, pixels.
        odom_rate_hz: odometry rate.
        control_rate_hz: rate of commands and joystick messages.
        frame_latency_ms: RGB frame stamp after its rising edge (host clock).
        dropped_frames: indices of frames that are never published.
        t0_host_ns: host time of sensor time 0.
        seed: random seed (same seed, same bytes).
    """

    duration_s: float = 2.0
    packet_period_us: int = 1000
    events_per_s: float = 200_000.0
    event_width: int = 640
    event_height: int = 360
    trigger_rate_hz: float = 30.0
    image_width: int = 64
    image_height: int = 48
    odom_rate_hz: float = 50.0
    control_rate_hz: float = 20.0
    frame_latency_ms: float = 20.0
    dropped_frames: tuple[int, ...] = ()
    t0_host_ns: int = 1_790_000_000_000_000_000
    seed: int = 0


@dataclasses.dataclass(frozen=True)
class EventPacketData:
    """One EventPacket's contents.

    Attributes:
        seq: packet counter.
        stamp_ns: host time of the packet's start.
        events: the EVT3 bytes.
    """

    seq: int
    stamp_ns: int
    events: bytes


def event_packets(spec: StreamSpec) -> list[EventPacketData]:
    """The stream's EventPackets: ~``packet_period_us`` each, boundaries moved by 0..7 words."""
    rng = np.random.default_rng(spec.seed)
    duration_us = int(spec.duration_s * 1e6)
    per_packet = spec.events_per_s * spec.packet_period_us / 1e6

    def events(rng: np.random.Generator, t0_us: int, t1_us: int) -> npt.NDArray[np.void]:
        return synthetic_cd_events(
            rng,
            t0_us=t0_us,
            t1_us=min(t1_us, duration_us),
            count=int(rng.poisson(per_packet)),
            width=spec.event_width,
            height=spec.event_height,
        )

    packets = driver_packets(
        events,
        trigger_edges_us(0, duration_us, spec.trigger_rate_hz),
        start_us=0,
        count=-(-duration_us // spec.packet_period_us),
        rng=rng,
        period_us=spec.packet_period_us,
        boundary_jitter_words=7,
    )
    return [
        EventPacketData(
            seq=packet.index,
            stamp_ns=spec.t0_host_ns + packet.t_start_us * _NS_PER_US,
            events=packet.data,
        )
        for packet in packets
    ]


def _stamp(message: Any, t_ns: int, frame_id: str) -> None:
    message.header.stamp.sec, message.header.stamp.nanosec = divmod(int(t_ns), 1_000_000_000)
    message.header.frame_id = frame_id


def synthetic_messages(spec: StreamSpec) -> list[tuple[int, str, Any]]:
    """Every message of the synthetic streams, in host-time order.

    Returns:
        ``(t_host_ns, role, message)`` with role in ``events``, ``image``, ``camera_info``,
        ``odom``, ``commands``, ``joy``; messages are rclpy message objects.
    """
    rng = np.random.default_rng(spec.seed + 1)
    messages = _event_messages(spec) + _camera_messages(spec, rng) + _robot_messages(spec, rng)
    messages.sort(key=lambda item: item[0])
    return messages


def _event_messages(spec: StreamSpec) -> list[tuple[int, str, Any]]:
    messages: list[tuple[int, str, Any]] = []
    for packet in event_packets(spec):
        message = EventPacket()
        _stamp(message, packet.stamp_ns, "event_camera")
        message.width, message.height = spec.event_width, spec.event_height
        message.seq = packet.seq
        message.time_base = 0
        message.encoding = "evt3"
        message.is_bigendian = False
        message.events = packet.events
        messages.append((packet.stamp_ns, "events", message))
    return messages


def _camera_messages(spec: StreamSpec, rng: np.random.Generator) -> list[tuple[int, str, Any]]:
    messages: list[tuple[int, str, Any]] = []
    duration_us = int(spec.duration_s * 1e6)
    frame_rate_hz = spec.trigger_rate_hz or 30.0
    exposures_us = np.arange(0.0, duration_us, 1e6 / frame_rate_hz).round().astype(np.int64)
    dropped = set(spec.dropped_frames)
    for index, exposure_us in enumerate(exposures_us.tolist()):
        if index in dropped:
            continue
        stamp_ns = spec.t0_host_ns + exposure_us * _NS_PER_US + int(spec.frame_latency_ms * 1e6)
        image = Image()
        _stamp(image, stamp_ns, "rgb_camera")
        image.height, image.width = spec.image_height, spec.image_width
        image.encoding = "rgb8"
        image.step = 3 * spec.image_width
        image.data = rng.integers(0, 256, 3 * spec.image_width * spec.image_height, dtype=np.uint8).tobytes()
        info = CameraInfo()
        _stamp(info, stamp_ns, "rgb_camera")
        info.height, info.width = spec.image_height, spec.image_width
        info.distortion_model = "plumb_bob"
        info.d = [0.0] * 5
        messages.append((stamp_ns, "image", image))
        messages.append((stamp_ns, "camera_info", info))
    return messages


def _robot_messages(spec: StreamSpec, rng: np.random.Generator) -> list[tuple[int, str, Any]]:
    messages: list[tuple[int, str, Any]] = []
    duration_us = int(spec.duration_s * 1e6)
    for t_us in np.arange(0.0, duration_us, 1e6 / spec.odom_rate_hz).round().astype(np.int64).tolist():
        odom = Odometry()
        t_ns = spec.t0_host_ns + t_us * _NS_PER_US
        _stamp(odom, t_ns, "odom")
        odom.child_frame_id = "base_footprint"
        odom.twist.twist.linear.x = float(rng.uniform(0.0, 0.5))
        odom.twist.twist.angular.z = float(rng.uniform(-1.0, 1.0))
        messages.append((t_ns, "odom", odom))
    for t_us in np.arange(0.0, duration_us, 1e6 / spec.control_rate_hz).round().astype(np.int64).tolist():
        t_ns = spec.t0_host_ns + t_us * _NS_PER_US
        command = Twist()
        command.linear.x = float(rng.uniform(0.0, 0.5))
        command.angular.z = float(rng.uniform(-1.0, 1.0))
        joy = Joy()
        _stamp(joy, t_ns, "joy")
        joy.axes = [float(value) for value in rng.uniform(-1.0, 1.0, 6)]
        joy.buttons = [1] + [0] * 10
        messages.append((t_ns, "commands", command))
        messages.append((t_ns, "joy", joy))
    return messages
