"""Process-wide settings of the simulator's compute: how many threads numba and OpenCV use.

On a machine shared with other work, one thread is fastest: numba's parallel regions stall when
a core is taken away from one of their threads. ``--threads 2`` (or more) pays off on an idle
multi-core machine.
"""

from __future__ import annotations

import cv2
import numba

__all__ = ["set_threads"]


def set_threads(threads: int) -> int:
    """Use ``threads`` threads in numba kernels and OpenCV (capped by numba's pool); return it."""
    count = max(1, min(int(threads), int(numba.config.NUMBA_NUM_THREADS)))
    numba.set_num_threads(count)
    cv2.setNumThreads(count)
    return count
