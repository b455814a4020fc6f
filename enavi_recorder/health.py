"""Stream health: what the recorder watches, and the warnings it gives the operator.

Pure bookkeeping, no ROS: the node feeds it arrivals (monotonic seconds), EventPacket seqs,
trigger edges and RGB frame stamps (host ns), and once per status period asks for a
:class:`HealthReport` (rates over the period, counters since the episode started, and one line
per current problem).

What is checked and why:

- **Trigger edges.** The camera trigger's edges live inside the EVT3 stream. The EVK4 (IMX636,
  a 4th-generation sensor) has no trigger out: the 30 Hz pulse comes from an external generator
  wired to the EVK4's trigger in and the Blackfly's GPIO line. No edges while events flow means
  the driver is not listening to its trigger input (``trigger_in_mode`` not ``external``), or
  the generator or its cable is off; a rate off the expected 30 Hz means a wrong trigger source.
- **RGB frames per rising edge.** Every rising edge starts one exposure, so every edge should be
  followed by one frame. :class:`FrameTriggerMatcher` pairs them by host time (a frame is stamped
  about ``frame_latency_s`` after its edge's packet); an edge left without a frame
  is a dropped frame, a frame without an edge an untriggered (free-running) camera.
- **EventPacket seq.** The driver numbers packets; a jump is packets lost before the recorder.
  A jump of more than ``MAX_SEQ_GAP`` packets is not counted as lost packets (a corrupt seq, or
  another publisher on the topic): it is a seq jump, like a seq that goes back (the driver
  restarted). Every counter saturates at 2**64 - 1, the status message's uint64.
- **Per-topic rates and silence.** Streams that never pause on purpose (events, image,
  camera_info, odom) are reported when they go quiet or never start.
- **The recorder itself.** Writer-queue drops, disk space, a broken episode.
"""

from __future__ import annotations

import collections
import dataclasses
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from collections.abc import Iterable, Mapping

    from enavi_recorder.config import RecorderConfig, TopicSpec
    from enavi_recorder.triggers import TriggerEdge

__all__ = [
    "MAX_SEQ_GAP",
    "UINT64_MAX",
    "FrameTriggerMatcher",
    "HealthReport",
    "StreamHealth",
    "TopicReport",
    "WarningThrottle",
    "saturating_add",
]

UINT64_MAX = 2**64 - 1
"""The largest count a status message field (uint64) holds; counters stop there."""
MAX_SEQ_GAP = 1_000_000
"""Largest EventPacket seq jump counted as lost packets (over an hour of the EVK4's ~4 ms packets)."""


def saturating_add(count: int, increment: int) -> int:
    """``count + increment``, at most :data:`UINT64_MAX`."""
    return min(UINT64_MAX, count + increment)


