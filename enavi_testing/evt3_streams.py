"""Driver-like EVT 3.0 streams with known content, for tests and benchmarks.

What ``metavision_driver`` publishes, made from events whose answer is known:

- CD event models: :func:`synthetic_cd_events` (short row runs at random places: what the
  encoder writes as vector words, ~2.5 bytes per event) and :func:`synthetic_stream` (edges
  sweeping across the sensor plus background noise, with a trigger: a moving scene at any rate);
- :func:`driver_packets`, the one generator of driver-like packets: a period's events and trigger
  edges at a time through one encoder, so the packets join into one stream, with the packet
  boundaries optionally moved by a few words (the driver's packets start at arbitrary words);
- :class:`BlockStream`: an endless stream from one block of such packets, repeated with its
  TIME_HIGH words advanced (any length at no encoding cost);
- :class:`Evt3Packetizer` / :func:`split_packets`: a whole encoded stream cut into packets where
  its sensor time crosses each period, as the driver cuts the SDK's buffers.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator, Sequence
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from enavi_sync.codec import _evt3_decode as _dec
from enavi_sync.codec.evt3 import (
    CD_DTYPE,
    TRIGGER_DTYPE,
    _as_bytes,  # the decoder's own rule for what input is
)
from enavi_sync.codec.evt3_encoder import Evt3Encoder, readout_order

__all__ = [
    "BlockStream",
    "DriverPacket",
    "EventSource",
    "Evt3Packet",
    "Evt3Packetizer",
    "driver_packets",
    "split_packets",
    "synthetic_cd_events",
    "synthetic_stream",
]

_TIME_HIGH_BLOCK_US: Final = 4096


def synthetic_cd_events(
    rng: np.random.Generator, *, t0_us: int, t1_us: int, count: int, width: int, height: int
) -> npt.NDArray[np.void]:
    """About ``count`` CD events in ``[t0_us, t1_us)``, in short row runs, in readout order.

    Args:
        rng: random source.
        t0_us: first possible time, µs.
        t1_us: end (exclusive), µs.
        count: wanted number of events (the result may be a few fewer).
        width: sensor width (runs stay inside).
        height: sensor height.

    Returns:
        ``CD_DTYPE`` events sorted by time, then row, polarity and x.
    """
    if count <= 0 or t1_us <= t0_us:
        return np.empty(0, CD_DTYPE)
    runs = rng.integers(1, 7, max(1, count // 3))
    runs = runs[: int(np.searchsorted(np.cumsum(runs), count)) + 1]
    total = int(runs.sum())
    starts_t = np.sort(rng.integers(t0_us, t1_us, runs.size))
    rows = rng.integers(0, height, runs.size)
    first_x = rng.integers(0, max(1, width - 7), runs.size)
    polarity = rng.integers(0, 2, runs.size)
    cd = np.empty(total, CD_DTYPE)
    cd["t"] = np.repeat(starts_t, runs)
    cd["y"] = np.repeat(rows, runs)
    cd["p"] = np.repeat(polarity, runs)
    offsets = np.arange(total) - np.repeat(np.cumsum(runs) - runs, runs)
    cd["x"] = np.repeat(first_x, runs) + offsets
    order = np.lexsort((cd["x"], cd["p"], cd["y"], cd["t"]))
    return cd[order]


def synthetic_stream(
    n_events: int,
    *,
    width: int = 1280,
    height: int = 720,
    rate_ev_per_s: float = 10e6,
    t0_us: int = (1 << 24) - 1_000_000,
    trigger_rate_hz: float = 30.0,
    seed: int = 0,
) -> tuple[npt.NDArray[np.void], npt.NDArray[np.void]]:
    """CD events and trigger edges with the structure of a moving scene, in readout order.

    85 % of the events come from eight edges sweeping across the sensor at different speeds
    (each event a run of 1..n neighbouring pixels in one row, geometric with mean 2.5, of the
    edge's polarity with 10 % flipped), 15 % are uniform background noise; arrival times are
    uniform over the duration (``n_events / rate``); duplicates of a pixel within one µs are
    dropped. Triggers: rising every 1/``trigger_rate_hz`` s from ``t0_us``, falling half a period
    later. The default start puts the 24-bit wrap one second into the stream.

    Args:
        n_events: about how many CD events to make.
        width: sensor width.
        height: sensor height.
        rate_ev_per_s: event rate.
        t0_us: sensor time of the start.
        trigger_rate_hz: trigger frequency.
        seed: random seed.

    Returns:
        ``(cd, triggers)`` as ``CD_DTYPE`` and ``TRIGGER_DTYPE`` arrays.
    """
    rng = np.random.default_rng(seed)
    duration_us = int(n_events / (rate_ev_per_s / 1e6)) + 1
    mean_run = 2.5
    n_runs = int(n_events * 0.85 / mean_run)
    n_noise = n_events - int(n_runs * mean_run)
    speeds_px_per_us = np.array([0.3, -0.5, 0.8, -0.2, 0.4, -0.9, 0.6, -0.35]) * width / 1e6
    edge_x0 = np.arange(8) * width / 8
    edge_y0 = np.array([0, 100, 200, 50, 300, 400, 150, 250]) * height // 720
    edge_rows = height * 4 // 9
    run_t = rng.integers(0, duration_us, n_runs)
    edge = rng.integers(0, 8, n_runs)
    run_y = np.minimum(rng.integers(edge_y0[edge], edge_y0[edge] + edge_rows), height - 1)
    centre = (edge_x0[edge] + speeds_px_per_us[edge] * run_t) % width
    run_x = (centre + rng.normal(0.0, 3.0, n_runs)).astype(np.int64) % width
    run_p = (speeds_px_per_us[edge] > 0) ^ (rng.random(n_runs) < 0.1)
    length = rng.geometric(1 / mean_run, n_runs)
    owner = np.repeat(np.arange(n_runs), length)
    offset = np.arange(owner.size) - np.repeat(np.cumsum(length) - length, length)
    x = run_x[owner] + offset
    keep = x < width
    cd = np.empty(int(keep.sum()) + max(n_noise, 0), dtype=CD_DTYPE)
    k = int(keep.sum())
    cd["t"][:k] = run_t[owner][keep]
    cd["x"][:k] = x[keep]
    cd["y"][:k] = run_y[owner][keep]
    cd["p"][:k] = run_p[owner][keep]
    cd["t"][k:] = rng.integers(0, duration_us, cd.size - k)
    cd["x"][k:] = rng.integers(0, width, cd.size - k)
    cd["y"][k:] = rng.integers(0, height, cd.size - k)
    cd["p"][k:] = rng.integers(0, 2, cd.size - k)
    cd["t"] += t0_us
    cd = readout_order(cd)
    key = (cd["t"].astype(np.int64) << 24) | (cd["y"].astype(np.int64) << 12) | cd["x"].astype(np.int64)
    _, first = np.unique(key, return_index=True)
    cd = cd[np.sort(first)]
    period_us = 1e6 / trigger_rate_hz
    rising = np.round(np.arange(0, duration_us, period_us)).astype(np.int64)
    edges_t = np.concatenate((rising, rising + round(period_us / 2)))
    order = np.argsort(edges_t, kind="stable")
    triggers = np.zeros(edges_t.size, dtype=TRIGGER_DTYPE)
    triggers["t"] = edges_t[order] + t0_us
    triggers["value"] = np.concatenate((np.ones(rising.size), np.zeros(rising.size)))[order]
    triggers = triggers[triggers["t"] <= cd["t"][-1]]
    return cd, triggers


EventSource = Callable[[np.random.Generator, int, int], npt.NDArray[np.void]]
"""``events(rng, t0_us, t1_us)``: the CD events of sensor time ``[t0_us, t1_us)``, in stream order."""


@dataclasses.dataclass(frozen=True)
class DriverPacket:
    """One EventPacket of a synthetic stream.

    Attributes:
        index: the packet's number (the driver's ``seq`` when none is dropped).
        t_start_us: sensor time where the packet's period starts, µs.
        data: the EVT 3.0 bytes, whole words.
        cd: the CD events of the packet's period (those whose words a boundary move carried into
            the next packet included).
    """

    index: int
    t_start_us: int
    data: bytes
    cd: npt.NDArray[np.void]


def driver_packets(
    events: EventSource,
    triggers: npt.NDArray[np.void],
    *,
    start_us: int,
    count: int,
    rng: np.random.Generator,
    period_us: int = 1000,
    encoder: Evt3Encoder | None = None,
    boundary_jitter_words: int = 0,
    first_index: int = 0,
) -> Iterator[DriverPacket]:
    """Yield ``count`` packets of ``period_us`` of sensor time each, from ``start_us`` on.

    Period ``k`` covers ``[start_us + k * period_us, ... + period_us)``: its CD events are
    ``events(rng, t0_us, t1_us)``, its trigger edges those of ``triggers`` in the same interval; one
    encoder writes every period, so the packets join into one stream (pass a fresh encoder for a
    stream that restarts). With ``boundary_jitter_words`` > 0, a random 0..n words of each packet's
    end move to the start of the next (the last packet keeps all of its own).

    Args:
        events: the CD event model.
        triggers: trigger edges (``TRIGGER_DTYPE``), in time order.
        start_us: sensor time of the first period's start, µs.
        count: how many packets.
        rng: the random source of ``events`` and of the boundary moves.
        period_us: sensor time per packet (the driver's 1 ms).
        encoder: the encoder to continue (default: a new one, the stream's start).
        boundary_jitter_words: the most words a boundary moves back.
        first_index: the first packet's ``index``.
    """
    encoder = encoder if encoder is not None else Evt3Encoder()
    carry = b""
    for k in range(count):
        t0_us = start_us + k * period_us
        t1_us = t0_us + period_us
        cd = events(rng, t0_us, t1_us)
        inside = triggers[(triggers["t"] >= t0_us) & (triggers["t"] < t1_us)]
        data = carry + encoder.encode(cd, inside)
        carry = b""
        if boundary_jitter_words and k + 1 < count:
            cut = max(0, len(data) - 2 * int(rng.integers(0, boundary_jitter_words + 1)))
            data, carry = data[:cut], data[cut:]
        yield DriverPacket(first_index + k, t0_us, data, cd)


class BlockStream:
    """An endless EVT 3.0 stream: one block of packets, repeated with its TIME_HIGH words advanced.

    The block must span a whole number of 4096 µs TIME_HIGH steps and start on one, so that
    advancing each TIME_HIGH payload by the block's steps per repetition keeps every TIME_LOW word
    valid and the 24-bit wrap comes out right.

    Args:
        packets: the block's packets, in order; the first must start with a TIME_HIGH word.
        block_us: the block's length in sensor time, a multiple of 4096 µs.
        period_us: sensor time per packet.
        rising_us: the block's rising trigger edges, µs.
        events_per_block: CD events in the block.
    """

    def __init__(
        self,
        packets: Sequence[DriverPacket],
        *,
        block_us: int,
        period_us: int,
        rising_us: npt.NDArray[np.int64] | None = None,
        events_per_block: int | None = None,
    ) -> None:
        if block_us % _TIME_HIGH_BLOCK_US:
            msg = f"block_us={block_us} is not a multiple of {_TIME_HIGH_BLOCK_US} µs"
            raise ValueError(msg)
        self.block_us: Final = int(block_us)
        self.packets = [
            (p.t_start_us, p.t_start_us + period_us, np.frombuffer(p.data, "<u2")) for p in packets
        ]
        self.rising_us = rising_us if rising_us is not None else np.zeros(0, np.int64)
        self.events_per_block = (
            int(sum(p.cd.size for p in packets)) if events_per_block is None else events_per_block
        )
        self.bytes_per_event = sum(len(p.data) for p in packets) / max(self.events_per_block, 1)

    @classmethod
    def moving_scene(
        cls,
        width: int = 1280,
        height: int = 720,
        rate_ev_per_s: float = 10e6,
        seed: int = 0,
        *,
        t0_us: int = 4096 * 1024,
        block_us: int = 16 * 32_768,
        trigger_period_us: int = 32_768,
    ) -> BlockStream:
        """A block of :func:`synthetic_stream` (EVK4-like words, ERC counters, a trigger), 1 ms packets.

        Args:
            width: sensor width.
            height: sensor height.
            rate_ev_per_s: event rate.
            seed: seed of the block's events and of its packet boundaries.
            t0_us: where the block starts on the sensor clock (a multiple of 4096 µs).
            block_us: the block's length (a multiple of 4096 µs and of ``trigger_period_us``).
            trigger_period_us: the trigger's period.
        """
        cd, triggers = synthetic_stream(
            round(rate_ev_per_s * block_us / 1e6),
            width=width,
            height=height,
            rate_ev_per_s=rate_ev_per_s,
            t0_us=t0_us,
            trigger_rate_hz=1e6 / trigger_period_us,
            seed=seed,
        )
        cd = cd[cd["t"] < t0_us + block_us]
        triggers = triggers[triggers["t"] < t0_us + block_us]
        period_us = 1000
        packets = list(
            driver_packets(
                _window_of(cd),
                triggers,
                start_us=t0_us,
                count=-(-block_us // period_us),
                rng=np.random.default_rng(seed),
                period_us=period_us,
                encoder=Evt3Encoder(erc_counters=True),
                boundary_jitter_words=64,
            )
        )
        # The encoder opens its stream with TIME_HIGH words from time 0 on; a repeated block must
        # start at its own time, so the first packet starts at the block's first TIME_HIGH.
        words = np.frombuffer(packets[0].data, "<u2")
        first = int(np.flatnonzero(words == (0x8000 | ((t0_us >> 12) & 0xFFF)))[0])
        packets[0] = dataclasses.replace(packets[0], data=words[first:].tobytes())
        return cls(
            packets,
            block_us=block_us,
            period_us=period_us,
            rising_us=triggers["t"][triggers["value"] == 1].astype(np.int64),
            events_per_block=int(cd.size),
        )

    def packet(self, cycle: int, index: int) -> bytes:
        """Packet ``index`` of repetition ``cycle`` (its TIME_HIGH words advanced ``cycle`` blocks)."""
        shift = (cycle * (self.block_us // _TIME_HIGH_BLOCK_US)) & 0xFFF
        patched = self.packets[index][2].copy()
        high = (patched >> 12) == 0x8
        patched[high] = (patched[high] & 0xF000) | ((patched[high] + shift) & 0x0FFF)
        return patched.tobytes()

    def cycle(self, index: int) -> Iterator[tuple[int, bytes]]:
        """The packets of repetition ``index``: (nominal start µs, bytes), time shifted by index blocks."""
        for number, (start, _, _) in enumerate(self.packets):
            yield start + index * self.block_us, self.packet(index, number)


def _window_of(cd: npt.NDArray[np.void]) -> EventSource:
    """An :data:`EventSource` that hands out the events of a precomputed stream, window by window."""
    times = cd["t"]

    def events(_rng: np.random.Generator, t0_us: int, t1_us: int) -> npt.NDArray[np.void]:
        start, end = np.searchsorted(times, (t0_us, t1_us))
        return cd[start:end]

    return events


@dataclasses.dataclass(frozen=True)
class Evt3Packet:
    """One driver-like packet of an EVT 3.0 stream.

    Attributes:
        data: the packet's bytes (whole words; it may start at any word).
        t_start_us: sensor time where the packet was opened (the previous cut), µs.
        t_end_us: sensor time where it was cut, µs: the packet holds the stream up to a few
            words before the word whose time reached ``t_end_us``.
    """

    data: bytes
    t_start_us: int
    t_end_us: int


class Evt3Packetizer:
    """Cut an EVT 3.0 stream into packets of about ``period_us`` of sensor time, as the driver does.

    The ROS driver publishes the SDK buffers that arrived in ~1 ms of host time, so its packets
    start at arbitrary words: inside a vector group, between a TIME_HIGH and its TIME_LOW, ...
    This cuts where the sensor time reaches each multiple of ``period_us``, moved back by a
    random 0..``max_shift_words`` words (seeded), never making a packet empty. Streams with
    idle stretches give fewer, longer packets (a boundary is only cut where a time word is).
    Mapping the cut times to host stamps (offset, drift, latency) is the caller's business.

    Args:
        period_us: packet length in sensor time (the driver's default is 1000).
        max_shift_words: largest random shift of a cut, in words; 0 cuts exactly before the
            time word that reached the boundary.
        seed: seed of the shifts (None: not reproducible).
    """

    def __init__(self, period_us: int = 1000, *, max_shift_words: int = 64, seed: int | None = 0) -> None:
        if period_us <= 0 or max_shift_words < 0:
            msg = f"period_us={period_us} must be > 0 and max_shift_words={max_shift_words} >= 0"
            raise ValueError(msg)
        self.period_us: Final = int(period_us)
        self.max_shift_words: Final = int(max_shift_words)
        self._rng = np.random.default_rng(seed)
        self._state = _dec.new_state()
        self._words = np.empty(0, dtype=np.uint16)  # from the open packet's first word on
        self._scanned = 0  # words of self._words the time scan has passed
        self._odd_byte = b""
        self._t_open_us: int | None = None

    def push(self, data: Any) -> list[Evt3Packet]:
        """Add the next piece of the stream; return the packets it completed.

        Args:
            data: bytes-like or a uint8/uint16 ndarray, as for :meth:`Evt3Decoder.feed`.
        """
        raw = self._odd_byte + _as_bytes(data).tobytes()
        self._odd_byte = raw[len(raw) - len(raw) % 2 :]
        new = np.frombuffer(raw, dtype="<u2", count=len(raw) // 2)
        self._words = np.concatenate((self._words, new)) if self._words.size else new.copy()
        packets: list[Evt3Packet] = []
        cuts = np.empty(256, dtype=np.int64)
        cut_times = np.empty(256, dtype=np.int64)
        opened = 0  # first word of the open packet, in self._words
        while True:
            self._scanned, n = _dec.time_cuts(
                self._words, self._scanned, self._words.size, self.period_us, cuts, cut_times, self._state
            )
            for k in range(n):
                cut = int(cuts[k])
                if self._t_open_us is None:
                    # The first boundary after the stream's start: open the first packet there.
                    self._t_open_us = int(cut_times[k]) - self.period_us
                shift = int(self._rng.integers(0, self.max_shift_words + 1)) if self.max_shift_words else 0
                cut = max(opened + 1, cut - shift)
                if cut > opened and cut <= self._words.size:
                    packets.append(
                        Evt3Packet(self._words[opened:cut].tobytes(), self._t_open_us, int(cut_times[k]))
                    )
                    opened = cut
                self._t_open_us = int(cut_times[k])
            if self._scanned >= self._words.size:
                break
        self._words = self._words[opened:]
        self._scanned -= opened
        return packets

    def flush(self) -> list[Evt3Packet]:
        """Return what is left as a last packet (none if nothing is left); the stream ends here."""
        if not self._words.size:
            return []
        t_now = int(self._state[_dec.S_T])
        t_open = self._t_open_us if self._t_open_us is not None else t_now
        packet = Evt3Packet(self._words.tobytes(), t_open, t_now)
        self._words = np.empty(0, dtype=np.uint16)
        self._scanned = 0
        self._t_open_us = t_now
        return [packet]


def split_packets(
    data: Any, period_us: int = 1000, *, max_shift_words: int = 64, seed: int | None = 0
) -> list[Evt3Packet]:
    """Cut a whole EVT 3.0 stream into driver-like packets (see :class:`Evt3Packetizer`)."""
    packetizer = Evt3Packetizer(period_us, max_shift_words=max_shift_words, seed=seed)
    return packetizer.push(data) + packetizer.flush()
