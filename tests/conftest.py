"""Shared pytest fixtures: in-process ROS 2 with private contexts, and the real recordings.

ROS isolation: every test run talks on its own ``ROS_DOMAIN_ID`` and only over localhost, set here
before anything imports rclpy, so that parallel runs (and child processes a test starts) never
see each other's topics. Each ROS test gets a private ``rclpy.context.Context``; nodes made through
the ``make_node`` fixture are destroyed and the context shut down afterwards.

Real data: the recordings in ``tests/data`` (origin, licence and checksums in its README). Tests
that need them fail, rather than skip, when they are missing: they are part of what proves the
decoder right.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
os.environ.pop("ROS_LOCALHOST_ONLY", None)  # deprecated in Jazzy; the range above replaces it

REPO_ROOT = Path(__file__).resolve().parent.parent
TEST_DATA_DIR = REPO_ROOT / "tests" / "data"


@pytest.fixture(scope="session")
def real_evt3_bag() -> Path:
    """The real EVT3 rosbag2 recorded by metavision_driver (Gen3.1 640x480, 1 kHz trigger)."""
    bag = TEST_DATA_DIR / "evt3" / "event_camera_py_test_events_1"
    if not (bag / "metadata.yaml").is_file():
        pytest.fail(f"real EVT3 bag missing at {bag} (see tests/data/README.md)")
    return bag


@pytest.fixture
def ros_context() -> Iterator[Any]:
    """A private, initialised rclpy context, shut down after the test."""
    rclpy = pytest.importorskip("rclpy")
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context, domain_id=int(os.environ["ROS_DOMAIN_ID"]))
    try:
        yield context
    finally:
        rclpy.try_shutdown(context=context)


@pytest.fixture
def ros_executor(ros_context: Any) -> Iterator[Any]:
    """A SingleThreadedExecutor on the private context (the executor eNavi's nodes are run with)."""
    from rclpy.executors import SingleThreadedExecutor

    executor = SingleThreadedExecutor(context=ros_context)
    try:
        yield executor
    finally:
        executor.shutdown(timeout_sec=1.0)


@pytest.fixture
def make_node(ros_context: Any, ros_executor: Any) -> Iterator[Callable[..., Any]]:
    """Create plain nodes on the private context, added to ``ros_executor`` and destroyed after."""
    import rclpy

    nodes: list[Any] = []

    def _make(name: str, **kwargs: Any) -> Any:
        node = rclpy.create_node(name, context=ros_context, **kwargs)
        ros_executor.add_node(node)
        nodes.append(node)
        return node

    try:
        yield _make
    finally:
        for node in nodes:
            ros_executor.remove_node(node)
            node.destroy_node()


def spin_until(executor: Any, condition: Callable[[], bool], timeout_s: float = 5.0) -> bool:
    """Spin ``executor`` in short, bounded steps until ``condition()`` holds or ``timeout_s`` passes.

    Returns the final value of ``condition()``; never blocks longer than ``timeout_s`` plus one
    10 ms step.
    """
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() >= deadline:
            return condition()
        executor.spin_once(timeout_sec=0.01)
    return True


@pytest.fixture
def spin(ros_executor: Any) -> Callable[..., bool]:
    """``spin(condition, timeout_s=5.0)``: spin the test's executor until ``condition()`` holds."""

    def _spin(condition: Callable[[], bool], timeout_s: float = 5.0) -> bool:
        return spin_until(ros_executor, condition, timeout_s)

    return _spin


@pytest.fixture(scope="module")
def one_torch_thread() -> Iterator[None]:
    """One torch thread for a test module (``pytestmark = pytest.mark.usefixtures(...)``).

    On a shared 2-core machine two torch threads spin against the other processes; torch is
    imported here, not at the top, so that the ROS-only tests do not load it.
    """
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
