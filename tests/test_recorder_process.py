"""enavi-recorder as a process: SIGKILL and SIGTERM mid-episode, and a disk that refuses writes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml

pytestmark = [pytest.mark.ros, pytest.mark.slow]
pytest.importorskip("rclpy")

from rosbags.rosbag2 import Reader  # noqa: E402

from enavi_recorder.bag import STAGING_FOLDER  # noqa: E402
from enavi_recorder.episode import SIDECAR_NAME, UNFINISHED_REASON  # noqa: E402

RECORDER = Path(sys.executable).parent / "enavi-recorder"


class Recorder:
    """An ``enavi-recorder`` child process and what it printed."""

    def __init__(
        self, output: Path, log: Path, *, file_size_limit_bytes: int | None = None, **params: Any
    ) -> None:
        values = {
            "output_folder": str(output),
            "auto_start": True,
            "fsync": False,
            "min_disk_free_mb": 1.0,
            "status_rate_hz": 5.0,
            **params,
        }
        arguments = [str(RECORDER), "--ros-args"]
        for name, value in values.items():
            text = str(value).lower() if isinstance(value, bool) else str(value)
            arguments += ["-p", f"{name}:={text}"]

        if file_size_limit_bytes is not None:
            # Set the limit in a small launcher that then becomes the recorder (exec keeps it).
            limit = file_size_limit_bytes
            launcher = (
                "import os, resource, sys; "
                f"resource.setrlimit(resource.RLIMIT_FSIZE, ({limit}, {limit})); "
                "os.execv(sys.argv[1], sys.argv[1:])"
            )
            arguments = [sys.executable, "-c", launcher, *arguments]
        self.log_path = log
        self._log = log.open("w")
        self.process = subprocess.Popen(arguments, stdout=self._log, stderr=subprocess.STDOUT)

    def output(self) -> str:
        self._log.flush()
        return self.log_path.read_text()

    def stop(self) -> None:
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait(10)
        self._log.close()


@pytest.fixture
def start_recorder(tmp_path: Path) -> Iterator[Callable[..., Recorder]]:
    children: list[Recorder] = []

    def _start(**params: Any) -> Recorder:
        child = Recorder(tmp_path / "episodes", tmp_path / f"recorder-{len(children)}.log", **params)
        children.append(child)
        return child

    try:
        yield _start
    finally:
        for child in children:
            child.stop()


def _reliable(depth: int = 100) -> Any:
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)


def _latched() -> Any:
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
    )


def _odometry(index: int) -> bytes:
    from nav_msgs.msg import Odometry
    from rclpy.serialization import serialize_message

    message = Odometry()
    message.header.stamp.sec = index
    message.pose.pose.position.x = float(index)
    return serialize_message(message)


def _episode(tmp_path: Path) -> Path:
    episodes = sorted((tmp_path / "episodes").iterdir())
    assert episodes, "no episode folder"
    return episodes[0]


def _bag(folder: Path, topic: str) -> list[bytes]:
    with Reader(folder) as reader:
        return [bytes(data) for connection, _, data in reader.messages() if connection.topic == topic]


def _wait_subscribed(node: Any, spin: Any, topic: str, child: Recorder) -> None:
    ok = spin(lambda: node.count_subscribers(topic) > 0 or child.process.poll() is not None, timeout_s=60.0)
    assert ok and child.process.poll() is None, child.output()


def test_sigkill_mid_episode_leaves_a_readable_bag_with_everything_flushed(
    make_node: Callable[..., Any], spin: Any, start_recorder: Callable[..., Recorder], tmp_path: Path
) -> None:
    from nav_msgs.msg import Odometry

    child = start_recorder(flush_interval_s=0.25)
    node = make_node("odometry_driver")
    publisher = node.create_publisher(Odometry, "/odom", _reliable())
    _wait_subscribed(node, spin, "/odom", child)
    sent: list[bytes] = []
    metadata = None
    start = time.monotonic()
    while time.monotonic() - start < 6.0:
        sent.append(_odometry(len(sent)))
        publisher.publish(sent[-1])
        spin(lambda: False, timeout_s=0.01)
        folders = (
            list((tmp_path / "episodes").glob("*/metadata.yaml")) if (tmp_path / "episodes").exists() else []
        )
        if folders:
            metadata = yaml.safe_load(folders[0].read_text())["rosbag2_bagfile_information"]
            if len(metadata["relative_file_paths"]) >= 3:
                break
    assert metadata is not None and len(metadata["relative_file_paths"]) >= 3, child.output()
    flushed = metadata["message_count"]
    for _ in range(20):  # more messages into the open segment, then the kill
        sent.append(_odometry(len(sent)))
        publisher.publish(sent[-1])
        spin(lambda: False, timeout_s=0.005)
    child.process.send_signal(signal.SIGKILL)
    child.process.wait(10)

    folder = _episode(tmp_path)
    recorded = _bag(folder, "/odom")
    assert len(recorded) >= flushed > 0
    assert recorded == sent[: len(recorded)]  # exactly what was published, in order, up to the last flush
    assert len(recorded) < len(sent)  # the open segment is what a kill loses
    assert (folder / STAGING_FOLDER).is_dir()  # the unfinished segment stays on disk, unlisted
    sidecar = yaml.safe_load((folder / SIDECAR_NAME).read_text())
    assert sidecar["status"] == "interrupted" and sidecar["status_reason"] == UNFINISHED_REASON
    assert sidecar["duration_s"] > 0.0


def test_sigterm_mid_episode_closes_the_bag_with_every_message(
    make_node: Callable[..., Any], spin: Any, start_recorder: Callable[..., Recorder], tmp_path: Path
) -> None:
    from enavi_msgs.msg import RecorderStatus
    from nav_msgs.msg import Odometry

    child = start_recorder(flush_interval_s=5.0)
    node = make_node("odometry_driver")
    publisher = node.create_publisher(Odometry, "/odom", _reliable())
    statuses: list[Any] = []
    node.create_subscription(RecorderStatus, "/enavi_recorder/status", statuses.append, _latched())
    _wait_subscribed(node, spin, "/odom", child)
    sent = [_odometry(index) for index in range(200)]
    for data in sent:
        publisher.publish(data)
        spin(lambda: False, timeout_s=0.002)

    def all_written() -> bool:
        counts = {topic.name: topic.message_count for topic in statuses[-1].topics} if statuses else {}
        return counts.get("/odom") == len(sent)

    assert spin(all_written, timeout_s=20.0), child.output()
    child.process.send_signal(signal.SIGTERM)
    assert child.process.wait(30) == 0, child.output()

    folder = _episode(tmp_path)
    assert _bag(folder, "/odom") == sent
    assert not (folder / STAGING_FOLDER).exists()
    sidecar = yaml.safe_load((folder / SIDECAR_NAME).read_text())
    assert sidecar["status"] == "interrupted"
    assert sidecar["status_reason"] == "recorder shut down while recording"


def test_a_disk_that_refuses_writes_breaks_the_episode_and_the_recorder_goes_on(
    make_node: Callable[..., Any], spin: Any, start_recorder: Callable[..., Recorder], tmp_path: Path
) -> None:
    from enavi_msgs.msg import RecorderStatus
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import Image
    from std_srvs.srv import Trigger

    # Files may not grow past 2 MB (RLIMIT_FSIZE): writes beyond fail with EFBIG, as on a full disk.
    child = start_recorder(flush_interval_s=0.3, file_size_limit_bytes=2_000_000)
    node = make_node("camera_driver")
    publisher = node.create_publisher(Image, "/image_raw", _reliable(depth=20))
    statuses: list[Any] = []
    node.create_subscription(RecorderStatus, "/enavi_recorder/status", statuses.append, _latched())
    _wait_subscribed(node, spin, "/image_raw", child)

    def image(index: int) -> bytes:
        message = Image(height=256, width=682, encoding="rgb8", step=3 * 682)
        message.header.stamp.sec = index
        message.data = bytes([index % 256]) * (3 * 682 * 256)  # ~0.5 MB
        return serialize_message(message)

    sent = [image(0)]
    publisher.publish(sent[0])

    def images_written() -> int:
        return (
            next((t.message_count for t in statuses[-1].topics if t.name == "/image_raw"), 0)
            if statuses
            else 0
        )

    assert spin(lambda: images_written() == 1, timeout_s=10.0), child.output()
    spin(lambda: False, timeout_s=0.6)  # the first image's segment is flushed
    for index in range(1, 7):  # 3 MB inside one segment: past the limit
        sent.append(image(index))
        publisher.publish(sent[-1])
        spin(lambda: False, timeout_s=0.01)

    def broken() -> bool:
        return bool(statuses) and any("episode broken" in warning for warning in statuses[-1].warnings)

    assert spin(broken, timeout_s=20.0), child.output()
    warning = next(w for w in statuses[-1].warnings if "episode broken" in w)
    assert "writing /image_raw failed: File too large" in warning
    assert not statuses[-1].recording  # the node ended the broken episode
    folder = _episode(tmp_path)
    sidecar = yaml.safe_load((folder / SIDECAR_NAME).read_text())
    assert sidecar["status"] == "broken" and "File too large" in sidecar["status_reason"]
    assert _bag(folder, "/image_raw") == sent[:1]  # what was flushed before the failure
    assert "broken: writing /image_raw failed" in child.output()

    # The recorder is still up: a new episode starts.
    client = node.create_client(Trigger, "/enavi_recorder/start_episode")
    assert spin(client.service_is_ready, timeout_s=10.0)
    future = client.call_async(Trigger.Request())
    assert spin(future.done, timeout_s=10.0)
    assert future.result().success, future.result().message
    assert child.process.poll() is None
    os.kill(child.process.pid, signal.SIGINT)
    assert child.process.wait(30) == 0, child.output()
