"""The robot's topics, their types and QoS, and the world's outputs serialised as their messages.

One serialisation path serves both shells: the bag writer stores these CDR bytes, and the node
publishes the same bytes (rclpy accepts serialised messages). Messages are built with the rosbags
typestore of :func:`enavi_msgs_py.typestore` (ROS 2 Jazzy types plus ours).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import numpy.typing as npt
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

from enavi_msgs_py import typestore
from enavi_sim.expert import JoyCommand
from enavi_sim.rig import Intrinsics
from enavi_sim.robot import OdometrySample

__all__ = [
    "EVENT_FRAME_ID",
    "RGB_FRAME_ID",
    "TOPICS",
    "Topic",
    "camera_info",
    "clock",
    "event_packet",
    "following_metrics",
    "image",
    "joy",
    "odometry",
    "person_truth",
    "twist",
]

EVENT_FRAME_ID = "event_camera_optical_frame"
RGB_FRAME_ID = "rgb_camera_optical_frame"
_INFINITE = QosTime(sec=9223372036, nsec=854775807)


def _qos(depth: int, *, reliable: bool, transient_local: bool = False) -> Qos:
    return Qos(
        history=QosHistory.KEEP_LAST,
        depth=depth,
        reliability=QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
        durability=QosDurability.TRANSIENT_LOCAL if transient_local else QosDurability.VOLATILE,
        deadline=_INFINITE,
        lifespan=_INFINITE,
        liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=_INFINITE,
        avoid_ros_namespace_conventions=False,
    )


@dataclasses.dataclass(frozen=True)
class Topic:
    """One recorded topic.

    Attributes:
        key: the short name used in the metadata sidecar's ``topics``.
        name: the topic.
        msgtype: its ROS type.
        qos: the publisher's QoS (offered profile in the bag).
    """

    key: str
    name: str
    msgtype: str
    qos: Qos


TOPICS: dict[str, Topic] = {
    t.key: t
    for t in (
        Topic(
            "events", "/event_camera/events", "event_camera_msgs/msg/EventPacket", _qos(1000, reliable=False)
        ),
        Topic("image", "/image_raw", "sensor_msgs/msg/Image", _qos(5, reliable=False)),
        Topic("camera_info", "/camera_info", "sensor_msgs/msg/CameraInfo", _qos(5, reliable=False)),
        Topic("odom", "/odom", "nav_msgs/msg/Odometry", _qos(10, reliable=True)),
        Topic("commands", "/commands/velocity", "geometry_msgs/msg/Twist", _qos(10, reliable=True)),
        Topic("joy", "/joy", "sensor_msgs/msg/Joy", _qos(10, reliable=True)),
    )
}
"""The robot's topics (docs/CONTRACTS.md), in the order the bag lists them."""


def _store() -> Any:
    return typestore()


