"""enavi-sim-node in process: the world in closed loop on simulation time, judged by its metrics."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

pytestmark = pytest.mark.ros

REPO_ROOT = Path(__file__).resolve().parents[1]
SMALL = {"event_width": 160, "event_height": 90, "rgb_width": 128, "rgb_height": 96}


def _overrides(**values: Any) -> list[Any]:
    from rclpy.parameter import Parameter

    return [Parameter(name, value=value) for name, value in {**SMALL, **values}.items()]


def _listen(make_node: Any) -> tuple[Any, dict[str, list[Any]]]:
    from enavi_msgs.msg import FollowingMetrics
    from event_camera_msgs.msg import EventPacket
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import Image

    got: dict[str, list[Any]] = {"events": [], "image": [], "odom": [], "clock": [], "metrics": []}
    node = make_node("listener")
    best_effort = QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT)
    node.create_subscription(EventPacket, "/event_camera/events", got["events"].append, best_effort)
    node.create_subscription(Image, "/image_raw", got["image"].append, best_effort)
    from nav_msgs.msg import Odometry

    node.create_subscription(Odometry, "/odom", got["odom"].append, QoSProfile(depth=100))
    node.create_subscription(Clock, "/clock", got["clock"].append, QoSProfile(depth=100))
    latched = QoSProfile(depth=10, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    node.create_subscription(FollowingMetrics, "/enavi_sim/metrics", got["metrics"].append, latched)
    return node, got


def _run(sim: Any, spin: Any, got: dict[str, list[Any]], timeout_s: float = 60.0) -> None:
    assert spin(lambda: sim.finished, timeout_s=timeout_s), "the simulated episode did not finish"
    counts: list[int] = []

    def settled() -> bool:  # drain what is still queued for the listener
        counts.append(sum(len(v) for v in got.values()))
        return len(counts) > 50 and counts[-1] == counts[-50]

    spin(settled, timeout_s=20.0)


def test_closed_loop_publishes_the_robots_topics_on_sim_time_and_reports_metrics(
    ros_context: Any, ros_executor: Any, make_node: Any, spin: Any
) -> None:
    from geometry_msgs.msg import Twist

    from enavi_sim.node import SimNode
    from enavi_sync.codec.evt3 import Evt3Decoder

    sim = SimNode(context=ros_context, parameter_overrides=_overrides(duration_s=1.5, path="P1"))
    ros_executor.add_node(sim)
    try:
        driver, got = _listen(make_node)
        commands = driver.create_publisher(Twist, "/commands/velocity", 10)
        forward = Twist()
        forward.linear.x = 0.4
        driver.create_timer(0.01, lambda: commands.publish(forward))
        assert spin(lambda: commands.get_subscription_count() > 0)
        _run(sim, spin, got)
    finally:
        ros_executor.remove_node(sim)
        sim.destroy_node()

    clock_s = np.array([m.clock.sec + 1e-9 * m.clock.nanosec for m in got["clock"]])
    assert np.all(np.diff(clock_s) > 0), "/clock only moves forward"
    assert clock_s[-1] - clock_s[0] == pytest.approx(1.5, abs=0.05)
    assert 40 <= len(got["image"]) <= 46, f"{len(got['image'])} frames in 1.5 s at 30 Hz"
    assert 70 <= len(got["odom"]) <= 76, f"{len(got['odom'])} odometry messages in 1.5 s at 50 Hz"
    decoder = Evt3Decoder(160, 90)
    cd_count, rising = 0, []
    for packet in sorted(got["events"], key=lambda m: m.seq):
        cd, triggers = decoder.feed(packet.events)
        cd_count += len(cd)
        rising.extend(triggers["t"][triggers["value"] == 1].tolist())
    assert [m.seq for m in sorted(got["events"], key=lambda m: m.seq)] == list(range(len(got["events"])))
    assert cd_count > 10_000
    assert 1e6 / np.median(np.diff(rising)) == pytest.approx(30.0, abs=0.01)
    final = got["metrics"][-1]
    assert final.finished and final.elapsed_s == pytest.approx(1.5, abs=0.05)
    assert final.travelled_m > 0.2, f"the base drove {final.travelled_m:.2f} m on 0.4 m/s commands"
    assert final.person_in_view_fraction > 0.9
    assert final.collisions == 0
    assert sim.final_metrics is not None and sim.final_metrics["travelled_m"] == pytest.approx(
        final.travelled_m
    )


def test_base_stops_when_the_driver_falls_silent(
    ros_context: Any, ros_executor: Any, make_node: Any, spin: Any
) -> None:
    from enavi_sim.node import SimNode

    sim = SimNode(context=ros_context, parameter_overrides=_overrides(duration_s=1.0))
    ros_executor.add_node(sim)
    try:
        _, got = _listen(make_node)
        _run(sim, spin, got)
    finally:
        ros_executor.remove_node(sim)
        sim.destroy_node()
    assert got["metrics"][-1].travelled_m < 0.01
    assert max(abs(m.twist.twist.linear.x) for m in got["odom"]) < 0.01


def test_the_world_still_runs_when_the_sim_node_itself_is_given_use_sim_time(
    ros_context: Any, ros_executor: Any, make_node: Any, spin: Any
) -> None:
    """A closed-loop launch may set use_sim_time for every node: the clock's source must not wait for it."""
    from enavi_sim.node import SimNode

    sim = SimNode(context=ros_context, parameter_overrides=_overrides(duration_s=0.5, use_sim_time=True))
    ros_executor.add_node(sim)
    try:
        _, got = _listen(make_node)
        _run(sim, spin, got, timeout_s=30.0)
    finally:
        ros_executor.remove_node(sim)
        sim.destroy_node()
    clock_s = [m.clock.sec + 1e-9 * m.clock.nanosec for m in got["clock"]]
    assert clock_s[-1] - clock_s[0] == pytest.approx(0.5, abs=0.05)
    assert got["metrics"][-1].finished


