r"""``enavi-demo``: the whole eNavi pipeline on the synthetic world, from bags to a report.

::

    enavi-demo [--quick] [--out DIR] [--threads N] [--starts origin|spread] [--progress] [--list]

Stages, each one of the project's own commands called through its ``main(argv)`` (or, for the
ROS stages, as a child process):

1. ``simulate-train-map``, ``simulate-other-maps``, ``simulate-calibration``: ``enavi-sim``
   writes the robot's bags: the training map with several paths and both subjects under normal and
   low light, held-out maps, and a blinking-checkerboard calibration episode (``--starts
   spread``: the person episodes start along their paths, so that short episodes include turns).
2. ``calibrate``: ``enavi-calibrate`` fits the RGB -> event homography from the calibration episode.
3. ``convert``: ``enavi-convert`` synchronizes every person episode into HDF5 episode files with that
   homography and a manifest with the paper's splits.
4. ``train-rgb``, ``train-event``, ``train-fusion``: ``enavi-train`` on the normal-light training
   episodes.
5. ``evaluate``: ``enavi-eval`` on the held-out test episodes under normal and low light (the
   paper's Table 3), printed; ``evaluate-unseen-maps``: the same on the maps never trained on.
6. ``export``: ``enavi-export`` writes ENP-Fusion as ONNX, the file the policy node runs.
7. ``replay``: ``enavi-replay`` plays one bag through ``enavi-sync-node`` and ``enavi-policy-node``.
8. ``closed-loop``: ``enavi-closed-loop`` lets the exported policy drive one episode of
   ``enavi-sim-node``.
9. ``report``: ``DIR/report/`` with ``README.md`` (the tables), the trajectory plots and a
   preview strip of RGB and event frames (``enavi-dataset preview``).

A rerun skips the stages that finished (:mod:`enavi_apps.stages`: a completion marker is
written only after a stage's outputs are complete), so an interrupted demo continues where it
stopped. A failing stage ends the run with ``enavi-demo: stage <name> failed: <reason>`` and
exit status 1. ``--quick`` is the same pipeline, smaller (fewer, shorter episodes, fewer epochs);
a folder made by one plan is refused by the other.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import yaml

from enavi_apps.demo.plans import (
    BAGS_CALIBRATION,
    BAGS_OTHER,
    BAGS_TRAIN,
    CALIBRATION,
    CLOSED_LOOP,
    DATASET,
    EVALUATION,
    EVALUATION_UNSEEN,
    LOGS,
    MODALITY_TITLES,
    MODELS,
    PLAN_FILE,
    PLANS,
    REPLAY,
    REPORT,
    RUNS,
    DemoError,
    DemoPlan,
    DemoSettings,
)
from enavi_apps.demo.report import (
    CLOSED_LOOP_DRIVERS,
    closed_loop_metrics,
    first_test_episode,
    format_figure,
    plot_paths,
    plot_replay,
    report_markdown,
    test_episodes,
)
from enavi_apps.stages import MARKER_FOLDER, Stage, StageOutcome, run_stages
from enavi_common.cli import EnaviError, atomic_output, command

__all__ = ["PLANS", "DemoError", "DemoPlan", "build_stages", "main"]

# --- calling the project's commands -------------------------------------------------------------


def _inner(function: Callable[..., int]) -> Callable[..., int]:
    """The command's body without its one-line error wrapper: its EnaviError reaches the stage."""
    return getattr(function, "__wrapped__", function)


def call(prog: str, function: Callable[..., int], argv: Sequence[str], log: Path) -> None:
    """Run a console script's ``main(argv)`` in this process, its standard output into ``log``.

    Raises:
        EnaviError: the command's own reason (``<prog>: <reason>``), or its exit status when it
            returned one without raising.
    """
    log.parent.mkdir(parents=True, exist_ok=True)
    with log.open("a", encoding="utf-8") as stream:
        stream.write(f"$ {prog} {' '.join(argv)}\n")
        stream.flush()
        try:
            with contextlib.redirect_stdout(stream):
                status = _inner(function)(list(argv))
        except EnaviError as error:
            raise EnaviError(f"{prog}: {error}") from error
    if status != 0:
        msg = f"{prog} exited with status {status} (its output: {log})"
        raise EnaviError(msg)


