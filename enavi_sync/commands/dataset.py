"""``enavi-dataset``: a synchronized dataset's splits, statistics and previews.

::

    enavi-dataset split DIR [--seed N] [--train-map MAP]   # re-make manifest.json's roles and splits
    enavi-dataset stats DIR [--json]                        # episodes, frames, actions, events, repairs
    enavi-dataset preview EPISODE.h5 --out PNG|MP4 [--frames N] [--start I] [--step K] [--fps F] [--overwrite]

``split`` rebuilds the manifest from the episode files in ``DIR`` (every ``*.h5`` that is a complete
episode) with the paper's four dataset variants (:mod:`enavi_sync.formats.dataset`: 80/10/10 by episode,
seeded, per path and lighting; test episodes never trained on in any split; low-light test
episodes for the zero-shot study; other maps for generalization) and prints each split's sizes.
``stats`` reads only attributes and the small per-frame datasets; it and ``split`` skip files that
are no complete episode (being written) and refuse damaged ones (a dataset missing, datasets of
different lengths), naming the file. ``preview`` checks that ``--out`` can be written before it
reads anything, and draws, for evenly
spaced frames of one episode, the RGB frame, the event histogram over a grey copy of it (ON red,
OFF blue) and, below, the action labels over the whole episode with the shown frames marked.
With ``--out`` ending in ``.mp4`` it writes a video instead (MPEG-4 part 2, OpenCV's ``mp4v``,
which every OpenCV wheel can write): per frame, the RGB frame and the event overlay side by side
at the output size, with a line below giving the frame, its time, its labels (odometry v and ω)
and its event count; every frame from ``--start`` (``--step`` 1 and all frames by default), at
the episode's own frame rate unless ``--fps`` says otherwise.
"""

from __future__ import annotations

import argparse
import errno
import json
import os
import sys
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from matplotlib.figure import Figure

from enavi_common.cli import EnaviError, atomic_output, check_output, command
from enavi_sync.formats import dataset
from enavi_sync.formats import episode_file as ef

__all__ = [
    "dataset_stats",
    "event_overlay",
    "main",
    "rebuild_manifest",
    "write_preview",
    "write_preview_video",
]


def _episode_files(folder: Path) -> list[ef.EpisodeHeader]:
    if not folder.is_dir():
        msg = f"{folder}: no such dataset folder"
        raise dataset.DatasetError(msg)
    headers = [
        header for path in sorted(folder.glob("*.h5")) if (header := _header_or_none(path)) is not None
    ]
    if not headers:
        msg = f"{folder}: no episode files (make them with enavi-convert)"
        raise dataset.DatasetError(msg)
    return headers


def _header_or_none(path: Path) -> ef.EpisodeHeader | None:
    """The header of an episode file; None (said) for one that is no complete episode yet.

    A damaged file (complete, but a dataset gone or cut short) is an error: the dataset is broken.
    """
    try:
        return ef.read_header(path)
    except ef.DamagedEpisodeError:
        raise
    except ef.EpisodeError as error:
        print(f"enavi-dataset: skipping {error}", file=sys.stderr)
        return None


def rebuild_manifest(folder: Path, *, seed: int, train_map: str | None) -> dataset.Manifest:
    """Make and save ``folder``'s manifest from its episode files."""
    headers = _episode_files(folder)
    entries = [
        dataset.EpisodeEntry(
            name=h.episode,
            file=h.path.name,
            map=h.map,
            path=h.route,
            subject=h.subject,
            lighting=h.lighting,
            frames=h.frames,
            calibration=bool(h.metadata.get("calibration", False)),
        )
        for h in headers
    ]
    known_maps = {e.map for e in entries}
    if train_map is not None and train_map not in known_maps:
        msg = f"--train-map {train_map!r} has no episodes (maps: {', '.join(sorted(known_maps))})"
        raise dataset.DatasetError(msg)
    manifest = dataset.build_manifest(entries, seed=seed, train_map=train_map)
    dataset.save_manifest(folder, manifest)
    return manifest


