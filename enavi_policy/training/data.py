"""Training data: the frames of a dataset split's episode files, as a torch ``Dataset``.

:class:`EpisodeDataset` indexes the usable rows of a list of episode files
(:mod:`enavi_sync.formats.episode_file`) and reads them lazily: the HDF5 files are opened on first use in
each process, so DataLoader workers never share a handle opened before they forked.

Rows whose action label is NaN or infinite (unknown: no odometry in the window) are detected when
the index is built, counted per reason in :class:`RowCounts` and skipped; so are rows whose
cached RGB features are not finite. The integer images themselves cannot hold NaN.

With :meth:`EpisodeDataset.with_rgb_features` the dataset serves the frozen RGB backbone's pooled
features (computed once by :func:`compute_rgb_features`) instead of the image: when nothing
changes the images and the backbone is frozen, its output for a row never changes, and skipping
it makes Fusion training about twice and RGB-only training about 40 times faster on a CPU.

Training reads whole batches with :class:`BatchLoader` (:meth:`EpisodeDataset.read_batch`), not
per-sample through a torch ``DataLoader``. What limited the per-sample path, measured on a 2-core
machine with 180x320 fusion rows (~400 kB each): every row looked its HDF5 datasets up by name
again (h5py's lookup costs more than reading a blosc-lz4 chunk), ``default_collate`` copied each
batch once more, and DataLoader worker *processes* hand every 26 MB batch over through a fresh
shared-memory segment, which alone capped the transfer at about 850 samples/s, slower than reading
in the main process. So:

- each process keeps its files and datasets open (opened lazily, never shared across a fork);
- rows are decoded straight into the batch's tensors (pinned when they go to a GPU): for chunks
  of one row compressed with deflate (with or without shuffle) or not at all, the chunk is read
  raw and inflated here (with zlib-ng when it is installed, else zlib), which releases the GIL, so
  that loader *threads* decode in parallel; other filters (blosc) go through h5py;
- ``num_workers`` background threads read the next batches while the model trains on this one;
  nothing crosses a process boundary.
"""

from __future__ import annotations

import collections
import dataclasses
import importlib
import os
import threading
import zlib
from collections.abc import Iterable, Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import numpy.typing as npt
import torch
from torch.utils.data import Dataset, Sampler
from tqdm import tqdm

from enavi_policy.errors import PolicyError
from enavi_policy.model.modeling import ACTION, OBS_EVENTS, OBS_RGB, OBS_RGB_FEATURES, ENPPolicy
from enavi_sync.formats import episode_file as ef
from enavi_sync.formats.dataset import load_manifest

__all__ = [
    "EPISODE_INDEX",
    "INFLATE",
    "ROW_INDEX",
    "BatchLoader",
    "EpisodeDataset",
    "EpisodeRef",
    "RowCounts",
    "ShardedBatchSampler",
    "compute_rgb_features",
    "split_episodes",
]

EPISODE_INDEX = "episode_index"
"""Batch key: index of the sample's episode in the dataset's file list, int64 (B,)."""
ROW_INDEX = "row_index"
"""Batch key: the sample's row in its episode file, int64 (B,)."""


def _inflater_module() -> Any:
    """zlib-ng, which inflates these chunks about twice as fast as zlib (both release the GIL)."""
    try:
        return importlib.import_module("zlib_ng.zlib_ng")
    except ImportError:  # pragma: no cover - zlib-ng is a dependency; zlib is the fallback
        return zlib


_inflater = _inflater_module()
INFLATE = "zlib-ng" if _inflater is not zlib else "zlib"
"""The library that inflates deflate-compressed chunks (``"zlib-ng"`` when installed, else ``"zlib"``)."""


