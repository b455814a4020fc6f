"""tools/migrate_imports.py turns code of the old flat layout into imports that resolve today."""

from __future__ import annotations

import importlib
import importlib.util
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("migrate_imports", REPO / "tools" / "migrate_imports.py")
assert _spec is not None and _spec.loader is not None
migrate_imports = importlib.util.module_from_spec(_spec)
sys.modules["migrate_imports"] = migrate_imports
_spec.loader.exec_module(migrate_imports)

OLD = """\
from enavi_sync import episode_file as ef
from enavi_sync.cli import EnaviError, command
from enavi_sync.evt3 import CD_DTYPE, Evt3Decoder, encode_evt3, split_packets
from enavi_sync.sync_params import SyncError, SyncParams
from enavi_teleop.core import ZERO, TeleopConfig, Velocity  # the command type
from enavi_policy.replay import ReplayError, _json_ready, private_ros
from enavi_policy import demo
import enavi_sync.dataset
See enavi_sync/evt3.py and tools/bench_policy_node.py.
"""

NEW = """\
from enavi_sync.formats import episode_file as ef
from enavi_common.cli import EnaviError, command
from enavi_sync.codec.evt3 import CD_DTYPE, Evt3Decoder
from enavi_sync.codec.evt3_encoder import encode_evt3
from enavi_testing.evt3_streams import split_packets
from enavi_sync.errors import SyncError
from enavi_sync.core.sync_params import SyncParams
from enavi_common.driving import ZERO, Velocity  # the command type
from enavi_teleop.core import TeleopConfig
from enavi_apps.pipeline import PipelineError as ReplayError, json_ready as _json_ready, private_ros
from enavi_apps.demo import command as demo
import enavi_sync.formats.dataset
See enavi_sync/codec/evt3.py and benchmarks/policy_node.py.
"""


def test_old_imports_become_the_new_ones() -> None:
    assert migrate_imports.migrate(OLD) == NEW
    assert migrate_imports.migrate(NEW) == NEW  # idempotent: new code is left alone


def test_every_target_exists() -> None:
    for module in migrate_imports.MODULES.values():
        importlib.import_module(module)
    for module, name in migrate_imports.NAMES.values():
        assert hasattr(importlib.import_module(module), name), f"{module}.{name}"
    for new in migrate_imports.PATHS.values():
        assert (REPO / new).is_file()