def _ros_environment() -> dict[str, str]:
    """The child processes' environment: local discovery, a domain of their own unless one is set."""
    environment = {k: v for k, v in os.environ.items() if k != "_ROS_WHEELS_BOOTSTRAP_COMPLETE"}
    environment.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    environment.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 100))
    return environment


def call_process(prog: str, module: str, argv: Sequence[str], log: Path) -> None:
    """Run command ``prog`` (``python -m module``) as a child process, its stdout into ``log``.

    The ROS stages run this way: their nodes get a process (and rclpy) of their own.

    Ctrl-C reaches the child too (same process group); the demo waits for it to end and stops.

    Raises:
        EnaviError: the child's last line on stderr when it failed, with its exit status.
    """
    log.parent.mkdir(parents=True, exist_ok=True)
    command_line = [sys.executable, "-m", module, *argv]
    with log.open("a", encoding="utf-8") as stream:
        stream.write(f"$ {' '.join(command_line)}\n")
        stream.flush()
        process = subprocess.Popen(
            command_line, stdout=stream, stderr=subprocess.PIPE, text=True, env=_ros_environment()
        )
        try:
            _, errors = process.communicate()
        except KeyboardInterrupt:
            process.wait()
            raise
        stream.write(errors)
    if process.returncode != 0:
        lines = [line for line in errors.splitlines() if line.strip()]
        reason = lines[-1] if lines else f"{prog} exited with status {process.returncode}"
        msg = f"{reason} (exit status {process.returncode}; log: {log})"
        raise EnaviError(msg)


# --- the stages ---------------------------------------------------------------------------------


def _episodes(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_dir() and (p / "enavi_episode.yaml").is_file())


def _simulate(settings: DemoSettings, out: str, extra: Sequence[str]) -> Callable[[Path], str]:
    from enavi_sim.cli import main as sim_main  # noqa: PLC0415 - each stage imports what it runs

    def run(folder: Path) -> str:
        with atomic_output(folder / out, directory=True) as temporary:
            argv = ["--preset", "demo", "--out", str(temporary), "--seed", "7", *extra]
            if settings.progress:
                argv.append("--progress")
            call("enavi-sim", sim_main, argv, folder / LOGS / "simulate.log")
        run_file = yaml.safe_load((folder / out / "enavi_sim.yaml").read_text(encoding="utf-8"))
        episodes = run_file["episodes"]
        seconds = sum(e["duration_s"] for e in episodes)
        frames = sum(e["frames"] for e in episodes)
        return f"{len(episodes)} episodes, {seconds:.0f} s simulated, {frames} RGB frames -> {out}"

    return run


def _calibrate(folder: Path, plan: DemoPlan) -> str:
    from enavi_sync.commands.calibrate import main as calibrate_main  # noqa: PLC0415

    episodes = _episodes(folder / BAGS_CALIBRATION)
    if not episodes:
        msg = f"no calibration episode in {folder / BAGS_CALIBRATION}"
        raise DemoError(msg)
    with atomic_output(folder / CALIBRATION, directory=True) as temporary:
        homography = temporary / "homography.yaml"
        call(
            "enavi-calibrate",
            calibrate_main,
            [str(episodes[0]), "--out", str(homography)],
            folder / LOGS / "calibrate.log",
        )
        final = (folder / CALIBRATION / "homography.yaml").resolve()
        sync = {
            "output_width": plan.output_width,
            "output_height": plan.output_height,
            "homography_file": str(final),
        }
        # A ROS parameter file: enavi-convert reads it, and so do the sync nodes of the ROS stages.
        document = {"/**": {"ros__parameters": sync}}
        (temporary / "sync.yaml").write_text(yaml.safe_dump(document, sort_keys=False), encoding="utf-8")
    calibration = yaml.safe_load((folder / CALIBRATION / "homography.yaml").read_text(encoding="utf-8"))
    lines = (folder / LOGS / "calibrate.log").read_text(encoding="utf-8").splitlines()
    truth = [line.split("RMS ")[-1] for line in lines if "true homography" in line]
    against = f", {truth[-1]} from the simulator's true homography" if truth else ""
    return (
        f"{calibration['inliers']} corner pairs, reprojection RMS {calibration['rms_error_px']:.2f} px"
        f"{against}"
    )


