# Flat numba kernels take their arrays positionally.
# ruff: noqa: PLR0917
"""The event sensor, modelled as v2e does (Hu, Liu and Delbruck, 2021), per pixel and seeded.

Input: radiance images (column-major, ``(width, height, 1)`` as :mod:`enavi_sim.render` paints
them; every per-pixel state array here has that layout too) rendered at sub-frame times (a few
per 33 ms frame, more when the image moves fast), fed one by one (:meth:`EventSensor.feed`);
:meth:`EventSensor.take` returns the events gathered since the last call. Per pixel and per
sub-frame interval ``dt``:

1. Photocurrent ``I = radiance * illumination * PHOTOCURRENT_UNITS_PER_WHITE``; the log response
   is v2e's lin-log: ``log(I)`` above ``lin_log_threshold``, linear (and continuous) below it, so
   near-black pixels do not turn noise into huge log swings.
2. Photoreceptor low-pass: a first-order filter whose cutoff falls with intensity, v2e's
   ``f = cutoff_hz * (DN + 20) / 275`` with ``DN`` the pixel's brightness on a 0-255 scale of
   normal-light white (``tau = 1 / (2 pi f)``: ~1 ms in a lit room, ~10 ms in the dark). v2e
   updates it with the forward-Euler gain ``dt / tau``, which is stable and accurate only while
   ``tau`` spans at least three sub-frame intervals; at tens of sub-frames per second that holds
   in the dark but not in the light. The update here is the exact one of a first-order filter,
   ``gain = 1 - exp(-dt / tau)``: stable for every ``tau`` and ``dt`` (the gain stays in (0, 1)),
   equal to v2e's where ``tau >= 3 dt``, and transparent where the photoreceptor is faster than
   a sub-frame. Low light thus really costs bandwidth (events lag and smear by ~``tau``), bright
   light does not.
3. Change detection: an ON (OFF) event each time the filtered log intensity rises (falls) by the
   pixel's threshold from its memorised reference; thresholds are per pixel,
   ``N(threshold, threshold_sigma)`` (mismatch). Several crossings in one interval give several
   events whose timestamps are interpolated linearly between the sub-frames, at the exact
   crossing levels.
4. Refractory period: a crossing less than ``refractory_s`` after the pixel's previous event is
   not emitted (the reference still moves, as the pixel resets).
5. Leak: the reference drifts down by ``leak_rate_hz * threshold_on`` per second (per-pixel rates
   with ``leak_jitter`` spread), so a static pixel emits ON events at about ``leak_rate_hz``.
6. Shot noise: extra events at ``shot_noise_dark_hz / (1 + DN / shot_noise_half_dn)`` per pixel,
   ON and OFF alike, rising in the dark (a few Hz in low light) and vanishing in bright light. A
   noise event resets its pixel as any event does: the reference moves to the pixel's current
   level (moving it by a whole threshold instead, as v2e does, makes every noise event echo with
   a second one of the other polarity).

A readout limit (``max_events_per_s``)
drops events beyond the sensor's bandwidth, as the EVK4's event-rate controller would; drops are
counted.

Nothing here knows about EVT3, clocks or ROS: times are simulation seconds (float64).
"""

from __future__ import annotations

import dataclasses
import math

import numba
import numpy as np
import numpy.typing as npt

from enavi_sim.errors import SimError, require_non_negative, require_positive

__all__ = ["PHOTOCURRENT_UNITS_PER_WHITE", "EventBatch", "EventCameraParams", "EventSensor"]

PHOTOCURRENT_UNITS_PER_WHITE = 100_000.0
"""Photocurrent of a white surface under normal light, in the units of ``lin_log_threshold``."""
_DN_PER_WHITE = 255.0

FloatArray = npt.NDArray[np.float64]
Float32Array = npt.NDArray[np.float32]


