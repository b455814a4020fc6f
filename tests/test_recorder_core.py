"""enavi_recorder cores: configuration, CDR fields, health bookkeeping, the segmented bag, the writer."""

from __future__ import annotations

import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import Reader

from enavi_common.node_support import config_from_values
from enavi_msgs_py import typestore
from enavi_recorder.bag import STAGING_FOLDER, SegmentedBagWriter
from enavi_recorder.cdr import CdrError, parse_event_packet, parse_image_info
from enavi_recorder.config import EpisodeInfo, RecorderConfig
from enavi_recorder.episode import SIDECAR_NAME, Sidecar, next_episode_name
from enavi_recorder.errors import RecorderError
from enavi_recorder.health import MAX_SEQ_GAP, UINT64_MAX, FrameTriggerMatcher, StreamHealth
from enavi_recorder.qos import subscription_qos
from enavi_recorder.triggers import TriggerEdge
from enavi_recorder.writer import EpisodeWriter


def recorder_config(values: dict[str, Any]) -> RecorderConfig:
    """The configuration the node builds from these parameter values."""
    return config_from_values(RecorderConfig, values, RecorderError)


INFINITE = QosTime(9223372036, 854775807)
BEST_EFFORT = Qos(
    QosHistory.UNKNOWN,
    0,
    QosReliability.BEST_EFFORT,
    QosDurability.VOLATILE,
    INFINITE,
    INFINITE,
    QosLiveliness.AUTOMATIC,
    INFINITE,
    False,
)
RELIABLE_LATCHED = BEST_EFFORT._replace(
    reliability=QosReliability.RELIABLE, durability=QosDurability.TRANSIENT_LOCAL
)
STORE = typestore()
String = STORE.types["std_msgs/msg/String"]


def _string(text: str) -> bytes:
    return bytes(STORE.serialize_cdr(String(data=text), "std_msgs/msg/String"))


def _read_strings(folder: Path) -> list[str]:
    with Reader(folder) as reader:
        return [STORE.deserialize_cdr(data, conn.msgtype).data for conn, _, data in reader.messages()]


# -- configuration ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("values", "named"),
    [
        ({"storage": "zip"}, "parameter storage = 'zip'"),
        ({"flush_interval_s": 0.0}, "parameter flush_interval_s = 0.0"),
        ({"topics.events": "events"}, "parameter topics.events = 'events'"),
        ({"types.odom": "Odometry"}, "parameter types.odom = 'Odometry'"),
        ({"topics.odom": "/image_raw"}, "a topic is configured twice"),
        ({"extra_topics": ["/x:bad"]}, "parameter extra_topics = '/x:bad'"),
        ({"start_button": 3, "stop_button": 3}, "parameter stop_button = 3"),
        ({"warp_speed": 9}, "parameter warp_speed = 9: not a parameter of this node"),
        ({"storage": 5}, "parameter storage = 5: must be a string"),
        ({"fsync": 1}, "parameter fsync = 1: must be true or false"),
        ({"subscription_depth": 10.5}, "parameter subscription_depth = 10.5: must be an integer"),
    ],
)
def test_config_refuses_bad_values_naming_the_parameter(values: dict, named: str) -> None:
    with pytest.raises(RecorderError, match=named.replace("(", r"\(").replace("[", r"\[")):
        recorder_config(values)


def test_config_takes_an_integer_for_a_float() -> None:
    assert recorder_config({"flush_interval_s": 2}).flush_interval_s == 2.0


def test_config_roles_and_extra_topics() -> None:
    config = recorder_config(
        {"topics.joy": "", "extra_topics": ["/battery:sensor_msgs/msg/BatteryState", "/any"]}
    )
    specs = {spec.key: spec for spec in config.topic_specs()}
    assert "joy" not in specs
    assert specs["events"].topic == "/event_camera/events"
    assert specs["tf_static"].latched and specs["tf_static"].optional
    assert specs["/battery"].expected_type == "sensor_msgs/msg/BatteryState"
    assert specs["/any"].expected_type == ""


