"""``enavi-bench``: eNavi's benchmarks, one subcommand per area.

::

    enavi-bench codec  [options]    # EVT 3.0 codec vs the evt3 package (benchmarks.codec)
    enavi-bench sync   [options]    # online/offline synchronization (benchmarks.sync)
    enavi-bench policy [options]    # policy training and inference (benchmarks.policy)
    enavi-bench recorder [options]  # recording the robot's full-rate streams (benchmarks.recorder)
    enavi-bench sim    [options]    # synthetic world speed, sim-s per wall-s (benchmarks.sim)
    enavi-bench policy-node [options]  # observation -> Twist latency of the node (benchmarks.policy_node)
    enavi-bench compression [options]  # episode-file compression (benchmarks.compression)

Each subcommand lives in its own module, imported only when asked for, with a
``main(argv: list[str] | None = None) -> int`` that parses the remaining arguments itself
(``enavi-bench codec --help``). A subcommand whose module is not part of this installation says
so in one line and exits 1. Benchmarks print Markdown tables meant for the README, with the
machine they ran on.
"""

from __future__ import annotations

import argparse
import importlib
from collections.abc import Callable
from typing import Final

from enavi_common.cli import EnaviError, command

__all__ = ["SUBCOMMANDS", "main"]

SUBCOMMANDS: Final = {
    "codec": ("benchmarks.codec", "EVT 3.0 decode, fused histogram, scan and encode speeds"),
    "sync": ("benchmarks.sync", "synchronization latency and conversion speed"),
    "policy": ("benchmarks.policy", "policy training throughput and inference latency"),
    "recorder": ("benchmarks.recorder", "recording the robot's full-rate streams: messages lost, CPU"),
    "sim": ("benchmarks.sim", "synthetic world speed: simulated seconds per wall second"),
    "policy-node": ("benchmarks.policy_node", "enavi-policy-node's observation -> Twist latency"),
    "compression": (
        "benchmarks.compression",
        "episode-file compression: conversion speed, size and training read speed",
    ),
}
"""Subcommand -> (module with ``main(argv)``, one-line description)."""


@command("enavi-bench")
def main(argv: list[str] | None = None) -> int:
    """Run one benchmark subcommand; the arguments after its name go to it.

    Args:
        argv: command-line arguments without the program name (default: ``sys.argv[1:]``).

    Returns:
        The subcommand's exit status.
    """
    parser = argparse.ArgumentParser(
        prog="enavi-bench",
        description="eNavi benchmarks. 'enavi-bench SUBCOMMAND --help' for a subcommand's options.",
    )
    subcommands = parser.add_subparsers(dest="subcommand", metavar="SUBCOMMAND", required=True)
    for name, (_, description) in SUBCOMMANDS.items():
        subcommands.add_parser(name, help=description, add_help=False)
    known, rest = parser.parse_known_args(argv)
    module_name, _ = SUBCOMMANDS[known.subcommand]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as error:
        if error.name is not None and module_name.startswith(error.name):
            msg = f"{known.subcommand}: not available in this installation ({module_name} is missing)"
            raise EnaviError(msg) from None
        raise
    run: Callable[[list[str]], int] = module.main
    return run(rest)
