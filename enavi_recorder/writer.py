"""The recorder's writer thread: a bounded queue in front of the bag, so that writing never blocks ROS.

The executor thread hands every serialized message to :meth:`EpisodeWriter.submit`, which only
appends it to a queue and returns at once. One writer thread takes messages off the queue and
writes them into the open episode's :class:`~enavi_recorder.bag.SegmentedBagWriter`, closing a
segment (making it durable and readable) every ``flush_interval_s`` while data arrives.

The queue is bounded by bytes (``max_queue_bytes``). When it is full, :meth:`submit` refuses
the message and counts it against its topic (``dropped``); the node reports those counts in its
status and logs them. Nothing is dropped silently, and the executor never waits on the disk.
Episode control (begin, end, topics, sidecar updates) travels through the same queue, so a
message submitted before ``end_episode`` is in that episode and one submitted after is not,
whatever the queue's length.

A failure while writing (disk full, I/O error) marks the episode broken: the open segment is
abandoned, the segments already finished stay readable, the sidecar says ``broken`` with the
reason, and later messages of that episode are discarded and counted (``discarded``) until the
node ends the episode.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from enavi_recorder.bag import SegmentedBagWriter
from enavi_recorder.episode import STATUS_BROKEN, STATUS_COMPLETE, Sidecar

if TYPE_CHECKING:
    from collections.abc import Callable, Sequence

    from rosbags.interfaces import Qos
    from rosbags.typesys.store import Typestore

__all__ = ["EpisodeWriter", "WriterEvent", "WriterStats"]

_BATCH = 64


@dataclasses.dataclass(frozen=True)
class WriterEvent:
    """Something the node should log: an episode opened, closed or broke.

    Attributes:
        kind: ``opened``, ``closed`` or ``broken``.
        episode: the episode folder name.
        text: one line for the log.
    """

    kind: str
    episode: str
    text: str


@dataclasses.dataclass
class WriterStats:
    """A consistent copy of the writer's counters for the current (or last) episode.

    Attributes:
        episode: folder name of the current or last episode ("" before the first).
        open: an episode is open in the writer.
        broken_reason: why the episode broke ("" when it did not).
        written_messages: messages written, per topic key.
        written_bytes: serialized bytes written, per topic key.
        dropped: messages refused because the queue was full, per topic key.
        discarded: messages not written because the episode had broken, per topic key.
        queued_bytes: bytes waiting in the queue now.
        peak_queued_bytes: most bytes that waited at once in this episode.
        max_queue_bytes: the queue's bound.
        segments: finished (readable) segment files of this episode.
        flushed_messages: messages in the finished segments.
        last_flush_monotonic_s: ``time.monotonic()`` of the last finished segment (0: none).
    """

    episode: str = ""
    open: bool = False
    broken_reason: str = ""
    written_messages: dict[str, int] = dataclasses.field(default_factory=dict)
    written_bytes: dict[str, int] = dataclasses.field(default_factory=dict)
    dropped: dict[str, int] = dataclasses.field(default_factory=dict)
    discarded: dict[str, int] = dataclasses.field(default_factory=dict)
    queued_bytes: int = 0
    peak_queued_bytes: int = 0
    max_queue_bytes: int = 0
    segments: int = 0
    flushed_messages: int = 0
    last_flush_monotonic_s: float = 0.0

    def copy(self) -> WriterStats:
        """A deep-enough copy (the dicts are copied)."""
        return dataclasses.replace(
            self,
            written_messages=dict(self.written_messages),
            written_bytes=dict(self.written_bytes),
            dropped=dict(self.dropped),
            discarded=dict(self.discarded),
        )


@dataclasses.dataclass(frozen=True)
class _Message:
    key: str
    timestamp_ns: int
    data: bytes | memoryview


@dataclasses.dataclass(frozen=True)
class _Topic:
    key: str
    topic: str
    msgtype: str
    offered_qos: tuple[Qos, ...]


@dataclasses.dataclass(frozen=True)
class _Begin:
    folder: Path
    sidecar: Sidecar


@dataclasses.dataclass(frozen=True)
class _End:
    status: str
    reason: str
    health: dict[str, Any]


@dataclasses.dataclass(frozen=True)
class _SidecarUpdate:
    fields: dict[str, Any]


class _Stop:
    pass


class EpisodeWriter:
    """Owns the writer thread and the bounded queue in front of it.

    Args:
        typestore: knows every type that will be recorded (message definitions, hashes).
        storage: ``mcap`` or ``sqlite3``.
        fsync: fsync finished segments, ``metadata.yaml`` and the sidecar.
        flush_interval_s: longest time a written message stays in an unfinished segment.
        max_queue_bytes: bound of the queue, in serialized bytes.
        clock_s: monotonic clock in seconds (tests may pass their own).
    """

    def __init__(
        self,
        *,
        typestore: Typestore,
        storage: str,
        fsync: bool,
        flush_interval_s: float,
        max_queue_bytes: int,
        clock_s: Callable[[], float] = time.monotonic,
    ) -> None:
        self._typestore = typestore
        self._storage = storage
        self._fsync = fsync
        self._flush_interval_s = flush_interval_s
        self._clock_s = clock_s
        self._condition = threading.Condition()
        self._queue: collections.deque[object] = collections.deque()
        self._max_queue_bytes = max_queue_bytes
        self._queued_bytes = 0
        self._peak_queued_bytes = 0
        self._dropped: dict[str, int] = {}  # per topic key, since begin_episode
        self._stats = WriterStats()  # written by the writer thread, reset when it opens an episode
        self._events: list[WriterEvent] = []
        self._topics: dict[str, _Topic] = {}
        # Writer-thread state.
        self._bag: SegmentedBagWriter | None = None
        self._sidecar: Sidecar | None = None
        self._episode_started_s = 0.0
        self._segment_deadline_s: float | None = None
        self._thread = threading.Thread(target=self._run, name="enavi-recorder-writer", daemon=True)
        self._thread.start()

    # -- producer side (any thread) -------------------------------------------------------------

    def submit(self, key: str, timestamp_ns: int, data: bytes | memoryview) -> bool:
        """Queue one serialized message for the open episode; never blocks.

        Args:
            key: a topic key given to :meth:`add_topic`.
            timestamp_ns: bag timestamp (receive time), ns.
            data: the serialized message (kept, not copied, until written).

        Returns:
            True when queued; False when the queue was full (the message is counted as dropped).
        """
        size = len(data)
        with self._condition:
            if self._queued_bytes + size > self._max_queue_bytes and self._queued_bytes > 0:
                self._dropped[key] = self._dropped.get(key, 0) + 1
                return False
            self._queued_bytes += size
            self._peak_queued_bytes = max(self._peak_queued_bytes, self._queued_bytes)
            self._queue.append(_Message(key, timestamp_ns, data))
            self._condition.notify()
        return True

    def add_topic(self, key: str, topic: str, msgtype: str, offered_qos: Sequence[Qos]) -> None:
        """Make a topic part of the open episode's bag and of every later one.

        Args:
            key: the handle :meth:`submit` will use.
            topic: topic name.
            msgtype: ROS type name.
            offered_qos: the publishers' QoS profiles (recorded in the bag).
        """
        self._control(_Topic(key, topic, msgtype, tuple(offered_qos)))

    def begin_episode(self, folder: Path, sidecar: Sidecar) -> None:
        """Open a new episode bag in ``folder`` (must not exist) and write its sidecar.

        Messages submitted from now on belong to it. Failure to create it is reported as a
        ``broken`` event and in :meth:`stats`.
        """
        with self._condition:
            self._dropped = {}
            self._peak_queued_bytes = self._queued_bytes
        self._control(_Begin(folder, sidecar))

    def end_episode(self, status: str, reason: str = "", health: dict[str, Any] | None = None) -> None:
        """Close the open episode after every message submitted before this call is written.

        Args:
            status: sidecar status (``complete``, ``interrupted``); a broken episode stays broken.
            reason: ``status_reason`` for the sidecar.
            health: the stream-health summary to store in the sidecar.
        """
        with self._condition:
            producer = {
                "messages_dropped_queue_full": sum(self._dropped.values()),
                "peak_queue_bytes": self._peak_queued_bytes,
            }
        self._control(_End(status, reason, {**(health or {}), **producer}))

    def update_sidecar(self, **fields: Any) -> None:
        """Set sidecar fields of the open episode (``event_sensor``, ``rgb_sensor``, ``health``)."""
        self._control(_SidecarUpdate(fields))

    def stats(self) -> WriterStats:
        """A copy of the counters of the current (or last) episode."""
        with self._condition:
            stats = self._stats.copy()
            stats.dropped = dict(self._dropped)
            stats.queued_bytes = self._queued_bytes
            stats.peak_queued_bytes = self._peak_queued_bytes
            stats.max_queue_bytes = self._max_queue_bytes
        return stats

    def drain_events(self) -> list[WriterEvent]:
        """Events since the last call, oldest first."""
        with self._condition:
            events, self._events = self._events, []
        return events

    def wait_until_idle(self, timeout_s: float) -> bool:
        """Wait until everything queued so far has been handled.

        Returns:
            True when the queue emptied within ``timeout_s``.
        """
        done = threading.Event()
        self._control(done)
        return done.wait(timeout_s)

    def close(self, timeout_s: float = 30.0) -> bool:
        """Write out what is queued and stop the thread.

        An episode the caller did not end is ended as ``interrupted``.

        Returns:
            True when the thread finished within ``timeout_s``.
        """
        self._control(_Stop())
        self._thread.join(timeout_s)
        return not self._thread.is_alive()

    # -- writer thread --------------------------------------------------------------------------

    def _control(self, item: object) -> None:
        with self._condition:
            self._queue.append(item)
            self._condition.notify()

    def _run(self) -> None:
        while True:
            with self._condition:
                while not self._queue:
                    wait_s = self._time_to_flush_s()
                    if wait_s is not None and wait_s <= 0:
                        break
                    self._condition.wait(wait_s)
                batch = [self._queue.popleft() for _ in range(min(_BATCH, len(self._queue)))]
            handled_bytes = 0  # written or discarded: no longer held by the queue
            stop = False
            for item in batch:
                if isinstance(item, _Message):
                    handled_bytes += len(item.data)
                stop = self._handle(item) or stop
            if handled_bytes:
                with self._condition:
                    self._queued_bytes -= handled_bytes
            wait_s = self._time_to_flush_s()
            if wait_s is not None and wait_s <= 0:
                self._flush()
            if stop:
                if self._bag is not None:
                    self._finish(_End("interrupted", "recorder shut down while recording", {}))
                return

    def _handle(self, item: object) -> bool:
        """Handle one queue item; True for the stop request."""
        try:
            if isinstance(item, _Message):
                self._write(item)
            elif isinstance(item, _Stop):
                return True
            else:
                self._handle_control(item)
        except Exception as error:  # a bug must not end the thread silently: report it
            self._break(f"the writer failed: {error!r}")
        return False

    def _time_to_flush_s(self) -> float | None:
        if self._segment_deadline_s is None:
            return None
        return self._segment_deadline_s - self._clock_s()

    def _write(self, message: _Message) -> None:
        bag = self._bag
        if bag is None or self._stats.broken_reason:
            with self._condition:
                self._stats.discarded[message.key] = self._stats.discarded.get(message.key, 0) + 1
            return
        try:
            bag.write(message.key, message.timestamp_ns, message.data)
        except Exception as error:
            self._break(f"writing {self._topic_name(message.key)} failed: {_describe(error)}")
            with self._condition:
                self._stats.discarded[message.key] = self._stats.discarded.get(message.key, 0) + 1
            return
        if self._segment_deadline_s is None:
            self._segment_deadline_s = self._clock_s() + self._flush_interval_s
        with self._condition:
            stats = self._stats
            stats.written_messages[message.key] = stats.written_messages.get(message.key, 0) + 1
            stats.written_bytes[message.key] = stats.written_bytes.get(message.key, 0) + len(message.data)

    def _handle_control(self, item: object) -> None:
        if isinstance(item, threading.Event):
            item.set()
        elif isinstance(item, _Topic):
            self._topics[item.key] = item
            if self._bag is not None and not self._stats.broken_reason:
                try:
                    self._bag.add_topic(item.key, item.topic, item.msgtype, item.offered_qos)
                except Exception as error:
                    self._break(f"adding {item.topic} failed: {_describe(error)}")
        elif isinstance(item, _Begin):
            self._begin(item)
        elif isinstance(item, _End):
            self._finish(item)
        elif isinstance(item, _SidecarUpdate) and self._sidecar is not None:
            for name, value in item.fields.items():
                setattr(self._sidecar, name, value)

    def _begin(self, item: _Begin) -> None:
        if self._bag is not None:
            self._finish(_End(STATUS_COMPLETE, "", {}))
        with self._condition:
            self._stats = WriterStats(episode=item.folder.name, open=True)
        self._sidecar = item.sidecar
        self._episode_started_s = self._clock_s()
        try:
            bag = SegmentedBagWriter(
                item.folder,
                storage=self._storage,
                typestore=self._typestore,
                fsync=self._fsync,
                custom_data={"enavi.episode": item.folder.name, "enavi.source": "enavi-recorder"},
                reserved=item.folder.is_dir(),
            )
            for topic in self._topics.values():
                bag.add_topic(topic.key, topic.topic, topic.msgtype, topic.offered_qos)
            self._bag = bag
            item.sidecar.write()
        except Exception as error:
            self._break(f"starting the episode failed: {_describe(error)}")
            return
        self._event("opened", f"recording episode {item.folder.name} into {item.folder}")

    def _flush(self) -> None:
        self._segment_deadline_s = None
        bag = self._bag
        if bag is None or self._stats.broken_reason:
            return
        try:
            bag.flush()
            if self._sidecar is not None:
                self._sidecar.duration_s = self._clock_s() - self._episode_started_s
                self._sidecar.write()
        except Exception as error:
            self._break(f"flushing the bag failed: {_describe(error)}")
            return
        with self._condition:
            self._stats.segments = bag.segment_count
            self._stats.flushed_messages = sum(bag.message_counts.values())
            self._stats.last_flush_monotonic_s = self._clock_s()

    def _finish(self, item: _End) -> None:
        bag, sidecar = self._bag, self._sidecar
        self._segment_deadline_s = None
        if bag is not None and not self._stats.broken_reason:
            try:
                bag.close()
            except Exception as error:
                self._break(f"closing the bag failed: {_describe(error)}")
        if sidecar is not None:
            sidecar.duration_s = self._clock_s() - self._episode_started_s
            sidecar.health = {
                **item.health,
                "messages_written": sum(self._stats.written_messages.values()),
                "bytes_written": sum(self._stats.written_bytes.values()),
                "messages_discarded_after_error": sum(self._stats.discarded.values()),
                "segments": self._stats.segments if bag is None else bag.segment_count,
            }
            if self._stats.broken_reason:
                sidecar.status, sidecar.status_reason = STATUS_BROKEN, self._stats.broken_reason
            else:
                sidecar.status, sidecar.status_reason = item.status, item.reason
            try:
                sidecar.write()
            except Exception as error:
                self._event(
                    "broken", f"episode {sidecar.folder.name}: sidecar not written: {_describe(error)}"
                )
        with self._condition:
            if bag is not None:
                self._stats.segments = bag.segment_count
                self._stats.flushed_messages = sum(bag.message_counts.values())
            self._stats.open = False
        if bag is not None and not self._stats.broken_reason:
            self._event(
                "closed",
                f"episode {bag.folder.name} closed ({item.status}): "
                f"{sum(bag.message_counts.values())} messages in {bag.segment_count} segment(s)",
            )
        self._bag, self._sidecar = None, None

    def _break(self, reason: str) -> None:
        self._segment_deadline_s = None
        bag = self._bag
        if bag is not None:
            bag.abort()
        if self._sidecar is not None:
            self._sidecar.status, self._sidecar.status_reason = STATUS_BROKEN, reason
            with contextlib.suppress(Exception):  # the disk is failing; the event below says so
                self._sidecar.write()
        # Only now visible to the node: whoever sees the episode broken finds the sidecar saying so.
        with self._condition:
            self._stats.broken_reason = reason
        self._event("broken", f"episode {self._stats.episode} broken: {reason}")

    def _event(self, kind: str, text: str) -> None:
        with self._condition:
            self._events.append(WriterEvent(kind, self._stats.episode, text))

    def _topic_name(self, key: str) -> str:
        topic = self._topics.get(key)
        return topic.topic if topic else key


def _describe(error: BaseException) -> str:
    if isinstance(error, OSError) and error.strerror:
        where = f" ({error.filename})" if error.filename else ""
        return f"{error.strerror}{where}"
    return str(error) or type(error).__name__
