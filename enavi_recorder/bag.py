"""A rosbag2 bag written as a series of complete segment files, so that a killed recorder loses little.

rosbags' writers keep a bag readable only once they are closed: the MCAP writer puts the summary
and the footer (which its reader requires at the end of the file) on ``close()``, the sqlite3
writer keeps one transaction open until ``close()``, and ``metadata.yaml`` (which the directory
reader requires) is written last. A process killed mid-episode would leave nothing readable.

So :class:`SegmentedBagWriter` writes the bag the way rosbag2 writes a split bag: one storage
file per segment, ``<name>_0.mcap``, ``<name>_1.mcap``, ... (or ``.db3``), each written by an
ordinary rosbags ``Writer`` and closed when :meth:`SegmentedBagWriter.flush` is called; the
finished file is fsynced, renamed into the bag folder, and ``metadata.yaml`` is rewritten
(atomically: temporary file, fsync, rename) to list every finished segment. At any moment the
folder is a complete rosbag2 bag holding everything up to the last flush; the segment being
written lives in ``.writing/`` and is not listed. rosbags' ``Reader`` (and ``ros2 bag``) read the
folder as one bag; the message order across segments is the write order.

Every segment carries every topic's connection with the same offered QoS, message definition
and type hash, so the directory reader matches them to the topics of ``metadata.yaml``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import shutil
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import yaml
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.metadata import dump_qos_v9

from enavi_recorder.errors import RecorderError

if TYPE_CHECKING:
    from collections.abc import Sequence

    from rosbags.interfaces import Connection, Qos
    from rosbags.typesys.store import Typestore

__all__ = [
    "BAG_VERSION",
    "STAGING_FOLDER",
    "YAML_DUMPER",
    "SegmentedBagWriter",
    "fsync_path",
    "write_text_atomically",
]

BAG_VERSION: Literal[9] = 9
"""rosbag2 metadata version written (Jazzy's)."""
STAGING_FOLDER = ".writing"
"""Subfolder of the bag holding the segment being written (never listed in metadata.yaml)."""

YAML_DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)
"""libyaml's safe dumper where PyYAML has it (the pure-Python one costs ~30 ms per rewrite)."""

_SUFFIX = {"mcap": ".mcap", "sqlite3": ".db3"}
_PLUGIN = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}


def fsync_path(path: Path) -> None:
    """Flush a file's or a folder's contents (a folder: its entries) to the disk."""
    descriptor = os.open(path, os.O_RDONLY)
    try:
        os.fsync(descriptor)
    finally:
        os.close(descriptor)


@dataclasses.dataclass(frozen=True)
class _Topic:
    topic: str
    msgtype: str
    offered_qos: tuple[Qos, ...]
    msgdef: str
    rihs01: str


@dataclasses.dataclass
class _Segment:
    index: int
    writer: Writer
    connections: dict[str, Connection]
    message_count: int = 0
    start_ns: int = 2**63 - 1
    end_ns: int = 0