def _header(stamp_ns: int, frame_id: str) -> Any:
    types = _store().types
    stamp = types["builtin_interfaces/msg/Time"](
        sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000
    )
    return types["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)


def _serialise(message: Any, msgtype: str) -> bytes:
    return bytes(_store().serialize_cdr(message, msgtype))


def event_packet(stamp_ns: int, seq: int, width: int, height: int, data: bytes) -> bytes:
    """An ``event_camera_msgs/EventPacket`` (evt3, ``time_base`` 0), serialised."""
    types = _store().types
    message = types["event_camera_msgs/msg/EventPacket"](
        header=_header(stamp_ns, EVENT_FRAME_ID),
        height=height,
        width=width,
        seq=seq,
        time_base=0,
        encoding="evt3",
        is_bigendian=False,
        events=np.frombuffer(data, dtype=np.uint8),
    )
    return _serialise(message, "event_camera_msgs/msg/EventPacket")


def image(stamp_ns: int, rgb: npt.NDArray[np.uint8]) -> bytes:
    """A ``sensor_msgs/Image`` (rgb8), serialised."""
    height, width, _ = rgb.shape
    message = _store().types["sensor_msgs/msg/Image"](
        header=_header(stamp_ns, RGB_FRAME_ID),
        height=height,
        width=width,
        encoding="rgb8",
        is_bigendian=0,
        step=3 * width,
        data=np.ascontiguousarray(rgb).reshape(-1),
    )
    return _serialise(message, "sensor_msgs/msg/Image")


def camera_info(stamp_ns: int, intrinsics: Intrinsics) -> bytes:
    """The RGB camera's ``sensor_msgs/CameraInfo`` (plumb_bob, no distortion), serialised."""
    types = _store().types
    k = intrinsics.matrix
    projection = np.zeros((3, 4))
    projection[:, :3] = k
    message = types["sensor_msgs/msg/CameraInfo"](
        header=_header(stamp_ns, RGB_FRAME_ID),
        height=intrinsics.height,
        width=intrinsics.width,
        distortion_model="plumb_bob",
        d=np.zeros(5),
        k=k.reshape(-1),
        r=np.eye(3).reshape(-1),
        p=projection.reshape(-1),
        binning_x=0,
        binning_y=0,
        roi=types["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        ),
    )
    return _serialise(message, "sensor_msgs/msg/CameraInfo")


def _vector3(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> Any:
    return _store().types["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)


def odometry(stamp_ns: int, sample: OdometrySample) -> bytes:
    """The Kobuki's ``nav_msgs/Odometry`` (odom -> base_footprint, twist in the base frame), serialised."""
    types = _store().types
    pose_covariance = np.diag([0.1, 0.1, 1e6, 1e6, 1e6, 0.2]).reshape(-1)
    twist_covariance = np.diag([0.01, 1e6, 1e6, 1e6, 1e6, 0.02]).reshape(-1)
    half = 0.5 * sample.yaw_rad
    pose = types["geometry_msgs/msg/Pose"](
        position=types["geometry_msgs/msg/Point"](x=sample.x_m, y=sample.y_m, z=0.0),
        orientation=types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(half), w=math.cos(half)),
    )
    message = types["nav_msgs/msg/Odometry"](
        header=_header(stamp_ns, "odom"),
        child_frame_id="base_footprint",
        pose=types["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=pose_covariance),
        twist=types["geometry_msgs/msg/TwistWithCovariance"](
            twist=types["geometry_msgs/msg/Twist"](
                linear=_vector3(x=sample.v_mps), angular=_vector3(z=sample.omega_rps)
            ),
            covariance=twist_covariance,
        ),
    )
    return _serialise(message, "nav_msgs/msg/Odometry")


def joy(stamp_ns: int, command: JoyCommand) -> bytes:
    """A ``sensor_msgs/Joy`` reading, serialised."""
    message = _store().types["sensor_msgs/msg/Joy"](
        header=_header(stamp_ns, "joy"),
        axes=np.asarray(command.axes, dtype=np.float32),
        buttons=np.asarray(command.buttons, dtype=np.int32),
    )
    return _serialise(message, "sensor_msgs/msg/Joy")


def twist(v_mps: float, omega_rps: float) -> bytes:
    """A ``geometry_msgs/Twist`` command, serialised."""
    message = _store().types["geometry_msgs/msg/Twist"](
        linear=_vector3(x=v_mps), angular=_vector3(z=omega_rps)
    )
    return _serialise(message, "geometry_msgs/msg/Twist")


def clock(t_ns: int) -> bytes:
    """A ``rosgraph_msgs/Clock``, serialised."""
    types = _store().types
    stamp = types["builtin_interfaces/msg/Time"](sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)
    return _serialise(types["rosgraph_msgs/msg/Clock"](clock=stamp), "rosgraph_msgs/msg/Clock")


def following_metrics(
    stamp_ns: int,
    map_name: str,
    episode: str,
    summary: dict[str, float | int],
    *,
    loss_after_s: float,
    finished: bool,
) -> bytes:
    """An ``enavi_msgs/FollowingMetrics``, serialised (``summary``: FollowingMetrics.summary())."""
    message = _store().types["enavi_msgs/msg/FollowingMetrics"](
        header=_header(stamp_ns, map_name),
        episode=episode,
        elapsed_s=float(summary["elapsed_s"]),
        person_in_view_fraction=float(summary["person_in_view_fraction"]),
        mean_distance_m=float(summary["mean_distance_m"]),
        mean_distance_error_m=float(summary["mean_distance_error_m"]),
        target_distance_m=float(summary["target_distance_m"]),
        losses=int(summary["losses"]),
        loss_after_s=loss_after_s,
        collisions=int(summary["collisions"]),
        travelled_m=float(summary["travelled_m"]),
        path_progress_fraction=float(summary["path_progress_fraction"]),
        finished=finished,
    )
    return _serialise(message, "enavi_msgs/msg/FollowingMetrics")


def person_truth(stamp_ns: int, truth: Any, event_width: int, event_height: int) -> bytes:
    """An ``enavi_msgs/PersonTruth`` of one frame (``truth``: its :class:`enavi_sim.world.FrameTruth`).

    Stamped with the frame's image stamp, so that it pairs with the frame's observation.
    """
    message = _store().types["enavi_msgs/msg/PersonTruth"](
        header=_header(stamp_ns, EVENT_FRAME_ID),
        visible=bool(truth.person_visible),
        bbox_event_px=np.asarray(truth.person_bbox_event_px, dtype=np.float64).reshape(4),
        event_width=int(event_width),
        event_height=int(event_height),
        distance_m=float(truth.person_distance_m),
        bearing_rad=float(truth.person_bearing_rad),
    )
    return _serialise(message, "enavi_msgs/msg/PersonTruth")
