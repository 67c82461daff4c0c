"""The simulator, the baseline and IPOPT CEC, fallbacks, and the CLI's run output."""

import json
from dataclasses import dataclass

import numpy as np
import pytest

from mpc.cli import main
from mpc.controllers.base import Controller, Decision, Failure
from mpc.dynamics import error_step
from mpc.options import Options, option
from mpc.registry import make_controller
from mpc.simulate import draw_noise, simulate

SUMMARY_KEYS = {
    "solver",
    "scenario",
    "seed",
    "steps",
    "noise",
    "final_error",
    "rms_position_error",
    "max_position_error",
    "closed_loop_cost",
    "min_clearance",
    "collisions",
    "step_time_ms",
    "solver_failures",
    "total_time_s",
}


@pytest.fixture(scope="module")
def ipopt_run(default_scenario):
    return simulate(default_scenario, make_controller("ipopt", default_scenario), record_plans=True)


def test_ipopt_tracks_default_without_collision(ipopt_run):
    m = ipopt_run.metrics
    assert m["collisions"] == 0 and ipopt_run.ok.all()
    assert 100 < m["final_error"] < 110
    assert m["rms_position_error"] < 0.2


def test_ipopt_plans_satisfy_their_constraints(default_scenario, ipopt_run):
    sc = default_scenario
    m = sc.safety_margin
    checked = 0
    for k in range(0, 240, 3):
        plan = ipopt_run.plans[k]
        window = sc.reference_window(k, sc.cost.horizon + 1)
        unwrapped = ipopt_run.states[k] + np.r_[0, 0, plan[0, 2] - ipopt_run.states[k, 2]]
        np.testing.assert_allclose(plan[0], unwrapped, atol=1e-7)
        assert np.all(np.abs(np.diff((plan - window)[:, 2])) < 1.0)  # heading error continuous
        if sc.clearance(ipopt_run.states[k, :2]) >= m + 0.1:  # slack not needed: hard constraints hold
            assert sc.clearance(plan[1:, :2]).min() >= m - 1e-4
            checked += 1
    assert checked > 60


def test_ipopt_plan_is_a_rollout_of_its_controls(default_scenario):
    sc = default_scenario
    ctl = make_controller("ipopt", sc)
    x = np.array(sc.start)
    d = ctl(0, x)
    U = ctl._plan_u
    window = sc.reference_window(0, sc.cost.horizon + 1)
    E = d.plan - window
    for t in range(sc.cost.horizon):
        np.testing.assert_allclose(E[t + 1], error_step(E[t], U[t], window[t], window[t + 1], sc.dt), atol=1e-6)
    assert np.all(sc.limits.u_min - 1e-8 <= U) and np.all(sc.limits.u_max + 1e-8 >= U)


def test_seeded_runs_reproduce_and_share_noise(default_scenario):
    sc = default_scenario.replace(steps=30)
    a = simulate(sc, make_controller("baseline", sc), seed=3)
    b = simulate(sc, make_controller("baseline", sc), seed=3)
    np.testing.assert_array_equal(a.states, b.states)
    c = simulate(sc, make_controller("baseline", sc), seed=4)
    assert not np.allclose(a.states, c.states)
    w = draw_noise(sc, 3)
    np.testing.assert_allclose(w.std(axis=0), sc.noise.std, rtol=0.5)
    np.testing.assert_array_equal(w, np.random.default_rng(3).standard_normal((30, 3)) * np.array(sc.noise.std))


def test_no_noise_runs_are_deterministic_rollouts(default_scenario):
    sc = default_scenario.replace(steps=20)
    r = simulate(sc, make_controller("baseline", sc), noise=False)
    from mpc.dynamics import unicycle_step
    from mpc.geometry import wrap_angle

    for k in range(20):
        x = unicycle_step(r.states[k], r.controls[k], sc.dt)
        np.testing.assert_allclose(r.states[k + 1, :2], x[:2])
        assert wrap_angle(r.states[k + 1, 2] - x[2]) == pytest.approx(0, abs=1e-12)


@dataclass(frozen=True)
class FaultyOptions(Options):
    mode: str = option("raise", "which fault to inject", choices=("raise", "nan", "bounds", "infeasible"))


class Faulty(Controller):
    name = "faulty"
    Options = FaultyOptions

    def solve(self, k, x):
        if k % 3 == 0:
            self.remember_plan(np.tile([0.3, 0.1], (5, 1)))
            return Decision(u=np.array([0.3, 0.1]))
        mode = self.options.mode
        if mode == "raise":
            raise RuntimeError("boom")
        if mode == "nan":
            return Decision(u=np.array([np.nan, 0.0]))
        if mode == "bounds":
            return Decision(u=np.array([5.0, 0.0]))
        return self.fallback_decision("Infeasible_Problem_Detected")


