"""The eNavi episode file: one HDF5 file per episode, one row per synchronized RGB frame.

This module owns every key, dtype and attribute of the format; nothing else in eNavi spells them.

Datasets (N rows, one per synchronized frame; ``rgb`` and ``events`` chunked one row per chunk and
compressed, by default with HDF5's built-in deflate (gzip) filter after byte shuffling, so that
any HDF5 reader opens them without plugins; :data:`COMPRESSIONS` lists the choices):

=================  ===============  =========  ===================================================
key                shape            dtype      meaning
=================  ===============  =========  ===================================================
``rgb``            (N, H, W, 3)     uint8      RGB frame, rgb8, warped into the event camera frame
``events``         (N, H, W, 2)     uint16     event counts per output pixel, channel 0 ON, 1 OFF,
                                               clipped at 65535 (``clipped_bins`` counts clips)
``action``         (N, 2)           float32    odometry twist averaged over the window:
                                               [v m/s, omega rad/s]; NaN where unknown
``cmd``            (N, 2)           float32    velocity command averaged the same way; NaN where none
``t_host_ns``      (N,)             int64      the RGB frame's host stamp, ns
``window_us``      (N, 2)           int64      event window (start, end] on the sensor clock, µs
``event_count``    (N,)             int64      CD events in the window (before clipping)
``clipped_bins``   (N,)             int32      histogram bins that hit 65535 in this frame
``frame_index``    (N,)             int64      index of the frame among the bag's image messages
``flags``          (N,)             uint8      bit set of ``FLAG_*`` below
=================  ===============  =========  ===================================================

Optional group ``ground_truth/`` (simulated episodes only; never a policy input): datasets of N
rows aligned with the above, e.g. ``person_xy_m`` (N, 2) in the robot base frame and
``person_visible`` (N,) bool.

Root attributes: ``format`` (``"enavi-episode"``), ``format_version``, ``episode`` (name),
``source_bag``, ``metadata`` (JSON of the episode's metadata sidecar: map, path, subject,
lighting, ...), ``map``, ``path``, ``subject``, ``lighting`` (copied out for quick filtering),
``height``, ``width`` (output size), ``homography`` (3x3, RGB pixels -> output pixels),
``rgb_calibrated`` (bool), ``sync_mode`` (``"trigger"``, ``"host_time"`` or ``"fixed_window"``),
``sync_params`` (JSON), ``sync_params_sha256``, ``repairs`` (JSON of counts), ``software``
(``"enavi <version>"``), ``created_utc``, and ``complete`` — written last, true only once every
row is in. A file without ``complete = True`` is not an episode.

Compression (``compression`` of :class:`EpisodeWriter`, the sync parameter of the same name,
``enavi-convert --compression``): ``deflate`` (default; level :data:`DEFLATE_LEVEL`, chosen by
measurement: docs/benchmarks.md, "Episode-file compression") or ``blosc-lz4`` (faster to write and read,
larger, and readable only where the Blosc filter plugin is loaded, e.g. after
``import hdf5plugin``, which this module does, so eNavi reads both).

Files are written through :class:`EpisodeWriter`, which writes a temporary sibling and renames it
into place on success (:func:`enavi_common.cli.atomic_output`); a write that fails (a full disk)
leaves nothing. Readers open them with :func:`open_episode` (or :func:`read_header`), which refuse
anything that is not a complete episode of a known version, and a damaged one
(:class:`DamagedEpisodeError`: a dataset missing, of the wrong shape or type, or datasets that
disagree in length), naming the file and what is wrong.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import hashlib
import json
import os
from collections.abc import Iterator, Mapping
from contextlib import ExitStack
from pathlib import Path
from types import TracebackType
from typing import Any

import h5py
import hdf5plugin
import numpy as np
import numpy.typing as npt

from enavi_common.cli import EnaviError, atomic_output

__all__ = [
    "ACTION",
    "CLIPPED_BINS",
    "CMD",
    "COMPRESSIONS",
    "DEFLATE_LEVEL",
    "EVENTS",
    "EVENT_COUNT",
    "EVENT_COUNT_MAX",
    "FLAGS",
    "FLAG_AFTER_DROPPED_FRAME",
    "FLAG_EMPTY_WINDOW",
    "FLAG_HOST_TIME_WINDOW",
    "FLAG_INTERPOLATED_TRIGGER",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "FRAME_INDEX",
    "GROUND_TRUTH",
    "RGB",
    "T_HOST_NS",
    "WINDOW_US",
    "DamagedEpisodeError",
    "EpisodeError",
    "EpisodeHeader",
    "EpisodeWriter",
    "check_datasets",
    "open_episode",
    "params_sha256",
    "read_header",
]

FORMAT_NAME = "enavi-episode"
FORMAT_VERSION = 1

RGB = "rgb"
EVENTS = "events"
ACTION = "action"
CMD = "cmd"
T_HOST_NS = "t_host_ns"
WINDOW_US = "window_us"
EVENT_COUNT = "event_count"
CLIPPED_BINS = "clipped_bins"
FRAME_INDEX = "frame_index"
FLAGS = "flags"
GROUND_TRUTH = "ground_truth"

EVENT_COUNT_MAX = np.iinfo(np.uint16).max
"""Histogram bins saturate here; the clip is counted per frame in ``clipped_bins``."""

FLAG_AFTER_DROPPED_FRAME = 1 << 0
"""At least one RGB frame before this one was lost; its events are in this window."""
FLAG_INTERPOLATED_TRIGGER = 1 << 1
"""The frame's trigger edge was missing and its time was filled in from neighbouring edges."""
FLAG_HOST_TIME_WINDOW = 1 << 2
"""No trigger: the window comes from host stamps mapped through the clock map."""
FLAG_EMPTY_WINDOW = 1 << 3
"""No event fell in the window."""

