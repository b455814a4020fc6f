"""``enavi-train sweep``: the paper's 12 variants (4 splits x 3 modalities) and its Table 2.

Each (split, modality) pair trains into ``OUT/<split>/<modality>`` with :func:`train_policy`
(finished variants are read back, interrupted ones resumed); :func:`write_table2` writes the
epochs run, best epoch and best validation MAE per variant as ``table2.csv`` and ``table2.md``.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from pathlib import Path
from typing import TextIO

from enavi_common.cli import atomic_output
from enavi_policy.model.checkpoint import CONFIG_FILE
from enavi_policy.model.configuration import PolicyConfig, TrainConfig
from enavi_policy.training.train import SUMMARY_FILE, TrainResult, train_policy

__all__ = ["run_sweep", "write_table2"]


def run_sweep(
    data_dir: Path | str,
    out_dir: Path | str,
    *,
    splits: Sequence[str],
    modalities: Sequence[str],
    model_config: PolicyConfig,
    train_config: TrainConfig,
    progress: bool = False,
    log: TextIO | None = None,
) -> list[TrainResult]:
    """Train every (split, modality) variant and write Table 2 (``table2.csv``, ``table2.md``).

    Finished variants (``summary.json`` present) are read back, not retrained; a variant with a
    ``last/`` state is resumed.
    """
    out_dir = Path(out_dir)
    results = []
    for split in splits:
        for modality in modalities:
            run = out_dir / split / modality
            summary = run / SUMMARY_FILE
            if summary.is_file():
                results.append(TrainResult(**json.loads(summary.read_text(encoding="utf-8"))))
                continue
            resume = (run / "last" / CONFIG_FILE).is_file()
            results.append(
                train_policy(
                    data_dir,
                    run,
                    model_config.replace(modality=modality),
                    train_config.replace(split=split),
                    resume=resume,
                    overwrite=not resume,
                    progress=progress,
                    explicit_train_fields=set(),
                    log=log,
                )
            )
    write_table2(out_dir, results, train_config=train_config)
    return results


def write_table2(
    out_dir: Path, results: Sequence[TrainResult], *, train_config: TrainConfig | None = None
) -> None:
    """Write the paper's Table 2 layout from finished runs, as CSV and Markdown.

    ``train_config`` (the sweep's recipe; default: the paper's) words the footnote.
    """
    recipe = train_config or TrainConfig()
    patience = recipe.early_stopping_patience
    stopping = f"early stopping with patience {patience}" if patience else "no early stopping"
    with (
        atomic_output(out_dir / "table2.csv", overwrite=True) as temporary,
        temporary.open("w", newline="", encoding="utf-8") as stream,
    ):
        writer = csv.writer(stream)
        writer.writerow(["split", "modality", "epochs_run", "best_epoch", "best_val_mae_total", "stopped"])
        for r in results:
            writer.writerow(
                [r.split, r.modality, r.epochs_run, r.best_epoch, f"{r.best_val_mae_total:.4f}", r.stopped]
            )
    lines = [
        "| Variation | Modal | Train* | Best | MAE |",
        "|---|---|---|---|---|",
    ]
    for split in dict.fromkeys(r.split for r in results):
        rows = [r for r in results if r.split == split]
        best = min(r.best_val_mae_total for r in rows)
        for r in rows:
            mae = f"{r.best_val_mae_total:.4f}"
            lines.append(
                f"| {split} | {r.modality} | {r.epochs_run} | {r.best_epoch} | "
                f"{f'**{mae}**' if r.best_val_mae_total == best else mae} |"
            )
    lines += [
        "",
        f"Train*: epochs run ({stopping}, at most {recipe.max_epochs}); Best: the epoch of the lowest "
        "validation MAE; MAE: mean of linear (m/s) and angular (rad/s) validation MAE at that epoch.",
    ]
    with atomic_output(out_dir / "table2.md", overwrite=True) as temporary:
        temporary.write_text("\n".join(lines) + "\n", encoding="utf-8")
