r"""``enavi-train``: behaviour cloning of the ENP policies, one variant or the paper's 12.

One variant::

    enavi-train --data DATA --split single_normal --modality fusion --out runs/fusion \\
        [--config FILE] [--rgb-weights imagenet|none|PATH] [--resume] [--overwrite]

The run folder ``OUT`` receives ``train_config.json`` (once the data is read and the model built),
``log.csv`` (a row per epoch),
``best/`` (the checkpoint of the best validation epoch, see :mod:`enavi_policy.model.checkpoint`),
``last/`` (the resume state after the last finished epoch), ``summary.json`` (when the run ends)
and ``tensorboard/`` when TensorBoard is installed. ``--resume`` continues a stopped run from
``last/``; the saved configuration is used and any conflicting flag is refused.

A run that fails (or is killed) before its first epoch is saved leaves no resumable state: what
it wrote is removed when it fails, and a rerun of the same command over what a killed one left
(only ``train_config.json``, ``log.csv``, ``best/``, ``tensorboard/``, no ``last/``) starts it
again. Every file of the run folder is written atomically; a full disk or a read-only ``--out``
ends the command in one line naming the file.

The recipe is the paper's (section 5.A): AdamW (lr 2e-4, weight decay 3e-4), batch 64, L1 loss on
the normalised action, early stopping when the validation MAE has not improved for 8 epochs, at
most 50 epochs. ``--recipe authors`` runs the authors' own training instead, as their published
logs ran it (``--batch 64 --epochs 50 --no_amp``): batch 64, all 50 epochs without early stopping
(``best/`` is still the best validation epoch), no mixed precision; the same as
``--batch-size 64 --epochs 50 --patience 0 --no-amp``. A ``--config`` file and explicit flags
override a recipe's values. The validation MAE is in physical units, the mean of the linear (m/s) and angular
(rad/s) MAE, as the paper's "Total MAE". The action scales are the training split's largest |v|
and |omega| times a margin of 1.1, so that tanh never has to saturate to reach a label.

Speed: when the RGB backbone is frozen and nothing augments the images, its pooled features are
computed once per run and served instead of the images (``cache_rgb_features: auto``).
Convolutions run channels-last. On CUDA, autocast (bfloat16 where supported) is on by default.

Several processes: ``torchrun --nproc-per-node N -m enavi_policy.training.train ...`` runs DDP (gloo on
the CPU, NCCL on GPUs). ``batch_size`` stays the global batch; each process takes every N-th
sample of each global batch (:class:`~enavi_policy.training.data.ShardedBatchSampler`), so N processes
follow the same optimisation as one, up to BatchNorm's per-process batch statistics.

A loss that turns NaN or infinite stops the run with the epoch, the batch and a reason; ``best/``
keeps the last good checkpoint.

The sweep::

    enavi-train sweep --data DATA --out runs/sweep [--splits ...] [--modalities ...]

trains every (split, modality) pair into ``OUT/<split>/<modality>`` (finished variants are kept,
interrupted ones resumed) and writes the paper's Table 2 as ``OUT/table2.csv`` and
``OUT/table2.md``: epochs run, best epoch and best validation MAE per variant.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import dataclasses
import json
import math
import shutil
import sys
import time
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import torch
import torch.distributed as dist
from tqdm import tqdm

from enavi_common.cli import atomic_output, command, create_output_folder, remove_empty_folder
from enavi_policy.errors import PolicyError
from enavi_policy.model.checkpoint import (
    CONFIG_FILE,
    load_training_state,
    read_policy_config,
    save_checkpoint,
    save_training_state,
)
from enavi_policy.model.configuration import MODALITIES, RECIPES, PolicyConfig, TrainConfig, load_config_file
from enavi_policy.model.modeling import ACTION, OBS_EVENTS, OBS_RGB, ENPPolicy, build_policy
from enavi_policy.training.data import (
    BatchLoader,
    EpisodeDataset,
    ShardedBatchSampler,
    compute_rgb_features,
    split_episodes,
)
from enavi_policy.training.distributed import TrainingProcess as _Process
from enavi_policy.training.distributed import all_sum as _all_sum
from enavi_policy.training.distributed import start_processes as _start_processes
from enavi_sync.formats.dataset import SPLITS

__all__ = [
    "LOG_COLUMNS",
    "TrainResult",
    "TrainingDivergedError",
    "main",
    "train_policy",
]

LOG_FILE = "log.csv"
SUMMARY_FILE = "summary.json"
LOG_COLUMNS = (
    "epoch",
    "train_loss",
    "train_mae_linear_mps",
    "train_mae_angular_rps",
    "val_mae_linear_mps",
    "val_mae_angular_rps",
    "val_mae_total",
    "best_val_mae_total",
    "samples_per_s",
    "epoch_time_s",
    "learning_rate",
)
"""Columns of ``OUT/log.csv``, one row per finished epoch."""

# Fields of a resumed run that may differ from the saved train_config.json.
_RESUMABLE_CHANGES = frozenset({"max_epochs", "early_stopping_patience", "num_workers", "device"})


class TrainingDivergedError(PolicyError):
    """The loss became NaN or infinite."""


@dataclasses.dataclass
class TrainResult:
    """What a finished training run reports (also written as ``OUT/summary.json``).

    ``wall_time_s`` covers the whole run: a resumed run adds the time of the sessions before it
    (up to their last finished epoch) to its own.
    """

    out_dir: str
    checkpoint: str
    modality: str
    split: str
    epochs_run: int
    best_epoch: int
    best_val_mae_total: float
    best_val_mae_linear_mps: float
    best_val_mae_angular_rps: float
    stopped: str
    train_rows: str
    val_rows: str
    rgb_features_cached: bool
    mean_samples_per_s: float
    wall_time_s: float


def _to_device(batch: Mapping[str, torch.Tensor], device: torch.device) -> dict[str, torch.Tensor]:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


def _hflip(batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Mirror half of the samples left-right (images along W) and negate their angular velocity."""
    flip = torch.rand(batch[ACTION].shape[0], device=batch[ACTION].device) < 0.5  # (B,)
    for key in (OBS_RGB, OBS_EVENTS):
        if key in batch:
            images = batch[key]  # (B, H, W, C)
            batch[key] = torch.where(flip[:, None, None, None], images.flip(2), images)
    sign = torch.where(flip, -1.0, 1.0)
    batch[ACTION] = torch.stack([batch[ACTION][:, 0], batch[ACTION][:, 1] * sign], dim=1)
    return batch


