"""The robot drives: a recorded episode through the real enavi-sync-node and enavi-policy-node, in process.

The bag is played on simulation time (``enavi_apps.replay.BagPlayer``), so every timing below is
exact on the simulated clock, however loaded the machine is.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytestmark = pytest.mark.ros

OUT_WIDTH, OUT_HEIGHT = 32, 24
PERIOD_S = 1.0 / 30.0
FAST = {
    "max_linear_accel_mps2": 100.0,
    "max_linear_decel_mps2": 100.0,
    "max_angular_accel_rps2": 100.0,
    "max_angular_decel_rps2": 100.0,
}
WEIGHTS = [[0.5, -1.0], [0.02, 0.01], [-0.01, 0.03]]  # fusion: rgb mean, events ON, events OFF
HOLDOFF_S = 0.3


def _sync_params(tmp_path: Path) -> Path:
    path = tmp_path / "sync.yaml"
    path.write_text(
        f"/**:\n  ros__parameters:\n    output_width: {OUT_WIDTH}\n    output_height: {OUT_HEIGHT}\n"
    )
    return path


def test_an_episode_drives_through_sync_and_policy_nodes_stops_when_blind_and_yields_to_teleop(
    tmp_path: Path, ros_context: Any, ros_executor: Any
) -> None:
    from enavi_msgs.msg import SyncedObservation
    from geometry_msgs.msg import Twist
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Bool

    from enavi_apps.pipeline import spin_until, sync_arguments
    from enavi_apps.replay import BagPlayer
    from enavi_common.driving_node import COMMAND_QOS
    from enavi_policy.runtime.policy_node import PolicyNode
    from enavi_sync.core.episode_source import open_source, raw_messages
    from enavi_sync.core.sync_params import SyncParams
    from enavi_sync.node import SyncNode, observation_arrays
    from enavi_teleop.node import ACTIVE_QOS
    from enavi_testing.sync_episodes import EpisodeSpec, write_episode
    from enavi_testing.tiny_onnx import build_tiny_policy, tiny_policy_reference

    spec = EpisodeSpec(duration_s=2.4, packet_us=2_000, ground_truth=False, seed=3)
    write_episode(tmp_path / "bags", spec)
    model = build_tiny_policy(
        tmp_path / "fusion.onnx", modality="fusion", height=OUT_HEIGHT, width=OUT_WIDTH, weights=WEIGHTS
    )
    sync_node = SyncNode(context=ros_context, cli_args=sync_arguments(_sync_params(tmp_path)))
    answers: list[Any] = []
    policy = PolicyNode(
        context=ros_context,
        parameter_overrides={
            "model_path": str(model),
            "use_sim_time": True,
            "start_enabled": True,
            "require_teleop": False,
            "teleop_holdoff_s": HOLDOFF_S,
            **FAST,
        },
        answer_listener=answers.append,
    )
    player = BagPlayer(
        context=ros_context, executor=ros_executor, sync_node=sync_node, policy=policy, params=SyncParams()
    )
    twists: list[tuple[int, Any]] = []  # (sim time ns at arrival, Twist)
    observations: dict[int, tuple[int, Any]] = {}  # stamp -> (sim time ns at arrival, message)
    player.node.create_subscription(
        Twist, "commands/velocity", lambda m: twists.append((player.now_ns, m)), COMMAND_QOS
    )

    def on_observation(message: Any) -> None:
        stamp = message.header.stamp.sec * 1_000_000_000 + message.header.stamp.nanosec
        observations[stamp] = (player.now_ns, message)

    player.node.create_subscription(
        SyncedObservation,
        "/enavi/observation",
        on_observation,
        QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT),
    )
    heartbeat = player.node.create_publisher(Bool, "/enavi_teleop/active", ACTIVE_QOS)
    try:
        player.connect(observation_subscribers=2)
        assert spin_until(ros_executor, lambda: policy.count_subscribers("commands/velocity") >= 1, 5.0)
        twists.clear()
        published_before = policy.counters["commands_published"]
        # The policy drives now: the recorded commands stay in the bag.
        source = open_source(tmp_path / "bags" / spec.name, SyncParams())
        messages = [m for m in raw_messages(source) if m[0] != "commands"]
        start_ns = messages[0][1]
        held_from_ns, held_until_ns = start_ns + 800_000_000, start_ns + 1_600_000_000

        # 1. Driving: the model sees each observation's arrays, and its actions are what goes out.
        player.play_messages(m for m in messages if m[1] < held_from_ns)
        driving = [a for a in answers if a.command is not None]
        assert len(driving) >= 15 and len(driving) == len(answers)
        for answer in driving:
            rgb, events = observation_arrays(observations[answer.stamp_ns][1])
            expected = tiny_policy_reference(rgb, events, weights=WEIGHTS)
            np.testing.assert_allclose(answer.action, expected, atol=1e-5)
        assert spin_until(
            ros_executor, lambda: len(twists) == policy.counters["commands_published"] - published_before, 5.0
        )

        # No limit binds with these settings, so every Twist is an action (or zero before the
        # first one). An answer that comes at the simulated instant of a tick has no time to
        # accelerate in: its Twist repeats the previous one, and the next tick sends the action.
        def pair(velocity: Any) -> tuple[float, float]:
            return round(float(velocity[0]), 5), round(float(velocity[1]), 5)

        actions = [pair(a.action) for a in driving]
        commands = [pair((a.command.linear_mps, a.command.angular_rps)) for a in driving]
        assert {pair((m.linear.x, m.angular.z)) for _, m in twists} <= set(actions) | {(0.0, 0.0)}
        for i in range(1, len(driving)):
            assert commands[i] in (actions[i], actions[i - 1], commands[i - 1])
        assert sum(c == a for c, a in zip(commands, actions, strict=True)) >= len(driving) // 2

        # 2. The deadman is held (teleop's heartbeat says true every period): the policy is silent,
        # although it keeps seeing and answering observations.
        twists_before, inferences_before = len(twists), policy.counters["inferences"]
        last_heartbeat_ns = -(10**18)
        for message in (m for m in messages if held_from_ns <= m[1] < held_until_ns):
            if message[1] - last_heartbeat_ns >= PERIOD_S * 1e9:
                heartbeat.publish(Bool(data=True))
                spin_until(ros_executor, lambda: False, 0.01)
                last_heartbeat_ns = message[1]
            player.play_messages([message])
        assert policy.counters["inferences"] - inferences_before >= 15
        assert len(twists) == twists_before, "the policy spoke while the operator held the deadman"

        # 3. Released: after the hold-off the policy drives again.
        heartbeat.publish(Bool(data=False))
        spin_until(ros_executor, lambda: False, 0.01)
        released_ns = player.now_ns
        player.play_messages(m for m in messages if m[1] >= held_until_ns)
        resumed = [t for t, _ in twists[twists_before:]]
        assert resumed, "the policy did not take over again after the release"
        assert resumed[0] - released_ns >= (HOLDOFF_S - PERIOD_S) * 1e9

        # 4. Observations stop: zero within observation_timeout_s + one period, then zero every period.
        player.run_clock(0.7, step_s=0.005)
        last_arrival_ns = max(t for t, _ in observations.values())
        after = [(t, m) for t, m in twists if t > last_arrival_ns]
        zeros = [t for t, m in after if m.linear.x == 0.0 and m.angular.z == 0.0]
        assert zeros, "no zero Twist after the observations stopped"
        first_zero_s = (zeros[0] - last_arrival_ns) * 1e-9
        assert 0.2 - 0.005 <= first_zero_s <= 0.2 + PERIOD_S + 0.005 + 1e-6
        later = [m for t, m in after if t >= zeros[0]]
        assert len(later) >= 10
        assert all(m.linear.x == 0.0 and m.angular.z == 0.0 for m in later)
    finally:
        for node in (player.node, policy, sync_node):
            ros_executor.remove_node(node)
            node.destroy_node()
    assert sync_node.restarts == 0
