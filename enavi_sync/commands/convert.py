"""``enavi-convert``: recorded episodes (rosbag2 + sidecars) to synchronized HDF5 episode files.

::

    enavi-convert BAG|DIR... --out DIR [--params params/sync.yaml] [--jobs N] [--overwrite]
                  [--compression deflate|blosc-lz4]

Each episode folder becomes ``DIR/<episode>.h5`` (:mod:`enavi_sync.formats.episode_file`), written
atomically, and ``DIR/manifest.json`` is rebuilt from every episode file in ``DIR``
(:mod:`enavi_sync.formats.dataset`, keeping an existing manifest's seed and training map). Episodes run in
parallel processes (``--jobs``). An episode whose file exists with the same sync-parameter hash
(output parameters and calibration) is skipped; one made with other parameters is refused unless
``--overwrite``; one made from another bag (two episodes of one name) is refused naming both bags.
Two bags of one run with the same episode name both fail, naming each other: one file cannot
hold both. A bad episode fails with its reason while the others finish; the exit status is 1
if any failed. A summary table ends the run.

``rgb`` and ``events`` are compressed with deflate by default, which any HDF5 reader opens;
``--compression blosc-lz4`` (or the sync parameter ``compression``) writes Blosc LZ4 instead,
faster and larger, readable only with the Blosc plugin (``import hdf5plugin``). The choice does
not change the rows: it is not part of the sync-parameter hash.

Where it writes: ``--out`` is created (and checked writable) before any work, and removed again
if the run leaves nothing in it. A full disk fails the episode being written, naming the file and
the reason; nothing half-written is left. Hidden temporaries of a killed run (``.<name>.partial-*``,
older than this run) are removed. Worker processes end with the command, even when it is killed.

An episode fails, leaving no file, when: its bag or sidecar is unreadable or marked broken, a
required topic (events, image; odometry except in calibration episodes) is missing or mistyped,
an event packet is corrupt (``corrupt_packets: fail``), sensor time jumps back, no frame could be
synchronized, or more than ``max_repaired_fraction`` of its frames needed repairs.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import multiprocessing
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from enavi_common.cli import (
    EXIT_FAILURE,
    EnaviError,
    command,
    create_output_folder,
    die_with_parent,
    positive_int,
    remove_empty_folder,
    remove_stale_partials,
    write_failure,
)
from enavi_common.version import software_version
from enavi_sync.core.episode_source import (
    EpisodeSource,
    find_episodes,
    load_ground_truth,
    open_source,
    synchronize_episode,
)
from enavi_sync.core.homography import Calibration, load_calibration
from enavi_sync.core.rgb import event_box_to_output
from enavi_sync.core.sync_params import SyncParams, load_params_file
from enavi_sync.core.synchronizer import SyncedFrame, Synchronizer
from enavi_sync.errors import SyncError
from enavi_sync.formats import dataset
from enavi_sync.formats import episode_file as ef

__all__ = ["EpisodeResult", "convert_episode", "main", "sync_params_record"]

GROUND_TRUTH_ROWS: dict[str, tuple[tuple[int, ...], Any]] = {
    "person_bbox_px": ((4,), np.float32),
    "person_visible": ((), np.bool_),
    "person_xy_m": ((2,), np.float32),
    "person_distance_m": ((), np.float32),
    "person_bearing_rad": ((), np.float32),
}
"""Ground-truth datasets of simulated episodes (``ground_truth/<key>``), one row per frame."""


def sync_params_record(params: SyncParams, calibration: Calibration | None) -> dict[str, Any]:
    """What an episode file records (and hashes) as its sync parameters."""
    record = params.output_params()
    record["homography_file"] = ""  # the path does not shape the rows; the matrix does
    record["homography_rgb_to_event"] = None if calibration is None else calibration.homography.tolist()
    return record


@dataclasses.dataclass
class EpisodeResult:
    """The outcome of one episode's conversion (picklable, for the summary)."""

    bag: str
    name: str
    status: str  # "converted", "skipped", "failed"
    reason: str = ""
    file: str = ""
    frames: int = 0
    duration_s: float = 0.0
    wall_s: float = 0.0
    events: int = 0
    repairs: dict[str, Any] = dataclasses.field(default_factory=dict)
    warnings: list[str] = dataclasses.field(default_factory=list)


