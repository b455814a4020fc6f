"""The ROS side of the base-driving contract: the command QoS, the Twist, the last zero at shutdown.

Shared by every node that drives the base (enavi-teleop, enavi-policy-node), so that both publish
the same message type with the same QoS and both leave the same way: one zero if they were
driving, published while the context can still carry it.
"""

from __future__ import annotations

from collections.abc import Callable

from geometry_msgs.msg import Twist, TwistStamped
from rclpy.clock import Clock
from rclpy.context import Context
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from enavi_common.driving import Velocity

__all__ = ["COMMAND_QOS", "send_last_command", "velocity_message"]

COMMAND_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
"""Commands: reliable, depth 10 (docs/CONTRACTS.md)."""


def velocity_message(velocity: Velocity, stamped: bool, frame_id: str, clock: Clock) -> Twist | TwistStamped:
    """``velocity`` as the base wants it: a ``Twist``, or a ``TwistStamped`` stamped now in ``frame_id``."""
    twist = Twist()
    twist.linear.x = velocity.linear_mps
    twist.angular.z = velocity.angular_rps
    if not stamped:
        return twist
    message = TwistStamped(twist=twist)
    message.header.stamp = clock.now().to_msg()
    message.header.frame_id = frame_id
    return message


def send_last_command(
    context: Context, last_command: Callable[[], Velocity | None], publish: Callable[[Velocity], None]
) -> None:
    """A driving node's way out: publish its core's last command (one zero if it was driving).

    Call it from ``destroy_node`` before the node is destroyed. Nothing is sent once the context
    is shut down (``run_node`` keeps it valid until ``destroy_node`` has run).

    Args:
        context: the node's context.
        last_command: the core's ``shutdown`` (returns a zero if it was driving, else None).
        publish: publishes one command on the node's velocity topic.
    """
    if context.ok():
        last = last_command()
        if last is not None:
            publish(last)
