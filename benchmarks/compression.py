"""``enavi-bench compression``: episode-file compression, deflate against Blosc LZ4.

::

    enavi-bench compression [--sim-bags DIR] [--work DIR] [--levels 1,2,4,6,9 | --no-levels]
                            [--repeat 2] [--batch-size 64] [--num-workers 1]

Two measurements on ``enavi-sim --preset demo`` episodes (``--sim-bags``, or four made into
``--work``), converted at the default output size (320x180), each printed as a Markdown table with
the machine and its load:

- **the two options end to end**: ``enavi-convert``'s conversion of every episode, one at a time
  in this process (best of ``--repeat``), with each of :data:`~enavi_sync.formats.episode_file.COMPRESSIONS`
  at its default level; the files' total size; and the training read speed: samples per second
  that the training :class:`~enavi_policy.training.data.EpisodeDataset` and DataLoader (RGB and events,
  batch ``--batch-size``, ``--num-workers`` workers, shuffled batches as in training) deliver
  over all the files, best epoch of ``--repeat`` after a first one that starts the workers.
- **deflate levels**: the converted rows written again with deflate at each of ``--levels`` (and
  Blosc LZ4 for reference), timing the writer alone (raw megabytes per second), the size, and
  the same read speed. This is what chose :data:`~enavi_sync.formats.episode_file.DEFLATE_LEVEL`.

Files just written sit in the page cache: the read speeds measure decompression and the reader,
not the disk.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy.typing as npt
from torch.utils.data import DataLoader

from benchmarks.machine import cpu_model
from enavi_common.cli import EnaviError, command
from enavi_policy.model.modeling import ACTION
from enavi_policy.training.data import EpisodeDataset, ShardedBatchSampler
from enavi_sync.formats import episode_file as ef

__all__ = ["main", "read_speed", "rewrite_episode"]


def _load() -> str:
    one, five, _ = os.getloadavg()
    return f"{one:.1f}/{five:.1f}"


def _sim_bags(work: Path, given: Path | None) -> Path:
    if given is not None:
        return given
    folder = work / "sim-demo"
    if not (folder / "enavi_sim.yaml").is_file():
        from enavi_sim.cli import main as sim_main  # noqa: PLC0415 - only when making bags

        print("enavi-bench compression: making 4 enavi-sim demo episodes ...", file=sys.stderr)
        shutil.rmtree(folder, ignore_errors=True)
        code = sim_main(["--preset", "demo", "--episodes", "4", "--calibration", "0", "--out", str(folder)])
        if code != 0:
            msg = "enavi-sim could not make the demo episodes"
            raise EnaviError(msg)
    return folder


def read_speed(files: Sequence[Path], *, batch_size: int, num_workers: int, epochs: int) -> float:
    """Samples per second the training DataLoader delivers from ``files`` (RGB and events).

    The best of ``epochs`` epochs after a first one (which starts the workers and opens the files).
    """
    header = ef.read_header(files[0])
    dataset = EpisodeDataset(files, uses_rgb=True, uses_events=True, input_size=(header.height, header.width))
    sampler = ShardedBatchSampler(len(dataset), global_batch_size=batch_size, seed=0)
    loader = DataLoader(
        dataset, batch_sampler=sampler, num_workers=num_workers, persistent_workers=num_workers > 0
    )
    rates = []
    for epoch in range(epochs + 1):
        sampler.set_epoch(epoch)
        started = time.perf_counter()
        samples = sum(int(batch[ACTION].shape[0]) for batch in loader)
        if epoch:
            rates.append(samples / (time.perf_counter() - started))
    dataset.close()
    return max(rates)


def _rows(path: Path) -> tuple[dict[str, npt.NDArray[Any]], ef.EpisodeHeader]:
    with ef.open_episode(path) as episode:
        keys = [ef.RGB, ef.EVENTS, ef.ACTION, ef.CMD, ef.T_HOST_NS, ef.WINDOW_US, ef.EVENT_COUNT]
        keys += [ef.CLIPPED_BINS, ef.FRAME_INDEX, ef.FLAGS]
        return {key: episode[key][:] for key in keys}, episode.header


def rewrite_episode(
    rows: dict[str, npt.NDArray[Any]],
    header: ef.EpisodeHeader,
    out: Path,
    *,
    compression: str,
    level: int | None,
) -> float:
    """Write ``rows`` as an episode file with the given compression; return the writer's seconds."""
    attrs = {
        "episode": header.episode,
        "source_bag": header.source_bag,
        "metadata": header.metadata,
        "sync_params": header.sync_params,
    }
    started = time.perf_counter()
    with ef.EpisodeWriter(
        out,
        height=header.height,
        width=header.width,
        attrs=attrs,
        overwrite=True,
        compression=compression,
        compression_level=level,
    ) as writer:
        for index in range(len(rows[ef.RGB])):
            writer.append(
                rgb=rows[ef.RGB][index],
                events=rows[ef.EVENTS][index],
                action=rows[ef.ACTION][index],
                cmd=rows[ef.CMD][index],
                t_host_ns=int(rows[ef.T_HOST_NS][index]),
                window_us=(int(rows[ef.WINDOW_US][index, 0]), int(rows[ef.WINDOW_US][index, 1])),
                event_count=int(rows[ef.EVENT_COUNT][index]),
                clipped_bins=int(rows[ef.CLIPPED_BINS][index]),
                frame_index=int(rows[ef.FRAME_INDEX][index]),
                flags=int(rows[ef.FLAGS][index]),
            )
    return time.perf_counter() - started