class _RowReader:
    """Reads rows of one HDF5 dataset into given arrays, by the fastest path its layout allows.

    Chunks of exactly one row that are uncompressed or deflate-compressed (optionally after the
    shuffle filter) are read raw with ``read_direct_chunk`` and decoded here, into the
    destination, without h5py's per-read selection machinery; inflating releases the GIL, so
    several loader threads decode at once. Anything else (blosc, other filters, other chunk shapes,
    a chunk whose filters were skipped) is read through h5py.
    """

    def __init__(self, dataset: h5py.Dataset) -> None:
        self.dataset = dataset
        self.offset = (0,) * (dataset.ndim - 1)
        self.itemsize = dataset.dtype.itemsize
        self.mode = self._mode(dataset)

    @staticmethod
    def _mode(dataset: h5py.Dataset) -> str:
        if dataset.chunks != (1, *dataset.shape[1:]) or not dataset.dtype.isnative:
            return "h5py"
        plist = dataset.id.get_create_plist()
        filters = [plist.get_filter(i)[0] for i in range(plist.get_nfilters())]
        modes = {
            (): "raw",
            (h5py.h5z.FILTER_DEFLATE,): "deflate",
            (h5py.h5z.FILTER_SHUFFLE, h5py.h5z.FILTER_DEFLATE): "shuffle+deflate",
        }
        return modes.get(tuple(filters), "h5py")

    def read(self, row: int, out: npt.NDArray[Any]) -> None:
        """Row ``row`` into ``out``: a C-contiguous array of the row's shape and dtype."""
        if self.mode != "h5py":
            mask, chunk = self.dataset.id.read_direct_chunk((row, *self.offset))
            if mask == 0:
                data = chunk if self.mode == "raw" else _inflater.decompress(chunk)
                if len(data) == out.nbytes:
                    raw = np.frombuffer(data, np.uint8)
                    flat = out.reshape(-1).view(np.uint8)
                    if self.mode == "shuffle+deflate" and self.itemsize > 1:
                        # The shuffle filter stores byte k of every element together, k = 0..size-1;
                        # one strided copy per byte plane is ~10x faster than a transposing copy.
                        planes = raw.reshape(self.itemsize, -1)
                        for k in range(self.itemsize):
                            flat[k :: self.itemsize] = planes[k]
                    else:
                        flat[...] = raw
                    return
        out[...] = self.dataset[row]


@dataclasses.dataclass(frozen=True)
class EpisodeRef:
    """An episode of a dataset split: its name, file and the conditions it was recorded in."""

    name: str
    path: Path
    map: str
    route: str
    lighting: str


def split_episodes(data_dir: Path | str, split: str, part: str) -> list[EpisodeRef]:
    """The episodes of ``part`` (``train``, ``val``, ``test_low``, ...) of manifest split ``split``.

    Raises:
        PolicyError: unknown split or part, or an episode file the manifest lists is missing.
    """
    data_dir = Path(data_dir)
    manifest = load_manifest(data_dir)
    parts = manifest.split(split)
    if part not in parts:
        msg = f"split {split!r} has no part {part!r}; it has {', '.join(sorted(parts))}"
        raise PolicyError(msg)
    refs = []
    for name in parts[part]:
        entry = manifest.episode(name)
        path = data_dir / entry.file
        if not path.is_file():
            msg = f"{path}: episode {name!r} of the manifest is missing"
            raise PolicyError(msg)
        refs.append(EpisodeRef(name, path, entry.map, entry.path, entry.lighting))
    return refs


@dataclasses.dataclass
class RowCounts:
    """How many rows the dataset found and why it skipped the ones it did not use."""

    rows: int = 0
    used: int = 0
    nonfinite_action: int = 0
    nonfinite_rgb_features: int = 0

    def summary(self) -> str:
        """One line, e.g. ``"1200 rows, 1187 used, 13 skipped (action NaN/inf 13)"``."""
        skipped = self.rows - self.used
        reasons = []
        if self.nonfinite_action:
            reasons.append(f"action NaN/inf {self.nonfinite_action}")
        if self.nonfinite_rgb_features:
            reasons.append(f"RGB features NaN/inf {self.nonfinite_rgb_features}")
        detail = f" ({', '.join(reasons)})" if reasons else ""
        return f"{self.rows} rows, {self.used} used, {skipped} skipped{detail}"