def _convert(folder: Path, settings: DemoSettings) -> str:
    from enavi_sync.commands.convert import main as convert_main  # noqa: PLC0415
    from enavi_sync.commands.dataset import main as dataset_main  # noqa: PLC0415

    bags = [str(p) for p in (*_episodes(folder / BAGS_TRAIN), *_episodes(folder / BAGS_OTHER))]
    log = folder / LOGS / "convert.log"
    with atomic_output(folder / DATASET, directory=True) as temporary:
        argv = [*bags, "--out", str(temporary), "--params", str(folder / CALIBRATION / "sync.yaml")]
        argv += ["--jobs", "2"]
        if settings.progress:
            argv.append("--progress")
        call("enavi-convert", convert_main, argv, log)
        call("enavi-dataset", dataset_main, ["split", str(temporary), "--train-map", "office_a"], log)
    manifest = json.loads((folder / DATASET / "manifest.json").read_text(encoding="utf-8"))
    parts = manifest["splits"][settings.plan.split]
    frames = sum(e["frames"] for e in manifest["episodes"])
    sizes = ", ".join(f"{part} {len(parts[part])}" for part in ("train", "val", "test_normal", "test_low"))
    return (
        f"{len(manifest['episodes'])} episode files, {frames} frames; split {settings.plan.split}: "
        f"{sizes}, unseen maps {len(parts['test_unseen_maps'])}"
    )


def _train(modality: str, settings: DemoSettings) -> Callable[[Path], str]:
    def run(folder: Path) -> str:
        from enavi_policy.training.train import main as train_main  # noqa: PLC0415

        plan = settings.plan
        out = folder / RUNS / modality
        temporary = out.parent / f".{out.name}.partial"  # enavi-train makes --out itself
        shutil.rmtree(temporary, ignore_errors=True)
        argv = [
            "--data",
            str(folder / DATASET),
            "--split",
            plan.split,
            "--modality",
            modality,
            "--out",
            str(temporary),
            "--rgb-weights",
            settings.rgb_weights,
            "--epochs",
            str(plan.max_epochs),
            "--patience",
            str(plan.patience),
            "--batch-size",
            str(plan.batch_size),
            "--threads",
            str(settings.threads),
            "--num-workers",
            "0",
            "--seed",
            "0",
        ]
        if settings.progress:
            argv.append("--progress")
        try:
            call("enavi-train", train_main, argv, folder / LOGS / f"train-{modality}.log")
        except BaseException:
            shutil.rmtree(temporary, ignore_errors=True)
            raise
        temporary.rename(out)  # only a finished run appears under its name
        summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
        return (
            f"{MODALITY_TITLES[modality]}: {summary['epochs_run']} epochs, best validation MAE "
            f"{summary['best_val_mae_total']:.4f} at epoch {summary['best_epoch']} "
            f"({summary['wall_time_s']:.0f} s)"
        )

    return run


def _evaluate(settings: DemoSettings, part: str, out: str) -> Callable[[Path], str]:
    def run(folder: Path) -> str:
        from enavi_policy.training.evaluate import main as evaluate_main  # noqa: PLC0415

        argv = []
        for modality in MODALITY_TITLES:
            argv += ["--checkpoint", str(folder / RUNS / modality)]
        argv += ["--data", str(folder / DATASET), "--split", part, "--report", str(folder / out)]
        argv += ["--threads", str(settings.threads)]
        if settings.progress:
            argv.append("--progress")
        call("enavi-eval", evaluate_main, argv, folder / LOGS / f"{out}.log")
        table = (folder / out / "table3.md").read_text(encoding="utf-8")
        print(table, end="" if table.endswith("\n") else "\n")
        report = json.loads((folder / out / "report.json").read_text(encoding="utf-8"))
        return f"{len(report['episodes'])} episodes scored -> {out}/table3.md"

    return run