def _split_table(manifest: dataset.Manifest) -> str:
    frames = {e.name: e.frames for e in manifest.episodes}
    parts = ("train", "val", "test", "test_normal", "test_low", "test_unseen_maps")
    rows: list[tuple[str, ...]] = [("split", *parts)]
    for name, split in manifest.splits.items():
        cells = [f"{len(split[p])} ({sum(frames[e] for e in split[p])})" for p in parts]
        rows.append((name, *cells))
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(cell.ljust(width) for cell, width in zip(row, widths, strict=True)) for row in rows]
    return (
        "\n".join(lines)
        + "\n(episodes (frames)); train map "
        + manifest.train_map
        + f", seed {manifest.seed}"
    )


def _summary(values: npt.NDArray[np.float64]) -> dict[str, float]:
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        return {"mean": float("nan"), "std": float("nan"), "min": float("nan"), "max": float("nan")}
    return {
        "mean": round(float(finite.mean()), 4),
        "std": round(float(finite.std()), 4),
        "min": round(float(finite.min()), 4),
        "max": round(float(finite.max()), 4),
    }


def dataset_stats(folder: Path) -> dict[str, Any]:
    """Counts and distributions of a dataset folder (see the module docstring)."""
    headers = _episode_files(folder)
    actions, event_counts, flags, clipped = [], [], [], 0
    repairs: Counter[str] = Counter()
    by = {key: Counter[str]() for key in ("map", "path", "lighting", "subject", "sync_mode")}
    duration_s = 0.0
    for header in headers:
        with ef.open_episode(header.path) as episode:
            actions.append(episode[ef.ACTION][:])
            event_counts.append(episode[ef.EVENT_COUNT][:])
            flags.append(episode[ef.FLAGS][:])
            clipped += int(episode[ef.CLIPPED_BINS][:].sum())
            windows = episode[ef.WINDOW_US][:]
            if len(windows) > 1:
                duration_s += (windows[-1, 1] - windows[0, 1]) / 1e6
        for key, value in (
            ("map", header.map),
            ("path", header.route),
            ("lighting", header.lighting),
            ("subject", header.subject),
            ("sync_mode", header.sync_mode),
        ):
            by[key][value or "-"] += 1
        for key, value in header.repairs.items():
            if isinstance(value, int) and not isinstance(value, bool):
                repairs[key] += value
    action = np.concatenate(actions).astype(np.float64)
    events = np.concatenate(event_counts).astype(np.float64)
    all_flags = np.concatenate(flags)
    flag_names = {
        "after_dropped_frame": ef.FLAG_AFTER_DROPPED_FRAME,
        "interpolated_trigger": ef.FLAG_INTERPOLATED_TRIGGER,
        "host_time_window": ef.FLAG_HOST_TIME_WINDOW,
        "empty_window": ef.FLAG_EMPTY_WINDOW,
    }
    keys = (
        "dropped_frames",
        "interpolated_triggers",
        "late_frames",
        "latency_relocks",
        "host_time_windows",
        "duplicate_frames",
        "event_packets_missing",
        "corrupt_packets",
        "late_odometry_frames",
    )
    return {
        "episodes": len(headers),
        "frames": int(action.shape[0]),
        "duration_s": round(duration_s, 1),
        "by": {key: dict(sorted(counter.items())) for key, counter in by.items()},
        "action_v_mps": _summary(action[:, 0]),
        "action_omega_rps": _summary(action[:, 1]),
        "action_unknown_frames": int(np.count_nonzero(~np.isfinite(action).all(axis=1))),
        "events_per_frame": _summary(events),
        "clipped_bins": clipped,
        "flags": {name: int(np.count_nonzero(all_flags & bit)) for name, bit in flag_names.items()},
        "repairs": {key: repairs[key] for key in keys},
    }


