"""The package layout: imports point down the layers, and no modules import each other in a
circle (docs/extending.md, "Where things are")."""

from __future__ import annotations

import ast
from pathlib import Path

import uavnav

SRC = Path(uavnav.__file__).parent

#: the layers, top first: a module may import its own package and the layers below it
LAYERS = [
    ["cli"],
    ["experiments"],
    ["api"],
    ["baselines"],
    ["training"],
    ["agents"],
    ["config"],
    ["env", "files", "_version"],
]
RANK = {part: len(LAYERS) - i for i, layer in enumerate(LAYERS) for part in layer}


def module_name(path: Path) -> str:
    parts = ["uavnav", *path.relative_to(SRC).with_suffix("").parts]
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): p for p in SRC.rglob("*.py")}


def imported(name: str, path: Path) -> set[str]:
    """The uavnav modules that ``name`` imports anywhere in its file (in functions too)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            # ``from uavnav.env import oracle`` imports the module uavnav.env.oracle
            targets = [f"{base}.{a.name}" for a in node.names]
        else:
            continue
        for target in targets:
            while target and target not in MODULES:  # a name defined in a module: that module
                target = target.rpartition(".")[0]
            if target.startswith("uavnav") and target != name:
                found.add(target)
    return found


GRAPH = {name: imported(name, path) for name, path in MODULES.items()}


def part(name: str) -> str | None:
    """The layer part of a module: ``uavnav.api.runs`` -> ``api``; None for uavnav itself."""
    parts = name.split(".")
    return parts[1] if len(parts) > 1 and parts[1] != "__main__" else None


def rank(name: str) -> int:
    """The module's layer, counted from the bottom; uavnav itself (the face that ``import
    uavnav`` reads) and a module with no layer stand above every layer."""
    return RANK.get(part(name), len(LAYERS) + 1)


def test_every_part_of_the_package_has_a_layer():
    parts = {part(n) for n in MODULES} - {None}
    assert parts <= set(RANK), f"packages or modules with no layer: {sorted(parts - set(RANK))}"


def test_imports_point_down_the_layers():
    upward = [
        f"{a} -> {b}"
        for a, targets in GRAPH.items()
        for b in targets
        if part(a) is not None and part(b) != part(a) and rank(b) >= rank(a)
    ]
    assert not upward, "imports that do not point down the layers:\n" + "\n".join(sorted(upward))


def test_no_modules_import_each_other_in_a_circle():
    circles, seen = [], set()
    for start in sorted(GRAPH):
        stack, path = [(start, iter(sorted(GRAPH[start])))], [start]
        while stack:
            node, children = stack[-1]
            child = next(children, None)
            if child is None:
                stack.pop()
                path.pop()
            elif child == start:
                circle = frozenset(path)
                if circle not in seen:
                    seen.add(circle)
                    circles.append(" -> ".join([*path, start]))
            elif child not in path and child > start:  # each circle once, from its least module
                stack.append((child, iter(sorted(GRAPH[child]))))
                path.append(child)
    assert not circles, "modules that import each other in a circle:\n" + "\n".join(circles)
