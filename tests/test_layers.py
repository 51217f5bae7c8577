"""The package's layers import downwards only, and use no private rclpy API.

The layers, lowest first: the leaf modules (version, resources, exit codes, argument
parsing, names, presets); the MCAP module ``bag`` and the physics core ``model`` (neither imports
the other, nor ROS); ``imaging`` (MR images and the tracker's core, no ROS); ``control``
and ``bridges`` (OpenIGTLink and Foxglove without ROS); ``nodes``; the commands
(``commands``, ``sessions``, the demos, ``bringup``); the ``magcath`` entry point ``cli``.
Every import is counted, also
one inside a function.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "magcath_ros"

#: Rank of each top-level module or subpackage of magcath_ros; a module imports only
#: from its own rank or lower ones (and a subpackage of rank 1 only from itself and rank 0).
RANKS = {
    "version": 0,
    "resources": 0,
    "exit_codes": 0,
    "arguments": 0,
    "names": 0,
    "presets": 0,
    "bag": 1,
    "model": 1,
    "imaging": 2,
    "control": 3,
    "bridges": 3,
    "nodes": 4,
    "commands": 5,
    "sessions": 5,
    "demo": 5,
    "closed_loop_demo": 5,
    "bringup": 5,
    "cli": 6,
}

#: Modules that must not import ROS at all (the core is usable offline and from a notebook).
NO_ROS = ("model", "imaging", "control", "bridges")


def _modules() -> list[Path]:
    return sorted(p for p in PACKAGE.rglob("*.py") if p.name != "__init__.py" or p.parent != PACKAGE)


def _top(path: Path) -> str:
    return path.relative_to(PACKAGE).parts[0].removesuffix(".py")


def _imports(path: Path) -> list[str]:
    names = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.append(node.module)
            if node.module == "magcath_ros":
                names.extend(f"magcath_ros.{alias.name}" for alias in node.names)
        elif isinstance(node, ast.Import):
            names.extend(alias.name for alias in node.names)
    return names


def test_every_module_has_a_layer() -> None:
    assert {_top(p) for p in _modules()} <= set(RANKS), "add the new module to RANKS"


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(PACKAGE.parent)))
def test_imports_go_downwards(path: Path) -> None:
    own = _top(path)
    upward = []
    for name in _imports(path):
        parts = name.split(".")
        if parts[0] != "magcath_ros" or len(parts) < 2:
            continue
        other = parts[1]
        if RANKS[other] > RANKS[own] or (RANKS[other] == RANKS[own] and other != own and RANKS[own] == 1):
            upward.append(name)
    assert not upward, f"{path.name} ({own}, layer {RANKS[own]}) imports upwards: {upward}"


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(PACKAGE.parent)))
def test_no_ros_in_the_core_and_no_private_rclpy(path: Path) -> None:
    names = _imports(path)
    if _top(path) in NO_ROS:
        ros = [n for n in names if n.split(".")[0] in {"rclpy", "rosidl_runtime_py"} or n.endswith("_msgs")]
        assert not ros, f"{path.name} is in the ROS-free core but imports {ros}"
    private = [n for n in names if n.startswith("rclpy.") and any(p.startswith("_") for p in n.split("."))]
    assert not private, f"{path.name} imports private rclpy modules {private}"
    assert "take_message" not in path.read_text(), f"{path.name} takes messages through rclpy's private handle API"


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def test_no_import_cycles() -> None:
    """No two modules import each other, directly or round a longer circle."""
    paths = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    graph: dict[str, set[str]] = {name: set() for name in paths}
    for name, path in paths.items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                graph[name] |= {a.name for a in node.names if a.name in paths}
            elif isinstance(node, ast.ImportFrom) and node.module in paths and node.level == 0:
                for alias in node.names:
                    # `from magcath_ros.nodes import conversions` names the module, not the package.
                    sub = f"{node.module}.{alias.name}"
                    graph[name].add(sub if sub in paths else node.module)
        graph[name].discard(name)
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(name: str) -> None:
        state[name] = 1
        stack.append(name)
        for other in sorted(graph[name]):
            if state.get(other) == 1:
                cycle = [*stack[stack.index(other) :], other]
                pytest.fail("import cycle: " + " -> ".join(cycle))
            if other not in state:
                visit(other)
        stack.pop()
        state[name] = 2

    for name in sorted(graph):
        if name not in state:
            visit(name)
