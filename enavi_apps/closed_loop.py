r"""``enavi-closed-loop``: a policy (or the detector+PID baseline) drives the synthetic robot.

::

    enavi-closed-loop --model CKPT_DIR|MODEL.onnx | --baseline GAINS | --expert \
        [--map office_a] [--path P1] [--subject S1] [--light normal|low] [--duration-s 20] [--seed 0] \
        [--start-fraction 0] [--event-size 640x360] [--rgb-size 400x320] \
        [--detector hog|yolo|oracle] [--yolo-weights FILE] \
        [--params SYNC.yaml] [--policy-params POLICY.yaml] [--json FILE] [--overwrite] [--domain-id N]

One process, a private ROS context (no discovery beyond the process, as enavi-replay's), one
executor, simulation time: ``enavi-sim-node`` (the world, no expert; the episode spec from the
flags), ``enavi-sync-node`` (``--params``) and ``enavi-policy-node`` (``use_sim_time``, enabled,
``require_teleop: false``, ``max_linear_mps: 0.7`` — the simulated Kobuki's top speed, which the
expert uses — unless ``--policy-params`` says otherwise), wired by their default topics exactly as
on the robot. Lock-step: the world steps to the next frame only once the sync node has taken all
it published and the policy has answered every observation, so the metrics do not depend on how
fast or busy this machine is (the same run gives the same numbers); a command acts in the world
at the simulated instant of the frame it answers, plus the base's own latency.

The baseline is a backend of the policy node (``backend: baseline``: the detector on each
observation's RGB image, then the PID controllers of :mod:`enavi_policy.model.baseline`, stepped per
observation by :class:`~enavi_policy.model.baseline.OnlinePid`, with gains from an ``enavi-eval``
report or a JSON file), so it drives through the same clamps, acceleration limits and timeouts
as the policies. ``--detector oracle`` gives the baseline the simulator's ground truth instead of
a detector: enavi-sim-node publishes each frame's person box (``/enavi_sim/person_truth``,
``enavi_msgs/PersonTruth``, stamped with the frame's stamp) and the policy node's baseline backend
pairs it with the observation of the same stamp, in the output pixels that enavi-eval's offline
oracle reads from ``ground_truth/person_bbox_px`` (the same function maps both), so the control
part is judged alone, with a detector that never misses. ``--expert`` is the reference: the
simulated teleoperator drives the same episode (no sensors, no ROS).

Printed (and written with ``--json``): the final ``enavi_msgs/FollowingMetrics`` of the run
(time with the person in view, distance kept, losses, collisions, distance travelled, path
progress), with the episode spec, the driver, and the observation->Twist latency (wall clock).

Exit status 0 on success; a model, gains file or parameter that cannot be used ends with one line
and status 1.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path
from typing import Any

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

__all__ = [
    "CLOSED_LOOP_POLICY_DEFAULTS",
    "ClosedLoopResult",
    "EpisodeSetup",
    "expert_metrics",
    "main",
    "run_closed_loop",
]

CLOSED_LOOP_POLICY_DEFAULTS: dict[str, Any] = {"max_linear_mps": 0.7}
"""Policy-node settings of a closed-loop run beyond the node's own defaults (``--policy-params``
and the flags override them): the speed limit is the simulated Kobuki's top speed, 0.7 m/s, as the
expert drives up to it; the robot's params file keeps 0.5."""

_GATE_TIMEOUT_S = 60.0  # longest wall wait for the policy to answer one frame (a slow detector)
_TRANSPORT_TIMEOUT_S = 2.0  # a message not taken by then was lost in DDS
_METRIC_FIELDS = (
    "elapsed_s",
    "person_in_view_fraction",
    "mean_distance_m",
    "mean_distance_error_m",
    "target_distance_m",
    "losses",
    "loss_after_s",
    "collisions",
    "travelled_m",
    "path_progress_fraction",
    "finished",
)