@pytest.mark.parametrize(
    ("field", "value"), [("map", "office-a"), ("subject", "S 1"), ("lighting", "dim"), ("path", "")]
)
def test_episode_info_refuses_names_unfit_for_a_folder(field: str, value: str) -> None:
    with pytest.raises(RecorderError, match=f"episode.{field}"):
        EpisodeInfo(**{field: value})


def test_next_episode_name_counts_up_past_existing_folders(tmp_path: Path) -> None:
    prefix = EpisodeInfo(map="office_a").name_prefix
    assert next_episode_name(tmp_path / "missing", prefix) == "office_a-P1-S1-normal-000"
    (tmp_path / "office_a-P1-S1-normal-000").mkdir()
    (tmp_path / "office_a-P1-S1-normal-007").mkdir()
    (tmp_path / "office_a-P1-S2-normal-042").mkdir()
    assert next_episode_name(tmp_path, prefix) == "office_a-P1-S1-normal-008"


def test_sidecar_has_every_contract_key(tmp_path: Path) -> None:
    folder = tmp_path / "lab-P2-S2-low-003"
    folder.mkdir()
    sidecar = Sidecar(
        folder=folder,
        info=EpisodeInfo(path="P2", subject="S2", lighting="low", operator="ana"),
        started_utc=Sidecar.now_utc(),
        topics={"events": "/event_camera/events"},
        expected_trigger_rate_hz=30.0,
        parameters={"storage": "mcap"},
        fsync=False,
    )
    sidecar.write()
    data = yaml.safe_load((folder / SIDECAR_NAME).read_text())
    contract_keys = [
        "format", "format_version", "episode", "source", "map", "path", "subject", "lighting",
        "operator", "notes", "calibration", "started_utc", "duration_s", "software", "status",
        "status_reason", "topics", "event_sensor", "rgb_sensor", "trigger_rate_hz", "parameters",
    ]  # fmt: skip
    assert [key for key in data if key in contract_keys] == contract_keys
    assert data["format"] == "enavi-episode-metadata" and data["format_version"] == 1
    assert data["episode"] == "lab-P2-S2-low-003" and data["source"] == "enavi-recorder"
    assert data["status"] == "interrupted" and "did not finish" in data["status_reason"]
    assert data["software"].startswith("enavi ")


def test_subscription_qos_matches_every_publisher() -> None:
    assert subscription_qos([BEST_EFFORT, RELIABLE_LATCHED]) == subscription_qos([BEST_EFFORT])
    assert not subscription_qos([BEST_EFFORT, RELIABLE_LATCHED]).reliable
    both = subscription_qos([RELIABLE_LATCHED])
    assert both.reliable and both.transient_local
    assert subscription_qos([], latched=True).transient_local
    assert not subscription_qos([]).reliable


# -- CDR fields ---------------------------------------------------------------------------------


@pytest.mark.parametrize("little_endian", [True, False])
def test_cdr_reads_event_packet_fields_without_copying(little_endian: bool) -> None:
    packet_type = STORE.types["event_camera_msgs/msg/EventPacket"]
    header = STORE.types["std_msgs/msg/Header"]
    stamp = STORE.types["builtin_interfaces/msg/Time"]
    events = np.arange(37, dtype=np.uint8)
    message = packet_type(
        header=header(stamp=stamp(sec=1_700_000_123, nanosec=456_789), frame_id="cam_odd"),
        height=720,
        width=1280,
        seq=2**40 + 5,
        time_base=0,
        encoding="evt3",
        is_bigendian=False,
        events=events,
    )
    data = bytes(STORE.serialize_cdr(message, packet_type.__msgtype__, little_endian=little_endian))
    view = parse_event_packet(data)
    assert view.stamp_ns == 1_700_000_123_000_456_789
    assert (view.frame_id, view.width, view.height, view.seq) == ("cam_odd", 1280, 720, 2**40 + 5)
    assert view.encoding == "evt3" and not view.is_bigendian
    assert bytes(view.events) == events.tobytes()
    assert view.events.obj is memoryview(data).obj  # a view into the message, not a copy
    for cut in (0, 3, 11, len(data) - 10):
        with pytest.raises(CdrError, match="EventPacket"):
            parse_event_packet(data[:cut])


