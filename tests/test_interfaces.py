"""Our ROS interfaces: built for rclpy, readable by rosbags, and identical to upstream where shared."""

from __future__ import annotations

import dataclasses
import itertools
import json
import sys
from pathlib import Path
from typing import Any

import pytest

from enavi_msgs_py import message_files, typestore

UPSTREAM_EVENT_PACKET_HASH = "RIHS01_d6fa176260b1f37e5a40845305315e150a0f18191241eb64f407442aa29844aa"
OUR_TYPES = sorted(message_files())


def _import_type(type_name: str) -> type:
    """Import the rclpy class of ``pkg/msg/Name``."""
    package, _, name = type_name.split("/")
    module = __import__(f"{package}.msg", fromlist=[name])
    return getattr(module, name)


_BASIC_VALUES: dict[str, Any] = {
    "boolean": lambda n: n % 2 == 1,
    "octet": lambda n: bytes([n % 256]),
    "float": lambda n: float(n) + 0.5,
    "double": lambda n: float(n) + 0.25,
    "int8": lambda n: -(n % 100),
    "uint8": lambda n: n % 256,
    "int16": lambda n: -(n % 30000),
    "uint16": lambda n: n % 60000,
    "int32": lambda n: -n,
    "uint32": lambda n: n,
    "int64": lambda n: -(n * 1_000_003),
    "uint64": lambda n: n * 1_000_003,
    "string": lambda n: f"value-{n}",
}


def filled_message(msg_type: type, counter: itertools.count | None = None) -> Any:
    """An instance of an rclpy message type with a distinct, non-default value in every field."""
    counter = counter or itertools.count(1)
    msg = msg_type()
    for field, field_type in msg_type.get_fields_and_field_types().items():
        setattr(msg, field, _value_for(field_type, counter))
    return msg


def _value_for(field_type: str, counter: itertools.count) -> Any:
    if field_type.startswith("sequence<"):
        inner = field_type[len("sequence<") : -1]
        if inner == "uint8":
            return bytes(next(counter) % 256 for _ in range(7))
        return [_value_for(inner, counter) for _ in range(3)]
    if field_type.endswith("]"):  # a fixed-size array, e.g. double[4]
        inner, size = field_type[:-1].split("[")
        return [_value_for(inner, counter) for _ in range(int(size))]
    if field_type in _BASIC_VALUES:
        return _BASIC_VALUES[field_type](next(counter))
    package, name = field_type.split("/")
    return filled_message(_import_type(f"{package}/msg/{name}"), counter)


def as_plain(value: Any) -> Any:
    """Turn an rclpy or rosbags message into nested plain Python values, for comparison."""
    if hasattr(value, "get_fields_and_field_types"):  # rclpy message
        return {name: as_plain(getattr(value, name)) for name in value.get_fields_and_field_types()}
    if hasattr(value, "__dataclass_fields__"):  # rosbags message; constants are ClassVar fields
        fields = (f.name for f in dataclasses.fields(value) if not str(f.type).startswith("ClassVar"))
        return {name: as_plain(getattr(value, name)) for name in fields}
    if hasattr(value, "tolist"):  # numpy arrays and scalars
        return value.tolist()
    if isinstance(value, (bytes, bytearray)):
        return list(value)
    if isinstance(value, (list, tuple)) or type(value).__name__ == "array":
        return [as_plain(v) for v in value]
    return value


def test_message_files_are_the_expected_set() -> None:
    assert OUR_TYPES == [
        "enavi_msgs/msg/FollowingMetrics",
        "enavi_msgs/msg/PersonTruth",
        "enavi_msgs/msg/RecorderStatus",
        "enavi_msgs/msg/SyncedObservation",
        "enavi_msgs/msg/TopicStatus",
        "enavi_msgs/msg/TriggerEvent",
        "event_camera_msgs/msg/EventPacket",
    ]


def test_event_packet_hash_equals_upstream() -> None:
    assert typestore().hash_rihs01("event_camera_msgs/msg/EventPacket") == UPSTREAM_EVENT_PACKET_HASH