@pytest.mark.parametrize("mode", ["raise", "nan", "bounds", "infeasible"])
def test_faults_are_survived_and_counted(default_scenario, mode):
    sc = default_scenario.replace(steps=12)
    r = simulate(sc, Faulty(sc, mode=mode))
    assert (~r.ok).sum() == 8
    np.testing.assert_allclose(r.controls[~r.ok], np.tile([0.3, 0.1], (8, 1)))
    fallbacks = {f for f, ok in zip(r.fallback, r.ok, strict=True) if not ok}
    assert fallbacks <= {"previous plan, step +1", "previous plan, step +2"}
    assert r.summary()["solver_failures"] == 8


@pytest.mark.parametrize(
    "solver, failure",
    [
        ("qpsolvers:clarabel", Failure.OVERRUN),  # falls back after an overrun
        ("ipopt", Failure.DEADLINE),  # honours it: no solve fits
    ],
)
def test_time_limit_falls_back(default_scenario, solver, failure):
    sc = default_scenario.replace(steps=5)
    c = make_controller(solver, sc)
    r = simulate(sc, c, max_step_ms=1e-6)
    # step 0 is warm_up's, computed before the loop; every later step applies that plan, shifted
    assert r.ok[0] and not r.ok[1:].any() and r.failure[1:] == [failure] * 4
    assert r.fallback[1:] == [f"previous plan, step +{i}" for i in range(1, 5)]
    np.testing.assert_allclose(r.controls[1:], c._plan_u[1:5])


def test_cli_run_writes_outputs(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "--solver", "ipopt", "--steps", "20", "--seed", "2", "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert set(s) >= SUMMARY_KEYS and s["seed"] == 2 and s["steps"] == 20
    assert set(s["step_time_ms"]) == {"median", "p95", "max", "mean"}
    rows = (out / "trajectory.csv").read_text().splitlines()
    assert len(rows) == 22 and rows[0].startswith("k,t,px,py,theta")
    assert (out / "trajectory.png").stat().st_size > 10_000
    assert "final_error" in capsys.readouterr().out
    assert not list(out.glob(".*tmp"))


def test_cli_solvers_lists_registry(capsys):
    assert main(["solvers"]) == 0
    out = capsys.readouterr().out
    for name in ("baseline", "ipopt", "osqp", "gpi"):
        assert name in out


@pytest.mark.parametrize("ocp_layout", [False, True])
def test_nlp_pack_unpack_round_trip(default_scenario, ocp_layout):
    from mpc.controllers.nlp import TrackingNLP

    P = TrackingNLP(default_scenario, 6, ocp_layout=ocp_layout)
    rng = np.random.default_rng(0)
    E, U, S = rng.normal(size=(7, 3)), rng.normal(size=(6, 2)), rng.uniform(size=(6, P.n_slack))
    x = P.pack(E, U, S)
    assert x.shape == (P.x.shape[0],)
    for a, b in zip(P.unpack(x), (E, U, S), strict=True):
        np.testing.assert_array_equal(a, b)


def test_fatrop_gives_ipopts_plans(default_scenario, ipopt_run):
    """The OCP layout (slacks as stage controls) is the same NLP: fatrop finds IPOPT's optimum, to 1e-6."""
    sc = default_scenario
    for k in (0, 37, 81, 150, 203):
        plans = []
        for plugin in ("ipopt", "fatrop"):
            ctl = make_controller("ipopt", sc, plugin=plugin, nlp_tol=1e-9, candidates=False)
            d = ctl(k, ipopt_run.states[k])
            assert d.ok, (plugin, d.status)
            plans.append(ctl._plan_u)
        np.testing.assert_allclose(plans[0], plans[1], atol=1e-6)


def test_the_plain_fatrop_ocp_is_the_same_problem(default_scenario, ipopt_run):
    """The textbook OCP (lab.references.plain_fatrop: fatrop's speed reference) gives the project's plan, to 1e-6."""
    from lab.references.plain_fatrop import PlainFatropOCP

    sc = default_scenario
    for k in (37, 150):
        plain = PlainFatropOCP(sc, sc.cost.horizon, tol=1e-9)
        ctl = make_controller("fatrop", sc, nlp_tol=1e-9, candidates=False, risk=None)  # the OCP: fixed margin
        ctl(k, ipopt_run.states[k])
        np.testing.assert_allclose(plain.step(k, ipopt_run.states[k]), ctl._plan_u[0], atol=1e-6)


def test_missing_qpsolvers_backend_says_how_to_install(capsys):
    assert main(["run", "--solver", "qpsolvers:no_such_backend"]) == 2
    err = capsys.readouterr().err
    assert "not installed" in err and "pip install" in err and "Traceback" not in err
