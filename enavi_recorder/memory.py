"""Memory settings for a process that handles many large, short-lived buffers (the recorder)."""

from __future__ import annotations

import ctypes
import ctypes.util

__all__ = ["tune_malloc"]

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3


def tune_malloc() -> bool:
    """Keep buffers up to 32 MB on glibc's heap and do not return freed memory below 1 GB.

    Process-wide and irreversible (``mallopt``); the recorder calls it once at start-up.

    Every received image is a fresh 4 MB ``bytes`` object (and rosbags copies it a few times):
    by default glibc serves each from a new ``mmap``, whose pages fault in (zeroed) one by one
    and are unmapped again after the write. Measured on the writer alone (1 s of robot data:
    30 1280x1024 images + 1000 EventPackets): 0.13 s CPU by default, 0.07 s tuned
    (``enavi-bench recorder --writer-only``).

    Returns:
        True when both settings were taken (glibc); False elsewhere (nothing changed).
    """
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    return bool(mallopt(_M_MMAP_THRESHOLD, 32 * 1024 * 1024)) and bool(mallopt(_M_TRIM_THRESHOLD, 1 << 30))