def _ground_truth_row(
    truth: Any, frame: SyncedFrame, event_size: tuple[int, int], output_size: tuple[int, int]
) -> dict[str, Any]:
    row = truth.row_of(frame.t_host_ns) if truth is not None else -1
    if row < 0:
        return {
            "person_bbox_px": np.full(4, np.nan, np.float32),
            "person_visible": np.bool_(False),
            "person_xy_m": np.full(2, np.nan, np.float32),
            "person_distance_m": np.float32(np.nan),
            "person_bearing_rad": np.float32(np.nan),
        }
    visible = bool(truth.person_visible[row])
    bbox = truth.person_bbox_event_px[row].astype(np.float64)
    if visible and np.all(np.isfinite(bbox)):
        bbox_out = event_box_to_output(bbox, event_size, output_size).astype(np.float32)
    else:
        bbox_out = np.full(4, np.nan, np.float32)
    return {
        "person_bbox_px": bbox_out,
        "person_visible": np.bool_(visible),
        "person_xy_m": truth.person_xy_m[row].astype(np.float32),
        "person_distance_m": np.float32(truth.person_distance_m[row]),
        "person_bearing_rad": np.float32(truth.person_bearing_rad[row]),
    }


def _check_existing(path: Path, bag: Path, params_hash: str, overwrite: bool) -> str | None:
    """Say ``"skip"`` when ``path`` is this bag converted with these parameters; raise if stale."""
    if not path.exists() or overwrite:
        return None
    try:
        header = ef.read_header(path)
    except ef.EpisodeError:
        return None  # not a complete (or an intact) episode file: convert over it
    same_params = header.sync_params_sha256 == params_hash
    if Path(header.source_bag) != bag:
        other = "" if same_params else " (and with other sync parameters)"
        msg = (
            f"{path} exists, made from another bag with the same episode name, {header.source_bag}{other}: "
            "rename one episode (its sidecar's 'episode'), or use --overwrite to replace it"
        )
        raise SyncError(msg)
    if same_params:
        return "skip"
    msg = f"{path} exists, made from {header.source_bag} with other sync parameters (use --overwrite)"
    raise SyncError(msg)


def convert_episode(
    bag: str,
    out_dir: str,
    params: SyncParams,
    calibration: Calibration | None,
    *,
    overwrite: bool = False,
    progress: bool = False,
) -> EpisodeResult:
    """Convert one episode folder; never raises for bad input (the result says why it failed).

    A full disk or an unwritable ``out_dir`` is bad input too: the reason names the file.
    """
    started = time.perf_counter()
    bag_path = Path(bag).resolve()
    result = EpisodeResult(bag=str(bag_path), name=bag_path.name, status="failed")
    try:
        source = open_source(bag_path, params)
        result.name = source.name
        _Conversion(source, Path(out_dir), params, calibration, result).run(
            overwrite=overwrite, progress=progress
        )
    except EnaviError as error:
        result.status = "failed"
        result.reason = str(error)
    except MemoryError:
        result.status = "failed"
        result.reason = "out of memory"
    except OSError as error:
        number = write_failure(error)
        if number is None:
            raise
        result.status = "failed"
        result.reason = f"{error.filename or result.file or out_dir}: {os.strerror(number)}"
    result.wall_s = time.perf_counter() - started
    return result