def event_overlay(rgb: npt.NDArray[np.uint8], events: npt.NDArray[np.uint16]) -> npt.NDArray[np.uint8]:
    """The events over a dimmed grey copy of the frame: ON red, OFF blue, brighter with more events."""
    gray = rgb.astype(np.float32).mean(axis=2, keepdims=True) * 0.4
    counts = events.astype(np.float32)
    scale = max(float(np.percentile(counts[counts > 0], 95)) if np.any(counts > 0) else 1.0, 1.0)
    on = np.clip(counts[..., 0] / scale, 0, 1)
    off = np.clip(counts[..., 1] / scale, 0, 1)
    image = np.repeat(gray, 3, axis=2)
    image[..., 0] += 255 * on
    image[..., 2] += 255 * off
    overlay: npt.NDArray[np.uint8] = np.clip(image, 0, 255).astype(np.uint8)
    return overlay


def _frame_count(episode: Any, episode_path: Path, start: int) -> int:
    """The episode's frame count, refusing an empty episode or a ``start`` outside it."""
    count = len(episode)
    if count == 0:
        msg = f"{episode_path}: the episode has no frames"
        raise ef.EpisodeError(msg)
    if not 0 <= start < count:
        msg = f"--start {start} is outside the episode's {count} frames"
        raise EnaviError(msg)
    return count


