"""enavi-demo: the stage runner (skip finished, no marker on interrupted or failed work) and the CLI.

The quick demo itself takes minutes on this machine, so the runner is tested with cheap stages
that write real files, and the command's failure paths with a demo folder whose early stages are
finished but empty.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from enavi_apps.demo import command as demo
from enavi_apps.stages import MARKER_FOLDER, Stage, StageError, run_stages
from enavi_common.cli import EnaviError


class Calls:
    """Cheap stages that write a file each and count how often they ran."""

    def __init__(self) -> None:
        self.count: dict[str, int] = {}

    def stage(self, name: str, *, fail: BaseException | None = None, write: bool = True) -> Stage:
        def run(folder: Path) -> str:
            self.count[name] = self.count.get(name, 0) + 1
            (folder / f"{name}.partial").write_text("half")
            if fail is not None:
                raise fail
            if write:
                (folder / f"{name}.txt").write_text(f"{name} output")
            return f"{name} ok"

        return Stage(name, f"make {name}", (f"{name}.txt",), run)


def _markers(folder: Path) -> set[str]:
    return {p.stem for p in (folder / MARKER_FOLDER).glob("*.done")}


def test_a_rerun_skips_finished_stages(tmp_path: Path) -> None:
    calls = Calls()
    stages = [calls.stage("a"), calls.stage("b")]
    lines: list[str] = []
    first = run_stages(stages, tmp_path, fingerprint="p1", echo=lines.append)
    assert [o.skipped for o in first] == [False, False]
    assert _markers(tmp_path) == {"a", "b"}
    second = run_stages(stages, tmp_path, fingerprint="p1", echo=lines.append)
    assert calls.count == {"a": 1, "b": 1}
    assert [o.skipped for o in second] == [True, True]
    assert [o.summary for o in second] == ["a ok", "b ok"]
    assert lines[-1].startswith("[2/2] b: done already") and lines[-1].endswith("b ok")


def test_an_interrupted_stage_leaves_no_marker_and_the_rerun_continues_there(tmp_path: Path) -> None:
    calls = Calls()
    with pytest.raises(KeyboardInterrupt):
        run_stages(
            [calls.stage("a"), calls.stage("b", fail=KeyboardInterrupt()), calls.stage("c")],
            tmp_path,
            fingerprint="p1",
        )
    assert _markers(tmp_path) == {"a"}
    assert "c" not in calls.count
    run_stages([calls.stage("a"), calls.stage("b"), calls.stage("c")], tmp_path, fingerprint="p1")
    assert calls.count == {"a": 1, "b": 2, "c": 1}
    assert _markers(tmp_path) == {"a", "b", "c"}


def test_a_failing_stage_names_itself_and_its_reason(tmp_path: Path) -> None:
    calls = Calls()
    with pytest.raises(StageError) as caught:
        run_stages(
            [calls.stage("a"), calls.stage("b", fail=EnaviError("x.bag: no events topic")), calls.stage("c")],
            tmp_path,
            fingerprint="p1",
        )
    assert str(caught.value) == "stage b failed: x.bag: no events topic"
    assert _markers(tmp_path) == {"a"}
    assert "c" not in calls.count


def test_a_stage_that_does_not_write_its_outputs_fails(tmp_path: Path) -> None:
    calls = Calls()
    with pytest.raises(StageError, match=r"^stage a failed: it did not write a\.txt$"):
        run_stages([calls.stage("a", write=False)], tmp_path, fingerprint="p1")
    assert _markers(tmp_path) == set()


def test_rerunning_a_stage_reruns_the_ones_after_it(tmp_path: Path) -> None:
    calls = Calls()
    stages = [calls.stage("a"), calls.stage("b"), calls.stage("c")]
    run_stages(stages, tmp_path, fingerprint="p1")
    (tmp_path / "b.txt").unlink()  # b's output is gone: b, and c which used it, run again
    run_stages(stages, tmp_path, fingerprint="p1")
    assert calls.count == {"a": 1, "b": 2, "c": 2}
    run_stages(stages, tmp_path, fingerprint="p2")  # another plan: nothing counts as done
    assert calls.count == {"a": 2, "b": 3, "c": 3}


def test_a_stage_starts_from_clean_outputs(tmp_path: Path) -> None:
    calls = Calls()
    (tmp_path / "a.txt").write_text("left over from an interrupted run")
    run_stages([calls.stage("a")], tmp_path, fingerprint="p1")
    assert (tmp_path / "a.txt").read_text() == "a output"


def test_stage_names_must_be_unique(tmp_path: Path) -> None:
    calls = Calls()
    with pytest.raises(ValueError, match="unique"):
        run_stages([calls.stage("a"), calls.stage("a")], tmp_path, fingerprint="p1")


# --- the command -----------------------------------------------------------------------------


def _settings(plan: demo.DemoPlan) -> demo.DemoSettings:
    return demo.DemoSettings(plan=plan, threads=1, progress=False, rgb_weights="none")


def test_the_plans_give_every_lighting_group_a_test_episode() -> None:
    for plan in demo.PLANS.values():
        # enavi-sim cycles through paths x subjects (2) x lightings (2); the manifest gives a
        # (path, lighting) group validation and test episodes only from three episodes on.
        per_group = plan.train_episodes // (len(plan.train_paths) * 2)
        assert per_group >= 3, plan.name
        assert plan.train_episodes % (len(plan.train_paths) * 4) == 0, plan.name
    names = [s.name for s in demo.build_stages(_settings(demo.PLANS["quick"]), list)]
    assert names[:5] == [
        "simulate-train-map",
        "simulate-other-maps",
        "simulate-calibration",
        "calibrate",
        "convert",
    ]
    assert names[-4:] == ["export", "replay", "closed-loop", "report"]


def _finished_but_empty(folder: Path, plan: demo.DemoPlan, stages: int) -> None:
    """A demo folder whose first ``stages`` stages are marked finished, with empty outputs."""
    folder.mkdir()
    (folder / demo.PLAN_FILE).write_text(json.dumps({"name": plan.name}))
    (folder / MARKER_FOLDER).mkdir()
    for stage in demo.build_stages(_settings(plan), list)[:stages]:
        for output in stage.outputs:
            (folder / output).mkdir(parents=True)
        record = {"fingerprint": plan.fingerprint(), "seconds": 1.0, "summary": "made by the test"}
        (folder / MARKER_FOLDER / f"{stage.name}.done").write_text(json.dumps(record))


def test_a_failing_stage_ends_the_command_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = tmp_path / "demo"
    _finished_but_empty(folder, demo.PLANS["quick"], stages=3)
    assert demo.main(["--quick", "--out", str(folder)]) == 1
    captured = capsys.readouterr()
    assert captured.err.strip().splitlines()[-1] == (
        f"enavi-demo: stage calibrate failed: no calibration episode in {folder / demo.BAGS_CALIBRATION}"
    )
    assert "[1/" in captured.out and "done already" in captured.out
    assert not (folder / MARKER_FOLDER / "calibrate.done").exists()
    assert not (folder / demo.CALIBRATION).exists()


def test_a_folder_of_the_other_plan_or_no_demo_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = tmp_path / "demo"
    _finished_but_empty(folder, demo.PLANS["quick"], stages=1)
    assert demo.main(["--out", str(folder)]) == 1
    assert capsys.readouterr().err.strip() == (
        f"enavi-demo: {folder} holds a 'quick' demo; rerun with --quick or use another --out"
    )
    other = tmp_path / "papers"
    other.mkdir()
    (other / "thesis.pdf").write_text("not a demo")
    assert demo.main(["--quick", "--out", str(other)]) == 1
    assert capsys.readouterr().err.strip() == (
        f"enavi-demo: {other} exists, is not empty and is no demo folder; use another --out"
    )
    assert (other / "thesis.pdf").read_text() == "not a demo"


@pytest.mark.slow
def test_a_folder_made_with_other_starts_is_refused_and_spread_reaches_the_simulator(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = tmp_path / "demo"
    _finished_but_empty(folder, demo.PLANS["quick"], stages=1)  # recorded without starts: origin
    assert demo.main(["--quick", "--starts", "spread", "--out", str(folder)]) == 1
    assert capsys.readouterr().err.strip() == (
        f"enavi-demo: {folder} holds a demo with --starts origin; rerun with it or use another --out"
    )
    spread = dataclasses.replace(demo.PLANS["quick"], starts="spread")
    assert spread.fingerprint() != demo.PLANS["quick"].fingerprint()  # no marker carries over
    stages = demo.build_stages(_settings(spread), list)
    simulate = tmp_path / "spread"
    simulate.mkdir()
    assert stages[0].name == "simulate-train-map"
    stages[0].run(simulate)  # 8 episodes of 3 s
    sidecars = sorted((simulate / demo.BAGS_TRAIN).glob("*/enavi_episode.yaml"))
    fractions = [yaml.safe_load(p.read_text())["parameters"]["episode"]["start_fraction"] for p in sidecars]
    assert (
        len(fractions) >= 2
        and sorted(fractions)[0] == 0.0
        and all(0.0 < f < 1.0 for f in sorted(fractions)[1:])
    )


def test_list_shows_what_is_done(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / "demo"
    _finished_but_empty(folder, demo.PLANS["default"], stages=2)
    assert demo.main(["--out", str(folder), "--list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("[1/") and ": done:" in lines[0]
    assert ": done:" in lines[1] and ": to do:" in lines[2]


@pytest.mark.slow
def test_ctrl_c_during_a_stage_leaves_nothing_that_looks_finished(tmp_path: Path) -> None:
    folder = tmp_path / "demo"
    environment = {k: v for k, v in os.environ.items() if k != "_ROS_WHEELS_BOOTSTRAP_COMPLETE"}
    process = subprocess.Popen(
        [sys.executable, "-m", "enavi_apps.demo.command", "--quick", "--out", str(folder)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=environment,
    )
    assert process.stdout is not None
    deadline = time.monotonic() + 60
    line = ""
    while "simulate-train-map" not in line and time.monotonic() < deadline:
        line = process.stdout.readline()
    time.sleep(3.0)  # inside enavi-sim, writing the first episodes
    process.send_signal(signal.SIGINT)
    _, errors = process.communicate(timeout=60)
    assert process.returncode == 130, errors
    assert errors.strip().splitlines()[-1] == "enavi-demo: interrupted"
    assert not (folder / MARKER_FOLDER / "simulate-train-map.done").exists()
    assert not (folder / demo.BAGS_TRAIN).exists()
    leftovers = [p.name for p in (folder / "bags").iterdir()] if (folder / "bags").exists() else []
    assert leftovers == [], leftovers
