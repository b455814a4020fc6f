r"""``enavi-closed-loop``: a policy (or the detector+PID baseline) drives the synthetic robot.

::

    enavi-closed-loop --model CKPT_DIR|MODEL.onnx | --baseline GAINS \
        [--map office_a] [--path P1] [--subject S1] [--light normal|low] [--duration-s 20] [--seed 0] \
        [--detector hog|yolo] [--yolo-weights FILE] [--params SYNC.yaml] [--policy-params POLICY.yaml] \
        [--json FILE] [--overwrite]

One process, a private ROS context, one executor, simulation time: ``enavi-sim-node`` (the world,
no expert; the episode spec from the flags), ``enavi-sync-node`` (``--params``) and
``enavi-policy-node`` (enabled, ``require_teleop: false``, the rest from ``--policy-params``),
wired by their default topics exactly as on the robot. The baseline is a backend of the policy
node (``backend: baseline``: the detector on each observation's RGB image, then the PID
controllers of :mod:`enavi_policy.baseline` with gains from an ``enavi-eval`` report or a JSON
file), so it drives through the same clamps, acceleration limits and timeouts as the policies.

Printed (and written with ``--json``): the final ``enavi_msgs/FollowingMetrics`` of the run
(time with the person in view, distance kept, losses, collisions, distance travelled, path
progress), with the episode spec and the driver.

Exit status 0 on success; a model, gains file or parameter that cannot be used ends with one line
and status 1.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from enavi_sync.cli import command

__all__ = ["main"]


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
    parser.add_argument(
        "--detector", default="hog", help="the baseline's detector: hog or yolo (default hog)"
    )
    parser.add_argument("--yolo-weights", type=Path, default=Path("yolov8n.pt"), help="YOLO weight file")
    parser.add_argument("--map", default="office_a", help="map (default office_a)")
    parser.add_argument("--path", default="P1", help="the person's path (default P1)")
    parser.add_argument("--subject", default="S1", help="subject (default S1)")
    parser.add_argument("--light", default="normal", help="lighting: normal or low (default normal)")
    parser.add_argument("--duration-s", type=float, default=20.0, help="simulated seconds (default 20)")
    parser.add_argument("--seed", type=int, default=0, help="episode seed (default 0)")
    parser.add_argument("--params", type=Path, help="sync parameters file (as enavi-sync-node)")
    parser.add_argument("--policy-params", type=Path, help="enavi-policy-node parameters file")
    parser.add_argument("--json", type=Path, help="also write the result as JSON to this file")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --json file")
    return parser


@command("enavi-closed-loop")
def main(argv: list[str] | None = None) -> int:
    """Drive one episode; see the module docstring. Returns the exit status."""
    _parser().parse_args(sys.argv[1:] if argv is None else argv)
    raise NotImplementedError("enavi-closed-loop: being written on branch drive")


if __name__ == "__main__":
    sys.exit(main())