def write_preview(
    episode_path: Path, out: Path, *, frames: int = 8, start: int = 0, step: int = 0, overwrite: bool = False
) -> list[int]:
    """Draw the preview PNG of one episode (module docstring); return the frame rows shown."""
    with ef.open_episode(episode_path) as episode:
        count = _frame_count(episode, episode_path, start)
        step = step or max(1, (count - start) // frames)
        rows = list(range(start, count, step))[:frames]
        rgb = [episode[ef.RGB][row] for row in rows]
        events = [episode[ef.EVENTS][row] for row in rows]
        action = episode[ef.ACTION][:]
        cmd = episode[ef.CMD][:]
        t_s = (episode[ef.T_HOST_NS][:] - episode[ef.T_HOST_NS][0]) / 1e9
        header = episode.header
    figure = Figure(figsize=(2.2 * len(rows), 6.2), dpi=110)  # no pyplot: no global state, no GUI
    grid = figure.add_gridspec(3, len(rows), height_ratios=[1, 1, 1.3])
    for column, row in enumerate(rows):
        top = figure.add_subplot(grid[0, column])
        top.imshow(rgb[column])
        top.set_title(f"#{row}  {t_s[row]:.2f} s", fontsize=8)
        middle = figure.add_subplot(grid[1, column])
        middle.imshow(event_overlay(rgb[column], events[column]))
        middle.set_title(f"{int(events[column].sum())} events", fontsize=8)
        for axis in (top, middle):
            axis.set_xticks([])
            axis.set_yticks([])
    plot = figure.add_subplot(grid[2, :])
    plot.plot(t_s, action[:, 0], label="v (odometry) m/s", color="tab:green")
    plot.plot(t_s, action[:, 1], label="ω (odometry) rad/s", color="tab:purple")
    plot.plot(t_s, cmd[:, 0], "--", label="v (command)", color="tab:green", alpha=0.5)
    plot.plot(t_s, cmd[:, 1], "--", label="ω (command)", color="tab:purple", alpha=0.5)
    for row in rows:
        plot.axvline(t_s[row], color="0.7", linewidth=0.8)
    plot.set_xlabel("time since the first frame, s")
    plot.legend(fontsize=7, ncol=4, loc="upper right")
    figure.suptitle(
        f"{header.episode}: {header.map} {header.route} {header.subject} {header.lighting}, "
        f"sync {header.sync_mode}, RGB {'calibrated' if header.rgb_calibrated else 'uncalibrated'}",
        fontsize=9,
    )
    figure.tight_layout()
    with atomic_output(out, overwrite=overwrite) as temporary:
        figure.savefig(temporary, format="png")
    return rows


_VIDEO_TEXT_BAND_PX = 24


def write_preview_video(
    episode_path: Path,
    out: Path,
    *,
    frames: int = 0,
    start: int = 0,
    step: int = 1,
    fps: float = 0.0,
    overwrite: bool = False,
) -> list[int]:
    """Write the MP4 preview of one episode (module docstring); return the frame rows in it.

    Args:
        episode_path: the episode file.
        out: the ``.mp4`` to write (atomically: nothing appears unless the whole video was written).
        frames: most frames in the video; 0: every frame from ``start``.
        start: first frame row.
        step: rows between video frames.
        fps: video frame rate; 0: the episode's (the median frame interval).
        overwrite: replace an existing ``out``.
    """
    import cv2  # noqa: PLC0415 - only the video needs OpenCV's writer

    with ef.open_episode(episode_path) as episode:
        count = _frame_count(episode, episode_path, start)
        rows = list(range(start, count, max(1, step)))
        rows = rows[:frames] if frames > 0 else rows
        t_host_ns = episode[ef.T_HOST_NS][:]
        if fps <= 0:
            intervals_s = np.diff(t_host_ns.astype(np.int64)) / 1e9
            median_s = float(np.median(intervals_s)) if intervals_s.size else 0.0
            fps = 1.0 / median_s if median_s > 0 else 30.0
        action = episode[ef.ACTION][:]
        height, width = episode[ef.RGB].shape[1:3]
        size = (2 * width, height + _VIDEO_TEXT_BAND_PX)
        with atomic_output(out, overwrite=overwrite) as temporary:
            # OpenCV picks the container by the file name's extension.
            video_path = temporary.with_name(temporary.name + ".mp4")
            fourcc = cv2.VideoWriter_fourcc(*"mp4v")  # type: ignore[attr-defined]
            writer = cv2.VideoWriter(str(video_path), fourcc, fps, size)
            try:
                if not writer.isOpened():
                    _refuse_video(out, video_path)
                for row in rows:
                    rgb = episode[ef.RGB][row]
                    events = episode[ef.EVENTS][row]
                    canvas = np.zeros((size[1], size[0], 3), np.uint8)
                    canvas[:height, :width] = rgb
                    canvas[:height, width:] = event_overlay(rgb, events)
                    v_mps, omega_rps = (float(x) for x in action[row])
                    caption = (
                        f"#{row}  {(t_host_ns[row] - t_host_ns[0]) / 1e9:6.2f} s  v {v_mps:+.2f} m/s  "
                        f"w {omega_rps:+.2f} rad/s  {int(events.sum())} events"
                    )
                    cv2.putText(
                        canvas, caption, (6, height + 17), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (230, 230, 230), 1
                    )
                    writer.write(cv2.cvtColor(canvas, cv2.COLOR_RGB2BGR))
            finally:
                writer.release()
            try:
                _check_video(out, video_path)
                video_path.rename(temporary)
            finally:
                video_path.unlink(missing_ok=True)
    return rows


_VIDEO_SPACE_MARGIN_BYTES = 1 << 20


def _disk_full(folder: Path) -> bool:
    """Whether ``folder``'s filesystem has (almost) no space left for this user."""
    stats = os.statvfs(folder)
    return stats.f_bavail * stats.f_frsize < _VIDEO_SPACE_MARGIN_BYTES


def _refuse_video(out: Path, video_path: Path) -> None:
    video_path.unlink(missing_ok=True)
    if _disk_full(video_path.parent):
        raise EnaviError(f"cannot write {out}: {os.strerror(errno.ENOSPC)}")
    msg = f"{out}: OpenCV cannot write MPEG-4 video here (write a .png preview instead)"
    raise EnaviError(msg)


def _mp4_complete(path: Path) -> bool:
    """Whether ``path`` is a whole MP4: top-level boxes that tile the file, ``mdat`` and ``moov`` among them.

    The muxer writes ``moov`` (the index) last, so a video whose writes failed part-way has none,
    or ends inside a box.
    """
    size = path.stat().st_size if path.is_file() else 0
    seen: set[bytes] = set()
    offset = 0
    with path.open("rb") as stream:
        while offset < size:
            stream.seek(offset)
            head = stream.read(16)
            if len(head) < 8:
                return False
            box_size, kind = int.from_bytes(head[:4], "big"), head[4:8]
            if box_size == 1:  # 64-bit size follows
                if len(head) < 16:
                    return False
                box_size = int.from_bytes(head[8:16], "big")
            elif box_size == 0:  # to the end of the file
                box_size = size - offset
            if box_size < 8 or offset + box_size > size:
                return False
            seen.add(kind)
            offset += box_size
    return {b"mdat", b"moov"} <= seen


def _check_video(out: Path, video_path: Path) -> None:
    """OpenCV's writer does not report failed writes (a full disk): check the file it left."""
    if _mp4_complete(video_path):
        return
    if _disk_full(video_path.parent):
        raise EnaviError(f"cannot write {out}: {os.strerror(errno.ENOSPC)}")
    msg = f"{out}: OpenCV left an incomplete MPEG-4 video (write a .png preview instead)"
    raise EnaviError(msg)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="enavi-dataset", description="Splits, statistics and previews of a dataset."
    )
    commands = parser.add_subparsers(dest="action", required=True, metavar="COMMAND")
    split = commands.add_parser("split", help="re-make manifest.json's roles and splits")
    split.add_argument("folder", type=Path)
    split.add_argument("--seed", type=int, default=0, help="seed of the episode assignment")
    split.add_argument("--train-map", help="the map trained on (default: the one with most episodes)")
    stats = commands.add_parser("stats", help="dataset statistics")
    stats.add_argument("folder", type=Path)
    stats.add_argument("--json", action="store_true", help="print JSON")
    preview = commands.add_parser("preview", help="a PNG strip or an MP4 video of one episode")
    preview.add_argument("episode", type=Path, help="an episode file (.h5)")
    preview.add_argument("--out", type=Path, required=True, help="PNG or MP4 (by the extension) to write")
    preview.add_argument("--frames", type=int, help="frames shown (PNG default 8; MP4 default all)")
    preview.add_argument("--start", type=int, default=0, help="first frame shown")
    preview.add_argument(
        "--step", type=int, default=0, help="frames between shown ones (PNG default: spread; MP4: 1)"
    )
    preview.add_argument("--fps", type=float, default=0.0, help="MP4 frame rate (default: the episode's)")
    preview.add_argument("--overwrite", action="store_true")
    return parser