@dataclasses.dataclass(frozen=True)
class EventCameraParams:
    """Knobs of the event sensor model (defaults: an IMX636-like pixel as v2e models it).

    Attributes:
        threshold_on: mean ON contrast threshold, log units.
        threshold_off: mean OFF contrast threshold, log units.
        threshold_sigma: per-pixel threshold mismatch (standard deviation), log units.
        refractory_s: dead time after an event.
        leak_rate_hz: mean leak-event rate per pixel.
        leak_jitter: relative spread of the per-pixel leak rates.
        shot_noise_dark_hz: shot-noise rate per pixel in darkness.
        shot_noise_half_dn: brightness (0-255 scale) at which the shot-noise rate has halved.
        cutoff_hz: photoreceptor cutoff at full brightness (v2e's ``cutoff_hz``).
        lin_log_threshold: photocurrent below which the response is linear.
        max_events_per_s: readout limit; events beyond it are dropped.
    """

    threshold_on: float = 0.2
    threshold_off: float = 0.2
    threshold_sigma: float = 0.03
    refractory_s: float = 0.0005
    leak_rate_hz: float = 0.1
    leak_jitter: float = 0.1
    shot_noise_dark_hz: float = 3.0
    shot_noise_half_dn: float = 1.0
    cutoff_hz: float = 200.0
    lin_log_threshold: float = 20.0
    max_events_per_s: float = 50e6

    def __post_init__(self) -> None:
        """Refuse values the model cannot run with, naming the field."""
        require_positive(
            self, ("threshold_on", "threshold_off", "cutoff_hz", "max_events_per_s"), "event camera"
        )
        require_non_negative(
            self,
            ("threshold_sigma", "refractory_s", "leak_rate_hz", "leak_jitter", "shot_noise_dark_hz"),
            "event camera",
        )
        if self.lin_log_threshold <= 1.0:
            msg = f"event camera lin_log_threshold must exceed 1 (continuity), got {self.lin_log_threshold}"
            raise SimError(msg)
        if self.shot_noise_half_dn <= 0:
            msg = f"event camera shot_noise_half_dn must be positive, got {self.shot_noise_half_dn}"
            raise SimError(msg)


@dataclasses.dataclass
class EventBatch:
    """CD events of one interval (not sorted: see :meth:`EventSensor.take`).

    Attributes:
        t_s: (N,) float64 simulation time of each event.
        x: (N,) uint16 column.
        y: (N,) uint16 row.
        p: (N,) uint8 polarity, 1 = ON (brighter).
        dropped: events lost to the readout limit in this interval.
    """

    t_s: FloatArray
    x: npt.NDArray[np.uint16]
    y: npt.NDArray[np.uint16]
    p: npt.NDArray[np.uint8]
    dropped: int = 0

    def __len__(self) -> int:
        """Number of events."""
        return len(self.t_s)


@numba.njit(cache=True, inline="always")
def _lin_log(photocurrent: float, threshold: float, log_threshold: float) -> float:
    if photocurrent > threshold:
        return math.log(photocurrent)
    return photocurrent * log_threshold / threshold


_LOG_MANTISSA_BITS = 10
_LOG_TABLE = np.log1p(np.arange((1 << _LOG_MANTISSA_BITS) + 1) / (1 << _LOG_MANTISSA_BITS)).astype(np.float64)
"""ln(1 + m) at 1024 mantissa steps: with linear interpolation, ln() to 1.2e-7 (thresholds are 0.2)."""


_EXP_RANGE = 12.0
_EXP_STEPS = 1536
_EXP_STEPS_PER_UNIT = _EXP_STEPS / _EXP_RANGE
_GAIN_TABLE = -np.expm1(-np.arange(_EXP_STEPS + 1) / _EXP_STEPS_PER_UNIT).astype(np.float64)
"""1 - exp(-x) for x in [0, 12] (beyond: 1), interpolated linearly (error < 1e-5)."""


@numba.njit(cache=True, inline="always")
def _fast_log(bits: np.int32, table: FloatArray) -> float:
    """Ln of a positive float32 given its bit pattern: exponent plus an interpolated table."""
    exponent = ((bits >> 23) & 0xFF) - 127
    index = (bits >> 13) & 0x3FF
    fraction = (bits & 0x1FFF) * (1.0 / 8192.0)
    low = table[index]
    return float(exponent * 0.6931471805599453 + low + (table[index + 1] - low) * fraction)


