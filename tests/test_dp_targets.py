"""dp targets: the default preset's closed loop, far starts, waypoint paths, and build +
solve times (the earlier default, reproduced by options, is tests/test_reference.py's).

Excluded from the default run (``-m robust`` / ``-m benchmark``): they solve the full default grid.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from mpc import Scenario, make_controller, simulate
from mpc.scenario import load_scenario

from dp.grid import preset
from dp.model import GridMDP, Horizon
from dp.solvers import solve

ROOT = Path(__file__).resolve().parents[1]

IPOPT_SEED10 = {"final_error": 106.76, "rms_position_error": 0.1825}  # measured: ipopt, default scenario, seed 10
WHOLE_RUN_OPTIMUM = 593.0  # the noise-free whole-run optimum without the safety margin (mpc-track oracle --margin 0)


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
def test_default_preset_builds_and_solves_under_10s():
    t0 = time.process_time()  # CPU time: the solvers are single-threaded, and the machine is shared
    mdp = GridMDP(Scenario.default(), preset("default")).prepare()
    assert mdp.n_states >= 2_000_000 and mdp.n_controls >= 80
    res = solve(mdp, "gpi", tol=1e-2)
    assert res.converged and time.process_time() - t0 < 10.0


@pytest.mark.benchmark
@pytest.mark.parametrize("horizon", [None, Horizon(240, periodic=False)], ids=["periodic", "240 stages"])
def test_per_instance_policy_builds_and_solves_under_6s(horizon):
    t0 = time.process_time()
    mdp = GridMDP(Scenario.default(), preset("default"), horizon=horizon).prepare()
    res = solve(mdp, "gpi", tol=1e-2)
    assert res.converged and time.process_time() - t0 < 6.0


@pytest.mark.robust
def test_far_start_reaches_the_path_without_collision(controller):
    sc = load_scenario("far_start")
    for seed in range(5):
        run = simulate(sc, controller, seed=seed)
        err = np.linalg.norm(run.states[:, :2] - run.references[:, :2], axis=1)
        assert (
            run.metrics["collisions"] == 0 and int(np.argmax(err < 0.3)) <= 30 and not run.column("off_grid", 0.0).any()
        )


@pytest.mark.robust
def test_waypoint_path_against_ipopt(tmp_path, monkeypatch):
    monkeypatch.setenv("MPC_TRACK_CACHE", str(tmp_path))
    sc = load_scenario("corner")
    gpi, ipopt = make_controller("gpi", sc), make_controller("ipopt", sc)
    runs = [(simulate(sc, gpi, seed=s).metrics, simulate(sc, ipopt, seed=s).metrics) for s in range(3)]
    assert sum(g["collisions"] for g, _ in runs) == 0
    rms_gpi = np.mean([g["rms_position_error"] for g, _ in runs])
    assert rms_gpi <= 1.3 * np.mean([i["rms_position_error"] for _, i in runs])