@command("enavi-dataset")
def main(argv: list[str] | None = None) -> int:
    """Run one dataset command."""
    args = _parser().parse_args(argv)
    if args.action == "split":
        manifest = rebuild_manifest(args.folder, seed=args.seed, train_map=args.train_map)
        print(_split_table(manifest))
        return 0
    if args.action == "stats":
        stats = dataset_stats(args.folder)
        if args.json:
            print(json.dumps(stats, indent=1))
        else:
            for key, value in stats.items():
                print(f"{key}: {value}")
        return 0
    if args.frames is not None and args.frames < 1:
        msg = f"--frames must be at least 1, not {args.frames}"
        raise EnaviError(msg)
    if args.step < 0 or args.fps < 0:
        msg = "--step and --fps must not be negative"
        raise EnaviError(msg)
    suffix = args.out.suffix.lower()
    if suffix in (".mp4", ".png"):
        check_output(args.out, overwrite=args.overwrite)  # before reading the episode
    if suffix == ".mp4":
        rows = write_preview_video(
            args.episode,
            args.out,
            frames=args.frames or 0,
            start=args.start,
            step=args.step or 1,
            fps=args.fps,
            overwrite=args.overwrite,
        )
        shown = f"{len(rows)} frames, {rows[0]} to {rows[-1]}"
    elif suffix == ".png":
        rows = write_preview(
            args.episode,
            args.out,
            frames=args.frames or 8,
            start=args.start,
            step=args.step,
            overwrite=args.overwrite,
        )
        shown = f"frames {', '.join(map(str, rows))}"
    else:
        msg = f"--out {args.out}: a preview is a .png strip or an .mp4 video"
        raise EnaviError(msg)
    print(f"enavi-dataset: wrote {args.out} ({shown})")
    return 0
