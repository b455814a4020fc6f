"""What eNavi's ROS nodes share: parameters read once into a validated dataclass, and a ``main``.

Parameters. A node's configuration is a frozen dataclass whose fields are made with
:func:`parameter` (default, description, bounds). The dataclass calls :func:`check_parameters` in
its ``__post_init__``, so a bad value is refused with one line that names the parameter and its
value, e.g. ``parameter enable_button = -3: must be >= 0``, whether the dataclass is built by a
node or by a test. :func:`declare_config` declares every field on a node (read-only, with its
description and constraints in the descriptor), reads the values given on the command line or in a
params file, checks their types and builds the dataclass. The cores that own such dataclasses
never import rclpy; neither does this module at import time.

Types are checked here rather than by rclpy: a float parameter accepts an integer (``1`` in a YAML
file means ``1.0``), and every wrong type gets the same one-line refusal instead of rclpy's
exception.

Running. :func:`run_node` is the Jazzy ``main``: ``rclpy.init``, spin, ``destroy_node``,
``try_shutdown``. It differs in one point that matters for nodes that drive the robot: rclpy's own
SIGINT/SIGTERM handler shuts the context down before ``finally`` runs, after which nothing can be
published (``publisher's context is invalid``), so a node could not send its last zero Twist. Here
rclpy installs no signal handler; SIGINT and SIGTERM raise ``KeyboardInterrupt`` in the spinning
thread, the loop spins in bounded steps so the signal is seen within 0.1 s, and ``destroy_node``
runs while the context is still valid. Further signals are ignored while ``destroy_node`` runs (a
recorder closing its bag is not cut short by a second Ctrl-C), and ROS arguments rclpy cannot
parse are refused in one line.
"""

from __future__ import annotations

import dataclasses
import math
import signal
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, TypeVar

from enavi_common.cli import EnaviError

if TYPE_CHECKING:
    from rclpy.node import Node

__all__ = [
    "check_parameters",
    "constraints_text",
    "declare_config",
    "parameter",
    "parameter_help",
    "run_node",
]

ConfigT = TypeVar("ConfigT")

_SPIN_STEP_S = 0.1


def parameter(
    default: Any,
    description: str,
    *,
    minimum: float | None = None,
    maximum: float | None = None,
    greater_than: float | None = None,
    choices: Sequence[str] | None = None,
) -> Any:
    """A dataclass field that is also a ROS parameter.

    Args:
        default: the default value; its type is the parameter's type (bool, int, float, str, or a
            tuple of str for a string array).
        description: what the parameter means, with its unit; shown by ``ros2 param describe``.
        minimum: smallest allowed value (inclusive), for numbers.
        maximum: largest allowed value (inclusive), for numbers.
        greater_than: exclusive lower bound, for numbers.
        choices: the allowed values, for strings.

    Returns:
        A ``dataclasses.field`` carrying the description and constraints in its metadata.
    """
    metadata = {
        "description": description,
        "minimum": minimum,
        "maximum": maximum,
        "greater_than": greater_than,
        "choices": tuple(choices) if choices is not None else None,
    }
    return dataclasses.field(default=default, metadata=metadata)


def constraints_text(field: dataclasses.Field[Any]) -> str:
    """The field's constraints in words, e.g. ``"> 0 and <= 200"`` (empty when it has none)."""
    meta = field.metadata
    parts = []
    if meta.get("greater_than") is not None:
        parts.append(f"> {meta['greater_than']:g}")
    if meta.get("minimum") is not None:
        parts.append(f">= {meta['minimum']:g}")
    if meta.get("maximum") is not None:
        parts.append(f"<= {meta['maximum']:g}")
    if meta.get("choices") is not None:
        parts.append("one of " + ", ".join(meta["choices"]))
    return " and ".join(parts)


def check_parameters(config: Any, error: type[EnaviError]) -> None:
    """Refuse any field of ``config`` that is not finite or breaks its constraints.

    Call it from the dataclass's ``__post_init__``; cross-field rules follow it there.

    Args:
        config: a dataclass instance whose fields were made with :func:`parameter`.
        error: the package's error class to raise.

    Raises:
        EnaviError: (as ``error``) ``parameter <name> = <value>: must be <constraint>``.
    """
    for field in dataclasses.fields(config):
        value = getattr(config, field.name)
        meta = field.metadata
        if isinstance(value, float) and not math.isfinite(value):
            raise error(f"parameter {field.name} = {value!r}: must be a finite number")
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            bounds_ok = (
                (meta.get("greater_than") is None or value > meta["greater_than"])
                and (meta.get("minimum") is None or value >= meta["minimum"])
                and (meta.get("maximum") is None or value <= meta["maximum"])
            )
            if not bounds_ok:
                raise error(f"parameter {field.name} = {value!r}: must be {constraints_text(field)}")
        if meta.get("choices") is not None and value not in meta["choices"]:
            raise error(f"parameter {field.name} = {value!r}: must be {constraints_text(field)}")


