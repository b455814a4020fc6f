r"""``enavi-replay``: a recorded episode through the real sync and policy nodes, scored like enavi-eval.

::

    enavi-replay BAG --model CKPT_DIR|MODEL.onnx [--params SYNC.yaml] [--policy-params POLICY.yaml] \
        [--json FILE] [--overwrite] [--domain-id N]

One process, a private ROS context, three nodes on one executor: a player that publishes the
bag's messages (events, images, odometry, commands) in log order with ``/clock`` at their record
time, ``enavi-sync-node`` (``use_sim_time``, the parameters of ``--params``, the same file
``enavi-convert --params`` reads) and ``enavi-policy-node`` (``use_sim_time``, enabled,
``require_teleop: false``, its Twists on ``/enavi_replay/commands`` so that they do not mix with
the recorded commands the sync node labels; the rest from ``--policy-params``). The player waits
until each message has been taken, and after each observation until the policy has answered it,
so nothing is dropped however slow the model is, and the policy's acceleration limits see the
recorded frame spacing. After the last message the clock runs on by the sync node's
``odom_timeout_s`` (and a little), so the last frames are published as ``enavi-convert`` writes
them.

Printed (and written with ``--json``): MAE against the expert (the observation's ``action``, the
odometry label) with enavi-eval's definitions (:func:`enavi_policy.training.evaluate.mae`: frames whose
label is known; total = mean of linear and angular), for the model's outputs (what enavi-eval
scores on the episode converted with ``enavi-convert``) and for the Twists the node sent (after
its clamps and acceleration limits); and the observation->Twist latency (arrival of the
observation at the policy node to the publish of its Twist, wall clock) and the inference time,
as percentiles. The ROS graph is private: a domain of its own (``--domain-id``, default a random
one in 200-232 unless ``ROS_DOMAIN_ID`` is set), and no discovery beyond the process.

Exit status 0 on success; a bag, model or parameter file that cannot be used ends with one line
and status 1.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from enavi_apps.pipeline import (
    PipelineError,
    add_pipeline_arguments,
    check_pipeline_arguments,
    json_ready,
    percentiles_ms,
    policy_parameters,
    private_ros,
    ros_call,
    spin_until,
    sync_arguments,
    write_json,
)
from enavi_common.cli import command
from enavi_policy.training.metrics import mae

__all__ = [
    "REPLAY_COMMAND_TOPIC",
    "BagPlayer",
    "ReplayResult",
    "main",
    "replay",
]

REPLAY_COMMAND_TOPIC = "/enavi_replay/commands"
"""Where the replayed policy's Twists go (apart from the recorded commands)."""
_EVENT_BATCH = 32  # consecutive event packets published before waiting for the sync node
_TAKE_TIMEOUT_S = 10.0  # a message the sync node has not taken by then: something is broken


