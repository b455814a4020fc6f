"""`make setup` refuses a machine it cannot work on with a one-line reason, before touching anything."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
SETUP = REPO_ROOT / "tools" / "setup.sh"
# What tools/setup.sh needs from PATH before it gets to the step being tested.
BASIC_TOOLS = [
    "bash",
    "env",
    "sort",
    "grep",
    "head",
    "cut",
    "cat",
    "rm",
    "find",
    "xargs",
    "sha256sum",
    "printf",
]


def run_setup(
    tmp_path: Path, python: str, path_dirs: list[Path] | None = None, **env: str
) -> subprocess.CompletedProcess[str]:
    environment = {
        k: v for k, v in os.environ.items() if k not in {"ROS_DISTRO", "_ROS_WHEELS_BOOTSTRAP_COMPLETE"}
    }
    if path_dirs is not None:
        environment["PATH"] = os.pathsep.join(str(p) for p in path_dirs)
    environment.update(env)
    return subprocess.run(
        ["bash", str(SETUP), python, str(tmp_path / "venv"), "ros"],
        cwd=REPO_ROOT,
        env=environment,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )


def tool_dir(tmp_path: Path, tools: list[str]) -> Path:
    """A folder of links to just these tools, to stand for a PATH that lacks the others."""
    folder = tmp_path / "bin"
    folder.mkdir(exist_ok=True)
    for tool in tools:
        found = shutil.which(tool)
        if found:
            (folder / tool).symlink_to(found)
    return folder


def assert_one_line_refusal(result: subprocess.CompletedProcess[str], reason: str, tmp_path: Path) -> None:
    assert result.returncode == 1
    assert result.stderr.count("\n") == 1, result.stderr
    assert result.stderr.startswith("make setup: ")
    assert reason in result.stderr
    assert not (tmp_path / "venv").exists(), "a refused setup must not create the environment"


def test_missing_python_is_refused(tmp_path: Path) -> None:
    result = run_setup(tmp_path, "python3.99-does-not-exist")
    assert_one_line_refusal(result, "'python3.99-does-not-exist' not found", tmp_path)


def test_unsupported_python_version_is_refused(tmp_path: Path) -> None:
    fake = tmp_path / "python3.9"
    fake.write_text("#!/bin/sh\necho 3.9\n")
    fake.chmod(0o755)
    result = run_setup(tmp_path, str(fake))
    assert_one_line_refusal(result, "Python 3.9", tmp_path)


def test_sourced_apt_ros_is_refused(tmp_path: Path) -> None:
    result = run_setup(tmp_path, sys.executable, ROS_DISTRO="jazzy")
    assert_one_line_refusal(result, "ROS jazzy install is sourced", tmp_path)


def test_missing_cmake_is_refused(tmp_path: Path) -> None:
    result = run_setup(tmp_path, sys.executable, [tool_dir(tmp_path, BASIC_TOOLS)])
    assert_one_line_refusal(result, "cmake not found", tmp_path)


def test_missing_compiler_is_refused(tmp_path: Path) -> None:
    if shutil.which("cmake") is None:
        pytest.skip("this machine has no cmake to keep on PATH")
    result = run_setup(tmp_path, sys.executable, [tool_dir(tmp_path, [*BASIC_TOOLS, "cmake"])])
    assert_one_line_refusal(result, "no C compiler", tmp_path)
