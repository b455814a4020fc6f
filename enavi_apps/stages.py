"""A resumable pipeline of named stages, each finished stage marked only once its outputs exist.

:func:`run_stages` runs :class:`Stage` objects in order inside one working folder. Each stage owns
some paths in that folder (its outputs). A stage counts as finished when its completion marker
``<folder>/.stages/<name>.done`` exists, records the same plan fingerprint, and every output is
there; such a stage is skipped on the next run. Otherwise the stage starts clean: its outputs are
removed, it runs, its outputs are checked, and only then is its marker written (atomically).
Running a stage invalidates the markers of every stage after it, whose inputs it has just
remade. So an interrupted run (Ctrl-C, a kill, a failure) never leaves a marker on work that did
not finish, and the next run continues with the first unfinished stage.

A stage that fails raises :class:`StageError` whose message names the stage and the reason, for
the command's one-line error.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import resource
import shutil
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from enavi_common.cli import EnaviError, atomic_output

__all__ = ["MARKER_FOLDER", "Stage", "StageError", "StageOutcome", "run_stages"]

MARKER_FOLDER = ".stages"
"""Folder inside the working folder that holds the completion markers."""


class StageError(EnaviError):
    """A stage that could not finish: ``stage <name> failed: <reason>``."""


@dataclasses.dataclass(frozen=True)
class Stage:
    """One step of a pipeline.

    Attributes:
        name: short identifier, used in messages and as the marker's file name.
        title: what the stage does, in a few words, for the progress lines.
        outputs: the paths (relative to the working folder) the stage writes; removed before it
            runs and required to exist after it.
        run: does the work given the working folder; returns a one-line summary of the result.
            Failures a user can act on raise :class:`~enavi_common.cli.EnaviError`.
    """

    name: str
    title: str
    outputs: tuple[str, ...]
    run: Callable[[Path], str]


@dataclasses.dataclass(frozen=True)
class StageOutcome:
    """What happened to one stage in a run.

    Attributes:
        name: the stage's name.
        skipped: finished in an earlier run (its recorded summary and duration are reported).
        seconds: the stage's wall time (from the marker when skipped).
        summary: the stage's one-line summary.
        cpu_seconds: CPU time (user + system) of this process and its children during the stage:
            what the stage costs whatever else the machine is doing (None: not recorded).
    """

    name: str
    skipped: bool
    seconds: float
    summary: str
    cpu_seconds: float | None = None


def _marker(folder: Path, stage: Stage) -> Path:
    return folder / MARKER_FOLDER / f"{stage.name}.done"


def _read_marker(path: Path) -> dict[str, Any] | None:
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None
    return document if isinstance(document, dict) else None


def _finished(folder: Path, stage: Stage, fingerprint: str) -> dict[str, Any] | None:
    record = _read_marker(_marker(folder, stage))
    if record is None or record.get("fingerprint") != fingerprint:
        return None
    if not all((folder / output).exists() for output in stage.outputs):
        return None
    return record


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    else:
        path.unlink(missing_ok=True)


def run_stages(
    stages: Sequence[Stage],
    folder: Path,
    *,
    fingerprint: str,
    echo: Callable[[str], None] = print,
    on_outcome: Callable[[StageOutcome], None] | None = None,
) -> list[StageOutcome]:
    """Run ``stages`` in order in ``folder``, skipping those finished with the same ``fingerprint``.

    Args:
        stages: the pipeline, in order; names must be unique.
        folder: the working folder (created if missing).
        fingerprint: identifies the plan the stages belong to; markers of another plan do not count.
        echo: receives one progress line per stage.
        on_outcome: called with each stage's outcome as soon as it is known.

    Returns:
        One outcome per stage.

    Raises:
        StageError: a stage raised an :class:`~enavi_common.cli.EnaviError` or did not write its
            outputs; no marker is written for it (nor for any later stage).
    """
    names = [stage.name for stage in stages]
    if len(set(names)) != len(names):
        msg = f"stage names must be unique, got {names}"
        raise ValueError(msg)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / MARKER_FOLDER).mkdir(exist_ok=True)
    outcomes: list[StageOutcome] = []
    rerun = False
    for number, stage in enumerate(stages, 1):
        prefix = f"[{number}/{len(stages)}] {stage.name}"
        record = None if rerun else _finished(folder, stage, fingerprint)
        if record is not None:
            seconds = float(record.get("seconds", 0.0))
            summary = str(record.get("summary", ""))
            echo(f"{prefix}: done already ({_duration(seconds)}): {summary}")
            _note(
                outcomes, StageOutcome(stage.name, skipped=True, seconds=seconds, summary=summary), on_outcome
            )
            continue
        if not rerun:
            # From here on every stage runs: a stage run now remakes the inputs of the later ones.
            for later in stages[number - 1 :]:
                _marker(folder, later).unlink(missing_ok=True)
            rerun = True
        echo(f"{prefix}: {stage.title} ...")
        for output in stage.outputs:
            _remove(folder / output)
        started = time.perf_counter()
        cpu_started = _cpu_seconds()
        try:
            summary = stage.run(folder)
        except EnaviError as error:
            raise StageError(f"stage {stage.name} failed: {error}") from error
        missing = [output for output in stage.outputs if not (folder / output).exists()]
        if missing:
            msg = f"stage {stage.name} failed: it did not write {', '.join(missing)}"
            raise StageError(msg)
        seconds = time.perf_counter() - started
        cpu = _cpu_seconds() - cpu_started
        record = {
            "stage": stage.name,
            "fingerprint": fingerprint,
            "finished_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            "seconds": round(seconds, 2),
            "cpu_seconds": round(cpu, 2),
            "summary": summary,
        }
        with atomic_output(_marker(folder, stage), overwrite=True) as temporary:
            temporary.write_text(json.dumps(record, indent=1) + "\n", encoding="utf-8")
        echo(f"{prefix}: done in {_duration(seconds)}: {summary}")
        _note(outcomes, StageOutcome(stage.name, False, seconds, summary, cpu), on_outcome)
    return outcomes


def _note(
    outcomes: list[StageOutcome], outcome: StageOutcome, on_outcome: Callable[[StageOutcome], None] | None
) -> None:
    outcomes.append(outcome)
    if on_outcome is not None:
        on_outcome(outcome)


def _cpu_seconds() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def _duration(seconds: float) -> str:
    if seconds < 60:
        return f"{seconds:.1f} s"
    minutes, rest = divmod(round(seconds), 60)
    return f"{minutes} min {rest:02d} s"
