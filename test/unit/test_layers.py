"""The import layers: imports only go downward, rclpy only in the ROS layer, a pure core.

Layers, lowest first (docs/LAYOUT.md, "Layers"):

0. ``sutton_rl.contract``, ``sutton_rl.core.*`` (and the package ``__init__`` with its
   compile-cache set-up): numpy, numba and the standard library only;
1. ``sutton_rl_env.*``, the plants: the same, plus layer 0;
2. the runner, the learner's logic, experiments, sweeps, results, MCAP, and the
   Gymnasium layer (``sutton_rl_env.gym``: the plants as ``gymnasium.Env``, the only
   ``sutton_rl_env`` module that imports gymnasium);
3. ``sutton_rl.ros.*``: the only modules that import rclpy or ROS message packages;
4. ``sutton_rl.apps.*``: the programs.

Every ``import`` statement counts, including those inside functions (a lazy import that
goes upward is still a dependency upward).
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("sutton_rl", "sutton_rl_env")

#: Third-party imports allowed in layers 0 and 1.
PURE_THIRD_PARTY = {"numpy", "numba"}
#: Imports that only the ROS layer may make.
ROS_MODULES = {"rclpy", "rcl_interfaces", "std_msgs", "std_srvs", "builtin_interfaces", "launch", "launch_ros",
               "ament_index_python", "rosidl_runtime_py"}
#: Never below the Gymnasium layer (issue: plants and core import no gymnasium).
GYM_MODULES = {"gymnasium", "gym"}
#: The Gymnasium layer's modules inside the plants' package: layer 2, above the plants.
GYM_LAYER = ("sutton_rl_env.gym",)
#: The Foxglove SDK (the ``watch`` extra): only ``sutton-rl watch``'s node imports it.
FOXGLOVE_MODULES = {"foxglove"}
FOXGLOVE_LAYER = ("sutton_rl.ros.watch",)


def layer(module: str) -> int:
    """The layer of a project module (see the module docstring)."""
    if module in ("sutton_rl", "sutton_rl.contract", "sutton_rl.compile_cache") or module.startswith("sutton_rl.core"):
        return 0
    if module in GYM_LAYER or module.startswith(tuple(m + "." for m in GYM_LAYER)):
        return 2
    if module == "sutton_rl_env" or module.startswith("sutton_rl_env."):
        return 1
    if module.startswith("sutton_rl.ros"):
        return 3
    if module.startswith("sutton_rl.apps"):
        return 4
    return 2


def modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            rel = path.relative_to(ROOT).with_suffix("")
            parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
            out[".".join(parts)] = path
    return out


def imports(path: Path, module: str) -> list[tuple[str, int]]:
    """``(imported module, line)`` of every import in the file, relative ones resolved."""
    tree = ast.parse(path.read_text(), str(path))
    pkg = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            out.append((name, node.lineno))
            # ``from sutton_rl.ros import learner`` imports the submodule
            for a in node.names:
                sub = f"{name}.{a.name}"
                if sub in MODULES:
                    out.append((sub, node.lineno))
    return out


MODULES = modules()


def _project(name: str) -> str | None:
    """The project module ``name`` refers to (its longest known prefix), or None."""
    parts = name.split(".")
    for i in range(len(parts), 0, -1):
        cand = ".".join(parts[:i])
        if cand in MODULES:
            return cand
    return None


def test_the_layout_has_the_layers():
    layers = {layer(m) for m in MODULES}
    assert layers == {0, 1, 2, 3, 4}, layers


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_only_go_downward(module):
    path = MODULES[module]
    mine = layer(module)
    bad = []
    for name, line in imports(path, module):
        target = _project(name)
        if target is not None and layer(target) > mine:
            bad.append(f"{path.relative_to(ROOT)}:{line} imports {target} (layer {layer(target)} > {mine})")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("module", sorted(MODULES))
def test_only_the_ros_layer_imports_ros(module):
    if module.startswith("sutton_rl.ros"):
        return
    path = MODULES[module]
    bad = [f"{path.relative_to(ROOT)}:{line} imports {name}" for name, line in imports(path, module)
           if name.split(".")[0] in ROS_MODULES]
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("module", sorted(m for m in MODULES if layer(m) <= 1))
def test_core_and_plants_import_only_numpy_numba_and_the_standard_library(module):
    path = MODULES[module]
    bad = []
    for name, line in imports(path, module):
        top = name.split(".")[0]
        if top in PACKAGES or top in sys.stdlib_module_names or top == "__future__":
            continue
        if top not in PURE_THIRD_PARTY:
            bad.append(f"{path.relative_to(ROOT)}:{line} imports {name}")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("module", sorted(m for m in MODULES if layer(m) <= 1))
def test_core_and_plants_import_no_gymnasium(module):
    path = MODULES[module]
    assert not [n for n, _ in imports(path, module) if n.split(".")[0] in GYM_MODULES]


def test_no_import_cycles_at_module_level():
    """Module-level imports between project modules form no cycle (lazy imports may break ties)."""
    graph: dict[str, set[str]] = {}
    for module, path in MODULES.items():
        tree = ast.parse(path.read_text())
        deps = set()
        for node in tree.body:
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
                if isinstance(node, ast.ImportFrom):
                    names += [f"{node.module}.{a.name}" for a in node.names]
                for n in names:
                    t = _project(n)
                    # a package's __init__ is imported on the way to its submodules: not an edge
                    if t is not None and t != module and not module.startswith(t + "."):
                        deps.add(t)
        graph[module] = deps
    seen: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> None:
        seen[m] = 1
        stack.append(m)
        for d in sorted(graph.get(m, ())):
            if seen.get(d) == 1:
                cycle = stack[stack.index(d):] + [d]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if d not in seen:
                visit(d)
        stack.pop()
        seen[m] = 2

    for m in sorted(graph):
        if m not in seen:
            visit(m)


def test_the_checker_sees_an_upward_import(tmp_path):
    """The checker itself: a core module importing the ROS layer is caught."""
    bad = tmp_path / "bad.py"
    bad.write_text("from sutton_rl.ros.qos import STEP_QOS\n\ndef f():\n    import rclpy\n")
    found = imports(bad, "sutton_rl.core.bad")
    assert any(layer(_project(n) or "") == 3 for n, _ in found if _project(n))
    assert any(n == "rclpy" for n, _ in found)


def test_the_gymnasium_layer_is_above_the_plants_and_holds_the_gymnasium_imports():
    """sutton_rl_env.gym imports gymnasium and sits in layer 2; no plant or core module imports it."""
    assert layer("sutton_rl_env.gym") == 2 and layer("sutton_rl_env.registry") == 1
    gym = MODULES["sutton_rl_env.gym"]
    assert any(n.split(".")[0] == "gymnasium" for n, _ in imports(gym, "sutton_rl_env.gym"))
    below = [m for m in MODULES if layer(m) <= 1]
    assert "sutton_rl_env.mountain_car" in below and "sutton_rl.core.kernel" in below
    for module in below:
        assert "sutton_rl_env.gym" not in {_project(n) for n, _ in imports(MODULES[module], module)}, module


#: A module holds one idea: at most this many lines (the developers' brief).
MAX_MODULE_LINES = 700


@pytest.mark.parametrize("module", sorted(modules()))
def test_a_module_is_at_most_700_lines(module: str) -> None:
    path = modules()[module]
    n = len(path.read_text(encoding="utf-8").splitlines())
    assert n <= MAX_MODULE_LINES, f"{path.relative_to(ROOT)}: {n} lines (at most {MAX_MODULE_LINES}): split it at a seam"


@pytest.mark.parametrize("module", sorted(MODULES))
def test_only_the_watch_node_imports_foxglove(module):
    """The Foxglove SDK is an extra: the core, the plants and every other node work without it."""
    if module in FOXGLOVE_LAYER:
        return
    path = MODULES[module]
    bad = [f"{path.relative_to(ROOT)}:{line} imports {name}" for name, line in imports(path, module)
           if name.split(".")[0] in FOXGLOVE_MODULES]
    assert not bad, "\n".join(bad)


def test_the_watch_node_holds_the_foxglove_import():
    """The rule above is not vacuous: sutton_rl.ros.watch does import foxglove."""
    (watch,) = FOXGLOVE_LAYER
    assert any(n.split(".")[0] == "foxglove" for n, _ in imports(MODULES[watch], watch))