@dataclasses.dataclass
class _Conversion:
    """One episode's conversion: the synchronizer's frames written into an episode file."""

    source: EpisodeSource
    out_dir: Path
    params: SyncParams
    calibration: Calibration | None
    result: EpisodeResult
    first_end_us: int | None = None
    last_end_us: int = 0

    def run(self, *, overwrite: bool, progress: bool) -> None:
        source, params, calibration, result = self.source, self.params, self.calibration, self.result
        record = sync_params_record(params, calibration)
        path = self.out_dir / f"{source.name}.h5"
        result.file = str(path)
        if _check_existing(path, source.path, ef.params_sha256(record), overwrite) == "skip":
            header = ef.read_header(path)
            result.status, result.reason = "skipped", "up to date"
            result.frames, result.repairs = header.frames, header.repairs
            return
        replaced = _source_bag_of(path)
        if replaced is not None and Path(replaced) != source.path:
            result.warnings.append(f"{path} was made from {replaced}; --overwrite replaces it with this bag")
        sync = self._synchronizer()
        truth = load_ground_truth(source.ground_truth) if source.ground_truth is not None else None
        result.warnings += [f"no {role} topic: its labels are NaN" for role in source.missing]
        attrs: dict[str, Any] = {
            "episode": source.name,
            "source_bag": str(source.path),
            "metadata": source.metadata,
            "rgb_calibrated": calibration is not None,
            "sync_params": record,
            "software": software_version(),
        }
        bar = tqdm(desc=source.name, unit="msg", disable=not progress, leave=False, file=sys.stderr)
        with ef.EpisodeWriter(
            path,
            height=params.output_height,
            width=params.output_width,
            attrs=attrs,
            overwrite=True,
            ground_truth=GROUND_TRUTH_ROWS if truth is not None else None,
            compression=params.compression,
        ) as writer:
            synchronize_episode(
                source, sync, lambda frame: self._write(writer, sync, truth, frame), on_message=bar.update
            )
            bar.close()
            self._check(sync, writer.rows)
            result.repairs = sync.repairs()
            writer.set_repairs(result.repairs)
            writer.set_attrs(sync_mode=sync.sync_mode, homography=sync.homography)
            rows = writer.rows
        result.frames = rows  # only once the file is in place: a failed episode wrote none
        result.warnings.extend(sync.warnings)
        result.duration_s = (self.last_end_us - (self.first_end_us or self.last_end_us)) / 1e6
        result.status = "converted"

    def _synchronizer(self) -> Synchronizer:
        event_size = self.source.event_size
        calibration = self.calibration
        if calibration is not None:
            if event_size is not None and calibration.event_size != event_size:
                msg = (
                    f"the calibration is for a {calibration.event_size[0]}x{calibration.event_size[1]} "
                    f"event sensor, the episode's is {event_size[0]}x{event_size[1]}"
                )
                raise SyncError(msg)
            event_size = event_size or calibration.event_size
        return Synchronizer(
            self.params,
            homography=None if calibration is None else calibration.homography,
            calibrated_rgb_size=None if calibration is None else calibration.rgb_size,
            event_size=event_size,
        )

    def _write(self, writer: ef.EpisodeWriter, sync: Synchronizer, truth: Any, frame: SyncedFrame) -> None:
        ground_truth = None
        if truth is not None:
            assert sync.event_size is not None
            output_size = (self.params.output_width, self.params.output_height)
            ground_truth = _ground_truth_row(truth, frame, sync.event_size, output_size)
        writer.append(
            rgb=frame.rgb,
            events=frame.events,
            action=frame.action,
            cmd=frame.cmd,
            t_host_ns=frame.t_host_ns,
            window_us=frame.window_us,
            event_count=frame.event_count,
            clipped_bins=frame.clipped_bins,
            frame_index=frame.frame_index,
            flags=frame.flags,
            ground_truth=ground_truth,
        )
        if self.first_end_us is None:
            self.first_end_us = frame.window_us[1]  # the event rate is measured from the first frame on
        else:
            self.result.events += frame.event_count
        self.last_end_us = frame.window_us[1]

    def _check(self, sync: Synchronizer, rows: int) -> None:
        if rows == 0:
            msg = f"{self.source.path}: no frame could be synchronized (are there images and events?)"
            raise SyncError(msg)
        fraction = sync.repaired_fraction()
        if fraction > self.params.max_repaired_fraction:
            msg = (
                f"{self.source.path}: {fraction:.0%} of the frames needed repairs or were dropped "
                f"(max_repaired_fraction {self.params.max_repaired_fraction:.0%}); "
                f"repairs {_short(sync.repairs())}"
            )
            raise SyncError(msg)


