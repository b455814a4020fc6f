"""Rewrite code written against eNavi's old flat layout to the packages of docs/ARCHITECTURE.md.

    .venv/bin/python tools/migrate_imports.py FILE...            # rewrite in place, list what changed
    .venv/bin/python tools/migrate_imports.py --check FILE...    # exit 1 if a file would change

For code from before the layout (a branch started earlier, a script outside the repository): it
rewrites imports and dotted names of moved modules (``enavi_sync.cli`` -> ``enavi_common.cli``),
``from PACKAGE import MODULE`` forms, file paths in prose (``enavi_sync/evt3.py``), and imports of
names that moved to another module (``from enavi_teleop.core import Velocity`` ->
``from enavi_common.driving import Velocity``; a renamed one is imported under its old name). Run
``ruff check --fix`` afterwards to sort the imports. It reads text, so check the result (``git
diff``): code that reaches a moved name as an attribute (``evt3.Evt3Encoder``) is not rewritten.
Delete this file once no code of the old layout is left.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

MODULES = {
    "enavi_sync.cli": "enavi_common.cli",
    "enavi_sync.node_support": "enavi_common.node_support",
    "enavi_sync.evt3": "enavi_sync.codec.evt3",
    "enavi_sync._evt3_decode": "enavi_sync.codec._evt3_decode",
    "enavi_sync._evt3_encode": "enavi_sync.codec._evt3_encode",
    "enavi_sync.event_packet": "enavi_sync.codec.event_packet",
    "enavi_sync.clock_map": "enavi_sync.core.clock_map",
    "enavi_sync.frame_matcher": "enavi_sync.core.frame_matcher",
    "enavi_sync.event_windows": "enavi_sync.core.event_windows",
    "enavi_sync.labels": "enavi_sync.core.labels",
    "enavi_sync.rgb": "enavi_sync.core.rgb",
    "enavi_sync.homography": "enavi_sync.core.homography",
    "enavi_sync.synchronizer": "enavi_sync.core.synchronizer",
    "enavi_sync.sync_params": "enavi_sync.core.sync_params",
    "enavi_sync.episode_source": "enavi_sync.core.episode_source",
    "enavi_sync.episode_file": "enavi_sync.formats.episode_file",
    "enavi_sync.dataset": "enavi_sync.formats.dataset",
    "enavi_sync.convert": "enavi_sync.commands.convert",
    "enavi_sync.dataset_cli": "enavi_sync.commands.dataset",
    "enavi_sync.calibrate": "enavi_sync.commands.calibrate",
    "enavi_sync.sync_node": "enavi_sync.node",
    "enavi_sync.synthetic": "enavi_testing.sync_episodes",
    "enavi_sync.bench": "benchmarks.cli",
    "enavi_sync.bench_codec": "benchmarks.codec",
    "enavi_sync.bench_sync": "benchmarks.sync",
    "enavi_recorder.bench": "benchmarks.recorder",
    "enavi_recorder.synthetic": "enavi_testing.recorder_streams",
    "enavi_sim.bench": "benchmarks.sim",
    "enavi_policy.bench": "benchmarks.policy",
    "enavi_policy.synthetic": "enavi_testing.policy_episodes",
    "enavi_policy.tiny_onnx": "enavi_testing.tiny_onnx",
    "enavi_policy.configuration": "enavi_policy.model.configuration",
    "enavi_policy.modeling": "enavi_policy.model.modeling",
    "enavi_policy.processor": "enavi_policy.model.processor",
    "enavi_policy.checkpoint": "enavi_policy.model.checkpoint",
    "enavi_policy.export": "enavi_policy.model.export",
    "enavi_policy.baseline": "enavi_policy.model.baseline",
    "enavi_policy.data": "enavi_policy.training.data",
    "enavi_policy.train": "enavi_policy.training.train",
    "enavi_policy.evaluate": "enavi_policy.training.evaluate",
    "enavi_policy.metrics": "enavi_policy.training.metrics",
    "enavi_policy.policy_runner": "enavi_policy.runtime.policy_runner",
    "enavi_policy.command_shaping": "enavi_policy.runtime.command_shaping",
    "enavi_policy.policy_node": "enavi_policy.runtime.policy_node",
    "enavi_policy.replay": "enavi_apps.replay",
    "enavi_policy.closed_loop": "enavi_apps.closed_loop",
    "enavi_policy.stages": "enavi_apps.stages",
    "enavi_policy.demo": "enavi_apps.demo.command",
}
"""Old module -> new module."""

PATHS = {"tools/bench_policy_node.py": "benchmarks/policy_node.py"}
"""Files that moved without being a module of the old layout."""

NAMES = {
    ("enavi_policy.model.configuration", "software_version"): ("enavi_common.version", "software_version"),
    ("enavi_recorder.episode", "software_version"): ("enavi_common.version", "software_version"),
    ("enavi_sync.commands.convert", "software_version"): ("enavi_common.version", "software_version"),
    ("enavi_teleop.core", "Velocity"): ("enavi_common.driving", "Velocity"),
    ("enavi_teleop.core", "ZERO"): ("enavi_common.driving", "ZERO"),
    ("enavi_teleop.core", "slew"): ("enavi_common.driving", "slew"),
    ("enavi_policy.runtime.command_shaping", "Velocity"): ("enavi_common.driving", "Velocity"),
    ("enavi_policy.runtime.command_shaping", "ZERO"): ("enavi_common.driving", "ZERO"),
    ("enavi_policy.runtime.command_shaping", "clamp_velocity"): ("enavi_common.driving", "clamp_velocity"),
    ("enavi_teleop.node", "COMMAND_QOS"): ("enavi_common.driving_node", "COMMAND_QOS"),
    ("enavi_teleop.node", "velocity_message"): ("enavi_common.driving_node", "velocity_message"),
    ("enavi_policy.runtime.policy_node", "COMMAND_QOS"): ("enavi_common.driving_node", "COMMAND_QOS"),
    ("enavi_sync.core.sync_params", "SyncError"): ("enavi_sync.errors", "SyncError"),
    ("enavi_sync.codec.evt3", "Evt3Encoder"): ("enavi_sync.codec.evt3_encoder", "Evt3Encoder"),
    ("enavi_sync.codec.evt3", "encode_evt3"): ("enavi_sync.codec.evt3_encoder", "encode_evt3"),
    ("enavi_sync.codec.evt3", "readout_order"): ("enavi_sync.codec.evt3_encoder", "readout_order"),
    ("enavi_sync.codec.evt3", "Evt3Packet"): ("enavi_testing.evt3_streams", "Evt3Packet"),
    ("enavi_sync.codec.evt3", "Evt3Packetizer"): ("enavi_testing.evt3_streams", "Evt3Packetizer"),
    ("enavi_sync.codec.evt3", "split_packets"): ("enavi_testing.evt3_streams", "split_packets"),
    ("enavi_sync.codec.evt3", "PixelMap"): ("enavi_sync.codec.pixel_map", "PixelMap"),
    ("enavi_sync.codec.evt3", "MAX_SENSOR_SIZE"): ("enavi_sync.codec.pixel_map", "MAX_SENSOR_SIZE"),
    ("enavi_sync.core.synchronizer", "sensor_size_problem"): (
        "enavi_sync.codec.pixel_map",
        "sensor_size_problem",
    ),
    ("benchmarks.codec", "synthetic_stream"): ("enavi_testing.evt3_streams", "synthetic_stream"),
    ("benchmarks.codec", "cpu_model"): ("benchmarks.machine", "cpu_model"),
    ("benchmarks.sync", "BlockStream"): ("enavi_testing.evt3_streams", "BlockStream"),
    ("enavi_testing.recorder_streams", "synthetic_cd_events"): (
        "enavi_testing.evt3_streams",
        "synthetic_cd_events",
    ),
    ("enavi_apps.replay", "ReplayError"): ("enavi_apps.pipeline", "PipelineError"),
    ("enavi_apps.replay", "_json_ready"): ("enavi_apps.pipeline", "json_ready"),
    ("enavi_apps.replay", "add_pipeline_arguments"): ("enavi_apps.pipeline", "add_pipeline_arguments"),
    ("enavi_apps.replay", "check_pipeline_arguments"): ("enavi_apps.pipeline", "check_pipeline_arguments"),
    ("enavi_apps.replay", "percentiles_ms"): ("enavi_apps.pipeline", "percentiles_ms"),
    ("enavi_apps.replay", "policy_parameters"): ("enavi_apps.pipeline", "policy_parameters"),
    ("enavi_apps.replay", "private_ros"): ("enavi_apps.pipeline", "private_ros"),
    ("enavi_apps.replay", "ros_call"): ("enavi_apps.pipeline", "ros_call"),
    ("enavi_apps.replay", "spin_until"): ("enavi_apps.pipeline", "spin_until"),
    ("enavi_apps.replay", "sync_arguments"): ("enavi_apps.pipeline", "sync_arguments"),
    ("enavi_apps.replay", "write_json"): ("enavi_apps.pipeline", "write_json"),
    ("enavi_policy.training.train", "run_sweep"): ("enavi_policy.training.sweep", "run_sweep"),
    ("enavi_policy.training.train", "write_table2"): ("enavi_policy.training.sweep", "write_table2"),
}
"""(new module, name) -> (the module that holds it now, its name there), after MODULES is applied."""

_SUBMODULE_IMPORT = re.compile(
    r"^(\s*)from ([\w.]+) import (\w+)(?: as (\w+))?([ \t]*(?:#.*)?)$", re.MULTILINE
)
_NAME_IMPORT = re.compile(
    r"^([ \t]*)from ([\w.]+) import (\([^)]*\)|[^\n(]*?)([ \t]*#[^\n]*)?$", re.MULTILINE
)


def _path_of(module: str) -> str:
    return module.replace(".", "/") + ".py"


def _rewrite_submodule_imports(text: str) -> str:
    """``from enavi_sync import episode_file`` -> ``from enavi_sync.formats import episode_file``."""

    def replace(match: re.Match[str]) -> str:
        indent, package, name, alias, rest = match.groups()
        new = MODULES.get(f"{package}.{name}")
        if new is None:
            return match.group(0)
        parent, _, base = new.rpartition(".")
        local = alias or name
        return f"{indent}from {parent} import {base}{f' as {local}' if local != base else ''}{rest}"

    return _SUBMODULE_IMPORT.sub(replace, text)


def _rewrite_dotted_names(text: str) -> str:
    """Every dotted name and file path of a moved module."""
    modules = "|".join(re.escape(name) for name in sorted(MODULES, key=len, reverse=True))
    text = re.sub(rf"(?<![\w.])({modules})(?!\w)", lambda m: MODULES[m.group(1)], text)
    paths = {_path_of(old): _path_of(new) for old, new in MODULES.items()} | PATHS
    pattern = "|".join(re.escape(name) for name in sorted(paths, key=len, reverse=True))
    return re.sub(rf"(?<![\w/.])({pattern})(?!\w)", lambda m: paths[m.group(1)], text)


def _rewrite_moved_names(text: str) -> str:
    """Split ``from M import a, b`` where some names now live elsewhere (renamed ones keep their name)."""

    def replace(match: re.Match[str]) -> str:
        indent, module, names, comment = match.group(1), match.group(2), match.group(3), match.group(4) or ""
        items = [item.strip() for item in names.strip("()").replace("\n", " ").split(",") if item.strip()]
        if not any((module, item.split(" as ")[0].strip()) in NAMES for item in items):
            return match.group(0)
        groups: dict[str, list[str]] = {}
        for item in items:
            name, _, alias = (part.strip() for part in item.partition(" as "))
            target, new_name = NAMES.get((module, name), (module, name))
            local = alias or name
            groups.setdefault(target, []).append(new_name if local == new_name else f"{new_name} as {local}")
        lines = [f"{indent}from {target} import {', '.join(found)}" for target, found in groups.items()]
        lines[0] += comment
        return "\n".join(lines)

    return _NAME_IMPORT.sub(replace, text)


def migrate(text: str) -> str:
    """``text`` rewritten to the new layout."""
    return _rewrite_moved_names(_rewrite_dotted_names(_rewrite_submodule_imports(text)))


def main(argv: list[str] | None = None) -> int:
    """Rewrite (or, with ``--check``, inspect) the given files; see the module docstring."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("files", nargs="+", type=Path)
    parser.add_argument("--check", action="store_true", help="change nothing; exit 1 if a file would change")
    args = parser.parse_args(argv)
    changed = []
    for path in args.files:
        try:
            old = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as error:
            print(f"migrate_imports: {path}: cannot read it ({error})", file=sys.stderr)
            return 1
        new = migrate(old)
        if new != old:
            changed.append(path)
            if not args.check:
                path.write_text(new, encoding="utf-8")
    for path in changed:
        print(f"{'would rewrite' if args.check else 'rewrote'} {path}")
    return 1 if args.check and changed else 0


if __name__ == "__main__":
    sys.exit(main())
