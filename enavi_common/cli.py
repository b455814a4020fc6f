"""What every eNavi command shares: its error type, its one-line failures and atomic outputs.

Every console script is a ``main(argv: list[str] | None = None) -> int`` wrapped with
:func:`command`. Inside, code raises :class:`EnaviError` (or a subclass) with a message that names
the thing that is wrong and why; the wrapper prints ``<prog>: <message>`` as one line on stderr and
exits 1. Ctrl-C exits 130 with ``<prog>: interrupted``. A system error that is the machine's,
not eNavi's (a full disk, a read-only or unwritable place) is one line too. Anything else is a
bug and keeps its traceback.

Outputs that must never look complete when they are not are written through
:func:`atomic_output`: into a temporary sibling that is renamed into place only when the block
finishes without an exception. A write that fails because of where it writes (a full disk, a
read-only or unwritable folder) becomes an :class:`EnaviError` naming the output and the
system's reason (``cannot write out/x.h5: No space left on device``), whichever library the
writer is (h5py, safetensors, onnx, matplotlib report it in their own words). Commands check
their outputs up front with :func:`check_output` or :func:`create_output_folder`, so that a
read-only ``--out`` is refused before any work. The wrapper :func:`command` turns the same
system errors into one line where they escape elsewhere.

Temporary siblings of a killed run (``.<name>.partial-<hex>``) are removed by the next
:func:`atomic_output` of the same output, and by :func:`remove_stale_partials` for a folder;
only those older than the running process, so that a writer running now is never disturbed.
:func:`die_with_parent` makes worker processes end (removing their temporaries) when the
process that started them dies, even by SIGKILL.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import functools
import os
import re
import secrets
import shutil
import signal
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from types import FrameType
from typing import Any

__all__ = [
    "EXIT_FAILURE",
    "EXIT_INTERRUPTED",
    "EnaviError",
    "atomic_output",
    "check_output",
    "command",
    "create_output_folder",
    "die_with_parent",
    "glob_escape",
    "positive_int",
    "read_yaml_file",
    "remove_empty_folder",
    "remove_stale_partials",
    "write_failure",
]

EXIT_FAILURE = 1
"""Exit status of a command that refused its input or failed with a stated reason."""
EXIT_INTERRUPTED = 130
"""Exit status after Ctrl-C (128 + SIGINT), as shells report it."""


PROCESS_STARTED_S = time.time()
"""Wall-clock time this process loaded eNavi: temporaries older than this belong to no live writer
of ours (see :func:`remove_stale_partials`)."""

_PARTIAL_MARK = ".partial-"
_PARTIAL_NAME = re.compile(r"^\..+\.partial-[0-9a-f]{8}(\.[0-9a-z]{1,5})?$")  # (+ a writer's suffix)

# System errors that say where a command writes is unusable, not that eNavi has a bug.
_WRITE_ERRNOS = frozenset(
    {
        errno.ENOSPC,
        errno.EDQUOT,
        errno.EFBIG,
        errno.EROFS,
        errno.EACCES,
        errno.EPERM,
        errno.ENOTDIR,
        errno.EIO,
    }
)
_CREATE_ERRNOS = frozenset({errno.EROFS, errno.EACCES, errno.EPERM, errno.ENOTDIR})
# How libraries that do their own I/O quote the system error: HDF5 ("errno = 28"), Rust's
# std::io as safetensors prints it ("os error 28", "Os { code: 28"), Python's own ("[Errno 28]").
_ERRNO_IN_TEXT = re.compile(r"(?:errno = |os error |Os \{ code: |\[Errno )(\d+)")

_ACTIVE_TEMPORARIES: set[Path] = set()


class EnaviError(Exception):
    """A failure with a reason a user can act on; commands print it as one line.

    Each package subclasses it (``SyncError``, ``PolicyError``, ...). The message names the input
    and what is wrong with it, e.g. ``"episode_3.h5: no 'events' dataset (not an eNavi episode)"``.
    """


def command(prog: str) -> Callable[[Callable[..., int]], Callable[..., int]]:
    """Wrap a console-script ``main`` so that failures end in one line and an exit status.

    Args:
        prog: the command's name as users type it, e.g. ``"enavi-convert"``.

    Returns:
        A decorator; the wrapped function returns the exit status, for ``sys.exit``.
    """

    def decorate(main: Callable[..., int]) -> Callable[..., int]:
        @functools.wraps(main)
        def wrapped(*args: object, **kwargs: object) -> int:
            try:
                return main(*args, **kwargs)
            except EnaviError as error:
                print(f"{prog}: {error}", file=sys.stderr)
                return EXIT_FAILURE
            except KeyboardInterrupt:
                print(f"{prog}: interrupted", file=sys.stderr)
                return EXIT_INTERRUPTED
            except BrokenPipeError:
                # Output piped into `head` and closed early: not an error worth a traceback.
                with contextlib.suppress(OSError):
                    sys.stderr.close()
                return EXIT_FAILURE
            except OSError as error:
                if error.errno not in _WRITE_ERRNOS:
                    raise
                # A full disk or an unwritable folder met outside atomic_output: still one line.
                where = f"{error.filename}: " if error.filename else ""
                print(f"{prog}: {where}{os.strerror(error.errno)}", file=sys.stderr)
                return EXIT_FAILURE

        return wrapped

    return decorate


def positive_int(text: str) -> int:
    """An argparse ``type``: a whole number of at least 1 (``--min-views 0`` is refused)."""
    try:
        value = int(text)
    except ValueError:
        msg = f"{text!r} is not a whole number"
        raise argparse.ArgumentTypeError(msg) from None
    if value < 1:
        msg = f"{value} is not positive (at least 1)"
        raise argparse.ArgumentTypeError(msg)
    return value


def write_failure(error: BaseException) -> int | None:
    """The system ``errno`` of a failed write that is the output's place's fault, else ``None``.

    Recognises full disks, quotas, read-only and unwritable folders, whether the error is an
    ``OSError`` or a library's own exception that quotes the system error in its text (h5py,
    safetensors).
    """
    seen: set[int] = set()
    current: BaseException | None = error
    while current is not None and id(current) not in seen:
        seen.add(id(current))
        if isinstance(current, OSError) and current.errno in _WRITE_ERRNOS:
            return current.errno
        for match in _ERRNO_IN_TEXT.finditer(str(current)):
            number = int(match.group(1))
            if number in _WRITE_ERRNOS:
                return number
        current = current.__cause__ or current.__context__
    return None


def _failure_message(path: Path, number: int) -> str:
    verb = "cannot create" if number in _CREATE_ERRNOS else "cannot write"
    return f"{verb} {path}: {os.strerror(number)}"


def _nearest_existing(path: Path) -> Path:
    for candidate in (path, *path.parents):
        if candidate.exists() or candidate.is_symlink():
            return candidate
    return Path.cwd()


def _try_creating_in(folder: Path, name: str) -> None:
    """Create and remove a hidden file in ``folder``; raise the ``OSError`` that stops it."""
    if not folder.is_dir():
        raise NotADirectoryError(errno.ENOTDIR, os.strerror(errno.ENOTDIR), str(folder))
    probe = folder / f".{name}.probe-{secrets.token_hex(4)}"
    probe.open("x").close()
    probe.unlink()


def _reason(error: OSError) -> str:
    return os.strerror(error.errno) if error.errno is not None else str(error)


def read_yaml_file(path: Path | str, what: str, error: type[EnaviError]) -> Any:
    """The YAML document in ``path``, or ``error`` in one line naming the file and the problem.

    Args:
        path: the file.
        what: what the file holds, for the message (e.g. ``"the calibration"``).
        error: the package's error class.

    Returns:
        The parsed document (``None`` for an empty file); its shape is the caller's to check.
    """
    import yaml  # noqa: PLC0415 - only the commands and nodes that read YAML pay for it

    path = Path(path)
    try:
        return yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as failure:
        raise error(f"{path}: cannot read {what} ({failure.strerror or failure})") from failure
    except UnicodeDecodeError as failure:
        raise error(f"{path}: {what} is not UTF-8 text ({failure.reason})") from failure
    except yaml.YAMLError as failure:
        raise error(f"{path}: not valid YAML ({str(failure).splitlines()[0]})") from failure


def check_output(final_path: Path | str, *, overwrite: bool = False) -> None:
    """Refuse, before any work, an output that exists (without ``overwrite``) or cannot be created.

    Creates nothing: it tries a hidden file in the nearest folder that exists (removed at once),
    which is what finds a read-only filesystem, a folder one may not write, or a file where a
    folder should be.

    Raises:
        EnaviError: ``"<path> exists already (use --overwrite ...)"`` or
            ``"cannot create <path>: Read-only file system"`` (the system's reason).
    """
    final_path = Path(final_path)
    if final_path.exists() and not overwrite:
        msg = f"{final_path} exists already (use --overwrite to replace it)"
        raise EnaviError(msg)
    try:
        _try_creating_in(_nearest_existing(final_path.parent), final_path.name)
    except OSError as error:
        msg = f"cannot create {final_path}: {_reason(error)}"
        raise EnaviError(msg) from None


def create_output_folder(folder: Path | str) -> bool:
    """Make ``folder`` (and its parents) and check that files can be created in it.

    Returns:
        Whether this call created it (a command that then writes nothing removes it again with
        :func:`remove_empty_folder`).

    Raises:
        EnaviError: ``"cannot create <folder>: <reason>"``.
    """
    folder = Path(folder)
    created = not folder.exists()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        _try_creating_in(folder, "enavi-write-check")
    except OSError as error:
        if created:
            remove_empty_folder(folder)
        where = folder if created or not folder.is_dir() else f"files in {folder}"
        msg = f"cannot create {where}: {_reason(error)}"
        raise EnaviError(msg) from None
    return created


def remove_empty_folder(folder: Path | str) -> bool:
    """Remove ``folder`` if it exists and is empty; return whether it was removed."""
    try:
        Path(folder).rmdir()
    except OSError:
        return False
    return True


def remove_stale_partials(folder: Path | str, name_glob: str = "*") -> list[Path]:
    """Remove the temporaries of :func:`atomic_output` that a killed run left in ``folder``.

    Only hidden ``.<name>.partial-<8 hex>`` entries (files or folders; a writer may have added a
    suffix such as ``.mp4``) whose ``<name>`` matches
    ``name_glob`` and that were last modified before this process started: a writer running
    now keeps its temporary fresh, and anything else in the folder is never touched.

    Returns:
        The paths removed.
    """
    folder = Path(folder)
    removed: list[Path] = []
    if not folder.is_dir():
        return removed
    for path in folder.glob(f".{name_glob}{_PARTIAL_MARK}*"):
        if not _PARTIAL_NAME.match(path.name) or path in _ACTIVE_TEMPORARIES:
            continue
        try:
            if path.lstat().st_mtime >= PROCESS_STARTED_S:
                continue
        except OSError:
            continue
        _remove(path)
        removed.append(path)
    return removed


@contextlib.contextmanager
def atomic_output(
    final_path: Path | str, *, directory: bool = False, overwrite: bool = False
) -> Iterator[Path]:
    """Yield a temporary path next to ``final_path``; rename it into place only on success.

    The temporary sibling is named ``.<name>.partial-<random>`` in the same folder, so the rename is
    atomic on one filesystem and a crash leaves nothing that looks finished. On an exception the
    temporary is removed and the exception propagates; one that says the place cannot be written
    (full disk, read-only, no permission: :func:`write_failure`) propagates as an
    :class:`EnaviError` naming ``final_path`` and the reason. Stale temporaries of the same
    output from a killed run are removed first (:func:`remove_stale_partials`).

    Args:
        final_path: where the finished file or folder must appear.
        directory: yield a new empty folder instead of a file path.
        overwrite: replace an existing ``final_path``; otherwise an existing one is an
            :class:`EnaviError` raised before any work is done.

    Yields:
        The temporary path to write to: a folder that exists when ``directory`` is true,
        otherwise a file name that does not exist yet (the writer creates it, with the usual
        permissions; that it can be created has been checked).
    """
    final_path = Path(final_path)
    if final_path.exists() and not overwrite:
        msg = f"{final_path} exists already (use --overwrite to replace it)"
        raise EnaviError(msg)
    temporary = final_path.parent / f".{final_path.name}{_PARTIAL_MARK}{secrets.token_hex(4)}"
    try:
        final_path.parent.mkdir(parents=True, exist_ok=True)
        remove_stale_partials(final_path.parent, glob_escape(final_path.name))
        if directory:
            temporary.mkdir()
        else:
            temporary.open("x").close()  # can it be created here? (the writer creates it again)
            temporary.unlink()
    except OSError as error:
        _remove(temporary)
        msg = f"cannot create {final_path}: {_reason(error)}"
        raise EnaviError(msg) from None
    _ACTIVE_TEMPORARIES.add(temporary)
    try:
        try:
            yield temporary
        except BaseException as error:
            _remove(temporary)
            number = None if isinstance(error, EnaviError) else write_failure(error)
            if number is not None:
                raise EnaviError(_failure_message(final_path, number)) from error
            raise
        try:
            if final_path.exists():
                _remove(final_path)
            temporary.rename(final_path)
        except OSError as error:
            _remove(temporary)
            msg = f"cannot write {final_path}: {_reason(error)}"
            raise EnaviError(msg) from error
    finally:
        _ACTIVE_TEMPORARIES.discard(temporary)


def glob_escape(name: str) -> str:
    """``name`` with the glob metacharacters ``*?[`` escaped (for :func:`remove_stale_partials`)."""
    return re.sub(r"([*?\[])", r"[\1]", name)


def die_with_parent(parent_pid: int) -> None:
    """Make this (worker) process end when ``parent_pid`` dies, even by SIGKILL.

    For ``ProcessPoolExecutor(initializer=die_with_parent, initargs=(os.getpid(),))``. On Linux
    the kernel sends SIGTERM at the parent's death (``prctl(PR_SET_PDEATHSIG)``); the handler
    removes the temporaries this process is writing (:func:`atomic_output`) and exits at once.
    Elsewhere only the SIGTERM handler is installed. A parent that is already gone ends the worker
    here.
    """
    signal.signal(signal.SIGTERM, _end_worker)
    if sys.platform.startswith("linux"):
        import ctypes  # noqa: PLC0415 - Linux only

        libc = ctypes.CDLL(None, use_errno=True)
        pr_set_pdeathsig = 1
        libc.prctl(pr_set_pdeathsig, signal.SIGTERM, 0, 0, 0)
    if os.getppid() != parent_pid:  # died before the prctl took effect
        _end_worker(signal.SIGTERM, None)


def _end_worker(signum: int, frame: FrameType | None) -> None:
    for temporary in list(_ACTIVE_TEMPORARIES):
        _remove(temporary)
    os._exit(128 + signum)


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)
