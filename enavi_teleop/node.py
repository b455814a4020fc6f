"""enavi-teleop: the joystick node. ``sensor_msgs/Joy`` in, velocity commands out, with a deadman.

Topics (names relative to the node's namespace unless absolute; parameters in brackets):

- subscribes ``joy`` [``joy_topic``], ``sensor_msgs/Joy``, reliable depth 10 — unless
  ``joystick_device`` is set, in which case the node reads that ``/dev/input/js*`` device itself
  and publishes what it reads on the same topic (so that the recorder still records it);
- publishes ``commands/velocity`` [``velocity_topic``], ``geometry_msgs/Twist`` (``TwistStamped``
  when ``stamped`` is true), reliable depth 10, every ``1/publish_rate_hz`` while the deadman is
  held, one zero on release, on joystick loss and on shutdown, nothing otherwise;
- publishes ``~/active`` (``/enavi_teleop/active``), ``std_msgs/Bool``, reliable +
  transient_local depth 1: every period while the joystick is live, true while the deadman is
  held. It is the heartbeat the policy node yields to (README, "Driving");
- publishes ``/diagnostics`` once per ``diagnostics_period_s``.

Services called (``std_srvs``), on button presses: ``/enavi_recorder/start_episode`` and
``/enavi_recorder/stop_episode`` (Trigger), ``/enavi_policy_node/enable`` (SetBool). Calls are
asynchronous; an unavailable service is logged, never waited for.

Hostile input (``docs/hostile-input.md``): a Joy message of any length and any values is taken as
the core reads it (NaN axes as 0, missing indices as released, both counted); an error met while
handling one or in the command timer, a bug, is logged (throttled) and counted
(``internal_errors``), and the node publishes a zero in place of the command it could not decide.

The mapping itself lives in :mod:`enavi_teleop.core`; the device reader in
:mod:`enavi_teleop.joystick_device`. The node takes a context and parameter overrides so that other
components (the simulator's closed loop, tests) can run it in-process.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Twist, TwistStamped
from rclpy.clock import Clock
from rclpy.clock_type import ClockType
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from sensor_msgs.msg import Joy
from std_msgs.msg import Bool
from std_srvs.srv import SetBool, Trigger

from enavi_common.cli import command
from enavi_common.driving import Velocity
from enavi_common.driving_node import COMMAND_QOS, send_last_command, velocity_message
from enavi_common.node_support import check_parameters, declare_config, parameter, parameter_help, run_node
from enavi_teleop.core import ButtonAction, ButtonPress, TeleopConfig, TeleopCore, TeleopError
from enavi_teleop.joystick_device import JoystickDevice

__all__ = ["ACTIVE_QOS", "TeleopNode", "TeleopNodeConfig", "main"]

ACTIVE_QOS = QoSProfile(
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
    history=HistoryPolicy.KEEP_LAST,
)
"""The teleop heartbeat: status QoS, reliable + transient_local."""
_REOPEN_PERIOD_S = 1.0


@dataclasses.dataclass(frozen=True)
class TeleopNodeConfig:
    """The node's wiring; every field is a ROS parameter of enavi-teleop (beside TeleopConfig's)."""

    joy_topic: str = parameter("joy", "sensor_msgs/Joy input (or output, with joystick_device)")
    velocity_topic: str = parameter("commands/velocity", "velocity command output (the Kobuki's input)")
    stamped: bool = parameter(False, "publish geometry_msgs/TwistStamped instead of Twist")
    frame_id: str = parameter("base_link", "header.frame_id of TwistStamped commands")
    joystick_device: str = parameter(
        "", "read this Linux joystick device (e.g. /dev/input/js0) instead of subscribing to Joy"
    )
    start_episode_service: str = parameter("/enavi_recorder/start_episode", "std_srvs/Trigger to start")
    stop_episode_service: str = parameter("/enavi_recorder/stop_episode", "std_srvs/Trigger to stop")
    policy_enable_service: str = parameter("/enavi_policy_node/enable", "std_srvs/SetBool of the policy")
    diagnostics_period_s: float = parameter(
        1.0, "period of /diagnostics messages, s", greater_than=0, maximum=60
    )

    def __post_init__(self) -> None:
        """Refuse empty topic and service names."""
        check_parameters(self, TeleopError)
        for name in (
            "joy_topic",
            "velocity_topic",
            "start_episode_service",
            "stop_episode_service",
            "policy_enable_service",
        ):
            if not getattr(self, name).strip():
                msg = f"parameter {name} = '': must name a topic or service"
                raise TeleopError(msg)


class TeleopNode(Node):
    """The teleop node; see the module docstring for its interface.

    Args:
        node_name: the node's name (its private topics follow it: ``/<name>/active``).
        namespace: the node's namespace.
        context: the rclpy context (None: the default one).
        parameter_overrides: parameter values by name, e.g. ``{"enable_button": 4}``.
        cli_args: ROS command-line arguments, e.g. ``["--ros-args", "--params-file", path]``.

    Raises:
        TeleopError: a parameter is refused, or ``joystick_device`` cannot be opened.
    """

    def __init__(
        self,
        *,
        node_name: str = "enavi_teleop",
        namespace: str | None = None,
        context: Context | None = None,
        parameter_overrides: Mapping[str, Any] | None = None,
        cli_args: list[str] | None = None,
    ) -> None:
        overrides = [Parameter(name, value=value) for name, value in (parameter_overrides or {}).items()]
        super().__init__(
            node_name,
            namespace=namespace,
            context=context,
            cli_args=cli_args,
            parameter_overrides=overrides,
        )
        self.config = declare_config(self, TeleopConfig, TeleopError)
        self.node_config = declare_config(self, TeleopNodeConfig, TeleopError)
        self.core = TeleopCore(self.config)
        use_sim_time = bool(self.get_parameter("use_sim_time").value)
        # Timeouts run on a steady clock unless the node follows simulated time.
        self._timing_clock: Clock = (
            self.get_clock() if use_sim_time else Clock(clock_type=ClockType.STEADY_TIME)
        )
        wiring = self.node_config

        self._device: JoystickDevice | None = None
        self._device_retry_s = 0.0
        self._device_down = False
        if wiring.joystick_device:
            self._device = JoystickDevice(wiring.joystick_device)
            self.get_logger().info(
                f"reading joystick {wiring.joystick_device} ({self._device.name or 'no name'})"
            )
            self._joy_publisher = self.create_publisher(Joy, wiring.joy_topic, COMMAND_QOS)
        else:
            self.create_subscription(Joy, wiring.joy_topic, self._on_joy, COMMAND_QOS)
        message_type = TwistStamped if wiring.stamped else Twist
        self._command_publisher = self.create_publisher(message_type, wiring.velocity_topic, COMMAND_QOS)
        self._active_publisher = self.create_publisher(Bool, "~/active", ACTIVE_QOS)
        self._diagnostics_publisher = self.create_publisher(DiagnosticArray, "/diagnostics", COMMAND_QOS)
        self._episode_start = self.create_client(Trigger, wiring.start_episode_service)
        self._episode_stop = self.create_client(Trigger, wiring.stop_episode_service)
        self._policy_enable = self.create_client(SetBool, wiring.policy_enable_service)
        self._layout_problem: str | None = None
        self._last_service_result = ""
        self.commands_published = 0
        """Velocity messages published (zeros included)."""
        self.internal_errors = 0
        """Errors met handling a Joy message or a tick (bugs); each one stopped the robot."""
        self.create_timer(self.config.period_s, self._tick, clock=self._timing_clock)
        self.create_timer(wiring.diagnostics_period_s, self._publish_diagnostics, clock=self._timing_clock)
        self._log_configuration()

    # ---- inputs -------------------------------------------------------------------------------

    def _now_s(self) -> float:
        return self._timing_clock.now().nanoseconds * 1e-9

    def _on_joy(self, message: Joy) -> None:
        try:
            self._take_joy(message.axes, message.buttons)
        except Exception as error:  # a node never dies on a message; this one stops the robot
            self._internal_error("a Joy message", error)

    def _take_joy(self, axes: Any, buttons: Any) -> None:
        for press in self.core.on_joy(axes, buttons, self._now_s()):
            self._carry_out(press)
        problem = self.core.layout_problem()
        if problem != self._layout_problem:
            self._layout_problem = problem
            if problem:  # throttled: a pad whose messages change length would repeat it every message
                self.get_logger().warning(
                    f"joystick layout does not fit the parameters: {problem}", throttle_duration_sec=5.0
                )

    def _read_device(self) -> None:
        device = self._device
        if device is None:
            return
        if not device.is_open:
            now_s = self._now_s()
            if now_s < self._device_retry_s:
                return
            self._device_retry_s = now_s + _REOPEN_PERIOD_S
            try:
                self._device = device = JoystickDevice(device.path)
            except TeleopError as error:
                self.get_logger().warning(f"{error}; retrying", throttle_duration_sec=10.0)
                return
        try:
            device.read()
        except OSError as error:
            self.get_logger().error(
                f"joystick {device.path} lost ({error.strerror}); the robot stops, retrying every "
                f"{_REOPEN_PERIOD_S:g} s",
                throttle_duration_sec=10.0,
            )
            self._device_down = True
            return
        if self._device_down:
            self._device_down = False
            self.get_logger().info(f"joystick {device.path} ({device.name or 'no name'}) is back")
        state = device.state
        joy = Joy(axes=[float(a) for a in state.axes], buttons=list(state.buttons))
        joy.header.stamp = self.get_clock().now().to_msg()
        joy.header.frame_id = "joy"
        self._joy_publisher.publish(joy)
        self._take_joy(state.axes, state.buttons)

    # ---- outputs ------------------------------------------------------------------------------

    def _internal_error(self, where: str, error: Exception) -> None:
        """Count and log an unexpected error, and stop the robot (the command is unknown)."""
        self.internal_errors += 1
        self.get_logger().error(
            f"internal error handling {where} ({type(error).__name__}: {error}); sending zero",
            throttle_duration_sec=5.0,
        )
        self.core.shutdown()  # the next command ramps up from rest
        self._publish_command(Velocity())

    def _tick(self) -> None:
        try:
            self._step()
        except Exception as error:  # the timer must go on, and the robot stop
            self._internal_error("the command timer", error)

    def _step(self) -> None:
        self._read_device()
        result = self.core.tick(self._now_s())
        # The heartbeat goes first, so that a policy node hears "active" before our first command.
        if result.heartbeat is not None:
            self._active_publisher.publish(Bool(data=result.heartbeat))
        if result.command is not None:
            self._publish_command(result.command)

    def _publish_command(self, velocity: Velocity) -> None:
        self._command_publisher.publish(
            velocity_message(velocity, self.node_config.stamped, self.node_config.frame_id, self.get_clock())
        )
        self.commands_published += 1

    def _carry_out(self, press: ButtonPress) -> None:
        logger = self.get_logger()
        if press.refused:
            logger.warning(f"{press.action.value}: {press.refused}", throttle_duration_sec=1.0)
            return
        if press.action is ButtonAction.START_EPISODE:
            self._call(self._episode_start, Trigger.Request(), "start episode")
        elif press.action is ButtonAction.STOP_EPISODE:
            self._call(self._episode_stop, Trigger.Request(), "stop episode")
        elif press.action is ButtonAction.ENABLE_POLICY:
            self._call(self._policy_enable, SetBool.Request(data=True), "enable policy")
        else:
            self._call(self._policy_enable, SetBool.Request(data=False), "disable policy")

    def _call(self, client: Any, request: Any, label: str) -> None:
        if not client.service_is_ready():
            self._last_service_result = f"{label}: {client.srv_name} not available"
            self.get_logger().warning(self._last_service_result, throttle_duration_sec=1.0)
            return
        future = client.call_async(request)
        future.add_done_callback(lambda done: self._on_response(label, done))

    def _on_response(self, label: str, future: Future) -> None:
        response = future.result()
        if response is None:
            self._last_service_result = f"{label}: no response"
            self.get_logger().warning(self._last_service_result)
            return
        outcome = "done" if response.success else "refused"
        self._last_service_result = f"{label}: {outcome}" + (
            f" ({response.message})" if response.message else ""
        )
        if response.success:
            self.get_logger().info(self._last_service_result)
        else:
            self.get_logger().warning(self._last_service_result)

    def _publish_diagnostics(self) -> None:
        now_s = self._now_s()
        live = self.core.joystick_live(now_s)
        status = DiagnosticStatus(
            name=f"{self.get_name()}: joystick", hardware_id=self.node_config.joystick_device
        )
        if not live:
            status.level = DiagnosticStatus.WARN
            status.message = "no joystick input"
        elif self._layout_problem:
            status.level = DiagnosticStatus.WARN
            status.message = self._layout_problem
        else:
            status.level = DiagnosticStatus.OK
            status.message = "deadman held" if self.core.deadman_held(now_s) else "deadman released"
        status.values = [
            KeyValue(key="joystick_live", value=str(live).lower()),
            KeyValue(key="deadman_held", value=str(self.core.deadman_held(now_s)).lower()),
            KeyValue(key="joy_messages", value=str(self.core.joy_messages)),
            KeyValue(key="joy_messages_not_fitting", value=str(self.core.joy_messages_not_fitting)),
            KeyValue(key="joy_axes_not_finite", value=str(self.core.joy_axes_not_finite)),
            KeyValue(key="internal_errors", value=str(self.internal_errors)),
            KeyValue(key="commands_published", value=str(self.commands_published)),
            KeyValue(key="last_service_result", value=self._last_service_result),
        ]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics_publisher.publish(array)

    def _log_configuration(self) -> None:
        settings = {**dataclasses.asdict(self.config), **dataclasses.asdict(self.node_config)}
        summary = ", ".join(f"{key}={value!r}" for key, value in settings.items())
        self.get_logger().info(f"enavi-teleop: {summary}")

    def destroy_node(self) -> None:
        """Send the last zero if the operator was driving, close the device, then go."""
        send_last_command(self.context, self.core.shutdown, self._publish_command)
        if self._device is not None:
            self._device.close()
        super().destroy_node()


@command("enavi-teleop")
def main(argv: list[str] | None = None) -> int:
    """Run enavi-teleop: ``enavi-teleop --ros-args --params-file params/teleop_xbox.yaml``.

    Args:
        argv: command-line arguments, ROS arguments included (None: ``sys.argv``).

    Returns:
        The exit status: 0 after Ctrl-C, 1 (with one line on stderr) for a refused parameter.
    """
    return run_node(
        TeleopNode,
        argv,
        prog="enavi-teleop",
        usage=parameter_help(TeleopConfig, TeleopNodeConfig),
        error=TeleopError,
    )
