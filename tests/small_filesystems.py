"""Small and read-only filesystems for the full-disk and read-only command tests.

A tmpfs of a given size (or a read-only one) is mounted on a folder under the test's tmp_path and
unmounted afterwards. Mounting needs root (CAP_SYS_ADMIN), as in the development containers and
CI; elsewhere the tests that need one skip, saying why.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path

import pytest

__all__ = ["fill_to", "grow", "make_read_only", "run_command", "small_tmpfs"]


def _mount(*arguments: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["mount", *arguments], capture_output=True, text=True, check=False)


@contextlib.contextmanager
def small_tmpfs(where: Path, size_kib: int) -> Iterator[Path]:
    """Mount a ``size_kib`` KiB tmpfs on ``where`` (created) for the block; skip where impossible."""
    where.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs (full-disk / read-only cases) needs root")
    mounted = _mount("-t", "tmpfs", "-o", f"size={size_kib}k,mode=0755", "tmpfs", str(where))
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {mounted.stderr.strip()}")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], capture_output=True, check=False)


def make_read_only(where: Path) -> None:
    """Remount the tmpfs on ``where`` read-only (what it holds stays readable)."""
    result = _mount("-o", "remount,ro", str(where))
    assert result.returncode == 0, result.stderr


def grow(where: Path, size_kib: int) -> None:
    """Give the tmpfs on ``where`` more room (the "free some space and rerun" case)."""
    result = _mount("-o", f"remount,size={size_kib}k", str(where))
    assert result.returncode == 0, result.stderr


def fill_to(where: Path, free_kib: int) -> Path:
    """Fill the filesystem of ``where`` with a ballast file until about ``free_kib`` KiB are free."""
    ballast = where / "ballast"
    stats = os.statvfs(where)
    free = stats.f_bavail * stats.f_frsize
    with ballast.open("wb") as stream:
        stream.write(b"\0" * max(0, free - free_kib * 1024))
    return ballast


def run_command(
    module: str, argv: Sequence[str], *, timeout_s: float = 240
) -> subprocess.CompletedProcess[str]:
    """Run ``module.main(argv)`` in a fresh interpreter (a crash shows as its exit status)."""
    code = f"import sys; from {module} import main; sys.exit(main(sys.argv[1:]))"
    return subprocess.run(
        [sys.executable, "-c", code, *map(str, argv)],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        check=False,
    )