@dataclasses.dataclass(frozen=True)
class EpisodeSetup:
    """The simulated episode a closed-loop run drives (enavi-sim-node's parameters).

    The sensor sizes should be those of the episodes the model was trained on (``enavi-sim
    --event-size/--rgb-size``): the output image is the same size either way, but the event counts
    per output pixel and the RGB warp are not.
    """

    map: str = "office_a"
    path: str = "P1"
    subject: str = "S1"
    lighting: str = "normal"
    duration_s: float = 20.0
    seed: int = 0
    event_width: int = 640
    event_height: int = 360
    rgb_width: int = 400
    rgb_height: int = 320
    start_fraction: float = 0.0


@dataclasses.dataclass(frozen=True)
class ClosedLoopResult:
    """One closed-loop run (``to_json()`` is what ``--json`` writes).

    Attributes:
        episode: the episode spec.
        driver: ``{"kind": "policy" | "baseline", "model": description, "path": ...}``.
        metrics: the final ``enavi_msgs/FollowingMetrics`` as a mapping of its fields.
        frames: observations the sync node published.
        answered: observations the policy answered.
        commands: Twists the policy node published (zeros included).
        zeros: zero Twists among them.
        latency_ms: ``{"observation_to_twist": {...}, "inference": {...}}`` (wall clock, ms).
        lost: messages lost between the nodes (best-effort topics), per kind; the world went on.
        answer_timeouts: frames the world went on without the policy's answer (none in 60 s).
        wall_s: the run's duration.
        baseline_boxes: the baseline's person box per observation it answered, ``{"stamp_ns",
            "box_px": [x0, y0, x1, y1] in output pixels, NaN (null in JSON) when nobody was
            found}``; empty for a policy.
    """

    episode: dict[str, Any]
    driver: dict[str, str]
    metrics: dict[str, Any]
    frames: int
    answered: int
    commands: int
    zeros: int
    latency_ms: dict[str, dict[str, float]]
    lost: dict[str, int]
    answer_timeouts: int
    wall_s: float
    baseline_boxes: list[dict[str, Any]] = dataclasses.field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        """The result as a JSON-ready mapping (NaN as null)."""
        return dict(json_ready(dataclasses.asdict(self)))

    def summary(self) -> str:
        """A few lines for the terminal."""
        m = self.metrics
        e = self.episode
        return "\n".join(
            [
                f"{e['map']} {e['path']} {e['subject']} {e['lighting']} light, {e['duration_s']:.1f} s, "
                f"seed {e['seed']}: {self.driver['model']}",
                f"in view {m['person_in_view_fraction']:.3f}, mean distance {m['mean_distance_m']:.2f} m "
                f"(target {m['target_distance_m']:.2f}, mean error {m['mean_distance_error_m']:.2f}), "
                f"losses {m['losses']}, collisions {m['collisions']}, travelled {m['travelled_m']:.2f} m, "
                f"path progress {m['path_progress_fraction']:.3f}",
                f"frames {self.frames}, answered {self.answered}, "
                f"Twists {self.commands} ({self.zeros} zero), "
                f"observation->Twist p50 {self.latency_ms['observation_to_twist']['p50']:.1f} ms, "
                f"p99 {self.latency_ms['observation_to_twist']['p99']:.1f} ms, {self.wall_s:.0f} s"
                + (f"; lost in transport {self.lost}" if any(self.lost.values()) else "")
                + (f"; {self.answer_timeouts} frames unanswered" if self.answer_timeouts else ""),
            ]
            + (
                [f"baseline: person found in {self.detections()} of {len(self.baseline_boxes)} observations"]
                if self.driver["kind"] == "baseline"
                else []
            )
        )

    def detections(self) -> int:
        """Observations in which the baseline found the person."""
        return sum(
            1
            for item in self.baseline_boxes
            if all(v is not None and math.isfinite(v) for v in item["box_px"])
        )


