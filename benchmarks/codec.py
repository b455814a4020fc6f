"""``enavi-bench codec``: the EVT 3.0 codec against the ``evt3`` package (Rust), on one core.

Two streams, the same bytes for both decoders:

- the real recording ``evt3/event_camera_py_test_events_1`` (Gen3.1 640x480, 517 driver packets,
  low event rate: ~6.5 bytes per event, no vectors);
- a synthetic 1280x720 stream of ~20 M events at 10 Mev/s made by
  :func:`enavi_testing.evt3_streams.synthetic_stream` and :class:`enavi_sync.codec.evt3_encoder.Evt3Encoder`
  (~3 bytes per event: EVK4-like words with vector groups, ERC counters, a 30 Hz trigger and the
  24-bit wrap inside).

Rows: decode to arrays, whole buffer (ours ``Evt3Decoder.feed`` vs ``evt3.decode_bytes``) and
packet by packet (vs ``evt3.Decoder.feed``); the fused decode into a 2-channel histogram (ours
``Evt3Decoder.decode_window`` vs ``evt3.decode_bytes`` + ``np.bincount`` into the same
histogram), binned and at full resolution; windowed at the trigger's rising edges as the sync
uses it; our trigger scan, encoder and packetizer alone. Each timing is the best of
``--repeat`` rounds of the process's CPU time (``--clock cpu``, the default: on a loaded machine
the time spent waiting for the CPU is left out; ``--clock wall`` measures wall time); the
rounds interleave all candidates so that load from other processes hits them alike, and the
noise column gives median/best - 1 of the slower side. The process
pins itself to one CPU (and sets ``NUMBA_NUM_THREADS`` / ``RAYON_NUM_THREADS`` to 1) before
importing either decoder. Cold start: the first call in a fresh process, with an empty numba
cache (compiling every kernel used) and with the cache that compile left.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from benchmarks.machine import cpu_model
from enavi_common.cli import EnaviError, atomic_output, command

__all__ = ["main"]

# The real recording ships with the repository's tests (tests/data/README.md: origin and licence);
# an installed copy without the repository next to it needs --bag.
REAL_BAG_RELATIVE = Path("tests") / "data" / "evt3" / "event_camera_py_test_events_1"


def _pin_one_core() -> str:
    """Run on one CPU from here on; returns which, for the report."""
    os.environ["NUMBA_NUM_THREADS"] = "1"
    os.environ["RAYON_NUM_THREADS"] = "1"
    if hasattr(os, "sched_getaffinity"):
        cpu = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpu})
        return f"CPU {cpu}"
    return "unpinned"


@dataclass
class _Row:
    stream: str
    task: str
    events: int
    ours: Callable[[], object]
    theirs: Callable[[], object] | None = None
    ours_times: list[float] | None = None
    theirs_times: list[float] | None = None


_CLOCKS: dict[str, Callable[[], float]] = {"cpu": time.process_time, "wall": time.perf_counter}
_CLOCK_WORDS = {
    "cpu": "CPU time of this process (`time.process_time`: time spent waiting for the CPU on a "
    "loaded machine is left out)",
    "wall": "wall-clock time (`time.perf_counter`)",
}


def _time_rounds(rows: Sequence[_Row], repeat: int, clock: Callable[[], float] = time.perf_counter) -> None:
    for row in rows:
        row.ours()  # warm: compile or load kernels, fault pages in
        if row.theirs is not None:
            row.theirs()
        row.ours_times = []
        row.theirs_times = []
    for _ in range(repeat):
        for row in rows:
            for side in ("ours", "theirs"):
                function = getattr(row, side)
                if function is None:
                    continue
                start = clock()
                function()
                getattr(row, f"{side}_times").append(clock() - start)


def _rate(events: int, times: list[float] | None) -> float:
    return events / min(times) / 1e6 if times else float("nan")


def _noise(times: list[float] | None) -> float:
    return statistics.median(times) / min(times) - 1 if times else 0.0


def _table(rows: Sequence[_Row]) -> str:
    lines = [
        "| stream | task | ours Mev/s | evt3 Mev/s | ours / evt3 | noise |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for row in rows:
        ours = _rate(row.events, row.ours_times)
        noise = max(_noise(row.ours_times), _noise(row.theirs_times))
        if row.theirs is None:
            lines.append(f"| {row.stream} | {row.task} | {ours:.1f} | - | - | {noise:.0%} |")
        else:
            theirs = _rate(row.events, row.theirs_times)
            ratio = ours / theirs
            lines.append(
                f"| {row.stream} | {row.task} | {ours:.1f} | {theirs:.1f} | {ratio:.2f}x | {noise:.0%} |"
            )
    return "\n".join(lines)


def _find_real_bag(explicit: Path | None) -> Path:
    if explicit is not None:
        candidates = [explicit]
    else:
        here = Path(__file__).resolve().parent
        candidates = [parent / REAL_BAG_RELATIVE for parent in here.parents]
    for candidate in candidates:
        if (candidate / "metadata.yaml").is_file():
            return candidate
    msg = f"real EVT3 bag not found (looked at {candidates[0]}); pass --bag"
    raise EnaviError(msg)


def _real_packets(bag: Path) -> tuple[list[bytes], int, int]:
    from rosbags.rosbag2 import Reader  # noqa: PLC0415

    from enavi_msgs_py import typestore  # noqa: PLC0415

    store = typestore()
    packets: list[bytes] = []
    width = height = 0
    with Reader(bag) as reader:
        for connection, _, raw in reader.messages():
            if connection.msgtype != "event_camera_msgs/msg/EventPacket":
                continue
            message: Any = store.deserialize_cdr(raw, connection.msgtype)
            width, height = int(message.width), int(message.height)
            packets.append(bytes(message.events))
    if not packets:
        msg = f"{bag}: no EventPacket messages"
        raise EnaviError(msg)
    return packets, width, height


def _rows_for_stream(
    name: str,
    packets: list[bytes],
    size: tuple[int, int],
    binning: int,
    evt3: Any,
    *,
    full_resolution: bool,
) -> list[_Row]:
    from enavi_sync.codec.evt3 import Evt3Decoder  # noqa: PLC0415
    from enavi_sync.codec.pixel_map import PixelMap  # noqa: PLC0415

    width, height = size
    whole = b"".join(packets)
    cd, _ = Evt3Decoder(width, height).feed(whole)
    n = int(cd.size)
    out_w, out_h = width // binning, height // binning
    binned = PixelMap.binned(width, height, out_w, out_h)
    histogram = np.zeros((out_h, out_w, 2), dtype=np.uint16)

    def ours_whole() -> object:
        return Evt3Decoder(width, height).feed(whole)

    def theirs_whole() -> object:
        return evt3.decode_bytes(whole, sensor_width=width, sensor_height=height)

    def ours_packets() -> object:
        decoder = Evt3Decoder(width, height)
        return [decoder.feed(packet) for packet in packets]

    def theirs_packets() -> object:
        decoder = evt3.Decoder(sensor_width=width, sensor_height=height)
        return [decoder.feed(packet) for packet in packets]

    def ours_fused(pixel_map: PixelMap, target: npt.NDArray[np.uint16]) -> Callable[[], object]:
        def run() -> object:
            target.fill(0)
            return Evt3Decoder(width, height).decode_window(target, pixel_map, data=whole)

        return run

    def theirs_fused(factor: int, target: npt.NDArray[np.uint16]) -> Callable[[], object]:
        cells = target.size

        def run() -> object:
            events = evt3.decode_bytes(whole, sensor_width=width, sensor_height=height)
            out_width = width // factor
            index = (events.y.astype(np.intp) // factor * out_width + events.x // factor) * 2 + (1 - events.p)
            counts = np.bincount(index, minlength=cells)
            np.copyto(target.reshape(-1), np.minimum(counts, 65535), casting="unsafe")
            return target

        return run

    def ours_windows() -> object:
        decoder = Evt3Decoder(width, height)
        for packet in packets:
            decoder.push(packet)
        windows = 0
        while True:
            histogram.fill(0)
            result = decoder.decode_window(histogram, binned, end_at_edge="rising")
            windows += 1
            if not result.complete:
                return windows

    def ours_scan() -> object:
        decoder = Evt3Decoder(width, height)
        return [decoder.scan_triggers(packet) for packet in packets]

    label = f"{name} ({width}x{height}, {n / 1e6:.2f} M ev, {len(whole) / n:.1f} B/ev)"
    rows = [
        _Row(label, "decode to arrays, whole buffer", n, ours_whole, theirs_whole),
        _Row(label, f"decode to arrays, {len(packets)} packets", n, ours_packets, theirs_packets),
        _Row(
            label,
            f"fused histogram {out_w}x{out_h} (evt3: + np.bincount)",
            n,
            ours_fused(binned, histogram),
            theirs_fused(binning, histogram),
        ),
    ]
    if full_resolution:
        full = np.zeros((height, width, 2), dtype=np.uint16)
        rows.append(
            _Row(
                label,
                f"fused histogram {width}x{height} (evt3: + np.bincount)",
                n,
                ours_fused(PixelMap.binned(width, height, width, height), full),
                theirs_fused(1, full),
            )
        )
    rows.append(_Row(label, f"fused {out_w}x{out_h}, one window per rising trigger edge", n, ours_windows))
    rows.append(_Row(label, "trigger scan (time and EXT_TRIGGER only), packets", n, ours_scan))
    return rows


def _cold_start_s(packet: bytes, width: int, height: int) -> tuple[float, float]:
    """First-call seconds in fresh processes: with an empty numba cache, then with that cache."""
    script = (
        "import time, sys\n"
        "t0 = time.perf_counter()\n"
        "import numpy as np\n"
        "from enavi_sync.codec.evt3 import Evt3Decoder\n"
        "from enavi_sync.codec.pixel_map import PixelMap\n"
        "data = sys.stdin.buffer.read()\n"
        f"d = Evt3Decoder({width}, {height})\n"
        "d.feed(data); d.scan_triggers(data)\n"
        f"h = np.zeros(({height}, {width}, 2), np.uint16)\n"
        f"d.decode_window(h, PixelMap.binned({width}, {height}, {width}, {height}), data=data)\n"
        "print(time.perf_counter() - t0)\n"
    )
    with tempfile.TemporaryDirectory(prefix="enavi-numba-cache-") as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        times = []
        for _ in range(2):
            done = subprocess.run(
                [sys.executable, "-c", script],
                input=packet,
                env=env,
                capture_output=True,
                check=True,
                timeout=600,
            )
            times.append(float(done.stdout.decode().strip().splitlines()[-1]))
    return times[0], times[1]


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="enavi-bench codec", description=__doc__.split("\n\n")[0])
    parser.add_argument("--events", type=int, default=20_000_000, help="synthetic stream size (default 20 M)")
    parser.add_argument("--repeat", type=int, default=5, help="timed rounds; the best counts (default 5)")
    parser.add_argument(
        "--bag", type=Path, default=None, help="the real EVT3 bag (default: the repository's tests/data)"
    )
    parser.add_argument("--seed", type=int, default=0, help="synthetic stream seed")
    parser.add_argument(
        "--clock",
        choices=sorted(_CLOCKS),
        default="cpu",
        help="what a timing measures: the process's CPU time (default: steady on a loaded machine) "
        "or wall time",
    )
    parser.add_argument("--no-cold-start", action="store_true", help="skip the cold-start subprocesses")
    parser.add_argument("--output", type=Path, default=None, help="also write the report to this file")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --output")
    return parser


@command("enavi-bench codec")
def main(argv: list[str] | None = None) -> int:
    """Run the codec benchmark and print its Markdown report.

    Args:
        argv: arguments without the program name (``--help`` lists them).

    Returns:
        0 on success.
    """
    args = _parser().parse_args(argv)
    if args.events < 1000 or args.repeat < 1:
        raise EnaviError(f"--events must be >= 1000 and --repeat >= 1 (got {args.events}, {args.repeat})")
    pinned = _pin_one_core()
    load_at_start = os.getloadavg()[0]
    try:
        import evt3  # noqa: PLC0415  (after pinning: its thread pool must see one CPU)
    except ImportError:
        raise EnaviError("the evt3 package is missing: pip install -e '.[dev]'") from None
    from enavi_sync.codec.evt3_encoder import Evt3Encoder  # noqa: PLC0415
    from enavi_testing.evt3_streams import split_packets, synthetic_stream  # noqa: PLC0415

    bag = _find_real_bag(args.bag)
    real_packets, real_width, real_height = _real_packets(bag)
    progress = sys.stderr
    print(f"enavi-bench codec: real bag {bag.name}: {len(real_packets)} packets", file=progress)
    start = time.perf_counter()
    cd, triggers = synthetic_stream(args.events, seed=args.seed)
    made_s = time.perf_counter() - start
    clock = _CLOCKS[args.clock]
    encode_times = []
    for _ in range(max(1, min(args.repeat, 3))):
        start = clock()
        stream = Evt3Encoder(erc_counters=True).encode(cd, triggers)
        encode_times.append(clock() - start)
    start = clock()
    synthetic_packets = [packet.data for packet in split_packets(stream, 1000)]
    packetize_s = clock() - start
    n_synthetic = int(cd.size)
    del cd
    print(
        f"enavi-bench codec: synthetic stream: {n_synthetic} events, {len(stream) / 1e6:.1f} MB, "
        f"{len(synthetic_packets)} packets (made in {made_s:.1f} s); timing {args.repeat} rounds",
        file=progress,
    )
    rows = _rows_for_stream(
        "real bag", real_packets, (real_width, real_height), 2, evt3, full_resolution=False
    )
    rows += _rows_for_stream("synthetic", synthetic_packets, (1280, 720), 4, evt3, full_resolution=True)
    _time_rounds(rows, args.repeat, clock)
    cold = None if args.no_cold_start else _cold_start_s(real_packets[0], real_width, real_height)
    versions = f"numpy {np.__version__}, numba {_version('numba')}, evt3 {_version('evt3')}"
    report = [
        f"Machine: {cpu_model()}, one core ({pinned}); Python {platform.python_version()}, {versions}; "
        f"load average {load_at_start:.1f} at the start, {os.getloadavg()[0]:.1f} at the end.",
        f"Timings: {_CLOCK_WORDS[args.clock]}, best of {args.repeat} rounds.",
        "",
        _table(rows),
        "",
        f"Encoder (synthetic stream, EVK4-like words with ERC counters): "
        f"{n_synthetic / min(encode_times) / 1e6:.1f} Mev/s; "
        f"packetizer (1 ms packets): {len(stream) / packetize_s / 1e6:.0f} MB/s.",
    ]
    report += _scan_against_feed(rows)
    report.append(_per_window(rows[0].stream, rows, (real_height // 2, real_width // 2), args.repeat, clock))
    if cold is not None:
        report.append(
            f"Cold start (fresh process: import + first feed, scan and histogram): {cold[0]:.1f} s "
            f"with an empty numba cache (compiling), {cold[1]:.2f} s with the cache."
        )
    text = "\n".join(report)
    print(text)
    if args.output is not None:
        with atomic_output(args.output, overwrite=args.overwrite) as temporary:
            temporary.write_text(text + "\n", encoding="utf-8")
    return 0


def _scan_against_feed(rows: Sequence[_Row]) -> list[str]:
    """One line per stream: the trigger scan's time over the same packets against ``feed``'s."""
    lines = []
    for stream in dict.fromkeys(row.stream for row in rows):
        of_stream = {row.task.split(",")[0]: row for row in rows if row.stream == stream}
        fed = next(
            row
            for row in rows
            if row.stream == stream
            and row.task.startswith("decode to arrays, ")
            and row.task.endswith(" packets")
        )
        scan = of_stream.get("trigger scan (time and EXT_TRIGGER only)")
        if scan is None or not fed.ours_times or not scan.ours_times:
            continue
        ratio = min(fed.ours_times) / min(scan.ours_times)
        lines.append(
            f"Trigger scan, {stream.partition(' (')[0]}: {ratio:.1f}x cheaper than decoding the same "
            f"packets to arrays (`feed`)."
        )
    return lines


def _per_window(
    stream: str, rows: Sequence[_Row], binned_size: tuple[int, int], repeat: int, clock: Callable[[], float]
) -> str:
    """The windowed row of ``stream`` per window, and the share of zeroing its histogram."""
    row = next(row for row in rows if row.stream == stream and "one window per" in row.task)
    windows = row.ours()  # the windowed run returns how many windows it made
    assert isinstance(windows, int)
    histogram = np.zeros((*binned_size, 2), dtype=np.uint16)
    fill_times = []
    for _ in range(repeat):
        start = clock()
        for _ in range(windows):
            histogram.fill(0)
        fill_times.append(clock() - start)
    assert row.ours_times
    return (
        f"Windows at each rising edge, {stream.partition(' (')[0]}: {windows} windows, "
        f"{min(row.ours_times) / windows * 1e6:.1f} µs each, of which "
        f"{min(fill_times) / windows * 1e6:.1f} µs is zeroing the {binned_size[1]}x{binned_size[0]} "
        "histogram before each window."
    )


def _version(package: str) -> str:
    from importlib.metadata import PackageNotFoundError, version  # noqa: PLC0415

    try:
        return version(package)
    except PackageNotFoundError:
        return "not installed"
