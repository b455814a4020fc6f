"""What every eNavi command shares: its error type, its one-line failures and atomic outputs.

Every console script is a ``main(argv: list[str] | None = None) -> int`` wrapped with
:func:`command`. Inside, code raises :class:`EnaviError` (or a subclass) with a message that names
the thing that is wrong and why; the wrapper prints ``<prog>: <message>`` as one line on stderr and
exits 1. Ctrl-C exits 130 with ``<prog>: interrupted``. Anything else is a bug and keeps its
traceback.

Outputs that must never look complete when they are not are written through
:func:`atomic_output`: into a temporary sibling that is renamed into place only when the block
finishes without an exception.
"""

from __future__ import annotations

import contextlib
import functools
import secrets
import shutil
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

__all__ = ["EXIT_FAILURE", "EXIT_INTERRUPTED", "EnaviError", "atomic_output", "command"]

EXIT_FAILURE = 1
"""Exit status of a command that refused its input or failed with a stated reason."""
EXIT_INTERRUPTED = 130
"""Exit status after Ctrl-C (128 + SIGINT), as shells report it."""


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

        return wrapped

    return decorate


@contextlib.contextmanager
def atomic_output(
    final_path: Path | str, *, directory: bool = False, overwrite: bool = False
) -> Iterator[Path]:
    """Yield a temporary path next to ``final_path``; rename it into place only on success.

    The temporary sibling is named ``.<name>.partial-<random>`` in the same folder, so the rename is
    atomic on one filesystem and a crash leaves nothing that looks finished. On an exception the
    temporary is removed and the exception propagates.

    Args:
        final_path: where the finished file or folder must appear.
        directory: yield a new empty folder instead of a file path.
        overwrite: replace an existing ``final_path``; otherwise an existing one is an
            :class:`EnaviError` raised before any work is done.

    Yields:
        The temporary path to write to: a folder that exists when ``directory`` is true,
        otherwise a file name that does not exist yet (the writer creates it, with the usual
        permissions).
    """
    final_path = Path(final_path)
    if final_path.exists() and not overwrite:
        msg = f"{final_path} exists already (use --overwrite to replace it)"
        raise EnaviError(msg)
    final_path.parent.mkdir(parents=True, exist_ok=True)
    temporary = final_path.parent / f".{final_path.name}.partial-{secrets.token_hex(4)}"
    if directory:
        temporary.mkdir()
    try:
        yield temporary
    except BaseException:
        _remove(temporary)
        raise
    if final_path.exists():
        _remove(final_path)
    temporary.rename(final_path)


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)
