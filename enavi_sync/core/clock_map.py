"""The sensor -> host clock map: offset and drift fitted robustly, online, from packet stamps.

Every ``EventPacket`` gives one pair: the sensor time reached in the packet (decoded, µs) and the
packet's ``header.stamp`` (host time of its first buffer, ns). The stamp is late by a transfer
delay that is never negative but jitters, sometimes by milliseconds (USB, scheduling). So:

1. Pairs are reduced to one per bucket of sensor time (``bucket_us``, default 100 ms): the pair with
   the lowest host-minus-sensor offset, the one least delayed (the lower envelope).
2. A line ``offset(t) = a + b * t`` is fitted through the most recent ``window_buckets`` bucket
   minima: it starts from the medians of the two halves (robust to a minority of bad buckets),
   then up to four times keeps the points within 4 * 1.4826 * MAD (at least 50 µs) of the line and
   refits them by least squares: a stamp far early or far late cannot pull the fit.
3. The drift ``b`` is fitted only once the buckets span ``min_drift_span_us`` (1 s); before that
   the map is offset-only, the median of the bucket minima. A fitted drift beyond
   ``max_drift_ppm`` (1000 ppm; crystals drift by tens) is no clock drift but stamps that stopped
   following time (a stalled or bursting publisher): the map is then offset-only too, so it stays
   invertible (host stamps that stand still while sensor time runs would give ``b = -1000``).

4. A pair more than ``jump_ns`` (200 ms) off the current map means a clock jumped (a stray time
   word at the stream's start, a restarted camera, a stepped host clock): the map starts over
   from that pair (``resets``).

The map is refitted whenever a bucket closes, so its state is a function of the packets fed so
far and nothing else: offline and online synchronization, fed the same packets in the same order,
map every time identically. Host times are int64 ns, sensor times int64 µs; the fit works on
numbers relative to the first pair, so float64 keeps sub-microsecond precision.
"""

from __future__ import annotations

import collections
import dataclasses

import numpy as np
import numpy.typing as npt

__all__ = ["ClockFit", "ClockMap"]

_MAD_TO_SIGMA = 1.4826


@dataclasses.dataclass(frozen=True)
class ClockFit:
    """One fitted map: ``host_ns = ref_host_ns + (t_us - ref_sensor_us) * 1000 + a_ns + b * (t_us - ref)``.

    Attributes:
        ref_sensor_us: sensor time of the first pair.
        ref_host_ns: host time of the first pair.
        offset_ns: ``a``, the offset at the reference, relative to the first pair's.
        drift: ``b``, host ns gained per sensor µs beyond 1000 (``drift * 1e3`` is ppm).
        residual_us: robust spread (1.4826 * MAD) of the kept bucket minima around the line.
        buckets: bucket minima the fit used.
    """

    ref_sensor_us: int
    ref_host_ns: int
    offset_ns: float
    drift: float
    residual_us: float
    buckets: int

    @property
    def drift_ppm(self) -> float:
        """Host clock gain relative to the sensor clock, parts per million."""
        return self.drift * 1e3