class FrameTriggerMatcher:
    """Pair RGB frames with rising trigger edges by host time, counting the unpaired ones.

    An edge's host time is the stamp of the EventPacket that carried it; a frame's is its
    ``header.stamp``, a delay ``L`` later (exposure, readout, transfer; it may exceed one
    trigger period ``T``). A frame stamped ``t_f`` pairs with the unpaired edge closest to
    ``t_f - L`` within half a period of it. ``L`` starts at the configured nominal delay and
    follows the median of the last 16 pairs, so it tracks the real delay as long as the nominal
    one is within ``T/2`` of it (beyond that the pairing is off by whole periods, and only the
    first and last items of a stream are miscounted). A frame is judged once the event stream
    has passed its window (every edge it could take is in); an edge once judged frames (or the
    stamp clock, when frames stop) have passed the window of every frame that could take it.
    Unpaired edges are frames that never came (``triggers_without_frame``); unpaired frames
    were not triggered (``frames_without_trigger``).

    Args:
        latency_ns: nominal delay from an edge's packet stamp to its frame's stamp.
        period_ns: the trigger period.
    """

    def __init__(self, *, latency_ns: int, period_ns: int) -> None:
        self._nominal_latency_ns = latency_ns
        self._half_window_ns = period_ns // 2
        self._edges: list[int] = []
        self._frames: collections.deque[int] = collections.deque()
        self._delays_ns: collections.deque[int] = collections.deque(maxlen=16)
        self._latency_ns = latency_ns
        self._edge_clock_ns = -(2**62)  # newest EventPacket stamp
        self._judged_frame_ns = -(2**62)  # newest judged frame stamp
        self.matched = 0
        self.frames_without_trigger = 0
        self.triggers_without_frame = 0

    @property
    def latency_ns(self) -> int:
        """The current edge-to-frame delay: the median of recent pairs, or the nominal one."""
        return self._latency_ns

    def reset_counts(self) -> None:
        """Zero the counters (pending items stay and are judged later)."""
        self.matched = self.frames_without_trigger = self.triggers_without_frame = 0

    def add_packet(self, t_host_ns: int) -> None:
        """An EventPacket stamped ``t_host_ns`` arrived (add its edges first)."""
        self._edge_clock_ns = max(self._edge_clock_ns, t_host_ns)
        self._judge()

    def add_edge(self, t_host_ns: int) -> None:
        """A rising edge whose packet was stamped ``t_host_ns``."""
        self._edges.append(t_host_ns)

    def add_frame(self, t_host_ns: int) -> None:
        """An RGB frame stamped ``t_host_ns``."""
        self._frames.append(t_host_ns)
        self._judge()

    def expire(self, now_host_ns: int) -> None:
        """Judge what a stream that stopped leaves pending, given the stamp clock ``now_host_ns``.

        ``now_host_ns`` is the newest stamp seen on either stream (the data's own clock, so a
        replay at any speed is judged like the live streams).
        """
        while self._frames and self._frames[0] + self._half_window_ns <= now_host_ns:
            self._judge_frame(self._frames.popleft())
        self._judged_frame_ns = max(self._judged_frame_ns, now_host_ns - self._half_window_ns)
        self._drop_old_edges()

    def _judge(self) -> None:
        while (
            self._frames and self._frames[0] - self._latency_ns + self._half_window_ns <= self._edge_clock_ns
        ):
            self._judge_frame(self._frames.popleft())
        self._drop_old_edges()

    def _judge_frame(self, frame_ns: int) -> None:
        self._judged_frame_ns = max(self._judged_frame_ns, frame_ns)
        target_ns = frame_ns - self.latency_ns
        best, best_distance = -1, self._half_window_ns
        for index, edge_ns in enumerate(self._edges):
            distance = abs(edge_ns - target_ns)
            if distance < best_distance:
                best, best_distance = index, distance
        if best < 0:
            self.frames_without_trigger += 1
            return
        edge_ns = self._edges.pop(best)
        self._delays_ns.append(frame_ns - edge_ns)
        self._latency_ns = sorted(self._delays_ns)[len(self._delays_ns) // 2]  # the (upper) median
        self.matched += 1

    def _drop_old_edges(self) -> None:
        # No frame judged later can take an edge more than half a window before its target.
        horizon = self._judged_frame_ns - self.latency_ns - self._half_window_ns
        kept = [edge for edge in self._edges if edge > horizon]
        self.triggers_without_frame += len(self._edges) - len(kept)
        self._edges = kept


class WarningThrottle:
    """Let each kind of warning through at most once per ``interval_s``.

    Args:
        interval_s: minimum time between two logs of the same kind.
    """

    def __init__(self, interval_s: float) -> None:
        self.interval_s = interval_s
        self._last_s: dict[str, float] = {}

    def due(self, kind: str, now_s: float) -> bool:
        """True (and remember it) when ``kind`` was not let through in the last interval."""
        last = self._last_s.get(kind)
        if last is not None and now_s - last < self.interval_s:
            return False
        self._last_s[kind] = now_s
        return True


@dataclasses.dataclass(frozen=True)
class TopicReport:
    """One topic's line of the status (``enavi_msgs/TopicStatus``).

    Attributes:
        key: role or extra-topic key.
        name: topic name.
        type: type on the graph (or the expected one before a publisher was seen).
        message_count: messages written in the current episode.
        bytes_recorded: serialized bytes written in the current episode.
        rate_hz: messages received per second over the last period.
        seconds_since_last: time since the last message; -1 before the first.
        healthy: False when quiet, never started (watched topics), or of the wrong type.
    """

    key: str
    name: str
    type: str
    message_count: int
    bytes_recorded: int
    rate_hz: float
    seconds_since_last: float
    healthy: bool


@dataclasses.dataclass(frozen=True)
class HealthReport:
    """The recorder's health for one status period.

    Attributes:
        topics: one report per configured topic.
        trigger_rate_hz: rising edges per second over the period.
        trigger_edges_rising: rising edges since the episode (or the count) started.
        trigger_edges_falling: falling edges likewise.
        frames_without_trigger: RGB frames no rising edge was found for.
        triggers_without_frame: rising edges no RGB frame came for.
        event_packet_seq_gaps: EventPackets missing according to their seq.
        corrupt_event_packets: EventPackets that could not be used.
        write_rate_bytes_per_s: bytes received for recording per second over the period.
        warnings: ``(kind, text)`` for each current problem.
    """

    topics: list[TopicReport]
    trigger_rate_hz: float
    trigger_edges_rising: int
    trigger_edges_falling: int
    frames_without_trigger: int
    triggers_without_frame: int
    event_packet_seq_gaps: int
    corrupt_event_packets: int
    write_rate_bytes_per_s: float
    warnings: list[tuple[str, str]]

    @property
    def healthy(self) -> bool:
        """True when there is no warning."""
        return not self.warnings


@dataclasses.dataclass
class _Topic:
    spec: TopicSpec
    graph_type: str = ""
    problem: str = ""
    received: int = 0
    received_bytes: int = 0
    received_at_report: int = 0
    last_arrival_s: float | None = None
    first_arrival_s: float | None = None


class StreamHealth:
    """Everything the recorder counts about its input streams.

    Args:
        config: the recorder's configuration (expected rates, timeouts).
        now_s: monotonic time the monitoring starts at (for "never started" warnings).
    """

    def __init__(self, config: RecorderConfig, now_s: float) -> None:
        self._config = config
        self._topics = {spec.key: _Topic(spec) for spec in config.topic_specs()}
        self._started_s = now_s
        self._last_report_s = now_s
        self._bytes_at_report = 0
        self._matcher = FrameTriggerMatcher(
            latency_ns=int(config.frame_latency_s * 1e9),
            period_ns=int(1e9 / config.expected_trigger_rate_hz),
        )
        self._last_seq: int | None = None
        self.seq_gaps = 0
        self.seq_restarts = 0
        self.seq_jumps = 0
        self.last_seq_jump = (0, 0)
        self.corrupt_packets = 0
        self.last_corrupt_reason = ""
        self.rising = 0
        self.falling = 0
        self._rising_at_report = 0
        self._last_rising_s: float | None = None
        self._period_first_rising_us: int | None = None
        self._period_last_rising_us: int | None = None
        self._newest_stamp_ns = 0
        self._first_rising_s: float | None = None
        self._counts_at_report = (0, 0, 0, 0, 0, 0, 0)  # for "in the last period" warnings

    # -- inputs -----------------------------------------------------------------------------

    def reset_counts(self, now_s: float) -> None:
        """Start the per-episode counters from zero (rates and stream state carry on)."""
        self.seq_gaps = self.seq_restarts = self.seq_jumps = self.corrupt_packets = 0
        self.rising = self.falling = self._rising_at_report = 0
        self._matcher.reset_counts()
        self._counts_at_report = (0, 0, 0, 0, 0, 0, 0)
        self._last_report_s = min(self._last_report_s, now_s)

    def set_graph_type(self, key: str, type_name: str, problem: str = "") -> None:
        """Record the type found on the graph and any problem that stops the topic's recording."""
        topic = self._topics[key]
        topic.graph_type = type_name
        topic.problem = problem

    def on_message(self, key: str, size_bytes: int, now_s: float) -> None:
        """A message of ``size_bytes`` arrived on topic ``key`` at monotonic ``now_s``."""
        topic = self._topics[key]
        topic.received += 1
        topic.received_bytes += size_bytes
        topic.last_arrival_s = now_s
        if topic.first_arrival_s is None:
            topic.first_arrival_s = now_s

    def on_event_packet(self, seq: int) -> int:
        """Check an EventPacket's seq; return how many packets are missing before it.

        A step forward by more than :data:`MAX_SEQ_GAP` + 1 counts as a seq jump, a step back (or
        a repeated seq) as a driver restart; neither is counted as missing packets.
        """
        last, self._last_seq = self._last_seq, seq
        if last is None or seq == last + 1:
            return 0
        if last + 1 < seq <= last + 1 + MAX_SEQ_GAP:
            self.seq_gaps = saturating_add(self.seq_gaps, seq - last - 1)
            return seq - last - 1
        if seq > last:
            self.seq_jumps = saturating_add(self.seq_jumps, 1)
            self.last_seq_jump = (last, seq)
        else:
            self.seq_restarts = saturating_add(self.seq_restarts, 1)  # went back: the driver restarted
        return 0

    def on_corrupt_packet(self, reason: str) -> None:
        """An EventPacket that could not be scanned (bad CDR, wrong encoding, impossible size)."""
        self.corrupt_packets = saturating_add(self.corrupt_packets, 1)
        self.last_corrupt_reason = reason

    def on_packet_stamp(self, t_host_ns: int) -> None:
        """An EventPacket stamped ``t_host_ns`` was scanned (call after its edges)."""
        self._newest_stamp_ns = max(self._newest_stamp_ns, t_host_ns)
        self._matcher.add_packet(t_host_ns)

    def on_trigger_edges(self, edges: Iterable[TriggerEdge], now_s: float) -> None:
        """Edges found in one packet."""
        for edge in edges:
            if edge.rising:
                if self._period_first_rising_us is None:
                    self._period_first_rising_us = edge.t_sensor_us
                self._period_last_rising_us = edge.t_sensor_us
                self.rising += 1
                self._last_rising_s = now_s
                if self._first_rising_s is None:
                    self._first_rising_s = now_s
                self._matcher.add_edge(edge.t_host_ns)
            else:
                self.falling += 1

    def on_frame(self, t_host_ns: int) -> None:
        """An RGB frame stamped ``t_host_ns`` (``header.stamp``)."""
        self._newest_stamp_ns = max(self._newest_stamp_ns, t_host_ns)
        self._matcher.add_frame(t_host_ns)

    def counters(self) -> dict[str, int]:
        """The per-episode counters now (for the sidecar), without starting a new period."""
        return {
            "trigger_edges_rising": self.rising,
            "trigger_edges_falling": self.falling,
            "frames_without_trigger": self._matcher.frames_without_trigger,
            "triggers_without_frame": self._matcher.triggers_without_frame,
            "event_packet_seq_gaps": self.seq_gaps,
            "event_packet_seq_jumps": self.seq_jumps,
            "corrupt_event_packets": self.corrupt_packets,
        }

    # -- report -----------------------------------------------------------------------------

    def report(
        self,
        *,
        now_s: float,
        written_messages: Mapping[str, int],
        written_bytes: Mapping[str, int],
        dropped: Mapping[str, int],
        disk_free_bytes: int,
        broken_reason: str = "",
        events_topic_recorded: bool = True,
    ) -> HealthReport:
        """Compute this period's report and start the next period.

        Args:
            now_s: monotonic time now.
            written_messages: messages written per topic key in this episode (writer's count).
            written_bytes: bytes written per topic key in this episode.
            dropped: messages refused by the full writer queue per topic key, this episode.
            disk_free_bytes: free space where the episodes go.
            broken_reason: why the open episode broke ("" when it did not).
            events_topic_recorded: the events role is configured (trigger checks apply).
        """
        config = self._config
        period_s = max(now_s - self._last_report_s, 1e-6)
        self._matcher.expire(self._newest_stamp_ns)
        warnings: list[tuple[str, str]] = []
        topics = self._topic_reports(now_s, period_s, written_messages, written_bytes, warnings)
        total_bytes = sum(topic.received_bytes for topic in self._topics.values())
        write_rate = (total_bytes - self._bytes_at_report) / period_s
        self._bytes_at_report = total_bytes
        trigger_rate_hz = self._trigger_rate_hz(period_s)
        if events_topic_recorded:
            warnings.extend(self._trigger_warnings(now_s, trigger_rate_hz, period_s))
        warnings.extend(self._counter_warnings(dropped))
        if disk_free_bytes < config.min_disk_free_mb * 1e6:
            warnings.append(
                (
                    "disk",
                    f"disk nearly full: {disk_free_bytes / 1e6:.0f} MB free, "
                    f"below min_disk_free_mb={config.min_disk_free_mb:g}",
                )
            )
        if broken_reason:
            warnings.append(("broken", f"episode broken: {broken_reason}"))
        matcher = self._matcher
        self._last_report_s = now_s
        return HealthReport(
            topics=topics,
            trigger_rate_hz=trigger_rate_hz,
            trigger_edges_rising=self.rising,
            trigger_edges_falling=self.falling,
            frames_without_trigger=matcher.frames_without_trigger,
            triggers_without_frame=matcher.triggers_without_frame,
            event_packet_seq_gaps=self.seq_gaps,
            corrupt_event_packets=self.corrupt_packets,
            write_rate_bytes_per_s=write_rate,
            warnings=warnings,
        )

    def _trigger_rate_hz(self, period_s: float) -> float:
        """Rising edges per second of sensor time over the period (arrival-rate independent)."""
        count = self.rising - self._rising_at_report
        first, last = self._period_first_rising_us, self._period_last_rising_us
        self._rising_at_report = self.rising
        self._period_first_rising_us = self._period_last_rising_us = None
        if count >= 3 and first is not None and last is not None and last > first:
            return (count - 1) / ((last - first) * 1e-6)
        return count / period_s

    def _topic_reports(
        self,
        now_s: float,
        period_s: float,
        written_messages: Mapping[str, int],
        written_bytes: Mapping[str, int],
        warnings: list[tuple[str, str]],
    ) -> list[TopicReport]:
        quiet_timeout_s = self._config.quiet_timeout_s
        reports: list[TopicReport] = []
        for key, topic in self._topics.items():
            rate_hz = (topic.received - topic.received_at_report) / period_s
            topic.received_at_report = topic.received
            since_last = -1.0 if topic.last_arrival_s is None else now_s - topic.last_arrival_s
            name = topic.spec.topic
            problem = topic.problem
            if not problem and topic.spec.watch_quiet:
                if topic.last_arrival_s is None and now_s - self._started_s > quiet_timeout_s:
                    problem = f"no messages on {name} yet"
                elif topic.last_arrival_s is not None and since_last > quiet_timeout_s:
                    problem = f"{name} quiet for {since_last:.1f} s"
            if problem:
                warnings.append((f"topic:{name}", problem))
            reports.append(
                TopicReport(
                    key=key,
                    name=name,
                    type=topic.graph_type or topic.spec.expected_type,
                    message_count=written_messages.get(key, 0),
                    bytes_recorded=written_bytes.get(key, 0),
                    rate_hz=rate_hz,
                    seconds_since_last=since_last,
                    healthy=not problem,
                )
            )
        return reports

    def _counter_warnings(self, dropped: Mapping[str, int]) -> list[tuple[str, str]]:
        """Warnings for counters that grew during the last period."""
        matcher = self._matcher
        counts = (
            matcher.frames_without_trigger,
            matcher.triggers_without_frame,
            self.seq_gaps,
            self.corrupt_packets,
            sum(dropped.values()),
            self.seq_restarts,
            self.seq_jumps,
        )
        new = [now - before for now, before in zip(counts, self._counts_at_report, strict=True)]
        self._counts_at_report = counts
        warnings: list[tuple[str, str]] = []
        if new[0] and self.rising:
            warnings.append(
                ("frames_without_trigger", f"{new[0]} RGB frame(s) without a trigger edge in the last period")
            )
        if new[1]:
            warnings.append(
                ("frames_dropped", f"{new[1]} trigger edge(s) without an RGB frame: frames dropped")
            )
        if new[2]:
            warnings.append(("seq_gaps", f"{new[2]} EventPacket(s) lost before the recorder (seq gaps)"))
        if new[3]:
            warnings.append(
                ("corrupt", f"{new[3]} corrupt EventPacket(s) (last: {self.last_corrupt_reason})")
            )
        if new[4]:
            names = ", ".join(sorted(self._topic_name(key) for key, n in dropped.items() if n))
            warnings.append(("queue_full", f"writer queue full: {new[4]} message(s) not recorded ({names})"))
        if new[5]:
            warnings.append(("seq_restart", "EventPacket seq went back: the event camera driver restarted"))
        if new[6]:
            before, after = self.last_seq_jump
            warnings.append(
                (
                    "seq_jump",
                    f"{new[6]} EventPacket seq jump(s) of over {MAX_SEQ_GAP} packets (last: {before} to "
                    f"{after}): not counted as lost packets (a corrupt seq, or another publisher)",
                )
            )
        return warnings

    def _trigger_warnings(self, now_s: float, rate_hz: float, period_s: float) -> list[tuple[str, str]]:
        config = self._config
        events = next((t for t in self._topics.values() if t.spec.key == "events"), None)
        if events is None or events.last_arrival_s is None:
            return []
        if now_s - events.last_arrival_s > config.quiet_timeout_s:
            return []  # the events topic's own warning says it
        timeout_s = max(1.0, 5.0 / config.expected_trigger_rate_hz)
        reference_s = self._last_rising_s if self._last_rising_s is not None else events.first_arrival_s
        if reference_s is None:
            return []
        since_s = now_s - reference_s
        if since_s > timeout_s:
            return [
                (
                    "trigger_missing",
                    f"no trigger edges in the event stream for {since_s:.1f} s: set the event camera "
                    "driver's trigger_in_mode to external (and check the 30 Hz trigger generator and "
                    "its cable to the EVK4's trigger in)",
                )
            ]
        expected = config.expected_trigger_rate_hz
        edges_all_period = self._first_rising_s is not None and self._first_rising_s <= now_s - period_s
        if (
            edges_all_period
            and period_s >= 0.5
            and abs(rate_hz - expected) > config.trigger_rate_tolerance * expected
        ):
            return [("trigger_rate", f"trigger rate {rate_hz:.1f} Hz, expected {expected:g} Hz")]
        return []

    def _topic_name(self, key: str) -> str:
        topic = self._topics.get(key)
        return topic.spec.topic if topic else key