@numba.njit(cache=True, fastmath=True)
def _update(  # noqa: PLR0915 - one fused kernel
    radiance: Float32Array,
    log_table: FloatArray,
    exp_table: FloatArray,
    scale: float,
    dn_scale: float,
    t0: float,
    dt: float,
    cutoff_hz: float,
    lin_log_threshold: float,
    lp: Float32Array,
    ref: Float32Array,
    leak_hz: Float32Array,
    theta_on: Float32Array,
    theta_off: Float32Array,
    t_last: FloatArray,
    refractory_s: float,
    out_t: FloatArray,
    out_x: npt.NDArray[np.uint16],
    out_y: npt.NDArray[np.uint16],
    out_p: npt.NDArray[np.uint8],
    start: int,
) -> tuple[int, int]:
    """Advance every pixel over (t0, t0 + dt]; append its events from ``start``.

    Returns:
        (end, dropped): the index after the last event written, and events that did not fit.
    """
    width, height = lp.shape
    capacity = out_t.shape[0]
    log_threshold = math.log(lin_log_threshold)
    linear_slope = log_threshold / lin_log_threshold
    log_scale = math.log(scale)
    value_threshold = lin_log_threshold / scale
    bits = radiance.reshape(-1).view(np.int32)
    # v2e's cutoff f = cutoff_hz (DN + 20) / 275, so dt / tau = 2 pi f dt
    gain_per_dn = 2.0 * math.pi * cutoff_hz * dt / 275.0
    leak_scale = dt
    n = start
    dropped = 0
    for xx in range(width):
        for yy in range(height):
            value = radiance[xx, yy, 0]
            if value > value_threshold:
                target = _fast_log(bits[xx * height + yy], log_table) + log_scale
            else:
                target = value * scale * linear_slope
            # exact first-order update: gain = 1 - exp(-dt / tau), from a table
            x = gain_per_dn * (value * dn_scale + 20.0) * _EXP_STEPS_PER_UNIT
            if x >= _EXP_STEPS:
                gain = 1.0
            else:
                index = int(x)
                low = exp_table[index]
                gain = low + (exp_table[index + 1] - low) * (x - index)
            old = lp[xx, yy]
            new = old + gain * (target - old)
            lp[xx, yy] = new
            on = theta_on[xx, yy]
            leak_step = leak_hz[xx, yy] * on * leak_scale
            reference = ref[xx, yy] - leak_step
            diff_new = new - reference
            off = theta_off[xx, yy]
            if diff_new < on and diff_new > -off:
                ref[xx, yy] = reference
                continue
            # the reference leaked during the interval: the old difference was a little smaller
            diff_old = old - (reference + leak_step)
            span = diff_new - diff_old
            if diff_new >= on:
                crossings = int(diff_new / on)
                step = on
                polarity = 1
            else:
                crossings = int(-diff_new / off)
                step = -off
                polarity = 0
            for k in range(1, crossings + 1):
                fraction = (k * step - diff_old) / span if abs(span) > 1e-12 else 1.0
                fraction = min(max(fraction, 0.0), 1.0)
                t = t0 + fraction * dt
                if t - t_last[xx, yy] < refractory_s:
                    continue
                t_last[xx, yy] = t
                if n >= capacity:
                    dropped += 1
                    continue
                out_t[n] = t
                out_x[n] = xx
                out_y[n] = yy
                out_p[n] = polarity
                n += 1
            ref[xx, yy] = reference + crossings * step
    return n, dropped


@numba.njit(cache=True)
def _apply_noise_resets(
    xs: npt.NDArray[np.int64], ys: npt.NDArray[np.int64], lp: Float32Array, ref: Float32Array
) -> None:
    for i in range(xs.shape[0]):
        ref[xs[i], ys[i]] = lp[xs[i], ys[i]]