class EpisodeDataset(Dataset[dict[str, torch.Tensor]]):
    """The usable rows of some episode files, read lazily, one sample dict per row.

    A sample holds ``rgb`` (uint8 (H, W, 3)) and/or ``events`` (uint16 (H, W, 2)) as the model
    needs them, or ``rgb_features`` (float32 (576,)) when features are attached, plus ``action``
    (float32 (2,), physical units), ``episode_index`` and ``row_index``.

    Args:
        files: the episode files.
        uses_rgb: read the RGB images.
        uses_events: read the event histograms.
        input_size: ``(height, width)`` every file must have (the model's input size).
    """

    def __init__(
        self,
        files: Sequence[Path | str],
        *,
        uses_rgb: bool,
        uses_events: bool,
        input_size: tuple[int, int],
    ) -> None:
        self.files = [Path(f) for f in files]
        self.uses_rgb = uses_rgb
        self.uses_events = uses_events
        self.counts = RowCounts()
        self.headers: list[ef.EpisodeHeader] = []
        episode_index: list[npt.NDArray[np.int64]] = []
        row_index: list[npt.NDArray[np.int64]] = []
        actions: list[npt.NDArray[np.float32]] = []
        for index, path in enumerate(self.files):
            with ef.open_episode(path) as episode:
                header = episode.header
                if (header.height, header.width) != input_size:
                    msg = (
                        f"{path}: frames are {header.width}x{header.height}, the model takes "
                        f"{input_size[1]}x{input_size[0]}"
                    )
                    raise PolicyError(msg)
                action = np.asarray(episode[ef.ACTION][:], dtype=np.float32)  # (N, 2)
            self.headers.append(header)
            finite = np.isfinite(action).all(axis=1)
            self.counts.rows += len(action)
            self.counts.nonfinite_action += int((~finite).sum())
            rows = np.flatnonzero(finite).astype(np.int64)
            episode_index.append(np.full(len(rows), index, dtype=np.int64))
            row_index.append(rows)
            actions.append(action[rows])
        self.episode_index = np.concatenate(episode_index) if episode_index else np.zeros(0, np.int64)
        self.row_index = np.concatenate(row_index) if row_index else np.zeros(0, np.int64)
        self.actions = np.concatenate(actions) if actions else np.zeros((0, 2), np.float32)
        self.counts.used = len(self.row_index)
        self.rgb_features: npt.NDArray[np.float32] | None = None
        self.input_size = input_size
        self._open: dict[int, ef.open_episode] = {}
        self._readers: dict[tuple[int, str], _RowReader] = {}
        self._lock = threading.Lock()
        self._pid = -1

    def __len__(self) -> int:
        """Usable rows."""
        return len(self.row_index)

    def _episode(self, index: int) -> ef.open_episode:
        with self._lock:
            if self._pid != os.getpid():  # a fresh worker process: never reuse a parent's handles
                self._open = {}
                self._readers = {}
                self._pid = os.getpid()
            episode = self._open.get(index)
            if episode is None:
                episode = ef.open_episode(self.files[index])
                self._open[index] = episode
            return episode

    def _reader(self, index: int, key: str) -> _RowReader:
        reader = self._readers.get((index, key)) if self._pid == os.getpid() else None
        if reader is None:
            episode = self._episode(index)
            with self._lock:
                reader = self._readers.setdefault((index, key), _RowReader(episode[key]))
        return reader

    def _image(self, index: int, key: str, row: int) -> torch.Tensor:
        channels = 3 if key == ef.RGB else 2
        dtype = np.uint8 if key == ef.RGB else np.uint16
        out = np.empty((*self.input_size, channels), dtype=dtype)
        self._reader(index, key).read(row, out)
        return torch.from_numpy(out)

    def read_batch(self, items: Sequence[int], *, pin_memory: bool = False) -> dict[str, torch.Tensor]:
        """The samples of usable rows ``items``, stacked: what collating ``self[i]`` would give.

        Images are decoded straight into the batch's tensors (page-locked with ``pin_memory``,
        for a fast copy to a GPU), in file order, each into its place in the batch.
        """
        chosen = np.asarray(items, dtype=np.int64)
        episodes, rows = self.episode_index[chosen], self.row_index[chosen]
        batch: dict[str, torch.Tensor] = {
            ACTION: torch.from_numpy(self.actions[chosen]),
            EPISODE_INDEX: torch.from_numpy(episodes),
            ROW_INDEX: torch.from_numpy(rows),
        }
        images: list[tuple[str, str, int, torch.dtype]] = []
        if self.uses_rgb:
            if self.rgb_features is not None:
                batch[OBS_RGB_FEATURES] = torch.from_numpy(self.rgb_features[chosen])
            else:
                images.append((OBS_RGB, ef.RGB, 3, torch.uint8))
        if self.uses_events:
            images.append((OBS_EVENTS, ef.EVENTS, 2, torch.uint16))
        order = np.lexsort((rows, episodes))  # file order: neighbouring chunks are read together
        for name, key, channels, dtype in images:
            tensor = torch.empty(
                (len(chosen), *self.input_size, channels), dtype=dtype, pin_memory=pin_memory
            )
            array = tensor.numpy()
            for slot in order:
                self._reader(int(episodes[slot]), key).read(int(rows[slot]), array[slot])
            batch[name] = tensor
        return batch

    def __getitem__(self, item: int) -> dict[str, torch.Tensor]:
        """The sample of usable row ``item``."""
        index = int(self.episode_index[item])
        row = int(self.row_index[item])
        sample: dict[str, torch.Tensor] = {
            ACTION: torch.from_numpy(self.actions[item].copy()),
            EPISODE_INDEX: torch.tensor(index),
            ROW_INDEX: torch.tensor(row),
        }
        if self.uses_rgb:
            if self.rgb_features is not None:
                sample[OBS_RGB_FEATURES] = torch.from_numpy(self.rgb_features[item].copy())
            else:
                sample[OBS_RGB] = self._image(index, ef.RGB, row)
        if self.uses_events:
            sample[OBS_EVENTS] = self._image(index, ef.EVENTS, row)
        return sample

    def with_rgb_features(self, features: npt.NDArray[np.float32]) -> EpisodeDataset:
        """Serve ``features`` (one row per usable row, (len, 576)) instead of the RGB images.

        Rows whose features are not finite are dropped and counted.
        """
        if features.shape[0] != len(self):
            msg = f"{features.shape[0]} feature rows for a dataset of {len(self)}"
            raise PolicyError(msg)
        finite = np.isfinite(features).all(axis=1)
        clone = self._subset(np.flatnonzero(finite))
        clone.counts.nonfinite_rgb_features += int((~finite).sum())
        clone.counts.used = len(clone)
        clone.rgb_features = np.ascontiguousarray(features[finite], dtype=np.float32)
        return clone

    def view(self, *, uses_rgb: bool, uses_events: bool) -> EpisodeDataset:
        """The same rows, reading only the images named (its own file handles)."""
        clone = self._subset(np.arange(len(self)))
        clone.uses_rgb, clone.uses_events = uses_rgb, uses_events
        return clone

    def _subset(self, keep: npt.NDArray[np.int64]) -> EpisodeDataset:
        clone = object.__new__(EpisodeDataset)
        clone.__dict__.update(self.__dict__)
        clone.counts = dataclasses.replace(self.counts)
        clone.episode_index = self.episode_index[keep]
        clone.row_index = self.row_index[keep]
        clone.actions = self.actions[keep]
        clone.rgb_features = None if self.rgb_features is None else self.rgb_features[keep]
        clone._open = {}
        clone._readers = {}
        clone._lock = threading.Lock()
        clone._pid = -1
        return clone

    def close(self) -> None:
        """Close the files this process opened."""
        with self._lock:
            for episode in self._open.values():
                episode.close()
            self._open = {}
            self._readers = {}

    def __getstate__(self) -> dict[str, Any]:
        """Pickle without open file handles (for DataLoader workers started by spawn)."""
        state = dict(self.__dict__)
        state["_open"] = {}
        state["_readers"] = {}
        state["_lock"] = None
        state["_pid"] = -1
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        """Restore a pickled dataset (its files are opened again on first use)."""
        self.__dict__.update(state)
        self._lock = threading.Lock()