def run_closed_loop(
    setup: EpisodeSetup,
    *,
    model: Path | str | None = None,
    baseline: Path | str | None = None,
    detector: str = "hog",
    yolo_weights: Path | str = "yolov8n.pt",
    params: Path | str | None = None,
    policy_params: Path | str | None = None,
    sim_overrides: dict[str, Any] | None = None,
    domain_id: int | None = None,
) -> ClosedLoopResult:
    """Drive one simulated episode with a policy (``model``) or the baseline (``baseline`` gains).

    The world steps one frame at a time, and only once the sync node has taken everything it
    published and the policy has answered every observation (lock-step on simulation time), so
    the result does not depend on how fast this machine is.

    Args:
        setup: the episode.
        model: an exported ``.onnx`` file or a checkpoint folder.
        baseline: an ``enavi-eval`` report (folder or ``report.json``) or gains JSON (instead of
            ``model``).
        detector: the baseline's detector, ``hog``, ``yolo`` or ``oracle`` (the simulator's truth).
        yolo_weights: the YOLO weight file.
        params: the sync node's parameters file (None: its defaults).
        policy_params: the policy node's parameters file (None: its defaults and
            :data:`CLOSED_LOOP_POLICY_DEFAULTS`).
        sim_overrides: further enavi-sim-node parameters (e.g. smaller sensors in tests).
        domain_id: the private graph's ROS domain.

    Raises:
        EnaviError: a model, gains file, parameter or file that cannot be used.
    """
    if (model is None) == (baseline is None):
        msg = "give a model or baseline gains (one of them)"
        raise PipelineError(msg)
    driver_path = Path(model if model is not None else baseline)  # type: ignore[arg-type]
    for path, what in ((params, "--params"), (policy_params, "--policy-params")):
        if path is not None and not Path(path).is_file():
            msg = f"{what} {path}: no such file"
            raise PipelineError(msg)
    if not driver_path.exists():
        msg = f"{'model' if model is not None else 'baseline gains'} {driver_path}: no such file or folder"
        raise PipelineError(msg)
    extra: dict[str, Any] = {} if policy_params is not None else dict(CLOSED_LOOP_POLICY_DEFAULTS)
    if baseline is not None:
        extra.update(backend="baseline", baseline_detector=detector, yolo_weights=str(yolo_weights))
    overrides, policy_args = policy_parameters(
        driver_path, Path(policy_params) if policy_params else None, "commands/velocity", **extra
    )
    started = time.monotonic()
    answers: list[Any] = []
    with private_ros(domain_id) as (context, executor):
        nodes = _Nodes()
        try:
            nodes.build(
                context,
                sync_args=sync_arguments(Path(params) if params else None),
                policy_overrides=overrides,
                policy_args=policy_args,
                on_answer=answers.append,
                sim_values={**dataclasses.asdict(setup), **(sim_overrides or {})},
            )
            for node in nodes.all:
                executor.add_node(node)
            nodes.gate.arm(executor, nodes.listener)
            while not nodes.sim.finished:
                executor.spin_once(timeout_sec=0.01)
            spin_until(executor, lambda: bool(nodes.finals) and nodes.gate.idle(), 10.0)
            metrics = _metrics(nodes.finals[-1] if nodes.finals else None, nodes.sim)
            counts = {
                "frames": nodes.sync.published,
                "commands": nodes.policy.counters["commands_published"],
                "zeros": nodes.policy.counters["zeros_published"],
            }
            description = nodes.policy.runner.description
            boxes = [
                {"stamp_ns": stamp_ns, "box_px": [float(v) for v in box]}
                for stamp_ns, box in getattr(nodes.policy.runner, "boxes_seen", ())
            ]
            lost, answer_timeouts = dict(nodes.gate.lost), nodes.gate.answer_timeouts
        finally:
            for node in reversed(nodes.all):
                if node in executor.get_nodes():
                    executor.remove_node(node)
                node.destroy_node()
    answered = [a for a in answers if a.command is not None]
    return ClosedLoopResult(
        episode=dataclasses.asdict(setup),
        driver={
            "kind": "policy" if model is not None else "baseline",
            "model": description,
            "path": str(driver_path),
        },
        metrics=metrics,
        frames=int(counts["frames"]),
        answered=len(answered),
        commands=int(counts["commands"]),
        zeros=int(counts["zeros"]),
        latency_ms={
            "observation_to_twist": percentiles_ms([a.receive_to_publish_s for a in answered]),
            "inference": percentiles_ms([a.inference_s for a in answers]),
        },
        lost=lost,
        answer_timeouts=answer_timeouts,
        wall_s=time.monotonic() - started,
        baseline_boxes=boxes,
    )