class SegmentedBagWriter:
    """Write one rosbag2 bag folder as segments that each become readable when flushed.

    Not thread-safe: one thread (the recorder's writer thread) owns it.

    Args:
        folder: the bag folder; must not exist (never overwritten), unless ``reserved``.
        storage: ``mcap`` or ``sqlite3``.
        typestore: knows every message type that will be added (message definitions and hashes).
        fsync: fsync finished segments and ``metadata.yaml`` (survives power loss).
        custom_data: string pairs stored in ``metadata.yaml``'s ``custom_data``.
        reserved: the caller created ``folder`` (empty) to claim its name; write into it.

    Raises:
        RecorderError: the folder exists (or, reserved, is not empty) or cannot be created, or
            the storage is unknown.
    """

    def __init__(
        self,
        folder: Path,
        *,
        storage: str,
        typestore: Typestore,
        fsync: bool = True,
        custom_data: dict[str, str] | None = None,
        reserved: bool = False,
    ) -> None:
        if storage not in _PLUGIN:
            msg = f"storage {storage!r}: expected one of {', '.join(_PLUGIN)}"
            raise RecorderError(msg)
        self.folder = Path(folder)
        self.storage = storage
        self._typestore = typestore
        self._fsync = fsync
        self._custom_data = dict(custom_data or {})
        try:
            if reserved:
                if any(self.folder.iterdir()):
                    msg = f"{self.folder} is not empty, not overwriting"
                    raise RecorderError(msg)
            else:
                self.folder.mkdir(parents=True, exist_ok=False)
            (self.folder / STAGING_FOLDER).mkdir()
        except FileExistsError:
            msg = f"{self.folder} exists already, not overwriting"
            raise RecorderError(msg) from None
        except OSError as error:
            msg = f"{self.folder}: cannot create the bag folder ({error.strerror})"
            raise RecorderError(msg) from None
        self._topics: dict[str, _Topic] = {}
        self._segment: _Segment | None = None
        self._next_index = 0
        self._files: list[dict[str, Any]] = []
        self.message_counts: dict[str, int] = {}
        """Messages in finished segments, per topic key."""
        self.pending_message_count = 0
        """Messages written into the open segment (not readable until the next flush)."""
        self._pending_counts: dict[str, int] = {}
        self._start_ns = 2**63 - 1
        self._end_ns = 0
        self._closed = False
        self._write_metadata()

    @property
    def segment_count(self) -> int:
        """Finished (readable) segment files."""
        return len(self._files)

    @property
    def topic_keys(self) -> list[str]:
        """Keys of the topics added so far, in order."""
        return list(self._topics)

    def add_topic(self, key: str, topic: str, msgtype: str, offered_qos: Sequence[Qos] = ()) -> None:
        """Add a topic; it is part of every segment from the open one on.

        Args:
            key: the caller's handle for the topic (used by :meth:`write`).
            topic: topic name.
            msgtype: ROS type name, e.g. ``sensor_msgs/msg/Image``.
            offered_qos: the publishers' QoS profiles, recorded in the bag.

        Raises:
            RecorderError: the key exists already, or the typestore does not know ``msgtype``.
        """
        if key in self._topics:
            msg = f"topic {key!r} added twice"
            raise RecorderError(msg)
        try:
            msgdef, _ = self._typestore.generate_msgdef(msgtype, ros_version=2)
            rihs01 = self._typestore.hash_rihs01(msgtype)
        except Exception as error:  # rosbags raises KeyError or its own errors for unknown types
            msg = f"{topic}: type {msgtype} is not known to the bag's typestore ({error})"
            raise RecorderError(msg) from None
        self._topics[key] = _Topic(topic, msgtype, tuple(offered_qos), msgdef, rihs01)
        self.message_counts[key] = 0
        if self._segment is not None:
            self._add_connection(self._segment, key)
        self._write_metadata()

    def write(self, key: str, timestamp_ns: int, data: bytes | memoryview) -> None:
        """Write one serialized message into the open segment (opened on demand).

        Args:
            key: a key given to :meth:`add_topic`.
            timestamp_ns: the bag timestamp (receive time), ns.
            data: the serialized message, written unchanged.

        Raises:
            RecorderError: unknown key or the bag is closed.
            OSError: the disk failed (full, read-only, ...); the caller marks the episode broken.
        """
        if self._closed:
            msg = f"{self.folder}: bag closed"
            raise RecorderError(msg)
        if key not in self._topics:
            msg = f"topic {key!r} was not added"
            raise RecorderError(msg)
        segment = self._segment or self._open_segment()
        segment.writer.write(segment.connections[key], timestamp_ns, data)
        segment.message_count += 1
        segment.start_ns = min(segment.start_ns, timestamp_ns)
        segment.end_ns = max(segment.end_ns, timestamp_ns)
        self.pending_message_count += 1
        self._pending_counts[key] = self._pending_counts.get(key, 0) + 1

    def flush(self) -> bool:
        """Close the open segment and make it part of the readable bag.

        Returns:
            True when a segment was finished, False when nothing was pending.
        """
        segment, self._segment = self._segment, None
        if segment is None:
            return False
        try:
            segment.writer.close()
        except BaseException:
            segment.writer.abort()
            raise
        name = f"{self.folder.name}_{segment.index}{_SUFFIX[self.storage]}"
        staged_folder = self.folder / STAGING_FOLDER / f"{self.folder.name}_{segment.index}"
        staged = staged_folder / name
        final = self.folder / name
        if self._fsync:
            fsync_path(staged)
        staged.rename(final)
        shutil.rmtree(staged_folder)
        self._files.append(
            {
                "path": name,
                "starting_time": {"nanoseconds_since_epoch": segment.start_ns},
                "duration": {"nanoseconds": max(0, segment.end_ns - segment.start_ns)},
                "message_count": segment.message_count,
            }
        )
        for key, count in self._pending_counts.items():
            self.message_counts[key] += count
        self._pending_counts = {}
        self.pending_message_count = 0
        self._start_ns = min(self._start_ns, segment.start_ns)
        self._end_ns = max(self._end_ns, segment.end_ns)
        self._write_metadata()
        return True

    def close(self) -> None:
        """Flush what is pending and finish the bag (``metadata.yaml`` final)."""
        if self._closed:
            return
        self.flush()
        self._closed = True
        shutil.rmtree(self.folder / STAGING_FOLDER, ignore_errors=True)
        self._write_metadata()

    def abort(self) -> None:
        """Stop after an error: drop the open segment, keep every finished one readable."""
        segment, self._segment = self._segment, None
        self._pending_counts = {}
        self.pending_message_count = 0
        self._closed = True
        if segment is not None:
            with contextlib.suppress(Exception):  # the storage is failing already; keep what is finished
                segment.writer.abort()

    # -- internals -----------------------------------------------------------------------------

    def _open_segment(self) -> _Segment:
        index = self._next_index
        self._next_index += 1
        staged_folder = self.folder / STAGING_FOLDER / f"{self.folder.name}_{index}"
        writer = Writer(staged_folder, version=BAG_VERSION, storage_plugin=_PLUGIN[self.storage])
        writer.open()
        segment = _Segment(index=index, writer=writer, connections={})
        for key in self._topics:
            self._add_connection(segment, key)
        self._segment = segment
        self._pending_counts = {}
        return segment

    def _add_connection(self, segment: _Segment, key: str) -> None:
        topic = self._topics[key]
        segment.connections[key] = segment.writer.add_connection(
            topic.topic,
            topic.msgtype,
            msgdef=topic.msgdef,
            rihs01=topic.rihs01,
            offered_qos_profiles=list(topic.offered_qos),
        )

    def _write_metadata(self) -> None:
        count = sum(file["message_count"] for file in self._files)
        start_ns = self._start_ns if count else 0
        duration_ns = max(0, self._end_ns - self._start_ns) if count else 0
        info = {
            "version": BAG_VERSION,
            "storage_identifier": self.storage,
            "relative_file_paths": [file["path"] for file in self._files],
            "duration": {"nanoseconds": duration_ns},
            "starting_time": {"nanoseconds_since_epoch": start_ns},
            "message_count": count,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": topic.topic,
                        "type": topic.msgtype,
                        "serialization_format": "cdr",
                        "offered_qos_profiles": dump_qos_v9(list(topic.offered_qos)),
                        "type_description_hash": topic.rihs01,
                    },
                    "message_count": self.message_counts[key],
                }
                for key, topic in self._topics.items()
            ],
            "compression_format": "",
            "compression_mode": "",
            "files": self._files,
            "custom_data": self._custom_data or None,
            "ros_distro": "jazzy",
        }
        text = yaml.dump({"rosbag2_bagfile_information": info}, Dumper=YAML_DUMPER, sort_keys=False)
        write_text_atomically(self.folder / "metadata.yaml", text, fsync=self._fsync)


def write_text_atomically(path: Path, text: str, *, fsync: bool) -> None:
    """Replace ``path`` with ``text`` so that a reader sees the old or the new file, never half.

    Args:
        path: the file to write.
        text: its new contents (UTF-8).
        fsync: flush the file and its folder to the disk before returning.
    """
    temporary = path.with_name(f".{path.name}.tmp")
    with temporary.open("w", encoding="utf-8") as stream:
        stream.write(text)
        if fsync:
            stream.flush()
            os.fsync(stream.fileno())
    temporary.replace(path)
    if fsync:
        fsync_path(path.parent)