def _size_mb(files: Sequence[Path]) -> float:
    return sum(f.stat().st_size for f in files) / 1e6


def _options_table(bags_dir: Path, work: Path, args: argparse.Namespace) -> tuple[list[str], list[Path]]:
    from enavi_sync.commands.convert import convert_episode  # noqa: PLC0415
    from enavi_sync.core.episode_source import find_episodes  # noqa: PLC0415
    from enavi_sync.core.sync_params import SyncParams  # noqa: PLC0415

    bags = find_episodes([bags_dir])
    lines = [
        "| compression | level | episodes | frames | convert wall s (best) | convert CPU s | size MB | "
        "read samples/s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    deflate_files: list[Path] = []
    for compression in ef.COMPRESSIONS:
        params = dataclasses.replace(SyncParams(), compression=compression)
        out = work / f"convert-{compression}"
        walls, cpus = [], []
        frames = 0
        for _ in range(args.repeat):
            shutil.rmtree(out, ignore_errors=True)
            cpu0, wall = time.process_time(), 0.0
            frames = 0
            for bag in bags:
                result = convert_episode(str(bag), str(out), params, None)
                if result.status != "converted":
                    msg = f"{bag.name}: {result.reason}"
                    raise EnaviError(msg)
                wall += result.wall_s
                frames += result.frames
            walls.append(wall)
            cpus.append(time.process_time() - cpu0)
        files = sorted(out.glob("*.h5"))
        rate = read_speed(files, batch_size=args.batch_size, num_workers=args.num_workers, epochs=args.repeat)
        level = ef.DEFLATE_LEVEL if compression == "deflate" else 5
        lines.append(
            f"| {compression} | {level} | {len(files)} | {frames} | {min(walls):.1f} | {min(cpus):.1f} | "
            f"{_size_mb(files):.1f} | {rate:.0f} |"
        )
        if compression == "deflate":
            deflate_files = files
    return lines, deflate_files


def _levels_table(files: Sequence[Path], work: Path, args: argparse.Namespace) -> list[str]:
    settings = [("deflate", level) for level in args.levels] + [("blosc-lz4", 5)]
    lines = [
        "| compression | level | write MB/s (raw) | size MB | ratio | read samples/s |",
        "|---|---|---|---|---|---|",
    ]
    episodes = [_rows(path) for path in files]
    raw_mb = sum(rows[ef.RGB].nbytes + rows[ef.EVENTS].nbytes for rows, _ in episodes) / 1e6
    for compression, level in settings:
        out = work / f"rewrite-{compression}-{level}"
        shutil.rmtree(out, ignore_errors=True)
        out.mkdir(parents=True)
        seconds = [
            min(
                rewrite_episode(rows, header, out / path.name, compression=compression, level=level)
                for _ in range(args.repeat)
            )
            for path, (rows, header) in zip(files, episodes, strict=True)
        ]
        written = sorted(out.glob("*.h5"))
        size = _size_mb(written)
        rate = read_speed(
            written, batch_size=args.batch_size, num_workers=args.num_workers, epochs=args.repeat
        )
        lines.append(
            f"| {compression} | {level} | {raw_mb / sum(seconds):.0f} | {size:.1f} | {raw_mb / size:.1f} | "
            f"{rate:.0f} |"
        )
        shutil.rmtree(out, ignore_errors=True)
    lines.append("")
    lines.append(f"Raw rgb + events: {raw_mb:.0f} MB in {len(files)} files.")
    return lines


def _levels(text: str) -> list[int]:
    try:
        levels = [int(part) for part in text.split(",") if part]
    except ValueError:
        levels = []
    if not levels or not all(1 <= level <= 9 for level in levels):
        msg = f"--levels {text!r}: comma-separated deflate levels 1..9"
        raise EnaviError(msg)
    return levels


@command("enavi-bench compression")
def main(argv: list[str] | None = None) -> int:
    """Measure episode-file compression; see the module docstring."""
    parser = argparse.ArgumentParser(
        prog="enavi-bench compression", description="Episode-file compression: deflate against Blosc LZ4."
    )
    parser.add_argument("--sim-bags", type=Path, help="enavi-sim episodes (default: 4 demo ones made)")
    parser.add_argument("--work", type=Path, help="scratch folder (default: a temporary one)")
    parser.add_argument("--levels", default="1,2,4,6,9", help="deflate levels to compare")
    parser.add_argument("--no-levels", action="store_true", help="only the two options end to end")
    parser.add_argument("--repeat", type=int, default=2, help="best of this many runs")
    parser.add_argument("--batch-size", type=int, default=64, help="training batch size")
    parser.add_argument("--num-workers", type=int, default=1, help="DataLoader workers (training default 1)")
    args = parser.parse_args(argv)
    args.levels = _levels(args.levels)
    if args.repeat < 1 or args.batch_size < 1 or args.num_workers < 0:
        msg = "--repeat and --batch-size must be at least 1, --num-workers at least 0"
        raise EnaviError(msg)
    with tempfile.TemporaryDirectory(prefix="enavi-bench-compression-") as scratch:
        work = args.work or Path(scratch)
        work.mkdir(parents=True, exist_ok=True)
        bags = _sim_bags(work, args.sim_bags)
        load0 = _load()
        started = time.perf_counter()
        options, deflate_files = _options_table(bags, work, args)
        levels = [] if args.no_levels else _levels_table(deflate_files, work, args)
        for option in ef.COMPRESSIONS:
            shutil.rmtree(work / f"convert-{option}", ignore_errors=True)
    command_line = " ".join(["enavi-bench", "compression", *(argv if argv is not None else sys.argv[1:])])
    print(
        f"Machine: {cpu_model()}, {os.cpu_count()} CPUs; load average (1/5 min) {load0} at the start, "
        f"{_load()} at the end; {time.perf_counter() - started:.0f} s."
    )
    print(f"Command: `{command_line}`; batch {args.batch_size}, {args.num_workers} DataLoader worker(s).")
    print()
    print("\n".join(options))
    if levels:
        print()
        print("\n".join(levels))
    return 0