def _export(folder: Path) -> str:
    from enavi_policy.model.export import main as export_main  # noqa: PLC0415

    onnx = folder / MODELS / "fusion.onnx"
    onnx.parent.mkdir(parents=True, exist_ok=True)
    log = folder / LOGS / "export.log"
    call(
        "enavi-export", export_main, ["--checkpoint", str(folder / RUNS / "fusion"), "--out", str(onnx)], log
    )
    return log.read_text(encoding="utf-8").strip().splitlines()[-1]


def _replay(folder: Path) -> str:
    test = first_test_episode(folder)
    result = folder / REPLAY / "replay.json"
    with atomic_output(folder / REPLAY, directory=True) as temporary:
        argv = [str(folder / BAGS_TRAIN / test), "--model", str(folder / MODELS / "fusion.onnx")]
        argv += ["--params", str(folder / CALIBRATION / "sync.yaml"), "--json", str(temporary / result.name)]
        call_process("enavi-replay", "enavi_apps.replay", argv, folder / LOGS / "replay.log")
        plot_replay(temporary / result.name, temporary / "replay.png")
    document = json.loads(result.read_text(encoding="utf-8"))
    latency = document["latency_ms"]["observation_to_twist"]
    return (
        f"{test}: {document['answered']}/{document['observations']} observations answered, MAE total "
        f"{format_figure(document['model_mae']['total'])} (model), "
        f"{format_figure(document['commanded_mae']['total'])} (Twist sent); "
        f"observation->Twist p50 {format_figure(latency['p50'])} ms, "
        f"p99 {format_figure(latency['p99'])} ms"
    )


def _closed_loop(folder: Path, plan: DemoPlan) -> str:
    episode = ["--map", "office_a", "--path", plan.train_paths[-1], "--subject", "S1", "--light", "normal"]
    episode += ["--duration-s", str(plan.closed_loop_duration_s), "--seed", "11"]
    log = folder / LOGS / "closed_loop.log"
    with atomic_output(folder / CLOSED_LOOP, directory=True) as temporary:
        policy = [
            "--model",
            str(folder / MODELS / "fusion.onnx"),
            "--params",
            str(folder / CALIBRATION / "sync.yaml"),
        ]
        for driver, name in zip(CLOSED_LOOP_DRIVERS.values(), (policy, ["--expert"]), strict=True):
            argv = [*name, *episode, "--json", str(temporary / driver)]
            call_process("enavi-closed-loop", "enavi_apps.closed_loop", argv, log)
    rows = [
        f"{label}: in view {format_figure(m['person_in_view_fraction'])}, "
        f"progress {format_figure(m['path_progress_fraction'])}"
        for label, m in closed_loop_metrics(folder).items()
    ]
    return "; ".join(rows)


def _report(folder: Path, settings: DemoSettings, timings: Callable[[], list[StageOutcome]]) -> str:
    from enavi_sync.commands.dataset import main as dataset_main  # noqa: PLC0415

    test = first_test_episode(folder)
    low_names = test_episodes(folder, "low")
    low = low_names[0] if low_names else test
    with atomic_output(folder / REPORT, directory=True) as temporary:
        (temporary / "plots").mkdir()
        for name, png in ((test, "preview_normal.png"), (low, "preview_low.png")):
            call(
                "enavi-dataset",
                dataset_main,
                ["preview", str(folder / DATASET / f"{name}.h5"), "--out", str(temporary / png)],
                folder / LOGS / "report.log",
            )
        for source in sorted((folder / EVALUATION / "plots").glob("*.png")):
            shutil.copy2(source, temporary / "plots" / source.name)
        plot_paths(folder, [test, low], temporary / "plots" / "paths.png")
        shutil.copy2(folder / REPLAY / "replay.png", temporary / "plots" / "replay.png")
        text = report_markdown(folder, settings, timings(), test, low)
        (temporary / "README.md").write_text(text, encoding="utf-8")
    return f"{REPORT}/README.md, {len(list((folder / REPORT / 'plots').glob('*.png')))} plots, 2 previews"


