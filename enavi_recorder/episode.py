"""Episodes on disk: folder names, the ``enavi_episode.yaml`` sidecar, and free-space checks.

An episode is one folder under the output folder (``docs/CONTRACTS.md``, "Episode folder"): a
rosbag2 bag (``metadata.yaml`` plus its segment files) and the sidecar ``enavi_episode.yaml``.
Folder names are ``<map>-<path>-<subject>-<lighting>-<NNN>``, ``NNN`` one more than the highest
index already there for that prefix; nothing is ever overwritten.

The sidecar is written when the episode starts, with ``status: interrupted`` and a reason that
says the recording did not finish; it is refreshed at every flush (``duration_s`` so far) and
rewritten when the episode ends (``complete``, ``interrupted`` on shutdown, or ``broken`` after
a writer error). So a recorder killed mid-episode leaves a sidecar that tells the truth.
"""

from __future__ import annotations

import dataclasses
import datetime
import functools
import re
import shutil
from pathlib import Path
from typing import Any

import yaml

from enavi_common.version import software_version
from enavi_recorder.bag import YAML_DUMPER, write_text_atomically
from enavi_recorder.config import EpisodeInfo

__all__ = [
    "SIDECAR_FORMAT",
    "SIDECAR_FORMAT_VERSION",
    "SIDECAR_NAME",
    "SOURCE",
    "STATUS_BROKEN",
    "STATUS_COMPLETE",
    "STATUS_INTERRUPTED",
    "Sidecar",
    "disk_free_bytes",
    "next_episode_name",
]

SIDECAR_NAME = "enavi_episode.yaml"
"""File name of the metadata sidecar inside an episode folder."""
SIDECAR_FORMAT = "enavi-episode-metadata"
"""Value of the sidecar's ``format`` key."""
SIDECAR_FORMAT_VERSION = 1
"""Value of the sidecar's ``format_version`` key."""
SOURCE = "enavi-recorder"
"""Value of the sidecar's ``source`` key for recorded episodes."""
STATUS_COMPLETE = "complete"
"""The episode was stopped on purpose (service, button, automatic split)."""
STATUS_INTERRUPTED = "interrupted"
"""The recorder stopped (signal, shutdown, low disk) before the episode was stopped."""
STATUS_BROKEN = "broken"
"""Writing failed; the bag holds what was flushed before the failure."""

UNFINISHED_REASON = "recording did not finish: the recorder stopped before closing the episode"
"""``status_reason`` while an episode is open (what a killed recorder leaves behind)."""


@functools.cache
def disk_free_bytes(folder: Path) -> int:
    """Free bytes on the filesystem that holds ``folder`` (or its nearest existing parent)."""
    probe = Path(folder).expanduser().absolute()
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    return shutil.disk_usage(probe).free


def next_episode_name(output_folder: Path, prefix: str) -> str:
    """The next free episode folder name for ``prefix``: ``<prefix>-<NNN>``.

    Args:
        output_folder: where episodes live (need not exist yet).
        prefix: e.g. ``office_a-P1-S1-normal``.

    Returns:
        ``<prefix>-<NNN>`` with NNN one more than the highest index present (000 first).
    """
    pattern = re.compile(rf"^{re.escape(prefix)}-(\d{{3,}})$")
    highest = -1
    folder = Path(output_folder)
    if folder.is_dir():
        for entry in folder.iterdir():
            match = pattern.match(entry.name)
            if match:
                highest = max(highest, int(match.group(1)))
    return f"{prefix}-{highest + 1:03d}"


@dataclasses.dataclass
class Sidecar:
    """The ``enavi_episode.yaml`` of one recorded episode, kept up to date while it records.

    Attributes:
        folder: the episode folder (the sidecar lives inside).
        info: what the operator said about the episode.
        started_utc: wall-clock start, ISO 8601 with offset.
        topics: role -> topic name, as recorded.
        expected_trigger_rate_hz: the configured camera trigger rate.
        parameters: the recorder's full configuration.
        fsync: fsync every rewrite.
        duration_s: time since the start (host clock), updated by the writer.
        status: one of ``STATUS_*``.
        status_reason: why, when not complete.
        event_sensor: ``{width, height}`` from the first EventPacket (0 until then).
        rgb_sensor: ``{width, height, encoding}`` from the first Image (0/empty until then).
        health: the recorder's stream-health summary (counts of gaps, drops, unmatched frames).
    """

    folder: Path
    info: EpisodeInfo
    started_utc: str
    topics: dict[str, str]
    expected_trigger_rate_hz: float
    parameters: dict[str, Any]
    fsync: bool = True
    duration_s: float = 0.0
    status: str = STATUS_INTERRUPTED
    status_reason: str = UNFINISHED_REASON
    event_sensor: dict[str, int] = dataclasses.field(default_factory=lambda: {"width": 0, "height": 0})
    rgb_sensor: dict[str, Any] = dataclasses.field(
        default_factory=lambda: {"width": 0, "height": 0, "encoding": ""}
    )
    health: dict[str, Any] = dataclasses.field(default_factory=dict)

    @staticmethod
    def now_utc() -> str:
        """The current wall-clock time as the sidecar spells it."""
        return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")

    @property
    def path(self) -> Path:
        """Where the sidecar file is."""
        return self.folder / SIDECAR_NAME

    def as_dict(self) -> dict[str, Any]:
        """The sidecar's contents, keys in the order of ``docs/CONTRACTS.md``."""
        return {
            "format": SIDECAR_FORMAT,
            "format_version": SIDECAR_FORMAT_VERSION,
            "episode": self.folder.name,
            "source": SOURCE,
            "map": self.info.map,
            "path": self.info.path,
            "subject": self.info.subject,
            "lighting": self.info.lighting,
            "operator": self.info.operator,
            "notes": self.info.notes,
            "calibration": self.info.calibration,
            "started_utc": self.started_utc,
            "duration_s": round(self.duration_s, 3),
            "software": software_version(),
            "status": self.status,
            "status_reason": self.status_reason,
            "topics": dict(self.topics),
            "event_sensor": dict(self.event_sensor),
            "rgb_sensor": dict(self.rgb_sensor),
            "trigger_rate_hz": float(self.expected_trigger_rate_hz),
            "parameters": self.parameters,
            "recording_health": dict(self.health),
        }

    def write(self) -> None:
        """Write (replace) the sidecar file atomically."""
        text = yaml.dump(self.as_dict(), Dumper=YAML_DUMPER, sort_keys=False, allow_unicode=True)
        write_text_atomically(self.path, text, fsync=self.fsync)