def _coerce(name: str, value: Any, default: Any, error: type[EnaviError]) -> Any:
    """Turn a ROS parameter value into the field's type, or refuse it in one line."""
    if isinstance(default, bool):
        if isinstance(value, bool):
            return value
        kind = "true or false"
    elif isinstance(default, int):
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        kind = "an integer"
    elif isinstance(default, float):
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        kind = "a number"
    elif isinstance(default, str):
        if isinstance(value, str):
            return value
        kind = "a string"
    elif isinstance(default, tuple):
        if isinstance(value, (list, tuple)) and all(isinstance(v, str) for v in value):
            return tuple(value)
        kind = "a list of strings"
    else:  # pragma: no cover - a programming error in a config class
        msg = f"parameter {name}: unsupported default type {type(default).__name__}"
        raise TypeError(msg)
    raise error(f"parameter {name} = {value!r}: must be {kind}")


def declare_config(node: Node, config_type: type[ConfigT], error: type[EnaviError]) -> ConfigT:
    """Declare every field of ``config_type`` as a read-only parameter of ``node`` and read it back.

    Args:
        node: the node, before it creates anything that depends on its configuration.
        config_type: a frozen dataclass whose fields were made with :func:`parameter`.
        error: the package's error class, raised for a value of the wrong type or out of bounds.

    Returns:
        The validated configuration.
    """
    from rcl_interfaces.msg import ParameterDescriptor  # noqa: PLC0415 - rclpy only when running

    values: dict[str, Any] = {}
    for field in dataclasses.fields(config_type):  # type: ignore[arg-type]
        default = field.default
        descriptor = ParameterDescriptor(
            description=field.metadata.get("description", ""),
            additional_constraints=constraints_text(field),
            read_only=True,
            dynamic_typing=True,  # types are checked by _coerce, with a one-line refusal
        )
        ros_default = list(default) if isinstance(default, tuple) else default
        declared = node.declare_parameter(field.name, ros_default, descriptor)
        values[field.name] = _coerce(field.name, declared.value, default, error)
    return config_type(**values)


def parameter_help(*config_types: type[Any]) -> str:
    """One line per parameter of the given config dataclasses: name, default, constraints, meaning."""
    lines = []
    for config_type in config_types:
        for field in dataclasses.fields(config_type):
            default = field.default
            shown = "[" + ", ".join(default) + "]" if isinstance(default, tuple) else repr(default)
            constraint = constraints_text(field)
            limits = f" ({constraint})" if constraint else ""
            lines.append(f"  {field.name} = {shown}{limits}: {field.metadata.get('description', '')}")
    return "\n".join(lines)


def run_node(
    make_node: Callable[[], Node],
    args: list[str] | None = None,
    *,
    prog: str = "",
    usage: str = "",
    error: type[EnaviError] = EnaviError,
) -> int:
    """Run one node until Ctrl-C or SIGTERM, then destroy it while it can still publish.

    Args:
        make_node: builds the node on the default context (called after ``rclpy.init``); an
            :class:`EnaviError` it raises propagates (``enavi_common.cli.command`` prints it).
        args: command-line arguments, program name first (``None``: ``sys.argv``).
        prog: the command's name, for ``--help``.
        usage: what ``--help`` prints after the usage line (e.g. :func:`parameter_help`).
        error: the error class for arguments that are not ROS arguments.

    Returns:
        0 after a signal or an external shutdown, or after ``--help``.
    """
    import sys  # noqa: PLC0415

    from rclpy.impl.implementation_singleton import rclpy_implementation  # noqa: PLC0415
    from rclpy.utilities import remove_ros_args  # noqa: PLC0415 - rclpy only when running

    argv = list(sys.argv if args is None else args)
    try:
        plain = remove_ros_args(args=argv)[1:]
    except rclpy_implementation.RCLError as failure:  # e.g. a malformed --ros-args parameter
        raise error(_bad_ros_arguments(failure)) from None
    if any(arg in ("-h", "--help") for arg in plain):
        print(f"usage: {prog} [--ros-args -p NAME:=VALUE ... --params-file FILE]\n\nparameters:\n{usage}")
        return 0
    if plain:
        msg = f"unexpected argument {plain[0]!r}: parameters go after --ros-args as -p name:=value"
        raise error(msg)

    import rclpy  # noqa: PLC0415
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor  # noqa: PLC0415
    from rclpy.signals import SignalHandlerOptions  # noqa: PLC0415
    from rclpy.utilities import ok, try_shutdown  # noqa: PLC0415

    try:
        rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    except rclpy_implementation.RCLError as failure:
        raise error(_bad_ros_arguments(failure)) from None
    previous_sigterm = signal.signal(signal.SIGTERM, _raise_keyboard_interrupt)
    previous_sigint = signal.signal(signal.SIGINT, _raise_keyboard_interrupt)
    node = None
    try:
        node = make_node()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while ok():
            executor.spin_once(timeout_sec=_SPIN_STEP_S)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        try:
            if node is not None:
                node.destroy_node()
            try_shutdown()
        finally:
            signal.signal(signal.SIGTERM, previous_sigterm)
            signal.signal(signal.SIGINT, previous_sigint)
    return 0


def _bad_ros_arguments(failure: Exception) -> str:
    """Rclpy's refusal of the command line, in one line (without the C source location)."""
    return f"bad ROS arguments: {str(failure).split(', at ')[0]}"


def _raise_keyboard_interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt
