"""The training dataset: lazy per-process HDF5, NaN labels skipped and counted, sharded batches."""

from __future__ import annotations

import pickle
import shutil
import threading
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader, default_collate

from benchmarks.policy import repack_episode
from enavi_policy.errors import PolicyError
from enavi_policy.model.modeling import ACTION, OBS_EVENTS, OBS_RGB, OBS_RGB_FEATURES
from enavi_policy.training.data import BatchLoader, EpisodeDataset, ShardedBatchSampler, split_episodes
from enavi_sync.formats import episode_file as ef
from enavi_testing.policy_episodes import write_blob_dataset, write_blob_episode

H, W = 48, 64


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def episode_with_gaps(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("data") / "gaps.h5"
    write_blob_episode(path, frames=24, height=H, width=W, nan_action_every=4)
    return path


def test_nan_labels_are_counted_and_skipped(episode_with_gaps: Path) -> None:
    dataset = EpisodeDataset([episode_with_gaps], uses_rgb=True, uses_events=True, input_size=(H, W))
    assert (dataset.counts.rows, dataset.counts.used, dataset.counts.nonfinite_action) == (24, 18, 6)
    assert len(dataset) == 18
    assert np.isfinite(dataset.actions).all()
    assert dataset.counts.summary() == "24 rows, 18 used, 6 skipped (action NaN/inf 6)"
    with ef.open_episode(episode_with_gaps) as episode:
        row = int(dataset.row_index[5])
        sample = dataset[5]
        assert np.array_equal(sample[OBS_RGB].numpy(), episode[ef.RGB][row])
        assert np.array_equal(sample[OBS_EVENTS].numpy(), episode[ef.EVENTS][row])
        assert sample[OBS_EVENTS].dtype == torch.uint16
        assert np.array_equal(sample[ACTION].numpy(), episode[ef.ACTION][row])


def test_files_open_lazily_per_process_and_workers_read_the_same(episode_with_gaps: Path) -> None:
    dataset = EpisodeDataset([episode_with_gaps], uses_rgb=False, uses_events=True, input_size=(H, W))
    assert dataset._open == {}  # nothing held open after indexing
    first = dataset[0]
    assert len(dataset._open) == 1
    clone = pickle.loads(pickle.dumps(dataset))  # what a spawned worker receives
    assert clone._open == {}
    assert torch.equal(clone[0][OBS_EVENTS], first[OBS_EVENTS])
    in_workers = list(DataLoader(dataset, batch_size=6, num_workers=2))
    in_main = list(DataLoader(dataset, batch_size=6, num_workers=0))
    for a, b in zip(in_workers, in_main, strict=True):
        assert torch.equal(a[OBS_EVENTS], b[OBS_EVENTS]) and torch.equal(a[ACTION], b[ACTION])
    assert OBS_RGB not in first
    dataset.close()


def test_cached_features_with_nan_rows_are_dropped(episode_with_gaps: Path) -> None:
    dataset = EpisodeDataset([episode_with_gaps], uses_rgb=True, uses_events=False, input_size=(H, W))
    features = np.arange(len(dataset) * 576, dtype=np.float32).reshape(len(dataset), 576)
    features[3, 7] = np.inf
    cached = dataset.with_rgb_features(features)
    assert len(cached) == len(dataset) - 1
    assert cached.counts.nonfinite_rgb_features == 1
    sample = cached[3]
    assert OBS_RGB not in sample
    assert torch.equal(sample[OBS_RGB_FEATURES], torch.from_numpy(features[4]))
    assert torch.equal(sample[ACTION], torch.from_numpy(dataset.actions[4]))


def test_wrong_image_size_is_refused(episode_with_gaps: Path) -> None:
    with pytest.raises(PolicyError, match="frames are 64x48, the model takes 320x180"):
        EpisodeDataset([episode_with_gaps], uses_rgb=True, uses_events=True, input_size=(180, 320))


@pytest.mark.parametrize(("length", "batch"), [(50, 8), (51, 8), (7, 16)])
def test_two_processes_see_the_same_global_batches_as_one(length: int, batch: int) -> None:
    single = ShardedBatchSampler(length, global_batch_size=batch, seed=4)
    ranks = [
        ShardedBatchSampler(length, global_batch_size=batch, rank=r, world_size=2, seed=4) for r in (0, 1)
    ]
    for sampler in (single, *ranks):
        sampler.set_epoch(3)
    order = [i for b in single for i in b]
    assert sorted(order) == list(range(length))
    usable = order[: length - length % 2]  # two processes drop the odd sample out
    expected = [usable[k : k + batch] for k in range(0, len(usable), batch)]
    zero, one = (list(r) for r in ranks)
    assert len(zero) == len(one) == len(expected)
    for whole, part0, part1 in zip(expected, zero, one, strict=True):
        assert part0 == whole[0::2] and part1 == whole[1::2]  # equal halves of the same global batch
    other_epoch = ShardedBatchSampler(length, global_batch_size=batch, seed=4)
    other_epoch.set_epoch(4)
    assert [i for b in other_epoch for i in b] != order


def test_split_episodes_reads_the_manifest(tmp_path: Path) -> None:
    manifest = write_blob_dataset(tmp_path, episodes_per_group=3, frames=4, lightings=("normal",))
    refs = split_episodes(tmp_path, "single_normal", "train")
    assert [r.name for r in refs] == manifest.splits["single_normal"]["train"]
    assert all(r.path.is_file() and r.lighting == "normal" for r in refs)
    with pytest.raises(PolicyError, match="has no part 'tset'"):
        split_episodes(tmp_path, "single_normal", "tset")
    refs[0].path.unlink()
    with pytest.raises(PolicyError, match="is missing"):
        split_episodes(tmp_path, "single_normal", "train")


def _rewrite(source: Path, out: Path, **options: object) -> Path:
    """``source`` with ``rgb`` and ``events`` stored with the h5py ``options`` given."""
    shutil.copy(source, out)
    with h5py.File(out, "r+") as file:
        for key in (ef.RGB, ef.EVENTS):
            data = file[key][:]
            del file[key]
            file.create_dataset(key, data=data, chunks=(1, *data.shape[1:]), **options)
    return out


@pytest.mark.parametrize(
    ("compression", "rgb_path", "events_path"),
    [
        ("as-written", "shuffle+deflate", "shuffle+deflate"),  # the writer's default, deflate
        ("blosc-lz4", "h5py", "h5py"),  # blosc goes through hdf5plugin
        ("deflate", "shuffle+deflate", "shuffle+deflate"),
        ("deflate-events", "raw", "shuffle+deflate"),
        ("none", "raw", "raw"),
        ("gzip-no-shuffle", "deflate", "deflate"),
        ("lzf", "h5py", "h5py"),
    ],
)
def test_batches_decode_every_layout_exactly(
    episode_with_gaps: Path, tmp_path: Path, compression: str, rgb_path: str, events_path: str
) -> None:
    if compression == "as-written":
        path = episode_with_gaps
    elif compression == "gzip-no-shuffle":
        path = _rewrite(episode_with_gaps, tmp_path / "gzip.h5", compression="gzip", compression_opts=6)
    elif compression == "lzf":
        path = _rewrite(episode_with_gaps, tmp_path / "lzf.h5", compression="lzf", shuffle=True)
    else:
        path = repack_episode(episode_with_gaps, tmp_path / f"{compression}.h5", compression)
    dataset = EpisodeDataset([path], uses_rgb=True, uses_events=True, input_size=(H, W))
    items = [int(i) for i in np.random.default_rng(2).permutation(len(dataset))[:7]]
    batch = dataset.read_batch(items)
    assert (dataset._reader(0, ef.RGB).mode, dataset._reader(0, ef.EVENTS).mode) == (rgb_path, events_path)
    collated = default_collate([dataset[i] for i in items])
    assert batch.keys() == collated.keys()
    for key, value in collated.items():
        assert batch[key].dtype == value.dtype and torch.equal(batch[key], value), key
    with h5py.File(path, "r") as file:
        rows = dataset.row_index[items]
        assert np.array_equal(batch[OBS_RGB].numpy(), np.stack([file[ef.RGB][r] for r in rows]))
        assert np.array_equal(batch[OBS_EVENTS].numpy(), np.stack([file[ef.EVENTS][r] for r in rows]))
    dataset.close()


def test_the_batch_loader_keeps_the_sampler_order_and_raises_what_fails(
    episode_with_gaps: Path, tmp_path: Path
) -> None:
    path = shutil.copy(episode_with_gaps, tmp_path / "copy.h5")
    dataset = EpisodeDataset([path], uses_rgb=True, uses_events=True, input_size=(H, W))
    sampler = ShardedBatchSampler(len(dataset), global_batch_size=4, seed=3)
    in_threads = list(BatchLoader(dataset, sampler, num_workers=2, prefetch=1))
    in_caller = list(BatchLoader(dataset, sampler, num_workers=0))
    assert len(in_threads) == len(in_caller) == len(BatchLoader(dataset, sampler)) == 5
    for threaded, plain, items in zip(in_threads, in_caller, sampler, strict=True):
        assert torch.equal(threaded[OBS_EVENTS], plain[OBS_EVENTS]) and torch.equal(
            threaded[OBS_RGB], plain[OBS_RGB]
        )
        assert threaded["row_index"].tolist() == dataset.row_index[items].tolist()
    for index, _ in enumerate(BatchLoader(dataset, sampler, num_workers=2)):
        if index == 1:
            break  # stopping early leaves no thread behind (the pool is shut down)
    assert not [t for t in threading.enumerate() if t.name.startswith("enavi-loader")]
    dataset.close()
    Path(path).unlink()  # a file that disappears mid-run: its reader's error comes out of the loop
    with pytest.raises(ef.EpisodeError, match="no such episode file"):
        list(BatchLoader(dataset, sampler, num_workers=2))
    with pytest.raises(PolicyError, match="num_workers=-1"):
        BatchLoader(dataset, sampler, num_workers=-1)