@dataclasses.dataclass(frozen=True)
class ReplayResult:
    """What one replay measured (``to_json()`` is what ``--json`` writes).

    Attributes:
        bag: the episode folder.
        model: the model's description (file, backend, modality).
        observations: observations the sync node published.
        answered: observations the policy answered with a Twist.
        scored_frames: answered observations with a known expert action.
        model_mae: ``{"linear_mps", "angular_rps", "total"}`` of the model's outputs.
        commanded_mae: the same for the Twists sent (after clamps and acceleration limits).
        latency_ms: ``{"observation_to_twist": {...}, "inference": {...}}``, each ``p50``, ``p90``,
            ``p99``, ``max`` (wall clock, ms).
        twists: Twists received on the policy's output topic during the replay.
        rejected: observations the policy node refused (wrong size, encoding).
        inference_errors: observations on which the model failed.
        wall_s: the replay's duration.
        frames: per answered observation: stamp (ns), expert, model action, Twist sent.
    """

    bag: str
    model: str
    observations: int
    answered: int
    scored_frames: int
    model_mae: dict[str, float]
    commanded_mae: dict[str, float]
    latency_ms: dict[str, dict[str, float]]
    twists: int
    rejected: int
    inference_errors: int
    wall_s: float
    frames: list[dict[str, Any]] = dataclasses.field(repr=False)

    def to_json(self) -> dict[str, Any]:
        """The result as a JSON-ready mapping (NaN as null)."""
        return dict(json_ready(dataclasses.asdict(self)))

    def summary(self) -> str:
        """A few lines for the terminal."""
        latency = self.latency_ms["observation_to_twist"]
        inference = self.latency_ms["inference"]

        def maes(values: dict[str, float]) -> str:
            return (
                f"linear {values['linear_mps']:.4f} m/s, angular {values['angular_rps']:.4f} rad/s, "
                f"total {values['total']:.4f}"
            )

        return "\n".join(
            [
                f"{self.bag}: {self.model}",
                f"observations {self.observations}, answered {self.answered}, scored {self.scored_frames}, "
                f"rejected {self.rejected}, inference errors {self.inference_errors}, "
                f"Twists {self.twists}, {self.wall_s:.1f} s",
                f"MAE vs expert, model output: {maes(self.model_mae)}",
                f"MAE vs expert, Twist sent:   {maes(self.commanded_mae)}",
                "observation->Twist ms: "
                + ", ".join(f"{k} {v:.2f}" for k, v in latency.items())
                + "; inference ms: "
                + ", ".join(f"{k} {v:.2f}" for k, v in inference.items()),
            ]
        )


def _check_file(path: Path | None, what: str) -> None:
    if path is not None and not path.is_file():
        msg = f"{what} {path}: no such file"
        raise PipelineError(msg)


class _Answers:
    """The policy node's answers, and the observations (with their expert labels) they answer."""

    def __init__(self) -> None:
        self.answers: list[Any] = []
        self.expert_by_stamp: dict[int, npt.NDArray[np.float64]] = {}
        self.twists = 0

    def on_answer(self, answer: Any) -> None:
        self.answers.append(answer)

    def on_observation(self, message: Any) -> None:
        stamp_ns = message.header.stamp.sec * 1_000_000_000 + message.header.stamp.nanosec
        if message.action_known:
            expert = np.array([message.action.linear.x, message.action.angular.z], np.float64)
        else:
            expert = np.full(2, np.nan)
        self.expert_by_stamp[stamp_ns] = expert

    def on_twist(self, _message: Any) -> None:
        self.twists += 1


def _mae_dict(predicted: npt.NDArray[Any], expert: npt.NDArray[Any]) -> tuple[dict[str, float], int]:
    linear, angular, scored = mae(predicted, expert) if len(expert) else (math.nan, math.nan, 0)
    return {"linear_mps": linear, "angular_rps": angular, "total": (linear + angular) / 2}, scored


