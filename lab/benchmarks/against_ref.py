"""Step time of scenarios without moving agents, this checkout against another git revision, side by side in one
process (and whether the runs are the same to the bit).

The other revision's ``mpc`` and ``dp`` are unpacked (``git archive``) into a temporary folder and imported beside
this checkout's: each side's modules are swapped into ``sys.modules`` while it builds and runs, so one process
alternates the two run by run (seed by seed, solver by solver) on the same machine load.  Per solver: the median and
p99 step (ms) of each side over every timed run, their ratio, and whether the closed-loop states agree bit for bit.
Each side's controller runs once untimed first (imports, numba kernels, GPI policies)::

    python -m lab.benchmarks.against_ref --ref main
    python -m lab.benchmarks.against_ref --ref main --solvers osqp,osqp-gpi,ipopt --seeds 0,1,2 --scenario crowd-free
"""

from __future__ import annotations

import contextlib
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from ..results.core import table
from .common import add_steps, parser

PACKAGES = ("mpc", "dp")
SCENARIOS = ("default", "crowd-free")


def _ours(name: str) -> bool:
    return any(name == p or name.startswith(p + ".") for p in PACKAGES)


def _take() -> dict[str, ModuleType]:
    """Remove this side's modules from ``sys.modules`` and return them."""
    return {k: sys.modules.pop(k) for k in [k for k in sys.modules if _ours(k)]}


@contextlib.contextmanager
def side(modules: dict[str, ModuleType], path: str | None) -> Iterator[None]:
    """Within the block, ``modules`` (and ``path`` first on ``sys.path``, for what they import late) are the
    packages; afterwards what was there before is back."""
    before = _take()
    sys.modules.update(modules)
    if path:
        sys.path.insert(0, path)
    try:
        yield
    finally:
        if path:
            sys.path.remove(path)
        modules.update(_take())  # what the block imported late belongs to this side
        sys.modules.update(before)


def unpack(ref: str, into: Path) -> None:
    """``git archive ref mpc dp`` unpacked into ``into``."""
    archive = subprocess.run(["git", "archive", ref, *PACKAGES], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)


def scenario(name: str) -> Any:
    """The scenario of a side (built from that side's modules)."""
    from mpc.scenario import Scenario
    from mpc.suite.families import generate

    if name == "default":
        return Scenario.default()
    return generate("crowd", 0).replace(crowd=None)  # the crowd family's layout alone


def build(solver: str, name: str, steps: int | None) -> tuple[Any, Any]:
    from mpc.experiments import solver_spec, variant_options
    from mpc.registry import make_controller

    sc = scenario(name)
    sc = sc.replace(steps=steps) if steps else sc
    spec = solver_spec(solver)
    return sc, make_controller(spec.solver, sc, **dict(variant_options(spec)))


def run(sc: Any, controller: Any, seed: int) -> tuple[np.ndarray, np.ndarray]:
    from mpc.simulate import simulate

    r = simulate(sc, controller, seed=seed)
    return np.asarray(r.step_ms, dtype=float), np.asarray(r.states, dtype=float)


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__)
    ap.add_argument("--ref", default="main", help="the git revision to compare with")
    ap.add_argument("--solvers", default="osqp,osqp-gpi,ipopt", help="comma-separated")
    ap.add_argument("--seeds", default="0,1,2", help="comma-separated")
    ap.add_argument("--scenario", choices=SCENARIOS, default="default")
    add_steps(ap)
    args = ap.parse_args(argv)
    solvers, seeds = args.solvers.split(","), [int(s) for s in args.seeds.split(",")]
    here = {k: v for k, v in sys.modules.items() if _ours(k)}
    with tempfile.TemporaryDirectory() as tmp:
        unpack(args.ref, Path(tmp))
        theirs: dict[str, ModuleType] = {}
        sides = {args.ref: (theirs, tmp), "this checkout": (here, None)}
        rows = []
        for solver in solvers:
            built: dict[str, tuple[Any, Any]] = {}
            times: dict[str, list[np.ndarray]] = {k: [] for k in sides}
            same = True
            for label, (mods, path) in sides.items():
                with side(mods, path):
                    built[label] = build(solver, args.scenario, args.steps)
                    run(*built[label], seeds[0])  # warm: imports, kernels, policies
                    where = str(Path(sys.modules["mpc"].__file__ or "").resolve())
                    if (path is not None) != where.startswith(str(Path(tmp).resolve())):
                        raise RuntimeError(f"{label}: mpc imported from {where}")
            for seed in seeds:
                states = []
                for label, (mods, path) in sides.items():
                    with side(mods, path):
                        t, x = run(*built[label], seed)
                    times[label].append(t)
                    states.append(x)
                same = same and states[0].shape == states[1].shape and bool(np.array_equal(states[0], states[1]))
            med = {k: float(np.median(np.concatenate(v))) for k, v in times.items()}
            p99 = {k: float(np.percentile(np.concatenate(v), 99)) for k, v in times.items()}
            a, b = sides
            rows.append([solver, f"{med[a]:.3f} / {p99[a]:.3f}", f"{med[b]:.3f} / {p99[b]:.3f}",
                         f"{med[b] / med[a]:.3f}", "yes" if same else "NO"])  # fmt: skip
    head = ["solver", f"{args.ref}: median / p99 [ms]", "this checkout: median / p99 [ms]", "median ratio",
            "same states"]  # fmt: skip
    print(f"scenario {args.scenario}, seeds {','.join(map(str, seeds))}")
    print(table(head, rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
