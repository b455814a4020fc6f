"""Print where the ROS 2 wheels live for the CMake superbuild in this folder.

Prints one CMake list: the ROS prefixes joined by ':' (for AMENT_PREFIX_PATH), the same joined
by ',' (for CMAKE_PREFIX_PATH), and site-packages relative to a prefix (for PYTHON_INSTALL_DIR).
A prefix is a folder with share/ament_index; pip's isolated build puts the wheels' prefix on
sys.path only, so it is found from there as well as from the running interpreter's own prefix.
Exits 1 with a one-line reason when no ROS prefix is found.
"""

from __future__ import annotations

import os
import sys
import sysconfig
from pathlib import Path


def ros_prefixes() -> list[Path]:
    """Return the prefixes holding an ament index, sys.path order, without duplicates."""
    site_relative = Path(sysconfig.get_path("platlib")).relative_to(sysconfig.get_config_var("platbase"))
    candidates = [Path(sys.prefix)]
    for entry in sys.path:
        path = Path(entry)
        if path.name == "site-packages" and len(path.parts) > len(site_relative.parts):
            candidates.append(path.parents[len(site_relative.parts) - 1])
    candidates.extend(Path(e) for e in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if e)
    found: list[Path] = []
    for candidate in candidates:
        resolved = candidate.resolve()
        if (resolved / "share" / "ament_index").is_dir() and resolved not in found:
            found.append(resolved)
    return found


def main() -> int:
    """Print the CMake list described in the module docstring."""
    prefixes = ros_prefixes()
    if not prefixes:
        sys.stderr.write(
            "no ROS 2 prefix found (no share/ament_index beside any site-packages on sys.path): "
            "the build requirements in pyproject.toml were not installed\n"
        )
        return 1
    site_relative = Path(sysconfig.get_path("platlib")).relative_to(sysconfig.get_config_var("platbase"))
    sys.stdout.write(
        ";".join(
            [
                os.pathsep.join(str(p) for p in prefixes),
                ",".join(str(p) for p in prefixes),
                site_relative.as_posix(),
            ]
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
