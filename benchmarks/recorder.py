"""Recording benchmark: does ``enavi-recorder`` keep every message of the robot's full-rate streams?

``enavi-bench recorder --duration-s 30`` (also ``python -m benchmarks.recorder``) starts two
processes, as on the robot:

- a *drivers* process publishing 1280x1024 rgb8 ``Image`` + ``CameraInfo`` at 30 Hz, EVT3
  ``EventPacket`` s at 1 kHz (a stress case: metavision_driver sends the EVK4's about every
  4 ms) carrying 10 Mev/s (best effort, like metavision_driver) with the
  30 Hz trigger's edges inside, and ``Odometry`` at 50 Hz (reliable);
- the real ``enavi-recorder`` console script (``auto_start``), writing to ``--out``.

When the drivers are done the recorder gets SIGINT, writes out its queue and closes the bag;
the bag is then read back with rosbags and every topic's count compared with what was
published (and the EventPacket ``seq`` checked for holes). The report gives both processes' CPU
use over the publishing window, the recorder's peak memory and writer-queue peak, the disk
write rate, and the machine.

The event stream is made once, before publishing starts (so its generation costs no CPU during
the measurement): 4.096 s of EVT3 (10 Mev/s in short row runs, ~2.5 bytes per event) replayed
in a loop with every TIME_HIGH word advanced by 4.096 s per loop, which keeps the stream valid
(time increases, the 24-bit clock wraps as on the sensor); its trigger runs at 123 periods per
loop, 30.03 Hz.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import rclpy
import yaml
from event_camera_msgs.msg import EventPacket
from nav_msgs.msg import Odometry
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.utilities import try_shutdown
from rosbags.rosbag2 import Reader
from sensor_msgs.msg import CameraInfo, Image

from benchmarks.machine import cpu_model, process_cpu_s
from enavi_common.cli import EnaviError, command
from enavi_msgs_py import typestore
from enavi_recorder.bag import SegmentedBagWriter
from enavi_recorder.cdr import parse_event_packet
from enavi_recorder.memory import tune_malloc
from enavi_sync.codec.evt3 import TRIGGER_DTYPE
from enavi_testing.evt3_streams import BlockStream, driver_packets, synthetic_cd_events

__all__ = ["main"]

_LOOP_US = 4096 * 1000  # a multiple of 2^12 µs: looping only changes TIME_HIGH payloads
_RISING_PER_LOOP = 123
_FRAME_LATENCY_S = 0.020
_TOPICS = {
    "events": "/event_camera/events",
    "image": "/image_raw",
    "camera_info": "/camera_info",
    "odom": "/odom",
}


def _event_loop(events_per_s: float, seed: int) -> BlockStream:
    """The drivers' event stream: one loop of 1 ms packets of row runs and a 30.03 Hz trigger, repeated."""
    period_us = _LOOP_US / _RISING_PER_LOOP
    index = np.arange(2 * _RISING_PER_LOOP)
    edges = np.empty(index.size, TRIGGER_DTYPE)
    edges["t"] = np.round(index * period_us / 2).astype(np.int64)
    edges["value"] = (index % 2 == 0).astype(np.uint8)
    edges["id"] = 0

    def events(rng: np.random.Generator, t0_us: int, t1_us: int) -> npt.NDArray[np.void]:
        count = int(events_per_s / 1000)
        return synthetic_cd_events(rng, t0_us=t0_us, t1_us=t1_us, count=count, width=1280, height=720)

    packets = driver_packets(
        events, edges, start_us=0, count=_LOOP_US // 1000, rng=np.random.default_rng(seed)
    )
    return BlockStream(list(packets), block_us=_LOOP_US, period_us=1000)


