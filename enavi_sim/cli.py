"""``enavi-sim``: synthetic eNavi episodes written as the robot's rosbag2 folders.

Usage::

    enavi-sim --preset smoke|demo|study --out DIR [--seed N] [--storage mcap|sqlite3] [--overwrite]
              [--map M ...] [--path P ...] [--subject S ...] [--light normal|low ...]
              [--duration-s X] [--episodes N] [--calibration N] [--starts origin|spread]
              [--event-size WxH] [--rgb-size WxH]
              [--drop-frames N] [--drop-packets FRACTION] [--no-trigger-line]
              [--threads N] [--progress]

A preset names a set of episodes; explicit choices replace the preset's own (``--map office_a
--light low`` keeps the preset's paths and subjects). Each episode is written into a temporary
folder and renamed into place when complete; ``DIR/enavi_sim.yaml`` (the run's resolved
configuration and per-episode results) is written last. An existing non-empty DIR is refused
unless ``--overwrite`` (which replaces the episodes of the same names and the run file, and
leaves anything else in DIR alone).
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import sys
import time
from pathlib import Path
from typing import Any

import yaml

from enavi_common.cli import atomic_output, command
from enavi_sim.config import LIGHTINGS, PRESETS, STARTS, FaultSpec, SimError, WorldConfig, preset
from enavi_sim.episode import STORAGES, EpisodeResult, write_episode
from enavi_sim.maps import MAP_NAMES, PATH_NAMES
from enavi_sim.person import SUBJECTS
from enavi_sim.runtime import set_threads

__all__ = ["RUN_FILE", "main", "parse_size"]

RUN_FILE = "enavi_sim.yaml"
"""The run's record, written last into the output folder."""


def parse_size(text: str, what: str) -> tuple[int, int]:
    """``"640x360"`` -> (640, 360).

    Raises:
        SimError: not WIDTHxHEIGHT with positive integers.
    """
    match = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if match is None:
        msg = f"{what} {text!r}: expected WIDTHxHEIGHT, e.g. 640x360"
        raise SimError(msg)
    return int(match.group(1)), int(match.group(2))


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="enavi-sim",
        description="Write synthetic eNavi episodes (rosbag2 folders with the robot's topics and sidecars).",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--preset", required=True, help=f"episode set: {', '.join(PRESETS)}")
    parser.add_argument("--out", required=True, type=Path, help="output folder (one subfolder per episode)")
    parser.add_argument("--seed", type=int, default=0, help="run seed; same seed, same bytes")
    parser.add_argument("--storage", default="mcap", help=f"bag storage: {', '.join(STORAGES)}")
    parser.add_argument("--overwrite", action="store_true", help="replace episodes that exist in --out")
    parser.add_argument("--map", nargs="+", dest="maps", metavar="MAP", help=f"maps: {', '.join(MAP_NAMES)}")
    parser.add_argument(
        "--path", nargs="+", dest="paths", metavar="PATH", help=f"person paths: {', '.join(PATH_NAMES)}"
    )
    parser.add_argument(
        "--subject", nargs="+", dest="subjects", metavar="S", help=f"subjects: {', '.join(SUBJECTS)}"
    )
    parser.add_argument(
        "--light", nargs="+", dest="lights", metavar="LIGHT", help=f"lighting: {', '.join(LIGHTINGS)}"
    )
    parser.add_argument("--duration-s", type=float, help="seconds per episode (preset's default otherwise)")
    parser.add_argument("--episodes", type=int, help="person episodes in total (cycling through the choices)")
    parser.add_argument("--calibration", type=int, help="blinking-checkerboard calibration episodes")
    parser.add_argument(
        "--starts",
        default="origin",
        choices=STARTS,
        help="where person episodes start: at their path's start, or spread along it (turns included)",
    )
    parser.add_argument(
        "--event-size", default=None, help="event sensor WxH (at most 1280x720; default 640x360)"
    )
    parser.add_argument(
        "--rgb-size", default=None, help="RGB camera WxH (at most 1280x1024; default 400x320)"
    )
    parser.add_argument("--drop-frames", type=int, default=None, help="RGB frames to drop per episode")
    parser.add_argument("--drop-packets", type=float, default=None, help="fraction of EventPackets to drop")
    parser.add_argument("--no-trigger-line", action="store_true", help="event camera without trigger input")
    parser.add_argument("--threads", type=int, default=1, help="CPU threads for rendering and image work")
    parser.add_argument(
        "--progress", action="store_true", help="progress bar even when stderr is not a terminal"
    )
    return parser


def _config(args: argparse.Namespace) -> WorldConfig:
    changes: dict[str, Any] = {}
    if args.event_size is not None:
        changes["event_width"], changes["event_height"] = parse_size(args.event_size, "--event-size")
    if args.rgb_size is not None:
        changes["rgb_width"], changes["rgb_height"] = parse_size(args.rgb_size, "--rgb-size")
    return dataclasses.replace(WorldConfig(), **changes)


