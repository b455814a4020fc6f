"""What eNavi's ROS nodes share: parameters read once into a validated dataclass, and a ``main``.

Parameters. A node's configuration is a frozen dataclass whose fields are made with
:func:`parameter` (default, description, bounds). The dataclass calls :func:`check_parameters` in
its ``__post_init__``, so a bad value is refused with one line that names the parameter and its
value, e.g. ``parameter enable_button = -3: must be >= 0``, whether the dataclass is built by a
node or by a test. :func:`declare_config` declares every field on a node (read-only, with its
description and constraints in the descriptor), reads the values given on the command line or in a
params file, checks their types and builds the dataclass. The cores that own such dataclasses
never import rclpy; neither does this module at import time.

Three shapes beyond a plain field: :func:`parameter_map` makes one field (a mapping) of several
parameters ``<field>.<key>`` (the recorder's ``topics.<role>``); a dataclass with a
``PARAMETER_PREFIX`` class variable (e.g. ``"episode."``) has its parameters named with that prefix;
``parameter(..., read_only=False)`` may be changed while the node runs (the node reads it again
with :func:`read_config` when it uses it). A string-array parameter whose default is empty is
declared with its type, so that a params file or ``-p`` may set it later.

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
import re
import signal
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import TYPE_CHECKING, Any, TypeVar

from enavi_common.cli import EnaviError

if TYPE_CHECKING:
    from rclpy.node import Node

__all__ = [
    "check_parameters",
    "config_from_values",
    "constraints_text",
    "declare_config",
    "parameter",
    "parameter_help",
    "parameter_map",
    "read_config",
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
    read_only: bool = True,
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
        read_only: False for a parameter that may be changed while the node runs.

    Returns:
        A ``dataclasses.field`` carrying the description and constraints in its metadata.
    """
    metadata = {
        "description": description,
        "minimum": minimum,
        "maximum": maximum,
        "greater_than": greater_than,
        "choices": tuple(choices) if choices is not None else None,
        "read_only": read_only,
    }
    return dataclasses.field(default=default, metadata=metadata)


def parameter_map(defaults: Mapping[str, str], description: str) -> Any:
    """A dataclass field holding ``key -> string``, each entry its own parameter ``<field>.<key>``.

    Args:
        defaults: every key with its default value; the keys are the only parameters declared.
        description: what one entry means; ``{key}`` is replaced by the entry's key.

    Returns:
        A ``dataclasses.field`` whose default is a fresh ``dict`` of ``defaults``.
    """
    entries = dict(defaults)
    metadata = {"description": description, "entries": entries, "read_only": True}
    return dataclasses.field(default_factory=lambda: dict(entries), metadata=metadata)


@dataclasses.dataclass(frozen=True)
class _RosParameter:
    """One ROS parameter of a config dataclass: a field, or one entry of a :func:`parameter_map`."""

    name: str
    field: dataclasses.Field[Any]
    key: str | None
    default: Any
    description: str
    read_only: bool


def _prefix(config_type: type[Any]) -> str:
    return str(getattr(config_type, "PARAMETER_PREFIX", ""))


