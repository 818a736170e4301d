"""The package rooms of docs/architecture: which package may import which (checked on the source, by AST).

``infra/`` is the one leaf below all four rooms (atomic writes, the typed TOML mechanism): every package may
import it, and it imports nothing but the standard library."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# package -> top-level modules it must never import (shared/docs/architecture.md)
FORBIDDEN: dict[str, set[str]] = {
    "models": {"dms", "control", "bridge", "zenoh", "rerun"},
    "dms": {"control", "bridge", "zenoh", "rerun"},
    "control": {"dms", "models", "bridge", "torch", "zenoh", "rerun"},
}


def imported_top_levels(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def test_checker_sees_imports(tmp_path: Path) -> None:
    src = tmp_path / "m.py"
    src.write_text("import torch.nn as nn\nfrom zenoh import ext\ndef f():\n    import rerun\nfrom . import x\n")
    assert imported_top_levels(src) == {"torch", "zenoh", "rerun"}


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_package_keeps_to_its_room(package: str) -> None:
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, f"no sources found for {package}"
    offences = {
        str(f.relative_to(ROOT)): sorted(imported_top_levels(f) & FORBIDDEN[package]) for f in files
    }
    assert {k: v for k, v in offences.items() if v} == {}



def test_infra_is_a_standard_library_leaf() -> None:
    files = sorted((ROOT / "infra").rglob("*.py"))
    assert files, "no sources found for infra"
    allowed = set(sys.stdlib_module_names) | {"__future__", "infra"}
    offences = {str(f.relative_to(ROOT)): sorted(imported_top_levels(f) - allowed) for f in files}
    assert {k: v for k, v in offences.items() if v} == {}
