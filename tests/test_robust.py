"""Reliability: many noisy runs, held-out scenarios, injected faults, malformed input.

The long parts carry the ``robust`` marker (``pytest -m robust``); a short subset runs by default.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mpc.cli import main
from mpc.registry import make_controller
from mpc.scenario import Scenario, load_scenario
from mpc.simulate import simulate

MPC_SOLVERS = ["ipopt", "osqp"]  # runtime dependencies: a failure to import them must fail, not skip


# ----------------------------------------------------------------------------- Monte Carlo
def _monte_carlo(solver: str, seeds, noise_scale: float = 1.0):
    sc = Scenario.default()
    if noise_scale != 1.0:
        sc = sc.replace(noise={"std": tuple(noise_scale * s for s in sc.noise.std)})
    ctl = make_controller(solver, sc)
    out = []
    for seed in seeds:
        r = simulate(sc, ctl, seed=seed)
        out.append(r.summary())
    return out


@pytest.mark.parametrize("solver", MPC_SOLVERS)
def test_monte_carlo_short(solver):
    for s in _monte_carlo(solver, range(3)):
        assert s["collisions"] == 0, s
        assert s["steps"] == 240


@pytest.mark.robust
@pytest.mark.parametrize("solver", MPC_SOLVERS + ["gpi"])
def test_monte_carlo_100_seeds(solver):
    runs = _monte_carlo(solver, range(100))
    assert sum(s["collisions"] for s in runs) == 0
    assert all(s["steps"] == 240 for s in runs)  # no crash: every run completed


@pytest.mark.robust
@pytest.mark.parametrize("scale", [2.0, 3.0])
@pytest.mark.parametrize("solver", MPC_SOLVERS)
def test_higher_noise_never_crashes(solver, scale):
    runs = _monte_carlo(solver, range(20), scale)
    assert all(s["steps"] == 240 and np.isfinite(s["final_error"]) for s in runs)


# ----------------------------------------------------------------------------- held-out scenarios
HELD_OUT = ["circle", "figure8", "corner", "open_field", "far_start", "long_horizon"]


@pytest.mark.parametrize("name", HELD_OUT)
@pytest.mark.parametrize("solver", MPC_SOLVERS)
def test_held_out_scenarios_collision_free(solver, name):
    sc = load_scenario(name)
    r = simulate(sc, make_controller(solver, sc))
    m = r.metrics
    assert m["collisions"] == 0, (solver, name, m)
    assert np.all(np.isfinite(r.states))


# ----------------------------------------------------------------------------- faults in real solvers
def _broken_solver(mode: str):
    def call(**kwargs):
        if mode == "raise":
            raise RuntimeError("injected failure")
        n = kwargs["x0"].shape[0]
        return {"x": np.full(n, np.nan), "lam_x": np.zeros(n), "lam_g": np.zeros_like(kwargs["lbg"]), "f": np.nan}

    return call


@pytest.mark.parametrize("mode", ["raise", "nan"])
def test_ipopt_faults_survived(default_scenario, mode):
    sc = default_scenario.replace(steps=30)
    ctl = make_controller("ipopt", sc, candidates=False)  # one solve per step: every 4th fails
    real = ctl.solver

    class Flaky:
        def __init__(self):
            self.calls = 0

        def __call__(self, **kw):
            self.calls += 1
            return _broken_solver(mode)(**kw) if self.calls % 4 == 0 else real(**kw)

        def stats(self):
            return real.stats() if self.calls % 4 else {"return_status": "Solve_Succeeded", "iter_count": 1}

    ctl.solver = Flaky()
    r = simulate(sc, ctl)
    bad = ~r.ok
    assert bad.sum() == 7 and r.metrics["collisions"] == 0
    assert all(f and f.startswith("previous plan") for f, ok in zip(r.fallback, r.ok, strict=True) if not ok)


def test_ipopt_iteration_limit_counted(default_scenario, tmp_path):
    out = tmp_path / "run"
    argv = ["run", "--solver", "ipopt", "--steps", "15", "--opt", "nlp_max_iter=1", "--out", str(out), "--no-plot"]
    assert main(argv) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["solver_failures"] > 0 and s["solver_failure_kinds"] == {"solver": s["solver_failures"]}
    with (out / "trajectory.csv").open() as f:
        rows = list(csv.DictReader(f))[:-1]
    failed = [r for r in rows if r["ok"] == "0"]
    assert len(failed) == s["solver_failures"]
    assert all(r["failure"] == "solver" and r["status"] == "Maximum_Iterations_Exceeded" for r in failed)


def test_max_step_ms_marks_steps(tmp_path, capsys):
    """A deadline too short for any IPOPT solve (0.51 ms, less than the step's own reserve): every step after
    step 0 (warm_up's, before the loop) applies the previous plan, trajectory.csv marks each, and the run
    says that the deadline cut most of its steps."""
    out = tmp_path / "run"
    argv = ["run", "--solver", "ipopt", "--steps", "10", "--max-step-ms", "0.51", "--out", str(out), "--no-plot"]
    assert main(argv) == 0
    s = json.loads((out / "summary.json").read_text())
    with (out / "trajectory.csv").open() as f:
        rows = list(csv.DictReader(f))[:10]
    cut = [r for r in rows if r["cut_by"] == "deadline"]
    assert rows[0]["ok"] == "1" and len(cut) == 9 and s["solver_failure_kinds"] == {"deadline": 9}
    assert all(r["ok"] == "0" and r["failure"] == "deadline" and r["fallback"].startswith("previous plan") for r in cut)
    assert "note: the deadline cut 9 of 10 steps: --max-step-ms 0.51 is shorter than ipopt's usual step" in (
        capsys.readouterr().out
    )


@pytest.mark.parametrize("value", ["0", "-1", "nan", "0.3", "0.5"])
def test_max_step_ms_below_the_overhead_exits_2(capsys, value):
    assert main(["run", "--solver", "osqp", "--steps", "2", "--max-step-ms", value]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1 and "--max-step-ms" in err


# ----------------------------------------------------------------------------- malformed input
VALID = Scenario.default().to_dict()
BAD_VALUES = st.sampled_from(
    [
        "'text'",
        "nan",
        "inf",
        "-inf",
        "-1",
        "0",
        "[]",
        "[1]",
        "[1, 2, 3, 4, 5]",
        "true",
        "{}",
        "[[1, 2], [3, 4]]",
        "-1e300",
    ]
)
SCALAR_KEYS = [
    ("", "dt"),
    ("", "steps"),
    ("", "safety_margin"),
    ("cost", "q"),
    ("cost", "gamma"),
    ("cost", "horizon"),
    ("cost", "Q"),
    ("cost", "R"),
    ("noise", "seed"),
]
VECTOR_KEYS = [
    ("", "start"),
    ("limits", "v"),
    ("limits", "w"),
    ("limits", "workspace"),
    ("noise", "std"),
    ("reference", "amplitude"),
    ("reference", "frequency"),
]


def _refused(tmp_path: Path, text: str, key: str, capsys) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(text)
    out = tmp_path / "out"
    code = main(["run", "--solver", "baseline", "--steps", "2", "--scenario", str(f), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2, (text, err)
    assert key in err and "Traceback" not in err, (text, err)
    assert not out.exists()


#: the (key, value) pairs of SCALAR_KEYS x BAD_VALUES that are valid, written from the problem's definitions, not
#: by asking the parser: every other pair must be refused.  dt, q and gamma must be positive (gamma at most 1);
#: steps and horizon integers >= 1; Q and R a positive scalar or a symmetric positive definite 2x2 matrix; the
#: vectors have their lengths (start 3, limits 2, workspace 4, std 3, amplitude and frequency 2) and finite
#: entries, std non-negative; so of the values offered only a zero margin and seed 0 are allowed.
VALID_PAIRS = {(("", "safety_margin"), "0"), (("noise", "seed"), "0")}


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    section=st.sampled_from(["", "cost", "limits", "noise", "reference"]),
    key=st.text(alphabet="abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=12),
)
def test_unknown_keys_refused(tmp_path, capsys, section, key):
    allowed = set(VALID) if not section else set(VALID[section]) | ({"kind"} if section == "reference" else set())
    if key in allowed:
        return
    text = f"[{section}]\n{key} = 1\n" if section else f"{key} = 1\n"
    _refused(tmp_path, text, key, capsys)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    flag=st.sampled_from(
        ["--steps", "--horizon", "--seed", "--Q", "--q", "--R", "--margin", "--max-step-ms", "--sqp-iters"]
    ),
    value=st.sampled_from(["abc", "-1", "0", "nan", "1e999", "", "-inf", "0x10"]),
)
def test_malformed_cli_values_exit_2(capsys, flag, value):
    if flag in ("--margin", "--seed") and value == "0":
        return  # zero margin and seed 0 are valid
    code = main(
        ["run", "--solver", "baseline", "--steps", "2", flag, value]
        if flag != "--steps"
        else ["run", "--solver", "baseline", flag, value]
    )
    err = capsys.readouterr().err
    if flag == "--max-step-ms" and value == "1e999":
        assert code == 0  # an infinite time limit is no limit
        return
    assert code == 2, (flag, value, err)
    assert "Traceback" not in err and err.strip()


AGENT_BAD = [
    ("[[agents]]\nradius = 0.0\npoints = [[-2.5, 0.5], [2.5, 0.5]]\n", "agents[0].radius"),
    ("[[agents]]\nradius = 0.3\npoints = [[-2.0, -2.0], [2.5, 0.5]]\n", "agents[0]"),  # starts inside a disc
    ("[[agents]]\nkind = 'steps'\nradius = 0.3\npoints = [[-2.5, 0.5]]\nspeed = 1.0\n", "agents[0].speed"),
    ("[crowd]\ncount = 4\nspeed = [0.8, 9.0]\n", "crowd.speed[1]"),
    ("[crowd]\ncount = 4\nradius = -0.3\n", "crowd.radius"),
    ("[crowd]\n[[crowd.walkers]]\nstart = [-2.0, -2.0]\ngoal = [2.8, 1.0]\n", "crowd.walkers[0].start"),
    ("[crowd]\n[[crowd.walkers]]\nstart = [-2.8, 1.0]\ngoal = [1.0, 2.0]\n", "crowd.walkers[0].goal"),
    ("[crowd]\ncount = 2\n[crowd.model]\nsubstep = 0.3\n", "crowd.model.substep"),
    ("[crowd]\ncount = 2\nreactive = 'yes'\n", "crowd.reactive"),
]


@pytest.mark.parametrize("text, key", AGENT_BAD)
def test_bad_agent_values_exit_2_in_one_line(tmp_path, capsys, text, key):
    _refused(tmp_path, text, key, capsys)
    f = tmp_path / "bad.toml"
    assert main(["scenario", "--scenario", str(f)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and key in err
