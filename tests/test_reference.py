"""docs/REFERENCE.md stays true: every params-file key is declared by its node, every declared
parameter is documented, every command is listed.

The nodes are started in-process with each of their params files, as the nodes' own tests do
(e.g. ``test_sync_node.py::test_params_file_keys_are_all_declared_and_give_the_defaults``), through
the helpers ``tools/make_reference.py`` generates the reference with.
"""

from __future__ import annotations

import importlib.util
import re
import sys
from pathlib import Path
from typing import Any

import pytest
import tomllib

REPO = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("make_reference", REPO / "tools" / "make_reference.py")
assert _spec is not None and _spec.loader is not None
reference = importlib.util.module_from_spec(_spec)
sys.modules["make_reference"] = reference
_spec.loader.exec_module(reference)

CASES = [(spec, name) for spec in reference.NODES for name in spec.params_files]


def _node_section(text: str, command: str) -> str:
    match = re.search(rf"^### {re.escape(command)} \(.*?(?=^### |^## )", text, flags=re.M | re.S)
    assert match is not None, f"docs/REFERENCE.md has no section for {command}"
    return match.group(0)


def test_every_params_file_belongs_to_a_node() -> None:
    files = {p.name for p in (REPO / "params").glob("*.yaml")}
    covered = {name for spec in reference.NODES for name in spec.params_files}
    assert files == covered


@pytest.mark.parametrize(("spec", "params_file"), CASES, ids=[name for _, name in CASES])
def test_params_file_keys_are_declared_and_documented(spec: Any, params_file: str, tmp_path: Path) -> None:
    keys = set(reference.params_file_values(params_file))
    with reference.started_node(spec, params_file, tmp_path) as node:
        declared = reference.declared_parameters(node)
    undeclared = sorted(keys - set(declared))
    assert undeclared == [], f"params/{params_file} sets parameters {spec.command} does not declare"
    section = _node_section((REPO / "docs" / "REFERENCE.md").read_text(encoding="utf-8"), spec.command)
    undocumented = [name for name in declared if f"| `{name}` |" not in section]
    assert undocumented == [], (
        f"{spec.command} declares parameters docs/REFERENCE.md does not list: run tools/make_reference.py"
    )


def test_every_command_is_in_the_reference() -> None:
    scripts = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))["project"]["scripts"]
    text = (REPO / "docs" / "REFERENCE.md").read_text(encoding="utf-8")
    missing = [name for name in scripts if f"#### {name}\n" not in text]
    assert missing == [], "commands missing from docs/REFERENCE.md: run tools/make_reference.py"


def test_the_readme_links_the_reference() -> None:
    assert "(docs/REFERENCE.md)" in (REPO / "README.md").read_text(encoding="utf-8")
