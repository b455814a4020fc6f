"""The architecture holds: one direction of dependency, the rooms, rclpy-free cores (docs/ARCHITECTURE.md).

The contracts are import-linter's, in pyproject.toml; ``make lint`` runs them too. Here they run on
the checkout, and the documented layer table is checked against the enforced one, so that the
picture and the rule cannot drift apart, and no installed package escapes the contracts.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import tomllib

REPO = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))
CONFIG = PYPROJECT["tool"]["importlinter"]


def _layers_contract() -> dict[str, object]:
    (contract,) = [c for c in CONFIG["contracts"] if c["type"] == "layers" and "containers" not in c]
    return contract


def test_the_import_contracts_are_kept() -> None:
    lint_imports = shutil.which("lint-imports", path=str(Path(sys.executable).parent))
    if lint_imports is None:
        pytest.skip("import-linter is not installed (the dev extra brings it)")
    result = subprocess.run(
        [lint_imports, "--no-cache"], cwd=REPO, capture_output=True, text=True, timeout=120, check=False
    )
    assert result.returncode == 0, result.stdout[-4000:]
    assert f"Contracts: {len(CONFIG['contracts'])} kept, 0 broken." in result.stdout


def test_the_documented_layers_are_the_enforced_ones() -> None:
    text = (REPO / "docs" / "ARCHITECTURE.md").read_text(encoding="utf-8")
    table = text.split("tests/test_architecture.py checks them against pyproject.toml -->", 1)[1]
    rows = [line for line in table.split("\n\n", 1)[0].splitlines() if line.startswith("| ")][1:]
    documented = [set(re.findall(r"`(\w+)`", row.split("|")[2])) for row in rows]
    enforced = [{name.strip() for name in layer.split("|")} for layer in _layers_contract()["layers"]]
    assert documented == enforced


def test_every_installed_package_is_under_contract() -> None:
    installed = set(PYPROJECT["tool"]["scikit-build"]["wheel"]["packages"])
    in_layers = {name.strip() for layer in _layers_contract()["layers"] for name in layer.split("|")}
    assert installed == set(CONFIG["root_packages"]) == in_layers
    assert set(PYPROJECT["tool"]["mypy"]["files"]) == installed