def test_params_file_keys_are_all_declared_by_the_node(ros_context: Any) -> None:
    from enavi_sim.node import SimNode

    params_file = REPO_ROOT / "params" / "enavi_sim_node.yaml"
    keys = yaml.safe_load(params_file.read_text())["/**"]["ros__parameters"]
    sim = SimNode(
        context=ros_context,
        cli_args=["--ros-args", "--params-file", str(params_file), "-p", "duration_s:=0.5"],
    )
    try:
        declared = set(sim._parameters)
        assert set(keys) <= declared, f"undeclared keys: {set(keys) - declared}"
        assert sim.config.map == keys["map"] and sim.config.event_width == keys["event_width"]
    finally:
        sim.destroy_node()


def test_bad_parameter_is_refused_naming_it(ros_context: Any) -> None:
    from enavi_sim.config import SimError
    from enavi_sim.node import SimNode

    with pytest.raises(SimError, match="parameter lighting = 'dusk': must be one of normal, low"):
        SimNode(context=ros_context, parameter_overrides=_overrides(lighting="dusk"))
    with pytest.raises(SimError, match="parameter event_width = 2000: must be >= 64 and <= 1280"):
        SimNode(context=ros_context, parameter_overrides={"event_width": 2000})
    with pytest.raises(SimError, match="parameter duration_s = 'long': must be a number"):
        SimNode(context=ros_context, parameter_overrides={"duration_s": "long"})


def test_parameters_come_as_a_dict_and_an_integer_is_taken_for_a_float(ros_context: Any) -> None:
    from enavi_sim.node import SimNode

    sim = SimNode(context=ros_context, parameter_overrides={**SMALL, "duration_s": 2, "lighting": "low"})
    try:
        assert sim.config.duration_s == 2.0 and isinstance(sim.config.duration_s, float)
        assert sim.world.episode.lighting == "low" and sim.world.config.event_width == 160
    finally:
        sim.destroy_node()


def test_real_time_pacing_never_runs_ahead_of_the_wall_clock(
    ros_context: Any, ros_executor: Any, make_node: Any, spin: Any
) -> None:
    import time

    from enavi_sim.node import SimNode

    sim = SimNode(context=ros_context, parameter_overrides=_overrides(duration_s=0.6, real_time_factor=1.0))
    ros_executor.add_node(sim)
    try:
        started = time.monotonic()
        assert spin(lambda: sim.finished, timeout_s=30.0)
        elapsed = time.monotonic() - started
    finally:
        ros_executor.remove_node(sim)
        sim.destroy_node()
    assert elapsed >= 0.55, f"0.6 simulated seconds took {elapsed:.2f} s of wall time at real_time_factor 1"


def _command(*args: str, timeout_s: float = 60.0) -> Any:
    import os
    import subprocess
    import sys

    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("_ROS_WHEELS_BOOTSTRAP_COMPLETE", "AMENT_PREFIX_PATH")
    }
    return subprocess.run(
        [sys.executable, "-m", "enavi_sim.node", *args],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        env=env,
        check=False,
    )


def test_the_command_runs_its_episode_writes_the_final_metrics_and_exits_0(tmp_path: Path) -> None:
    metrics_file = tmp_path / "metrics.yaml"
    sizes = [f"-p {name}:={value}" for name, value in SMALL.items()]
    ros_args = " ".join([*sizes, "-p duration_s:=1", f"-p metrics_file:={metrics_file}"]).split()
    result = _command("--ros-args", *ros_args)
    assert result.returncode == 0, result.stderr
    assert "following metrics: elapsed_s 1.0" in result.stderr, result.stderr
    metrics = yaml.safe_load(metrics_file.read_text())
    assert metrics["format"] == "enavi-sim-metrics" and metrics["finished"] is True
    assert metrics["episode"] == "office_a-P1-S1-normal-000"
    assert metrics["elapsed_s"] == pytest.approx(1.0, abs=0.04)
    assert metrics["travelled_m"] < 0.01, "nobody drove: the base stayed put"
    assert metrics["person_in_view_fraction"] > 0.9 and metrics["collisions"] == 0
    assert list(tmp_path.iterdir()) == [metrics_file], "no temporary left beside the metrics file"


def test_the_command_lists_its_parameters_and_refuses_bad_ones_in_one_line(tmp_path: Path) -> None:
    helped = _command("--help")
    assert helped.returncode == 0
    assert "real_time_factor = 0.0 (>= 0 and <= 100)" in helped.stdout, helped.stdout
    assert "metrics_file = ''" in helped.stdout
    refused = _command("--ros-args", "-p", "lighting:=dusk")
    assert refused.returncode == 1
    assert refused.stderr.strip().splitlines()[-1] == (
        "enavi-sim-node: parameter lighting = 'dusk': must be one of normal, low"
    ), refused.stderr
    missing = _command("--ros-args", "-p", f"metrics_file:={tmp_path / 'no' / 'such' / 'm.yaml'}")
    assert missing.returncode == 1 and "its folder does not exist" in missing.stderr
