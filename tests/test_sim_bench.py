"""``enavi-bench sim``: the simulator's speed table, measured on short episodes."""

from __future__ import annotations

import pytest

from benchmarks import cli as bench


def _rows(text: str, first_cell: str) -> list[list[str]]:
    return [
        [cell.strip() for cell in line.strip("|").split("|")]
        for line in text.splitlines()
        if line.startswith(f"| {first_cell}")
    ]


@pytest.mark.ros  # its closed-loop row runs enavi-sim-node in process
def test_sim_benchmark_prints_speed_per_preset_and_size(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["sim", "--presets", "smoke", "demo", "--seconds", "0.3", "--sample", "1"]
    argv += ["--sizes", "96x54", "--size-seconds", "0.3", "--node-seconds", "0.3"]
    assert bench.main(argv) == 0
    out = capsys.readouterr().out
    assert out.startswith("Machine: ") and "load average (1/5 min)" in out.splitlines()[0]
    (smoke,) = _rows(out, "smoke")
    (demo,) = _rows(out, "demo (sample)")
    (size,) = _rows(out, "size 96x54")
    (node,) = _rows(out, "enavi-sim-node")
    # run, events px, RGB px, episodes, sim s, wall s, speed, CPU/sim, sim/CPU, Mev/sim-s[, whole preset]
    assert smoke[1:5] == ["640x360", "400x320", "3", "0.9"], smoke
    assert demo[3:5] == ["2", "0.6"], "one person episode and one calibration episode"
    assert demo[10:12] == ["13", "174"], "demo: 12 person episodes of 14 s and a 6 s calibration"
    assert demo[12].endswith("(projected)")
    assert size[1:5] == ["96x54", "400x320", "1", "0.3"], size
    assert node[1] == "640x360" and node[4] == "0.3"
    for row in (smoke, demo, size, node):
        speed, cpu_per_sim, sim_per_cpu, mev = (float(cell.strip("*")) for cell in row[6:10])
        assert speed > 0 and cpu_per_sim > 0 and mev > 0, row
        assert sim_per_cpu == pytest.approx(1 / cpu_per_sim, rel=0.02), row


def test_sim_benchmark_refuses_a_bad_request_in_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert bench.main(["sim", "--sample", "0"]) == 1
    assert capsys.readouterr().err.strip() == (
        "enavi-bench: --sample and --threads must be at least 1 (got 0, 1)"
    )
    assert bench.main(["sim", "--presets", "huge"]) == 1
    assert "unknown preset 'huge'" in capsys.readouterr().err
