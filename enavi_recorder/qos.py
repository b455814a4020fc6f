"""QoS for recording: what to record as offered, and what to request so every publisher matches.

The bag stores the publishers' offered QoS profiles (rosbag2's ``offered_qos_profiles``) as
rosbags ``Qos`` values. The subscription adapts to the publishers the way ``ros2 bag record``
does: reliable only when every publisher is reliable (a reliable subscription does not match a
best-effort publisher), ``transient_local`` only when every publisher is (to receive latched
messages such as ``/tf_static``); otherwise best-effort / volatile, which match anything.

The enum values of rmw (as rclpy reports them) and of rosbags are the same numbers.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)

if TYPE_CHECKING:
    from collections.abc import Sequence

__all__ = ["SubscriptionQos", "offered_qos", "subscription_qos"]

_NS_PER_S = 1_000_000_000


def _time(duration_ns: int) -> QosTime:
    return QosTime(duration_ns // _NS_PER_S, duration_ns % _NS_PER_S)


def _enum(kind: type[QosHistory | QosReliability | QosDurability | QosLiveliness], value: int) -> object:
    try:
        return kind(int(value))
    except ValueError:
        return kind.UNKNOWN


def offered_qos(
    *,
    history: int,
    depth: int,
    reliability: int,
    durability: int,
    deadline_ns: int,
    lifespan_ns: int,
    liveliness: int,
    liveliness_lease_duration_ns: int,
    avoid_ros_namespace_conventions: bool,
) -> Qos:
    """A publisher's QoS (rmw numbers and nanoseconds, as rclpy's graph API gives them) for rosbags.

    Args:
        history: rmw history policy number.
        depth: history depth (0 when the graph does not tell).
        reliability: rmw reliability policy number.
        durability: rmw durability policy number.
        deadline_ns: deadline, ns (2^63-1: infinite).
        lifespan_ns: lifespan, ns.
        liveliness: rmw liveliness policy number.
        liveliness_lease_duration_ns: lease duration, ns.
        avoid_ros_namespace_conventions: as reported.

    Returns:
        The profile as rosbags records it in ``offered_qos_profiles``.
    """
    return Qos(
        history=_enum(QosHistory, history),  # type: ignore[arg-type]
        depth=int(depth),
        reliability=_enum(QosReliability, reliability),  # type: ignore[arg-type]
        durability=_enum(QosDurability, durability),  # type: ignore[arg-type]
        deadline=_time(deadline_ns),
        lifespan=_time(lifespan_ns),
        liveliness=_enum(QosLiveliness, liveliness),  # type: ignore[arg-type]
        liveliness_lease_duration=_time(liveliness_lease_duration_ns),
        avoid_ros_namespace_conventions=bool(avoid_ros_namespace_conventions),
    )


@dataclasses.dataclass(frozen=True)
class SubscriptionQos:
    """What the recorder requests for one topic.

    Attributes:
        reliable: request reliable delivery (all publishers offer it).
        transient_local: request latched history (all publishers keep it).
    """

    reliable: bool
    transient_local: bool


def subscription_qos(offered: Sequence[Qos], *, latched: bool = False) -> SubscriptionQos:
    """Choose the subscription QoS that matches every publisher in ``offered``.

    Args:
        offered: the publishers' profiles (may be empty: no publisher yet).
        latched: the topic is expected to be latched; with no publisher known, subscribe
            reliable + transient_local (what latched publishers offer).

    Returns:
        The reliability and durability to request.
    """
    if not offered:
        return SubscriptionQos(reliable=latched, transient_local=latched)
    reliable = all(q.reliability == QosReliability.RELIABLE for q in offered)
    transient_local = all(q.durability == QosDurability.TRANSIENT_LOCAL for q in offered)
    return SubscriptionQos(reliable=reliable, transient_local=transient_local)
