"""The layout's rules: the layers point one way (mpc's core, then dp, then the CLI), no import cycles in mpc and
dp, the CLI imported only by itself, the simulator knows no controller's extras, no backend forced."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

from mpc.cli import COMMAND_MODULES

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("mpc", "dp")


def _modules() -> dict[str, Path]:
    """Every module of the packages by dotted name (a package by its own name, for its ``__init__.py``)."""
    found = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            found[".".join(parts)] = path
    return found


def import_graph() -> dict[str, set[str]]:
    """Module -> the modules of the packages it imports, anywhere in its body (lazy imports count).

    ``from X import a`` is an edge to ``X.a`` when that is a module, else to ``X``; relative
    imports are resolved against the importing module's package.
    """
    modules = _modules()
    graph: dict[str, set[str]] = {name: set() for name in modules}
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    parts = package.split(".")
                    base = ".".join(parts[: len(parts) - node.level + 1])
                    source = f"{base}.{node.module}" if node.module else base
                else:
                    source = node.module or ""
                targets = [f"{source}.{a.name}" if f"{source}.{a.name}" in modules else source for a in node.names]
            graph[name].update(t for t in targets if t in modules)
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle ``[a, b, ..., a]`` of the directed graph, or None (depth-first search)."""
    state: dict[str, int] = {}  # 1: on the current path, 2: finished
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return [*path[path.index(nxt) :], nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        state[node] = 2
        path.pop()
        return None

    for start in sorted(graph):
        if start not in state and (cycle := visit(start)):
            return cycle
    return None


def test_the_graph_sees_absolute_relative_and_lazy_imports():
    graph = import_graph()
    assert "mpc.experiments" in graph["mpc.cli.experiments"]  # from ..experiments import ...
    assert "mpc.experiments.report" in graph["mpc.experiments.compare"]  # from . import report
    assert "mpc.oracle" in graph["mpc.experiments.compare"]  # inside a function
    assert "mpc.errors" in graph["dp.grid"]  # from mpc.errors import GridError
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set(), "c": {"a", "b"}}) is None


def test_no_import_cycles_in_mpc_and_dp():
    graph = import_graph()
    for module in COMMAND_MODULES:  # main imports these by name
        graph["mpc.cli"].add(module)
    cycle = find_cycle(graph)
    assert cycle is None, " -> ".join(cycle or [])


#: the layers, lowest first: a module may import its own layer and the ones below it, never one above
LAYERS = ("mpc", "dp", "mpc.cli")


def layer_of(module: str) -> str:
    """The layer a module of the packages belongs to (the longest matching prefix of :data:`LAYERS`;
    ``python -m mpc``'s entry point is the CLI's)."""
    if module == "mpc.__main__":
        return "mpc.cli"
    return max((name for name in LAYERS if module == name or module.startswith(name + ".")), key=len)


def test_layers_point_one_way():
    """Package-level edges as well as module edges: nothing in mpc below mpc.cli imports dp (dp builds on mpc;
    mpc reaches dp only through the plugin registries, mpc.plugins), and neither imports the CLI."""
    rank = {name: i for i, name in enumerate(LAYERS)}
    upward = sorted(
        f"{module} -> {target}"
        for module, targets in import_graph().items()
        for target in targets
        if rank[layer_of(target)] > rank[layer_of(module)]
    )
    assert upward == []
    assert {"dp"} <= {layer_of(t) for t in import_graph()["mpc.cli.gpi"]}  # the check sees a real edge


def _strings(path: Path) -> set[str]:
    return {
        n.value
        for n in ast.walk(ast.parse(path.read_text()))
        if isinstance(n, ast.Constant) and isinstance(n.value, str)
    }


def test_the_core_names_no_dp_module_even_as_text():
    """No lazy import by name either (a registry target "dp.controller:Class", importlib.import_module("dp"))."""
    named = {
        f"{module}: {text!r}"
        for module, path in _modules().items()
        if layer_of(module) == "mpc"
        for text in _strings(path)
        if text == "dp" or text.startswith(("dp.", "dp:"))
    }
    assert named == set()


def test_the_simulator_knows_no_controllers_extras():
    from mpc import registry

    keys = set()
    for entry in registry.entries():
        if entry.available:
            keys |= set(entry.controller_class().recorded_extras)
    assert {"off_grid", "margin_1", "candidate_class"} <= keys  # what GPI and the MPCs record
    assert keys & _strings(ROOT / "mpc" / "simulate.py") == set()


def test_only_the_cli_imports_the_cli():
    cli_side = {m for m in _modules() if m == "mpc.cli" or m.startswith("mpc.cli.")} | set(COMMAND_MODULES)
    cli_side.add("mpc.__main__")  # python -m mpc: the entry point, imported by nothing
    offenders = {
        module: sorted(t for t in targets if t == "mpc.cli" or t.startswith("mpc.cli."))
        for module, targets in import_graph().items()
        if module not in cli_side
    }
    assert {m: t for m, t in offenders.items() if t} == {}


def test_library_figures_leave_the_matplotlib_backend_alone(tmp_path):
    code = """
import matplotlib
before = matplotlib.get_backend()
import mpc.animate, mpc.experiments, mpc.plots
from mpc import Scenario, make_controller, simulate
sc = Scenario.default().replace(steps=4)
run = simulate(sc, make_controller("baseline", sc), record_plans=True)
mpc.plots.plot_trajectory(run, "run.png")
mpc.animate.still_frame(run, "still.png")
print(before, matplotlib.get_backend())
"""
    env = {
        **os.environ,
        "MPLBACKEND": "svg",
        "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
    }
    proc = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.split() == ["svg", "svg"]
    assert (tmp_path / "run.png").stat().st_size > 0 and (tmp_path / "still.png").stat().st_size > 0
