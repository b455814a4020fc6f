"""The demo's report: ``DIR/report/README.md`` (its tables), the replay and path plots.

Everything here reads what the stages wrote (tables, summaries, the replay's and the closed loop's
JSON, the simulator's ground truth) and writes nothing but the report's files.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from enavi_apps.demo.plans import (
    BAGS_TRAIN,
    CLOSED_LOOP,
    DATASET,
    EVALUATION,
    EVALUATION_UNSEEN,
    MODALITY_TITLES,
    REPLAY,
    RUNS,
    DemoError,
    DemoSettings,
)
from enavi_apps.stages import StageOutcome

__all__ = [
    "CLOSED_LOOP_DRIVERS",
    "closed_loop_metrics",
    "closed_loop_table",
    "first_test_episode",
    "format_figure",
    "plot_paths",
    "plot_replay",
    "report_markdown",
    "test_episodes",
]


def plot_replay(result: Path, png: Path) -> None:
    """Expert, model output and Twist sent over time, from enavi-replay's per-frame record."""
    from matplotlib.figure import Figure  # noqa: PLC0415

    document = json.loads(result.read_text(encoding="utf-8"))
    frames = document["frames"]
    if not frames:
        msg = f"{result}: the replay answered no observation"
        raise DemoError(msg)
    keys = {"expert": "expert", "model output": "model", "Twist sent": "twist"}
    t0 = frames[0]["stamp_ns"]
    t_s = np.array([(f["stamp_ns"] - t0) / 1e9 for f in frames])
    figure = Figure(figsize=(9, 5), dpi=110)
    for row, (unit, column) in enumerate((("v (m/s)", 0), ("ω (rad/s)", 1)), 1):
        axis = figure.add_subplot(2, 1, row)
        for label, key in keys.items():
            values = np.array([np.nan if f[key] is None else f[key][column] for f in frames], dtype=float)
            axis.plot(t_s, values, label=label, linewidth=1.6 if key == "expert" else 1.0)
        axis.set_ylabel(unit)
        axis.grid(alpha=0.3)
    figure.axes[0].set_title(f"enavi-replay: {Path(document['bag']).name} through the sync and policy nodes")
    figure.axes[0].legend(fontsize=7)
    figure.axes[1].set_xlabel("time (s)")
    figure.tight_layout()
    figure.savefig(png)


CLOSED_LOOP_DRIVERS = {"ENP-Fusion": "fusion.json", "expert (reference)": "expert.json"}
"""The closed-loop runs: the exported policy, and the simulated teleoperator on the same episode."""


def closed_loop_metrics(folder: Path) -> dict[str, dict[str, Any]]:
    """The final FollowingMetrics of each closed-loop run, by driver."""
    metrics = {}
    for label, name in CLOSED_LOOP_DRIVERS.items():
        document = json.loads((folder / CLOSED_LOOP / name).read_text(encoding="utf-8"))
        metrics[label] = document["metrics"]
    return metrics