class _Drivers:
    """The drivers process's publishers and their schedule."""

    def __init__(self, arguments: argparse.Namespace, node: Any) -> None:
        self.arguments = arguments
        self.loop = _event_loop(arguments.events_per_s, seed=1)
        best_effort = QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT)
        reliability = (
            ReliabilityPolicy.RELIABLE if arguments.image_qos == "reliable" else ReliabilityPolicy.BEST_EFFORT
        )
        image_qos = QoSProfile(depth=10, reliability=reliability)
        self.publishers = {
            "events": node.create_publisher(EventPacket, _TOPICS["events"], best_effort),
            "image": node.create_publisher(Image, _TOPICS["image"], image_qos),
            "camera_info": node.create_publisher(CameraInfo, _TOPICS["camera_info"], image_qos),
            "odom": node.create_publisher(Odometry, _TOPICS["odom"], QoSProfile(depth=50)),
        }
        self.image = Image(height=1024, width=1280, encoding="rgb8", step=3 * 1280)
        self.image.data = np.random.default_rng(2).integers(0, 256, 3 * 1280 * 1024, dtype=np.uint8).tobytes()
        self.info = CameraInfo(height=1024, width=1280, distortion_model="plumb_bob")
        self.packet = EventPacket(width=1280, height=720, encoding="evt3", time_base=0)
        self.odom = Odometry()
        self.counts = dict.fromkeys(self.publishers, 0)

    def wait_for_recorder(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while any(p.get_subscription_count() == 0 for p in self.publishers.values()):
            if time.monotonic() > deadline:
                return False
            time.sleep(0.05)
        time.sleep(1.0)
        return True

    def publish(self, role: str, stamp_ns: int) -> None:
        sec, nanosec = divmod(stamp_ns, 1_000_000_000)
        if role == "events":
            k = self.counts["events"]
            cycle, index = divmod(k, len(self.loop.packets))
            self.packet.header.stamp.sec, self.packet.header.stamp.nanosec = sec, nanosec
            self.packet.seq = k
            self.packet.events = self.loop.packet(cycle, index)
            self.publishers["events"].publish(self.packet)
        elif role == "image":
            self.image.header.stamp.sec, self.image.header.stamp.nanosec = sec, nanosec
            self.info.header.stamp = self.image.header.stamp
            self.publishers["image"].publish(self.image)
            self.publishers["camera_info"].publish(self.info)
            self.counts["camera_info"] += 1
        else:
            self.odom.header.stamp.sec, self.odom.header.stamp.nanosec = sec, nanosec
            self.publishers["odom"].publish(self.odom)
        self.counts[role] += 1

    def run(self) -> dict[str, Any]:
        """Publish for ``duration_s`` on the robot's schedule; return what was published."""
        start_cpu = time.process_time()
        start = time.monotonic()
        t0_ns = time.time_ns()
        # Frames follow the trigger in the stream (30.03 Hz), arriving 20 ms after their edge.
        schedule = {"events": 1e-3, "image": _LOOP_US * 1e-6 / _RISING_PER_LOOP, "odom": 1 / 50}
        next_due = {"events": 0.0, "image": _FRAME_LATENCY_S, "odom": 0.0}
        late_s = 0.0
        while (now := time.monotonic() - start) < self.arguments.duration_s:
            role = min(next_due, key=next_due.__getitem__)
            due = next_due[role]
            if due > now:
                time.sleep(due - now)
            late_s = max(late_s, now - due)
            self.publish(role, t0_ns + int(due * 1e9))
            next_due[role] = due + schedule[role]
        wall_s = time.monotonic() - start
        return {
            "published": self.counts,
            "wall_s": wall_s,
            "cpu_s": time.process_time() - start_cpu,
            "max_late_s": late_s,
            "event_bytes_per_s": sum(words.size * 2 for _, _, words in self.loop.packets) / (_LOOP_US * 1e-6),
        }


def _publish(arguments: argparse.Namespace) -> int:
    """The drivers process: prepare, wait for the recorder, publish, report counts as JSON."""
    rclpy.init()
    node = rclpy.create_node("enavi_bench_drivers")
    try:
        drivers = _Drivers(arguments, node)
        if not drivers.wait_for_recorder(120.0):
            print("drivers: the recorder did not subscribe within 120 s", file=sys.stderr)
            return 1
        print("publishing", flush=True)
        result = drivers.run()
        time.sleep(1.0)  # let reliable messages be acknowledged
    finally:
        node.destroy_node()
        try_shutdown()
    print(json.dumps(result))
    return 0


def _peak_rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def _check_bag(folder: Path) -> tuple[dict[str, int], int, float]:
    counts: dict[str, int] = {}
    seqs: list[int] = []
    size = sum(path.stat().st_size for path in folder.iterdir() if path.is_file())
    with Reader(folder) as reader:
        for connection, _, data in reader.messages():
            counts[connection.topic] = counts.get(connection.topic, 0) + 1
            if connection.topic == _TOPICS["events"]:
                seqs.append(parse_event_packet(data).seq)
    holes = int(np.sum(np.diff(np.asarray(seqs)) != 1)) if len(seqs) > 1 else 0
    return counts, holes, size / 1e6


def _run(arguments: argparse.Namespace) -> dict[str, Any]:
    out = Path(arguments.out) if arguments.out else Path(tempfile.mkdtemp(prefix="enavi-bench-recorder-"))
    episodes = out / "episodes"
    if episodes.exists() and any(episodes.iterdir()):
        msg = f"{episodes} is not empty: give an empty --out"
        raise EnaviError(msg)
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("ROS_DOMAIN_ID", str(150 + os.getpid() % 80))
    if arguments.fastdds_profile:
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(Path(arguments.fastdds_profile).resolve())
    recorder_env = dict(env)
    if arguments.glibc_tunables:
        recorder_env["GLIBC_TUNABLES"] = arguments.glibc_tunables
    recorder_command = [
        str(Path(sys.executable).parent / "enavi-recorder"),
        "--ros-args",
        "-p", f"output_folder:={episodes}",
        "-p", "auto_start:=true",
        "-p", f"fsync:={str(arguments.fsync).lower()}",
        "-p", f"storage:={arguments.storage}",
        "-p", f"writer_queue_max_mb:={arguments.queue_mb}",
        "-p", "min_disk_free_mb:=1024.0",
        "-p", f"tune_malloc:={str(arguments.tune_malloc).lower()}",
        "-p", "topics.commands:=''",
        "-p", "topics.joy:=''",
    ]  # fmt: skip
    log = (out / "recorder.log").open("w")
    recorder = subprocess.Popen(recorder_command, env=recorder_env, stdout=log, stderr=subprocess.STDOUT)
    drivers = subprocess.Popen(
        [sys.executable, "-m", "benchmarks.recorder", "--publish", *arguments.argv],
        env=env,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        # The drivers prepare their data, say "publishing", publish; measure over that window.
        assert drivers.stdout is not None
        if drivers.stdout.readline().strip() != "publishing":
            msg = f"the drivers process failed before publishing (recorder log: {out / 'recorder.log'})"
            raise EnaviError(msg)
        cpu_before = process_cpu_s(recorder.pid)
        load_before = os.getloadavg()[0]
        window_start = time.monotonic()
        stdout, _ = drivers.communicate(timeout=arguments.duration_s + 300)
        window_s = time.monotonic() - window_start
        recorder_cpu_s = process_cpu_s(recorder.pid) - cpu_before
        load_after = os.getloadavg()[0]
        if drivers.returncode != 0:
            msg = "the drivers process failed"
            raise EnaviError(msg)
        drivers_result = json.loads(stdout.strip().splitlines()[-1])
        time.sleep(2.0)
        peak_rss_mb = _peak_rss_mb(recorder.pid)
        recorder.send_signal(signal.SIGINT)
        recorder.wait(timeout=300)
    finally:
        for process in (drivers, recorder):
            if process.poll() is None:
                process.kill()
        log.close()
    folder = next(episodes.iterdir())
    counts, seq_holes, size_mb = _check_bag(folder)
    sidecar = yaml.safe_load((folder / "enavi_episode.yaml").read_text())
    published = drivers_result["published"]
    result = {
        "machine": f"{cpu_model()}, {os.cpu_count()} cores",
        "load_average_1min": [round(load_before, 2), round(load_after, 2)],
        "duration_s": round(drivers_result["wall_s"], 2),
        "storage": arguments.storage,
        "fsync": arguments.fsync,
        "image_qos": arguments.image_qos,
        "glibc_tunables": arguments.glibc_tunables or "",
        "tune_malloc": arguments.tune_malloc,
        "fastdds_profile": arguments.fastdds_profile or "",
        "published": published,
        "recorded": {role: counts.get(topic, 0) for role, topic in _TOPICS.items()},
        "lost": {role: published[role] - counts.get(topic, 0) for role, topic in _TOPICS.items()},
        "event_seq_holes_in_bag": seq_holes,
        "trigger_messages": counts.get("/enavi_recorder/triggers", 0),
        "bag_mb": round(size_mb, 1),
        "write_mb_per_s": round(size_mb / drivers_result["wall_s"], 1),
        "event_mb_per_s": round(drivers_result["event_bytes_per_s"] / 1e6, 1),
        "recorder_cpu_percent": round(100 * recorder_cpu_s / window_s, 1),
        "drivers_cpu_percent": round(100 * drivers_result["cpu_s"] / drivers_result["wall_s"], 1),
        "recorder_peak_rss_mb": round(peak_rss_mb),
        "recording_health": sidecar.get("recording_health", {}),
        "drivers_max_late_ms": round(1000 * drivers_result["max_late_s"], 1),
        "bag": str(folder),
    }
    if not arguments.keep:
        shutil.rmtree(folder, ignore_errors=True)
    return result


def _writer_only() -> dict[str, Any]:
    """CPU of the bag writer alone per second of robot data, default malloc vs ``tune_malloc``.

    One second of data: 30 images of 1280x1024 rgb8 and 1000 EventPackets of 25 KB, written
    into a segment and flushed; best of 5, both variants in this one process (untuned first:
    mallopt cannot be undone).
    """
    image = os.urandom(3 * 1280 * 1024 + 200)
    packet = os.urandom(25_000)
    result: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="enavi-bench-writer-") as folder:
        for variant in ("default_malloc", "tune_malloc"):
            if variant == "tune_malloc" and not tune_malloc():
                break
            best_s = float("inf")
            for attempt in range(5):
                bag = SegmentedBagWriter(
                    Path(folder) / f"{variant}-{attempt}", storage="mcap", typestore=typestore(), fsync=False
                )
                bag.add_topic("image", "/image_raw", "sensor_msgs/msg/Image")
                bag.add_topic("events", "/event_camera/events", "event_camera_msgs/msg/EventPacket")
                start = time.process_time()
                for frame in range(30):
                    bag.write("image", frame, image)
                    for k in range(33 if frame < 29 else 43):
                        bag.write("events", frame * 100 + k, packet)
                bag.close()
                best_s = min(best_s, time.process_time() - start)
                shutil.rmtree(Path(folder) / f"{variant}-{attempt}")
            result[f"writer_cpu_s_per_s_{variant}"] = round(best_s, 3)
    return result


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="enavi-bench recorder",
        description="Publish the robot's full-rate streams into enavi-recorder and check the bag.",
    )
    parser.add_argument("--duration-s", type=float, default=30.0, help="publishing time (default 30)")
    parser.add_argument("--events-per-s", type=float, default=10e6, help="CD event rate (default 10e6)")
    parser.add_argument("--image-qos", choices=("reliable", "best_effort"), default="reliable")
    parser.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap")
    parser.add_argument("--fsync", action=argparse.BooleanOptionalAction, default=False)
    parser.add_argument("--queue-mb", type=float, default=512.0, help="writer_queue_max_mb")
    parser.add_argument(
        "--fastdds-profile", default="", help="FASTRTPS_DEFAULT_PROFILES_FILE for both processes"
    )
    parser.add_argument(
        "--tune-malloc",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="the recorder's tune_malloc",
    )
    parser.add_argument("--glibc-tunables", default="", help="GLIBC_TUNABLES for the recorder process")
    parser.add_argument("--out", default="", help="work folder (default: a new temporary folder)")
    parser.add_argument("--keep", action="store_true", help="keep the recorded bag")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    parser.add_argument(
        "--writer-only", action="store_true", help="measure the bag writer alone (default vs tune_malloc)"
    )
    parser.add_argument("--publish", action="store_true", help=argparse.SUPPRESS)
    return parser


@command("enavi-bench recorder")
def main(argv: list[str] | None = None) -> int:
    """Run the recording benchmark (or, with the hidden ``--publish``, its drivers process)."""
    arguments = _parser().parse_args(argv)
    arguments.argv = list(sys.argv[1:] if argv is None else argv)  # handed on to the drivers process
    if arguments.publish:
        return _publish(arguments)
    if arguments.writer_only:
        print(json.dumps({"machine": f"{cpu_model()}, {os.cpu_count()} cores", **_writer_only()}, indent=2))
        return 0
    result = _run(arguments)
    if arguments.json:
        print(json.dumps(result, indent=2))
    else:
        for key, value in result.items():
            print(f"{key:>26}: {value}")
    lost = sum(result["lost"].values()) + result["event_seq_holes_in_bag"]
    return 0 if lost == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