def _faults(args: argparse.Namespace) -> FaultSpec | None:
    if args.drop_frames is None and args.drop_packets is None and not args.no_trigger_line:
        return None
    return FaultSpec(
        dropped_frames=args.drop_frames or 0,
        dropped_packet_fraction=args.drop_packets or 0.0,
        trigger_line=not args.no_trigger_line,
    )


def _check_arguments(args: argparse.Namespace) -> None:
    """Refuse storage, thread and seed values that no preset could fix, before any work."""
    if args.storage not in STORAGES:
        msg = f"unknown storage {args.storage!r} (storages: {', '.join(STORAGES)})"
        raise SimError(msg)
    if args.threads < 1:
        msg = f"--threads must be at least 1, got {args.threads}"
        raise SimError(msg)
    if args.seed < 0:
        msg = f"--seed must not be negative, got {args.seed}"
        raise SimError(msg)


def _check_output(out: Path, *, overwrite: bool) -> None:
    """Refuse an output that is a file, or a non-empty folder without ``--overwrite``."""
    if out.exists() and not out.is_dir():
        msg = f"{out} exists and is not a folder"
        raise SimError(msg)
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        msg = f"{out} exists and is not empty (use --overwrite to replace its episodes)"
        raise SimError(msg)


@command("enavi-sim")
def main(argv: list[str] | None = None) -> int:
    """Run ``enavi-sim`` (see the module docstring); returns the exit status."""
    args = _parser().parse_args(argv)
    _check_arguments(args)
    config = _config(args)
    specs = preset(
        args.preset,
        seed=args.seed,
        maps=args.maps,
        paths=args.paths,
        subjects=args.subjects,
        lightings=args.lights,
        duration_s=args.duration_s,
        episodes=args.episodes,
        calibration_episodes=args.calibration,
        faults=_faults(args),
        starts=args.starts,
    )
    out: Path = args.out
    _check_output(out, overwrite=args.overwrite)
    set_threads(args.threads)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        msg = f"cannot create {out}: {error.strerror or error}"
        raise SimError(msg) from None
    total_s = sum(spec.duration_s for spec in specs)
    results: list[EpisodeResult] = []
    started = time.perf_counter()
    progress = _progress(total_s, args.progress)
    done_s = 0.0
    try:
        for spec in specs:
            progress.set_description(spec.name)
            base = done_s

            def advance(t_s: float, base: float = base) -> None:
                progress.n = round(base + t_s, 2)
                progress.refresh()

            try:
                result = write_episode(
                    config,
                    spec,
                    out / spec.name,
                    storage=args.storage,
                    overwrite=args.overwrite,
                    on_period=advance,
                )
            except OSError as error:  # disk full, folder removed under us: nothing half-written stays
                msg = f"writing {out / spec.name}: {error.strerror or error}"
                raise SimError(msg) from None
            done_s += spec.duration_s
            results.append(result)
    finally:
        progress.close()
    wall_s = time.perf_counter() - started
    run = {
        "format": "enavi-sim-run",
        "format_version": 1,
        "preset": args.preset,
        "seed": args.seed,
        "storage": args.storage,
        "episodes": [
            {
                "name": r.name,
                "duration_s": round(r.duration_s, 3),
                "frames": r.frames,
                "dropped_frames": r.dropped_frames,
                "event_packets": r.packets,
                "dropped_packets": r.dropped_packets,
                "cd_events": r.events,
                "bag_bytes": r.bytes,
                "wall_s": round(r.wall_s, 2),
                "cpu_s": round(r.cpu_s, 2),
            }
            for r in results
        ],
        "world": config.as_dict(),
    }
    with atomic_output(out / RUN_FILE, overwrite=True) as temporary:
        temporary.write_text(yaml.safe_dump(run, sort_keys=False), encoding="utf-8")
    simulated = sum(r.duration_s for r in results)
    cpu = sum(r.cpu_s for r in results)
    print(
        f"enavi-sim: {len(results)} episodes, {simulated:.1f} s simulated in {wall_s:.1f} s "
        f"({simulated / wall_s:.2f} sim-s per wall-s, "
        f"{cpu / max(simulated, 1e-9):.2f} CPU-s per sim-s) -> {out}",
        file=sys.stderr,
    )
    return 0


def _progress(total_s: float, forced: bool) -> Any:
    from tqdm import tqdm  # noqa: PLC0415 - only commands need it

    return tqdm(
        total=round(total_s, 2),
        unit="sim-s",
        disable=None if not forced else False,
        file=sys.stderr,
        leave=False,
    )