class _Nodes:
    """The closed loop's nodes, made in order (each one that was made is destroyed afterwards)."""

    def __init__(self) -> None:
        self.all: list[Any] = []
        self.finals: list[Any] = []

    def build(
        self,
        context: Any,
        *,
        sync_args: list[str],
        policy_overrides: dict[str, Any],
        policy_args: list[str],
        on_answer: Any,
        sim_values: dict[str, Any],
    ) -> None:
        import rclpy  # noqa: PLC0415 - ROS is loaded here only
        from enavi_msgs.msg import FollowingMetrics  # noqa: PLC0415
        from rclpy.parameter import Parameter  # noqa: PLC0415
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: PLC0415

        from enavi_policy.runtime.policy_node import PolicyNode  # noqa: PLC0415
        from enavi_sim.config import SimError  # noqa: PLC0415
        from enavi_sim.node import SimNode  # noqa: PLC0415
        from enavi_sync.node import SyncNode  # noqa: PLC0415

        self.sync = ros_call("enavi-sync-node", lambda: SyncNode(context=context, cli_args=sync_args))
        self.all.append(self.sync)
        self.policy = ros_call(
            "enavi-policy-node",
            lambda: PolicyNode(
                context=context,
                parameter_overrides=policy_overrides,
                cli_args=policy_args or None,
                answer_listener=on_answer,
            ),
        )
        self.all.append(self.policy)
        self.gate = _PipelineGate(self.sync, self.policy)
        try:
            self.sim = SimNode(
                context=context,
                parameter_overrides=[Parameter(k, value=v) for k, v in sim_values.items()],
                step_gate=self.gate,
            )
        except SimError as error:
            raise PipelineError(str(error)) from error
        self.gate.sim = self.sim
        self.all.append(self.sim)
        listener = rclpy.create_node("enavi_closed_loop", context=context, start_parameter_services=False)
        self.all.append(listener)
        self.listener = listener
        latched = QoSProfile(
            depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
        )

        def on_metrics(message: Any) -> None:
            if message.finished:
                self.finals.append(message)

        listener.create_subscription(FollowingMetrics, "/enavi_sim/metrics", on_metrics, latched)


