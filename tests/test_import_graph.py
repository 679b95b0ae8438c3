"""The import graph of gimbalctl has no cycle (read from the AST of every module, imports inside
functions included), so every module can be imported on its own and read bottom-up."""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PKG = "gimbalctl"


def _modules() -> dict[str, tuple[Path, bool]]:
    mods = {}
    for p in sorted((ROOT / PKG).rglob("*.py")):
        parts = list(p.relative_to(ROOT).with_suffix("").parts)
        is_pkg = parts[-1] == "__init__"
        mods[".".join(parts[:-1] if is_pkg else parts)] = (p, is_pkg)
    return mods


def _graph() -> dict[str, set[str]]:
    mods = _modules()
    graph: dict[str, set[str]] = {}
    for m, (path, is_pkg) in mods.items():
        here = m.split(".") if is_pkg else m.split(".")[:-1]
        deps: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:   # relative: from the package, up level − 1
                    base = ".".join(here[:len(here) - node.level + 1] + ([node.module] if node.module else []))
                else:
                    base = node.module or ""
                targets = [base] + [f"{base}.{a.name}" for a in node.names]   # a name may be a module
            else:
                continue
            for t in targets:
                parts = t.split(".")
                for k in range(1, len(parts) + 1):   # importing a.b.c runs a and a.b too
                    d = ".".join(parts[:k])
                    if d in mods and d != m and not m.startswith(d + "."):
                        deps.add(d)
        graph[m] = deps
    return graph


def test_no_import_cycle():
    graph = _graph()
    assert "gimbalctl.so3._kernels" in graph and "gimbalctl.kinematics.decompose" in graph
    state: dict[str, int] = {}          # 1: on the current path, 2: done
    path: list[str] = []

    def visit(v: str) -> None:
        state[v] = 1
        path.append(v)
        for w in sorted(graph[v]):
            if state.get(w) == 1:
                cycle = path[path.index(w):] + [w]
                raise AssertionError("import cycle: " + " → ".join(cycle))
            if w not in state:
                visit(w)
        path.pop()
        state[v] = 2

    for v in sorted(graph):
        if v not in state:
            visit(v)


def test_the_kernels_import_nothing_of_gimbalctl():
    """The formulas sit at the bottom: everything may use them, they use only numpy and math."""
    assert _graph()["gimbalctl.so3._kernels"] == set()
