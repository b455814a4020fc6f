"""eNavi's ROS 2 interfaces, for rosbags.

The ``.msg`` files in this folder are the single source of truth for our interface packages:
``event_camera_msgs/msg/EventPacket.msg`` (upstream's text, unchanged) and ``enavi_msgs/msg/*.msg``.
The install step builds rclpy typesupport from them (``import enavi_msgs.msg``); this module reads
the very same files to give rosbags a typestore that reads and writes every message in our bags::

    from enavi_msgs_py import typestore
    store = typestore()
    packet = store.deserialize_cdr(raw_bytes, 'event_camera_msgs/msg/EventPacket')

This module needs neither rclpy nor a ROS install.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import TYPE_CHECKING

from rosbags.typesys import Stores, get_types_from_msg, get_typestore

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

__all__ = ["INTERFACE_PACKAGES", "MSG_ROOT", "message_files", "typestore"]

MSG_ROOT = Path(__file__).resolve().parent
"""Folder holding one subfolder per interface package, each with a ``msg/`` folder."""

INTERFACE_PACKAGES = ("event_camera_msgs", "enavi_msgs")
"""The interface packages defined here, in dependency order."""


def message_files() -> dict[str, Path]:
    """Return every message definition here, keyed by ROS type name (``pkg/msg/Name``)."""
    files: dict[str, Path] = {}
    for package in INTERFACE_PACKAGES:
        for path in sorted((MSG_ROOT / package / "msg").glob("*.msg")):
            files[f"{package}/msg/{path.stem}"] = path
    return files


@functools.cache
def _registered_typestore() -> Typestore:
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for type_name, path in message_files().items():
        types.update(get_types_from_msg(path.read_text(encoding="utf-8"), type_name))
    store.register(types)
    return store


def typestore() -> Typestore:
    """Return a rosbags typestore: ROS 2 Jazzy's types plus every type defined here.

    The store is built once per process and shared; rosbags typestores are not changed by
    reading or writing, so sharing is safe. Register further types on a store of your own
    (``rosbags.typesys.get_typestore``) rather than on this one.
    """
    return _registered_typestore()
