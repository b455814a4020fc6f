"""What enavi-replay and enavi-closed-loop share: the in-process ROS harness and the results' JSON.

- :func:`private_ros`: a private rclpy context (no discovery beyond the process, a domain of its
  own) with a SingleThreadedExecutor; :func:`spin_until`: bounded spinning; :func:`ros_call`: an
  rclpy failure as one line;
- the node arguments of the pipeline (:func:`policy_parameters`, :func:`sync_arguments`) and the
  command-line options both commands take (:func:`add_pipeline_arguments`,
  :func:`check_pipeline_arguments`);
- :func:`json_ready` (one NaN rule for every result file), :func:`write_json` (atomic) and
  :func:`percentiles_ms`.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from enavi_common.cli import EnaviError, atomic_output

__all__ = [
    "PipelineError",
    "add_pipeline_arguments",
    "check_pipeline_arguments",
    "json_ready",
    "percentiles_ms",
    "policy_parameters",
    "private_ros",
    "ros_call",
    "spin_until",
    "sync_arguments",
    "write_json",
]

_SPIN_STEP_S = 0.005


class PipelineError(EnaviError):
    """A replay or closed-loop run that cannot run, with the reason."""


def json_ready(value: Any) -> Any:
    """``value`` with NaN and infinities as None, tuples as lists: what ``json.dumps`` writes as JSON."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {key: json_ready(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [json_ready(item) for item in value]
    return value


def percentiles_ms(samples_s: list[float]) -> dict[str, float]:
    """``{"p50", "p90", "p99", "max"}`` in ms of samples in seconds (NaN when there are none)."""
    values = np.asarray([s for s in samples_s if math.isfinite(s)], np.float64) * 1e3
    if not len(values):
        return dict.fromkeys(("p50", "p90", "p99", "max"), math.nan)
    p50, p90, p99 = np.percentile(values, (50, 90, 99))
    return {"p50": float(p50), "p90": float(p90), "p99": float(p99), "max": float(values.max())}


def spin_until(executor: Any, condition: Callable[[], bool], timeout_s: float) -> bool:
    """Spin ``executor`` in short steps until ``condition()`` holds or ``timeout_s`` (wall) passes."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() >= deadline:
            return condition()
        executor.spin_once(timeout_sec=_SPIN_STEP_S)
    return True


@contextmanager
def private_ros(domain_id: int | None = None) -> Iterator[tuple[Any, Any]]:
    """A private rclpy context and a SingleThreadedExecutor on it, shut down afterwards.

    The context does no discovery at all (``ROS_AUTOMATIC_DISCOVERY_RANGE=OFF`` while it is
    initialised): its nodes, which share one DDS participant, see each other and nothing else, so
    a replay or closed-loop run next to a live robot, or next to another run, never mixes with
    it. ``domain_id`` (default ``ROS_DOMAIN_ID``, else a random one in 200-232) is a second fence.
    """
    import rclpy  # noqa: PLC0415 - ROS is loaded only by the commands that run nodes
    from rclpy.context import Context  # noqa: PLC0415
    from rclpy.executors import SingleThreadedExecutor  # noqa: PLC0415
    from rclpy.signals import SignalHandlerOptions  # noqa: PLC0415
    from rclpy.utilities import try_shutdown  # noqa: PLC0415

    if domain_id is None:
        configured = os.environ.get("ROS_DOMAIN_ID", "")
        domain_id = int(configured) if configured.isdigit() else random.randint(200, 232)
    context = Context()
    previous = os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE")
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "OFF"
    try:
        rclpy.init(context=context, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
    finally:
        if previous is None:
            os.environ.pop("ROS_AUTOMATIC_DISCOVERY_RANGE", None)
        else:
            os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = previous
    executor = SingleThreadedExecutor(context=context)
    try:
        yield context, executor
    finally:
        executor.shutdown(timeout_sec=1.0)
        try_shutdown(context=context)


def ros_call(what: str, make: Callable[[], Any]) -> Any:
    """Run ``make()``; an rclpy failure (e.g. a params file it cannot parse) becomes one line."""
    try:
        return make()
    except EnaviError:
        raise
    except Exception as error:  # rclpy raises RCLError and friends for bad arguments
        if type(error).__module__.startswith("rclpy"):
            first = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
            msg = f"{what}: {first}"
            raise PipelineError(msg) from error
        raise


def policy_parameters(
    model: Path, policy_params: Path | None, velocity_topic: str, **extra: Any
) -> tuple[dict[str, Any], list[str]]:
    """Overrides and ROS arguments for an in-process enavi-policy-node that drives on sim time."""
    overrides: dict[str, Any] = {
        "model_path": str(model),
        "use_sim_time": True,
        "start_enabled": True,
        "require_teleop": False,
        "velocity_topic": velocity_topic,
        **extra,
    }
    cli_args = ["--ros-args", "--params-file", str(policy_params)] if policy_params else None
    return overrides, cli_args or []


def sync_arguments(params: Path | None) -> list[str]:
    """ROS arguments for an in-process enavi-sync-node on sim time."""
    args = ["--ros-args"]
    if params is not None:
        args += ["--params-file", str(params)]
    return [*args, "-p", "use_sim_time:=true"]


def add_pipeline_arguments(parser: argparse.ArgumentParser) -> None:
    """The options enavi-replay and enavi-closed-loop share: parameter files, JSON output, domain."""
    parser.add_argument("--params", type=Path, help="sync parameters file (as enavi-convert --params)")
    parser.add_argument("--policy-params", type=Path, help="enavi-policy-node parameters file")
    parser.add_argument("--json", type=Path, help="also write the result as JSON to this file")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --json file")
    parser.add_argument("--domain-id", type=int, help="ROS domain of the private graph (default: random)")


def check_pipeline_arguments(args: argparse.Namespace) -> None:
    """Refuse, in one line, a ``--json`` file that exists without ``--overwrite`` or a bad domain."""
    if args.json is not None and args.json.exists() and not args.overwrite:
        msg = f"{args.json} exists already (use --overwrite to replace it)"
        raise PipelineError(msg)
    if args.domain_id is not None and not 0 <= args.domain_id <= 232:
        msg = f"--domain-id {args.domain_id}: must be in 0..232"
        raise PipelineError(msg)


def write_json(path: Path, document: dict[str, Any], *, overwrite: bool) -> None:
    """Write ``document`` to ``path`` atomically (refused if it exists, unless ``overwrite``)."""
    with atomic_output(path, overwrite=overwrite) as temporary:
        temporary.write_text(json.dumps(document, indent=2) + "\n", encoding="utf-8")
