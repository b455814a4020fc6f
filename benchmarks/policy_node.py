"""``enavi-bench policy-node``: observation -> Twist latency of enavi-policy-node, with real ONNX models.

    enavi-bench policy-node [--duration-s 20] [--repeats 3] [--threads 1,2] [--model FUSION.onnx]

What it does, per model and repeat:

1. A feeder process publishes ``enavi_msgs/SyncedObservation`` at 30 Hz on ``/enavi/observation``
   (180x320 rgb8 + 16UC2 random content, header stamped at publish time), as enavi-sync-node would.
2. This process runs enavi-policy-node (enabled, ``require_teleop: false``) and a subscriber of
   ``/commands/velocity`` on one SingleThreadedExecutor, for ``--duration-s``.
3. It reports the node's own statistics: ``stamp->publish`` (the observation's header stamp to the
   command's publish, ROS time: DDS transfer from the feeder, queueing, conversion, inference and
   publish), ``receive->publish`` (from the observation callback) and the inference time, as
   p50 / p90 / p99 / max over every answered observation, plus how many observations were
   skipped because inference was busy.

Models, side by side in one run:

- ``fusion``: a fusion-sized stand-in for ENP-Fusion, built here with random weights: two
  MobileNetV3-Small encoders (RGB 3 channels, events 2 channels), a one-layer Transformer encoder
  over the two feature tokens, an MLP head; the contract's preprocessing (ImageNet normalisation,
  log1p on event counts) and output scaling inside the graph; exported with
  ``torch.onnx.export(dynamo=True)``, 180x320 inputs.
- or, with ``--model``, that file: an ENP-Fusion exported with ``enavi-export --format onnx`` from
  a trained checkpoint (any modality the contract allows; the feeder's observations carry both).
- ``tiny``: :mod:`enavi_testing.tiny_onnx` (microseconds of inference): the node's own overhead.

Before the node runs, ONNX Runtime alone is timed on the same fusion model (``--direct-runs``
calls, best-of the repeats), so the node's overhead over bare inference can be read off.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from enavi_common.cli import EnaviError, command

HEIGHT, WIDTH = 180, 320
RATE_HZ = 30.0


def build_fusion_model(path: Path) -> Path:
    """Export the fusion-sized stand-in (see the module docstring) to ``path``."""
    import onnx  # noqa: PLC0415
    import torch  # noqa: PLC0415
    from torchvision.models import mobilenet_v3_small  # noqa: PLC0415

    class FusionStandIn(torch.nn.Module):
        mean: torch.Tensor
        std: torch.Tensor
        scale: torch.Tensor

        def __init__(self) -> None:
            super().__init__()
            self.rgb_encoder = mobilenet_v3_small(weights=None).features  # (B, 576, h, w)
            self.event_encoder = mobilenet_v3_small(weights=None).features
            first = self.event_encoder[0][0]
            self.event_encoder[0][0] = torch.nn.Conv2d(2, first.out_channels, 3, 2, 1, bias=False)
            self.project = torch.nn.Linear(576, 256)
            self.fusion = torch.nn.TransformerEncoderLayer(256, 4, 512, batch_first=True, dropout=0.0)
            self.head = torch.nn.Sequential(
                torch.nn.Linear(512, 128), torch.nn.ReLU(), torch.nn.Linear(128, 2)
            )
            self.register_buffer("mean", torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1))
            self.register_buffer("std", torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1))
            self.register_buffer("scale", torch.tensor([0.5, 1.5]))

        def forward(self, rgb: torch.Tensor, events: torch.Tensor) -> torch.Tensor:
            x_rgb = (rgb.permute(0, 3, 1, 2).float() / 255.0 - self.mean) / self.std  # (1, 3, H, W)
            x_events = torch.log1p(events.permute(0, 3, 1, 2).float())  # (1, 2, H, W)
            t_rgb = self.project(self.rgb_encoder(x_rgb).mean(dim=(2, 3)))  # (1, 256)
            t_events = self.project(self.event_encoder(x_events).mean(dim=(2, 3)))  # (1, 256)
            fused = self.fusion(torch.stack([t_rgb, t_events], dim=1))  # (1, 2, 256)
            return torch.tanh(self.head(fused.flatten(1))) * self.scale  # (1, 2)

    torch.manual_seed(0)
    module = FusionStandIn().eval()
    rgb = torch.zeros(1, HEIGHT, WIDTH, 3, dtype=torch.uint8)
    events = torch.zeros(1, HEIGHT, WIDTH, 2, dtype=torch.uint16)
    with torch.no_grad():
        program = torch.onnx.export(
            module, (rgb, events), input_names=["rgb", "events"], output_names=["action"], dynamo=True
        )
    assert program is not None  # dynamo export returns the program
    model = program.model_proto
    onnx.helper.set_model_props(
        model,
        {
            "enavi.modality": "fusion",
            "enavi.input_height": str(HEIGHT),
            "enavi.input_width": str(WIDTH),
            "enavi.action_scale": json.dumps([0.5, 1.5]),
            "enavi.software": "enavi benchmarks/policy_node.py (random-weight stand-in)",
            "enavi.checkpoint_sha256": "",
        },
    )
    onnx.save(model, str(path))
    return path


def time_direct(path: Path, threads: int, runs: int) -> dict[str, float]:
    """ONNX Runtime alone on ``path``: percentiles of ``runs`` calls, ms."""
    from enavi_policy.runtime.policy_runner import OnnxPolicyRunner  # noqa: PLC0415

    runner = OnnxPolicyRunner(path, threads=threads)
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (HEIGHT, WIDTH, 3), dtype=np.uint8)
    events = rng.integers(0, 4, (HEIGHT, WIDTH, 2), dtype=np.uint16)
    for _ in range(5):
        runner.predict(rgb, events)
    samples = []
    for _ in range(runs):
        started = time.perf_counter()
        runner.predict(rgb, events)
        samples.append(1e3 * (time.perf_counter() - started))
        time.sleep(0.02)  # the node's duty cycle at 30 Hz, not a tight loop
    values = np.asarray(samples)
    return {f"p{q}": float(np.percentile(values, q)) for q in (50, 90, 99)} | {"max": float(values.max())}


def feed(duration_s: float) -> int:
    """The feeder process: observations at 30 Hz for ``duration_s``."""
    import rclpy  # noqa: PLC0415
    from enavi_msgs.msg import SyncedObservation  # noqa: PLC0415
    from rclpy.executors import ExternalShutdownException  # noqa: PLC0415
    from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: PLC0415
    from rclpy.utilities import try_shutdown  # noqa: PLC0415

    rclpy.init()
    node = rclpy.create_node("bench_feeder")
    publisher = node.create_publisher(
        SyncedObservation,
        "/enavi/observation",
        QoSProfile(depth=2, reliability=ReliabilityPolicy.BEST_EFFORT),
    )
    rng = np.random.default_rng(1)
    frames = []
    for _ in range(8):
        message = SyncedObservation()
        message.rgb.height, message.rgb.width, message.rgb.encoding, message.rgb.step = (
            HEIGHT,
            WIDTH,
            "rgb8",
            WIDTH * 3,
        )
        message.rgb.data = rng.integers(0, 256, (HEIGHT, WIDTH, 3), dtype=np.uint8).tobytes()
        message.events.height, message.events.width = HEIGHT, WIDTH
        message.events.encoding, message.events.step = "16UC2", WIDTH * 4
        message.events.data = rng.integers(0, 4, (HEIGHT, WIDTH, 2), dtype=np.uint16).tobytes()
        frames.append(message)
    count = 0

    def publish() -> None:
        nonlocal count
        message = frames[count % len(frames)]
        message.frame_index = count
        message.header.stamp = node.get_clock().now().to_msg()
        publisher.publish(message)
        count += 1

    node.create_timer(1.0 / RATE_HZ, publish)
    deadline = time.monotonic() + duration_s
    try:
        while time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass  # terminated by the benchmark: the normal end
    finally:
        node.destroy_node()
        try_shutdown()
    return 0


def run_node(model: Path, duration_s: float, threads: int) -> dict[str, float]:
    """One timed run of the policy node against a feeder process."""
    import rclpy  # noqa: PLC0415
    from geometry_msgs.msg import Twist  # noqa: PLC0415
    from rclpy.context import Context  # noqa: PLC0415
    from rclpy.executors import SingleThreadedExecutor  # noqa: PLC0415
    from rclpy.utilities import try_shutdown  # noqa: PLC0415

    from enavi_common.driving_node import COMMAND_QOS  # noqa: PLC0415
    from enavi_policy.runtime.policy_node import PolicyNode  # noqa: PLC0415

    context = Context()
    rclpy.init(context=context)
    policy = PolicyNode(
        context=context,
        parameter_overrides={
            "model_path": str(model),
            "require_teleop": False,
            "start_enabled": True,
            "onnx_threads": threads,
            "statistics_window": 100000,
        },
    )
    listener = rclpy.create_node("bench_listener", context=context)
    twists = 0

    def count(_: Any) -> None:
        nonlocal twists
        twists += 1

    listener.create_subscription(Twist, "commands/velocity", count, COMMAND_QOS)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(policy)
    executor.add_node(listener)
    feeder = subprocess.Popen(
        [sys.executable, "-m", "benchmarks.policy_node", "--feed", "3600"],
        env={k: v for k, v in os.environ.items() if k != "_ROS_WHEELS_BOOTSTRAP_COMPLETE"},
    )
    try:
        deadline = time.monotonic() + 60.0
        while policy.counters["inferences"] < 10:  # the feeder is up and discovery is done
            if time.monotonic() > deadline or feeder.poll() is not None:
                msg = "the feeder process sent nothing within 60 s"
                raise RuntimeError(msg)
            executor.spin_once(timeout_sec=0.05)
        policy.reset_statistics()
        twists = 0
        started = time.monotonic()
        while time.monotonic() - started < duration_s:
            executor.spin_once(timeout_sec=0.05)
        stats = policy.statistics()
    finally:
        feeder.terminate()
        feeder.wait(timeout=30)
        executor.shutdown()
        policy.destroy_node()
        listener.destroy_node()
        try_shutdown(context=context)
    stats["twists_received"] = float(twists)
    return stats


@command("enavi-bench policy-node")
def main(argv: list[str] | None = None) -> int:
    """Build the models, time bare inference, run the node per model and repeat, print a table.

    Args:
        argv: the arguments after ``policy-node`` (default: ``sys.argv[1:]``).

    Returns:
        The exit status.
    """
    parser = argparse.ArgumentParser(prog="enavi-bench policy-node", description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration-s", type=float, default=20.0, help="measured seconds per run")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", default="1,2", help="ONNX Runtime intra-op thread counts to compare")
    parser.add_argument("--direct-runs", type=int, default=300)
    parser.add_argument("--json", type=Path, help="also write the results here")
    parser.add_argument("--model", type=Path, help="an exported model to time instead of the stand-in")
    parser.add_argument("--feed", type=float, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.feed is not None:
        return feed(args.feed)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 100))
    thread_counts = [int(t) for t in args.threads.split(",")]

    from enavi_testing.tiny_onnx import build_tiny_policy  # noqa: PLC0415

    results: dict[str, Any] = {
        "duration_s": args.duration_s,
        "load_average": os.getloadavg(),
        "runs": {},
        "direct_fusion_ms": {},
    }
    with tempfile.TemporaryDirectory() as folder:
        if args.model is not None and not args.model.is_file():
            msg = f"--model {args.model}: no such file"
            raise EnaviError(msg)
        fusion = args.model if args.model is not None else build_fusion_model(Path(folder) / "fusion.onnx")
        results["model"] = str(args.model) if args.model is not None else "fusion stand-in (random weights)"
        tiny = build_tiny_policy(Path(folder) / "tiny.onnx", height=HEIGHT, width=WIDTH)
        configs = [(f"fusion, {t} thr", fusion, t) for t in thread_counts]
        configs.append((f"tiny, {thread_counts[0]} thr", tiny, thread_counts[0]))
        for repeat in range(args.repeats):
            for t in thread_counts:
                direct = time_direct(fusion, t, args.direct_runs)
                results["direct_fusion_ms"].setdefault(f"{t} thr", []).append(direct)
            for name, path, threads in configs:
                stats = run_node(path, args.duration_s, threads)
                results["runs"].setdefault(name, []).append(stats)
                p99 = stats["latency_stamp_to_publish_ms_p99"]
                print(f"repeat {repeat + 1} {name}: p99 stamp->publish {p99:.1f} ms", file=sys.stderr)
    results["load_average_after"] = os.getloadavg()
    _print_table(results)
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
    return 0


def _print_table(results: dict[str, Any]) -> None:
    load = " / ".join(f"{x:.1f}" for x in results["load_average"])
    print(f"load average before: {load} (1, 5, 15 min)")
    print(f"ONNX Runtime alone, {results.get('model', 'fusion stand-in')}, one call every 20 ms (ms):")
    for name, runs in results["direct_fusion_ms"].items():
        for i, d in enumerate(runs, 1):
            figures = "  ".join(f"{key} {d[key]:.2f}" for key in ("p50", "p90", "p99", "max"))
            print(f"  {name} repeat {i}: {figures}")
    print(f"\nenavi-policy-node, 30 Hz observations for {results['duration_s']:g} s per run (ms):")
    print(
        "model           run  answered  skipped | stamp->publish p50 p90 p99 max "
        "| receive->publish p50 p99 | inference p50 p99"
    )
    for name, runs in results["runs"].items():
        for i, s in enumerate(runs, 1):
            print(
                f"{name:15s} {i:3d}  {s['inferences']:8.0f}  {s['observations_skipped_busy']:7.0f} | "
                f"{s['latency_stamp_to_publish_ms_p50']:6.2f} {s['latency_stamp_to_publish_ms_p90']:6.2f} "
                f"{s['latency_stamp_to_publish_ms_p99']:6.2f} {s['latency_stamp_to_publish_ms_max']:6.2f} | "
                f"{s['latency_receive_to_publish_ms_p50']:6.2f} "
                f"{s['latency_receive_to_publish_ms_p99']:6.2f} | "
                f"{s['inference_ms_p50']:6.2f} {s['inference_ms_p99']:6.2f}"
            )


if __name__ == "__main__":
    sys.exit(main())
