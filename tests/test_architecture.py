"""The shape of the code (docs/DESIGN.md, "Rooms, one direction"): plants → controllers → bench, no import cycles, controller
families that never import each other, a bench that sees only the controllers' registry and
public base class."""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ROOMS = ("plants", "controllers", "bench")
FAMILIES = ("pid", "mpc", "ddpg")


def _module(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports() -> dict[str, set[str]]:
    """module -> the project modules it imports (at any depth of the file, lazy imports included)."""
    graph: dict[str, set[str]] = {}
    modules = {_module(p) for room in ROOMS for p in (ROOT / room).rglob("*.py")}
    for room in ROOMS:
        for path in (ROOT / room).rglob("*.py"):
            mod = _module(path)
            package = mod if path.name == "__init__.py" else mod.rsplit(".", 1)[0]
            out = set()
            tree = ast.parse(path.read_text(encoding="utf-8"))
            typing_only = {id(n) for stmt in ast.walk(tree) if isinstance(stmt, ast.If)
                           and "TYPE_CHECKING" in ast.unparse(stmt.test) for n in ast.walk(stmt)}
            for node in ast.walk(tree):
                if id(node) in typing_only:   # imports for type hints only do not run
                    continue
                if isinstance(node, ast.Import):
                    out |= {a.name for a in node.names}
                elif isinstance(node, ast.ImportFrom):
                    base = node.module or ""
                    if node.level:
                        anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                        base = ".".join(anchor + ([base] if base else []))
                    # ``from pkg import sub`` imports the submodule; ``from mod import name`` the module
                    out |= {f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names}
            graph[mod] = {m for m in out if m.split(".")[0] in ROOMS}
    return graph


def _resolve(name: str, graph: dict[str, set[str]]) -> str | None:
    while name and name not in graph:
        name = name.rpartition(".")[0]
    return name or None


def test_rooms_point_one_way():
    for mod, deps in _imports().items():
        room = mod.split(".")[0]
        for dep in deps:
            assert ROOMS.index(dep.split(".")[0]) <= ROOMS.index(room), f"{mod} imports {dep}"


def test_no_controller_family_imports_another():
    for mod, deps in _imports().items():
        parts = mod.split(".")
        if parts[0] == "controllers" and len(parts) > 1 and parts[1] in FAMILIES:
            for dep in deps:
                d = dep.split(".")
                assert not (d[0] == "controllers" and len(d) > 1 and d[1] in FAMILIES and d[1] != parts[1]), \
                    f"{mod} imports {dep}"


def test_bench_sees_only_the_registry_and_the_base_class():
    allowed = {"controllers", "controllers.make_controller", "controllers.registry", "controllers.base"}
    for mod, deps in _imports().items():
        if mod.startswith("bench"):
            for dep in deps:
                if dep.startswith("controllers"):
                    assert dep in allowed or dep.rsplit(".", 1)[0] in {"controllers.registry", "controllers.base"}, \
                        f"{mod} imports {dep}"


def test_no_import_cycles():
    graph = _imports()
    edges = {m: {r for d in deps if (r := _resolve(d, graph)) and r != m} for m, deps in graph.items()}
    state: dict[str, int] = {}

    def visit(m: str, stack: list[str]) -> None:
        state[m] = 1
        for n in edges[m]:
            if state.get(n) == 1:
                raise AssertionError("import cycle: " + " -> ".join(stack[stack.index(n):] + [n]))
            if state.get(n) is None:
                visit(n, stack + [n])
        state[m] = 2

    for m in edges:
        if m not in state:
            visit(m, [m])
