"""``enavi-bench sync``: offline conversion speed and online latency of the synchronizer.

::

    enavi-bench sync [--sim-bags DIR] [--work DIR] [--repeat 3] [--full-seconds 4]
                     [--online-seconds 60] [--rate-mev 10] [--skip offline|full|online ...]
                     [--stall-s 0 [--stall-at-s 20]]

Three measurements, each printed as a Markdown table with the machine and its load:

- **offline, enavi-sim bags**: ``enavi-convert`` on ``enavi-sim --preset demo`` episodes (640x360
  events, 400x320 RGB; ``--sim-bags`` or four made into ``--work``), one episode at a time in this
  process (best of ``--repeat``) and the whole set with ``--jobs 2``; the speed is episode time
  over wall time.
- **offline, full resolution**: a synthetic episode of 1280x720 events at ``--rate-mev`` Mev/s
  (EVK4-like words from :func:`enavi_testing.evt3_streams.synthetic_stream`) with 1280x1024
  ``bayer_rggb8`` RGB at the trigger rate, odometry and commands, converted to 320x180.
- **online, full resolution**: this process plays the same streams in real time (1 ms event packets,
  a stress case: four times the rate of metavision_driver's ~4 ms EVK4 packets; 30.5 Hz frames
  stamped 22 ms after their edge, 50 Hz odometry, 20 Hz commands; the events run on 0.1 s past the
  last frame so that its window closes) to an ``enavi-sync-node`` process for ``--online-seconds``;
  the node reports, on ``/diagnostics``, the latency from each frame's last needed input arriving
  (the middleware's receive time of the message that completed the frame) to its observation being
  published, and how many it published; this process counts the frames it sent and the observations
  it received.

The event stream for the full-resolution runs is one 524.288 ms block (16 trigger periods of
32.768 ms, 30.5 Hz) encoded once and repeated with its TIME_HIGH words advanced by 128 (the
block is 128 x 4096 µs, so the TIME_LOW words stay valid and the 24-bit wrap comes out right):
a stream of any length at no encoding cost.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import gc
import os
import platform
import resource
import shutil
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from benchmarks.machine import cpu_model, load_average, process_cpu_s
from enavi_common.cli import EnaviError, atomic_output, command
from enavi_sync.codec.evt3 import CD_DTYPE
from enavi_testing.evt3_streams import BlockStream

__all__ = ["main"]

BLOCK_PERIODS = 16
TRIGGER_PERIOD_US = 32_768  # 8 x 4096 µs: the block shifts by whole TIME_HIGH steps
BLOCK_US = BLOCK_PERIODS * TRIGGER_PERIOD_US
T0_US = 4096 * 1024  # where the block starts on the sensor clock (a multiple of 4096)
FRAME_LATENCY_US = 22_000
TAIL_US = 100_000
DEFAULT_DDS_PROFILE = Path(__file__).resolve().parent.parent / "params" / "fastdds_large_data.xml"


def _machine() -> str:
    return f"{cpu_model()}, {os.cpu_count()} CPUs, Python {platform.python_version()}"


# -- offline ------------------------------------------------------------------------------------


def _sim_bags(work: Path, given: Path | None) -> Path:
    if given is not None:
        return given
    folder = work / "sim-demo"
    if not (folder / "enavi_sim.yaml").is_file():
        from enavi_sim.cli import main as sim_main  # noqa: PLC0415 (only when making bags)

        print("enavi-bench sync: making 4 enavi-sim demo episodes (a few minutes) ...", file=sys.stderr)
        shutil.rmtree(folder, ignore_errors=True)
        code = sim_main(["--preset", "demo", "--episodes", "4", "--calibration", "0", "--out", str(folder)])
        if code != 0:
            msg = "enavi-sim could not make the demo episodes"
            raise EnaviError(msg)
    return folder


def _episode_seconds(bags: Sequence[Path]) -> dict[Path, float]:
    import yaml  # noqa: PLC0415

    seconds = {}
    for bag in bags:
        sidecar = bag / "enavi_episode.yaml"
        document = yaml.safe_load(sidecar.read_text()) if sidecar.is_file() else {}
        seconds[bag] = float(document.get("duration_s", 0.0))
    return seconds


def _offline_rows(bags_dir: Path, work: Path, repeat: int, label: str) -> list[str]:
    from enavi_sync.commands.convert import convert_episode  # noqa: PLC0415
    from enavi_sync.commands.convert import main as convert_main  # noqa: PLC0415
    from enavi_sync.core.episode_source import find_episodes  # noqa: PLC0415
    from enavi_sync.core.sync_params import SyncParams  # noqa: PLC0415

    bags = find_episodes([bags_dir])
    seconds = _episode_seconds(bags)
    params = SyncParams()
    rows = []
    total_best = total_cpu = 0.0
    for bag in bags:
        times = []
        cpu_times = []
        frames = events = 0
        for _ in range(repeat):
            out = work / "out-single"
            shutil.rmtree(out, ignore_errors=True)
            cpu0 = time.process_time()
            result = convert_episode(str(bag), str(out), params, None)
            cpu_times.append(time.process_time() - cpu0)
            if result.status != "converted":
                msg = f"{bag.name}: {result.reason}"
                raise EnaviError(msg)
            times.append(result.wall_s)
            frames, events = result.frames, result.events
        best = min(times)
        best_cpu = min(cpu_times)
        total_best += best
        total_cpu += best_cpu
        noise = f"{(np.median(times) / best - 1) * 100:.0f} %"
        rows.append(
            f"| {label} | {bag.name} | {seconds[bag]:.1f} | {frames} | "
            f"{events / max(seconds[bag], 1e-9) / 1e6:.2f} "
            f"| 1 | {best:.2f} | **{seconds[bag] / best:.1f}x** | {best_cpu:.2f} | "
            f"{seconds[bag] / best_cpu:.1f}x | {noise} |"
        )
    jobs_times = []
    jobs_cpu = []
    for _ in range(repeat):
        out = work / "out-jobs"
        shutil.rmtree(out, ignore_errors=True)
        start = time.perf_counter()
        children0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        with Path(os.devnull).open("w") as quiet, contextlib.redirect_stdout(quiet):
            code = convert_main([str(bags_dir), "--out", str(out), "--jobs", "2"])
        jobs_times.append(time.perf_counter() - start)
        children1 = resource.getrusage(resource.RUSAGE_CHILDREN)  # the pool's processes, joined
        jobs_cpu.append(children1.ru_utime + children1.ru_stime - children0.ru_utime - children0.ru_stime)
        if code != 0:
            msg = "enavi-convert --jobs 2 failed on the benchmark bags"
            raise EnaviError(msg)
    total_s = sum(seconds.values())
    best = min(jobs_times)
    cpu = jobs_cpu[jobs_times.index(best)]
    cpu_cells = f"{cpu:.2f} | {total_s / cpu:.1f}x" if len(bags) > 1 and cpu > 0 else " | "
    rows.append(
        f"| {label} | all {len(bags)}, one process each | {total_s:.1f} | | | 2 | {best:.2f} | "
        f"**{total_s / best:.1f}x** | {cpu_cells} | {(np.median(jobs_times) / best - 1) * 100:.0f} % |"
    )
    rows.append(
        f"| {label} | all {len(bags)}, in sequence (sum of bests) | {total_s:.1f} | | | 1 | "
        f"{total_best:.2f} | "
        f"**{total_s / total_best:.1f}x** | {total_cpu:.2f} | {total_s / total_cpu:.1f}x | |"
    )
    return rows


def _full_resolution_bag(work: Path, seconds: float, rate_mev: float, stream: BlockStream) -> Path:
    from enavi_testing.sync_episodes import EpisodeSpec, write_episode  # noqa: PLC0415

    name = f"full-1280x720-{rate_mev:g}mev-{seconds:g}s"
    path = work / "full" / name
    if (path / "enavi_episode.yaml").is_file():
        return path
    shutil.rmtree(path, ignore_errors=True)
    spec = EpisodeSpec(
        name=name,
        duration_s=seconds,
        event_size=(1280, 720),
        rgb_size=(1280, 1024),
        rgb_encoding="bayer_rggb8",
        trigger_rate_hz=1e6 / TRIGGER_PERIOD_US,
        t0_us=T0_US - 10_000,  # the spec's edges start 10 ms in: the block's first edge
        frame_latency_us=FRAME_LATENCY_US,
    )
    cycles = int(np.ceil(seconds * 1e6 / BLOCK_US))
    empty = np.zeros(0, CD_DTYPE)

    def packets() -> Iterator[tuple[int, int, bytes, npt.NDArray[np.void]]]:
        index = 0
        for cycle in range(cycles):
            for start, data in stream.cycle(cycle):
                if start >= T0_US + seconds * 1e6:
                    return
                yield index, start, data, empty
                index += 1

    print(f"enavi-bench sync: writing a {seconds:g} s full-resolution bag ...", file=sys.stderr)
    write_episode(work / "full", spec, packets=packets())
    return path


# -- online -------------------------------------------------------------------------------------


@dataclasses.dataclass
class OnlineResult:
    """What the online run measured."""

    seconds: float
    frames_sent: int
    packets_sent: int
    published: int
    received: int
    latency_ms: tuple[float, float, float]
    node_cpu_percent: float
    player_late_ms_p99: float
    player_late_ms_max: float
    diagnostics: dict[str, str]


def _online(  # noqa: PLR0915 - one benchmark scenario, start to finish
    seconds: float,
    rate_mev: float,
    stream: BlockStream,
    dds_profile: Path | None,
    stall: tuple[float, float] | None = None,
) -> OnlineResult:
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ["ROS_DOMAIN_ID"] = str(150 + os.getpid() % 80)
    if dds_profile is not None:
        os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(dds_profile)
    import rclpy  # noqa: PLC0415
    from diagnostic_msgs.msg import DiagnosticArray  # noqa: PLC0415
    from enavi_msgs.msg import SyncedObservation  # noqa: PLC0415
    from event_camera_msgs.msg import EventPacket  # noqa: PLC0415
    from geometry_msgs.msg import Twist  # noqa: PLC0415
    from nav_msgs.msg import Odometry  # noqa: PLC0415
    from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data  # noqa: PLC0415
    from rclpy.utilities import try_shutdown  # noqa: PLC0415
    from sensor_msgs.msg import Image  # noqa: PLC0415

    node_command = [
        sys.executable,
        "-c",
        os.environ.get(
            "ENAVI_BENCH_NODE_SCRIPT",
            "import sys; from enavi_sync.node import main; sys.exit(main(sys.argv))",
        ),
        "--ros-args",
        "-p",
        "event_width:=1280",
        "-p",
        "event_height:=720",
        "-p",
        "diagnostics_period_s:=0.5",
    ]
    node_process = subprocess.Popen(node_command, stderr=subprocess.PIPE, text=True)
    rclpy.init()
    player = rclpy.create_node("enavi_bench_player")
    executor = rclpy.executors.SingleThreadedExecutor()
    spinner: threading.Thread | None = None
    try:
        reliable = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        events_pub = player.create_publisher(EventPacket, "/event_camera/events", qos_profile_sensor_data)
        image_pub = player.create_publisher(Image, "/image_raw", qos_profile_sensor_data)
        odom_pub = player.create_publisher(Odometry, "/odom", reliable)
        cmd_pub = player.create_publisher(Twist, "/commands/velocity", reliable)
        received = [0]
        diagnostics: list[dict[str, str]] = []
        player.create_subscription(
            SyncedObservation,
            "/enavi/observation",
            lambda _: received.__setitem__(0, received[0] + 1),
            QoSProfile(depth=50, reliability=ReliabilityPolicy.BEST_EFFORT),
            raw=True,
        )
        player.create_subscription(
            DiagnosticArray,
            "/diagnostics",
            lambda m: diagnostics.append({kv.key: kv.value for kv in m.status[0].values}),  # type: ignore[attr-defined]
            10,
        )
        executor.add_node(player)
        spinner = threading.Thread(target=executor.spin, daemon=True)  # counts observations meanwhile
        spinner.start()
        deadline = time.monotonic() + 60
        while events_pub.get_subscription_count() < 1 or image_pub.get_subscription_count() < 1:
            if time.monotonic() > deadline or node_process.poll() is not None:
                msg = (
                    "enavi-sync-node did not come up: "
                    f"{node_process.stderr.read() if node_process.stderr else ''}"
                )
                raise EnaviError(msg)
            time.sleep(0.05)
        print(f"enavi-bench sync: playing {seconds:g} s in real time ...", file=sys.stderr)
        cpu0, t0 = process_cpu_s(node_process.pid), time.monotonic()
        result = _play(stream, seconds, (events_pub, image_pub, odom_pub, cmd_pub), stall)
        time.sleep(2.0)  # the last observations and a diagnostics message
        node_cpu = (process_cpu_s(node_process.pid) - cpu0) / (time.monotonic() - t0) * 100
    finally:
        node_process.terminate()
        try:
            _, node_log = node_process.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            node_process.kill()
            node_log = ""
        executor.shutdown(timeout_sec=1.0)
        if spinner is not None:
            spinner.join(timeout=5.0)  # a spinning thread left at exit aborts the interpreter
        player.destroy_node()
        try_shutdown()
    for line in (node_log or "").splitlines():
        if "ERROR" in line or "WARN" in line or "Error" in line or "terminate" in line:
            print(f"enavi-bench sync: node: {line}", file=sys.stderr)
    if node_process.returncode not in (0, -15):
        print(f"enavi-bench sync: the node exited with status {node_process.returncode}", file=sys.stderr)
    last = diagnostics[-1] if diagnostics else {}
    return OnlineResult(
        seconds=seconds,
        frames_sent=result["frames"],
        packets_sent=result["packets"],
        published=int(last.get("published", 0)),
        received=received[0],
        latency_ms=(
            float(last.get("latency_p50_ms", "nan")),
            float(last.get("latency_p99_ms", "nan")),
            float(last.get("latency_max_ms", "nan")),
        ),
        node_cpu_percent=node_cpu,
        player_late_ms_p99=result["late_p99_ms"],
        player_late_ms_max=result["late_max_ms"],
        diagnostics=last,
    )


def _schedule(stream: BlockStream, seconds: float) -> list[tuple[float, int, Any]]:
    """What the player publishes: (µs after the start when due, kind, payload), in due order.

    Built before the clock starts, so that a long run does not begin late and burst. Kinds: 0 an
    event packet (payload: cycle, index; published when its ms is over, its bytes made when due,
    as a 60 s stream at 10 Mev/s is 1.8 GB), 1 a frame, 2 odometry, 3 a command.
    """
    end_us = seconds * 1e6
    # The event stream runs on TAIL_US past the last frame, as a camera's does, so that the last
    # frame's window closes and every frame sent can be published.
    events_end_us = end_us + TAIL_US
    cycles = int(np.ceil(events_end_us / BLOCK_US))
    items: list[tuple[float, int, Any]] = []
    for cycle in range(cycles):
        for index, (start, _, _) in enumerate(stream.packets):
            if start + cycle * BLOCK_US - T0_US >= events_end_us:
                break
            items.append((start + cycle * BLOCK_US - T0_US + 1000, 0, (cycle, index)))
        for edge in stream.rising_us:
            t = int(edge) + cycle * BLOCK_US - T0_US
            if t < end_us:
                items.append((t + FRAME_LATENCY_US, 1, None))
    items += [(t_us + 2000, 2, None) for t_us in np.arange(0, events_end_us, 20_000)]
    items += [(t_us, 3, None) for t_us in np.arange(0, events_end_us, 50_000)]
    items.sort(key=lambda item: (item[0], item[1]))
    return items


def _play(
    stream: BlockStream,
    seconds: float,
    publishers: tuple[Any, ...],
    stall: tuple[float, float] | None = None,
) -> dict[str, Any]:
    """Publish the streams in real time; return counts and how late the publishing was.

    ``stall = (at_s, for_s)``: at ``at_s`` into the run every stream stops for ``for_s`` and then
    what was held is published as fast as it goes (a stalled camera driver), stamped when sent.
    """
    from geometry_msgs.msg import Twist  # noqa: PLC0415
    from nav_msgs.msg import Odometry  # noqa: PLC0415

    from enavi_msgs_py import typestore  # noqa: PLC0415
    from enavi_sync.codec.event_packet import serialize_event_packet  # noqa: PLC0415

    events_pub, image_pub, odom_pub, cmd_pub = publishers
    rng = np.random.default_rng(1)
    store = typestore()
    types = store.types
    images = []
    for _ in range(4):  # serialized once; each publish patches the stamp (bytes 4..11 of the CDR)
        image = types["sensor_msgs/msg/Image"](
            header=types["std_msgs/msg/Header"](
                stamp=types["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id="camera"
            ),
            height=1024,
            width=1280,
            encoding="bayer_rggb8",
            is_bigendian=0,
            step=1280,
            data=rng.integers(0, 256, 1280 * 1024, np.uint8),
        )
        images.append(bytearray(store.serialize_cdr(image, "sensor_msgs/msg/Image")))
    items = _schedule(stream, seconds)
    gc.collect()
    gc.freeze()  # the schedule's objects out of the collector's reach: no full-collection pauses
    start_wall_ns = time.time_ns() + 200_000_000
    late_ms: list[float] = []
    seq = frames = packets = 0
    stall_at_us = stall[0] * 1e6 if stall else float("inf")
    for due_us, kind, payload in items:
        due_ns = start_wall_ns + round(due_us * 1000)
        if due_us >= stall_at_us and stall is not None:
            time.sleep(stall[1])
            stall_at_us = float("inf")
        now = time.time_ns()
        if now < due_ns:
            time.sleep((due_ns - now) / 1e9)
        now = time.time_ns()
        late_ms.append((now - due_ns) / 1e6)
        if kind == 0:
            seq += 1
            events_pub.publish(
                serialize_event_packet(
                    stamp_ns=now,
                    frame_id="event_camera",
                    width=1280,
                    height=720,
                    seq=seq,
                    events=stream.packet(*payload),
                )
            )
            packets += 1
        elif kind == 1:
            raw = images[frames % len(images)]
            struct.pack_into("<iI", raw, 4, *divmod(now, 1_000_000_000))
            image_pub.publish(bytes(raw))
            frames += 1
        elif kind == 2:
            odom = Odometry()
            odom.header.stamp.sec, odom.header.stamp.nanosec = divmod(now, 1_000_000_000)
            odom.twist.twist.linear.x = 0.3 + 0.2 * np.sin(due_us / 1e6)
            odom.twist.twist.angular.z = 0.5 * np.cos(due_us / 1e6)
            odom_pub.publish(odom)
        else:
            command_message = Twist()
            command_message.linear.x = 0.3
            cmd_pub.publish(command_message)
    gc.unfreeze()
    return {
        "frames": frames,
        "packets": packets,
        "late_p99_ms": float(np.percentile(late_ms, 99)),
        "late_max_ms": float(np.max(late_ms)),
    }


# -- report -------------------------------------------------------------------------------------


def _report(
    offline: list[str],
    online: OnlineResult | None,
    stream: BlockStream | None,
    args: argparse.Namespace,
    load0: str,
) -> str:
    lines = [
        f"Machine: {_machine()}; load average (1/5 min) {load0} at the start, {load_average()} at the end.",
        "",
    ]
    if offline:
        lines += [
            "| bags | episode | episode s | frames | Mev/s | jobs | wall s | speed (x real time) "
            "| CPU s | episode s per CPU s | noise |",
            "|---|---|---|---|---|---|---|---|---|---|---|",
            *offline,
            "",
            f"Best of {args.repeat}; noise = median/best - 1; CPU s: the conversion's processor time "
            "(user + system; with --jobs 2 the worker processes'), the speed a machine with that "
            "much idle CPU would reach. Output 320x180; sim bags 640x360 events, "
            "400x320 rgb8; full resolution 1280x720 events, 1280x1024 bayer_rggb8 "
            + (f"({stream.bytes_per_event:.2f} bytes per event)." if stream else "."),
            "",
        ]
    if online is not None:
        p50, p99, worst = online.latency_ms
        lines += [
            "| online (1280x720 events, 1280x1024 bayer, 30.5 Hz) | value |",
            "|---|---|",
            f"| run | {online.seconds:g} s at {args.rate_mev:g} Mev/s, {online.packets_sent} "
            "packets; DDS profile "
            f"{Path(args.dds_profile).name if args.dds_profile else 'Fast DDS defaults'}"
            + (f"; every stream stalled {args.stall_s:g} s at {args.stall_at_s:g} s" if args.stall_s else "")
            + " |",
            f"| frames sent / observations published / received | {online.frames_sent} / "
            f"{online.published} / "
            f"{online.received} |",
            f"| latency from the last needed input to publishing: p50 / p99 / max | {p50:.2f} / "
            f"**{p99:.2f}** / "
            f"{worst:.2f} ms |",
            f"| repairs reported | dropped {online.diagnostics.get('dropped_frames', '?')}, interpolated "
            f"{online.diagnostics.get('interpolated_triggers', '?')}, relocks "
            f"{online.diagnostics.get('latency_relocks', '?')}, late odometry "
            f"{online.diagnostics.get('late_odometry_frames', '?')}, restarts "
            f"{online.diagnostics.get('restarts', '?')} |",
            f"| frames pending in the node at the end / duplicates / host-time windows | "
            f"{online.diagnostics.get('pending_frames', '?')} / "
            f"{online.diagnostics.get('duplicate_frames', '?')} / "
            f"{online.diagnostics.get('host_time_windows', '?')} |",
            f"| messages taken by the node: events / images / odometry / commands | "
            f"{online.diagnostics.get('received_events', '?')} / "
            f"{online.diagnostics.get('received_image', '?')} / "
            f"{online.diagnostics.get('received_odom', '?')} / "
            f"{online.diagnostics.get('received_commands', '?')} |",
            f"| node CPU | {online.node_cpu_percent:.0f} % of one core |",
            f"| player lateness p99 / max | {online.player_late_ms_p99:.2f} / "
            f"{online.player_late_ms_max:.2f} ms |",
            "",
        ]
    return "\n".join(lines)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="enavi-bench sync", description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--sim-bags", type=Path, help="enavi-sim episodes to convert (default: made in --work)"
    )
    parser.add_argument(
        "--work", type=Path, help="folder for made bags and outputs (default: a temporary one)"
    )
    parser.add_argument("--repeat", type=int, default=3, help="timed rounds; the best counts")
    parser.add_argument("--full-seconds", type=float, default=4.0, help="length of the full-resolution bag")
    parser.add_argument("--online-seconds", type=float, default=60.0, help="length of the online run")
    parser.add_argument("--rate-mev", type=float, default=10.0, help="full-resolution event rate, Mev/s")
    parser.add_argument("--skip", nargs="*", default=[], choices=("offline", "full", "online"))
    parser.add_argument(
        "--dds-profile",
        default=str(DEFAULT_DDS_PROFILE),
        help="Fast DDS profile for the online run ('' for Fast DDS's defaults)",
    )
    parser.add_argument(
        "--stall-s",
        type=float,
        default=0.0,
        help="online: stop every stream once for this long, then burst (a stalled driver)",
    )
    parser.add_argument("--stall-at-s", type=float, default=20.0, help="online: when the stall starts")
    parser.add_argument("--output", type=Path, help="also write the report to this file")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --output")
    return parser


@command("enavi-bench sync")
def main(argv: list[str] | None = None) -> int:
    """Run the sync benchmarks and print their Markdown report."""
    args = _parser().parse_args(argv)
    if args.repeat < 1 or args.online_seconds <= 0 or args.full_seconds <= 0 or args.rate_mev <= 0:
        msg = "--repeat, --online-seconds, --full-seconds and --rate-mev must be positive"
        raise EnaviError(msg)
    if args.stall_s < 0 or not 0 <= args.stall_at_s < args.online_seconds:
        msg = "--stall-s must be >= 0 and --stall-at-s within the online run"
        raise EnaviError(msg)
    load0 = load_average()
    temporary = None
    if args.work is None:
        temporary = tempfile.TemporaryDirectory(prefix="enavi-bench-sync-")
        args.work = Path(temporary.name)
    args.work.mkdir(parents=True, exist_ok=True)
    try:
        offline: list[str] = []
        if "offline" not in args.skip:
            offline += _offline_rows(
                _sim_bags(args.work, args.sim_bags), args.work, args.repeat, "enavi-sim demo"
            )
        stream = None
        if "full" not in args.skip or "online" not in args.skip:
            stream = BlockStream.moving_scene(
                rate_ev_per_s=args.rate_mev * 1e6,
                t0_us=T0_US,
                block_us=BLOCK_US,
                trigger_period_us=TRIGGER_PERIOD_US,
            )
        if "full" not in args.skip:
            assert stream is not None
            bag = _full_resolution_bag(args.work, args.full_seconds, args.rate_mev, stream)
            offline += _offline_rows(bag, args.work, args.repeat, "full resolution")
        online = None
        if "online" not in args.skip:
            assert stream is not None
            profile = None if args.dds_profile in (None, "") else Path(args.dds_profile)
            stall = (args.stall_at_s, args.stall_s) if args.stall_s > 0 else None
            online = _online(args.online_seconds, args.rate_mev, stream, profile, stall)
        report = _report(offline, online, stream, args, load0)
    finally:
        if temporary is not None:
            temporary.cleanup()
    print(report)
    if args.output is not None:
        with atomic_output(args.output, overwrite=args.overwrite) as path:
            path.write_text(report + "\n", encoding="utf-8")
    return 0
