"""Print eNavi's node packages and their executables, for the ROS registration in CMakeLists.txt.

A node package is a top-level package of the repository with a ``package.xml``; its executables
are the console scripts of ``pyproject.toml``'s ``[project.scripts]`` whose entry point lives in
it (``enavi-sync-node = "enavi_sync.node:main"`` belongs to ``enavi_sync``). Prints one CMake list
of ``<package>|<executable>,<executable>...`` items, packages in name order. Exits 1 with a
one-line reason when a node package has no executable.

Usage: ``python ros_packages.py REPOSITORY_ROOT``.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

_SCRIPT = re.compile(r'^\s*([A-Za-z0-9_.-]+)\s*=\s*"([A-Za-z0-9_.]+):[A-Za-z0-9_]+"\s*$')


def console_scripts(pyproject: Path) -> dict[str, str]:
    """``[project.scripts]``: command name -> module (read without a TOML library: Python 3.10 has none)."""
    scripts: dict[str, str] = {}
    inside = False
    for line in pyproject.read_text(encoding="utf-8").splitlines():
        if line.startswith("["):
            inside = line.strip() == "[project.scripts]"
            continue
        match = _SCRIPT.match(line) if inside else None
        if match:
            scripts[match.group(1)] = match.group(2)
    return scripts


def node_packages(root: Path) -> dict[str, list[str]]:
    """Package name -> its executables, for every top-level folder of ``root`` with a package.xml."""
    scripts = console_scripts(root / "pyproject.toml")
    packages: dict[str, list[str]] = {}
    for manifest in sorted(root.glob("*/package.xml")):
        package = manifest.parent.name
        packages[package] = sorted(
            name for name, module in scripts.items() if module.split(".", 1)[0] == package
        )
    return packages


def main() -> int:
    """Print the CMake list described in the module docstring."""
    root = Path(sys.argv[1]).resolve()
    packages = node_packages(root)
    empty = [name for name, executables in packages.items() if not executables]
    if empty:
        sys.stderr.write(f"node packages without a console script in pyproject.toml: {', '.join(empty)}\n")
        return 1
    print(";".join(f"{name}|{','.join(executables)}" for name, executables in packages.items()), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
