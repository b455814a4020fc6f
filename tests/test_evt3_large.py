"""EVT 3.0 decoding of a 100 MB packet under an address-space limit (bounded memory)."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent(
    """
    import resource
    import numpy as np
    from enavi_sync.codec.evt3 import Evt3Decoder
    from enavi_sync.codec.pixel_map import PixelMap

    # Load the kernels before the limit, so that it bounds decoding alone.
    Evt3Decoder(64, 64).feed(np.array([0x8000, 0x0001, 0x2002], "<u2"))
    Evt3Decoder(64, 64).decode_window(np.zeros((8, 8, 2), np.uint16), PixelMap.binned(64, 64, 8, 8))
    # 100 MB of random words: every type, 11-bit addresses mostly outside a 64 x 64 sensor.
    words = np.random.default_rng(0).integers(0, 1 << 16, 50_000_000, dtype=np.uint16)
    with open("/proc/self/statm") as statm:
        pages = int(statm.read().split()[0])
    headroom = 400 << 20  # one event per word would take 800 MB; 12 per word 9.6 GB
    limit = pages * resource.getpagesize() + headroom
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    decoder = Evt3Decoder(64, 64)
    cd, triggers = decoder.feed(words)
    stats = decoder.stats
    assert stats.words == words.size
    assert stats.cd_events == cd.size
    assert stats.trigger_edges == triggers.size
    assert stats.out_of_bounds > 100 * cd.size
    assert np.all(cd["x"] < 64) and np.all(cd["y"] < 64)
    histogram = np.zeros((8, 8, 2), np.uint32)
    result = Evt3Decoder(64, 64).decode_window(histogram, PixelMap.binned(64, 64, 8, 8), data=words)
    assert result.events == cd.size == int(histogram.sum())
    print("ok", cd.size, triggers.size)
    """
)


@pytest.mark.slow
def test_a_100_mb_packet_decodes_within_bounded_memory() -> None:
    done = subprocess.run(
        [sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=240, check=False
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.startswith("ok")
