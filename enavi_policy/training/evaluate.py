r"""``enavi-eval``: test MAE of trained policies and of the detector+PID baseline, per lighting.

::

    enavi-eval --checkpoint runs/rgb --checkpoint runs/event --checkpoint runs/fusion \\
        --data DATA [--split test] [--baseline detector-pid --detector hog|yolo|oracle] \\
        --report REPORT

Every method predicts ``[v, omega]`` for every frame of the chosen episodes; the expert's action
is the episode's ``action`` (odometry). MAE is over the frames whose action is known (NaN/inf
labels are counted and left out), linear in m/s, angular in rad/s, and "total" is their mean, as
in the paper's Table 3.

Episodes: ``--split test`` (default) is every held-out test episode of the checkpoint's training
split's paths under both lightings (the manifest's ``test_normal`` and ``test_low``), which is
what the zero-shot low-light study of Table 3 needs; any other part name of the manifest split
(``val``, ``test_normal``, ``test_low``, ``test_unseen_maps``, ...) is taken as it is. The
manifest split is the one the (first) checkpoint was trained on, or ``--manifest-split``.

Every report also has a "constant mean" row (the training split's mean action, predicted for
every frame) and a "constant median" row (its per-dimension median: the best constant under the L1
loss, which a policy that ignores its inputs converges to): the floors a learned policy must beat.

``REPORT/`` (written atomically, complete or absent; checked writable before the evaluation runs):

- ``table3.md``, ``summary.csv``: per method and lighting, frames and linear/angular/total MAE;
- ``episodes.csv``, ``episodes.md``: the same per episode;
- ``trajectories/<episode>.csv``: time, expert and every method's prediction per frame;
- ``plots/<episode>.png``: predicted vs expert ``v`` and ``omega`` over time (as Figure 4);
- ``report.json``: the inputs (checkpoints, data, split, episodes) and the baseline's tuned gains.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from tqdm import tqdm

from enavi_common.cli import atomic_output, check_output, command
from enavi_policy.errors import PolicyError
from enavi_policy.model.baseline import (
    DETECTORS,
    PidGains,
    detect_episode,
    make_detector,
    pid_actions,
    pid_features,
    tune_pid,
)
from enavi_policy.model.checkpoint import TRAIN_CONFIG_FILE, LoadedPolicy, load_policy, resolve_checkpoint
from enavi_policy.training.data import EpisodeRef, split_episodes
from enavi_policy.training.metrics import mae
from enavi_sync.formats import episode_file as ef

__all__ = [
    "EpisodeScore",
    "Method",
    "baseline_method",
    "constant_mean_method",
    "constant_median_method",
    "evaluate",
    "mae",
    "main",
    "policy_method",
    "select_episodes",
]

MODAL_NAMES = {"rgb": "RGB", "event": "Event", "fusion": "Fusion"}
LIGHTINGS = ("normal", "low")

Predictor = Callable[[Path], npt.NDArray[np.float32]]


@dataclasses.dataclass
class Method:
    """Something that predicts ``[v, omega]`` for every frame of an episode file.

    Attributes:
        name: how the report names it, e.g. ``"ENP-Fusion (runs/fusion)"``.
        modal: the sensing it uses (``"RGB"``, ``"Event"``, ``"Fusion"``, ``"-"``).
        predict: episode file -> (N, 2) float32 predictions in physical units.
        details: what the report records about it (checkpoint, gains, ...).
    """

    name: str
    modal: str
    predict: Predictor
    details: dict[str, Any] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass
class EpisodeScore:
    """One method on one episode."""

    method: str
    modal: str
    episode: str
    map: str
    route: str
    lighting: str
    frames: int
    scored_frames: int
    linear_mae_mps: float
    angular_mae_rps: float

    @property
    def total_mae(self) -> float:
        """Mean of the linear and angular MAE (the paper's "Total MAE")."""
        return (self.linear_mae_mps + self.angular_mae_rps) / 2


def _read_rows(path: Path, key: str) -> npt.NDArray[Any]:
    with ef.open_episode(path) as episode:
        return np.asarray(episode[key][:])


def policy_method(policy: LoadedPolicy, *, batch_size: int = 32, label: str | None = None) -> Method:
    """A trained policy as a :class:`Method` (batched inference over each episode)."""

    def predict(path: Path) -> npt.NDArray[np.float32]:
        chunks = []
        with ef.open_episode(path) as episode:
            for start in range(0, len(episode), batch_size):
                stop = min(start + batch_size, len(episode))
                rgb = episode[ef.RGB][start:stop] if policy.config.uses_rgb else None
                events = episode[ef.EVENTS][start:stop] if policy.config.uses_events else None
                chunks.append(policy.predict_batch(rgb, events))
        return np.concatenate(chunks) if chunks else np.zeros((0, 2), np.float32)

    modal = MODAL_NAMES[policy.modality]
    return Method(
        name=label or f"ENP-{modal}",
        modal=modal,
        predict=predict,
        details={"checkpoint": str(policy.checkpoint), "modality": policy.modality},
    )


def _training_actions(train: Sequence[EpisodeRef], statistic: str) -> npt.NDArray[np.float64]:
    actions = np.concatenate([_read_rows(r.path, ef.ACTION) for r in train]) if train else np.zeros((0, 2))
    actions = actions[np.isfinite(actions).all(axis=1)]
    if not len(actions):
        msg = f"no known training actions to take the {statistic} of"
        raise PolicyError(msg)
    return np.asarray(actions, dtype=np.float64)


def _constant_method(name: str, action: npt.NDArray[np.float32], key: str) -> Method:
    def predict(path: Path) -> npt.NDArray[np.float32]:
        with ef.open_episode(path) as episode:
            return np.tile(action, (len(episode), 1))

    return Method(name, "-", predict, {key: action.tolist()})


def constant_mean_method(train: Sequence[EpisodeRef]) -> Method:
    """The training episodes' mean action, predicted for every frame."""
    mean = _training_actions(train, "mean").mean(axis=0).astype(np.float32)
    return _constant_method("Constant mean (train)", mean, "mean_action")


def constant_median_method(train: Sequence[EpisodeRef]) -> Method:
    """The training episodes' per-dimension median action, predicted for every frame.

    Under the L1 loss the policies are trained with, the median, not the mean, is the best
    constant: a policy that has learnt nothing from its images converges to it. So this row is the
    floor a policy must beat to show that it uses what it sees.
    """
    median = np.median(_training_actions(train, "median"), axis=0).astype(np.float32)
    return _constant_method("Constant median (train)", median, "median_action")


def baseline_method(
    detector_name: str,
    train: Sequence[EpisodeRef],
    *,
    yolo_weights: Path | str = "yolov8n.pt",
    device: str = "cpu",
    progress: bool = False,
    warn: Callable[[str], None] | None = None,
) -> Method:
    """The detector+PID baseline with its gains tuned on the ``train`` episodes.

    A detector that (almost) never finds the person in the training frames leaves nothing to tune
    on: then the baseline is reported as what it would do on the robot, stand still, with a
    warning and ``untuned`` in the report, rather than failing the whole evaluation.
    """
    detector = make_detector(detector_name, yolo_weights=yolo_weights, device=device)
    tuning = []
    for ref in tqdm(train, desc=f"tuning PID ({detector_name})", disable=not progress, leave=False):
        boxes, t_s, width, height = detect_episode(detector, ref.path)
        tuning.append((pid_features(boxes, t_s, width, height), _read_rows(ref.path, ef.ACTION)))
    detected = float(np.mean(np.concatenate([f.visible for f, _ in tuning]))) if tuning else 0.0
    details: dict[str, Any] = {"detector": detector_name, "train_detection_rate": detected}
    label = {"hog": "HOG", "yolo": "YOLOv8n", "oracle": "Oracle"}[detector_name]
    try:
        gains = tune_pid(tuning)
        name = f"{label} + PID"
    except PolicyError as error:
        (warn or _warn)(f"{label} + PID is untuned and stands still: {error}")
        gains = PidGains(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0)
        name = f"{label} + PID (untuned)"
        details["untuned"] = str(error)
    details["gains"] = dataclasses.asdict(gains)

    def predict(path: Path) -> npt.NDArray[np.float32]:
        boxes, t_s, width, height = detect_episode(detector, path)
        return pid_actions(pid_features(boxes, t_s, width, height), gains)

    return Method(name, "RGB" if detector_name != "oracle" else "ground truth", predict, details)


def _warn(line: str) -> None:
    print(f"enavi-eval: warning: {line}", file=sys.stderr)


def select_episodes(data_dir: Path, manifest_split: str, part: str) -> list[EpisodeRef]:
    """The episodes ``--split part`` names (module docstring: ``test`` is both lightings)."""
    if part == "test":
        return split_episodes(data_dir, manifest_split, "test_normal") + split_episodes(
            data_dir, manifest_split, "test_low"
        )
    return split_episodes(data_dir, manifest_split, part)


def evaluate(
    methods: Sequence[Method], episodes: Sequence[EpisodeRef], *, progress: bool = False
) -> tuple[list[EpisodeScore], dict[str, dict[str, npt.NDArray[Any]]]]:
    """Run every method over every episode.

    Returns:
        ``(scores, trajectories)``: a score per (method, episode), and per episode its time,
        expert and predictions (``{"t_s", "expert", <method name>: (N, 2)}``).
    """
    scores: list[EpisodeScore] = []
    trajectories: dict[str, dict[str, npt.NDArray[Any]]] = {}
    for ref in tqdm(episodes, desc="evaluating", disable=not progress, leave=False):
        expert = _read_rows(ref.path, ef.ACTION).astype(np.float32)
        t_ns = _read_rows(ref.path, ef.T_HOST_NS).astype(np.int64)
        trajectory: dict[str, npt.NDArray[Any]] = {
            "t_s": (t_ns - t_ns[0]) * 1e-9 if len(t_ns) else np.zeros(0),
            "expert": expert,
        }
        for method in methods:
            predicted = method.predict(ref.path)
            linear, angular, scored = mae(predicted, expert)
            trajectory[method.name] = predicted
            scores.append(
                EpisodeScore(
                    method.name,
                    method.modal,
                    ref.name,
                    ref.map,
                    ref.route,
                    ref.lighting,
                    len(expert),
                    scored,
                    linear,
                    angular,
                )
            )
        trajectories[ref.name] = trajectory
    return scores, trajectories


def _pooled(scores: Sequence[EpisodeScore]) -> tuple[float, float, int]:
    """Frame-weighted MAE over several episodes."""
    frames = sum(s.scored_frames for s in scores)
    if not frames:
        return math.nan, math.nan, 0
    linear = sum(s.linear_mae_mps * s.scored_frames for s in scores if s.scored_frames) / frames
    angular = sum(s.angular_mae_rps * s.scored_frames for s in scores if s.scored_frames) / frames
    return linear, angular, frames


def _fmt(value: float) -> str:
    return "-" if not math.isfinite(value) else f"{value:.4f}"


def _summary_rows(methods: Sequence[Method], scores: Sequence[EpisodeScore]) -> list[dict[str, Any]]:
    rows = []
    lightings = [light for light in LIGHTINGS if any(s.lighting == light for s in scores)]
    lightings += sorted({s.lighting for s in scores} - set(LIGHTINGS))
    for method in methods:
        for lighting in lightings:
            chosen = [s for s in scores if s.method == method.name and s.lighting == lighting]
            linear, angular, frames = _pooled(chosen)
            rows.append(
                {
                    "method": method.name,
                    "modal": method.modal,
                    "lighting": lighting,
                    "episodes": len(chosen),
                    "frames": frames,
                    "linear_mae_mps": linear,
                    "angular_mae_rps": angular,
                    "total_mae": (linear + angular) / 2,
                }
            )
    return rows


def _table3(methods: Sequence[Method], summary: Sequence[dict[str, Any]]) -> str:
    lightings = list(dict.fromkeys(r["lighting"] for r in summary))
    head = "| Method | Modal | " + " | ".join(
        f"{light.capitalize()}-Light {what}"
        for light in lightings
        for what in ("Linear MAE", "Angular MAE", "Total MAE")
    )
    lines = [head + " |", "|---|---|" + "---|" * (3 * len(lightings))]
    best = {
        light: min(
            (r["total_mae"] for r in summary if r["lighting"] == light and math.isfinite(r["total_mae"])),
            default=math.nan,
        )
        for light in lightings
    }
    for method in methods:
        cells = [method.name, method.modal]
        for light in lightings:
            row = next(r for r in summary if r["method"] == method.name and r["lighting"] == light)
            total = _fmt(row["total_mae"])
            cells += [
                _fmt(row["linear_mae_mps"]),
                _fmt(row["angular_mae_rps"]),
                f"**{total}**" if row["total_mae"] == best[light] else total,
            ]
        lines.append("| " + " | ".join(cells) + " |")
    frames = {
        light: max((r["frames"] for r in summary if r["lighting"] == light), default=0) for light in lightings
    }
    episodes = {
        light: max((r["episodes"] for r in summary if r["lighting"] == light), default=0)
        for light in lightings
    }
    lines += [
        "",
        "Linear MAE in m/s, angular MAE in rad/s, total = their mean; frame-weighted over "
        + ", ".join(
            f"{episodes[light]} {light}-light episodes ({frames[light]} frames)" for light in lightings
        )
        + ". Bold: the lowest total per lighting.",
    ]
    return "\n".join(lines) + "\n"


def _write_csv(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    with path.open("w", newline="", encoding="utf-8") as stream:
        if not rows:
            return
        writer = csv.DictWriter(stream, fieldnames=list(rows[0]))
        writer.writeheader()
        for row in rows:
            writer.writerow({k: f"{v:.6g}" if isinstance(v, float) else v for k, v in row.items()})


def _plot(path: Path, name: str, trajectory: dict[str, npt.NDArray[Any]], methods: Sequence[Method]) -> None:
    import matplotlib  # noqa: PLC0415 - plotting is only needed here

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    t = trajectory["t_s"]
    figure, axes = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
    for axis, column, label in (
        (axes[0], 0, "linear velocity v (m/s)"),
        (axes[1], 1, "angular rate ω (rad/s)"),
    ):
        axis.plot(t, trajectory["expert"][:, column], color="black", linewidth=1.6, label="expert")
        for method in methods:
            axis.plot(t, trajectory[method.name][:, column], linewidth=1.0, label=method.name)
        axis.set_ylabel(label)
        axis.grid(alpha=0.3)
    axes[1].set_xlabel("time (s)")
    axes[0].set_title(name)
    axes[0].legend(fontsize=7, loc="upper right")
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def write_report(
    report_dir: Path,
    methods: Sequence[Method],
    scores: Sequence[EpisodeScore],
    trajectories: dict[str, dict[str, npt.NDArray[Any]]],
    inputs: dict[str, Any],
    *,
    overwrite: bool = False,
    plots: bool = True,
) -> str:
    """Write the report folder atomically; return the Table-3 Markdown."""
    summary = _summary_rows(methods, scores)
    table = _table3(methods, summary)
    with atomic_output(report_dir, directory=True, overwrite=overwrite) as temporary:
        (temporary / "table3.md").write_text(table, encoding="utf-8")
        _write_csv(temporary / "summary.csv", summary)
        episode_rows = [{**dataclasses.asdict(s), "total_mae": s.total_mae} for s in scores]
        _write_csv(temporary / "episodes.csv", episode_rows)
        lines = [
            "| Method | Episode | Map | Path | Lighting | Frames | Linear MAE | Angular MAE | Total MAE |"
        ]
        lines.append("|---|---|---|---|---|---|---|---|---|")
        lines += [
            f"| {s.method} | {s.episode} | {s.map} | {s.route} | {s.lighting} | "
            f"{s.scored_frames}/{s.frames} | {_fmt(s.linear_mae_mps)} | {_fmt(s.angular_mae_rps)} | "
            f"{_fmt(s.total_mae)} |"
            for s in scores
        ]
        (temporary / "episodes.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
        (temporary / "trajectories").mkdir()
        if plots:
            (temporary / "plots").mkdir()
        for name, trajectory in trajectories.items():
            columns = {"t_s": trajectory["t_s"], "expert_v_mps": trajectory["expert"][:, 0]}
            columns["expert_omega_rps"] = trajectory["expert"][:, 1]
            for method in methods:
                columns[f"{method.name} v_mps"] = trajectory[method.name][:, 0]
                columns[f"{method.name} omega_rps"] = trajectory[method.name][:, 1]
            with (temporary / "trajectories" / f"{name}.csv").open(
                "w", newline="", encoding="utf-8"
            ) as stream:
                writer = csv.writer(stream)
                writer.writerow(columns)
                writer.writerows(zip(*(np.asarray(c).tolist() for c in columns.values()), strict=True))
            if plots:
                _plot(temporary / "plots" / f"{name}.png", name, trajectory, methods)
        document = {**inputs, "methods": [{"name": m.name, "modal": m.modal, **m.details} for m in methods]}
        (temporary / "report.json").write_text(json.dumps(document, indent=2) + "\n", encoding="utf-8")
    return table


def _labels(policies: Sequence[LoadedPolicy]) -> list[str]:
    """``ENP-<Modal>``; with the run folder's name added where two share a modality."""
    base = [f"ENP-{MODAL_NAMES[p.modality]}" for p in policies]
    labels = list(base)
    for index, policy in enumerate(policies):
        if base.count(base[index]) > 1:
            run = policy.checkpoint.parent if policy.checkpoint.name == "best" else policy.checkpoint
            labels[index] = f"{labels[index]} ({run.name})"
    if len(set(labels)) < len(labels):
        labels = [f"{label} [{i + 1}]" for i, label in enumerate(labels)]
    return labels


def _training_split(checkpoint: Path) -> str:
    path = resolve_checkpoint(checkpoint) / TRAIN_CONFIG_FILE
    try:
        return str(json.loads(path.read_text(encoding="utf-8"))["split"])
    except (OSError, json.JSONDecodeError, KeyError) as error:
        msg = f"{path}: cannot tell the checkpoint's training split ({error}); pass --manifest-split"
        raise PolicyError(msg) from error


@command("enavi-eval")
def main(argv: list[str] | None = None) -> int:
    """Evaluate policies and/or the baseline on a dataset's test episodes; see the module docstring."""
    parser = argparse.ArgumentParser(
        prog="enavi-eval", description="Test MAE per lighting, like the paper's Table 3."
    )
    parser.add_argument(
        "--checkpoint", type=Path, action="append", default=[], help="a checkpoint (repeatable)"
    )
    parser.add_argument(
        "--data", type=Path, required=True, help="dataset folder (episode files + manifest.json)"
    )
    parser.add_argument(
        "--split", default="test", help="episodes: 'test' (both lightings, default) or a manifest part name"
    )
    parser.add_argument("--manifest-split", help="the manifest split (default: the first checkpoint's)")
    parser.add_argument("--report", type=Path, required=True, help="report folder to write")
    parser.add_argument(
        "--baseline", choices=("detector-pid",), help="also evaluate the detector+PID baseline"
    )
    parser.add_argument(
        "--detector", choices=DETECTORS, default="hog", help="the baseline's detector (default hog)"
    )
    parser.add_argument("--yolo-weights", type=Path, default=Path("yolov8n.pt"), help="YOLO weight file")
    parser.add_argument("--device", default="cpu", help="torch device for the policies (default cpu)")
    parser.add_argument("--no-plots", action="store_true", help="skip the PNG trajectory plots")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing report")
    parser.add_argument(
        "--progress", action="store_true", help="progress bars even when stderr is no terminal"
    )
    parser.add_argument("--threads", type=int, help="torch threads (default: torch's)")
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    progress = bool(args.progress or sys.stderr.isatty())
    if args.threads is not None:
        torch.set_num_threads(max(1, args.threads))
    if not args.checkpoint and not args.baseline:
        parser.error("give at least one --checkpoint or --baseline detector-pid")
    check_output(args.report, overwrite=args.overwrite)  # before the evaluation, not after it
    if args.manifest_split:
        manifest_split = args.manifest_split
    elif args.checkpoint:
        manifest_split = _training_split(args.checkpoint[0])
    else:
        parser.error(
            "--baseline without --checkpoint needs --manifest-split (whose train part tunes the gains)"
        )
    episodes = select_episodes(args.data, manifest_split, args.split)
    if not episodes:
        msg = f"{args.data}: split {manifest_split!r} has no {args.split!r} episodes"
        raise PolicyError(msg)
    train = split_episodes(args.data, manifest_split, "train")
    for ref in (*episodes, *train):
        ef.read_header(ref.path)  # a damaged episode file is refused now, not halfway through
    policies = [load_policy(c, device=args.device) for c in args.checkpoint]
    methods = [policy_method(p, label=label) for p, label in zip(policies, _labels(policies), strict=True)]
    if args.baseline:
        methods.append(
            baseline_method(
                args.detector, train, yolo_weights=args.yolo_weights, device=args.device, progress=progress
            )
        )
    methods.append(constant_mean_method(train))
    methods.append(constant_median_method(train))
    scores, trajectories = evaluate(methods, episodes, progress=progress)
    inputs = {
        "data": str(args.data),
        "manifest_split": manifest_split,
        "split": args.split,
        "episodes": [e.name for e in episodes],
    }
    table = write_report(
        args.report, methods, scores, trajectories, inputs, overwrite=args.overwrite, plots=not args.no_plots
    )
    print(table, end="")
    return 0


def gains_from_report(report_dir: Path | str) -> PidGains | None:
    """The baseline gains a report recorded (``None`` if it evaluated no baseline)."""
    document = json.loads((Path(report_dir) / "report.json").read_text(encoding="utf-8"))
    for method in document["methods"]:
        if "gains" in method:
            return PidGains(**method["gains"])
    return None


if __name__ == "__main__":
    sys.exit(main())
