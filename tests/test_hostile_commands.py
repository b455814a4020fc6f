"""The commands used as a hostile user would: full disks, read-only outputs, kills, clashing and
damaged inputs. Each ends in one line naming the file and the reason, a non-zero exit, nothing
half-written that looks complete, and no process left behind (docs/hostile-input.md)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from small_filesystems import grow, make_read_only, run_command, small_tmpfs

from enavi_policy.model.export import main as export_main
from enavi_policy.training.data import split_episodes
from enavi_policy.training.evaluate import main as eval_main
from enavi_policy.training.train import main as train_main
from enavi_sync.commands.calibrate import main as calibrate_main
from enavi_sync.commands.convert import main as convert_main
from enavi_sync.commands.dataset import main as dataset_main
from enavi_sync.formats import episode_file as ef
from enavi_testing.policy_episodes import write_blob_dataset
from enavi_testing.sync_episodes import EpisodeSpec, write_episode

pytestmark = pytest.mark.usefixtures("one_torch_thread")

H, W = 32, 48  # the blob dataset's frames
NO_SPACE = os.strerror(28)
READ_ONLY = os.strerror(30)


def _train_args(data: Path, out: Path, *extra: str) -> list[str]:
    return [
        "--data",
        str(data),
        "--split",
        "single_normal",
        "--modality",
        "event",
        "--out",
        str(out),
        "--rgb-weights",
        "none",
        "--epochs",
        "1",
        "--batch-size",
        "8",
        "--num-workers",
        "0",
        *extra,
    ]


def _one_line(err: str, prog: str) -> str:
    """The command's last stderr line, after checking that no traceback came before it."""
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert lines, "nothing on stderr"
    assert lines[-1].startswith(f"{prog}: "), err
    return lines[-1]