class EventSensor:
    """Per-pixel state of the event sensor, fed with radiance images at increasing times.

    Args:
        width: sensor width, pixels.
        height: sensor height, pixels.
        params: the pixel model.
        illumination: scene illumination relative to normal light (1.0 normal, ~1/300 low).
        rng: seeded generator (threshold mismatch, leak rates, shot noise).
    """

    def __init__(
        self,
        width: int,
        height: int,
        params: EventCameraParams,
        illumination: float,
        rng: np.random.Generator,
    ) -> None:
        self.width = width
        self.height = height
        self.params = params
        self._rng = rng
        self._scale = illumination * PHOTOCURRENT_UNITS_PER_WHITE
        self._dn_scale = illumination * _DN_PER_WHITE
        shape = (width, height)  # column-major, like the renderer's images
        floor = 0.25 * min(params.threshold_on, params.threshold_off)
        self._theta_on = np.maximum(
            rng.normal(params.threshold_on, params.threshold_sigma, shape), floor
        ).astype(np.float32)
        self._theta_off = np.maximum(
            rng.normal(params.threshold_off, params.threshold_sigma, shape), floor
        ).astype(np.float32)
        self._leak_hz = np.maximum(
            rng.normal(params.leak_rate_hz, params.leak_rate_hz * params.leak_jitter, shape), 0.0
        ).astype(np.float32)
        self._lp = np.zeros(shape, np.float32)
        self._ref = np.zeros(shape, np.float32)
        self._t_last = np.full(shape, -1.0, np.float64)
        self._last_radiance: Float32Array | None = None
        self._t_s: float | None = None
        self._taken_until_s: float | None = None
        self._count = 0
        self._dropped = 0
        self._capacity = 8 * width * height
        self._buffers = self._allocate(self._capacity)
        self.dropped_total = 0

    @staticmethod
    def _allocate(
        capacity: int,
    ) -> tuple[FloatArray, npt.NDArray[np.uint16], npt.NDArray[np.uint16], npt.NDArray[np.uint8]]:
        return (
            np.empty(capacity, np.float64),
            np.empty(capacity, np.uint16),
            np.empty(capacity, np.uint16),
            np.empty(capacity, np.uint8),
        )

    @property
    def time_s(self) -> float | None:
        """Time of the last image fed (None before the first)."""
        return self._t_s

    def reset(self, radiance: Float32Array, t_s: float) -> None:
        """Settle every pixel on ``radiance`` at ``t_s`` (the sensor has been running before)."""
        self._check(radiance)
        log_threshold = math.log(self.params.lin_log_threshold)
        photocurrent = radiance[..., 0].astype(np.float64) * self._scale
        linear = photocurrent * log_threshold / self.params.lin_log_threshold
        level = np.where(
            photocurrent > self.params.lin_log_threshold, np.log(np.maximum(photocurrent, 1e-12)), linear
        )
        self._lp[...] = level
        # references sit a random fraction of a threshold below/above the level, as after a while
        self._ref[...] = level - self._rng.uniform(-0.5, 0.5, level.shape) * self._theta_on
        self._t_last[...] = t_s - 1.0
        self._last_radiance = radiance.copy()
        self._t_s = t_s
        self._taken_until_s = t_s
        self._count = 0
        self._dropped = 0

    def _check(self, radiance: Float32Array) -> None:
        if radiance.shape != (self.width, self.height, 1) or radiance.dtype != np.float32:
            wanted = (self.width, self.height, 1)
            msg = f"radiance must be float32 {wanted}, got {radiance.dtype} {radiance.shape}"
            raise ValueError(msg)

    def feed(self, t_s: float, radiance: Float32Array) -> None:
        """Feed the radiance image of time ``t_s`` (after :attr:`time_s`); its events are kept.

        Raises:
            RuntimeError: :meth:`reset` was not called first.
            ValueError: ``t_s`` does not increase, or the image has the wrong shape or type.
        """
        if self._t_s is None:
            msg = "EventSensor.reset() must be called with the first image"
            raise RuntimeError(msg)
        self._check(radiance)
        dt = t_s - self._t_s
        if dt <= 0:
            msg = f"sub-frame times must increase: {t_s} after {self._t_s}"
            raise ValueError(msg)
        params = self.params
        # room for four events per pixel in this sub-frame; more is a readout overflow
        if self._capacity - self._count < 4 * self.width * self.height:
            self._grow(self._count, self._count + 4 * self.width * self.height)
        self._count, lost = _update(
            radiance,
            _LOG_TABLE,
            _GAIN_TABLE,
            self._scale,
            self._dn_scale,
            self._t_s,
            dt,
            params.cutoff_hz,
            params.lin_log_threshold,
            self._lp,
            self._ref,
            self._leak_hz,
            self._theta_on,
            self._theta_off,
            self._t_last,
            params.refractory_s,
            *self._buffers,
            self._count,
        )
        self._dropped += lost
        self._t_s = t_s
        assert self._last_radiance is not None  # set by reset()
        np.copyto(self._last_radiance, radiance)

    def take(self) -> EventBatch:
        """The events since the previous ``take`` (or ``reset``), shot noise included.

        Sub-frame events come in sub-frame order (each sub-frame's in pixel-scan order) and the
        shot-noise events after them: sort by time where order matters
        (:func:`enavi_sim.stream.readout_sorted` does, for the EVT 3.0 stream).
        """
        if self._t_s is None or self._last_radiance is None or self._taken_until_s is None:
            msg = "EventSensor.reset() must be called with the first image"
            raise RuntimeError(msg)
        n = self._count
        t_noise, x_noise, y_noise, p_noise = self._shot_noise(
            self._taken_until_s, self._t_s, self._last_radiance
        )
        t = np.concatenate([self._buffers[0][:n], t_noise])
        x = np.concatenate([self._buffers[1][:n], x_noise])
        y = np.concatenate([self._buffers[2][:n], y_noise])
        p = np.concatenate([self._buffers[3][:n], p_noise])
        dropped = self._dropped
        limit = int(self.params.max_events_per_s * (self._t_s - self._taken_until_s))
        if len(t) > limit:
            dropped += len(t) - limit
            keep = np.sort(self._rng.choice(len(t), size=limit, replace=False))
            t, x, y, p = t[keep], x[keep], y[keep], p[keep]
        self.dropped_total += dropped
        self._count = 0
        self._dropped = 0
        self._taken_until_s = self._t_s
        return EventBatch(t_s=t, x=x, y=y, p=p, dropped=dropped)

    def _grow(self, keep: int, needed: int) -> None:
        capacity = self._capacity
        while capacity < needed:
            capacity *= 2
        new = self._allocate(capacity)
        new[0][:keep] = self._buffers[0][:keep]
        new[1][:keep] = self._buffers[1][:keep]
        new[2][:keep] = self._buffers[2][:keep]
        new[3][:keep] = self._buffers[3][:keep]
        self._buffers = new
        self._capacity = capacity

    def shot_noise_rate_hz(self, radiance: Float32Array) -> Float32Array:
        """Per-pixel shot-noise rate for an image, Hz (ON and OFF together)."""
        dn = radiance[..., 0] * np.float32(self._dn_scale)
        rate = self.params.shot_noise_dark_hz / (1.0 + dn / np.float32(self.params.shot_noise_half_dn))
        return rate.astype(np.float32)

    def _shot_noise(
        self, t0: float, t1: float, radiance: Float32Array
    ) -> tuple[FloatArray, npt.NDArray[np.uint16], npt.NDArray[np.uint16], npt.NDArray[np.uint8]]:
        params = self.params
        if params.shot_noise_dark_hz <= 0 or t1 <= t0:
            return (np.empty(0), np.empty(0, np.uint16), np.empty(0, np.uint16), np.empty(0, np.uint8))
        # thinning: a homogeneous process at the image's highest rate, each candidate kept with
        # probability rate(pixel) / highest rate (an exact inhomogeneous Poisson process)
        flat = radiance.reshape(-1)
        half = params.shot_noise_half_dn
        bound_hz = params.shot_noise_dark_hz / (1.0 + float(flat.min()) * self._dn_scale / half)
        candidates = int(self._rng.poisson(bound_hz * flat.size * (t1 - t0)))
        pixels = self._rng.integers(0, flat.size, candidates)
        rate_hz = params.shot_noise_dark_hz / (1.0 + flat[pixels].astype(np.float64) * self._dn_scale / half)
        pixels = pixels[self._rng.random(candidates) * bound_hz < rate_hz]
        count = len(pixels)
        xs, ys = np.divmod(pixels, self.height)
        times = t0 + (t1 - t0) * self._rng.random(count)
        polarity = (self._rng.random(count) < 0.5).astype(np.uint8)
        _apply_noise_resets(xs, ys, self._lp, self._ref)
        return times, xs.astype(np.uint16), ys.astype(np.uint16), polarity
