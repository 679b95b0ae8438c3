"""The benchmark and example scripts are not run by the suite (benchmarks take minutes): check that every
gimbalctl name they import, and every ``so3.<name>`` they use, exists — so a rename cannot rot them."""
from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

from conftest import REPO

SCRIPTS = sorted([*(REPO / "benchmarks").glob("*.py"), *(REPO / "examples").glob("*.py")])


@pytest.mark.parametrize("path", SCRIPTS, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_gimbalctl_names_resolve(path: Path) -> None:
    tree = ast.parse(path.read_text(), str(path))
    modules: dict[str, object] = {}          # local name → module object, for attribute checks
    missing = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] in ("gimbalctl",
                                                                                              "gimbalctl_sim"):
            mod = importlib.import_module(node.module)
            for a in node.names:
                if not hasattr(mod, a.name):
                    try:
                        modules[a.asname or a.name] = importlib.import_module(f"{node.module}.{a.name}")
                    except ImportError:
                        missing.append(f"{path.name}:{node.lineno}: {node.module}.{a.name}")
                else:
                    obj = getattr(mod, a.name)
                    if type(obj).__name__ == "module":
                        modules[a.asname or a.name] = obj
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] in ("gimbalctl", "gimbalctl_sim"):
                    importlib.import_module(a.name)
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in modules:
            if not hasattr(modules[node.value.id], node.attr):
                missing.append(f"{path.name}:{node.lineno}: {node.value.id}.{node.attr}")
    assert not missing, "names that no longer exist: " + ", ".join(missing)
