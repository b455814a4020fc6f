"""The synchronizer: event packets, RGB frames, odometry and commands in; synchronized frames out.

One streaming core serves both ``enavi-convert`` (a bag's messages in log order) and
``enavi-sync-node`` (messages as they arrive): feed it with the ``add_*`` methods, in any
interleaving, and it returns each :class:`SyncedFrame` as soon as everything it needs is in.
Its decisions depend only on the order of messages within each stream, so a bag converted offline
and the same bag played into the node give identical rows.

Per frame i (anchored on the RGB frame, as in the paper, section 3.C):

1. **Window.** The frame is matched to its trigger edge t_i (:mod:`enavi_sync.core.frame_matcher`:
   dropped frames, dropped or duplicate edges and host-time fallback are repaired and counted);
   its window is (t_{i-1}, t_i] on the sensor clock, t_{i-1} the previous kept frame's end, or
   for the first frame the start of the event stream; in ``fixed_duration`` mode
   (t_i - fixed_window_us, t_i]. No window reaches back more than ``max_window_us``.
2. **Events.** The ON/OFF histogram of exactly the window's events at the output size
   (:mod:`enavi_sync.core.event_windows`), uint16 clipped at 65535 with the clip counted.
3. **RGB.** The frame converted to rgb8 and warped into the event frame at the output size
   (:mod:`enavi_sync.core.rgb`): with the calibrated homography, or scaled (``rgb_calibrated`` false).
4. **Labels.** The window mapped to host time through the clock map
   (:mod:`enavi_sync.core.clock_map`); odometry twists and commands averaged over it
   (:mod:`enavi_sync.core.labels`: the rules for windows without samples are there).

A frame is emitted once its window's events have all been decoded and an odometry sample later
than the window's end has arrived (or the streams ended). Online, :meth:`Synchronizer.expire`
applies the late-odometry policy: a frame whose odometry has not caught up ``timeout`` after its
window's end is emitted with the samples it has (``late_odometry_frames``); odometry that
arrives after its window was emitted is counted (``odometry_samples_late``) and used by no window.
"""

from __future__ import annotations

import collections
import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from enavi_sync.codec.pixel_map import sensor_size_problem
from enavi_sync.core.clock_map import ClockMap
from enavi_sync.core.event_windows import EventWindow, EventWindower
from enavi_sync.core.frame_matcher import FrameDecision, FrameMatcher
from enavi_sync.core.labels import EMPTY_HOLD, EMPTY_INTERPOLATE, WindowAverager
from enavi_sync.core.rgb import RgbWarper, image_to_rgb, uncalibrated_homography
from enavi_sync.core.sync_params import SyncParams
from enavi_sync.errors import SyncError
from enavi_sync.formats.episode_file import FLAG_EMPTY_WINDOW, FLAG_HOST_TIME_WINDOW

__all__ = [
    "SYNC_FIXED_WINDOW",
    "SYNC_HOST_TIME",
    "SYNC_TRIGGER",
    "EventPacketIn",
    "ImageData",
    "SyncedFrame",
    "Synchronizer",
]

SYNC_TRIGGER = "trigger"
SYNC_HOST_TIME = "host_time"
SYNC_FIXED_WINDOW = "fixed_window"

CLOCK_SAMPLE_PACKETS = 8
"""At most this many event packets pass from one (sensor time, stamp) pair of the clock map to the next."""
CLOCK_SAMPLE_NS = 8_000_000
"""A packet stamped at least this long after the last pair's packet gives the next pair earlier.

Frames are decided only as far as the last pair, so the pairs' spacing in time is latency online.
At 1 ms packets the count rules (a pair every eighth packet, 8 ms); metavision_driver's ~4 ms EVK4
packets get a pair every second packet instead of every 32 ms, which delayed frames by 10 ms at the
median and up to 32 ms (synthetic 4 ms stream; 0 and 5 ms with this rule)."""