def build_stages(settings: DemoSettings, timings: Callable[[], list[StageOutcome]]) -> list[Stage]:
    """The demo's stages for ``settings`` (``timings`` gives the outcomes so far, for the report)."""
    plan = settings.plan
    duration = str(plan.episode_duration_s)
    train_map = ["--map", "office_a", "--path", *plan.train_paths, "--subject", "S1", "S2"]
    train_map += ["--light", "normal", "low", "--episodes", str(plan.train_episodes), "--calibration", "0"]
    train_map += ["--starts", plan.starts]
    other = ["--map", *plan.other_maps, "--path", plan.train_paths[0], "--subject", "S2"]
    other += ["--light", *plan.other_lightings, "--calibration", "0", "--starts", plan.starts]
    calibration = ["--map", "office_a", "--episodes", "0", "--calibration", "1"]
    calibration += ["--duration-s", str(plan.calibration_duration_s)]
    stages = [
        Stage(
            "simulate-train-map",
            "synthetic episodes on the training map (paths, subjects, normal and low light)",
            (BAGS_TRAIN,),
            _simulate(settings, BAGS_TRAIN, [*train_map, "--duration-s", duration]),
        ),
        Stage(
            "simulate-other-maps",
            "synthetic episodes on maps never trained on",
            (BAGS_OTHER,),
            _simulate(settings, BAGS_OTHER, [*other, "--duration-s", duration]),
        ),
        Stage(
            "simulate-calibration",
            "a blinking-checkerboard calibration episode",
            (BAGS_CALIBRATION,),
            _simulate(settings, BAGS_CALIBRATION, calibration),
        ),
        Stage(
            "calibrate",
            "RGB -> event homography (enavi-calibrate)",
            (CALIBRATION,),
            lambda f: _calibrate(f, plan),
        ),
        Stage(
            "convert",
            "bags -> synchronized HDF5 episodes (enavi-convert)",
            (DATASET,),
            lambda f: _convert(f, settings),
        ),
    ]
    for modality, title in MODALITY_TITLES.items():
        stages.append(
            Stage(
                f"train-{modality}",
                f"train {title} (enavi-train)",
                (f"{RUNS}/{modality}",),
                _train(modality, settings),
            )
        )
    stages += [
        Stage(
            "evaluate",
            "test MAE, normal and low light (enavi-eval)",
            (EVALUATION,),
            _evaluate(settings, "test", EVALUATION),
        ),
        Stage(
            "evaluate-unseen-maps",
            "test MAE on the maps never trained on (enavi-eval)",
            (EVALUATION_UNSEEN,),
            _evaluate(settings, "test_unseen_maps", EVALUATION_UNSEEN),
        ),
        Stage("export", "ENP-Fusion to ONNX (enavi-export)", (f"{MODELS}/fusion.onnx",), _export),
        Stage(
            "replay",
            "one bag through enavi-sync-node and enavi-policy-node (enavi-replay)",
            (REPLAY,),
            _replay,
        ),
        Stage(
            "closed-loop",
            "the policy drives enavi-sim-node (enavi-closed-loop)",
            (CLOSED_LOOP,),
            lambda f: _closed_loop(f, plan),
        ),
        Stage("report", "the report folder", (REPORT,), lambda f: _report(f, settings, timings)),
    ]
    return stages


# --- the command --------------------------------------------------------------------------------


def _rgb_weights() -> str:
    from enavi_policy.model.modeling import imagenet_weights_path  # noqa: PLC0415

    return "imagenet" if imagenet_weights_path().is_file() else "none"


