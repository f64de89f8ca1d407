#!/usr/bin/env python3
"""The package's import graph, read from the source (every import statement, at the top of a
module or inside a function): fails when the modules import each other in a circle, or when a
core module (anything outside quad_rl/ros, except the quad-rl command line on top) imports ROS
or the ROS side. docs/design.md §1 states the rule.

    python tools/check_imports.py          # exit 1 and one line per problem, else a summary
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = 'quad_rl'
ROS_SIDE = 'quad_rl.ros'
# On top of both layers: wire the core to the ROS side (docs/design.md §1).
ENTRY_POINTS = ('quad_rl.cli', 'quad_rl.registration')
# Top-level distributions that are ROS: rclpy, the message and service packages, ament_index.
ROS_ROOTS = ('rclpy', 'rcl_interfaces', 'builtin_interfaces', 'rosgraph_msgs', 'std_msgs',
             'sensor_msgs', 'nav_msgs', 'geometry_msgs', 'visualization_msgs', 'tf2_msgs',
             'ament_index_python', 'launch', 'launch_ros')


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix('').parts)
    if parts[-1] == '__init__':
        parts.pop()
    return '.'.join(parts)


def package_modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted((ROOT / PACKAGE).rglob('*.py'))}


def imports_of(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """Every module ``name`` imports (absolute names), wherever the import statement is."""
    found = set()
    is_package = path.name == '__init__.py'
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ''
            if node.level:
                parent = name.split('.')[:len(name.split('.')) - node.level + is_package]
                base = '.'.join(parent + ([base] if base else []))
            found.add(base)
            # ``from quad_rl.x import y`` imports the module quad_rl.x.y when y is one.
            found.update(f'{base}.{alias.name}' for alias in node.names
                         if f'{base}.{alias.name}' in modules)
    return found


def graph() -> dict[str, set[str]]:
    modules = package_modules()
    return {name: imports_of(name, path, modules) for name, path in modules.items()}


def in_package(name: str, modules) -> str | None:
    """The package module that an imported name stands for (itself or its nearest parent)."""
    while name and name not in modules:
        name = name.rpartition('.')[0]
    return name or None


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module, or a self-import
    (Tarjan's algorithm)."""
    inner = {m: {in_package(t, edges) for t in targets} - {None, m}
             for m, targets in edges.items()}
    # A package imports its own __init__ chain implicitly; that is no circle.
    for m in inner:
        inner[m] = {t for t in inner[m] if not m.startswith(t + '.')}
    index, low, stack, on_stack, out = {}, {}, [], set(), []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(inner[v]):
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
                out.append(sorted(component))

    sys.setrecursionlimit(10_000)
    for v in sorted(inner):
        if v not in index:
            visit(v)
    return out


def core_modules(edges) -> list[str]:
    """The modules that must stay ROS-free."""
    return [m for m in edges if not (m == ROS_SIDE or m.startswith(ROS_SIDE + '.'))
            and m not in ENTRY_POINTS]


def ros_imports(edges) -> dict[str, list[str]]:
    """Core module -> the ROS modules (or ROS-side package modules) it imports."""
    bad = {}
    for m in core_modules(edges):
        hits = sorted(t for t in edges[m]
                      if t.split('.')[0] in ROS_ROOTS or t == ROS_SIDE
                      or t.startswith(ROS_SIDE + '.'))
        if hits:
            bad[m] = hits
    return bad


def main() -> int:
    edges = graph()
    problems = [f'import circle: {" -> ".join(c)}' for c in cycles(edges)]
    problems += [f'{m} is a core module but imports {", ".join(hits)}'
                 for m, hits in ros_imports(edges).items()]
    for line in problems:
        print(line)
    if not problems:
        print(f'{len(edges)} modules, {sum(map(len, edges.values()))} imports: no circle; '
              f'{len(core_modules(edges))} core modules import no ROS')
    return 1 if problems else 0


if __name__ == '__main__':
    sys.exit(main())