def _ros_parameters(config_type: type[Any]) -> Iterator[_RosParameter]:
    """Every ROS parameter of ``config_type``, in field order, with its full name."""
    prefix = _prefix(config_type)
    for field in dataclasses.fields(config_type):
        meta = field.metadata
        read_only = bool(meta.get("read_only", True))
        if "entries" in meta:
            for key, default in meta["entries"].items():
                description = meta["description"].replace("{key}", key)
                yield _RosParameter(
                    f"{prefix}{field.name}.{key}", field, key, default, description, read_only
                )
        else:
            description = meta.get("description", "")
            yield _RosParameter(f"{prefix}{field.name}", field, None, field.default, description, read_only)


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

    Call it from the dataclass's ``__post_init__``; cross-field rules follow it there. The names
    in the refusals carry the dataclass's ``PARAMETER_PREFIX``.

    Args:
        config: a dataclass instance whose fields were made with :func:`parameter`.
        error: the package's error class to raise.

    Raises:
        EnaviError: (as ``error``) ``parameter <name> = <value>: must be <constraint>``.
    """
    prefix = _prefix(type(config))
    for field in dataclasses.fields(config):
        value = getattr(config, field.name)
        meta = field.metadata
        name = prefix + field.name
        if isinstance(value, float) and not math.isfinite(value):
            raise error(f"parameter {name} = {value!r}: must be a finite number")
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            bounds_ok = (
                (meta.get("greater_than") is None or value > meta["greater_than"])
                and (meta.get("minimum") is None or value >= meta["minimum"])
                and (meta.get("maximum") is None or value <= meta["maximum"])
            )
            if not bounds_ok:
                raise error(f"parameter {name} = {value!r}: must be {constraints_text(field)}")
        if meta.get("choices") is not None and value not in meta["choices"]:
            raise error(f"parameter {name} = {value!r}: must be {constraints_text(field)}")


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


def config_from_values(
    config_type: type[ConfigT], values: Mapping[str, Any], error: type[EnaviError]
) -> ConfigT:
    """Build ``config_type`` from parameter values by full name; names absent keep their defaults.

    This is what a node does with the values it read (no ROS here): each value is checked against
    its field's type (an integer is a fine float), then the dataclass checks the rest.

    Args:
        config_type: a frozen dataclass whose fields were made with :func:`parameter` or
            :func:`parameter_map`.
        values: parameter name (with the prefix, ``topics.<key>`` for map entries) -> value.
        error: the package's error class.

    Returns:
        The validated configuration.

    Raises:
        EnaviError: (as ``error``) a name that is not a parameter of ``config_type``, a value of the
            wrong type, or one the dataclass refuses.
    """
    parameters = {ros.name: ros for ros in _ros_parameters(config_type)}
    fields: dict[str, Any] = {}
    for name, value in values.items():
        ros = parameters.get(name)
        if ros is None:
            raise error(f"parameter {name} = {value!r}: not a parameter of this node")
        coerced = _coerce(name, value, ros.default, error)
        if ros.key is None:
            fields[ros.field.name] = coerced
        else:
            fields.setdefault(ros.field.name, dict(ros.field.metadata["entries"]))[ros.key] = coerced
    return config_type(**fields)


def declare_config(node: Node, config_type: type[ConfigT], error: type[EnaviError]) -> ConfigT:
    """Declare every parameter of ``config_type`` on ``node`` and read it back.

    Parameters are read-only unless their field says otherwise; each descriptor carries the
    description and the constraints in words.

    Args:
        node: the node, before it creates anything that depends on its configuration.
        config_type: a frozen dataclass whose fields were made with :func:`parameter` or
            :func:`parameter_map`.
        error: the package's error class, raised for a value of the wrong type or out of bounds.

    Returns:
        The validated configuration.
    """
    from rcl_interfaces.msg import ParameterDescriptor  # noqa: PLC0415 - rclpy only when running
    from rclpy.exceptions import InvalidParameterTypeException  # noqa: PLC0415
    from rclpy.parameter import Parameter  # noqa: PLC0415

    for ros in _ros_parameters(config_type):
        descriptor = ParameterDescriptor(
            description=ros.description,
            additional_constraints=constraints_text(ros.field),
            read_only=ros.read_only,
            dynamic_typing=True,  # types are checked by _coerce, with a one-line refusal
        )
        if ros.default == ():
            # An empty list has no ROS type of its own: declare the type (unset reads as empty).
            descriptor.dynamic_typing = False
            try:
                node.declare_parameter(ros.name, Parameter.Type.STRING_ARRAY, descriptor)
            except InvalidParameterTypeException as failure:
                # rclpy keeps the refused value only in its message: "... to '5' of type ...".
                given = re.search(r" to '(.*)' of type ", str(failure))
                shown = given.group(1) if given else "?"
                raise error(f"parameter {ros.name} = {shown}: must be a list of strings") from None
        else:
            ros_default = list(ros.default) if isinstance(ros.default, tuple) else ros.default
            node.declare_parameter(ros.name, ros_default, descriptor)
    return read_config(node, config_type, error)


def read_config(node: Node, config_type: type[ConfigT], error: type[EnaviError]) -> ConfigT:
    """The current values of ``config_type``'s parameters (declared by :func:`declare_config`).

    A node calls it again where it uses parameters that may change while it runs.
    """
    values = {ros.name: _current_value(node, ros) for ros in _ros_parameters(config_type)}
    return config_from_values(config_type, values, error)


def _current_value(node: Node, ros: _RosParameter) -> Any:
    from rclpy.exceptions import ParameterUninitializedException  # noqa: PLC0415

    try:
        return node.get_parameter(ros.name).value
    except ParameterUninitializedException:  # an empty string array nobody set
        return ros.default


def parameter_help(*config_types: type[Any]) -> str:
    """One line per parameter of the given config dataclasses: name, default, constraints, meaning."""
    lines = []
    for config_type in config_types:
        for ros in _ros_parameters(config_type):
            default = ros.default
            shown = "[" + ", ".join(default) + "]" if isinstance(default, tuple) else repr(default)
            constraint = constraints_text(ros.field)
            limits = f" ({constraint})" if constraint else ""
            changeable = "" if ros.read_only else " (may be changed while the node runs)"
            lines.append(f"  {ros.name} = {shown}{limits}: {ros.description}{changeable}")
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
