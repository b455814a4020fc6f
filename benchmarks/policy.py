"""``enavi-bench policy``: inference latency and training throughput of the ENP variants.

::

    python -m benchmarks.policy [policy] [--threads 2] [--repeats 30] [--device cpu|cuda]

Inference: batch 1 at the full input size, per variant (RGB, Event, Fusion) and backend:
``eager`` (torch, NCHW), ``channels_last`` (torch, channels-last convolutions) and ``onnx``
(ONNX Runtime on the file ``enavi-export`` writes, preprocessing included, intra-op spinning off as
``enavi-policy-node`` runs it). The backends are
timed round-robin, one call each in turn, so that load from other processes on a shared machine
falls on all of them alike; the table gives the best and the median of ``--repeats`` calls and
the spread (median / best - 1) as the noise figure.

Loader: samples per second that :class:`~enavi_policy.training.data.BatchLoader` alone delivers (no
model), shuffled batches of 64 fusion rows (and events-only rows) from one synthetic episode file,
written as the episode writer writes it and recompressed as blosc-lz4 and as deflate + shuffle
(``--loader-compressions``), with ``--num-workers`` reader threads (default 2). The file is small
enough to sit in the page cache: these are decoding rates, not disk rates.

Training: samples per second of whole optimiser steps (batch 64, AdamW, L1 loss, channels-last)
fed by the real :class:`~enavi_policy.training.data.EpisodeDataset` and loader from that file, per
variant, with and without the RGB feature cache, beside the loader alone on the same rows and the
steps on a batch already in memory (the model's own rate); best of ``--train-repeats`` runs of
``--train-steps`` steps each, after one warm-up step. Weights are random: speed does not depend
on them.

``main(argv)`` is what ``enavi-bench policy`` dispatches to; a leading ``policy`` in ``argv`` is
accepted and ignored so that both spellings work.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import h5py
import hdf5plugin
import torch

from benchmarks.machine import cpu_model
from enavi_common.cli import command
from enavi_policy.model.checkpoint import save_checkpoint
from enavi_policy.model.configuration import MODALITIES, PolicyConfig
from enavi_policy.model.export import export_onnx, sample_observations
from enavi_policy.model.modeling import ENPPolicy
from enavi_policy.training.data import (
    INFLATE,
    BatchLoader,
    EpisodeDataset,
    ShardedBatchSampler,
    compute_rgb_features,
)
from enavi_sync.formats import episode_file as ef
from enavi_testing.policy_episodes import write_blob_episode

__all__ = ["main", "measure_inference", "measure_training"]

BACKENDS = ("eager", "channels_last", "onnx")
COMPRESSIONS = ("as-written", "blosc-lz4", "deflate", "deflate-events", "none")


def _load() -> str:
    """The 1-minute load average: how busy the machine was (figures on a shared one vary)."""
    import os  # noqa: PLC0415

    try:
        return f"{os.getloadavg()[0]:.1f}"
    except OSError:
        return "unknown"


def _machine() -> str:
    import os  # noqa: PLC0415

    gpu = f", {torch.cuda.get_device_name(0)}" if torch.cuda.is_available() else ""
    return f"{cpu_model()}, {os.cpu_count()} CPUs{gpu}, torch {torch.__version__}"


def measure_inference(
    modality: str, *, height: int, width: int, threads: int, repeats: int, backends: tuple[str, ...]
) -> dict[str, dict[str, float]]:
    """Batch-1 latency of one variant per backend: ``{backend: {best_ms, median_ms}}``."""
    import onnxruntime  # noqa: PLC0415 - the export extra

    torch.manual_seed(0)
    model = ENPPolicy(
        PolicyConfig(
            modality=modality,  # type: ignore[arg-type]
            input_height=height,
            input_width=width,
            rgb_weights="none",
            action_scale=(0.5, 1.0),
        )
    ).eval()
    sample = sample_observations(model, count=1)[0]
    tensors = {k: torch.from_numpy(v) for k, v in sample.items()}
    calls: dict[str, Callable[[], Any]] = {}
    with tempfile.TemporaryDirectory() as scratch:
        if "eager" in backends:
            eager = ENPPolicy(model.config).eval()
            eager.load_state_dict(model.state_dict())
            calls["eager"] = lambda: eager.select_action(tensors)
        if "channels_last" in backends:
            fast = ENPPolicy(model.config).eval()
            fast.load_state_dict(model.state_dict())
            fast.use_channels_last(True)
            calls["channels_last"] = lambda: fast.select_action(tensors)
        if "onnx" in backends:
            checkpoint = save_checkpoint(Path(scratch) / "ckpt", model)
            export_onnx(checkpoint, Path(scratch) / "policy.onnx")
            options = onnxruntime.SessionOptions()
            options.intra_op_num_threads = threads
            options.inter_op_num_threads = 1
            options.add_session_config_entry("session.intra_op.allow_spinning", "0")  # as the node runs it
            session = onnxruntime.InferenceSession(
                str(Path(scratch) / "policy.onnx"), options, providers=["CPUExecutionProvider"]
            )
            calls["onnx"] = lambda: session.run(["action"], sample)
        torch.set_num_threads(threads)
        times: dict[str, list[float]] = {name: [] for name in calls}
        with torch.inference_mode():
            for call in calls.values():
                for _ in range(3):
                    call()
            for _ in range(repeats):
                for name, call in calls.items():
                    started = time.perf_counter()
                    call()
                    times[name].append(time.perf_counter() - started)
    return {
        name: {"best_ms": 1e3 * min(values), "median_ms": 1e3 * statistics.median(values)}
        for name, values in times.items()
    }


def measure_loader(
    dataset: EpisodeDataset, *, batch_size: int, batches: int, repeats: int, num_workers: int
) -> float:
    """Samples/s of :class:`~enavi_policy.training.data.BatchLoader` alone (no model), best of ``repeats``.

    Each run reads ``batches`` shuffled batches after one warm-up batch (opening the file).
    """
    best = 0.0
    for repeat in range(repeats):
        sampler = ShardedBatchSampler(
            len(dataset), global_batch_size=batch_size, seed=100 + repeat, max_batches=batches + 1
        )
        started, samples = 0.0, 0
        for index, batch in enumerate(BatchLoader(dataset, sampler, num_workers=num_workers)):
            if index == 0:
                started = time.perf_counter()
                continue
            samples += len(batch["action"])
        best = max(best, samples / (time.perf_counter() - started))
    dataset.close()
    return best


def measure_training(
    modality: str,
    *,
    cached: bool,
    dataset: EpisodeDataset,
    device: torch.device,
    batch_size: int,
    steps: int,
    repeats: int,
    num_workers: int,
) -> dict[str, float]:
    """Training samples/s of one variant, best of ``repeats`` runs of ``steps`` steps each.

    Returns:
        ``{"loader": ..., "compute": ...}``: whole steps fed by the loader, and the same steps
        on one batch already in memory (the model's own ceiling).
    """
    torch.manual_seed(0)
    config = PolicyConfig(
        modality=modality,  # type: ignore[arg-type]
        input_height=dataset.headers[0].height,
        input_width=dataset.headers[0].width,
        rgb_weights="none",
        action_scale=(1.0, 1.0),
    )
    model = ENPPolicy(config).to(device).use_channels_last(True)
    data = dataset.view(uses_rgb=config.uses_rgb, uses_events=config.uses_events)
    if cached:
        data = data.with_rgb_features(compute_rgb_features(model, data, device=device))
    optimizer = torch.optim.AdamW(model.trainable_parameters(), lr=2e-4, weight_decay=3e-4)
    amp = device.type == "cuda"
    model.train()

    def step(batch: dict[str, torch.Tensor]) -> int:
        on_device = {k: v.to(device, non_blocking=True) for k, v in batch.items()}
        with torch.autocast(device_type="cuda", dtype=torch.bfloat16, enabled=amp):
            loss, _ = model(on_device)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        return len(batch["action"])

    def sync() -> None:
        if device.type == "cuda":
            torch.cuda.synchronize()

    best = {"loader": 0.0, "compute": 0.0}
    for repeat in range(repeats):
        sampler = ShardedBatchSampler(
            len(data), global_batch_size=batch_size, seed=repeat, max_batches=steps + 1
        )
        loader = BatchLoader(data, sampler, num_workers=num_workers, pin_memory=amp)
        started, samples = 0.0, 0
        first: dict[str, torch.Tensor] = {}
        for index, batch in enumerate(loader):
            if index == 0:  # the first step warms up (allocations, opening the file)
                first = batch
                step(batch)
                sync()
                started = time.perf_counter()
                continue
            samples += step(batch)
        sync()
        best["loader"] = max(best["loader"], samples / (time.perf_counter() - started))
        started = time.perf_counter()
        samples = sum(step(first) for _ in range(steps))
        sync()
        best["compute"] = max(best["compute"], samples / (time.perf_counter() - started))
    data.close()
    return best


def _inference_report(
    args: argparse.Namespace, variants: tuple[str, ...], backends: tuple[str, ...]
) -> dict[str, dict[str, dict[str, float]]]:
    latency = {
        v: measure_inference(
            v,
            height=args.height,
            width=args.width,
            threads=args.threads,
            repeats=args.repeats,
            backends=backends,
        )
        for v in variants
    }
    rows = [
        [v, *(f"{latency[v][b]['best_ms']:.1f} ({latency[v][b]['median_ms']:.1f})" for b in backends)]
        for v in variants
    ]
    spread = max(
        latency[v][b]["median_ms"] / latency[v][b]["best_ms"] - 1 for v in variants for b in backends
    )
    print(
        f"\nInference, batch 1, ms: best (median) of {args.repeats}, round-robin; spread up to {spread:.0%}"
    )
    print(_table(["variant", *backends], rows))
    return latency


def repack_episode(source: Path, out: Path, compression: str) -> Path:
    """A copy of an episode file with its ``rgb`` and ``events`` chunks recompressed.

    ``compression``: ``blosc-lz4`` (blosc, lz4 level 5, byte shuffle), ``deflate`` (deflate level 4
    after the shuffle filter, readable by any HDF5), ``deflate-events`` (``events`` so, ``rgb``
    uncompressed), ``none``; chunks stay one row each.
    """
    blosc = dict(hdf5plugin.Blosc(cname="lz4", clevel=5, shuffle=hdf5plugin.Blosc.SHUFFLE))
    deflate = {"compression": "gzip", "compression_opts": 4, "shuffle": True}
    per_key: dict[str, dict[str, Any]] = {
        "blosc-lz4": {ef.RGB: blosc, ef.EVENTS: blosc},
        "deflate": {ef.RGB: deflate, ef.EVENTS: deflate},
        "deflate-events": {ef.RGB: {}, ef.EVENTS: deflate},
        "none": {ef.RGB: {}, ef.EVENTS: {}},
    }[compression]
    with h5py.File(source, "r") as original, h5py.File(out, "w") as copy:
        for key in original:
            dataset = original[key]
            if key not in (ef.RGB, ef.EVENTS):
                original.copy(dataset, copy, name=key)
                continue
            target = copy.create_dataset(
                key, shape=dataset.shape, dtype=dataset.dtype, chunks=(1, *dataset.shape[1:]), **per_key[key]
            )
            for start in range(0, dataset.shape[0], 64):
                target[start : start + 64] = dataset[start : start + 64]
        copy.attrs.update(original.attrs)  # "complete" last, as the writer does
    return out


def _loader_report(args: argparse.Namespace, scratch: Path, path: Path) -> dict[str, dict[str, float]]:
    figures: dict[str, dict[str, float]] = {}
    for compression in args.loader_compressions:
        source = (
            path
            if compression == "as-written"
            else repack_episode(path, scratch / f"{compression}.h5", compression)
        )
        dataset = EpisodeDataset(
            [source], uses_rgb=True, uses_events=True, input_size=(args.height, args.width)
        )
        fusion = measure_loader(
            dataset,
            batch_size=args.batch_size,
            batches=args.loader_batches,
            repeats=args.train_repeats,
            num_workers=args.num_workers,
        )
        events = measure_loader(
            dataset.view(uses_rgb=False, uses_events=True),
            batch_size=args.batch_size,
            batches=args.loader_batches,
            repeats=args.train_repeats,
            num_workers=args.num_workers,
        )
        written = "as written" if compression == "as-written" else compression
        megabytes = source.stat().st_size / 1e6 / len(dataset) * 1000
        figures[written] = {"fusion": fusion, "events_only": events, "mb_per_1000_rows": megabytes}
        if compression != "as-written":
            source.unlink()
    print(
        f"\nLoader alone (no model), batch {args.batch_size}, samples/s: best of {args.train_repeats} x "
        f"{args.loader_batches} shuffled batches of one episode file ({args.num_workers} thread(s); "
        f"deflate inflated by {INFLATE})"
    )
    rows = [
        [name, f"{v['mb_per_1000_rows']:.0f}", f"{v['fusion']:.0f}", f"{v['events_only']:.0f}"]
        for name, v in figures.items()
    ]
    print(_table(["compression", "MB per 1000 rows", "fusion rows/s", "events-only rows/s"], rows))
    return figures


def _training_report(
    args: argparse.Namespace, variants: tuple[str, ...], scratch: Path, path: Path
) -> dict[str, dict[str, float]]:
    device = torch.device(args.device)
    training: dict[str, dict[str, float]] = {}
    dataset = EpisodeDataset([path], uses_rgb=True, uses_events=True, input_size=(args.height, args.width))
    for variant in variants:
        for cached in (False, True) if variant != "event" else (False,):
            name = f"{variant}{' + RGB cache' if cached else ''}"
            reads = dataset.view(uses_rgb=variant != "event" and not cached, uses_events=variant != "rgb")
            training[name] = {
                "loader_alone": measure_loader(
                    reads,
                    batch_size=args.batch_size,
                    batches=args.loader_batches,
                    repeats=args.train_repeats,
                    num_workers=args.num_workers,
                ),
                **measure_training(
                    variant,
                    cached=cached,
                    dataset=dataset,
                    device=device,
                    batch_size=args.batch_size,
                    steps=args.train_steps,
                    repeats=args.train_repeats,
                    num_workers=args.num_workers,
                ),
            }
    dataset.close()
    print(
        f"\nTraining on {device}, batch {args.batch_size}, samples/s (best of {args.train_repeats} x "
        f"{args.train_steps} steps; the loader reads one HDF5 episode with {args.num_workers} thread(s))"
    )
    rows = [
        [k, f"{v['loader_alone']:.0f}", f"{v['loader']:.1f}", f"{v['compute']:.1f}"]
        for k, v in training.items()
    ]
    headers = ["variant", "loader alone", "training (loader-fed)", "training (batch in memory)"]
    print(_table(headers, rows))
    return training


def _table(headers: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


@command("enavi-bench policy")
def main(argv: list[str] | None = None) -> int:
    """Measure the policies' inference latency and training throughput; see the module docstring."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "policy":
        argv = argv[1:]
    parser = argparse.ArgumentParser(
        prog="enavi-bench policy", description="ENP inference and training speed."
    )
    parser.add_argument("--threads", type=int, default=2, help="torch / ONNX Runtime threads (default 2)")
    parser.add_argument("--repeats", type=int, default=30, help="timed inference calls per backend")
    parser.add_argument("--variants", default=",".join(MODALITIES))
    parser.add_argument("--backends", default=",".join(BACKENDS))
    parser.add_argument("--height", type=int, default=180)
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--device", default="cpu", help="training device (inference is always CPU)")
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--train-steps", type=int, default=3, help="timed steps per training run")
    parser.add_argument("--train-repeats", type=int, default=2)
    parser.add_argument("--num-workers", type=int, default=2, help="loader threads (default 2)")
    parser.add_argument(
        "--loader-compressions",
        default="as-written,blosc-lz4,deflate",
        help="episode-file compressions the loader alone is timed on: as-written (what the episode "
        "writer writes), blosc-lz4, deflate (level 4 after shuffle), deflate-events (events so, rgb "
        "uncompressed), none; comma-separated",
    )
    parser.add_argument("--loader-batches", type=int, default=16, help="timed batches per loader run")
    parser.add_argument("--skip-inference", action="store_true")
    parser.add_argument("--skip-loader", action="store_true")
    parser.add_argument("--skip-training", action="store_true")
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args(argv)
    variants = tuple(v for v in args.variants.split(",") if v)
    backends = tuple(b for b in args.backends.split(",") if b)
    args.loader_compressions = tuple(c for c in args.loader_compressions.split(",") if c)
    for name, values, known in (
        ("--variants", variants, MODALITIES),
        ("--backends", backends, BACKENDS),
        ("--loader-compressions", args.loader_compressions, COMPRESSIONS),
    ):
        unknown = [v for v in values if v not in known]
        if unknown or not values:
            parser.error(f"{name}: unknown {', '.join(unknown) or '(empty)'}; choose from {', '.join(known)}")
    torch.set_num_threads(args.threads)
    results: dict[str, Any] = {
        "machine": _machine(),
        "threads": args.threads,
        "input": [args.height, args.width],
    }
    print(
        f"machine: {results['machine']}; {args.threads} threads; input {args.height}x{args.width}; "
        f"load average {_load()} at the start"
    )
    if not args.skip_inference:
        results["inference_ms"] = _inference_report(args, variants, backends)
    if not (args.skip_loader and args.skip_training):
        with tempfile.TemporaryDirectory() as folder:
            scratch = Path(folder)
            path = scratch / "bench.h5"
            needed = max(args.train_steps, 0 if args.skip_loader else args.loader_batches) + 1
            write_blob_episode(
                path, frames=args.batch_size * needed + 1, height=args.height, width=args.width, seed=1
            )
            if not args.skip_loader:
                results["loader_samples_per_s"] = _loader_report(args, scratch, path)
            if not args.skip_training:
                results["training_samples_per_s"] = _training_report(args, variants, scratch, path)
    results["load_average_end"] = _load()
    print(f"\nload average {results['load_average_end']} at the end (other processes share these CPUs)")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