def _source_bag_of(path: Path) -> str | None:
    """The bag an existing episode file was made from, or None (no file, or not an intact one)."""
    if not path.exists():
        return None
    try:
        return ef.read_header(path).source_bag
    except ef.EpisodeError:
        return None


def _same_names(bags: Sequence[Path], params: SyncParams) -> dict[Path, str]:
    """A failure reason for every bag whose episode name another bag of this run has too."""
    by_name: dict[str, list[Path]] = {}
    for bag in bags:
        try:
            name = open_source(bag, params).name
        except EnaviError:
            continue  # its conversion fails with the reason
        by_name.setdefault(name, []).append(Path(bag).resolve())
    reasons: dict[Path, str] = {}
    for name, group in by_name.items():
        if len(group) < 2:
            continue
        for bag in group:
            others = ", ".join(str(other) for other in group if other != bag)
            reasons[bag] = (
                f"{bag} and {others} are both episode {name!r}: one file ({name}.h5) cannot hold both; "
                "rename one (its sidecar's 'episode'); neither was converted"
            )
    return reasons


def _worker_failed(bag: Path, error: BaseException) -> EpisodeResult:
    """The result of an episode whose worker process died or raised (never a traceback as the UI)."""
    reason = (
        "its worker process died (killed, or out of memory)"
        if isinstance(error, concurrent.futures.process.BrokenProcessPool)
        else f"{type(error).__name__}: {error}"
    )
    return EpisodeResult(bag=str(bag.resolve()), name=bag.name, status="failed", reason=reason)


def _short(repairs: dict[str, Any]) -> str:
    keys = ("dropped_frames", "interpolated_triggers", "host_time_windows", "duplicate_frames")
    return ", ".join(f"{key} {repairs.get(key, 0)}" for key in keys)


def _manifest(out_dir: Path) -> Path | None:
    """Rebuild ``out_dir``'s manifest from its episode files; None when there are none."""
    entries = []
    for path in sorted(out_dir.glob("*.h5")):
        try:
            header = ef.read_header(path)
        except ef.EpisodeError:
            continue
        entries.append(
            dataset.EpisodeEntry(
                name=header.episode,
                file=path.name,
                map=header.map,
                path=header.route,
                subject=header.subject,
                lighting=header.lighting,
                frames=header.frames,
                calibration=bool(header.metadata.get("calibration", False)),
            )
        )
    if not entries:
        return None
    seed, train_map = 0, None
    try:
        previous = dataset.load_manifest(out_dir)
        seed, train_map = previous.seed, previous.train_map or None
    except dataset.DatasetError:
        pass
    manifest = dataset.build_manifest(entries, seed=seed, train_map=train_map)
    return dataset.save_manifest(out_dir, manifest)


def _table(results: Sequence[EpisodeResult]) -> str:
    header = (
        "episode",
        "status",
        "frames",
        "dropped",
        "interp",
        "host-time",
        "dup",
        "empty",
        "Mev/s",
        "wall s",
    )
    rows = [header]
    for r in results:
        rep = r.repairs
        rate = f"{r.events / r.duration_s / 1e6:.2f}" if r.duration_s > 0 else "-"
        rows.append(
            (
                r.name,
                r.status,
                str(r.frames),
                str(rep.get("dropped_frames", "-")),
                str(rep.get("interpolated_triggers", "-")),
                str(rep.get("host_time_windows", "-")),
                str(rep.get("duplicate_frames", "-")),
                str(rep.get("empty_windows", "-")),
                rate,
                f"{r.wall_s:.1f}",
            )
        )
    widths = [max(len(row[i]) for row in rows) for i in range(len(header))]
    return "\n".join("  ".join(cell.ljust(w) for cell, w in zip(row, widths, strict=True)) for row in rows)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="enavi-convert",
        description="Synchronize recorded episodes (rosbag2 + sidecars) into HDF5 episode files.",
    )
    parser.add_argument(
        "inputs", nargs="+", metavar="BAG|DIR", help="episode folders, or folders holding them"
    )
    parser.add_argument("--out", required=True, type=Path, help="dataset folder to write")
    parser.add_argument("--params", type=Path, help="sync parameters (default: the built-in defaults)")
    parser.add_argument(
        "--jobs", type=positive_int, default=1, help="episodes converted in parallel (processes)"
    )
    parser.add_argument("--overwrite", action="store_true", help="replace existing episode files")
    parser.add_argument(
        "--compression",
        choices=ef.COMPRESSIONS,
        help="rgb/events compression (default: the sync parameter compression, deflate)",
    )
    parser.add_argument(
        "--progress", action="store_true", help="progress bars even when stderr is no terminal"
    )
    return parser