def replay(
    bag: Path | str,
    model: Path | str,
    *,
    params: Path | str | None = None,
    policy_params: Path | str | None = None,
    domain_id: int | None = None,
    answer_timeout_s: float = 30.0,
) -> ReplayResult:
    """Replay one episode through enavi-sync-node and enavi-policy-node (module docstring).

    Args:
        bag: the episode folder.
        model: an exported ``.onnx`` file or a checkpoint folder.
        params: sync parameters file (``enavi-convert --params``); None: the defaults.
        policy_params: enavi-policy-node parameters file; None: the node's defaults.
        domain_id: the private graph's ROS domain (see :func:`private_ros`).
        answer_timeout_s: longest wait, wall clock, for the policy to answer one observation.

    Raises:
        EnaviError: the bag, model or a parameters file cannot be used, or a node stops answering.
    """
    from enavi_sync.core.episode_source import open_source, raw_messages  # noqa: PLC0415
    from enavi_sync.core.sync_params import SyncParams, load_params_file  # noqa: PLC0415

    bag, model = Path(bag), Path(model)
    params = Path(params) if params is not None else None
    policy_params = Path(policy_params) if policy_params is not None else None
    _check_file(params, "--params")
    _check_file(policy_params, "--policy-params")
    if not model.exists():
        msg = f"model {model}: no such file or folder"
        raise PipelineError(msg)
    if not (bag / "metadata.yaml").is_file():
        msg = f"{bag}: not a recorded episode (no rosbag2 metadata.yaml in it)"
        raise PipelineError(msg)
    sync_params = load_params_file(params) if params is not None else SyncParams()
    source = open_source(bag, sync_params)
    started = time.monotonic()
    answers = _Answers()
    with private_ros(domain_id) as (context, executor):
        from enavi_msgs.msg import SyncedObservation  # noqa: PLC0415 - ROS is loaded here only
        from geometry_msgs.msg import Twist  # noqa: PLC0415
        from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: PLC0415

        from enavi_policy.runtime.policy_node import PolicyNode  # noqa: PLC0415
        from enavi_sync.node import SyncNode  # noqa: PLC0415

        sync_node = ros_call(
            "enavi-sync-node", lambda: SyncNode(context=context, cli_args=sync_arguments(params))
        )
        overrides, policy_args = policy_parameters(model, policy_params, REPLAY_COMMAND_TOPIC)
        try:
            policy = ros_call(
                "enavi-policy-node",
                lambda: PolicyNode(
                    context=context,
                    parameter_overrides=overrides,
                    cli_args=policy_args or None,
                    answer_listener=answers.on_answer,
                ),
            )
        except BaseException:
            sync_node.destroy_node()
            raise
        player = BagPlayer(
            context=context,
            executor=executor,
            sync_node=sync_node,
            policy=policy,
            params=sync_params,
            answer_timeout_s=answer_timeout_s,
        )
        try:
            player.node.create_subscription(
                SyncedObservation,
                sync_node.node_params.observation_topic,
                answers.on_observation,
                QoSProfile(depth=200, reliability=ReliabilityPolicy.BEST_EFFORT),
            )
            player.node.create_subscription(Twist, REPLAY_COMMAND_TOPIC, answers.on_twist, 100)
            player.connect(observation_subscribers=2)
            player.play_messages(raw_messages(source))
            player.finish()
            counts = {
                "observations": sync_node.published,
                "rejected": policy.counters["observations_rejected"],
                "inference_errors": policy.counters["inference_errors"],
            }
            description = policy.runner.description
            if counts["observations"] and not policy.counters["inferences"]:
                msg = (
                    f"{bag}: the policy answered none of the {counts['observations']} observations "
                    f"({policy.last_error or 'no reason given'})"
                )
                raise PipelineError(msg)
        finally:
            for node in (player.node, policy, sync_node):
                executor.remove_node(node)
                node.destroy_node()
    return _result(bag, description, answers, counts, time.monotonic() - started)


def _result(
    bag: Path, description: str, answers: _Answers, counts: dict[str, int], wall_s: float
) -> ReplayResult:
    answered = [a for a in answers.answers if a.command is not None]
    nan_pair = np.full(2, np.nan)
    expert = np.array([answers.expert_by_stamp.get(a.stamp_ns, nan_pair) for a in answered]).reshape(-1, 2)
    model_actions = np.array([a.action for a in answered], np.float64).reshape(-1, 2)
    commands = np.array(
        [(a.command.linear_mps, a.command.angular_rps) for a in answered], np.float64
    ).reshape(-1, 2)
    model_mae, scored = _mae_dict(model_actions, expert)
    commanded_mae, _ = _mae_dict(commands, expert)
    frames = [
        {
            "stamp_ns": a.stamp_ns,
            "expert": expert[i].tolist(),
            "model": model_actions[i].tolist(),
            "twist": commands[i].tolist(),
            "latency_ms": 1e3 * a.receive_to_publish_s,
        }
        for i, a in enumerate(answered)
    ]
    return ReplayResult(
        bag=str(bag),
        model=description,
        observations=int(counts["observations"]),
        answered=len(answered),
        scored_frames=scored,
        model_mae=model_mae,
        commanded_mae=commanded_mae,
        latency_ms={
            "observation_to_twist": percentiles_ms([a.receive_to_publish_s for a in answered]),
            "inference": percentiles_ms([a.inference_s for a in answers.answers]),
        },
        twists=answers.twists,
        rejected=int(counts["rejected"]),
        inference_errors=int(counts["inference_errors"]),
        wall_s=wall_s,
        frames=frames,
    )


