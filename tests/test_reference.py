"""Behaviour kept: every solver's ``summary.json`` on the default scenario, seeds 10 and 11, as recorded with the
early settings (tests/data/reference_summaries.json), figure for figure, timings aside.

The figures were recorded with one controller per solver running seed 10, then seed 11, and these runs do the
same (``ConvexMPC.reset`` sets its solvers up afresh, so a reused controller repeats a fresh one's run).  Three
defaults changed after the recording, and each is pinned back here so that the early behaviour stays checked:
the candidate plans (``candidates``, on for ipopt and fatrop) are off, the chance constraints (``risk``) are
off (the fixed margin), and GPI uses the compact grid, ``gamma = 0.95`` and the node collision model
(RECORDED_OPTIONS).  What ships by default is pinned by tests/test_golden.py.
Floats are compared to ``REFERENCE_RTOL`` (tests/conftest.py), not to the last bit: another CPU gives other
last bits, which the closed loop carries to 1e-15 .. 4e-6 of a figure.  One run takes another path there:
IPOPT's seed 10 (641.638 on the recording machine; 644.128 on an AMD EPYC, where it follows fatrop's run of
the same NLP to 3e-4 m), recorded as the entry's one alternate (with its machine and reason, as
tests/test_golden.py's).
A solver whose dependencies do not import here is skipped with the reason.  All runs take ~12 s.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from mpc import registry
from mpc.errors import UnknownSolverError
from mpc.io import to_json
from mpc.simulate import simulate

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = json.loads((ROOT / "tests" / "data" / "reference_summaries.json").read_text())
SEEDS = (10, 11)
TIMINGS = ("step_time_ms", "total_time_s")
SOLVERS = [
    "baseline",
    "ipopt",
    "fatrop",
    "osqp",
    "osqp-sqp",
    "gpi",
    *(f"qpsolvers:{b}" for b in ("osqp", "clarabel", "daqp", "piqp", "proxqp")),
]
#: options that restore a solver's behaviour at the recording, where its defaults changed since
RECORDED_OPTIONS = {"gpi": {"preset": "compact", "gamma": 0.95, "collision_model": "node"}}


def _unavailable(name: str) -> str | None:
    """Why ``name`` cannot be built here, or ``None``."""
    try:
        registry.get(name).controller_class()
    except UnknownSolverError as exc:
        return str(exc)
    return None


def test_every_recorded_solver_is_checked():
    assert {key.rsplit("/", 1)[0] for key in REFERENCE} == set(SOLVERS)
    assert {key.rsplit("/", 1)[1] for key in REFERENCE} == {str(s) for s in SEEDS}


@pytest.mark.parametrize("solver", SOLVERS)
def test_summary_is_the_recorded_one(default_scenario, solver, assert_reference):
    reason = _unavailable(solver)
    if reason:
        pytest.skip(reason)
    declared = {name for name, _, _ in registry.get(solver).controller_class().Options.help()}
    options: dict = {"candidates": False} if "candidates" in declared else {}
    if "risk" in declared:
        options["risk"] = None
    options.update(RECORDED_OPTIONS.get(solver, {}))
    controller = registry.make_controller(solver, default_scenario, **options)
    for seed in SEEDS:
        summary = simulate(default_scenario, controller, seed=seed).summary()
        for key in TIMINGS:
            summary.pop(key)
        got = json.loads(to_json(summary))  # as summary.json holds it
        want = REFERENCE[f"{solver}/{seed}"]
        assert_reference(got, want, f"{solver}, seed {seed}")


_WITHOUT_CASADI = """
import json, sys
sys.modules["casadi"] = None   # "import casadi" now raises ImportError, as where it is not installed
from mpc import registry
from mpc.cli import main
from mpc.scenario import Scenario
from mpc.simulate import simulate

main(["solvers"])
sc = Scenario.default()
s = simulate(sc, registry.make_controller("osqp", sc), steps=30).summary()
print("RESULT " + json.dumps({"failures": s["solver_failures"], "collisions": s["collisions"],
                               "casadi": sys.modules.get("casadi") is not None}))
"""


def test_osqp_runs_without_casadi():
    """The convex CEC must not need casadi (it used to import it through nlp.py's warm-start helpers)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    done = subprocess.run(
        [sys.executable, "-c", _WITHOUT_CASADI],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    result = json.loads(next(line for line in lines if line.startswith("RESULT "))[len("RESULT ") :])
    assert result == {"failures": 0, "collisions": 0, "casadi": False}
    listed = {line.split()[0]: line for line in lines if line.startswith("  ")}
    assert "available" in listed["osqp"].split()[1]
    assert "missing casadi" in listed["ipopt"]