def test_event_packet_hash_matches_the_real_drivers_bag(real_evt3_bag: Path) -> None:
    metadata = (real_evt3_bag / "metadata.yaml").read_text()
    assert f"type_description_hash: {UPSTREAM_EVENT_PACKET_HASH}" in metadata


@pytest.mark.ros
@pytest.mark.parametrize("type_name", OUR_TYPES)
def test_built_type_hash_equals_typestore_hash(type_name: str) -> None:
    """The typesupport built by rosidl and the rosbags typestore agree on every type."""
    pytest.importorskip("rclpy")
    _import_type(type_name)  # the built package must exist
    package, _, name = type_name.split("/")
    description = Path(sys.prefix) / "share" / package / "msg" / f"{name}.json"
    built_hash = json.loads(description.read_text())["type_hashes"][0]
    assert built_hash["type_name"] == type_name
    assert built_hash["hash_string"] == typestore().hash_rihs01(type_name)


@pytest.mark.ros
@pytest.mark.parametrize("type_name", OUR_TYPES)
def test_every_type_round_trips_through_pub_sub(type_name: str, make_node: Any, spin: Any) -> None:
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    msg_type = _import_type(type_name)
    sent = filled_message(msg_type)
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    received: list[Any] = []
    listener = make_node("listener")
    listener.create_subscription(msg_type, "round_trip", received.append, qos)
    publisher = make_node("talker").create_publisher(msg_type, "round_trip", qos)

    assert spin(lambda: publisher.get_subscription_count() > 0), "no match between talker and listener"
    publisher.publish(sent)
    assert spin(lambda: bool(received)), f"no {type_name} arrived within 5 s"
    assert as_plain(received[0]) == as_plain(sent)
    assert received[0] == sent


def test_typestore_reads_every_message_of_the_real_bag(real_evt3_bag: Path) -> None:
    from rosbags.rosbag2 import Reader

    store = typestore()
    sizes: set[tuple[int, int]] = set()
    encodings: set[str] = set()
    seqs: list[int] = []
    with Reader(real_evt3_bag) as reader:
        connections = [c for c in reader.connections if c.topic == "/event_camera/events"]
        assert [c.msgtype for c in connections] == ["event_camera_msgs/msg/EventPacket"]
        for connection, _, raw in reader.messages(connections=connections):
            packet = store.deserialize_cdr(raw, connection.msgtype)
            sizes.add((packet.width, packet.height))
            encodings.add(packet.encoding)
            seqs.append(packet.seq)
            assert len(packet.events) > 0
    assert len(seqs) == 517
    assert encodings == {"evt3"}
    assert sizes == {(640, 480)}
    assert seqs == sorted(seqs)


@pytest.mark.ros
@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_bag_of_rclpy_serialized_messages_reads_back_equal(storage: str, tmp_path: Path) -> None:
    """rclpy serializes, rosbags writes and reads, and both rclpy and rosbags decode the same values."""
    pytest.importorskip("rclpy")
    from rclpy.serialization import deserialize_message, serialize_message
    from rosbags.rosbag2 import Reader, StoragePlugin, Writer

    store = typestore()
    sent = {
        name: [filled_message(_import_type(name), itertools.count(k)) for k in (1, 50)] for name in OUR_TYPES
    }
    bag = tmp_path / "bag"
    with Writer(bag, version=8, storage_plugin=StoragePlugin[storage.upper()]) as writer:
        for index, (name, messages) in enumerate(sent.items()):
            connection = writer.add_connection(f"/topic_{index}", name, typestore=store)
            for k, msg in enumerate(messages):
                writer.write(connection, 1_000_000_000 + k, serialize_message(msg))

    with Reader(bag) as reader:
        received: dict[str, list[bytes]] = {}
        for connection, _, raw in reader.messages():
            received.setdefault(connection.msgtype, []).append(bytes(raw))
    assert sorted(received) == OUR_TYPES
    for name, messages in sent.items():
        assert len(received[name]) == len(messages)
        for msg, raw in zip(messages, received[name], strict=True):
            assert deserialize_message(raw, _import_type(name)) == msg
            assert as_plain(store.deserialize_cdr(raw, name)) == as_plain(msg)
