"""``enavi-bench``: the dispatcher and the codec benchmark's report."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from benchmarks import cli as bench


def _run_bench(*args: str) -> subprocess.CompletedProcess[str]:
    # A subprocess: the codec benchmark pins its process to one CPU.
    code = f"from benchmarks.cli import main; raise SystemExit(main({list(args)!r}))"
    return subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=False
    )


def test_a_missing_benchmark_module_is_one_line_and_exit_1(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setitem(bench.SUBCOMMANDS, "sync", ("enavi_sync.no_such_benchmark", "not written yet"))
    assert bench.main(["sync", "--fast"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        "enavi-bench: sync: not available in this installation (enavi_sync.no_such_benchmark is missing)"
    ]


def test_unknown_subcommand_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        bench.main(["nonsense"])
    assert exit_info.value.code == 2
    assert "invalid choice" in capsys.readouterr().err


def test_codec_benchmark_refuses_a_tiny_stream() -> None:
    done = _run_bench("codec", "--events", "10")
    assert done.returncode == 1
    assert done.stderr.strip() == "enavi-bench codec: --events must be >= 1000 and --repeat >= 1 (got 10, 5)"


@pytest.mark.slow
def test_codec_benchmark_prints_the_comparison_table() -> None:
    done = _run_bench("codec", "--events", "20000", "--repeat", "1", "--no-cold-start")
    assert done.returncode == 0, done.stderr[-2000:]
    lines = done.stdout.splitlines()
    assert lines[0].startswith("Machine: ") and "one core" in lines[0]
    rows = [line for line in lines if line.startswith("| real bag") or line.startswith("| synthetic")]
    assert len(rows) == 11
    compared = [row for row in rows if row.split("|")[5].strip().endswith("x")]
    assert len(compared) == 7  # decode whole, decode packets, fused (+ full resolution on synthetic)
    for row in compared:
        ours, theirs = (float(row.split("|")[k]) for k in (3, 4))
        assert ours > 0 and theirs > 0
    assert any(line.startswith("Encoder ") for line in lines)
    scans = [line for line in lines if line.startswith("Trigger scan, ")]
    assert [line.split(":")[0] for line in scans] == ["Trigger scan, real bag", "Trigger scan, synthetic"]
    assert all(float(line.split(": ")[1].split("x")[0]) > 0 for line in scans)
    assert any(line.startswith("Windows at each rising edge, real bag: 2080 windows") for line in lines)


def test_sync_benchmark_refuses_a_stall_outside_the_run() -> None:
    done = _run_bench(
        "sync", "--skip", "offline", "full", "--online-seconds", "3", "--stall-s", "0.3", "--stall-at-s", "5"
    )
    assert done.returncode == 1
    assert (
        done.stderr.strip()
        == "enavi-bench sync: --stall-s must be >= 0 and --stall-at-s within the online run"
    )


@pytest.mark.slow
def test_sync_benchmark_plays_a_stalled_stream_to_the_node_and_reports_it() -> None:
    # A node process and a real-time player; what arrives depends on the machine's load, so this
    # checks the report's sense, not its figures (those are in README "Synchronization").
    done = _run_bench(
        "sync", "--skip", "offline", "full", "--online-seconds", "3", "--stall-s", "0.3", "--stall-at-s", "1"
    )
    assert done.returncode == 0, done.stderr[-2000:]
    rows = {
        line.split("|")[1].strip(): line.split("|")[2].strip()
        for line in done.stdout.splitlines()
        if line.startswith("| ")
    }
    assert "every stream stalled 0.3 s at 1 s" in rows["run"]
    sent, published, received = (
        int(v) for v in rows["frames sent / observations published / received"].split(" / ")
    )
    assert sent == 92 and 0 < published <= sent and received <= published
    taken_images = int(
        rows["messages taken by the node: events / images / odometry / commands"].split(" / ")[1]
    )
    assert published <= taken_images <= sent
    assert float(rows["player lateness p99 / max"].split(" / ")[1].split()[0]) >= 250  # the stall


@pytest.mark.slow
def test_compression_benchmark_prints_both_tables(tmp_path: Path) -> None:
    from enavi_sync.formats.episode_file import DEFLATE_LEVEL
    from enavi_testing.sync_episodes import EpisodeSpec, write_episode

    write_episode(tmp_path / "bags", EpisodeSpec(name="short", duration_s=0.5))
    argv = ["--sim-bags", str(tmp_path / "bags"), "--work", str(tmp_path / "work"), "--levels", "1,9"]
    done = _run_bench("compression", *argv, "--repeat", "1", "--batch-size", "4", "--num-workers", "0")
    assert done.returncode == 0, done.stderr[-2000:]
    lines = done.stdout.splitlines()
    assert lines[0].startswith("Machine: ") and "load average" in lines[0]
    cells = [[cell.strip() for cell in line.split("|")[1:-1]] for line in lines if line.startswith("| ")]
    options = [row for row in cells if len(row) == 8 and row[0] != "compression"]  # the two options
    assert [(row[0], row[1], row[2]) for row in options] == [
        ("deflate", str(DEFLATE_LEVEL), "1"),
        ("blosc-lz4", "5", "1"),
    ]
    levels = [row for row in cells if len(row) == 6 and row[0] == "deflate"]  # the level sweep
    assert [row[1] for row in levels] == ["1", "9"]
    small, large = (float(row[3]) for row in levels)
    assert large <= small  # level 9 never makes a larger file than level 1