def _check_plan(folder: Path, plan: DemoPlan) -> None:
    path = folder / PLAN_FILE
    if path.is_file():
        try:
            recorded = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as error:
            msg = f"{path}: unreadable ({error}); remove {folder} or use another --out"
            raise DemoError(msg) from error
        if recorded.get("name") != plan.name:
            flag = "--quick" if recorded.get("name") == "quick" else "no --quick"
            msg = f"{folder} holds a {recorded.get('name')!r} demo; rerun with {flag} or use another --out"
            raise DemoError(msg)
        recorded_starts = recorded.get("starts", "origin")
        if recorded_starts != plan.starts:
            msg = f"{folder} holds a demo with --starts {recorded_starts}; rerun with it or use another --out"
            raise DemoError(msg)
        return
    if folder.is_dir() and any(p.name not in (MARKER_FOLDER,) for p in folder.iterdir()):
        msg = f"{folder} exists, is not empty and is no demo folder; use another --out"
        raise DemoError(msg)
    folder.mkdir(parents=True, exist_ok=True)
    with atomic_output(path, overwrite=True) as temporary:
        temporary.write_text(json.dumps(dataclasses.asdict(plan), indent=1) + "\n", encoding="utf-8")


@command("enavi-demo")
def main(argv: list[str] | None = None) -> int:
    """Run the demo pipeline (see the module docstring); returns the exit status."""
    parser = argparse.ArgumentParser(
        prog="enavi-demo",
        description="Simulate, calibrate, convert, train, evaluate, replay and drive: eNavi end to end.",
    )
    parser.add_argument("--quick", action="store_true", help="the small pipeline (about 5 minutes)")
    parser.add_argument(
        "--out", type=Path, default=Path("enavi-demo"), help="demo folder (default ./enavi-demo)"
    )
    parser.add_argument("--threads", type=int, default=2, help="CPU threads for training and evaluation")
    parser.add_argument(
        "--progress", action="store_true", help="progress bars even when stderr is no terminal"
    )
    parser.add_argument(
        "--starts",
        choices=("origin", "spread"),
        default="origin",
        help="where person episodes start on their paths (enavi-sim --starts; spread includes turns)",
    )
    parser.add_argument("--list", action="store_true", help="list the stages and which are done, then exit")
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    if args.threads < 1:
        msg = f"--threads {args.threads}: must be at least 1"
        raise DemoError(msg)
    plan = dataclasses.replace(PLANS["quick" if args.quick else "default"], starts=args.starts)
    settings = DemoSettings(
        plan=plan,
        threads=args.threads,
        progress=bool(args.progress or sys.stderr.isatty()),
        rgb_weights=_rgb_weights(),
    )
    folder: Path = args.out
    outcomes: list[StageOutcome] = []
    stages = build_stages(settings, lambda: list(outcomes))
    if args.list:
        for number, stage in enumerate(stages, 1):
            state = "done" if (folder / MARKER_FOLDER / f"{stage.name}.done").is_file() else "to do"
            print(f"[{number}/{len(stages)}] {stage.name}: {state}: {stage.title}")
        return 0
    _check_plan(folder, plan)
    if settings.rgb_weights == "none":
        print(
            "enavi-demo: torchvision's ImageNet weights are not cached here: the RGB encoders start "
            "from random weights (frozen, as in the paper), so ENP-RGB and ENP-Fusion see random "
            "features",
            file=sys.stderr,
        )
    started = time.perf_counter()
    print(f"enavi-demo: plan {plan.name}, {len(stages)} stages, folder {folder}")

    def echo(line: str) -> None:
        print(line, flush=True)

    run_stages(stages, folder, fingerprint=plan.fingerprint(), echo=echo, on_outcome=outcomes.append)
    elapsed_s = time.perf_counter() - started
    print(f"enavi-demo: finished in {elapsed_s:.0f} s; report: {folder / REPORT / 'README.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