def _leftovers(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


@pytest.fixture(scope="module")
def bags(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("bags")
    for index in range(3):
        write_episode(root, EpisodeSpec(name=f"ep{index}", duration_s=0.6, seed=index))
    return root


@pytest.fixture(scope="module")
def blob(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("blob")
    write_blob_dataset(folder, episodes_per_group=3, frames=12, height=H, width=W, nan_action_every=11)
    return folder


@pytest.fixture(scope="module")
def checkpoint(blob: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    run = tmp_path_factory.mktemp("run") / "run"
    assert train_main(_train_args(blob, run)) == 0
    return run


# --- full disks ----------------------------------------------------------------------------------


@pytest.mark.parametrize("jobs", ["1", "2"])
def test_convert_on_a_full_disk_ends_in_one_line_per_episode_and_leaves_nothing(
    bags: Path, tmp_path: Path, jobs: str
) -> None:
    with small_tmpfs(tmp_path / "disk", 96) as disk:
        out = disk / "out"
        result = run_command("enavi_sync.commands.convert", [str(bags), "--out", str(out), "--jobs", jobs])
        assert result.returncode == 1, (result.returncode, result.stderr[-2000:])  # 139 was a crash
        assert "Traceback" not in result.stderr, result.stderr
        failures = [line for line in result.stderr.splitlines() if line.startswith("enavi-convert: ep")]
        assert failures == [
            f"enavi-convert: ep{i}: cannot write {out / f'ep{i}.h5'}: {NO_SPACE}" for i in range(3)
        ], result.stderr
        assert "0 converted, 0 up to date, 3 failed" in result.stdout
        assert _leftovers(disk) == []  # no episode, no hidden .partial-*, no empty --out


def test_train_on_a_full_disk_leaves_no_run_and_reruns_once_there_is_room(
    blob: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with small_tmpfs(tmp_path / "disk", 1024) as disk:
        run = disk / "run"
        assert train_main(_train_args(blob, run)) == 1
        line = _one_line(capsys.readouterr().err, "enavi-train")
        assert line == f"enavi-train: cannot write {run / 'best'}: {NO_SPACE}", line
        assert _leftovers(disk) == []  # no best/, log.csv or train_config.json to block the rerun
        grow(disk, 64 * 1024)
        assert train_main(_train_args(blob, run)) == 0
        assert "exists already" not in capsys.readouterr().err
        assert (run / "best" / "model.safetensors").is_file() and (run / "last").is_dir()
        rows = (run / "log.csv").read_text().splitlines()
        assert len(rows) == 2 and rows[0].startswith("epoch,")


def test_export_on_a_full_disk(checkpoint: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with small_tmpfs(tmp_path / "disk", 64) as disk:
        out = disk / "policy.onnx"
        assert export_main(["--checkpoint", str(checkpoint), "--out", str(out)]) == 1
        line = _one_line(capsys.readouterr().err, "enavi-export")
        assert line == f"enavi-export: cannot write {out}: {NO_SPACE}"
        assert _leftovers(disk) == []


@pytest.mark.parametrize("suffix", [".png", ".mp4"])
def test_previews_on_a_full_disk_say_the_disk_is_full(
    blob: Path, tmp_path: Path, suffix: str, capsys: pytest.CaptureFixture[str]
) -> None:
    episode = sorted(blob.glob("*.h5"))[0]
    with small_tmpfs(tmp_path / "disk", 8) as disk:
        out = disk / f"preview{suffix}"
        assert dataset_main(["preview", str(episode), "--out", str(out)]) == 1
        line = _one_line(capsys.readouterr().err, "enavi-dataset")
        assert line == f"enavi-dataset: cannot write {out}: {NO_SPACE}", line  # not OpenCV's fault
        assert _leftovers(disk) == []


# --- read-only outputs ---------------------------------------------------------------------------


def test_read_only_outputs_are_refused_before_any_work(
    bags: Path, blob: Path, checkpoint: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    episode = sorted(blob.glob("*.h5"))[0]
    with small_tmpfs(tmp_path / "ro", 64) as ro:
        make_read_only(ro)
        cases = [
            ("enavi-convert", convert_main, [str(bags / "ep0"), "--out", str(ro / "out")], ro / "out"),
            ("enavi-convert", convert_main, [str(bags / "ep0"), "--out", str(ro)], f"files in {ro}"),
            ("enavi-train", train_main, _train_args(blob, ro / "run"), ro / "run"),
            # --data names nothing: the report is refused first, before anything is evaluated
            (
                "enavi-eval",
                eval_main,
                [
                    "--checkpoint",
                    str(checkpoint),
                    "--data",
                    str(tmp_path / "nowhere"),
                    "--report",
                    str(ro / "r"),
                ],
                ro / "r",
            ),
            (
                "enavi-export",
                export_main,
                ["--checkpoint", str(checkpoint), "--out", str(ro / "p.onnx")],
                ro / "p.onnx",
            ),
            (
                "enavi-dataset",
                dataset_main,
                ["preview", str(episode), "--out", str(ro / "p.png")],
                ro / "p.png",
            ),
            (
                "enavi-dataset",
                dataset_main,
                ["preview", str(episode), "--out", str(ro / "p.mp4")],
                ro / "p.mp4",
            ),
            (
                "enavi-calibrate",
                calibrate_main,
                [str(bags / "ep0"), "--out", str(ro / "h.yaml")],
                ro / "h.yaml",
            ),
        ]
        for prog, main, argv, named in cases:
            assert main(argv) == 1, (prog, argv)
            line = _one_line(capsys.readouterr().err, prog)
            assert line == f"{prog}: cannot create {named}: {READ_ONLY}", line


# --- clashing names, kills, reruns ---------------------------------------------------------------


def test_two_bags_with_one_episode_name_are_never_silently_merged(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    first, second = tmp_path / "a" / "same", tmp_path / "b" / "same"
    write_episode(first.parent, EpisodeSpec(name="same", duration_s=0.6, seed=1))
    write_episode(second.parent, EpisodeSpec(name="same", duration_s=0.6, seed=2))
    out = tmp_path / "out"
    for extra in ([], ["--overwrite"]):
        assert convert_main([str(first), str(second), "--out", str(out), *extra]) == 1
        captured = capsys.readouterr()
        assert "0 converted, 0 up to date, 2 failed" in captured.out
        refusals = [line for line in captured.err.splitlines() if line.startswith("enavi-convert: same:")]
        assert len(refusals) == 2 and all(str(first) in r and str(second) in r for r in refusals), refusals
        assert not out.exists()  # nothing converted: no file, no manifest, no empty folder
    assert convert_main([str(first), "--out", str(out)]) == 0
    capsys.readouterr()
    assert convert_main([str(second), "--out", str(out)]) == 1
    line = _one_line(capsys.readouterr().err, "enavi-convert")
    assert f"made from another bag with the same episode name, {first}" in line, line
    assert "other sync parameters" not in line
    assert convert_main([str(second), "--out", str(out), "--overwrite"]) == 0
    assert f"was made from {first}" in capsys.readouterr().err  # replaced on purpose, and said
    assert ef.read_header(out / "same.h5").source_bag == str(second)


def _children(pid: int) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                found.append(int(entry.name))
    return found


def _alive(pid: int) -> bool:
    try:
        state = (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")  # a zombie no one reaped has ended


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_sigkill_of_a_parallel_convert_ends_its_workers(tmp_path: Path) -> None:
    for index in range(4):
        write_episode(tmp_path / "bags", EpisodeSpec(name=f"long{index}", duration_s=4.0, seed=index))
    out = tmp_path / "out"
    code = "import sys; from enavi_sync.commands.convert import main; sys.exit(main(sys.argv[1:]))"
    children: list[int] = []
    parent = subprocess.Popen(
        [sys.executable, "-c", code, str(tmp_path / "bags"), "--out", str(out), "--jobs", "2"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 120
        while not list(out.glob(".*.partial-*")):  # a worker is writing an episode
            assert parent.poll() is None and time.monotonic() < deadline, "no worker started writing"
            time.sleep(0.05)
        children = _children(parent.pid)
        assert children
        parent.send_signal(signal.SIGKILL)
        parent.wait(timeout=10)
        deadline = time.monotonic() + 15
        while any(_alive(child) for child in children) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not [child for child in children if _alive(child)], "workers outlived the command"
        written = _leftovers(out)
        time.sleep(2.0)
        assert _leftovers(out) == written  # nothing more appears in --out
        assert not [name for name in written if ".partial-" in name]  # the workers removed theirs
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait(timeout=10)
        for child in children:
            if _alive(child):
                os.kill(child, signal.SIGKILL)


def test_a_rerun_removes_stale_temporaries_and_a_failed_convert_leaves_no_out(
    bags: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    out.mkdir()
    stale = out / ".ep0.h5.partial-0123abcd"
    stale.write_bytes(b"half an episode")
    os.utime(stale, (time.time() - 3600, time.time() - 3600))
    fresh = out / ".ep1.h5.partial-89abcdef"  # a writer running now keeps its temporary fresh
    fresh.write_bytes(b"being written")
    os.utime(fresh, (time.time() + 3600, time.time() + 3600))
    foreign = out / ".notes.partial-mine"  # not a name eNavi makes
    foreign.write_text("keep")
    assert convert_main([str(bags / "ep2"), "--out", str(out)]) == 0
    assert f"removed {stale}" in capsys.readouterr().err
    assert not stale.exists() and fresh.exists() and foreign.exists()

    broken = tmp_path / "broken"
    write_episode(broken, EpisodeSpec(name="corrupt", duration_s=0.6, corrupt_packet=100))
    assert convert_main([str(broken), "--out", str(tmp_path / "new-out")]) == 1
    assert "is corrupt" in capsys.readouterr().err
    assert not (tmp_path / "new-out").exists()


def test_a_failed_training_run_does_not_block_its_rerun(
    blob: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "run"
    for _ in range(2):  # the same failing command twice: the same reason, not "exists already"
        assert train_main(_train_args(blob, run, "--lr", "1e30")) == 1
        line = _one_line(capsys.readouterr().err, "enavi-train")
        assert "the loss is nan" in line and "no checkpoint was written" in line, line
        assert not run.exists()
    # What a run killed before its first epoch was saved leaves behind:
    run.mkdir()
    (run / "train_config.json").write_text(json.dumps({"split": "single_normal"}))
    (run / "log.csv").write_text("epoch,train_loss\n")
    assert train_main(_train_args(blob, run, "--resume")) == 1
    line = _one_line(capsys.readouterr().err, "enavi-train")
    assert "stopped before its first epoch was saved" in line and "without --resume" in line, line
    assert train_main(_train_args(blob, run)) == 0
    assert "starting it again" in capsys.readouterr().err
    assert (run / "last").is_dir()


# --- damaged episode files -----------------------------------------------------------------------


def _damage(path: Path, how: str) -> str:
    """Damage an episode file as a user's script might; return what the refusal must say."""
    with h5py.File(path, "r+") as file:
        if how == "deleted":
            del file[ef.ACTION]
            return f"{path}: damaged episode file: no 'action' dataset"
        rows = file[ef.RGB].shape[0]
        file[ef.ACTION].resize(3, axis=0)
        lengths = f"action 3 rows; rgb and the others {rows} rows"
        return f"{path}: damaged episode file: its datasets disagree in length ({lengths})"


@pytest.mark.parametrize("how", ["deleted", "short"])
def test_damaged_episode_files_are_refused_in_one_line_by_every_reader(
    blob: Path, checkpoint: Path, tmp_path: Path, how: str, capsys: pytest.CaptureFixture[str]
) -> None:
    data = tmp_path / "data"
    shutil.copytree(blob, data)
    damaged = split_episodes(data, "single_normal", "train")[0].path
    reason = _damage(damaged, how)
    run = tmp_path / "run"
    report = tmp_path / "report"
    cases = [
        ("enavi-train", train_main, _train_args(data, run)),
        (
            "enavi-eval",
            eval_main,
            ["--checkpoint", str(checkpoint), "--data", str(data), "--report", str(report)],
        ),
        ("enavi-dataset", dataset_main, ["preview", str(damaged), "--out", str(tmp_path / "p.png")]),
        ("enavi-dataset", dataset_main, ["stats", str(data)]),
        ("enavi-dataset", dataset_main, ["split", str(data)]),
    ]
    for prog, main, argv in cases:
        assert main(argv) == 1, (prog, argv)
        err = capsys.readouterr().err
        assert _one_line(err, prog) == f"{prog}: {reason}", err
    assert not run.exists() and not report.exists() and not (tmp_path / "p.png").exists()


# --- enavi-calibrate -----------------------------------------------------------------------------


def test_calibrate_refuses_an_empty_folder_and_nonpositive_views(
    bags: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "empty").mkdir()
    assert calibrate_main([str(tmp_path / "empty"), "--out", str(tmp_path / "h.yaml")]) == 1
    line = _one_line(capsys.readouterr().err, "enavi-calibrate")
    assert line == f"enavi-calibrate: {tmp_path / 'empty'}: not a rosbag2 folder (no metadata.yaml)"
    for views in ("-4", "0", "two"):
        with pytest.raises(SystemExit) as stopped:
            calibrate_main([str(bags / "ep0"), "--out", str(tmp_path / "h.yaml"), "--min-views", views])
        assert stopped.value.code == 2
        assert "argument --min-views" in capsys.readouterr().err
    assert not (tmp_path / "h.yaml").exists()


def test_convert_refuses_nonpositive_jobs(
    bags: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for jobs in ("0", "-2"):
        with pytest.raises(SystemExit) as stopped:
            convert_main([str(bags / "ep0"), "--out", str(tmp_path / "out"), "--jobs", jobs])
        assert stopped.value.code == 2
        assert "argument --jobs" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


# --- episode files any HDF5 reader opens ---------------------------------------------------------

_PLAIN_READER = """
import sys, h5py
with h5py.File(sys.argv[1], "r") as f:
    f["rgb"][0], f["events"][0]
    print(f["rgb"].compression, f["rgb"].compression_opts, f["rgb"].shuffle)
assert "hdf5plugin" not in sys.modules
"""


def _plain_read(path: Path) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k != "HDF5_PLUGIN_PATH"}
    return subprocess.run(
        [sys.executable, "-c", _PLAIN_READER, str(path)], capture_output=True, text=True, env=env, check=False
    )


def test_episode_files_open_in_any_hdf5_reader_and_blosc_stays_an_option(
    bags: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert convert_main([str(bags / "ep0"), "--out", str(tmp_path / "deflate")]) == 0
    plain = _plain_read(tmp_path / "deflate" / "ep0.h5")
    assert plain.returncode == 0, plain.stderr
    assert plain.stdout.split() == ["gzip", str(ef.DEFLATE_LEVEL), "True"]

    assert (
        convert_main([str(bags / "ep0"), "--out", str(tmp_path / "blosc"), "--compression", "blosc-lz4"]) == 0
    )
    assert _plain_read(tmp_path / "blosc" / "ep0.h5").returncode != 0  # needs the plugin, as documented
    params = tmp_path / "sync.yaml"
    params.write_text("/**:\n  ros__parameters:\n    compression: blosc-lz4\n")
    assert convert_main([str(bags / "ep1"), "--out", str(tmp_path / "blosc"), "--params", str(params)]) == 0
    assert _plain_read(tmp_path / "blosc" / "ep1.h5").returncode != 0
    with (
        ef.open_episode(tmp_path / "deflate" / "ep0.h5") as deflate,
        ef.open_episode(tmp_path / "blosc" / "ep0.h5") as blosc,
    ):  # eNavi reads both, row for row the same
        for key in (ef.RGB, ef.EVENTS, ef.ACTION):
            np.testing.assert_array_equal(deflate[key][:], blosc[key][:])
    # The compression does not change the rows: a file made with the other one is up to date.
    assert convert_main([str(bags / "ep0"), "--out", str(tmp_path / "blosc")]) == 0
    assert "0 converted, 1 up to date" in capsys.readouterr().out
    params.write_text("/**:\n  ros__parameters:\n    compression: zip\n")
    assert convert_main([str(bags / "ep0"), "--out", str(tmp_path / "x"), "--params", str(params)]) == 1
    assert "sync parameter compression = 'zip' must be one of deflate, blosc-lz4" in capsys.readouterr().err
