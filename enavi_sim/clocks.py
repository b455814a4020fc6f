"""Clocks of one episode: simulation time, the host (ROS) clock, the event sensor's clock, the trigger.

Simulation time ``t_s`` starts at 0 with the episode. The host clock is the reference:
``t_host_ns = host_start_ns + round(t_s * 1e9)``, with ``host_start_ns`` a fixed date plus the
episode's place in its run (no wall clock anywhere, so bags are reproducible byte for byte). The
event sensor counts microseconds from its own start and drifts:
``t_sensor_us = floor(sensor_start_us + t_s * 1e6 * (1 + drift_ppm * 1e-6))``. The trigger
oscillator (the microcontroller that fires both cameras) drifts by its own few ppm; its rising
edges open the RGB exposures, falling edges close them after ``duty / rate``.

Stamping: each message gets the host time at which its driver would stamp it (transfer latency
plus jitter), and its bag record time is a little later still (transport). Both are drawn from
the episode's generator.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import numpy.typing as npt

from enavi_sim.config import ClockParams

__all__ = ["EpisodeClocks"]


@dataclasses.dataclass(frozen=True)
class EpisodeClocks:
    """The clocks of one episode (values drawn once per episode).

    Attributes:
        host_start_ns: host time at ``t_s = 0``.
        sensor_start_us: event sensor clock at ``t_s = 0`` (before unrolling the 24-bit wrap).
        sensor_drift_ppm: sensor clock rate error vs host.
        trigger_period_s: the trigger's true period (nominal period with the oscillator's drift).
        trigger_phase_s: time of the first rising edge.
        trigger_high_s: how long the trigger stays high (the RGB exposure).
        params: the bounds and latencies they were drawn with.
    """

    host_start_ns: int
    sensor_start_us: int
    sensor_drift_ppm: float
    trigger_period_s: float
    trigger_phase_s: float
    trigger_high_s: float
    params: ClockParams

    @classmethod
    def draw(
        cls, params: ClockParams, rng: np.random.Generator, *, episode_index: int, rate_hz: float, duty: float
    ) -> EpisodeClocks:
        """Draw an episode's clocks: offset, drifts and the trigger's phase."""
        trigger_drift = rng.uniform(-params.trigger_drift_ppm_max, params.trigger_drift_ppm_max)
        period = (1.0 / rate_hz) * (1.0 + trigger_drift * 1e-6)
        return cls(
            host_start_ns=params.host_epoch_ns + int(round(episode_index * params.episode_spacing_s * 1e9)),
            sensor_start_us=int(rng.uniform(1.0, params.sensor_start_max_s) * 1e6),
            sensor_drift_ppm=float(rng.uniform(-params.sensor_drift_ppm_max, params.sensor_drift_ppm_max)),
            trigger_period_s=period,
            trigger_phase_s=float(rng.uniform(0.002, period)),
            trigger_high_s=duty * period,
            params=params,
        )

    def host_ns(self, t_s: float) -> int:
        """Host time (ns) of simulation time ``t_s``."""
        return self.host_start_ns + int(round(t_s * 1e9))

    def sensor_us(self, t_s: npt.NDArray[np.float64]) -> npt.NDArray[np.int64]:
        """Event sensor times (µs, unrolled) of simulation times."""
        rate = 1e6 * (1.0 + self.sensor_drift_ppm * 1e-6)
        return np.floor(self.sensor_start_us + np.asarray(t_s, dtype=np.float64) * rate).astype(np.int64)

    def sensor_us_scalar(self, t_s: float) -> int:
        """Event sensor time (µs, unrolled) of one simulation time."""
        return int(self.sensor_us(np.array([t_s]))[0])

    def rising_edge_s(self, k: int) -> float:
        """Simulation time of the trigger's ``k``-th rising edge."""
        return self.trigger_phase_s + k * self.trigger_period_s

    def trigger_count(self, duration_s: float) -> int:
        """Rising edges in ``[0, duration_s)``."""
        return max(0, math.ceil((duration_s - self.trigger_phase_s) / self.trigger_period_s))

    def as_dict(self) -> dict[str, float | int]:
        """The drawn values, for the metadata sidecar."""
        return {
            "host_start_ns": self.host_start_ns,
            "sensor_start_us": self.sensor_start_us,
            "sensor_drift_ppm": self.sensor_drift_ppm,
            "trigger_period_s": self.trigger_period_s,
            "trigger_phase_s": self.trigger_phase_s,
            "trigger_high_s": self.trigger_high_s,
        }