_TIME_BACK_LIMIT_US = 1_000_000
_MAX_SEQ_GAP = 1_000_000  # as enavi-recorder's health: larger seq steps are jumps, not lost packets
_COUNT_KEYS = (
    "event_packets",
    "event_packets_missing",
    "event_packet_seq_backwards",
    "event_packet_seq_jumps",
    "packet_stamps_backwards",
    "corrupt_packets",
    "frames_out",
    "empty_windows",
    "events_in_windows",
    "clipped_bins",
    "action_mean",
    "action_interpolated",
    "action_none",
    "cmd_mean",
    "cmd_held",
    "cmd_none",
    "late_odometry_frames",
    "odometry_samples_late",
)
_SEGMENT_MAX_US = 50_000
_MAX_PENDING_FRAMES = 300


@dataclasses.dataclass(frozen=True)
class EventPacketIn:
    """The fields of an ``event_camera_msgs/EventPacket`` the synchronizer needs."""

    data: Any
    t_host_ns: int
    seq: int | None = None
    encoding: str = "evt3"
    size: tuple[int, int] | None = None


@dataclasses.dataclass(frozen=True)
class ImageData:
    """The fields of a ``sensor_msgs/Image`` the synchronizer needs."""

    data: bytes | bytearray | memoryview | npt.NDArray[np.uint8]
    width: int
    height: int
    encoding: str
    step: int = 0
    is_bigendian: bool = False


@dataclasses.dataclass(frozen=True)
class SyncedFrame:
    """One synchronized frame: the row of an episode file, or one ``SyncedObservation``.

    Attributes:
        frame_index: index of the frame among the image messages fed.
        t_host_ns: the RGB frame's host stamp.
        window_us: (start, end] on the sensor clock.
        window_host_ns: the same window on the host clock (the labels' window).
        rgb: (H, W, 3) uint8, in the event frame at the output size.
        events: (H, W, 2) uint16 ON/OFF counts.
        event_count: CD events in the window (before clipping).
        clipped_bins: bins that hit 65535.
        action: odometry [v m/s, omega rad/s], float32, NaN when unknown.
        action_known: whether ``action`` holds a label.
        cmd: commands averaged the same way, NaN when none.
        cmd_known: whether ``cmd`` holds a label.
        flags: ``FLAG_*`` bits of :mod:`enavi_sync.formats.episode_file`.
        sync_mode: ``"trigger"``, ``"host_time"`` or ``"fixed_window"`` for this frame.
    """

    frame_index: int
    t_host_ns: int
    window_us: tuple[int, int]
    window_host_ns: tuple[int, int]
    rgb: npt.NDArray[np.uint8]
    events: npt.NDArray[np.uint16]
    event_count: int
    clipped_bins: int
    action: npt.NDArray[np.float32]
    action_known: bool
    cmd: npt.NDArray[np.float32]
    cmd_known: bool
    flags: int
    sync_mode: str


@dataclasses.dataclass
class _Pending:
    decision: FrameDecision
    rgb: npt.NDArray[np.uint8]
    start_us: int
    start_host_ns: int
    window: EventWindow | None = None


