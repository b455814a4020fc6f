r"""``enavi-replay``: a recorded episode through the real sync and policy nodes, scored like enavi-eval.

::

    enavi-replay BAG --model CKPT_DIR|MODEL.onnx [--params SYNC.yaml] [--policy-params POLICY.yaml] \
        [--json FILE] [--overwrite]

One process, a private ROS context, three nodes on one executor: a player that publishes the
bag's messages (events, images, odometry, commands) one at a time with ``/clock`` at their record
time, ``enavi-sync-node`` (``use_sim_time``, the parameters of ``--params``, the same file
``enavi-convert --params`` reads) and ``enavi-policy-node`` (enabled, ``require_teleop: false``,
its commands on ``/enavi_replay/commands`` so that they do not mix with the recorded ones; the
rest from ``--policy-params``). The player waits until each message has been taken, and after
each observation until the policy has answered it, so nothing is dropped however slow the model
is; the policy node keeps its wall clock, so its latencies are real.

Printed (and written with ``--json``): MAE against the expert (the observation's ``action``, the
odometry label) with enavi-eval's definitions (:func:`enavi_policy.evaluate.mae`: frames whose
label is known; total = mean of linear and angular), once for the model's outputs (what
enavi-eval scores on the converted episode) and once for the Twists the node sent (after its
clamps and acceleration limits); and the observation->Twist latency percentiles (arrival of the
observation at the policy node to the publish of its Twist, wall clock) with the inference time.

Exit status 0 on success; a bag, model or parameter file that cannot be used ends with one line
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
        prog="enavi-replay",
        description="Replay a recorded episode through enavi-sync-node and enavi-policy-node in one "
        "process; print the MAE against the expert and the observation->Twist latency.",
    )
    parser.add_argument("bag", type=Path, help="episode folder (rosbag2 + sidecars)")
    parser.add_argument(
        "--model",
        "--checkpoint",
        dest="model",
        type=Path,
        required=True,
        help="exported .onnx file or checkpoint folder",
    )
    parser.add_argument("--params", type=Path, help="sync parameters (as enavi-convert --params)")
    parser.add_argument("--policy-params", type=Path, help="enavi-policy-node parameters file")
    parser.add_argument("--json", type=Path, help="also write the result as JSON to this file")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --json file")
    return parser


@command("enavi-replay")
def main(argv: list[str] | None = None) -> int:
    """Replay one episode; see the module docstring. Returns the exit status."""
    _parser().parse_args(sys.argv[1:] if argv is None else argv)
    raise NotImplementedError("enavi-replay: being written on branch drive")


if __name__ == "__main__":
    sys.exit(main())