def closed_loop_table(folder: Path) -> list[str]:
    """The closed-loop runs as Markdown table lines."""
    lines = [
        "| driver | person in view | mean distance m | distance error m | losses | collisions | travelled m "
        "| path progress |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for label, m in closed_loop_metrics(folder).items():
        lines.append(
            f"| {label} | {format_figure(m['person_in_view_fraction'])} | "
            f"{format_figure(m['mean_distance_m'])} | "
            f"{format_figure(m['mean_distance_error_m'])} | {m['losses']} | {m['collisions']} | "
            f"{format_figure(m['travelled_m'])} | {format_figure(m['path_progress_fraction'])} |"
        )
    return lines


def format_figure(value: Any) -> str:
    """A figure for the report: three significant digits, ``n/a`` for a missing one."""
    return "n/a" if value is None else f"{float(value):.3g}"


def test_episodes(folder: Path, lighting: str) -> list[str]:
    """The training map's held-out test episodes under ``lighting`` (their bags are in bags/train_map)."""
    manifest = json.loads((folder / DATASET / "manifest.json").read_text(encoding="utf-8"))
    return sorted(
        e["name"]
        for e in manifest["episodes"]
        if e["role"] == "test" and e["lighting"] == lighting and e["map"] == manifest["train_map"]
    )


def first_test_episode(folder: Path) -> str:
    """The first normal-light test episode of the training map."""
    names = test_episodes(folder, "normal")
    if not names:
        msg = f"{folder / DATASET}: no normal-light test episode on the training map"
        raise DemoError(msg)
    return names[0]


def plot_paths(folder: Path, episodes: Sequence[str], png: Path) -> None:
    """The robot's and the person's paths in the map frame, from the simulator's ground truth."""
    from matplotlib.figure import Figure  # noqa: PLC0415

    figure = Figure(figsize=(4.2 * len(episodes), 4.2), dpi=110)
    for column, name in enumerate(episodes, 1):
        axis = figure.add_subplot(1, len(episodes), column)
        with np.load(folder / BAGS_TRAIN / name / "enavi_ground_truth.npz", allow_pickle=False) as truth:
            pose = truth["robot_pose"]
            relative = truth["person_xy_m"]
        cos, sin = np.cos(pose[:, 2]), np.sin(pose[:, 2])
        person_x = pose[:, 0] + cos * relative[:, 0] - sin * relative[:, 1]
        person_y = pose[:, 1] + sin * relative[:, 0] + cos * relative[:, 1]
        axis.plot(person_x, person_y, color="tab:orange", label="person")
        axis.plot(pose[:, 0], pose[:, 1], color="tab:blue", label="robot (expert)")
        axis.plot(pose[0, 0], pose[0, 1], "o", color="tab:blue")
        axis.set_aspect("equal", adjustable="datalim")
        axis.set_title(name, fontsize=8)
        axis.set_xlabel("x (m)")
        axis.set_ylabel("y (m)")
        axis.grid(alpha=0.3)
        axis.legend(fontsize=7)
    figure.tight_layout()
    figure.savefig(png)


def report_markdown(
    folder: Path, settings: DemoSettings, outcomes: Sequence[StageOutcome], test: str, low: str
) -> str:
    """The report's README.md: the tables, the replay, the closed loop, the pictures, the stages."""
    plan = settings.plan
    lines = [
        "# eNavi demo report",
        "",
        f"Plan `{plan.name}` (`enavi-demo{' --quick' if plan.name == 'quick' else ''}"
        f"{' --starts spread' if plan.starts == 'spread' else ''}`), "
        f"RGB encoder initialisation `{settings.rgb_weights}`, policies trained on split `{plan.split}` "
        f"(normal light) at {plan.output_width}x{plan.output_height} pixels.",
        "",
        "## Test MAE per lighting (Table 3 layout)",
        "",
        (folder / EVALUATION / "table3.md").read_text(encoding="utf-8").strip(),
        "",
    ]
    unseen = folder / EVALUATION_UNSEEN / "table3.md"
    if unseen.is_file():
        lines += ["## Maps never trained on", "", unseen.read_text(encoding="utf-8").strip(), ""]
    lines += [
        "## Training",
        "",
        "| policy | epochs | best epoch | best validation MAE | wall s |",
        "|---|---|---|---|---|",
    ]
    for modality, title in MODALITY_TITLES.items():
        summary = json.loads((folder / RUNS / modality / "summary.json").read_text(encoding="utf-8"))
        lines.append(
            f"| {title} | {summary['epochs_run']} | {summary['best_epoch']} | "
            f"{summary['best_val_mae_total']:.4f} | {summary['wall_time_s']:.0f} |"
        )
    replay = json.loads((folder / REPLAY / "replay.json").read_text(encoding="utf-8"))
    latency = replay["latency_ms"]["observation_to_twist"]
    lines += [
        "",
        "## Replay through the nodes",
        "",
        f"`enavi-replay` played `{Path(replay['bag']).name}` through enavi-sync-node and enavi-policy-node "
        f"(ENP-Fusion, ONNX): {replay['answered']} of {replay['observations']} observations answered, "
        f"{replay['twists']} Twists.",
        "",
        "| | linear MAE m/s | angular MAE rad/s | total MAE |",
        "|---|---|---|---|",
    ]
    for label, key in (
        ("model output", "model_mae"),
        ("Twist sent (clamped, rate-limited)", "commanded_mae"),
    ):
        values = replay[key]
        lines.append(
            f"| {label} | {format_figure(values['linear_mps'])} | {format_figure(values['angular_rps'])} | "
            f"{format_figure(values['total'])} |"
        )
    lines += [
        "",
        f"observation->Twist (wall clock, ms): p50 {format_figure(latency['p50'])}, "
        f"p90 {format_figure(latency['p90'])}, "
        f"p99 {format_figure(latency['p99'])}, max {format_figure(latency['max'])}.",
        "",
        "![replay](plots/replay.png)",
        "",
        f"## Closed loop ({plan.closed_loop_duration_s:g} simulated seconds, `enavi-closed-loop`)",
        "",
        *closed_loop_table(folder),
        "",
    ]
    lines += [
        "## Pictures",
        "",
        f"Preview of `{test}` (normal light): RGB, events over grey RGB (ON red, OFF blue), actions:",
        "",
        "![normal light](preview_normal.png)",
        "",
        f"Preview of `{low}` (low light):",
        "",
        "![low light](preview_low.png)",
        "",
        "Paths of the robot (driven by the expert) and the person, map frame:",
        "",
        "![paths](plots/paths.png)",
        "",
        "Predicted and expert actions per test episode: `plots/<episode>.png`.",
        "",
        "## Stages",
        "",
        "| stage | wall s | CPU s | result |",
        "|---|---|---|---|",
    ]
    lines += [
        f"| {o.name} | {o.seconds:.1f}{' (earlier run)' if o.skipped else ''} | "
        f"{format_figure(o.cpu_seconds)} | "
        f"{o.summary} |"
        for o in outcomes
    ]
    cpu = [o.cpu_seconds for o in outcomes if o.cpu_seconds is not None]
    lines.append(
        f"| total (without this stage) | {sum(o.seconds for o in outcomes):.1f} | {sum(cpu):.1f} | |"
    )
    load = os.getloadavg()
    lines += [
        "",
        f"Load average when the report was written: {load[0]:.2f}, {load[1]:.2f}, {load[2]:.2f} "
        f"on {os.cpu_count()} CPUs.",
        "",
    ]
    return "\n".join(lines)
