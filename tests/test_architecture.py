"""The floors of ARCHITECTURE.md, read from the code's own imports: the shared ground imports no
process package, no process package imports the command line, the companion's vehicle side
(autopilot_bridge) never imports the learner, and no module anywhere (tests and benchmarks
included) is part of an import circle."""

from __future__ import annotations

import ast
from pathlib import Path

from conftest import REPO

GROUND = {"auv_sil"}
PROCESSES = {"vehicle_sim", "autopilot_bridge", "learner", "ground_station"}
TOP = {"auv_sil_cli"}
PACKAGES = GROUND | PROCESSES | TOP
ALLOWED = {  # package -> the packages it may import (its own included)
    "auv_sil": {"auv_sil"},
    "vehicle_sim": {"vehicle_sim", "auv_sil"},
    "ground_station": {"ground_station", "auv_sil"},
    "autopilot_bridge": {"autopilot_bridge", "auv_sil"},
    "learner": {"learner", "autopilot_bridge", "auv_sil"},
    "auv_sil_cli": PACKAGES,
}
DOORWAY = "__main__"
"""A package's __main__.py (`python -m vehicle_sim` is `auv-sil sim`) opens onto the command
line; nothing imports it, so it stands outside the floors."""


def module_files() -> dict[str, Path]:
    files = {}
    for top in [*PACKAGES, "tests", "benchmarks", "docs"]:
        for path in (REPO / top).rglob("*.py"):
            parts = path.relative_to(REPO).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            files[name] = path
    return files


def imports_of(name: str, path: Path, known: set[str]) -> set[str]:
    """The known modules `path` imports (at any depth of the file: lazy imports count too)."""
    found = set()
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[:len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([node.module] if node.module else []))
            targets = [base] + [f"{base}.{a.name}" for a in node.names]
        else:
            continue
        for target in targets:
            while target and target not in known:
                target = target.rpartition(".")[0]
            if target and target != name:
                found.add(target)
    return found


def import_graph() -> dict[str, set[str]]:
    files = module_files()
    known = set(files)
    # tests import their helpers as top-level modules (conftest, fuzz_frames, ...)
    aliases = {n.split(".", 1)[1]: n for n in files if n.startswith("tests.")}
    graph = {}
    for name, path in files.items():
        deps = imports_of(name, path, known | set(aliases))
        graph[name] = {aliases.get(d, d) for d in deps} - {name}
    return graph


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on_stack, found, counter = {}, {}, [], set(), [], [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_no_module_is_part_of_an_import_circle():
    graph = import_graph()
    assert len(graph) > 100  # the whole code, tests and benchmarks read
    assert circles(graph) == []


def test_imports_run_down_the_floors_only():
    upward = []
    for name, deps in import_graph().items():
        package = name.split(".")[0]
        if package not in ALLOWED or name.endswith(DOORWAY):
            continue
        upward += [(name, d) for d in deps if d.split(".")[0] in PACKAGES and d.split(".")[0] not in ALLOWED[package]]
    assert upward == []


def test_the_ground_floor_is_what_architecture_md_says_it_is():
    text = (REPO / "ARCHITECTURE.md").read_text()
    for package in PACKAGES:
        assert f"{package}/" in text, package