def test_cdr_reads_image_stamp_size_and_encoding() -> None:
    image_type = STORE.types["sensor_msgs/msg/Image"]
    header = STORE.types["std_msgs/msg/Header"]
    stamp = STORE.types["builtin_interfaces/msg/Time"]
    image = image_type(
        header=header(stamp=stamp(sec=3, nanosec=7), frame_id="rgb"),
        height=2,
        width=3,
        encoding="rgb8",
        is_bigendian=0,
        step=9,
        data=np.zeros(18, np.uint8),
    )
    info = parse_image_info(bytes(STORE.serialize_cdr(image, image_type.__msgtype__)))
    assert (info.stamp_ns, info.width, info.height, info.encoding) == (3_000_000_007, 3, 2, "rgb8")
    with pytest.raises(CdrError, match="unknown CDR encapsulation"):
        parse_image_info(b"\x07\x07\x00\x00" + bytes(40))


# -- health -------------------------------------------------------------------------------------

PERIOD_NS = 33_333_333
LATENCY_NS = 20_000_000


@pytest.mark.parametrize(
    ("latency_ns", "nominal_ns"),
    [(20_000_000, 25_000_000), (35_000_000, 25_000_000), (50_000_000, 45_000_000)],  # 50 ms > a period
)
def test_matcher_pairs_frames_with_edges_and_counts_drops_and_untriggered_frames(
    latency_ns: int, nominal_ns: int
) -> None:
    matcher = FrameTriggerMatcher(latency_ns=nominal_ns, period_ns=PERIOD_NS)
    rng = np.random.default_rng(1)
    edges = [k * PERIOD_NS for k in range(60)]
    frames = [edge + latency_ns + int(rng.integers(-2_000_000, 2_000_000)) for edge in edges]
    for dropped in (40, 17, 5):
        del frames[dropped]
    frames.append(edges[10] + PERIOD_NS // 2 + latency_ns)  # a frame between two exposures
    frames.sort()
    # Replay in host time: a 1 ms EventPacket carries the edges of its millisecond.
    frame_iter = iter(frames)
    next_frame = next(frame_iter)
    for packet_ns in range(0, edges[-1] + 150_000_000, 1_000_000):
        while next_frame is not None and next_frame <= packet_ns:
            matcher.add_frame(next_frame)
            next_frame = next(frame_iter, None)
        for edge in edges:
            if packet_ns - 1_000_000 < edge <= packet_ns:
                matcher.add_edge(edge)
        matcher.add_packet(packet_ns)
    matcher.expire(edges[-1] + 300_000_000)
    assert (matcher.triggers_without_frame, matcher.frames_without_trigger, matcher.matched) == (3, 1, 57)
    assert matcher.latency_ns == pytest.approx(latency_ns, abs=2_000_000)


@pytest.mark.parametrize(
    ("latency_ns", "nominal_ns"),
    [(20_000_000, 25_000_000), (35_000_000, 25_000_000), (50_000_000, 45_000_000)],
)
def test_matcher_pairs_frames_with_edges_of_4ms_packets(latency_ns: int, nominal_ns: int) -> None:
    """metavision_driver's EVK4 packets: about 4 ms each, an edge stamped with its packet's stamp."""
    packet_ns = 4_000_000
    matcher = FrameTriggerMatcher(latency_ns=nominal_ns, period_ns=PERIOD_NS)
    rng = np.random.default_rng(1)
    edges = [k * PERIOD_NS for k in range(60)]
    frames = [edge + latency_ns + int(rng.integers(-2_000_000, 2_000_000)) for edge in edges]
    for dropped in (40, 17, 5):
        del frames[dropped]
    frames.append(edges[10] + PERIOD_NS // 2 + latency_ns)  # a frame between two exposures
    frames.sort()
    frame_iter = iter(frames)
    next_frame = next(frame_iter)
    for packet_end_ns in range(0, edges[-1] + 150_000_000, packet_ns):
        stamp_ns = packet_end_ns - packet_ns  # the packet's first buffer: up to 4 ms before its edges
        while next_frame is not None and next_frame <= packet_end_ns:
            matcher.add_frame(next_frame)
            next_frame = next(frame_iter, None)
        for edge in edges:
            if stamp_ns < edge <= packet_end_ns:
                matcher.add_edge(stamp_ns)
        matcher.add_packet(stamp_ns)
    matcher.expire(edges[-1] + 300_000_000)
    assert (matcher.triggers_without_frame, matcher.frames_without_trigger, matcher.matched) == (3, 1, 57)
    # The delay is measured from the packet stamp: up to one packet longer than from the edge.
    assert latency_ns - 2_000_000 <= matcher.latency_ns <= latency_ns + packet_ns + 2_000_000


def test_matcher_judges_streams_that_stop() -> None:
    matcher = FrameTriggerMatcher(latency_ns=20_000_000, period_ns=PERIOD_NS)
    matcher.add_edge(0)
    matcher.add_packet(1_000_000)  # the camera never sends this frame
    matcher.add_frame(500_000_000)  # and this frame's trigger never comes: the events stopped
    matcher.expire(700_000_000)
    assert (matcher.triggers_without_frame, matcher.frames_without_trigger) == (1, 1)


def test_health_warns_about_missing_triggers_seq_gaps_and_quiet_topics() -> None:
    config = recorder_config({"quiet_timeout_s": 0.5})
    health = StreamHealth(config, now_s=0.0)
    for k in range(16):  # events without a single trigger edge, 3 packets lost
        health.on_message("events", 1000, now_s=0.1 * k)
        health.on_event_packet(seq=k if k < 6 else k + 3)
    report = health.report(
        now_s=1.5, written_messages={}, written_bytes={}, dropped={}, disk_free_bytes=10**12
    )
    kinds = dict(report.warnings)
    assert "no trigger edges in the event stream for 1.5 s" in kinds["trigger_missing"]
    assert "trigger_in_mode to external" in kinds["trigger_missing"]
    assert kinds["seq_gaps"].startswith("3 EventPacket(s) lost")
    assert kinds["topic:/image_raw"] == "no messages on /image_raw yet"
    assert "topic:/commands/velocity" not in kinds  # commands stop with the deadman: not watched
    assert report.event_packet_seq_gaps == 3 and not report.healthy
    # The next period: no new gaps, so no seq warning (the counter stays); the events stopped.
    report = health.report(now_s=2.5, written_messages={}, written_bytes={}, dropped={}, disk_free_bytes=0)
    kinds = dict(report.warnings)
    assert "seq_gaps" not in kinds and report.event_packet_seq_gaps == 3
    assert kinds["topic:/event_camera/events"] == "/event_camera/events quiet for 1.0 s"
    assert "trigger_missing" not in kinds  # the quiet topic says it
    assert "below min_disk_free_mb=2048" in kinds["disk"]


def test_abusive_seq_values_are_jumps_and_restarts_and_no_counter_outgrows_uint64() -> None:
    """seq alternating between 0 and 2**64 - 1 (issue 15): no lost packets are made up of it."""
    health = StreamHealth(RecorderConfig(), now_s=0.0)
    for k in range(1000):
        health.on_message("events", 100, now_s=k * 0.001)
        assert health.on_event_packet(seq=0 if k % 2 == 0 else UINT64_MAX) == 0
    assert health.seq_gaps == 0
    assert (health.seq_jumps, health.seq_restarts) == (500, 499)
    assert health.last_seq_jump == (0, UINT64_MAX)
    report = health.report(
        now_s=1.0, written_messages={}, written_bytes={}, dropped={}, disk_free_bytes=10**12
    )
    kinds = dict(report.warnings)
    assert "500 EventPacket seq jump(s)" in kinds["seq_jump"] and f"{UINT64_MAX}" in kinds["seq_jump"]
    assert "driver restarted" in kinds["seq_restart"]
    assert health.counters()["event_packet_seq_jumps"] == 500
    # The largest gap that still counts as lost packets, then one more, then saturation.
    health.on_event_packet(seq=10)
    assert health.on_event_packet(seq=11 + MAX_SEQ_GAP) == MAX_SEQ_GAP
    assert health.on_event_packet(seq=12 + 3 * MAX_SEQ_GAP) == 0 and health.seq_jumps == 501
    health.seq_gaps = UINT64_MAX - 5
    health.on_event_packet(seq=12 + 3 * MAX_SEQ_GAP + 100)
    assert health.seq_gaps == UINT64_MAX
    for _ in range(3):
        health.on_corrupt_packet("bad")
    assert health.corrupt_packets == 3


def test_health_trigger_rate_is_measured_on_the_sensor_clock() -> None:
    health = StreamHealth(RecorderConfig(), now_s=0.0)
    for k in range(60):  # 2 s of 25 Hz edges delivered within 0.5 s (a fast replay)
        health.on_message("events", 100, now_s=k / 120)
        rising = TriggerEdge(k * 40_000_000, k * 40_000, True, 0, k)
        health.on_trigger_edges([rising], now_s=k / 120)
    report = health.report(
        now_s=0.5, written_messages={}, written_bytes={}, dropped={}, disk_free_bytes=10**12
    )
    assert report.trigger_rate_hz == pytest.approx(25.0)
    assert report.trigger_edges_rising == 60


# -- the segmented bag --------------------------------------------------------------------------


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_bag_is_readable_after_every_flush_and_a_killed_copy_holds_what_was_flushed(
    tmp_path: Path, storage: str
) -> None:
    folder = tmp_path / "episode"
    bag = SegmentedBagWriter(folder, storage=storage, typestore=STORE, fsync=False)
    bag.add_topic("a", "/a", "std_msgs/msg/String", [BEST_EFFORT])
    for k in range(5):
        bag.write("a", 1_000 + k, _string(f"a{k}"))
    assert bag.flush()
    bag.add_topic("b", "/b", "std_msgs/msg/String", [RELIABLE_LATCHED])
    for k in range(5, 8):
        bag.write("a", 1_000 + k, _string(f"a{k}"))
        bag.write("b", 1_000 + k, _string(f"b{k}"))
    # A copy taken now is what a killed recorder leaves: the open segment is not part of it.
    killed = tmp_path / "killed"
    shutil.copytree(folder, killed)
    assert _read_strings(killed) == [f"a{k}" for k in range(5)]
    bag.close()
    assert not (folder / STAGING_FOLDER).exists()
    with Reader(folder) as reader:
        assert reader.message_count == 11
        assert {topic: info.msgcount for topic, info in reader.topics.items()} == {"/a": 8, "/b": 3}
        qos = {conn.topic: conn.ext.offered_qos_profiles for conn in reader.connections}  # type: ignore[union-attr]
        assert qos == {"/a": [BEST_EFFORT], "/b": [RELIABLE_LATCHED]}
    suffix = ".mcap" if storage == "mcap" else ".db3"
    assert sorted(path.name for path in folder.iterdir()) == [
        "episode_0" + suffix,
        "episode_1" + suffix,
        "metadata.yaml",
    ]


def test_mcap_segments_read_with_the_independent_mcap_reader(tmp_path: Path) -> None:
    mcap_reader = pytest.importorskip("mcap.reader")
    decoder = pytest.importorskip("mcap_ros2.decoder")
    bag = SegmentedBagWriter(tmp_path / "bag", storage="mcap", typestore=STORE, fsync=False)
    bag.add_topic("a", "/a", "std_msgs/msg/String", [BEST_EFFORT])
    bag.write("a", 5, _string("hello"))
    bag.close()
    with (tmp_path / "bag" / "bag_0.mcap").open("rb") as stream:
        reader = mcap_reader.make_reader(stream, decoder_factories=[decoder.DecoderFactory()])
        decoded = [message.data for _, _, _, message in reader.iter_decoded_messages()]
    assert decoded == ["hello"]


def test_bag_never_overwrites(tmp_path: Path) -> None:
    (tmp_path / "taken").mkdir()
    with pytest.raises(RecorderError, match="exists already, not overwriting"):
        SegmentedBagWriter(tmp_path / "taken", storage="mcap", typestore=STORE)
    # A folder the caller reserved (created empty to claim the name) is written into ...
    SegmentedBagWriter(tmp_path / "taken", storage="mcap", typestore=STORE, reserved=True).close()
    # ... but never one that holds something.
    with pytest.raises(RecorderError, match="is not empty, not overwriting"):
        SegmentedBagWriter(tmp_path / "taken", storage="mcap", typestore=STORE, reserved=True)


# -- the writer thread --------------------------------------------------------------------------


def _sidecar(folder: Path) -> Sidecar:
    return Sidecar(
        folder=folder,
        info=EpisodeInfo(),
        started_utc=Sidecar.now_utc(),
        topics={},
        expected_trigger_rate_hz=30.0,
        parameters={},
        fsync=False,
    )


def test_writer_counts_what_a_full_queue_refuses_and_writes_the_rest(tmp_path: Path) -> None:
    writer = EpisodeWriter(
        typestore=STORE, storage="mcap", fsync=False, flush_interval_s=0.2, max_queue_bytes=4_000_000
    )
    writer.add_topic("a", "/a", "std_msgs/msg/String", [BEST_EFFORT])
    writer.begin_episode(tmp_path / "ep", _sidecar(tmp_path / "ep"))
    big = _string("x" * 1_000_000)
    accepted = sum(writer.submit("a", k, big) for k in range(300))
    writer.end_episode("complete")
    assert writer.wait_until_idle(30.0)
    stats = writer.stats()
    assert writer.close()
    assert stats.dropped["a"] == 300 - accepted > 0  # the producer outran the disk; all counted
    assert stats.written_messages["a"] == accepted
    assert stats.peak_queued_bytes <= 4_000_000
    with Reader(tmp_path / "ep") as reader:
        assert reader.message_count == accepted
    assert yaml.safe_load((tmp_path / "ep" / SIDECAR_NAME).read_text())["status"] == "complete"


def test_writer_failure_breaks_the_episode_and_keeps_the_flushed_segments(tmp_path: Path) -> None:
    writer = EpisodeWriter(
        typestore=STORE, storage="mcap", fsync=False, flush_interval_s=0.1, max_queue_bytes=10**8
    )
    writer.add_topic("a", "/a", "std_msgs/msg/String", [BEST_EFFORT])
    folder = tmp_path / "ep"
    writer.begin_episode(folder, _sidecar(folder))
    writer.submit("a", 1, _string("kept"))
    deadline = time.monotonic() + 10
    while writer.stats().segments < 1 and time.monotonic() < deadline:
        time.sleep(0.02)
    # The disk goes bad under the recorder: new segments cannot be created any more.
    shutil.rmtree(folder / STAGING_FOLDER)
    (folder / STAGING_FOLDER).write_text("not a folder")
    writer.submit("a", 2, _string("lost"))
    writer.submit("a", 3, _string("discarded"))
    writer.end_episode("complete")
    assert writer.wait_until_idle(10.0)
    stats = writer.stats()
    events = writer.drain_events()
    assert writer.close()
    assert "writing /a failed" in stats.broken_reason
    assert stats.discarded["a"] == 2
    assert any(event.kind == "broken" and "broken: writing /a failed" in event.text for event in events)
    assert _read_strings(folder) == ["kept"]
    sidecar = yaml.safe_load((folder / SIDECAR_NAME).read_text())
    assert sidecar["status"] == "broken" and "writing /a failed" in sidecar["status_reason"]