class ClockMap:
    """Online robust sensor-µs -> host-ns map (module docstring: how it is fitted).

    Args:
        bucket_us: sensor time per bucket; one pair (the least delayed) is kept per bucket.
        window_buckets: the fit uses this many of the most recent buckets.
        min_drift_span_us: the drift is fitted only when the buckets span at least this long.
        jump_ns: a pair this far off the map restarts it.
        max_drift_ppm: a fitted drift beyond this is refused (the map stays offset-only).
    """

    def __init__(
        self,
        *,
        bucket_us: int = 100_000,
        window_buckets: int = 600,
        min_drift_span_us: int = 1_000_000,
        jump_ns: int = 200_000_000,
        max_drift_ppm: float = 1000.0,
    ) -> None:
        if bucket_us <= 0 or window_buckets < 2:
            msg = f"clock map needs bucket_us > 0 and window_buckets >= 2, got {bucket_us}, {window_buckets}"
            raise ValueError(msg)
        self._bucket_us = bucket_us
        self._min_drift_span_us = min_drift_span_us
        self._jump_ns = jump_ns
        self._max_drift = max_drift_ppm / 1e3
        self.resets = 0
        """Times the map started over because a pair was more than ``jump_ns`` off it."""
        self._ref: tuple[int, int] | None = None
        # Closed buckets: (sensor µs relative to ref, offset ns relative to ref's offset).
        self._buckets: collections.deque[tuple[int, int]] = collections.deque(maxlen=window_buckets)
        self._open_bucket = -1
        self._open_best: tuple[int, int] | None = None
        self._fit: ClockFit | None = None
        self.pairs = 0
        """Pairs fed so far."""

    @property
    def ready(self) -> bool:
        """Whether at least one pair has been fed (the map can be evaluated)."""
        return self._ref is not None

    def add(self, t_sensor_us: int, t_host_ns: int) -> None:
        """Feed one (sensor time, host stamp) pair, e.g. a packet's last decoded time and its stamp."""
        t_sensor_us = int(t_sensor_us)
        t_host_ns = int(t_host_ns)
        if self._fit is not None and abs(self.to_host_ns(t_sensor_us) - t_host_ns) > self._jump_ns:
            # A clock jumped (a stray time word at the stream's start, a camera or host clock step):
            # what came before says nothing about what comes now.
            self.resets += 1
            self._ref = None
            self._buckets.clear()
            self._open_bucket = -1
            self._open_best = None
            self._fit = None
        if self._ref is None:
            self._ref = (t_sensor_us, t_host_ns)
        ref_sensor, ref_host = self._ref
        rel_us = t_sensor_us - ref_sensor
        offset_ns = (t_host_ns - ref_host) - rel_us * 1000
        bucket = rel_us // self._bucket_us
        self.pairs += 1
        if bucket != self._open_bucket:
            if self._open_best is not None:
                if bucket < self._open_bucket:
                    # Sensor time went back a whole bucket: keep the open bucket as it is.
                    return
                self._buckets.append(self._open_best)
                self._refit()
            self._open_bucket = bucket
            self._open_best = (rel_us, offset_ns)
        elif self._open_best is None or offset_ns < self._open_best[1]:
            self._open_best = (rel_us, offset_ns)
        if self._fit is None:
            self._refit()

    def _points(self) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        points = list(self._buckets)
        if not points and self._open_best is not None:
            points = [self._open_best]
        array = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        return array[:, 0], array[:, 1]

    def _refit(self) -> None:
        assert self._ref is not None
        x, y = self._points()
        fit_drift = x.size >= 4 and float(x.max() - x.min()) >= self._min_drift_span_us
        # Robust start: the medians of the two halves give the line (offset only when too short).
        if fit_drift:
            half = x.size // 2
            x0, x1 = float(np.median(x[:half])), float(np.median(x[half:]))
            y0, y1 = float(np.median(y[:half])), float(np.median(y[half:]))
            b = (y1 - y0) / (x1 - x0) if x1 > x0 else 0.0
            a = y0 - b * x0
        else:
            a, b = float(np.median(y)), 0.0
        keep = np.ones(x.size, dtype=bool)
        spread = 0.0
        for _ in range(4):
            residuals = y - (a + b * x)
            centre = float(np.median(residuals[keep]))
            spread = _MAD_TO_SIGMA * float(np.median(np.abs(residuals[keep] - centre)))
            new_keep = np.abs(residuals - centre) <= max(4.0 * spread, 50_000.0)
            if new_keep.sum() < 2:
                break
            keep = new_keep
            xs, ys = x[keep], y[keep]
            if fit_drift and xs.size >= 4 and float(xs.max() - xs.min()) >= self._min_drift_span_us:
                b, a = (float(v) for v in np.polyfit(xs, ys, 1))
            else:
                a, b = float(np.median(ys)), 0.0
        if abs(b) > self._max_drift:
            a, b = float(np.median(y[keep])), 0.0
            residuals = y - a
            spread = _MAD_TO_SIGMA * float(np.median(np.abs(residuals[keep] - np.median(residuals[keep]))))
        self._fit = ClockFit(
            ref_sensor_us=self._ref[0],
            ref_host_ns=self._ref[1],
            offset_ns=a,
            drift=b,
            residual_us=spread / 1000.0,
            buckets=int(keep.sum()),
        )

    @property
    def fit(self) -> ClockFit:
        """The current fit (raises if nothing was fed yet)."""
        if self._fit is None:
            msg = "clock map has no samples yet"
            raise RuntimeError(msg)
        return self._fit

    def to_host_ns(self, t_sensor_us: int) -> int:
        """Host time (ns) of a sensor time (µs) under the current fit."""
        fit = self.fit
        rel_us = int(t_sensor_us) - fit.ref_sensor_us
        return fit.ref_host_ns + rel_us * 1000 + round(fit.offset_ns + fit.drift * rel_us)

    def to_sensor_us(self, t_host_ns: int) -> int:
        """Sensor time (µs, rounded) of a host time (ns) under the current fit."""
        fit = self.fit
        rel_host = int(t_host_ns) - fit.ref_host_ns - fit.offset_ns
        return fit.ref_sensor_us + round(rel_host / (1000.0 + fit.drift))
