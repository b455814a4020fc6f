"""``enavi-bench sim``: how fast the synthetic world runs, in simulated seconds per wall second.

::

    enavi-bench sim [--presets smoke demo study] [--sample 2] [--seconds S] [--no-command]
                    [--sizes 320x180 640x360 1280x720] [--size-seconds 3] [--node-seconds 5]
                    [--threads 1] [--work DIR] [--output FILE] [--overwrite]

Three measurements, printed as Markdown tables with the machine and its load average (1/5 min)
before and after:

- **presets**, at their default sizes (640x360 events, 400x320 RGB): ``smoke`` is written whole,
  exactly as ``enavi-sim --preset smoke`` writes it (its wall time is the "smoke under 30 s"
  figure); of ``demo`` and ``study``, ``--sample`` person episodes (the first of each lighting,
  so normal and low light both count) and the first calibration episode are written at the
  preset's episode durations (``--seconds`` caps them), and the whole preset's wall time is
  projected from the measured speed. Unless ``--no-command`` (or ``--seconds``), ``enavi-sim
  --preset smoke`` is also timed as a fresh process, imports and numba's cache included.
- **sizes**: one normal-light ``office_a`` P1 S1 episode of ``--size-seconds`` per event-sensor
  size in ``--sizes`` (RGB at the default 400x320), to show how the cost scales with pixels.
- **closed loop**: ``enavi-sim-node`` in this process (a private ROS context on its own domain,
  nobody subscribed), as fast as possible, for ``--node-seconds`` of simulated time (0 skips it).

Speed is simulated time over wall time; CPU seconds per simulated second (the process's CPU
time, all threads) is the figure that does not depend on what else the machine is doing, and
1 / (CPU-s per sim-s) is the speed this process would reach on an idle core. A short warm-up
episode runs first, so that imports and first calls are not charged to the first row. Episodes
are written into ``--work`` (default: a temporary folder, removed at the end).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

from benchmarks.machine import cpu_model, load_average
from enavi_common.cli import atomic_output
from enavi_sim.cli import parse_size
from enavi_sim.config import EpisodeSpec, SimError, WorldConfig, preset
from enavi_sim.episode import EpisodeResult, write_episode
from enavi_sim.runtime import set_threads

__all__ = ["TimedRun", "main"]

DEFAULT_SIZES = ("320x180", "640x360", "1280x720")
_CLI = "import sys; from enavi_sim.cli import main; sys.exit(main())"
_DOMAIN_BASE = 150


@dataclasses.dataclass(frozen=True)
class TimedRun:
    """What one row of the report measured.

    Attributes:
        label: the row's name.
        event_size: event sensor WxH.
        rgb_size: RGB WxH.
        episodes: episodes written.
        sim_s: simulated seconds.
        wall_s: wall-clock seconds.
        cpu_s: process CPU seconds.
        events: CD events simulated.
        bag_bytes: bytes of the bags' storage files.
    """

    label: str
    event_size: str
    rgb_size: str
    episodes: int
    sim_s: float
    wall_s: float
    cpu_s: float
    events: int
    bag_bytes: int

    @property
    def speed(self) -> float:
        """Simulated seconds per wall second."""
        return self.sim_s / max(self.wall_s, 1e-9)

    @property
    def cpu_per_sim_s(self) -> float:
        """Process CPU seconds per simulated second."""
        return self.cpu_s / max(self.sim_s, 1e-9)


def _sizes(config: WorldConfig) -> tuple[str, str]:
    return f"{config.event_width}x{config.event_height}", f"{config.rgb_width}x{config.rgb_height}"


def _write(label: str, config: WorldConfig, specs: Sequence[EpisodeSpec], work: Path) -> TimedRun:
    folder = work / label.replace(" ", "_")
    folder.mkdir(parents=True, exist_ok=True)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    results: list[EpisodeResult] = [
        write_episode(config, spec, folder / spec.name, overwrite=True) for spec in specs
    ]
    wall_s, cpu_s = time.perf_counter() - wall0, time.process_time() - cpu0
    event_size, rgb_size = _sizes(config)
    return TimedRun(
        label=label,
        event_size=event_size,
        rgb_size=rgb_size,
        episodes=len(results),
        sim_s=sum(r.duration_s for r in results),
        wall_s=wall_s,
        cpu_s=cpu_s,
        events=sum(r.events for r in results),
        bag_bytes=sum(r.bytes for r in results),
    )


def _sample(name: str, count: int, seconds: float | None) -> tuple[list[EpisodeSpec], list[EpisodeSpec]]:
    """(episodes to time, the whole preset) for preset ``name``."""
    whole = preset(name)
    if name == "smoke":
        chosen = whole
    else:
        people = [s for s in whole if not s.calibration]
        by_light: list[EpisodeSpec] = []
        for lighting in ("normal", "low"):
            by_light += [s for s in people if s.lighting == lighting][: (count + 1) // 2]
        by_light = sorted(by_light, key=lambda s: s.index)[:count]
        chosen = by_light + [s for s in whole if s.calibration][:1]
    if seconds is not None:
        chosen = [dataclasses.replace(s, duration_s=min(s.duration_s, seconds)) for s in chosen]
    return chosen, whole


def _node_run(seconds: float, threads: int) -> TimedRun:
    import rclpy  # noqa: PLC0415 - only this row needs ROS
    from rclpy.executors import SingleThreadedExecutor  # noqa: PLC0415

    from enavi_sim.node import SimNode  # noqa: PLC0415

    context = rclpy.context.Context()
    rclpy.init(context=context, domain_id=_DOMAIN_BASE + os.getpid() % 80)
    try:
        node = SimNode(context=context, parameter_overrides={"duration_s": seconds, "threads": threads})
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        wall0, cpu0 = time.perf_counter(), time.process_time()
        while not node.finished:
            executor.spin_once(timeout_sec=0.1)
        wall_s, cpu_s = time.perf_counter() - wall0, time.process_time() - cpu0
        event_size, rgb_size = _sizes(node.world.config)
        events = node.world.events_total
        executor.remove_node(node)
        node.destroy_node()
    finally:
        context.try_shutdown()
    return TimedRun(
        "enavi-sim-node (closed loop)", event_size, rgb_size, 1, seconds, wall_s, cpu_s, events, 0
    )


def _row(run: TimedRun, *extra: str) -> str:
    cells = [
        run.label,
        run.event_size,
        run.rgb_size,
        str(run.episodes),
        f"{run.sim_s:.1f}",
        f"{run.wall_s:.1f}",
        f"**{run.speed:.2f}**",
        f"{run.cpu_per_sim_s:.2f}",
        f"{1.0 / max(run.cpu_per_sim_s, 1e-9):.2f}",
        f"{run.events / max(run.sim_s, 1e-9) / 1e6:.2f}",
        *extra,
    ]
    return "| " + " | ".join(cells) + " |"


_HEADER = (
    "| run | events px | RGB px | episodes | sim s | wall s | sim-s per wall-s | CPU-s per sim-s "
    "| sim-s per CPU-s | Mev per sim-s |"
)


def _size_config(text: str) -> WorldConfig:
    width, height = parse_size(text, "--sizes")
    return dataclasses.replace(WorldConfig(), event_width=width, event_height=height)


def _smoke_command_s(out: Path, threads: int) -> float:
    """Wall time of ``enavi-sim --preset smoke`` in a fresh process (imports included)."""
    started = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-c", _CLI, "--preset", "smoke", "--out", str(out), "--threads", str(threads)],
        capture_output=True,
        text=True,
        check=False,
    )
    if done.returncode != 0:
        msg = f"enavi-sim --preset smoke failed: {done.stderr.strip().splitlines()[-1:]}"
        raise SimError(msg)
    return time.perf_counter() - started


def _report(
    args: argparse.Namespace,
    load_before: str,
    preset_lines: list[str],
    size_lines: list[str],
    command_s: float | None,
) -> str:
    report = [
        f"Machine: {cpu_model()}, {os.cpu_count()} CPUs, Python {platform.python_version()}; "
        f"{args.threads} compute thread(s); load average (1/5 min) {load_before} before, "
        f"{load_average()} after.",
        "",
    ]
    if preset_lines:
        report += [
            "Presets at their default sizes (person episodes sampled per lighting, plus one calibration "
            "episode):",
            "",
            _HEADER + " whole preset: episodes | sim s | wall s |",
            "|" + "---|" * 13,
            *preset_lines,
            "",
        ]
    if command_s is not None:
        report += [
            f"`enavi-sim --preset smoke` as a command (fresh process, imports included): {command_s:.1f} s.",
            "",
        ]
    if size_lines:
        report += [
            f"Event-sensor sizes ({args.size_seconds:g} s, office_a P1 S1, normal light) "
            "and the closed loop:",
            "",
            _HEADER,
            "|" + "---|" * 10,
            *size_lines,
            "",
        ]
    return "\n".join(report).rstrip() + "\n"


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="enavi-bench sim", description="Synthetic world speed: simulated seconds per wall second."
    )
    parser.add_argument("--presets", nargs="+", default=["smoke", "demo", "study"], help="presets to time")
    parser.add_argument("--sample", type=int, default=2, help="person episodes timed of demo and study")
    parser.add_argument("--seconds", type=float, default=None, help="cap on each timed episode's duration")
    parser.add_argument(
        "--sizes", nargs="*", default=list(DEFAULT_SIZES), help="event sizes for the size table"
    )
    parser.add_argument("--size-seconds", type=float, default=3.0, help="episode length per size")
    parser.add_argument(
        "--node-seconds", type=float, default=5.0, help="closed-loop simulated seconds (0: skip)"
    )
    parser.add_argument("--threads", type=int, default=1, help="compute threads")
    parser.add_argument(
        "--no-command", action="store_true", help="skip timing enavi-sim --preset smoke as a fresh process"
    )
    parser.add_argument(
        "--work", type=Path, default=None, help="folder for the episodes (default: temporary)"
    )
    parser.add_argument("--output", type=Path, default=None, help="also write the report to this file")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --output")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the simulator benchmark and print its Markdown report.

    Args:
        argv: arguments without the program name (``--help`` lists them).

    Returns:
        0 on success.

    Raises:
        SimError: an unknown preset, a bad size or count.
    """
    args = _parser().parse_args(argv)
    if args.sample < 1 or args.threads < 1:
        msg = f"--sample and --threads must be at least 1 (got {args.sample}, {args.threads})"
        raise SimError(msg)
    if args.node_seconds != 0 and not 0.2 <= args.node_seconds <= 3600:
        msg = f"--node-seconds must be 0 (skip) or in [0.2, 3600], got {args.node_seconds}"
        raise SimError(msg)
    samples = {name: _sample(name, args.sample, args.seconds) for name in args.presets}
    size_configs = [_size_config(text) for text in args.sizes]
    size_spec = EpisodeSpec(
        name="office_a-P1-S1-normal-000",
        map="office_a",
        path="P1",
        subject="S1",
        lighting="normal",
        duration_s=args.size_seconds,
        seed=0,
    )
    set_threads(args.threads)
    load_before = load_average()
    temporary = None
    if args.work is None:
        temporary = tempfile.TemporaryDirectory(prefix="enavi-bench-sim-")
        args.work = Path(temporary.name)
    progress = sys.stderr
    preset_lines, size_lines = [], []
    command_s = None
    try:
        # numba's cache, imports and first calls are paid here, not by the first timed row
        _write("warm-up", _size_config("160x90"), [dataclasses.replace(size_spec, duration_s=0.3)], args.work)
        if "smoke" in samples and args.seconds is None and not args.no_command:
            print("enavi-bench sim: enavi-sim --preset smoke as a fresh process ...", file=progress)
            command_s = _smoke_command_s(args.work / "smoke-command", args.threads)
        for name, (chosen, whole) in samples.items():
            print(f"enavi-bench sim: {name}: {len(chosen)} episodes ...", file=progress)
            run = _write(name if name == "smoke" else f"{name} (sample)", WorldConfig(), chosen, args.work)
            whole_sim_s = sum(s.duration_s for s in whole)
            if name == "smoke" and args.seconds is None:
                whole_wall = f"{run.wall_s:.1f} (measured)"
            else:
                whole_wall = f"{whole_sim_s / run.speed:.0f} (projected)"
            preset_lines.append(_row(run, str(len(whole)), f"{whole_sim_s:.0f}", whole_wall))
        for config in size_configs:
            print(f"enavi-bench sim: events {_sizes(config)[0]} ...", file=progress)
            size_lines.append(_row(_write(f"size {_sizes(config)[0]}", config, [size_spec], args.work)))
        if args.node_seconds > 0:
            print(f"enavi-bench sim: enavi-sim-node, {args.node_seconds:g} s ...", file=progress)
            size_lines.append(_row(_node_run(args.node_seconds, args.threads)))
    finally:
        if temporary is not None:
            temporary.cleanup()
    report = _report(args, load_before, preset_lines, size_lines, command_s)
    text = report
    print(text, end="")
    if args.output is not None:
        with atomic_output(args.output, overwrite=args.overwrite) as path:
            path.write_text(text, encoding="utf-8")
    return 0
