"""The layout's rules: the layers point one way (the product: mpc's core, then dp; its CLI; the lab above them
all), no import cycles, the CLI imported only by itself and the lab, the installed packages never reach outside
themselves (no lab import, no path from ``__file__`` out of the package), the simulator knows no controller's
extras, no backend forced."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

from mpc.cli import COMMAND_MODULES

ROOT = Path(__file__).resolve().parents[1]
#: the installed packages (pyproject.toml's packages.find) and the lab, which runs from the checkout
INSTALLED = ("mpc", "dp")
PACKAGES = (*INSTALLED, "lab")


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


def test_no_import_cycles():
    graph = import_graph()
    for module in COMMAND_MODULES:  # main imports these by name
        graph["mpc.cli"].add(module)
    cycle = find_cycle(graph)
    assert cycle is None, " -> ".join(cycle or [])


#: the layers, lowest first: a module may import its own layer and the ones below it, never one above; the
#: product is mpc and dp, its command line mpc.cli, and the lab (the published results) builds on all three
LAYERS = ("mpc", "dp", "mpc.cli", "lab")


def layer_of(module: str) -> str:
    """The layer a module of the packages belongs to (the longest matching prefix of :data:`LAYERS`;
    ``python -m mpc``'s entry point is the CLI's)."""
    if module == "mpc.__main__":
        return "mpc.cli"
    return max((name for name in LAYERS if module == name or module.startswith(name + ".")), key=len)


def test_layers_point_one_way():
    """Package-level edges as well as module edges: nothing in mpc below mpc.cli imports dp (dp builds on mpc;
    mpc reaches dp only through the plugin registries, mpc.plugins), neither imports the CLI, and nothing of the
    product (mpc, dp, mpc.cli) imports the lab."""
    rank = {name: i for i, name in enumerate(LAYERS)}
    upward = sorted(
        f"{module} -> {target}"
        for module, targets in import_graph().items()
        for target in targets
        if rank[layer_of(target)] > rank[layer_of(module)]
    )
    assert upward == []
    graph = import_graph()
    assert {"dp"} <= {layer_of(t) for t in graph["mpc.cli.gpi"]}  # the check sees real edges
    assert {"mpc", "dp", "mpc.cli"} <= {layer_of(t) for m, ts in graph.items() if layer_of(m) == "lab" for t in ts}


def test_the_product_names_no_lab_module_even_as_text():
    """No lazy import of the lab by name from an installed module either."""
    named = {
        f"{module}: {text!r}"
        for module, path in _modules().items()
        if layer_of(module) != "lab"
        for text in _strings(path)
        if text == "lab" or text.startswith(("lab.", "lab:"))
    }
    assert named == set()


def _climbs(node: ast.AST, parents: dict[ast.AST, ast.AST]) -> int:
    """How many folders up from the file's own a path built from ``__file__`` (the Name ``node``) reaches:
    ``Path(__file__).parent`` is 1, ``.parents[N]`` is N + 1, ``os.path.dirname`` 1, each ``".."`` joined 1."""
    climbs, here = 0, node
    while here in parents:
        up = parents[here]
        if isinstance(up, ast.Attribute) and up.attr == "parent":
            climbs += 1
        elif isinstance(up, ast.Attribute) and up.attr == "parents" and isinstance(parents.get(up), ast.Subscript):
            index = parents[up].slice  # type: ignore[attr-defined]
            climbs += (index.value if isinstance(index, ast.Constant) and isinstance(index.value, int) else 99) + 1
            up = parents[up]
        elif isinstance(up, ast.Call) and any(
            isinstance(a, ast.Constant) and isinstance(a.value, str) and ".." in a.value.split("/") for a in up.args
        ):
            climbs += sum(a.value.split("/").count("..") for a in up.args if isinstance(a, ast.Constant))
        elif isinstance(up, ast.Call) and getattr(up.func, "attr", getattr(up.func, "id", "")) == "dirname":
            climbs += 1
        elif isinstance(up, ast.BinOp) and isinstance(up.right, ast.Constant) and isinstance(up.right.value, str):
            climbs += up.right.value.split("/").count("..")
        elif not isinstance(up, (ast.Call, ast.Attribute, ast.BinOp)):
            break
        here = up
    return climbs


def escapes(source: str, path_parts: int) -> list[int]:
    """The lines of ``source`` (a module ``path_parts`` deep in its package: ``mpc/cli/run.py`` is 3) whose path
    built from ``__file__`` reaches a folder outside the package."""
    tree = ast.parse(source)
    parents = {child: node for node in ast.walk(tree) for child in ast.iter_child_nodes(node)}
    return sorted(
        n.lineno
        for n in ast.walk(tree)
        if isinstance(n, ast.Name) and n.id == "__file__" and _climbs(n, parents) >= path_parts
    )


def test_the_escape_check_sees_the_ways_out():
    inside = "from pathlib import Path\nA = Path(__file__).resolve().parent / 'data'\nB = Path(__file__).parents[1]\n"
    assert escapes(inside, 3) == []  # mpc/sub/x.py: its folder, and mpc itself
    out = (
        "import os\nfrom pathlib import Path\n"
        "A = Path(__file__).resolve().parents[2] / 'scenarios'\n"
        "B = Path(__file__).parent.parent.parent\n"
        "C = os.path.join(os.path.dirname(__file__), '..', '..')\n"
        "D = Path(__file__).parent / '../..'\n"
    )
    assert escapes(out, 3) == [3, 4, 5, 6]


def test_no_installed_module_builds_a_path_out_of_its_package():
    """From a wheel, a path from ``__file__`` to the checkout (``scenarios/``, the git root) does not exist: package
    data is read with importlib.resources (mpc.scenarios)."""
    found = {}
    for module, path in _modules().items():
        if module.split(".")[0] in INSTALLED:
            parts = len(path.relative_to(ROOT).parts)
            if lines := escapes(path.read_text(), parts):
                found[module] = lines
    assert found == {}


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


def test_only_the_cli_and_the_lab_import_the_cli():
    cli_side = {m for m in _modules() if m == "mpc.cli" or m.startswith(("mpc.cli.", "lab"))} | set(COMMAND_MODULES)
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


#: the longest function and file the code may have (docs/design.md, "Layers and plugins")
MAX_FUNCTION_LINES, MAX_FILE_LINES = 100, 800


def long_functions(source: str) -> list[tuple[str, int]]:
    """The functions of ``source`` over :data:`MAX_FUNCTION_LINES` (docstring and decorators included) whose
    docstring does not say why (the words "over 100 lines" and a reason), as ``(name, lines)``."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            first = min([node.lineno, *(d.lineno for d in node.decorator_list)])
            length = (node.end_lineno or node.lineno) - first + 1
            if length > MAX_FUNCTION_LINES and "over 100 lines" not in (ast.get_docstring(node) or ""):
                out.append((node.name, length))
    return out


def test_the_size_check_sees_a_long_function():
    body = "".join(f"    x{i} = {i}\n" for i in range(100))
    assert long_functions(f"def f():\n{body}") == [("f", 101)]
    said = '    """Long, and it says why: over 100 lines because one table is built in one place."""\n'
    assert long_functions(f"def f():\n{said}{body}") == []
    assert long_functions(f"def f():\n{body[: -len('    x99 = 99') - 1]}") == []


def test_no_function_over_100_lines_and_no_file_over_800():
    """In mpc, dp and the lab: a function longer than 100 lines says why in its docstring; no file is longer than
    800 lines."""
    functions, files = {}, {}
    for module, path in _modules().items():
        source = path.read_text()
        if found := long_functions(source):
            functions[module] = found
        if (n := len(source.splitlines())) > MAX_FILE_LINES:
            files[module] = n
    assert functions == {} and files == {}