def expert_metrics(setup: EpisodeSetup, *, sim_overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """The simulated teleoperator's own following metrics on the same episode (the reference).

    The world runs with its expert driving and no sensors (the person's walk, drawn from its own
    seeded stream, is the one the closed-loop drivers meet); no ROS.

    Raises:
        EnaviError: a bad episode spec (as enavi-sim-node would refuse it).
    """
    from enavi_sim.config import SimError  # noqa: PLC0415
    from enavi_sim.node import SimNodeConfig  # noqa: PLC0415
    from enavi_sim.world import LOSS_AFTER_S, World  # noqa: PLC0415

    try:
        config = SimNodeConfig(**{**dataclasses.asdict(setup), **(sim_overrides or {})})
        world = World(config.world(), config.episode(), external_driver=False, sensors=False)
    except SimError as error:
        raise PipelineError(str(error)) from error
    while not world.done:
        world.step_period()
    return {**world.metrics.summary(), "loss_after_s": LOSS_AFTER_S, "finished": True}


def _metrics(message: Any, sim: Any) -> dict[str, Any]:
    if message is not None:
        return {name: getattr(message, name) for name in _METRIC_FIELDS}
    summary = dict(sim.final_metrics or {})  # the latched message did not arrive: the node's own copy
    summary.setdefault("finished", True)
    summary.setdefault("loss_after_s", math.nan)
    return summary


class _PipelineGate:
    """True when the sync node has taken all the world published and the policy has answered.

    Best-effort messages lost in DDS would hold the world forever: a message not taken within
    ``_TRANSPORT_TIMEOUT_S`` (wall; in-process delivery takes milliseconds) is counted as lost and
    no longer waited for. An answer is waited for up to ``_GATE_TIMEOUT_S`` (a slow model).
    Until :meth:`arm` is called (the nodes have discovered each other) the world waits.
    """

    def __init__(self, sync_node: Any, policy: Any) -> None:
        self.sync_node = sync_node
        self.policy = policy
        self.sim: Any = None
        self.armed = False
        self.lost: dict[str, int] = dict.fromkeys(
            ("events", "image", "odom", "observations", "person_truth"), 0
        )
        """Messages given up on, per kind."""
        self.answer_timeouts = 0
        """Frames the world went on without the policy's answer."""
        self._given_up_answers = 0
        self._waiting_since: float | None = None

    def arm(self, executor: Any, clock_node: Any) -> None:
        """Wait (wall clock, bounded) until the topics are connected, then let the world step.

        Before the first step the nodes on simulation time are told the world's start time (by
        ``clock_node``), so that the first observation is not judged against time zero.
        """
        from rosgraph_msgs.msg import Clock  # noqa: PLC0415

        sim, sync_node, params = self.sim, self.sync_node, self.sync_node.params
        connected = spin_until(
            executor,
            lambda: (
                all(
                    sync_node.count_publishers(topic) >= 1
                    for topic in (params.events_topic, params.image_topic, params.odom_topic)
                )
                and sync_node.count_subscribers(sync_node.node_params.observation_topic) >= 1
                and sim.count_publishers(sim.config.command_topic) >= 1
                and self.policy.count_publishers("/clock") >= 1
            ),
            timeout_s=10.0,
        )
        if not connected:
            msg = "the closed loop's nodes did not discover each other within 10 s"
            raise PipelineError(msg)
        start_ns = int(sim.world.clocks.host_ns(sim.world.time_s))
        publisher = clock_node.create_publisher(Clock, "/clock", 1)
        message = Clock()
        message.clock.sec, message.clock.nanosec = divmod(start_ns, 1_000_000_000)

        def started() -> bool:
            publisher.publish(message)
            return all(n.get_clock().now().nanoseconds == start_ns for n in (self.policy, sync_node))

        if not spin_until(executor, started, 10.0):
            msg = "the closed loop's nodes did not take the simulation clock within 10 s"
            raise PipelineError(msg)
        clock_node.destroy_publisher(publisher)
        self.armed = True

    def _missing(self) -> dict[str, int]:
        """Messages published and neither taken nor given up on yet, per kind."""
        received, published = self.sync_node.received, self.sim.published
        missing = {k: published[k] - received[k] - self.lost[k] for k in ("events", "image", "odom")}
        missing["observations"] = (
            self.sync_node.published
            - self.policy.counters["observations_received"]
            - self.lost["observations"]
        )
        if getattr(self.policy.runner, "truth", None) is not None:  # the oracle waits for its truth
            missing["person_truth"] = (
                published["person_truth"]
                - self.policy.counters["oracle_truths_received"]
                - self.lost["person_truth"]
            )
        return missing

    def _unanswered(self) -> int:
        counters = self.policy.counters
        done = (
            counters["inferences"]
            + counters["observations_rejected"]
            + counters["inference_errors"]
            + counters["observations_skipped_busy"]
            + counters["inferences_superseded"]
        )
        return int(counters["observations_received"] - done - self._given_up_answers)

    def idle(self) -> bool:
        """The sync node has taken everything the world published; the policy answered it all."""
        return all(n <= 0 for n in self._missing().values()) and self._unanswered() <= 0

    def __call__(self) -> bool:
        """Whether the world may step: :meth:`idle`, or given up waiting (class docstring)."""
        if not self.armed:
            return False
        if self.idle():
            self._waiting_since = None
            return True
        now = time.monotonic()
        if self._waiting_since is None:
            self._waiting_since = now
        waited_s = now - self._waiting_since
        missing = self._missing()
        if any(n > 0 for n in missing.values()):
            if waited_s > _TRANSPORT_TIMEOUT_S:
                for kind, count in missing.items():
                    self.lost[kind] += max(count, 0)
                self._waiting_since = now
            return False
        if waited_s > _GATE_TIMEOUT_S:
            self.answer_timeouts += 1
            self._given_up_answers += max(self._unanswered(), 0)
            self._waiting_since = None
            return True
        return False


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="enavi-closed-loop",
        description="Drive one synthetic episode with a policy or the detector+PID baseline "
        "(enavi-sim-node + enavi-sync-node + enavi-policy-node in one process) and print the "
        "following metrics.",
    )
    driver = parser.add_mutually_exclusive_group(required=True)
    driver.add_argument("--model", type=Path, help="exported .onnx file or checkpoint folder")
    driver.add_argument(
        "--baseline",
        type=Path,
        metavar="GAINS",
        help="enavi-eval report folder or gains JSON of the baseline",
    )
    driver.add_argument(
        "--expert", action="store_true", help="the reference: the simulated teleoperator drives (no ROS)"
    )
    parser.add_argument(
        "--detector",
        default="hog",
        choices=("hog", "yolo", "oracle"),
        help="the baseline's detector (default hog; oracle: the simulator's ground-truth box)",
    )
    parser.add_argument("--yolo-weights", type=Path, default=Path("yolov8n.pt"), help="YOLO weight file")
    parser.add_argument("--map", default="office_a", help="map (default office_a)")
    parser.add_argument("--path", default="P1", help="the person's path (default P1)")
    parser.add_argument("--subject", default="S1", help="subject (default S1)")
    parser.add_argument("--light", default="normal", help="lighting: normal or low (default normal)")
    parser.add_argument("--duration-s", type=float, default=20.0, help="simulated seconds (default 20)")
    parser.add_argument("--seed", type=int, default=0, help="episode seed (default 0)")
    parser.add_argument(
        "--start-fraction",
        type=float,
        default=0.0,
        help="where along its path the episode starts, 0..1 (default 0: the path's start, a straight)",
    )
    parser.add_argument(
        "--event-size",
        default="640x360",
        help="event sensor WxH, as the model's training episodes (enavi-sim --event-size; default 640x360)",
    )
    parser.add_argument(
        "--rgb-size",
        default="400x320",
        help="RGB camera WxH, as the model's training episodes (enavi-sim --rgb-size; default 400x320)",
    )
    add_pipeline_arguments(parser)
    return parser