_ROW_DTYPES: dict[str, tuple[tuple[int, ...], Any]] = {
    # key: (per-row shape after N, dtype); image shapes are filled in from the output size
    ACTION: ((2,), np.float32),
    CMD: ((2,), np.float32),
    T_HOST_NS: ((), np.int64),
    WINDOW_US: ((2,), np.int64),
    EVENT_COUNT: ((), np.int64),
    CLIPPED_BINS: ((), np.int32),
    FRAME_INDEX: ((), np.int64),
    FLAGS: ((), np.uint8),
}


_FLUSH_ROWS = 32  # rows buffered between writes


COMPRESSIONS = ("deflate", "blosc-lz4")
"""How ``rgb`` and ``events`` are compressed: HDF5's own deflate (any reader) or Blosc LZ4 (plugin)."""
DEFLATE_LEVEL = 1
"""The deflate level of episode files (docs/benchmarks.md, "Episode-file compression": why this one)."""


class EpisodeError(EnaviError):
    """An episode file that is missing, incomplete, of another format, or being written wrongly."""


class DamagedEpisodeError(EpisodeError):
    """A complete episode file whose contents are not what the format says (a dataset gone, ...)."""


def params_sha256(params: Mapping[str, Any]) -> str:
    """Hash of a parameter mapping, independent of key order (for provenance attributes)."""
    canonical = json.dumps(params, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(canonical.encode()).hexdigest()


@dataclasses.dataclass(frozen=True)
class EpisodeHeader:
    """What an episode file says about itself (its root attributes), without reading rows."""

    path: Path
    episode: str
    frames: int
    height: int
    width: int
    map: str
    route: str  # the person's path, "P1".."P3" ("path" would clash with the file path)
    subject: str
    lighting: str
    sync_mode: str
    rgb_calibrated: bool
    homography: npt.NDArray[np.float64]
    metadata: dict[str, Any]
    sync_params: dict[str, Any]
    sync_params_sha256: str
    repairs: dict[str, Any]
    source_bag: str
    has_ground_truth: bool


def _compression(name: str, level: int | None) -> dict[str, Any]:
    if name == "deflate":
        return {"compression": "gzip", "compression_opts": level or DEFLATE_LEVEL, "shuffle": True}
    return dict(hdf5plugin.Blosc(cname="lz4", clevel=level or 5, shuffle=hdf5plugin.Blosc.SHUFFLE))


def _discard_unwritten(file: h5py.File) -> None:
    """Send what HDF5 still has to write to /dev/null: the file is being thrown away.

    After a failed write (a full disk) HDF5 cannot flush the file it closes, and a file it could
    not close crashes the process when it exits. Pointing the file's descriptor at /dev/null lets
    the close succeed; the temporary is then removed.
    """
    try:
        descriptor = int(file.id.get_vfd_handle())
        null = os.open(os.devnull, os.O_RDWR)
        try:
            os.dup2(null, descriptor)
        finally:
            os.close(null)
    except (OSError, ValueError, TypeError, RuntimeError):
        pass  # not the sec2 driver: close as it is


class EpisodeWriter:
    """Write one episode file row by row; it appears at ``path`` only when closed cleanly.

    Use as a context manager::

        with EpisodeWriter(path, height=180, width=320, attrs=attrs) as writer:
            for frame in frames:
                writer.append(rgb=..., events=..., action=..., ...)

    Leaving the block with an exception leaves nothing at ``path`` (and no temporary file).

    Args:
        path: the finished file's path.
        height: output image height in pixels.
        width: output image width in pixels.
        attrs: root attributes: ``episode``, ``source_bag``, ``metadata`` (mapping),
            ``homography`` (3x3), ``rgb_calibrated``, ``sync_mode``, ``sync_params`` (mapping),
            ``repairs`` (mapping; may also be given to :meth:`set_repairs` later), ``software``.
        overwrite: replace an existing file at ``path``.
        ground_truth: per-row shapes and dtypes of optional ground-truth datasets, e.g.
            ``{"person_xy_m": ((2,), np.float32)}``.
        compression: one of :data:`COMPRESSIONS` (default ``deflate``: no plugin needed to read).
        compression_level: 1..9; ``None``: :data:`DEFLATE_LEVEL` for deflate, 5 for Blosc
            (other levels are for measuring, ``enavi-bench compression``).
    """

    def __init__(
        self,
        path: Path | str,
        *,
        height: int,
        width: int,
        attrs: Mapping[str, Any],
        overwrite: bool = False,
        ground_truth: Mapping[str, tuple[tuple[int, ...], Any]] | None = None,
        compression: str = "deflate",
        compression_level: int | None = None,
    ) -> None:
        if height <= 0 or width <= 0:
            msg = f"output size {width}x{height} is not positive"
            raise EpisodeError(msg)
        if compression not in COMPRESSIONS:
            msg = f"compression {compression!r}: one of {', '.join(COMPRESSIONS)}"
            raise EpisodeError(msg)
        if compression_level is not None and not 1 <= compression_level <= 9:
            msg = f"compression level {compression_level}: 1..9"
            raise EpisodeError(msg)
        self.compression = compression
        self.compression_level = compression_level
        self.path = Path(path)
        self.height = height
        self.width = width
        self._attrs = dict(attrs)
        self._overwrite = overwrite
        self._ground_truth = dict(ground_truth or {})
        self._rows = 0
        self._stack = ExitStack()
        self._file: h5py.File | None = None
        self._datasets: dict[str, h5py.Dataset] = {}
        self._buffer: dict[str, list[npt.NDArray[Any]]] = {}
        self._written = 0  # rows flushed to the file

    def __enter__(self) -> EpisodeWriter:
        """Open the temporary file and create the datasets."""
        if self.path.exists() and not self._overwrite:
            msg = f"{self.path} exists already (use --overwrite to replace it)"
            raise EpisodeError(msg)
        temporary = self._stack.enter_context(atomic_output(self.path, overwrite=self._overwrite))
        try:
            self._file = h5py.File(temporary, "w")
            self._create_datasets(self._file)
        except BaseException as error:
            self._abandon(error)
            raise
        return self

    def _create_datasets(self, file: h5py.File) -> None:
        shapes: dict[str, tuple[tuple[int, ...], Any]] = {
            RGB: ((self.height, self.width, 3), np.uint8),
            EVENTS: ((self.height, self.width, 2), np.uint16),
            **_ROW_DTYPES,
        }
        for key, (row_shape, dtype) in shapes.items():
            self._datasets[key] = self._create(file, key, row_shape, dtype, compress=len(row_shape) >= 2)
        if self._ground_truth:
            group = file.create_group(GROUND_TRUTH)
            for key, (row_shape, dtype) in self._ground_truth.items():
                self._datasets[f"{GROUND_TRUTH}/{key}"] = self._create(
                    group, key, row_shape, dtype, compress=False
                )
        self._buffer = {key: [] for key in self._datasets}

    def _create(
        self, parent: h5py.Group, key: str, row_shape: tuple[int, ...], dtype: Any, *, compress: bool
    ) -> h5py.Dataset:
        options = _compression(self.compression, self.compression_level) if compress else {}
        return parent.create_dataset(
            key,
            shape=(0, *row_shape),
            maxshape=(None, *row_shape),
            chunks=(1, *row_shape) if compress else (1024, *row_shape),
            dtype=dtype,
            **options,
        )

    def append(
        self,
        *,
        rgb: npt.ArrayLike,
        events: npt.ArrayLike,
        action: npt.ArrayLike,
        cmd: npt.ArrayLike,
        t_host_ns: int,
        window_us: tuple[int, int],
        event_count: int,
        clipped_bins: int = 0,
        frame_index: int,
        flags: int = 0,
        ground_truth: Mapping[str, npt.ArrayLike] | None = None,
    ) -> None:
        """Append one synchronized frame. Arrays must have exactly the row shapes of the format."""
        if self._file is None:
            msg = "EpisodeWriter.append called outside its with-block"
            raise EpisodeError(msg)
        row: dict[str, Any] = {
            RGB: rgb,
            EVENTS: events,
            ACTION: action,
            CMD: cmd,
            T_HOST_NS: t_host_ns,
            WINDOW_US: window_us,
            EVENT_COUNT: event_count,
            CLIPPED_BINS: clipped_bins,
            FRAME_INDEX: frame_index,
            FLAGS: flags,
        }
        gt = ground_truth or {}
        if set(gt) != set(self._ground_truth):
            msg = f"ground-truth keys {sorted(gt)} do not match the declared {sorted(self._ground_truth)}"
            raise EpisodeError(msg)
        row.update({f"{GROUND_TRUTH}/{key}": value for key, value in gt.items()})
        arrays = {key: self._checked_row(key, value) for key, value in row.items()}
        for key, array in arrays.items():
            self._buffer[key].append(array)
        self._rows += 1
        if self._rows - self._written >= _FLUSH_ROWS:
            self._flush()

    def _checked_row(self, key: str, value: npt.ArrayLike) -> npt.NDArray[Any]:
        dataset = self._datasets[key]
        array = np.asarray(value)
        if array.shape != dataset.shape[1:]:
            msg = f"{key}: row of shape {array.shape}, the format wants {dataset.shape[1:]}"
            raise EpisodeError(msg)
        return array

    def _flush(self) -> None:
        """Write the buffered rows (rows are buffered so that h5py is called once per block)."""
        count = self._rows - self._written
        if count == 0:
            return
        for key, dataset in self._datasets.items():
            dataset.resize(self._rows, axis=0)
            dataset[self._written : self._rows] = np.stack(self._buffer[key])
            self._buffer[key].clear()
        self._written = self._rows

    @property
    def rows(self) -> int:
        """Rows appended so far."""
        return self._rows

    def set_repairs(self, repairs: Mapping[str, Any]) -> None:
        """Record the sync's repair counts (known only at the end of an episode)."""
        self._attrs["repairs"] = dict(repairs)

    def set_attrs(self, **attrs: Any) -> None:
        """Set root attributes known only at the end (e.g. ``sync_mode``, ``homography``)."""
        self._attrs.update(attrs)

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        """Write the attributes, mark the file complete and rename it into place (on success).

        On an exception, or when the last writes fail (a full disk), the temporary is removed and
        the error propagates (as an :class:`EnaviError` naming the file where the disk is at fault).
        """
        assert self._file is not None
        if exc is not None:
            self._abandon(exc)
            return
        try:
            self._flush()
            self._write_attrs(self._file)
            self._file.flush()  # a full disk shows here, not in close()
        except BaseException as error:
            self._abandon(error)
            raise
        file, self._file = self._file, None
        try:
            file.close()
        except BaseException as error:
            self._abandon(error)
            raise
        self._stack.__exit__(None, None, None)

    def _abandon(self, error: BaseException) -> None:
        """Close the file discarding unwritten data and remove the temporary (after ``error``).

        Raises the :class:`EnaviError` that :func:`~enavi_common.cli.atomic_output` makes of a full
        disk; otherwise returns, and the caller lets ``error`` propagate.
        """
        file, self._file = self._file, None
        if file is not None and file.id.valid:
            _discard_unwritten(file)
            with contextlib.suppress(OSError, RuntimeError, ValueError):
                file.close()  # what it could not write is thrown away with the file
        self._stack.__exit__(type(error), error, error.__traceback__)

    def _write_attrs(self, file: h5py.File) -> None:
        attrs = self._attrs
        metadata = dict(attrs.get("metadata", {}))
        sync_params = dict(attrs.get("sync_params", {}))
        file.attrs["format"] = FORMAT_NAME
        file.attrs["format_version"] = FORMAT_VERSION
        file.attrs["episode"] = str(attrs.get("episode", self.path.stem))
        file.attrs["source_bag"] = str(attrs.get("source_bag", ""))
        file.attrs["metadata"] = json.dumps(metadata, sort_keys=True, default=str)
        for key in ("map", "path", "subject", "lighting"):
            file.attrs[key] = str(metadata.get(key, ""))
        file.attrs["height"] = self.height
        file.attrs["width"] = self.width
        file.attrs["homography"] = np.asarray(attrs.get("homography", np.eye(3)), dtype=np.float64)
        file.attrs["rgb_calibrated"] = bool(attrs.get("rgb_calibrated", False))
        file.attrs["sync_mode"] = str(attrs.get("sync_mode", "trigger"))
        file.attrs["sync_params"] = json.dumps(sync_params, sort_keys=True, default=str)
        file.attrs["sync_params_sha256"] = params_sha256(sync_params)
        file.attrs["repairs"] = json.dumps(dict(attrs.get("repairs", {})), sort_keys=True, default=str)
        file.attrs["software"] = str(attrs.get("software", ""))
        file.attrs["created_utc"] = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
        file.attrs["complete"] = True


def _check_format(file: h5py.File, path: Path) -> None:
    if file.attrs.get("format") != FORMAT_NAME:
        msg = f"{path}: not an eNavi episode file (format attribute {file.attrs.get('format')!r})"
        raise EpisodeError(msg)
    version = int(file.attrs.get("format_version", -1))
    if version != FORMAT_VERSION:
        msg = f"{path}: episode format version {version}, this eNavi reads version {FORMAT_VERSION}"
        raise EpisodeError(msg)
    if not bool(file.attrs.get("complete", False)):
        msg = f"{path}: episode file is incomplete (its writer did not finish)"
        raise EpisodeError(msg)


def _open(path: Path) -> h5py.File:
    if not path.is_file():
        msg = f"{path}: no such episode file"
        raise EpisodeError(msg)
    try:
        file = h5py.File(path, "r")
    except OSError as error:
        msg = f"{path}: not a readable HDF5 file ({error})"
        raise EpisodeError(msg) from error
    try:
        _check_format(file, path)
        check_datasets(file, path)
    except EpisodeError:
        file.close()
        raise
    return file


def _damaged(path: Path, what: str) -> DamagedEpisodeError:
    return DamagedEpisodeError(f"{path}: damaged episode file: {what}")


def check_datasets(file: h5py.File, path: Path) -> int:
    """Check that an open episode file holds every dataset of the format, all of one length.

    The one check every reader relies on (training, evaluation, previews, statistics): each
    dataset of the table in the module docstring exists with its row shape and dtype (``rgb``
    and ``events`` at the ``height`` x ``width`` the attributes give), and every dataset,
    ground truth included, has the same number of rows. Reads only metadata.

    Returns:
        The number of rows.

    Raises:
        DamagedEpisodeError: naming the file and what is wrong, e.g.
            ``"ep.h5: damaged episode file: no 'action' dataset"``.
    """
    try:
        height, width = int(file.attrs["height"]), int(file.attrs["width"])
    except (KeyError, TypeError, ValueError) as error:
        raise _damaged(path, f"no usable output size attributes ({error})") from None
    expected: dict[str, tuple[tuple[int, ...], Any]] = {
        RGB: ((height, width, 3), np.uint8),
        EVENTS: ((height, width, 2), np.uint16),
        **_ROW_DTYPES,
    }
    lengths: dict[str, int] = {}
    for key, (row_shape, dtype) in expected.items():
        dataset = file.get(key)
        if not isinstance(dataset, h5py.Dataset):
            raise _damaged(path, f"no {key!r} dataset")
        if dataset.shape[1:] != row_shape or dataset.ndim != 1 + len(row_shape):
            raise _damaged(
                path, f"{key!r} has rows of shape {dataset.shape[1:]}, the format's are {row_shape}"
            )
        if dataset.dtype != np.dtype(dtype):
            raise _damaged(path, f"{key!r} is {dataset.dtype}, the format's is {np.dtype(dtype)}")
        lengths[key] = int(dataset.shape[0])
    group = file.get(GROUND_TRUTH)
    if isinstance(group, h5py.Group):
        for key, dataset in group.items():
            if isinstance(dataset, h5py.Dataset) and dataset.ndim >= 1:
                lengths[f"{GROUND_TRUTH}/{key}"] = int(dataset.shape[0])
    rows = lengths[RGB]
    disagree = {key: length for key, length in lengths.items() if length != rows}
    if disagree:
        listed = ", ".join(f"{key} {length} rows" for key, length in disagree.items())
        raise _damaged(path, f"its datasets disagree in length ({listed}; rgb and the others {rows} rows)")
    return rows


_HEADER_ATTRS = (
    "episode",
    "map",
    "path",
    "subject",
    "lighting",
    "sync_mode",
    "rgb_calibrated",
    "homography",
    "metadata",
    "sync_params",
    "sync_params_sha256",
    "repairs",
    "source_bag",
)


def _header(file: h5py.File, path: Path) -> EpisodeHeader:
    attrs = file.attrs
    missing = [key for key in _HEADER_ATTRS if key not in attrs]
    if missing:
        raise _damaged(path, f"no {', '.join(map(repr, missing))} attribute")
    try:
        return EpisodeHeader(
            path=path,
            episode=str(attrs["episode"]),
            frames=int(file[RGB].shape[0]),
            height=int(attrs["height"]),
            width=int(attrs["width"]),
            map=str(attrs["map"]),
            route=str(attrs["path"]),
            subject=str(attrs["subject"]),
            lighting=str(attrs["lighting"]),
            sync_mode=str(attrs["sync_mode"]),
            rgb_calibrated=bool(attrs["rgb_calibrated"]),
            homography=np.asarray(attrs["homography"], dtype=np.float64).reshape(3, 3),
            metadata=json.loads(attrs["metadata"]),
            sync_params=json.loads(attrs["sync_params"]),
            sync_params_sha256=str(attrs["sync_params_sha256"]),
            repairs=json.loads(attrs["repairs"]),
            source_bag=str(attrs["source_bag"]),
            has_ground_truth=GROUND_TRUTH in file,
        )
    except (TypeError, ValueError) as error:  # json.JSONDecodeError is a ValueError
        raise _damaged(path, f"unreadable attributes ({error})") from None


def read_header(path: Path | str) -> EpisodeHeader:
    """Read an episode's attributes (cheap: no rows are read); the file is checked as a whole.

    Raises:
        EpisodeError: a missing, foreign, incomplete or newer file; :class:`DamagedEpisodeError`
            for a damaged one (:func:`check_datasets`).
    """
    path = Path(path)
    with _open(path) as file:
        return _header(file, path)


class open_episode:  # noqa: N801 - used like open()
    """Open a complete episode file for reading: ``with open_episode(p) as ep: ep[RGB][i]``.

    Indexing by key gives the h5py dataset (rows are read lazily); :attr:`header` gives the
    attributes. Raises :class:`EpisodeError` for a missing, foreign, incomplete or newer file,
    :class:`DamagedEpisodeError` for a damaged one (:func:`check_datasets`).
    Open it inside each DataLoader worker, not before the workers fork.
    """

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        self._file: h5py.File | None = _open(self.path)
        try:
            self.header = _header(self._file, self.path)
        except EpisodeError:
            self.close()
            raise

    def __getitem__(self, key: str) -> h5py.Dataset:
        """The dataset ``key`` (e.g. ``RGB``; ``"ground_truth/person_xy_m"`` for ground truth)."""
        assert self._file is not None, "episode file is closed"
        return self._file[key]

    def __contains__(self, key: str) -> bool:
        """Whether the file holds dataset ``key``."""
        return self._file is not None and key in self._file

    def __len__(self) -> int:
        """Number of synchronized frames."""
        return self.header.frames

    def rows(self, key: str) -> Iterator[npt.NDArray[Any]]:
        """Iterate over the rows of dataset ``key``, one chunk read at a time."""
        dataset = self[key]
        for index in range(dataset.shape[0]):
            yield dataset[index]

    def close(self) -> None:
        """Close the file (idempotent)."""
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self) -> open_episode:
        """Return self."""
        return self

    def __exit__(self, *exc: object) -> None:
        """Close the file."""
        self.close()