@command("enavi-convert")
def main(argv: list[str] | None = None) -> int:
    """Convert episodes; exit 1 if any failed (the others are still written)."""
    args = _parser().parse_args(argv)
    params = load_params_file(args.params) if args.params else SyncParams()
    if args.compression is not None:
        params = dataclasses.replace(params, compression=args.compression)
    calibration = load_calibration(params.homography_file) if params.homography_file else None
    bags = find_episodes(args.inputs)
    created = create_output_folder(args.out)
    for stale in remove_stale_partials(args.out, "*.h5") + remove_stale_partials(args.out, "manifest.json"):
        print(f"enavi-convert: removed {stale} (left by an interrupted run)", file=sys.stderr)
    try:
        results = _convert_all(bags, args, params, calibration)
        manifest, manifest_error = None, ""
        try:
            manifest = _manifest(args.out)
        except EnaviError as error:
            manifest_error = str(error)
    finally:
        if created:
            remove_empty_folder(args.out)  # nothing was written: leave no empty --out behind
    order = {str(Path(bag).resolve()): index for index, bag in enumerate(bags)}
    results.sort(key=lambda r: order.get(r.bag, 0))
    for r in results:
        for warning in r.warnings:
            print(f"enavi-convert: warning: {r.name}: {warning}", file=sys.stderr)
    print(_table(results))
    failed = [r for r in results if r.status == "failed"]
    converted = sum(r.status == "converted" for r in results)
    skipped = sum(r.status == "skipped" for r in results)
    where = f"; manifest {manifest}" if manifest else ""
    print(f"{converted} converted, {skipped} up to date, {len(failed)} failed{where}")
    for r in failed:
        print(f"enavi-convert: {r.name}: {r.reason}", file=sys.stderr)
    if manifest_error:
        print(f"enavi-convert: {manifest_error}", file=sys.stderr)
    return EXIT_FAILURE if failed or manifest_error else 0


def _convert_all(
    bags: Sequence[Path], args: argparse.Namespace, params: SyncParams, calibration: Calibration | None
) -> list[EpisodeResult]:
    """Convert every bag (in ``--jobs`` worker processes); refuse bags that share an episode name."""
    show = args.progress or sys.stderr.isatty()
    refused = _same_names(bags, params)
    results = [
        EpisodeResult(bag=str(bag), name=bag.name, status="failed", reason=reason)
        for bag, reason in refused.items()
    ]
    todo = [bag for bag in bags if Path(bag).resolve() not in refused]
    bar = tqdm(total=len(bags), desc="episodes", unit="ep", disable=not show, file=sys.stderr)
    bar.update(len(results))
    if args.jobs == 1 or len(todo) <= 1:
        for bag in todo:
            results.append(
                convert_episode(
                    str(bag), str(args.out), params, calibration, overwrite=args.overwrite, progress=show
                )
            )
            bar.update()
    else:
        context = multiprocessing.get_context("spawn")
        with concurrent.futures.ProcessPoolExecutor(
            max_workers=args.jobs,
            mp_context=context,
            initializer=die_with_parent,
            initargs=(os.getpid(),),
        ) as pool:
            futures = {
                pool.submit(
                    convert_episode, str(bag), str(args.out), params, calibration, overwrite=args.overwrite
                ): Path(bag)
                for bag in todo
            }
            for future in concurrent.futures.as_completed(futures):
                try:
                    results.append(future.result())
                except Exception as error:  # a dead worker is a failed episode, not a traceback
                    results.append(_worker_failed(futures[future], error))
                bar.update()
    bar.close()
    return results