@command("enavi-closed-loop")
def main(argv: list[str] | None = None) -> int:
    """Drive one episode; see the module docstring. Returns the exit status."""
    args = _parser().parse_args(sys.argv[1:] if argv is None else argv)
    check_pipeline_arguments(args)
    if not 0.2 <= args.duration_s <= 3600:
        msg = f"--duration-s {args.duration_s}: must be in 0.2..3600"
        raise PipelineError(msg)
    if not 0.0 <= args.start_fraction <= 1.0:
        msg = f"--start-fraction {args.start_fraction}: must be in 0..1"
        raise PipelineError(msg)
    from enavi_sim.cli import parse_size  # noqa: PLC0415 - the simulator's own size syntax (SimError)

    event_size = parse_size(args.event_size, "--event-size")
    rgb_size = parse_size(args.rgb_size, "--rgb-size")
    setup = EpisodeSetup(
        args.map,
        args.path,
        args.subject,
        args.light,
        args.duration_s,
        args.seed,
        *event_size,
        *rgb_size,
        start_fraction=args.start_fraction,
    )
    if args.expert:
        started = time.monotonic()
        metrics = expert_metrics(setup)
        result = ClosedLoopResult(
            episode=dataclasses.asdict(setup),
            driver={"kind": "expert", "model": "the simulated teleoperator", "path": ""},
            metrics=metrics,
            frames=0,
            answered=0,
            commands=0,
            zeros=0,
            latency_ms={"observation_to_twist": percentiles_ms([]), "inference": percentiles_ms([])},
            lost={},
            answer_timeouts=0,
            wall_s=time.monotonic() - started,
        )
        print(result.summary())
        if args.json is not None:
            write_json(args.json, result.to_json(), overwrite=args.overwrite)
        return 0
    result = run_closed_loop(
        setup,
        model=args.model,
        baseline=args.baseline,
        detector=args.detector,
        yolo_weights=args.yolo_weights,
        params=args.params,
        policy_params=args.policy_params,
        domain_id=args.domain_id,
    )
    print(result.summary())
    if args.json is not None:
        write_json(args.json, result.to_json(), overwrite=args.overwrite)
    return 0


if __name__ == "__main__":
    sys.exit(main())
