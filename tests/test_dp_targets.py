"""dp targets from issue 4: the default preset's closed loop and the course preset's timing.

Excluded from the default run (``-m robust`` / ``-m benchmark``): they solve the full default grid.
"""
from __future__ import annotations

import time

import pytest

from mpc import Scenario, make_controller, simulate

from dp.grid import preset
from dp.solvers import solve
from dp.model import GridMDP

IPOPT_SEED10 = {"final_error": 106.76, "rms_position_error": 0.1825}   # measured: ipopt, default scenario, seed 10
WHOLE_RUN_OPTIMUM = 593.0                                            # issue 4, 10/10/5, noise-free


@pytest.fixture(scope="module")
def controller(tmp_path_factory):
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MPC_TRACK_CACHE", str(tmp_path_factory.mktemp("cache")))
        yield make_controller("gpi", Scenario.default())


@pytest.mark.robust
def test_default_closed_loop_meets_the_targets(controller):
    sc = Scenario.default()
    m = simulate(sc, controller, seed=10).metrics
    assert m["collisions"] == 0
    assert m["final_error"] <= 1.05 * IPOPT_SEED10["final_error"]
    assert m["rms_position_error"] <= 1.3 * IPOPT_SEED10["rms_position_error"]
    clean = simulate(sc, controller, seed=10, noise=False).metrics
    assert clean["collisions"] == 0 and clean["closed_loop_cost"] <= 1.15 * WHOLE_RUN_OPTIMUM


@pytest.mark.robust
def test_no_collisions_over_seeds(controller):
    sc = Scenario.default()
    assert sum(simulate(sc, controller, seed=s).metrics["collisions"] for s in range(10)) == 0


@pytest.mark.benchmark
def test_course_preset_builds_and_solves_in_seconds():
    t0 = time.perf_counter()
    mdp = GridMDP(Scenario.default(), preset("course"))
    res = solve(mdp, "vi", tol=1e-2)
    assert res.converged and time.perf_counter() - t0 < 3.0


@pytest.mark.benchmark
def test_default_preset_builds_and_solves_under_15s():
    t0 = time.perf_counter()
    mdp = GridMDP(Scenario.default(), preset("default"))
    assert mdp.n_states >= 1_000_000 and mdp.n_controls >= 100
    res = solve(mdp, "gpi", tol=1e-2)
    assert res.converged and res.error_bound <= 1e-2 and time.perf_counter() - t0 < 15.0