class BagPlayer:
    """Plays serialized bag messages into a sync node and a policy node on simulation time.

    Every message is published after ``/clock`` has reached its log time (both nodes have seen
    it), and the player then waits until the sync node has taken it and the policy node has
    answered (or refused) every observation the sync node published, so that nothing is dropped
    and the nodes see the recorded timing whatever their speed. The player adds the nodes to
    ``executor``; add subscriptions to :attr:`node` before calling :meth:`connect`.

    Args:
        context: the rclpy context of the nodes.
        executor: the executor that spins them.
        sync_node: an :class:`enavi_sync.node.SyncNode` with ``use_sim_time``.
        policy: an :class:`enavi_policy.runtime.policy_node.PolicyNode` with ``use_sim_time``.
        params: the sync parameters (topic names).
        answer_timeout_s: longest wait, wall clock, for the policy to answer one observation.
    """

    def __init__(
        self,
        *,
        context: Any,
        executor: Any,
        sync_node: Any,
        policy: Any,
        params: Any,
        answer_timeout_s: float = 30.0,
    ) -> None:
        import rclpy  # noqa: PLC0415
        from event_camera_msgs.msg import EventPacket  # noqa: PLC0415
        from geometry_msgs.msg import Twist  # noqa: PLC0415
        from nav_msgs.msg import Odometry  # noqa: PLC0415
        from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data  # noqa: PLC0415
        from rosgraph_msgs.msg import Clock  # noqa: PLC0415
        from sensor_msgs.msg import Image  # noqa: PLC0415

        self.executor = executor
        self.sync_node = sync_node
        self.policy = policy
        self.answer_timeout_s = answer_timeout_s
        self.node = rclpy.create_node("enavi_replay_player", context=context, start_parameter_services=False)
        """The player's own node (publishers; callers add their subscriptions here)."""
        reliable = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        self.publishers = {
            "events": self.node.create_publisher(EventPacket, params.events_topic, qos_profile_sensor_data),
            "image": self.node.create_publisher(Image, params.image_topic, qos_profile_sensor_data),
            "odom": self.node.create_publisher(Odometry, params.odom_topic, reliable),
            "commands": self.node.create_publisher(Twist, params.commands_topic, reliable),
        }
        self.clock = self.node.create_publisher(Clock, "/clock", 10)
        self._clock_type = Clock
        for node in (sync_node, policy, self.node):
            executor.add_node(node)
        self.now_ns = 0
        """The simulation time last published, ns."""

    def connect(self, observation_subscribers: int = 1) -> None:
        """Wait until the nodes have discovered each other.

        Args:
            observation_subscribers: subscribers of the observations the sync node must see
                (the policy node, plus any the caller added).

        Raises:
            PipelineError: not within 10 s.
        """
        sync_node, policy = self.sync_node, self.policy
        self._wait(
            lambda: (
                all(p.get_subscription_count() >= 1 for p in [*self.publishers.values(), self.clock])
                and sync_node.count_subscribers(sync_node.node_params.observation_topic)
                >= observation_subscribers
                and policy.count_subscribers("/clock") >= 1
            ),
            "discovery of the nodes",
        )

    def set_clock(self, now_ns: int) -> None:
        """Publish ``/clock`` = ``now_ns`` and wait until both nodes' clocks show it."""
        if now_ns == self.now_ns:
            return
        clock = self._clock_type()
        clock.clock.sec, clock.clock.nanosec = divmod(now_ns, 1_000_000_000)
        self.clock.publish(clock)
        self.now_ns = now_ns
        self._wait(
            lambda: (
                self.sync_node.get_clock().now().nanoseconds == now_ns
                and self.policy.get_clock().now().nanoseconds == now_ns
            ),
            "the clock",
        )

    def _wait(self, condition: Callable[[], bool], what: str, timeout_s: float = _TAKE_TIMEOUT_S) -> None:
        if not spin_until(self.executor, condition, timeout_s):
            msg = f"{what}: nothing within {timeout_s:.0f} s"
            raise PipelineError(msg)

    def settle(self) -> None:
        """Wait until the policy has answered (or refused) every observation the sync node published."""
        sync_node, counters = self.sync_node, self.policy.counters

        def answered() -> bool:
            received = counters["observations_received"]
            done = (
                counters["inferences"]
                + counters["observations_rejected"]
                + counters["inference_errors"]
                + counters["observations_skipped_busy"]
                + counters["inferences_superseded"]
            )
            return bool(received >= sync_node.published and done >= received)

        self._wait(answered, "the policy's answer to an observation", self.answer_timeout_s)

    def play(self, role: str, log_ns: int, raw: bytes) -> None:
        """Publish one message at its log time; wait until it is taken and any observation answered."""
        self.set_clock(log_ns)
        before = self.sync_node.received[role]
        self.publishers[role].publish(bytes(raw))
        self._wait(lambda: self.sync_node.received[role] > before, f"a {role} message at the sync node")
        self.settle()

    def play_events(self, batch: list[tuple[int, bytes]]) -> None:
        """Publish consecutive event packets (clock at the last one's log time); wait as :meth:`play`."""
        self.set_clock(batch[-1][0])
        before = self.sync_node.received["events"]
        for _, raw in batch:
            self.publishers["events"].publish(bytes(raw))
        self._wait(
            lambda: self.sync_node.received["events"] >= before + len(batch), "event packets at the sync node"
        )
        self.settle()

    def play_messages(self, messages: Iterable[tuple[str, int, bytes, str]]) -> None:
        """Play ``(role, log ns, raw, type)`` messages in order (consecutive event packets together)."""
        batch: list[tuple[int, bytes]] = []
        for role, log_ns, raw, _ in messages:
            if role == "events":
                batch.append((log_ns, raw))
                if len(batch) >= _EVENT_BATCH:
                    self.play_events(batch)
                    batch = []
                continue
            if batch:
                self.play_events(batch)
                batch = []
            self.play(role, log_ns, raw)
        if batch:
            self.play_events(batch)

    def run_clock(self, duration_s: float, step_s: float = 0.01) -> None:
        """Let simulation time run on by ``duration_s`` in steps, spinning and settling after each."""
        end_ns = self.now_ns + round(duration_s * 1e9)
        while self.now_ns < end_ns:
            self.set_clock(min(self.now_ns + round(step_s * 1e9), end_ns))
            spin_until(self.executor, lambda: False, 0.002)
            self.settle()

    def finish(self) -> None:
        """Run the clock past the sync node's ``odom_timeout_s``: its last frames go out and are answered."""
        self.run_clock(self.sync_node.node_params.odom_timeout_s + 0.2)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="enavi-replay",
        description="Replay a recorded episode through enavi-sync-node and enavi-policy-node in one "
        "process; print the MAE against the expert and the observation->Twist latency.",
    )
    parser.add_argument("bag", type=Path, help="episode folder (rosbag2 + sidecars)")
    parser.add_argument(
        "--model",
        "--checkpoint",
        dest="model",
        type=Path,
        required=True,
        help="exported .onnx file or checkpoint folder",
    )
    add_pipeline_arguments(parser)
    return parser


@command("enavi-replay")
def main(argv: list[str] | None = None) -> int:
    """Replay one episode; see the module docstring. Returns the exit status."""
    args = _parser().parse_args(sys.argv[1:] if argv is None else argv)
    check_pipeline_arguments(args)
    result = replay(
        args.bag, args.model, params=args.params, policy_params=args.policy_params, domain_id=args.domain_id
    )
    print(result.summary())
    if args.json is not None:
        write_json(args.json, result.to_json(), overwrite=args.overwrite)
    return 0


if __name__ == "__main__":
    sys.exit(main())