def _action_scale(dataset: EpisodeDataset, margin: float, source: str) -> tuple[float, float]:
    if len(dataset) == 0:
        msg = f"{source}: no usable training rows ({dataset.counts.summary()})"
        raise PolicyError(msg)
    largest = np.abs(dataset.actions).max(axis=0)
    return (max(float(largest[0]), 1e-3) * margin, max(float(largest[1]), 1e-3) * margin)


def _check_resume(saved: TrainConfig, given: TrainConfig, explicit: set[str]) -> TrainConfig:
    changes = {}
    for field in dataclasses.fields(TrainConfig):
        name = field.name
        if name not in explicit:
            continue
        old, new = getattr(saved, name), getattr(given, name)
        if old == new:
            continue
        if name not in _RESUMABLE_CHANGES:
            msg = f"--resume: {name}={new!r} differs from the run's train_config.json ({old!r})"
            raise PolicyError(msg)
        changes[name] = new
    return saved.replace(**changes)


class _Log:
    """Per-epoch CSV (and TensorBoard where installed) log of the main process.

    The CSV is rewritten whole, atomically, after each epoch: a full disk never leaves a cut row.
    """

    def __init__(self, out_dir: Path, resume_epoch: int) -> None:
        self.path = out_dir / LOG_FILE
        self.rows: list[dict[str, Any]] = []
        if resume_epoch and self.path.is_file():
            with self.path.open(newline="", encoding="utf-8") as stream:
                self.rows = [r for r in csv.DictReader(stream) if int(r["epoch"]) <= resume_epoch]
        self._save()
        self.tensorboard: Any = None
        try:
            from torch.utils.tensorboard import SummaryWriter  # noqa: PLC0415 - optional

            self.tensorboard = SummaryWriter(str(out_dir / "tensorboard"))
        except ImportError:
            pass

    def _save(self) -> None:
        with (
            atomic_output(self.path, overwrite=True) as temporary,
            temporary.open("w", newline="", encoding="utf-8") as stream,
        ):
            writer = csv.DictWriter(stream, fieldnames=LOG_COLUMNS)
            writer.writeheader()
            writer.writerows(self.rows)

    def write(self, row: Mapping[str, float]) -> None:
        self.rows.append({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
        self._save()
        if self.tensorboard is not None:
            epoch = int(row["epoch"])
            for key, value in row.items():
                if key != "epoch" and isinstance(value, float) and math.isfinite(value):
                    self.tensorboard.add_scalar(key, value, epoch)
            self.tensorboard.flush()

    def close(self) -> None:
        if self.tensorboard is not None:
            self.tensorboard.close()


# What a run writes before its first epoch is saved (last/): all a run folder without last/ may hold
# for a rerun to start it again.
_UNSAVED_RUN_ENTRIES = frozenset({"train_config.json", LOG_FILE, "best", "tensorboard"})


def _never_saved(out_dir: Path) -> bool:
    """Whether ``out_dir`` holds only what a run that never saved its first epoch leaves."""
    if not out_dir.is_dir() or (out_dir / "last").exists() or (out_dir / SUMMARY_FILE).exists():
        return False
    entries = list(out_dir.iterdir())
    return bool(entries) and all(
        e.name in _UNSAVED_RUN_ENTRIES or (e.name.startswith(".") and ".partial-" in e.name) for e in entries
    )


def _remove_unsaved_run(out_dir: Path, *, created: bool) -> None:
    """After a failure before the first epoch was saved: remove what the run wrote (nothing to resume)."""
    if not _never_saved(out_dir):
        return
    for entry in out_dir.iterdir():
        if entry.is_dir():
            shutil.rmtree(entry, ignore_errors=True)
        else:
            entry.unlink(missing_ok=True)
    if created:
        remove_empty_folder(out_dir)


def _prepare_out_dir(out_dir: Path, *, resume: bool, overwrite: bool, say: Callable[[str], None]) -> bool:
    """Check (and make) the run folder; return whether it was created here."""
    if resume:
        if not (out_dir / "last" / CONFIG_FILE).is_file():
            if _never_saved(out_dir):
                msg = (
                    f"{out_dir}: the run there stopped before its first epoch was saved (no last/): "
                    "nothing to resume; run the same command without --resume to start it again"
                )
            else:
                msg = f"{out_dir}: nothing to resume (no last/ checkpoint)"
            raise PolicyError(msg)
        return False
    if out_dir.exists() and any(out_dir.iterdir()):
        if _never_saved(out_dir):
            say(f"{out_dir}: the run there stopped before its first epoch was saved; starting it again")
            shutil.rmtree(out_dir)
        elif not overwrite:
            msg = f"{out_dir} exists already (use --resume to continue it or --overwrite to replace it)"
            raise PolicyError(msg)
        else:
            shutil.rmtree(out_dir)
    return create_output_folder(out_dir)


class _Run:
    """One training run: data, model, optimiser, the epoch loop and its bookkeeping."""

    def __init__(
        self,
        data_dir: Path,
        out_dir: Path,
        model_config: PolicyConfig,
        config: TrainConfig,
        *,
        process: _Process,
        device: torch.device,
        resume: bool,
        progress: bool,
        say: Callable[[str], None],
    ) -> None:
        self.out_dir = out_dir
        self.config = config
        self.process = process
        self.device = device
        self.progress = progress and process.main
        self.say = say
        self.datasets = self._datasets(data_dir, model_config)
        if model_config.action_scale is None:
            scale = _action_scale(
                self.datasets["train"], config.action_scale_margin, f"{data_dir} {config.split}"
            )
            model_config = model_config.replace(action_scale=scale)
        self.model, self.model_config = self._model(model_config, resume=resume)
        self.optimizer = torch.optim.AdamW(
            self.model.trainable_parameters(), lr=config.learning_rate, weight_decay=config.weight_decay
        )
        self.amp_dtype = torch.float32
        if device.type == "cuda" and config.amp:
            self.amp_dtype = torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
        self.scaler = torch.amp.GradScaler("cuda", enabled=self.amp_dtype == torch.float16)
        self.state: dict[str, Any] = {
            "epoch": 0,
            "best_epoch": 0,
            "best_val_mae_total": math.inf,
            "best_val_mae_linear_mps": math.nan,
            "best_val_mae_angular_rps": math.nan,
            "epochs_since_best": 0,
            "samples_per_s": [],
            "wall_time_s": 0.0,  # of the finished epochs' sessions, saved with last/
        }
        self.session_started = time.perf_counter()
        if resume:
            saved, scaler_state = load_training_state(out_dir / "last", self.model, self.optimizer)
            self.state.update(saved)
            if scaler_state:
                self.scaler.load_state_dict(scaler_state)
            say(f"resuming {out_dir} after epoch {self.state['epoch']}")
        self.wall_time_before_s = float(self.state.get("wall_time_s", 0.0))
        if not resume or process.rank > 0:
            # Dropout (and augmentation) streams: per process. A resumed rank 0 continues the RNG
            # state saved with the run, so a resumed single-process run repeats an uninterrupted one.
            torch.manual_seed(config.seed + 1 + process.rank + 1000 * int(self.state["epoch"]))
        self.cached = _use_feature_cache(self.model_config, config)
        if self.cached:
            self._cache_rgb_features()
        self.trained: torch.nn.Module = self.model
        if process.world_size > 1:
            if device.type == "cuda" and config.sync_batchnorm:
                self.trained = torch.nn.SyncBatchNorm.convert_sync_batchnorm(self.model)  # type: ignore[no-untyped-call]
            self.trained = torch.nn.parallel.DistributedDataParallel(
                self.trained, device_ids=[device.index] if device.type == "cuda" else None
            )

    def _model(self, config: PolicyConfig, *, resume: bool) -> tuple[ENPPolicy, PolicyConfig]:
        torch.manual_seed(self.config.seed)
        if resume:
            model = ENPPolicy(config)
        else:
            model, config = build_policy(config, note=self.say)
        model.to(self.device).use_channels_last(self.config.channels_last)
        if self.config.batchnorm_momentum is not None:
            for module in model.modules():
                if isinstance(module, torch.nn.modules.batchnorm._BatchNorm):
                    module.momentum = self.config.batchnorm_momentum
        return model, config

    def _datasets(self, data_dir: Path, model_config: PolicyConfig) -> dict[str, EpisodeDataset]:
        split = self.config.split
        refs = {part: split_episodes(data_dir, split, part) for part in ("train", "val")}
        if not refs["train"]:
            msg = f"{data_dir}: split {split!r} has no training episodes"
            raise PolicyError(msg)
        if not refs["val"]:
            msg = f"{data_dir}: split {split!r} has no validation episodes (early stopping needs them)"
            raise PolicyError(msg)
        return {
            part: EpisodeDataset(
                [r.path for r in part_refs],
                uses_rgb=model_config.uses_rgb,
                uses_events=model_config.uses_events,
                input_size=(model_config.input_height, model_config.input_width),
            )
            for part, part_refs in refs.items()
        }

    def _cache_rgb_features(self) -> None:
        # Caching must not move the RNG: with and without the cache, the same dropout masks and
        # batches follow.
        rng_state = torch.get_rng_state()
        for part, dataset in list(self.datasets.items()):
            features = compute_rgb_features(
                self.model,
                dataset,
                device=self.device,
                num_workers=self.config.num_workers,
                progress=self.progress,
                description=f"RGB features ({part})",
            )
            self.datasets[part] = dataset.with_rgb_features(features)
        torch.set_rng_state(rng_state)

    def autocast(self) -> contextlib.AbstractContextManager[Any]:
        """Mixed precision on CUDA (when enabled), nothing on the CPU."""
        if self.amp_dtype == torch.float32:
            return contextlib.nullcontext()
        return torch.autocast(device_type="cuda", dtype=self.amp_dtype)

    def run(self) -> tuple[str, dict[str, Any]]:
        """The epoch loop; returns why it stopped and the final state."""
        config, process, state = self.config, self.process, self.state
        scale = self.model_config.action_scale
        assert scale is not None
        counts = {part: dataset.counts.summary() for part, dataset in self.datasets.items()}
        self.say(
            f"ENP-{self.model_config.modality} on {config.split}: train {counts['train']}; "
            f"val {counts['val']}; RGB features "
            f"{'cached' if self.cached else 'computed per step'}; action scale v {scale[0]:.3g} m/s, "
            f"omega {scale[1]:.3g} rad/s"
        )
        sampler = ShardedBatchSampler(
            len(self.datasets["train"]),
            global_batch_size=config.batch_size,
            rank=process.rank,
            world_size=process.world_size,
            seed=config.seed,
            max_batches=config.max_batches_per_epoch,
        )
        pinned = self.device.type == "cuda"
        train_loader = BatchLoader(
            self.datasets["train"], sampler, num_workers=config.num_workers, pin_memory=pinned
        )
        val_loader = BatchLoader(
            self.datasets["val"],
            _ValSampler(len(self.datasets["val"]), config.batch_size, process),
            num_workers=config.num_workers,
            pin_memory=pinned,
        )
        log = _Log(self.out_dir, int(state["epoch"])) if process.main else None
        stopped = f"reached max_epochs={config.max_epochs}"
        try:
            for epoch in range(int(state["epoch"]) + 1, config.max_epochs + 1):
                sampler.set_epoch(epoch)
                row = self._epoch(train_loader, epoch)
                v_mae, w_mae = self._validate(val_loader)
                improved = self._record(epoch, row, v_mae, w_mae, log)
                self.say(
                    f"epoch {epoch}/{config.max_epochs}: train loss {row['train_loss']:.4f}, val MAE "
                    f"v {v_mae:.4f} m/s, omega {w_mae:.4f} rad/s, total {(v_mae + w_mae) / 2:.4f}"
                    f"{' (best)' if improved else ''}, {row['samples_per_s']:.0f} samples/s"
                )
                patience = config.early_stopping_patience
                if patience and state["epochs_since_best"] >= patience:
                    stopped = f"early stopping: no better validation MAE for {patience} epochs"
                    break
        finally:
            if log is not None:
                log.close()
            for dataset in self.datasets.values():
                dataset.close()
        return stopped, state

    def _record(
        self, epoch: int, row: dict[str, float], v_mae: float, w_mae: float, log: _Log | None
    ) -> bool:
        """Update the early-stopping state; the main process saves best/, last/ and the log row."""
        state = self.state
        total = (v_mae + w_mae) / 2
        improved = bool(total < state["best_val_mae_total"])
        state["epoch"] = epoch
        if improved:
            state.update(
                best_val_mae_total=total,
                best_val_mae_linear_mps=v_mae,
                best_val_mae_angular_rps=w_mae,
                best_epoch=epoch,
                epochs_since_best=0,
            )
        else:
            state["epochs_since_best"] += 1
        state["samples_per_s"] = [*state["samples_per_s"], row["samples_per_s"]]
        state["wall_time_s"] = self.wall_time_before_s + time.perf_counter() - self.session_started
        if log is None:
            return improved
        validation = {"val_mae_linear_mps": v_mae, "val_mae_angular_rps": w_mae, "val_mae_total": total}
        if improved:
            save_checkpoint(
                self.out_dir / "best",
                self.model,
                train_config=self.config,
                metrics={"epoch": epoch, **validation},
            )
        save_training_state(
            self.out_dir / "last",
            self.model,
            self.optimizer,
            train_config=self.config,
            trainer_state=state,
            scaler_state=self.scaler.state_dict() if self.scaler.is_enabled() else None,
        )
        log.write({**row, **validation, "best_val_mae_total": float(state["best_val_mae_total"])})
        return improved

    def _epoch(self, loader: BatchLoader, epoch: int) -> dict[str, float]:
        try:
            return self._train_epoch(loader, epoch)
        except TrainingDivergedError as error:
            best = self.state["best_epoch"]
            kept = f"{self.out_dir / 'best'} keeps epoch {best}" if best else "no checkpoint was written"
            raise TrainingDivergedError(f"{error}; {kept}") from None

    def _train_epoch(self, loader: BatchLoader, epoch: int) -> dict[str, float]:
        config, device = self.config, self.device
        self.trained.train()
        sums = torch.zeros(4, dtype=torch.float64, device=device)  # loss * n, |e_v|, |e_omega|, n
        started = time.perf_counter()
        bar = tqdm(loader, desc=f"epoch {epoch}", disable=not self.progress, leave=False, unit="batch")
        for step, raw in enumerate(bar, start=1):
            batch = _to_device(raw, device)
            if config.augment_hflip:
                batch = _hflip(batch)
            with self.autocast():
                loss, metrics = self.trained(batch)
            count = metrics["count"]
            step_sums = torch.cat(
                [(loss.detach() * count).reshape(1), metrics["abs_error_sum"], count.reshape(1)]
            )
            step_sums = _all_sum(step_sums.double(), self.process)
            step_loss = float(step_sums[0] / step_sums[3])
            if not math.isfinite(step_loss):
                msg = (
                    f"epoch {epoch}, batch {step}: the loss is {step_loss} "
                    "(diverged: lower the learning rate or check the labels)"
                )
                raise TrainingDivergedError(msg)
            self.optimizer.zero_grad(set_to_none=True)
            self.scaler.scale(loss).backward()
            if config.grad_clip_norm > 0:
                self.scaler.unscale_(self.optimizer)
                torch.nn.utils.clip_grad_norm_(self.model.trainable_parameters(), config.grad_clip_norm)
            self.scaler.step(self.optimizer)
            self.scaler.update()
            sums += step_sums
            bar.set_postfix(loss=f"{float(sums[0] / sums[3]):.4f}")
        elapsed = time.perf_counter() - started
        n = max(float(sums[3]), 1.0)
        return {
            "epoch": float(epoch),
            "train_loss": float(sums[0]) / n,
            "train_mae_linear_mps": float(sums[1]) / n,
            "train_mae_angular_rps": float(sums[2]) / n,
            "samples_per_s": float(sums[3]) / elapsed if elapsed > 0 else math.nan,
            "epoch_time_s": elapsed,
            "learning_rate": float(self.optimizer.param_groups[0]["lr"]),
        }

    @torch.no_grad()
    def _validate(self, loader: BatchLoader) -> tuple[float, float]:
        """Validation MAE (linear m/s, angular rad/s) over every validation row, all processes."""
        self.model.eval()
        sums = torch.zeros(3, dtype=torch.float64, device=self.device)  # |e_v|, |e_omega|, count
        for raw in loader:
            batch = _to_device(raw, self.device)
            with self.autocast():
                predicted = self.model.select_action(batch)  # (B, 2)
            error = (predicted.float() - batch[ACTION]).abs()
            rows = torch.tensor([error.shape[0]], device=self.device)
            sums += torch.cat([error.sum(dim=0), rows]).double()
        sums = _all_sum(sums, self.process)
        count = max(float(sums[2]), 1.0)
        return float(sums[0]) / count, float(sums[1]) / count


def train_policy(
    data_dir: Path | str,
    out_dir: Path | str,
    model_config: PolicyConfig,
    train_config: TrainConfig,
    *,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool = False,
    explicit_train_fields: set[str] | None = None,
    log: TextIO | None = None,
) -> TrainResult:
    """Train one ENP variant on a dataset split; the library form of ``enavi-train``.

    Args:
        data_dir: the dataset folder (episode files + ``manifest.json``).
        out_dir: the run folder (module docstring: what it receives).
        model_config: the model to build (``action_scale`` ``None``: measured on the data;
            the input size must be the episode files').
        train_config: the recipe.
        resume: continue the run in ``out_dir`` from ``last/``.
        overwrite: replace an existing ``out_dir``.
        progress: show progress bars even when stderr is not a terminal.
        explicit_train_fields: on resume, the fields the caller set on purpose (compared with
            the saved configuration); ``None`` compares all.
        log: where to write one line per epoch (default stderr; rank 0 only).

    Returns:
        The run's summary; the best checkpoint is ``out_dir/best``.
    """
    started = time.perf_counter()
    out_dir = Path(out_dir)
    stream = log or sys.stderr
    process, device = _start_processes(train_config.device)
    say: Callable[[str], None] = (
        (lambda line: print(line, file=stream, flush=True)) if process.main else (lambda line: None)
    )
    created = False
    try:
        if process.main:
            created = _prepare_out_dir(out_dir, resume=resume, overwrite=overwrite, say=say)
        if process.world_size > 1:
            dist.barrier()
        if resume:
            saved_train = TrainConfig.from_dict(
                json.loads((out_dir / "last" / "train_config.json").read_text())
            )
            explicit = (
                {f.name for f in dataclasses.fields(TrainConfig)}
                if explicit_train_fields is None
                else (explicit_train_fields)
            )
            train_config = _check_resume(saved_train, train_config, explicit)
            model_config = read_policy_config(out_dir / "last")
        return _train(
            Path(data_dir),
            out_dir,
            model_config,
            train_config,
            process=process,
            device=device,
            resume=resume,
            progress=progress,
            say=say,
            started=started,
        )
    except BaseException:
        if process.main and not resume:
            _remove_unsaved_run(out_dir, created=created)
        raise
    finally:
        if process.world_size > 1 and dist.is_initialized():
            dist.destroy_process_group()


def _train(
    data_dir: Path,
    out_dir: Path,
    model_config: PolicyConfig,
    config: TrainConfig,
    *,
    process: _Process,
    device: torch.device,
    resume: bool,
    progress: bool,
    say: Callable[[str], None],
    started: float,
) -> TrainResult:
    run = _Run(
        data_dir,
        out_dir,
        model_config,
        config,
        process=process,
        device=device,
        resume=resume,
        progress=progress,
        say=say,
    )
    if process.main:  # written once the data is read and the model is built: training starts
        with atomic_output(out_dir / "train_config.json", overwrite=True) as temporary:
            temporary.write_text(json.dumps(config.to_dict(), indent=2) + "\n", encoding="utf-8")
    stopped, state = run.run()
    rates = state["samples_per_s"]
    result = TrainResult(
        out_dir=str(out_dir),
        checkpoint=str(out_dir / "best"),
        modality=run.model_config.modality,
        split=config.split,
        epochs_run=int(state["epoch"]),
        best_epoch=int(state["best_epoch"]),
        best_val_mae_total=float(state["best_val_mae_total"]),
        best_val_mae_linear_mps=float(state["best_val_mae_linear_mps"]),
        best_val_mae_angular_rps=float(state["best_val_mae_angular_rps"]),
        stopped=stopped,
        train_rows=run.datasets["train"].counts.summary(),
        val_rows=run.datasets["val"].counts.summary(),
        rgb_features_cached=run.cached,
        mean_samples_per_s=float(np.mean(rates)) if rates else math.nan,
        wall_time_s=run.wall_time_before_s + time.perf_counter() - started,
    )
    if process.main:
        with atomic_output(out_dir / SUMMARY_FILE, overwrite=True) as temporary:
            temporary.write_text(json.dumps(dataclasses.asdict(result), indent=2) + "\n", encoding="utf-8")
        best = f"best epoch {result.best_epoch}, val MAE {result.best_val_mae_total:.4f}"
        say(f"{stopped}; {best}; {out_dir / 'best'}")
    return result


class _ValSampler(ShardedBatchSampler):
    """Sequential batches, every row exactly once over all processes (no cut, no padding)."""

    def __init__(self, length: int, batch_size: int, process: _Process) -> None:
        super().__init__(
            length,
            global_batch_size=batch_size * process.world_size,
            rank=process.rank,
            world_size=process.world_size,
            shuffle=False,
        )

    def __iter__(self) -> Iterator[list[int]]:
        """This process's share of each batch, skipping empty shares."""
        for start in range(0, self.length, self.global_batch_size):
            share = list(
                range(start + self.rank, min(start + self.global_batch_size, self.length), self.world_size)
            )
            if share:
                yield share


def _use_feature_cache(model_config: PolicyConfig, config: TrainConfig) -> bool:
    possible = model_config.uses_rgb and model_config.freeze_rgb and not config.augment_hflip
    if config.cache_rgb_features == "on" and not possible:
        reason = (
            "the model reads no RGB"
            if not model_config.uses_rgb
            else "the RGB backbone is trained"
            if not model_config.freeze_rgb
            else "augmentation changes the images"
        )
        msg = f"cache_rgb_features=on is impossible: {reason}"
        raise PolicyError(msg)
    return possible and config.cache_rgb_features != "off"


# --- the command line ---------------------------------------------------------------------------


def _add_common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--data", required=True, type=Path, help="dataset folder (episode files + manifest.json)"
    )
    parser.add_argument("--out", required=True, type=Path, help="run folder to write")
    parser.add_argument("--config", type=Path, help="JSON/YAML file with 'model' and/or 'train' sections")
    parser.add_argument(
        "--recipe",
        choices=sorted(RECIPES),
        default="paper",
        help="paper (default: section 5.A, early stopping with patience 8, AMP on CUDA) or authors "
        "(the authors' runs: batch 64, 50 epochs, no early stopping, no AMP)",
    )
    parser.add_argument(
        "--train-rgb-projection",
        action="store_true",
        default=None,
        help="train the frozen RGB encoder's 576->128 projection (the authors freeze it too)",
    )
    parser.add_argument(
        "--rgb-weights",
        help="backbone initialisation: 'imagenet' (default; torchvision's cached file), 'none' or a file",
    )
    parser.add_argument("--epochs", type=int, dest="max_epochs", help="most epochs (default 50)")
    parser.add_argument("--batch-size", type=int, help="global batch size (default 64)")
    parser.add_argument("--lr", type=float, dest="learning_rate", help="AdamW learning rate (default 2e-4)")
    parser.add_argument(
        "--patience",
        type=int,
        dest="early_stopping_patience",
        help="early stopping after this many epochs without improvement (default 8; 0: never)",
    )
    parser.add_argument("--seed", type=int)
    parser.add_argument("--device", help="auto (default), cpu, cuda or cuda:N")
    parser.add_argument(
        "--num-workers", type=int, help="loader threads reading batches ahead, per process (default 2)"
    )
    parser.add_argument("--cache-rgb-features", choices=("auto", "on", "off"))
    parser.add_argument(
        "--augment-hflip", action="store_true", default=None, help="mirror samples, negate omega"
    )
    parser.add_argument("--max-batches-per-epoch", type=int, help="cut epochs short (smoke runs)")
    parser.add_argument(
        "--no-amp", action="store_false", dest="amp", default=None, help="no autocast on CUDA"
    )
    parser.add_argument(
        "--no-channels-last",
        action="store_false",
        dest="channels_last",
        default=None,
        help="NCHW convolutions",
    )
    parser.add_argument(
        "--progress", action="store_true", help="progress bars even when stderr is no terminal"
    )
    parser.add_argument(
        "--threads",
        type=int,
        help="torch threads per process (default: torch's; 1 is faster on a busy machine)",
    )


_TRAIN_FLAGS = (
    "max_epochs",
    "batch_size",
    "learning_rate",
    "early_stopping_patience",
    "seed",
    "device",
    "num_workers",
    "cache_rgb_features",
    "augment_hflip",
    "max_batches_per_epoch",
    "amp",
    "channels_last",
)


def _configs(
    args: argparse.Namespace, modality: str, split: str
) -> tuple[PolicyConfig, TrainConfig, set[str]]:
    model_overrides, from_file = load_config_file(args.config) if args.config else ({}, {})
    train_overrides = {**RECIPES[args.recipe], **from_file}
    explicit = set(train_overrides)
    for name in _TRAIN_FLAGS:
        value = getattr(args, name)
        if value is not None:
            train_overrides[name] = value
            explicit.add(name)
    train_overrides["split"] = split
    if args.rgb_weights is not None:
        model_overrides["rgb_weights"] = args.rgb_weights
    if args.train_rgb_projection is not None:
        model_overrides["train_rgb_projection"] = args.train_rgb_projection
    model_overrides["modality"] = modality
    if "input_height" not in model_overrides and "input_width" not in model_overrides:
        model_overrides.update(_input_size_of(args.data, split))
    return PolicyConfig.from_dict(model_overrides), TrainConfig.from_dict(train_overrides), explicit


def _input_size_of(data_dir: Path, split: str) -> dict[str, int]:
    from enavi_sync.formats.episode_file import read_header  # noqa: PLC0415 - only for this default

    refs = split_episodes(data_dir, split, "train")
    if not refs:
        msg = f"{data_dir}: split {split!r} has no training episodes"
        raise PolicyError(msg)
    header = read_header(refs[0].path)
    return {"input_height": header.height, "input_width": header.width}


def _runtime_flags(args: argparse.Namespace) -> bool:
    """Apply --threads; return whether to show progress bars."""
    if args.threads is not None:
        if args.threads < 1:
            msg = f"--threads {args.threads}: must be at least 1"
            raise PolicyError(msg)
        torch.set_num_threads(args.threads)
    return bool(args.progress or sys.stderr.isatty())


@command("enavi-train")
def main(argv: list[str] | None = None) -> int:
    """Train one ENP variant (or ``sweep``: all of them); see the module docstring."""
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "sweep":
        return _sweep_main(argv[1:])
    parser = argparse.ArgumentParser(
        prog="enavi-train",
        description="Train an ENP policy by behaviour cloning (or: enavi-train sweep --help).",
    )
    parser.add_argument(
        "--split", required=True, choices=sorted(SPLITS), help="the manifest split to train on"
    )
    parser.add_argument("--modality", required=True, choices=MODALITIES)
    parser.add_argument(
        "--resume", action="store_true", help="continue the run in --out from its last/ state"
    )
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    _add_common(parser)
    args = parser.parse_args(argv)
    model_config, train_config, explicit = _configs(args, args.modality, args.split)
    train_policy(
        args.data,
        args.out,
        model_config,
        train_config,
        resume=args.resume,
        overwrite=args.overwrite,
        progress=_runtime_flags(args),
        explicit_train_fields=explicit,
    )
    return 0


def _sweep_main(argv: list[str]) -> int:
    from enavi_policy.training.sweep import run_sweep  # noqa: PLC0415 - the sweep builds on this module

    parser = argparse.ArgumentParser(
        prog="enavi-train sweep",
        description="Train the paper's 12 variants (4 splits x 3 modalities) and write its Table 2.",
    )
    parser.add_argument("--splits", default=",".join(SPLITS), help="comma-separated (default: all four)")
    parser.add_argument(
        "--modalities", default=",".join(MODALITIES), help="comma-separated (default: all three)"
    )
    _add_common(parser)
    args = parser.parse_args(argv)
    splits = [s for s in args.splits.split(",") if s]
    modalities = [m for m in args.modalities.split(",") if m]
    for name, values, known in (("--splits", splits, SPLITS), ("--modalities", modalities, MODALITIES)):
        unknown = [v for v in values if v not in known]
        if unknown or not values:
            msg = f"{name}: unknown {', '.join(unknown) or '(empty)'}; choose from {', '.join(known)}"
            raise PolicyError(msg)
    model_config, train_config, _ = _configs(args, modalities[0], splits[0])
    results = run_sweep(
        args.data,
        args.out,
        splits=splits,
        modalities=modalities,
        model_config=model_config,
        train_config=train_config,
        progress=_runtime_flags(args),
    )
    print((Path(args.out) / "table2.md").read_text(encoding="utf-8"), end="")
    return 0 if results else 1


if __name__ == "__main__":
    sys.exit(main())
