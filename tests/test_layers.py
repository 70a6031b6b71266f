"""The Python layers, bottom to top: ``envs`` (robot, terrain, simulation, environment; with
``envs.files`` at its very bottom) → ``policies`` (the policy format and its loader) →
``training`` (training, evaluation, benchmark) → ``app`` (CLI, scenarios, reports, demo). No
module imports a higher layer, and no import circle joins any two modules, imports inside
functions included."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
LAYERS = ("envs", "policies", "training", "app")


def _modules(root: Path) -> dict[str, Path]:
    mods = {}
    for top in LAYERS:
        for path in (root / top).rglob("*.py"):
            parts = path.relative_to(root).with_suffix("").parts
            mods[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return mods


def _graph(root: Path = ROOT) -> dict[str, set[str]]:
    mods = _modules(root)
    graph = {}
    for name, path in mods.items():
        deps = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                for alias in node.names:
                    full = f"{node.module}.{alias.name}"
                    deps.add(full if full in mods else node.module)
            elif isinstance(node, ast.Import):
                deps.update(alias.name for alias in node.names)
        graph[name] = {d for d in deps if d in mods and d != name}
    return graph


def _rank(module: str) -> int:
    return LAYERS.index(module.split(".")[0])


def test_no_module_imports_a_higher_layer() -> None:
    up = [f"{m} imports {d}" for m, deps in _graph().items() for d in deps if _rank(d) > _rank(m)]
    assert not up, "\n".join(sorted(up))


def test_the_bottom_modules_import_nothing_of_the_project() -> None:
    graph = _graph()
    assert graph["envs.files"] == set()
    assert graph["envs.provenance"] <= {"envs.files", "envs"}


def test_no_import_circle() -> None:
    graph = _graph()
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    circles = []

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                circles.append(sorted(component))

    for v in graph:
        if v not in index:
            visit(v)
    assert not circles, circles


def test_the_checker_sees_an_import_inside_a_function(tmp_path: Path) -> None:
    for top in ("envs", "training"):
        (tmp_path / top).mkdir()
        (tmp_path / top / "__init__.py").write_text("")
    (tmp_path / "training" / "evaluate.py").write_text("from envs import sim\n")
    (tmp_path / "envs" / "sim.py").write_text("def f():\n    from training.evaluate import g\n")
    assert _graph(tmp_path)["envs.sim"] == {"training.evaluate"}