class ShardedBatchSampler(Sampler[list[int]]):
    """Seeded shuffled batches, the same global batches whatever the number of processes.

    Each epoch draws one permutation from ``(seed, epoch)``; global batch ``k`` is elements
    ``k*B .. (k+1)*B - 1`` of it, and process ``rank`` of ``world_size`` takes every
    ``world_size``-th of those, starting at ``rank``. So one process with batch ``B`` and two
    processes with batch ``B/2`` each see the same global batches, and DDP's gradient average
    equals the single-process gradient. The permutation is cut to a multiple of ``world_size`` so
    that every process runs the same number of equal-sized steps.

    Args:
        length: dataset length.
        global_batch_size: samples per optimiser step over all processes.
        rank: this process's rank.
        world_size: number of processes.
        seed: base seed; the epoch is added by :meth:`set_epoch`.
        shuffle: draw a permutation (training) or keep the order (evaluation).
        max_batches: stop after this many batches (0: all).
    """

    def __init__(
        self,
        length: int,
        *,
        global_batch_size: int,
        rank: int = 0,
        world_size: int = 1,
        seed: int = 0,
        shuffle: bool = True,
        max_batches: int = 0,
    ) -> None:
        if global_batch_size % world_size:
            msg = f"batch_size={global_batch_size} is not divisible by the {world_size} processes"
            raise PolicyError(msg)
        self.length = length
        self.global_batch_size = global_batch_size
        self.rank = rank
        self.world_size = world_size
        self.seed = seed
        self.shuffle = shuffle
        self.max_batches = max_batches
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        """Use epoch ``epoch``'s permutation."""
        self.epoch = epoch

    def _order(self) -> npt.NDArray[np.int64]:
        if self.shuffle:
            order = np.random.default_rng([self.seed, self.epoch]).permutation(self.length)
        else:
            order = np.arange(self.length)
        return order[: self.length - self.length % self.world_size]

    def __iter__(self) -> Iterator[list[int]]:
        """This process's batches of indices."""
        order = self._order()
        for count, start in enumerate(range(0, len(order), self.global_batch_size), start=1):
            batch = order[start : start + self.global_batch_size]
            yield [int(i) for i in batch[self.rank :: self.world_size]]
            if self.max_batches and count >= self.max_batches:
                return

    def __len__(self) -> int:
        """Batches per epoch."""
        usable = self.length - self.length % self.world_size
        batches = -(-usable // self.global_batch_size)
        return min(batches, self.max_batches) if self.max_batches else batches


class BatchLoader:
    """The batches of a batch sampler, read by :meth:`EpisodeDataset.read_batch`, ahead of use.

    With ``num_workers`` threads, up to ``num_workers * prefetch`` batches are being read while
    the caller works on the current one; with 0 each batch is read when it is asked for. Batches
    come in the sampler's order; an exception in a reader is raised where its batch would have
    come. The sampler is iterated afresh by each ``iter()`` (call ``set_epoch`` before).

    Args:
        dataset: the rows.
        batch_sampler: yields lists of dataset indices (e.g. :class:`ShardedBatchSampler`).
        num_workers: reader threads (0: read in the calling thread).
        pin_memory: put the images in page-locked memory (for a fast, asynchronous copy to a GPU).
        prefetch: batches in flight per thread.
    """

    def __init__(
        self,
        dataset: EpisodeDataset,
        batch_sampler: Iterable[list[int]],
        *,
        num_workers: int = 0,
        pin_memory: bool = False,
        prefetch: int = 2,
    ) -> None:
        if num_workers < 0 or prefetch < 1:
            msg = f"num_workers={num_workers}, prefetch={prefetch}: need num_workers >= 0 and prefetch >= 1"
            raise PolicyError(msg)
        self.dataset = dataset
        self.batch_sampler = batch_sampler
        self.num_workers = num_workers
        self.pin_memory = pin_memory
        self.prefetch = prefetch

    def __len__(self) -> int:
        """Batches per pass (the sampler's length)."""
        return len(self.batch_sampler)  # type: ignore[arg-type]

    def _read(self, items: list[int]) -> dict[str, torch.Tensor]:
        return self.dataset.read_batch(items, pin_memory=self.pin_memory)

    def __iter__(self) -> Iterator[dict[str, torch.Tensor]]:
        """One pass over the sampler's batches."""
        if self.num_workers == 0:
            for items in self.batch_sampler:
                yield self._read(items)
            return
        batches = iter(self.batch_sampler)
        with ThreadPoolExecutor(self.num_workers, thread_name_prefix="enavi-loader") as pool:
            pending: collections.deque[Future[dict[str, torch.Tensor]]] = collections.deque()
            try:
                for items in batches:
                    pending.append(pool.submit(self._read, items))
                    if len(pending) >= self.num_workers * self.prefetch:
                        break
                while pending:
                    batch = pending.popleft().result()
                    following = next(batches, None)
                    if following is not None:
                        pending.append(pool.submit(self._read, following))
                    yield batch
            finally:  # the caller stopped early or a read failed: drop what was not started
                for future in pending:
                    future.cancel()


@torch.no_grad()
def compute_rgb_features(
    model: ENPPolicy,
    dataset: EpisodeDataset,
    *,
    device: torch.device,
    batch_size: int = 64,
    num_workers: int = 0,
    progress: bool = False,
    description: str = "RGB features",
) -> npt.NDArray[np.float32]:
    """The frozen RGB backbone's pooled features of every usable row of ``dataset``, (len, 576)."""
    if model.rgb_encoder is None:
        msg = "this model has no RGB encoder to cache features of"
        raise PolicyError(msg)
    reader = dataset.view(uses_rgb=True, uses_events=False)
    reader.rgb_features = None
    batches = ShardedBatchSampler(len(reader), global_batch_size=batch_size, shuffle=False)
    loader = BatchLoader(reader, batches, num_workers=num_workers)
    was_training = model.training
    model.eval()
    chunks = []
    try:
        for batch in tqdm(loader, desc=description, disable=not progress, leave=False):
            features = model.rgb_backbone_features(batch[OBS_RGB].to(device))  # (B, 576)
            chunks.append(features.float().cpu().numpy())
    finally:
        model.train(was_training)
        reader.close()
    if not chunks:
        return np.zeros((0, 576), np.float32)
    return np.concatenate(chunks).astype(np.float32, copy=False)
