"""enavi-policy-node: synchronized observations in, safe velocity commands out.

Topics and services (names relative to the node's namespace unless absolute; parameters in
brackets; QoS as in docs/CONTRACTS.md):

- subscribes ``/enavi/observation`` [``observation_topic``], ``enavi_msgs/SyncedObservation``,
  best-effort, KeepLast [``observation_qos_depth``];
- subscribes ``/enavi_teleop/active`` [``teleop_active_topic``], ``std_msgs/Bool``, reliable,
  volatile depth 1 — volatile on purpose: a heartbeat latched long ago must not look fresh to a
  node that starts late;
- publishes ``commands/velocity`` [``velocity_topic``], ``geometry_msgs/Twist`` (``TwistStamped``
  with ``stamped``), reliable depth 10;
- publishes ``/diagnostics``, ``diagnostic_msgs/DiagnosticArray``, every ``diagnostics_period_s``:
  mode, counters, inference time and observation->publish latency percentiles;
- serves ``~/enable`` (``/enavi_policy_node/enable``), ``std_srvs/SetBool``;
- with ``backend: baseline`` and ``baseline_detector: oracle`` (simulation only), subscribes
  ``/enavi_sim/person_truth`` [``oracle_truth_topic``], ``enavi_msgs/PersonTruth``, reliable depth
  30: enavi-sim-node's person box per frame, which the oracle pairs with the observation of the
  same stamp (:class:`enavi_policy.model.baseline.TruthBoxes`). An observation whose frame has no truth
  (on a robot: all of them) is refused as an inference error, so no action comes from it and the
  timer sends zeros; the oracle never reuses an older frame's box.

What is published when is decided by :class:`enavi_policy.runtime.command_shaping.PolicyCommandCore`
(its module docstring has the rules). This module converts messages and runs the model.

Where inference runs. The executor thread (subscriptions, the timer, the service) never runs the
model: an observation is converted to arrays and handed to one inference thread through a
one-slot mailbox that keeps only the newest observation (older ones not yet started are counted
as skipped). When the thread has an action it wakes the executor through a guard condition, and
the command goes out at once, so the latency is inference time plus a hand-over, not up to one
timer period more. The fixed-rate timer is the safety net: it repeats the command when nothing
went out for most of a period, and sends zero once the newest action's observation is older than
``observation_timeout_s``. A slow or stuck model therefore makes the robot stop, never keeps it
going: freshness is judged by when the observation arrived, not when inference finished.
ONNX Runtime and torch release the GIL while they compute, so the timer keeps its rate.

Hostile input (``docs/hostile-input.md``). An observation the model cannot take (wrong size or
encoding, short data) is refused and counted (``observations_rejected``); a model that fails on
one is counted (``inference_errors``); either way no action comes from it and the timer sends
zeros. A ``PersonTruth`` whose sensor size is impossible or whose visible box is not on the
sensor is refused (``oracle_truths_rejected``): its frame has no truth, so no action. Stamps are
read as the message gives them, negative or far off (they only feed the latency statistics and
the oracle's pairing). Any other error in a callback, a bug, is logged
(throttled) and counted (``internal_errors``); in the command timer it publishes a zero in place
of the command it could not decide, so a failing node stops the robot.

Clocks: timeouts and latencies use a steady clock (the node's ROS clock with ``use_sim_time``);
``TwistStamped`` stamps and the observation-stamp latency use ROS time.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import numpy.typing as npt
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from enavi_msgs.msg import PersonTruth, SyncedObservation
from geometry_msgs.msg import Twist, TwistStamped
from rclpy.clock import Clock
from rclpy.clock_type import ClockType
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Bool
from std_srvs.srv import SetBool

from enavi_common.cli import command
from enavi_common.driving import Velocity
from enavi_common.driving_node import COMMAND_QOS, send_last_command, velocity_message
from enavi_common.node_support import check_parameters, declare_config, parameter, parameter_help, run_node
from enavi_policy.runtime.command_shaping import CommandConfig, Mode, PolicyCommandCore, PolicyCommandError
from enavi_policy.runtime.policy_runner import (
    MODALITY_INPUTS,
    PolicyRunner,
    PolicyRunnerError,
    image_to_array,
    load_runner,
)
from enavi_sync.codec.pixel_map import sensor_size_problem

__all__ = ["PolicyAnswer", "PolicyNode", "PolicyNodeConfig", "main"]

ORACLE_TRUTH_QOS = QoSProfile(
    depth=30, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST
)
"""enavi-sim-node's ground truth, as the oracle reads it (its publisher's profile)."""
TELEOP_STATE_QOS = QoSProfile(
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
    history=HistoryPolicy.KEEP_LAST,
)
"""The teleop heartbeat, as this node reads it (compatible with teleop's transient_local offer)."""
_WORKER_JOIN_TIMEOUT_S = 1.0
_PERCENTILES = (50, 90, 99)


def _truth_problem(visible: bool, box: npt.NDArray[np.float64], event_size: tuple[int, int]) -> str:
    """Why a ``PersonTruth`` cannot be used ("" when it can): its sensor, or a visible box off it."""
    size_problem = sensor_size_problem(event_size)
    if size_problem is not None:
        return f"event {size_problem}"
    width, height = event_size
    xs, ys = box[0::2], box[1::2]
    inside = bool(np.isfinite(box).all() and xs.min() >= -1.0 and ys.min() >= -1.0)
    inside = inside and xs.max() <= width + 1.0 and ys.max() <= height + 1.0
    if visible and not inside:
        return f"a visible person's box {box.tolist()} is not on the {width}x{height} sensor"
    return ""


def _stamp_ns(stamp: Any) -> int:
    """A ``builtin_interfaces/Time`` in ns, as sent (rclpy's ``Time.from_msg`` refuses a negative one)."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


class PolicyNodeError(PolicyCommandError):
    """A refused policy-node parameter."""


@dataclasses.dataclass(frozen=True)
class PolicyNodeConfig:
    """The node's model and wiring; every field is a ROS parameter (beside CommandConfig's)."""

    model_path: str = parameter(
        "", "exported .onnx file or checkpoint folder (backend baseline: enavi-eval report or gains JSON)"
    )
    backend: str = parameter(
        "auto",
        "onnx, torch, baseline (detector + PID), or auto (a folder: torch, a file: onnx)",
        choices=("auto", "onnx", "torch", "baseline"),
    )
    baseline_detector: str = parameter(
        "hog",
        "backend baseline: the person detector, hog, yolo, or oracle (simulation only: the "
        "person box from enavi-sim-node's ground truth)",
        choices=("hog", "yolo", "oracle"),
    )
    oracle_truth_topic: str = parameter(
        "/enavi_sim/person_truth",
        "baseline_detector oracle: enavi-sim-node's per-frame ground truth (enavi_msgs/PersonTruth)",
    )
    yolo_weights: str = parameter("yolov8n.pt", "backend baseline with detector yolo: the weight file")
    providers: tuple[str, ...] = parameter(
        ("cpu",), "ONNX Runtime execution providers by preference: tensorrt, cuda, cpu (or full names)"
    )
    onnx_threads: int = parameter(2, "ONNX Runtime intra-op threads (0: its default)", minimum=0, maximum=64)
    onnx_spin_wait: bool = parameter(
        False, "ONNX Runtime threads spin between operators (faster alone, steals CPU when shared)"
    )
    tensorrt_cache_dir: str = parameter("", "TensorRT engine cache folder (empty: no cache)")
    torch_device: str = parameter("cpu", "torch device for the torch backend")
    observation_topic: str = parameter("/enavi/observation", "enavi_msgs/SyncedObservation input")
    observation_qos_depth: int = parameter(
        2, "KeepLast depth of the observation subscription", minimum=1, maximum=100
    )
    velocity_topic: str = parameter("commands/velocity", "velocity command output (the Kobuki's input)")
    stamped: bool = parameter(False, "publish geometry_msgs/TwistStamped instead of Twist")
    frame_id: str = parameter("base_link", "header.frame_id of TwistStamped commands")
    teleop_active_topic: str = parameter("/enavi_teleop/active", "enavi-teleop's heartbeat (std_msgs/Bool)")
    diagnostics_period_s: float = parameter(
        1.0, "period of /diagnostics messages, s", greater_than=0, maximum=60
    )
    statistics_window: int = parameter(
        1000,
        "latest samples the latency and inference percentiles are taken over",
        minimum=10,
        maximum=100000,
    )

    def __post_init__(self) -> None:
        """Refuse values out of range and empty topic names."""
        check_parameters(self, PolicyNodeError)
        for name in ("observation_topic", "velocity_topic", "teleop_active_topic", "oracle_truth_topic"):
            if not getattr(self, name).strip():
                msg = f"parameter {name} = '': must name a topic"
                raise PolicyNodeError(msg)
        if not self.providers:
            msg = "parameter providers = []: name at least one execution provider (e.g. cpu)"
            raise PolicyNodeError(msg)


@dataclasses.dataclass(frozen=True)
class PolicyAnswer:
    """What the node did with one observation the model answered (for in-process callers).

    Attributes:
        stamp_ns: the observation's header stamp (ROS time, ns).
        action: the model's output ``[v m/s, omega rad/s]``, before any shaping.
        command: the Twist published in answer, after clamps and acceleration limits; None when
            nothing was published for it (disabled, teleop driving, observation already stale).
        inference_s: time the model took, s (wall clock).
        receive_to_publish_s: the observation's arrival at the node to the publish of ``command``,
            s (wall clock, whatever clock the node's timers use); NaN when nothing was published.
    """

    stamp_ns: int
    action: npt.NDArray[np.float32]
    command: Velocity | None
    inference_s: float
    receive_to_publish_s: float


@dataclasses.dataclass(frozen=True)
class _Observation:
    rgb: npt.NDArray[np.uint8] | None
    events: npt.NDArray[np.uint16] | None
    observation_time_s: float
    stamp_ns: int
    received_wall_s: float


@dataclasses.dataclass(frozen=True)
class _Inference:
    action: npt.NDArray[np.float32] | None
    error: str | None
    observation_time_s: float
    stamp_ns: int
    inference_s: float
    received_wall_s: float


class _InferenceWorker:
    """One thread running the model on the newest observation handed to it."""

    def __init__(self, runner: PolicyRunner, on_done: Callable[[], None]) -> None:
        self._runner = runner
        # A runner that keeps state over time (the detector+PID baseline) takes the stamp too.
        self._predict_at: Callable[..., npt.NDArray[np.float32]] | None = getattr(runner, "predict_at", None)
        self._on_done = on_done
        self._condition = threading.Condition()
        self._pending: _Observation | None = None
        self._result: _Inference | None = None
        self.superseded = 0
        """Finished inferences replaced by a newer one before the executor took them."""
        self._stopping = False
        self._thread = threading.Thread(target=self._run, name="enavi-policy-inference", daemon=True)
        self._thread.start()

    def submit(self, observation: _Observation) -> bool:
        """Hand over an observation; True if it replaced one that had not been started."""
        with self._condition:
            replaced = self._pending is not None
            self._pending = observation
            self._condition.notify()
        return replaced

    def take_result(self) -> _Inference | None:
        """The newest finished inference not taken yet."""
        with self._condition:
            result, self._result = self._result, None
        return result

    def stop(self) -> None:
        """Ask the thread to end and wait a little for it (a stuck model cannot hold shutdown)."""
        with self._condition:
            self._stopping = True
            self._condition.notify()
        self._thread.join(timeout=_WORKER_JOIN_TIMEOUT_S)

    def _run(self) -> None:
        while True:
            with self._condition:
                self._condition.wait_for(lambda: self._pending is not None or self._stopping)
                if self._stopping:
                    return
                job, self._pending = self._pending, None
            assert job is not None
            started = time.perf_counter()
            action: npt.NDArray[np.float32] | None = None
            error: str | None = None
            try:
                if self._predict_at is not None:
                    action = self._predict_at(job.rgb, job.events, job.stamp_ns)
                else:
                    action = self._runner.predict(job.rgb, job.events)
            except Exception as failure:  # any model failure: no action, the timer sends zeros
                error = f"{type(failure).__name__}: {failure}"
            elapsed_s = time.perf_counter() - started
            with self._condition:
                if self._stopping:
                    return
                if self._result is not None:
                    self.superseded += 1
                self._result = _Inference(
                    action, error, job.observation_time_s, job.stamp_ns, elapsed_s, job.received_wall_s
                )
            self._on_done()


class PolicyNode(Node):
    """The policy node; see the module docstring for its interface.

    Args:
        node_name: the node's name (its service follows it: ``/<name>/enable``).
        namespace: the node's namespace.
        context: the rclpy context (None: the default one).
        parameter_overrides: parameter values by name, e.g. ``{"model_path": "fusion.onnx"}``.
        cli_args: ROS command-line arguments, e.g. ``["--ros-args", "--params-file", path]``.
        runner: an already loaded model (in-process use); ``model_path`` is then not loaded.
        answer_listener: called on the executor thread with a :class:`PolicyAnswer` for every
            observation the model answered (in-process use: enavi-replay).

    Raises:
        PolicyCommandError: a parameter is refused.
        PolicyRunnerError: the model cannot be loaded.
    """

    def __init__(
        self,
        *,
        node_name: str = "enavi_policy_node",
        namespace: str | None = None,
        context: Context | None = None,
        parameter_overrides: Mapping[str, Any] | None = None,
        cli_args: list[str] | None = None,
        runner: PolicyRunner | None = None,
        answer_listener: Callable[[PolicyAnswer], None] | None = None,
    ) -> None:
        overrides = [Parameter(name, value=value) for name, value in (parameter_overrides or {}).items()]
        super().__init__(
            node_name, namespace=namespace, context=context, cli_args=cli_args, parameter_overrides=overrides
        )
        self.config = declare_config(self, CommandConfig, PolicyCommandError)
        self.node_config = declare_config(self, PolicyNodeConfig, PolicyNodeError)
        wiring = self.node_config
        if runner is None:
            runner = load_runner(
                wiring.model_path,
                backend=wiring.backend,
                providers=wiring.providers,
                threads=wiring.onnx_threads,
                spin_wait=wiring.onnx_spin_wait,
                tensorrt_cache_dir=wiring.tensorrt_cache_dir,
                torch_device=wiring.torch_device,
                baseline_detector=wiring.baseline_detector,
                yolo_weights=wiring.yolo_weights,
            )
        if runner.modality not in MODALITY_INPUTS:
            msg = f"model modality {runner.modality!r} is not one of {sorted(MODALITY_INPUTS)}"
            raise PolicyRunnerError(msg)
        self.runner = runner
        self._needs = MODALITY_INPUTS[runner.modality]
        self.core = PolicyCommandCore(self.config)
        use_sim_time = bool(self.get_parameter("use_sim_time").value)
        self._timing_clock: Clock = (
            self.get_clock() if use_sim_time else Clock(clock_type=ClockType.STEADY_TIME)
        )

        window = wiring.statistics_window
        self._inference_ms: collections.deque[float] = collections.deque(maxlen=window)
        self._latency_receive_ms: collections.deque[float] = collections.deque(maxlen=window)
        self._latency_stamp_ms: collections.deque[float] = collections.deque(maxlen=window)
        self.counters = dict.fromkeys(
            (
                "observations_received",
                "observations_rejected",
                "observations_skipped_busy",
                "inferences_superseded",
                "inferences",
                "inference_errors",
                "commands_published",
                "zeros_published",
                "oracle_truths_received",
                "oracle_truths_rejected",
                "internal_errors",
            ),
            0,
        )
        """Running counts, as reported on /diagnostics."""
        self._mode = Mode.DISABLED
        self._last_error = ""
        self._result_stamp_ns = 0
        self._answer_listener = answer_listener

        self._warm_up()
        message_type = TwistStamped if wiring.stamped else Twist
        self._command_publisher = self.create_publisher(message_type, wiring.velocity_topic, COMMAND_QOS)
        self._diagnostics_publisher = self.create_publisher(DiagnosticArray, "/diagnostics", COMMAND_QOS)
        self._result_ready = self.create_guard_condition(self._guarded(self._on_inference))
        self._worker = _InferenceWorker(runner, self._result_ready.trigger)
        observation_qos = QoSProfile(
            depth=wiring.observation_qos_depth,
            reliability=ReliabilityPolicy.BEST_EFFORT,
            history=HistoryPolicy.KEEP_LAST,
        )
        self.create_subscription(
            SyncedObservation, wiring.observation_topic, self._guarded(self._on_observation), observation_qos
        )
        self.create_subscription(
            Bool, wiring.teleop_active_topic, self._guarded(self._on_teleop_state), TELEOP_STATE_QOS
        )
        self._truth = getattr(runner, "truth", None)  # the baseline's oracle: fed from the simulator
        if self._truth is not None:
            self.create_subscription(
                PersonTruth, wiring.oracle_truth_topic, self._guarded(self._on_person_truth), ORACLE_TRUTH_QOS
            )
            self.get_logger().warning(
                f"baseline detector oracle: the person box comes from {wiring.oracle_truth_topic} "
                "(enavi-sim-node's ground truth); observations without it are refused and the robot "
                "is not driven"
            )
        self.create_service(SetBool, "~/enable", self._on_enable)
        self.create_timer(self.config.period_s, self._on_timer, clock=self._timing_clock)
        self.create_timer(
            wiring.diagnostics_period_s, self._guarded(self._publish_diagnostics), clock=self._timing_clock
        )
        self._log_configuration()

    # ---- inputs -------------------------------------------------------------------------------

    def _guarded(self, callback: Callable[..., None]) -> Callable[..., None]:
        """``callback`` that counts and logs an exception instead of ending the node with it."""

        def run(*args: Any) -> None:
            try:
                callback(*args)
            except Exception as error:  # a node never dies on a message
                self._internal_error(callback.__name__, error)

        return run

    def _internal_error(self, where: str, error: Exception) -> None:
        self.counters["internal_errors"] += 1
        self._last_error = f"internal error in {where}: {type(error).__name__}: {error}"
        self.get_logger().error(self._last_error, throttle_duration_sec=5.0)

    def _now_s(self) -> float:
        return self._timing_clock.now().nanoseconds * 1e-9

    def _warm_up(self) -> None:
        """One inference on blank input, so that the first observation does not pay for set-up."""
        if self.runner.input_hw is None:
            return
        height, width = self.runner.input_hw
        rgb = np.zeros((height, width, 3), np.uint8) if "rgb" in self._needs else None
        events = np.zeros((height, width, 2), np.uint16) if "events" in self._needs else None
        started = time.perf_counter()
        try:
            self.runner.predict(rgb, events)
        except Exception as error:  # a model that cannot run on valid input must not start
            msg = (
                f"model {self.runner.description}: warm-up inference failed ({type(error).__name__}: {error})"
            )
            raise PolicyRunnerError(msg) from error
        self.get_logger().info(f"model warm-up: {1e3 * (time.perf_counter() - started):.1f} ms")

    def _on_observation(self, message: SyncedObservation) -> None:
        now_s = self._now_s()
        self.counters["observations_received"] += 1
        try:
            rgb = self._image(message.rgb, "rgb") if "rgb" in self._needs else None
            events = self._image(message.events, "events") if "events" in self._needs else None
        except PolicyRunnerError as error:
            self.counters["observations_rejected"] += 1
            self._last_error = str(error)
            self.get_logger().error(f"observation refused: {error}", throttle_duration_sec=5.0)
            return
        stamp_ns = _stamp_ns(message.header.stamp)
        if self._worker.submit(_Observation(rgb, events, now_s, stamp_ns, time.perf_counter())):
            self.counters["observations_skipped_busy"] += 1

    def _image(self, image: Any, name: str) -> npt.NDArray[Any]:
        array = image_to_array(
            encoding=image.encoding,
            height=image.height,
            width=image.width,
            step=image.step,
            is_bigendian=bool(image.is_bigendian),
            data=image.data,
        )
        expected = self.runner.input_hw
        if expected is not None and array.shape[:2] != expected:
            msg = f"{name} is {image.width}x{image.height}, the model takes {expected[1]}x{expected[0]}"
            raise PolicyRunnerError(msg)
        return array

    def _on_inference(self) -> None:
        self.counters["inferences_superseded"] = self._worker.superseded
        result = self._worker.take_result()
        if result is None:
            return
        if result.action is None:
            self.counters["inference_errors"] += 1
            self._last_error = result.error or "inference failed"
            self.get_logger().error(f"inference failed: {self._last_error}", throttle_duration_sec=5.0)
            return
        self.counters["inferences"] += 1
        self._inference_ms.append(1e3 * result.inference_s)
        self._result_stamp_ns = result.stamp_ns
        v_mps, omega_rps = (float(x) for x in result.action)
        self.core.on_action(Velocity(v_mps, omega_rps), result.observation_time_s)
        command = self._decide(new_action=True)
        if self._answer_listener is not None:
            latency_s = time.perf_counter() - result.received_wall_s if command is not None else math.nan
            self._answer_listener(
                PolicyAnswer(result.stamp_ns, result.action, command, result.inference_s, latency_s)
            )

    def _on_person_truth(self, message: PersonTruth) -> None:
        assert self._truth is not None
        self.counters["oracle_truths_received"] += 1
        box = np.asarray(message.bbox_event_px, dtype=np.float64)
        size = (int(message.event_width), int(message.event_height))
        problem = _truth_problem(bool(message.visible), box, size)
        if problem:  # no truth for that frame: its observation is refused, the robot not driven
            self.counters["oracle_truths_rejected"] += 1
            self._last_error = f"oracle truth refused: {problem}"
            self.get_logger().error(self._last_error, throttle_duration_sec=5.0)
            return
        self._truth.put(_stamp_ns(message.header.stamp), bool(message.visible), box, size)

    def _on_teleop_state(self, message: Bool) -> None:
        self.core.on_teleop_state(bool(message.data), self._now_s())

    def _on_enable(self, request: SetBool.Request, response: SetBool.Response) -> SetBool.Response:
        result = self.core.set_enabled(bool(request.data), self._now_s())
        if result.command is not None:
            self._publish_command(result.command)
        response.success = result.accepted
        response.message = result.message
        text = f"{'enable' if request.data else 'disable'} request: {result.message}"
        if result.accepted:
            self.get_logger().info(text)
        else:  # rclpy ties a severity to each call site: one call per severity
            self.get_logger().warning(text)
        return response

    # ---- outputs ------------------------------------------------------------------------------

    def _on_timer(self) -> None:
        try:
            self._decide(new_action=False)
        except Exception as error:  # the safety net itself failed: stop the robot
            self._internal_error("the command timer", error)
            self._publish_command(Velocity(0.0, 0.0))

    def _decide(self, *, new_action: bool) -> Velocity | None:
        """Publish what the core decides; return the command when it answers a new action."""
        decision = self.core.step(self._now_s(), new_action=new_action)
        if decision.note:
            self.get_logger().warning(decision.note)
        self._mode = decision.mode
        if decision.command is None:
            return None
        self._publish_command(decision.command)
        if decision.observation_time_s is not None:
            self._latency_receive_ms.append(1e3 * (self._now_s() - decision.observation_time_s))
            if self._result_stamp_ns > 0:
                stamp_age_ns = self.get_clock().now().nanoseconds - self._result_stamp_ns
                self._latency_stamp_ms.append(1e-6 * stamp_age_ns)
            return decision.command
        return None

    def _publish_command(self, velocity: Velocity) -> None:
        self._command_publisher.publish(
            velocity_message(velocity, self.node_config.stamped, self.node_config.frame_id, self.get_clock())
        )
        self.counters["commands_published"] += 1
        if velocity.linear_mps == 0.0 and velocity.angular_rps == 0.0:
            self.counters["zeros_published"] += 1

    @property
    def last_error(self) -> str:
        """The latest refused observation's or failed inference's reason ("" when none)."""
        return self._last_error

    def statistics(self) -> dict[str, float]:
        """Counters and percentiles (ms) over the latest ``statistics_window`` samples.

        Keys: the counters, and ``<series>_p50``, ``_p90``, ``_p99``, ``_max`` for the series
        ``inference_ms``, ``latency_receive_to_publish_ms`` (observation arrival to command
        publish) and ``latency_stamp_to_publish_ms`` (observation header stamp to command
        publish, ROS time), where samples exist.
        """
        stats: dict[str, float] = {key: float(value) for key, value in self.counters.items()}
        for name, samples in (
            ("inference_ms", self._inference_ms),
            ("latency_receive_to_publish_ms", self._latency_receive_ms),
            ("latency_stamp_to_publish_ms", self._latency_stamp_ms),
        ):
            if samples:
                values = np.fromiter(samples, dtype=np.float64)
                for q, value in zip(_PERCENTILES, np.percentile(values, _PERCENTILES), strict=True):
                    stats[f"{name}_p{q}"] = float(value)
                stats[f"{name}_max"] = float(values.max())
        return stats

    def reset_statistics(self) -> None:
        """Forget the samples and counts so far (e.g. after a warm-up period)."""
        for samples in (self._inference_ms, self._latency_receive_ms, self._latency_stamp_ms):
            samples.clear()
        for key in self.counters:
            self.counters[key] = 0
        self._worker.superseded = 0

    def _publish_diagnostics(self) -> None:
        mode = self._mode
        status = DiagnosticStatus(name=f"{self.get_name()}: policy", hardware_id=self.runner.description)
        if mode in (Mode.OBSERVATION_STALE, Mode.WAITING_FOR_TELEOP):
            status.level = DiagnosticStatus.WARN
        else:
            status.level = DiagnosticStatus.OK
        status.message = mode.value
        age_s = self.core.gate.heartbeat_age_s(self._now_s())
        values = {
            "enabled": str(self.core.enabled).lower(),
            "model": self.runner.description,
            "teleop_heartbeat_age_s": "none" if age_s is None else f"{age_s:.3f}",
            "last_error": self._last_error,
        }
        values.update({key: f"{value:.3f}" for key, value in self.statistics().items()})
        status.values = [KeyValue(key=key, value=value) for key, value in values.items()]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics_publisher.publish(array)

    def _log_configuration(self) -> None:
        settings = {**dataclasses.asdict(self.config), **dataclasses.asdict(self.node_config)}
        summary = ", ".join(f"{key}={value!r}" for key, value in settings.items())
        self.get_logger().info(f"enavi-policy-node: model {self.runner.description}; {summary}")
        missing = getattr(self.runner, "missing_providers", [])
        if missing:
            self.get_logger().warning(f"execution providers not in this onnxruntime, skipped: {missing}")

    def destroy_node(self) -> None:
        """Stop inference, send one zero if the policy was driving, then go."""
        self._worker.stop()
        send_last_command(self.context, self.core.shutdown, self._publish_command)
        super().destroy_node()


@command("enavi-policy-node")
def main(argv: list[str] | None = None) -> int:
    """Run enavi-policy-node: ``enavi-policy-node --ros-args -p model_path:=fusion.onnx``.

    Args:
        argv: command-line arguments, ROS arguments included (None: ``sys.argv``).

    Returns:
        The exit status: 0 after Ctrl-C or SIGTERM, 1 (with one line on stderr) for a refused
        parameter or a model that cannot be loaded.
    """
    return run_node(
        PolicyNode,
        argv,
        prog="enavi-policy-node",
        usage=parameter_help(PolicyNodeConfig, CommandConfig),
        error=PolicyNodeError,
    )
