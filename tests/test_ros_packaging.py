"""eNavi's node packages are ROS packages on the installed environment (docs/robot-packaging.md).

Checked as the ROS tools see them, through ``ament_index_python`` with the environment's prefix on
``AMENT_PREFIX_PATH``: each package is in the ament index with its ``package.xml``, each of its
console scripts is an executable in ``lib/<package>/`` (where ``ros2 run`` looks) that runs, and
its ``package.xml`` names every ROS package its modules import.
"""

from __future__ import annotations

import ast
import json
import os
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import tomllib

REPO = Path(__file__).resolve().parents[1]
SCRIPTS: dict[str, str] = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))["project"][
    "scripts"
]
NODE_PACKAGES = sorted(path.parent.name for path in REPO.glob("*/package.xml"))
# The ROS packages eNavi's modules may import, and so must declare (rosdep keys of the same name).
ROS_IMPORTS = re.compile(r"^(rclpy|rcl_interfaces|\w+_msgs|std_srvs)$")
LOCAL_INTERFACES = {"enavi_msgs_py"}


def _executables(package: str) -> list[str]:
    return sorted(name for name, target in SCRIPTS.items() if target.split(".", 1)[0] == package)


def _ament_environment() -> dict[str, str]:
    environment = {k: v for k, v in os.environ.items() if k != "_ROS_WHEELS_BOOTSTRAP_COMPLETE"}
    environment["AMENT_PREFIX_PATH"] = sys.prefix
    return environment


def _ament_index() -> dict[str, dict[str, str]]:
    """Per node package, what ament_index_python says in a fresh interpreter (as ros2 would ask)."""
    code = (
        "import json, sys\n"
        "from ament_index_python.packages import get_package_prefix, get_package_share_directory\n"
        "print(json.dumps({p: {'prefix': get_package_prefix(p), 'share': get_package_share_directory(p)}"
        " for p in sys.argv[1:]}))\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code, *NODE_PACKAGES],
        env=_ament_environment(),
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    found: dict[str, dict[str, str]] = json.loads(result.stdout)
    return found


def test_the_node_packages_are_the_ones_with_nodes() -> None:
    assert NODE_PACKAGES == ["enavi_policy", "enavi_recorder", "enavi_sim", "enavi_sync", "enavi_teleop"]
    for package in NODE_PACKAGES:
        assert any(name.endswith(("-node", "-recorder", "-teleop")) for name in _executables(package))


@pytest.mark.ros
def test_each_package_is_in_the_ament_index_with_its_package_xml() -> None:
    pytest.importorskip("ament_index_python")
    index = _ament_index()
    for package in NODE_PACKAGES:
        assert Path(index[package]["prefix"]).resolve() == Path(sys.prefix).resolve()
        manifest = Path(index[package]["share"]) / "package.xml"
        assert manifest.read_text(encoding="utf-8") == (REPO / package / "package.xml").read_text(
            encoding="utf-8"
        ), f"{manifest} is not the repository's: run make setup"
        root = ET.parse(manifest).getroot()
        assert root.get("format") == "3"
        assert root.findtext("name") == package


@pytest.mark.ros
@pytest.mark.slow
def test_ros2_run_finds_every_executable_and_it_runs() -> None:
    pytest.importorskip("ament_index_python")
    index = _ament_index()
    started = []
    for package in NODE_PACKAGES:
        folder = Path(index[package]["prefix"]) / "lib" / package
        installed = sorted(p.name for p in folder.iterdir() if p.is_file() and os.access(p, os.X_OK))
        assert installed == _executables(package), f"{folder}: run make setup"
        for name in installed:
            process = subprocess.Popen(
                [str(folder / name), "--help"],
                env=_ament_environment(),
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            started.append((package, name, process))
    for package, name, process in started:
        stdout, stderr = process.communicate(timeout=240)
        assert process.returncode == 0, f"ros2 run {package} {name} --help: {stderr[-1000:]}"
        assert stdout.startswith("usage: "), f"ros2 run {package} {name} --help printed {stdout[:200]!r}"
        assert name in stdout.splitlines()[0], stdout.splitlines()[0]


def _ros_imports(package: str) -> set[str]:
    """The ROS packages imported anywhere in ``package`` (top-level names)."""
    found: set[str] = set()
    for path in (REPO / package).rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = []
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                names = [node.module]
            found.update(
                top
                for top in (name.split(".", 1)[0] for name in names)
                if ROS_IMPORTS.match(top) and top not in LOCAL_INTERFACES
            )
    return found


@pytest.mark.parametrize("package", NODE_PACKAGES)
def test_package_xml_declares_every_ros_package_the_code_imports(package: str) -> None:
    root = ET.parse(REPO / package / "package.xml").getroot()
    declared = {element.text for element in root.findall("exec_depend")}
    missing = sorted(_ros_imports(package) - declared)
    assert missing == [], f"{package}/package.xml lacks exec_depend for {missing}"
    assert root.findtext("export/build_type") == "ament_python"