class Synchronizer:
    """Streaming synchronization of one episode or live session (module docstring: the rules).

    Args:
        params: the sync parameters.
        homography: calibrated RGB -> event pixel homography (3x3), or None for the uncalibrated
            scaling.
        calibrated_rgb_size: the RGB size the homography holds for (checked against the frames).
        event_size: (width, height) of the event sensor; None: taken from the first packet
            whose header gives a size EVT 3.0 can address (1..2048 each). While the size is not
            known, a packet that gives another (e.g. 4294967295x4294967295) is corrupt and
            dropped (``corrupt_packets``); once it is known, the packets' own sizes are not read.

    Raises:
        SyncError: ``event_size`` outside 1..2048.
    """

    def __init__(
        self,
        params: SyncParams,
        *,
        homography: npt.ArrayLike | None = None,
        calibrated_rgb_size: tuple[int, int] | None = None,
        event_size: tuple[int, int] | None = None,
    ) -> None:
        self.params = params
        self._homography = None if homography is None else np.asarray(homography, dtype=np.float64)
        self._calibrated_rgb_size = calibrated_rgb_size
        if event_size is not None:
            problem = sensor_size_problem(event_size)
            if problem:
                raise SyncError(f"the event {problem}")
            event_size = (int(event_size[0]), int(event_size[1]))
        self.event_size = event_size
        self._windower: EventWindower | None = None
        self._clock = ClockMap(bucket_us=params.clock_bucket_us, window_buckets=params.clock_window_buckets)
        self._matcher = FrameMatcher(
            min_trigger_interval_us=params.min_trigger_interval_us,
            frame_latency_min_us=params.frame_latency_min_us,
            frame_latency_us=params.frame_latency_us,
            match_tolerance_us=params.match_tolerance_us,
            max_interpolated_periods=params.max_interpolated_periods,
            trigger_wait_s=params.trigger_wait_s,
        )
        self._odom = WindowAverager(
            empty_rule=EMPTY_INTERPOLATE, max_gap_ns=round(params.odom_max_gap_s * 1e9)
        )
        self._cmd = WindowAverager(empty_rule=EMPTY_HOLD, hold_ns=round(params.command_hold_s * 1e9))
        self._edge_value = 1 if params.trigger_edge == "rising" else 0
        self._warper: RgbWarper | None = None
        self._images: dict[int, npt.NDArray[np.uint8]] = {}
        self._queue: collections.deque[_Pending] = collections.deque()
        self._last_end: tuple[int, int] | None = None  # (sensor µs, host ns) of the last window end
        self._emitted_end_host_ns: int | None = None
        self._last_seq: int | None = None
        self._last_packet_stamp_ns: int | None = None
        self._packets_since_sample = 0
        self._sample_stamp_ns: int | None = None  # stamp of the last clock pair's packet
        self._unmapped_edges: list[int] = []
        self._clock_progress_us: int | None = None
        self._latest_pair_us: int | None = None
        self._frames_fed = 0
        self.warnings: list[str] = []
        """Loud, one-line notes for the user (e.g. host-time windows); each said once."""
        self.counts: collections.Counter[str] = collections.Counter(dict.fromkeys(_COUNT_KEYS, 0))
        """Event-stream, label and output counts (:meth:`repairs` has everything)."""

    # -- properties ---------------------------------------------------------------------------

    @property
    def homography(self) -> npt.NDArray[np.float64] | None:
        """RGB pixels -> output pixels in use (known after the first frame)."""
        return None if self._warper is None else self._warper.to_output

    @property
    def rgb_calibrated(self) -> bool:
        """Whether RGB frames are warped with a calibrated homography."""
        return self._homography is not None

    @property
    def sync_mode(self) -> str:
        """The episode's sync mode: ``trigger``, ``fixed_window`` or ``host_time`` (no edges at all)."""
        if not self._matcher.seen_edges:
            return SYNC_HOST_TIME
        return SYNC_FIXED_WINDOW if self.params.window_mode == "fixed_duration" else SYNC_TRIGGER

    @property
    def clock(self) -> ClockMap:
        """The sensor -> host clock map."""
        return self._clock

    @property
    def windower(self) -> EventWindower | None:
        """The event windower (None before the first packet)."""
        return self._windower

    @property
    def pending_frames(self) -> int:
        """Frames received and not yet emitted."""
        return len(self._images) + len(self._queue)

    def _warn(self, message: str) -> None:
        if message not in self.warnings:
            self.warnings.append(message)

    # -- inputs -------------------------------------------------------------------------------

    def add_events(
        self,
        data: Any,
        t_host_ns: int,
        *,
        seq: int | None = None,
        encoding: str = "evt3",
        size: tuple[int, int] | None = None,
    ) -> list[SyncedFrame]:
        """Feed one EventPacket: its ``events`` bytes, ``header.stamp`` (ns), ``seq``, ``encoding``.

        Args:
            data: the packet's event bytes.
            t_host_ns: ``header.stamp`` in ns.
            seq: the packet's ``seq`` (gaps are counted).
            encoding: must be ``evt3``.
            size: the packet's (width, height), used when the sensor size is not known yet.

        Raises:
            SyncError: a packet the policy does not allow (``corrupt_packets: fail``) or sensor time
                that went back by more than a second.
        """
        return self.add_event_packets([EventPacketIn(data, t_host_ns, seq, encoding, size)])

    def add_event_packets(self, packets: Sequence[EventPacketIn]) -> list[SyncedFrame]:
        """Feed consecutive EventPackets at once (offline: fewer calls, the same result).

        Every ``CLOCK_SAMPLE_PACKETS``-th packet of the stream, or the first stamped
        ``CLOCK_SAMPLE_NS`` after the last such packet if that comes first, gives the clock map a
        pair (the sensor time the stream had reached when the packet began, and its stamp); the
        packets between two such packets are decoded together. Edges are mapped to host time with the
        fit of the first pair after them (interpolating, not extrapolating), and frames are
        decided only as far as the last pair. So the result does not depend on how packets are
        grouped into calls.
        """
        chunk: list[Any] = []
        for packet in packets:
            self.counts["event_packets"] += 1
            if packet.encoding != "evt3":
                shown = packet.encoding if len(packet.encoding) <= 40 else packet.encoding[:40] + "..."
                self.corrupt_packet(f"encoding {shown!r}, not evt3", packet.seq)
                continue
            size_bytes = getattr(packet.data, "nbytes", None)
            size_bytes = len(packet.data) if size_bytes is None else size_bytes
            if size_bytes % 2:  # decoded, its odd byte would shift every later packet by one byte
                self.corrupt_packet(f"{size_bytes} event bytes, not whole 16-bit EVT3 words", packet.seq)
                continue
            if self._windower is None and self.event_size is None and packet.size is not None:
                problem = sensor_size_problem(packet.size)
                if problem:  # the size is needed now, and this packet's header cannot give it
                    self.corrupt_packet(f"its header gives a {problem}", packet.seq)
                    continue
            self._count_seq(packet.seq)
            if self._windower is None:
                self._make_windower(packet.size)
            t_host_ns = int(packet.t_host_ns)
            if self._last_packet_stamp_ns is not None and t_host_ns < self._last_packet_stamp_ns:
                self.counts["packet_stamps_backwards"] += 1
            self._last_packet_stamp_ns = t_host_ns
            if self._clock_sample(t_host_ns):
                self._decode(chunk, packet.seq)
                chunk = []
                assert self._windower is not None
                if self._windower.time_us is None:
                    # No time yet: this packet is decoded first and pairs with the time it reaches.
                    self._decode([packet.data], packet.seq)
                    if self._windower.time_us is not None:
                        self._add_clock_pair(self._windower.time_us, t_host_ns, packet.seq)
                    else:
                        self._sample_stamp_ns = None  # sample again at the next packet
                    continue
                self._add_clock_pair(self._windower.time_us, t_host_ns, packet.seq)
            chunk.append(packet.data)
        self._decode(chunk, packets[-1].seq if packets else None)
        return self._advance()

    def _clock_sample(self, t_host_ns: int) -> bool:
        """Whether the packet stamped ``t_host_ns`` gives the clock map its next pair."""
        if self._sample_stamp_ns is not None:
            self._packets_since_sample += 1
            if (
                self._packets_since_sample < CLOCK_SAMPLE_PACKETS
                and t_host_ns - self._sample_stamp_ns < CLOCK_SAMPLE_NS
            ):
                return False
        self._packets_since_sample = 0
        self._sample_stamp_ns = t_host_ns
        return True

    def _count_seq(self, seq: int | None) -> None:
        if seq is None:
            return
        if self._last_seq is not None:
            gap = int(seq) - self._last_seq - 1
            if gap > _MAX_SEQ_GAP:  # more than an hour of packets: a corrupt seq, not lost packets
                self.counts["event_packet_seq_jumps"] += 1
            elif gap > 0:
                self.counts["event_packets_missing"] += gap
            elif gap < 0:
                self.counts["event_packet_seq_backwards"] += 1
        self._last_seq = int(seq)

    def _make_windower(self, size: tuple[int, int] | None) -> None:
        if self.event_size is None:
            if size is None:
                msg = "the event sensor size is unknown (no sidecar, and the packets give none)"
                raise SyncError(msg)
            self.event_size = (int(size[0]), int(size[1]))
        self._windower = EventWindower(
            event_size=self.event_size,
            output_size=self.params.output_size,
            edge=self.params.trigger_edge,
            segment_max_us=_SEGMENT_MAX_US,
            history_us=self.params.max_window_us + round(self.params.trigger_wait_s * 1e6) + 1_000_000,
        )

    def _add_clock_pair(self, t_sensor_us: int, t_host_ns: int, seq: int | None = None) -> None:
        # Checked here, where every path has decoded exactly the same packets.
        latest = self._latest_pair_us
        if latest is not None and t_sensor_us < latest - _TIME_BACK_LIMIT_US:
            msg = (
                f"sensor time went back by {(latest - t_sensor_us) / 1e6:.3f} s before event "
                f"packet seq {seq} "
                "(camera restarted or stream corrupt); the windows after it would be wrong"
            )
            raise SyncError(msg)
        self._latest_pair_us = t_sensor_us if latest is None else max(latest, t_sensor_us)
        self._clock.add(t_sensor_us, t_host_ns)
        self._clock_progress_us = t_sensor_us
        self._matcher.note_fit(self._clock.to_host_ns(t_sensor_us), self._clock.fit)
        self._map_edges()

    def _decode(self, chunk: Sequence[Any], seq: int | None) -> None:
        """Decode packets' bytes; collect their edges (mapped when the clock is ready)."""
        windower = self._windower
        if not chunk or windower is None:
            return
        data = chunk[0] if len(chunk) == 1 else b"".join(chunk)
        edges = windower.feed(data)
        chosen = (edges["value"] == self._edge_value) & (edges["id"] == self.params.trigger_channel)
        self._unmapped_edges.extend(int(t) for t in edges["t"][chosen])

    def _map_edges(self) -> None:
        fit = self._clock.fit
        for t_us in self._unmapped_edges:
            self._matcher.add_edge(t_us, self._clock.to_host_ns(t_us), fit)
        self._unmapped_edges.clear()

    def corrupt_packet(self, reason: str, seq: int | None = None) -> None:
        """Account for an event packet that cannot be used (undecodable message, wrong encoding).

        Raises:
            SyncError: with ``corrupt_packets: fail``.
        """
        self.counts["corrupt_packets"] += 1
        if self.params.corrupt_packets == "fail":
            where = f"event packet seq {seq}" if seq is not None else "an event packet"
            msg = f"{where} is corrupt: {reason} (corrupt_packets: fail)"
            raise SyncError(msg)

    def add_image(self, t_host_ns: int, image: ImageData | npt.NDArray[np.uint8]) -> list[SyncedFrame]:
        """Feed one RGB frame (its ``header.stamp`` in ns and pixels); it gets the next frame index."""
        index = self._frames_fed
        self._frames_fed += 1
        if not self._matcher.add_frame(index, t_host_ns):
            return []
        if isinstance(image, ImageData):
            rgb = image_to_rgb(
                image.data,
                width=image.width,
                height=image.height,
                encoding=image.encoding,
                step=image.step,
                is_bigendian=image.is_bigendian,
            )
        else:
            rgb = np.asarray(image, dtype=np.uint8)
        self._images[index] = self._warp(rgb)
        if len(self._images) > _MAX_PENDING_FRAMES:
            msg = f"{len(self._images)} RGB frames wait for events that do not come (no event stream?)"
            raise SyncError(msg)
        return self._advance()

    def _warp(self, rgb: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
        if self._warper is None:
            if self.event_size is None:
                msg = "an RGB frame came before any event packet: the event sensor size is not known yet"
                raise SyncError(msg)
            rgb_size = (rgb.shape[1], rgb.shape[0])
            if self._homography is None:
                homography = uncalibrated_homography(rgb_size, self.event_size)
                self._warn(
                    "no RGB->event calibration: RGB frames are only scaled onto the event frame "
                    "(rgb_calibrated false)"
                )
            else:
                if self._calibrated_rgb_size is not None and rgb_size != self._calibrated_rgb_size:
                    calibrated = f"{self._calibrated_rgb_size[0]}x{self._calibrated_rgb_size[1]}"
                    msg = f"RGB frames are {rgb_size[0]}x{rgb_size[1]}, the calibration is for {calibrated}"
                    raise SyncError(msg)
                homography = self._homography
            self._warper = RgbWarper(
                homography, rgb_size=rgb_size, event_size=self.event_size, output_size=self.params.output_size
            )
        return self._warper(rgb)

    def add_odometry(self, t_host_ns: int, linear_mps: float, angular_rps: float) -> list[SyncedFrame]:
        """Feed one odometry twist (``header.stamp`` in ns, ``twist.linear.x``, ``twist.angular.z``)."""
        if self._emitted_end_host_ns is not None and t_host_ns <= self._emitted_end_host_ns:
            self.counts["odometry_samples_late"] += 1
        self._odom.add(t_host_ns, linear_mps, angular_rps)
        return self._advance()

    def add_command(self, t_host_ns: int, linear_mps: float, angular_rps: float) -> list[SyncedFrame]:
        """Feed one velocity command, stamped at receipt (ns)."""
        self._cmd.add(t_host_ns, linear_mps, angular_rps)
        return self._advance()

    def finish(self) -> list[SyncedFrame]:
        """The streams have ended: decide and emit every frame left."""
        frames = self._advance(final=True)
        self._images.clear()  # frames the matcher dropped as duplicates
        return frames

    def expire(self, now_host_ns: int, odom_timeout_ns: int) -> list[SyncedFrame]:
        """Online: emit frames whose odometry is ``odom_timeout_ns`` late by ``now_host_ns``."""
        return self._emit(late_before_ns=now_host_ns - odom_timeout_ns)

    # -- pipeline -----------------------------------------------------------------------------

    def _advance(self, *, final: bool = False) -> list[SyncedFrame]:
        windower = self._windower
        if windower is None or windower.time_us is None or not self._clock.ready:
            return []
        if final:
            self._map_edges()
            self._clock_progress_us = windower.time_us
        # Decisions go as far as the last clock pair: every edge before it has been mapped.
        assert self._clock_progress_us is not None
        progress_ns = self._clock.to_host_ns(self._clock_progress_us)
        for decision in self._matcher.decide(progress_ns, final=final, fit=self._clock.fit):
            self._queue_decision(decision, windower)
        if self._matcher.counts.host_time_windows and not self._matcher.seen_edges:
            self._warn(
                "no trigger edges in the event stream: event windows come from RGB host stamps "
                "through the clock map (sync_mode host_time)"
            )
        return self._emit(final=final)

    def _queue_decision(self, decision: FrameDecision, windower: EventWindower) -> None:
        for key in [key for key in self._images if key < decision.key]:
            del self._images[key]  # dropped by the matcher (a duplicate)
        rgb = self._images.pop(decision.key)
        end_us, end_ns = decision.end_sensor_us, decision.end_host_ns
        if self._last_end is None:
            assert windower.start_us is not None
            start_us = windower.start_us - 1
        else:
            start_us = self._last_end[0]
        if self.params.window_mode == "fixed_duration":
            start_us = max(start_us, end_us - self.params.fixed_window_us)
        start_us = max(start_us, end_us - self.params.max_window_us)
        if self._last_end is not None and start_us == self._last_end[0]:
            start_ns = self._last_end[1]
        else:
            start_ns = end_ns - (end_us - start_us) * 1000
        self._last_end = (end_us, end_ns)
        self._queue.append(_Pending(decision, rgb, start_us, start_ns))

    def _emit(self, *, final: bool = False, late_before_ns: int | None = None) -> list[SyncedFrame]:
        windower = self._windower
        out: list[SyncedFrame] = []
        while self._queue and windower is not None:
            pending = self._queue[0]
            end_us = pending.decision.end_sensor_us
            if pending.window is None:
                if not (windower.ready(end_us) or final):
                    break
                pending.window = windower.take(pending.start_us, end_us, final=final)
            end_ns = pending.decision.end_host_ns
            if not (final or self._odom.covers(end_ns)):
                if late_before_ns is None or end_ns > late_before_ns:
                    break
                self.counts["late_odometry_frames"] += 1
            self._queue.popleft()
            out.append(self._frame(pending, pending.window))
        return out

    def _frame(self, pending: _Pending, window: EventWindow) -> SyncedFrame:
        decision = pending.decision
        start_ns, end_ns = pending.start_host_ns, decision.end_host_ns
        action = self._odom.average(start_ns, end_ns)
        command = self._cmd.average(start_ns, end_ns)
        self._odom.prune(end_ns)
        self._cmd.prune(end_ns)
        self._emitted_end_host_ns = end_ns
        flags = decision.flags
        if window.event_count == 0:
            flags |= FLAG_EMPTY_WINDOW
        counts = self.counts
        counts["frames_out"] += 1
        counts["empty_windows"] += window.event_count == 0
        counts["events_in_windows"] += window.event_count
        counts["clipped_bins"] += window.clipped_bins
        counts[f"action_{action.rule}"] += 1
        counts[f"cmd_{command.rule}"] += 1
        if flags & FLAG_HOST_TIME_WINDOW:
            mode = SYNC_HOST_TIME
        elif self.params.window_mode == "fixed_duration":
            mode = SYNC_FIXED_WINDOW
        else:
            mode = SYNC_TRIGGER
        return SyncedFrame(
            frame_index=int(decision.key),
            t_host_ns=decision.t_host_ns,
            window_us=(window.start_us, window.end_us),
            window_host_ns=(start_ns, end_ns),
            rgb=pending.rgb,
            events=window.histogram,
            event_count=window.event_count,
            clipped_bins=window.clipped_bins,
            action=action.value,
            action_known=action.known,
            cmd=command.value,
            cmd_known=command.known,
            flags=flags,
            sync_mode=mode,
        )

    # -- reporting ----------------------------------------------------------------------------

    def repairs(self) -> dict[str, Any]:
        """Everything counted: matcher repairs, stream oddities, label rules used, the clock fit."""
        report: dict[str, Any] = dict(sorted(self._matcher.counts.as_dict().items()))
        report.update(sorted(self.counts.items()))
        windower = self._windower
        if windower is not None:
            stats = windower.decoder.stats
            report["events_between_windows"] = windower.events_between_windows
            report["events_discarded"] = windower.events_discarded
            report["events_after_last_frame"] = windower.events_after_last_window()
            report["cd_events"] = stats.cd_events
            report["out_of_bounds_events"] = stats.out_of_bounds
            report["time_backwards_words"] = stats.time_backwards
            report["unknown_words"] = stats.unknown_words
        report["odometry_samples"] = self._odom.received
        report["odometry_out_of_order"] = self._odom.out_of_order
        report["odometry_not_finite"] = self._odom.not_finite
        report["command_samples"] = self._cmd.received
        report["command_out_of_order"] = self._cmd.out_of_order
        report["command_not_finite"] = self._cmd.not_finite
        report["clock_resets"] = self._clock.resets
        if self._clock.ready:
            fit = self._clock.fit
            report["clock_drift_ppm"] = round(fit.drift_ppm, 3)
            report["clock_residual_us"] = round(fit.residual_us, 3)
        latency = self._matcher.latency_ns
        if latency is not None:
            report["frame_latency_median_us"] = round(latency / 1000)
        report["sync_mode"] = self.sync_mode
        return report

    def repaired_fraction(self) -> float:
        """Fraction of the frames fed that needed a repair or were dropped (0 with none fed)."""
        counts = self._matcher.counts
        repaired = (
            counts.dropped_frames
            + counts.duplicate_frames
            + counts.frames_out_of_order
            + counts.interpolated_triggers
            + (counts.host_time_windows if self._matcher.seen_edges else 0)
        )
        return repaired / max(1, self._frames_fed)
