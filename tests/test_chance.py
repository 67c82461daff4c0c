"""Chance constraints (mpc.controllers.chance): the covariance against Monte Carlo, kappa, the margins'
monotonicity, the tightened QP against cvxpy, the QP and the NLP against each other, zero noise and
risk off against today's figures (tests/data/reference_summaries.json), the command line."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import norm

from mpc.cli import main
from mpc.controllers.chance import ChanceModel, ChanceOptions
from mpc.controllers.qp import ConvexMPC, LinearisedQP
from mpc.controllers.qp.cvxpy_model import solve_linearised_qp
from mpc.dynamics import unicycle_jacobians
from mpc.errors import OptionError
from mpc.registry import make_controller
from mpc.scenario import Scenario
from mpc.simulate import simulate

REFERENCE = json.loads((Path(__file__).parent / "data" / "reference_summaries.json").read_text())
TIMING_KEYS = ("step_time_ms", "total_time_s")


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return Scenario.default()


def riccati_gains(A, B, Q, R, P_T):
    """Time-varying LQR gains, textbook backward Riccati on general matrices (independent of the module)."""
    P, K = P_T, [None] * len(A)
    for t in range(len(A) - 1, -1, -1):
        K[t] = -np.linalg.solve(R[t] + B[t].T @ P @ B[t], B[t].T @ P @ A[t])
        P = Q[t] + A[t].T @ P @ (A[t] + B[t] @ K[t])
    return K


def nominal(rng, T=10):
    X = np.column_stack([rng.normal(size=(T, 2)), rng.uniform(-np.pi, np.pi, T)])
    U = np.column_stack([rng.uniform(0.0, 1.0, T), rng.uniform(-1, 1, T)])
    U[3, 0] = 0.0  # a stopped stage: the model takes A_t at v_floor
    return X, U


# ----------------------------------------------------------------------------- covariance and kappa
@pytest.mark.parametrize("risk", [0.2, 0.05, 0.01, 1e-3, 1e-5])
def test_kappa_is_the_normal_quantile(scenario, risk):
    kappa = ChanceModel(scenario, 10, ChanceOptions(risk=risk)).kappa
    assert kappa == pytest.approx(norm.ppf(1 - risk), rel=1e-12)
    assert norm.sf(kappa) == pytest.approx(risk, rel=1e-9)  # one-sided: P(N(0,1) > kappa) = risk


@pytest.mark.parametrize("feedback", ["lqr", "none"])
def test_covariance_matches_monte_carlo_of_the_linearised_closed_loop(scenario, feedback):
    T, n = 10, 20_000
    model = ChanceModel(
        scenario.replace(noise={"std": (0.08, 0.05, 0.02)}), T, ChanceOptions(risk=0.01, feedback=feedback)
    )
    X, U = nominal(np.random.default_rng(1), T)
    Uf = U.copy()
    Uf[:, 0] = np.maximum(Uf[:, 0], 0.05)
    A, B = unicycle_jacobians(X, Uf, scenario.dt)
    Q = [2 * np.diag([10.0, 10.0, 1e-3])] * T
    R = [2 * np.diag([5.0, 5.0])] * T
    K = riccati_gains(A, B, Q, R, np.diag([20.0, 20.0, 10.0])) if feedback == "lqr" else [np.zeros((2, 3))] * T
    rng = np.random.default_rng(2)
    e = np.zeros((n, 3))
    empirical = []
    for t in range(T):
        e = e @ (A[t] + B[t] @ K[t]).T + rng.standard_normal((n, 3)) * np.sqrt(model.W)
        empirical.append(np.cov(e[:, :2].T))
    empirical = np.array(empirical)
    Sxx, Sxy, Syy = model.propagate(X, U).T
    predicted = np.stack([np.stack([Sxx, Sxy], -1), np.stack([Sxy, Syy], -1)], -2)
    for t in range(T):
        err = np.linalg.norm(empirical[t] - predicted[t]) / np.linalg.norm(predicted[t])
        assert err < 0.05, (t, err)
    assert (
        np.abs(np.diagonal(empirical, axis1=1, axis2=2) / np.diagonal(predicted, axis1=1, axis2=2) - 1) < 0.05
    ).all()
    if feedback == "none":  # open loop grows; the LQR's closed loop stays near W
        assert Sxx[-1] + Syy[-1] > 3 * (Sxx[0] + Syy[0])


@settings(max_examples=40, deadline=None)
@given(
    theta=st.floats(-np.pi, np.pi),
    v=st.floats(0.0, 1.0),
    n_angle=st.floats(-np.pi, np.pi),
    std=st.tuples(st.floats(0.001, 0.2), st.floats(0.001, 0.2), st.floats(0.0, 0.1)),
)
def test_margins_non_decreasing_for_constant_closed_loop(scenario, theta, v, n_angle, std):
    """With A + B K constant (here K = 0, A_t the same every stage) Sigma_{t+1} - Sigma_t is PSD."""
    T = 12
    model = ChanceModel(scenario.replace(noise={"std": std}), T, ChanceOptions(risk=0.01, feedback="none"))
    X = np.tile([0.3, -0.2, theta], (T, 1))
    U = np.tile([v, 0.2], (T, 1))
    normals = np.tile([np.cos(n_angle), np.sin(n_angle)], (T, len(scenario.obstacles), 1))
    m = model.margins(model.propagate(X, U), normals=normals)
    assert (np.diff(m.discs, axis=0) >= -1e-12).all()
    assert (np.diff(m.box, axis=0) >= -1e-12).all()


def test_margins_are_kappa_times_the_normal_spread(scenario):
    model = ChanceModel(scenario, 10, ChanceOptions(risk=0.01, margin_rule="sum"))
    X, U = nominal(np.random.default_rng(3))
    S = model.propagate(X, U)
    points = np.random.default_rng(4).normal(size=(10, 2))
    m = model.margins(S, points)
    for t in range(10):
        Sig = np.array([[S[t, 0], S[t, 1]], [S[t, 1], S[t, 2]]])
        for i, c in enumerate(scenario.obstacle_centers):
            n = (points[t] - c) / np.linalg.norm(points[t] - c)
            assert m.discs[t, i] == pytest.approx(model.kappa * np.sqrt(n @ Sig @ n), rel=1e-12)
        np.testing.assert_allclose(m.box[t], model.kappa * np.sqrt(np.diag(Sig)), rtol=1e-12)
    # stage 1: Sigma_1 = W whatever the plan does
    np.testing.assert_allclose(m.box[0], model.kappa * np.array(scenario.noise.std[:2]), rtol=1e-12)


def test_max_rule_margin_is_the_larger_of_floor_and_spread(scenario):
    """margin_rule 'max' (the default): each stage's total margin is max(floor, kappa sigma) of the 'sum' rule's
    kappa sigma, at 1x noise (the floor wins at stage 1) and at 3x (the spread wins)."""
    X, U = nominal(np.random.default_rng(5))
    points = np.random.default_rng(6).normal(size=(10, 2))
    for scale in (1.0, 3.0):
        sc = scenario.replace(noise={"std": tuple(scale * s for s in scenario.noise.std)})
        spread = ChanceModel(sc, 10, ChanceOptions(risk=0.005, margin_rule="sum", margin_floor=0.0))
        rule = ChanceModel(sc, 10, ChanceOptions(risk=0.005))
        assert rule.floor == sc.safety_margin
        s, m = spread.margins(spread.propagate(X, U), points), rule.margins(rule.propagate(X, U), points)
        np.testing.assert_allclose(m.floor + m.discs, np.maximum(sc.safety_margin, s.discs), rtol=1e-12)
        np.testing.assert_allclose(m.floor + m.box, np.maximum(sc.safety_margin, s.box), rtol=1e-12)
        assert (m.box[0] == 0.0).all() == (scale == 1.0)  # 2.58 x 0.04 m < 0.15 m at 1x; 3x: above


def textbook_margins(scenario, model, A, B, normals, feedback):
    """Stage margins by general-matrix algebra: textbook Riccati, Sigma_{t+1} = F Sigma F' + W, kappa sqrt(n'Sn)."""
    T, c = len(A), scenario.cost
    Q, R, g = np.asarray(c.Q, float), np.asarray(c.R, float), c.gamma
    Q_stage = np.diag([0.0, 0.0, 1e-3])  # heading_reg stands in for the heading's zero Hessian
    Q_stage[:2, :2] = Q
    Qt = [2 * g**t * Q_stage for t in range(T)]
    P_T = np.zeros((3, 3))
    P_T[:2, :2], P_T[2, 2] = 2 * g**T * Q, g**T * c.q
    K = riccati_gains(A, B, Qt, [2 * g**t * R for t in range(T)], P_T) if feedback == "lqr" else [np.zeros((2, 3))] * T
    S, W, out = np.diag(model.W), np.diag(model.W), []
    for t in range(T):
        if t:
            F = A[t] + B[t] @ K[t]
            S = F @ S @ F.T + W
        out.append(S[:2, :2])
    Sp = np.array(out)
    discs = model.kappa * np.sqrt(np.einsum("toi,tij,toj->to", normals, Sp, normals))
    box = model.kappa * np.sqrt(np.diagonal(Sp, axis1=1, axis2=2))
    if model.settings.margin_rule == "max":  # the total margin max(floor, kappa sigma), less the floor
        discs, box = np.maximum(discs - model.floor, 0.0), np.maximum(box - model.floor, 0.0)
    return discs, box


@pytest.mark.parametrize("feedback", ["lqr", "none"])
@pytest.mark.parametrize("T", [1, 3, 10])
@pytest.mark.parametrize("discs", [True, False])
@pytest.mark.parametrize("rule", ["max", "sum"])
def test_compiled_and_python_margins_agree_with_the_textbook(scenario, feedback, T, discs, rule):
    """The CasADi function and the Python fallback (used where casadi is missing) give the same margins,
    and both those of general-matrix Riccati and covariance algebra, under either margin rule."""
    sc = scenario.replace(noise={"std": (0.08, 0.05, 0.02)}) if discs else scenario.replace(obstacles=())
    settings_ = ChanceOptions(risk=0.01, feedback=feedback, margin_rule=rule)
    compiled, python = ChanceModel(sc, T, settings_), ChanceModel(sc, T, settings_, compiled=False)
    assert compiled.compiled and not python.compiled
    rng = np.random.default_rng(T)
    for _ in range(5):
        X, U = nominal(rng, max(T, 4))
        X, U = X[:T], U[:T]
        A, B = compiled.jacobians(X, U)
        normals = rng.normal(size=(T, len(sc.obstacles), 2))
        normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
        got = [m.stage_margins(A, B, normals) for m in (compiled, python)]
        for f in ("discs", "box"):
            np.testing.assert_allclose(getattr(got[0], f), getattr(got[1], f), rtol=1e-12, atol=0)
        np.testing.assert_allclose(got[0].first_last(), got[1].first_last(), rtol=1e-12, atol=0)
        want_discs, want_box = textbook_margins(sc, compiled, A, B, normals, feedback)
        np.testing.assert_allclose(got[0].discs, want_discs, rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(got[0].box, want_box, rtol=1e-9)
        # first_last: the largest total margin at stages 1 and T
        for stage, value in zip((0, T - 1), got[0].first_last(), strict=True):
            assert value == pytest.approx(
                compiled.floor + max(want_discs[stage].max(initial=0.0), want_box[stage].max()), rel=1e-9
            )
        # at a nominal plan: the normals from the nominal points (tangent_halfspaces), both paths alike
        E = np.column_stack([rng.normal(size=(T + 1, 2)) * 0.1, rng.normal(size=T + 1) * 0.1])
        window = np.column_stack([np.linspace(0, 3, T + 1), np.linspace(0, 2, T + 1), np.full(T + 1, 0.6)])
        a, b = compiled.at_nominal(E, U, window), python.at_nominal(E, U, window)
        np.testing.assert_allclose(a.discs, b.discs, rtol=1e-12, atol=0)
        np.testing.assert_allclose(a.box, b.box, rtol=1e-12, atol=0)


_RISK_WITHOUT_CASADI = """
import json, sys
sys.modules["casadi"] = None   # "import casadi" now raises ImportError, as where it is not installed
from mpc import registry
from mpc.scenario import Scenario
from mpc.simulate import simulate

sc = Scenario.default()
ctl = registry.make_controller("osqp", sc, risk=0.005, margin_floor=0.0)
run = simulate(sc, ctl, steps=40)
margins = [run.column(k).tolist() for k in ("margin_1", "margin_T")]
print("RESULT " + json.dumps({"compiled": ctl.qp.chance.compiled, "margins": margins,
                               "controls": run.controls.tolist()}))
"""


def test_osqp_with_risk_runs_without_casadi_as_with_it(scenario):
    """Without casadi the QP's margins come from the Python path: the same run as with the CasADi function."""
    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": str(root) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    done = subprocess.run(
        [sys.executable, "-c", _RISK_WITHOUT_CASADI], cwd=root, env=env, capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    line = next(line for line in done.stdout.splitlines() if line.startswith("RESULT "))
    without = json.loads(line[len("RESULT ") :])
    ctl = make_controller("osqp", scenario, risk=0.005, margin_floor=0.0)
    assert ctl.qp.chance.compiled and not without["compiled"]
    run = simulate(scenario, ctl, steps=40)
    np.testing.assert_allclose(without["margins"], [run.column("margin_1"), run.column("margin_T")], rtol=1e-12)
    np.testing.assert_allclose(without["controls"], run.controls, rtol=1e-9, atol=1e-12)


# ----------------------------------------------------------------------------- the QP and the NLP
@pytest.mark.parametrize("k", [30, 56, 120])
def test_tightened_qp_matches_cvxpy(scenario, k):
    run = simulate(scenario, make_controller("osqp", scenario), steps=k + 1)
    # an accuracy check of the QP, not a real-time run: no step budget (step_iters=0)
    c = ConvexMPC(
        scenario,
        eps_abs=1e-9,
        eps_rel=1e-9,
        polish=True,
        qp_max_iter=200000,
        cold_iters=0,
        rti_step_limit=0,
        risk=0.01,
        step_iters=0,
    )
    points = []
    linearise = c.qp.linearise

    def recording(*args, **kwargs):  # keep a copy of every nominal the QP is built at
        point = linearise(*args, **kwargs)
        points.append(
            tuple(None if a is None else np.array(a) for a in (point.e0, point.window.ref, point.E, point.U, point.y))
        )
        return point

    c.qp.linearise = recording
    for j in range(k + 1):
        c(j, run.states[j])
    e0, window, E, U, y = points[-1]
    margins = c.qp.margins
    assert margins.discs.max() > 0
    Ec, Uc, Sc, _ = solve_linearised_qp(scenario, e0, window, E, U, y=y, margins=margins)
    nEU = c.qp.nE + c.qp.nU
    np.testing.assert_allclose(c._z[:nEU], c.qp.pack(Ec, Uc, Sc)[:nEU], atol=2e-5)
    # the tightening itself: the same rows as without it, their bounds moved by the margins
    plain = LinearisedQP(scenario, c.T)
    plain.linearise(e0, plain.window(window), E.copy(), U.copy(), y=y)
    qp = c.qp
    np.testing.assert_array_equal(plain.A.toarray(), qp.A.toarray())
    obs, box = slice(qp.r_obs, qp.r_box), slice(qp.r_box, qp.r_u)
    np.testing.assert_allclose(qp.l[obs] - plain.l[obs], margins.discs.ravel(), atol=1e-12)
    lo, hi = (qp.l[box] - plain.l[box]).reshape(-1, 4), (plain.u[box] - qp.u[box]).reshape(-1, 4)
    np.testing.assert_allclose(lo[:, 0::2], margins.box, atol=1e-12)
    np.testing.assert_allclose(hi[:, 1::2], margins.box, atol=1e-12)


@pytest.mark.parametrize("k", [0, 56])
def test_converged_sqp_and_ipopt_share_margins_and_plan(scenario, k):
    """From the same cold start both CECs fix the same margins and, converged, find the same plan."""
    x = simulate(scenario, make_controller("osqp", scenario), steps=k + 1).states[k]
    ipopt = make_controller("ipopt", scenario, nlp_tol=1e-9, risk=0.01)
    sqp = make_controller("osqp-sqp", scenario, sqp_iters=60, sqp_tol=1e-9, cold_iters=0, risk=0.01)
    a, b = ipopt(k, x), sqp(k, x)
    assert a.ok and b.ok, (a.status, b.status)
    assert a.extras["margin_1"] == pytest.approx(b.extras["margin_1"], abs=1e-12)
    assert a.extras["margin_T"] == pytest.approx(b.extras["margin_T"], abs=1e-9)
    np.testing.assert_allclose(b.plan, a.plan, atol=1e-3)


@pytest.mark.parametrize("k", [0, 20, 56])
def test_fatrop_solves_the_chance_constrained_nlp(scenario, k):
    """fatrop's OCP layout with the margins as parameters: the same NLP as IPOPT's, the same plan."""
    x = simulate(scenario, make_controller("osqp", scenario), steps=k + 1).states[k]
    a = make_controller("ipopt", scenario, nlp_tol=1e-9, risk=0.01)(k, x)
    b = make_controller("fatrop", scenario, nlp_tol=1e-9, risk=0.01)(k, x)
    assert a.ok and b.ok, (a.status, b.status)
    assert (a.extras["margin_1"], a.extras["margin_T"]) == (b.extras["margin_1"], b.extras["margin_T"])
    np.testing.assert_allclose(b.plan, a.plan, atol=1e-5)


# ----------------------------------------------------------------------------- zero noise, risk off
def _figures(result) -> dict:
    s = json.loads(json.dumps(result.summary()))
    for key in TIMING_KEYS:
        s.pop(key)
    return s


@pytest.mark.parametrize(
    "solver",
    [
        "osqp",
        pytest.param("ipopt", marks=pytest.mark.robust),
        pytest.param("fatrop", marks=pytest.mark.robust),
        pytest.param("osqp-sqp", marks=pytest.mark.robust),
    ],
)
def test_zero_noise_margins_are_the_floor_and_runs_identical(scenario, solver):
    sc = scenario.replace(steps=80, noise={"std": (0.0, 0.0, 0.0)})
    fixed = simulate(sc, make_controller(solver, sc, risk=None))
    chance = simulate(sc, make_controller(solver, sc, risk=0.01))
    np.testing.assert_array_equal([chance.column("margin_1"), chance.column("margin_T")], sc.safety_margin)
    np.testing.assert_array_equal(chance.states, fixed.states)
    np.testing.assert_array_equal(chance.controls, fixed.controls)
    assert {k: v for k, v in _figures(chance).items() if k != "margins"} == _figures(fixed)


def _reference_runs(solvers):
    """As the reference was recorded: one controller per solver, seeds 10 then 11."""
    sc = Scenario.default()
    for solver in solvers:
        controller = make_controller(solver, sc, risk=None)
        for seed in (10, 11):
            key = f"{solver}/{seed}"
            yield key, _figures(simulate(sc, controller, seed=seed))


def test_risk_off_reproduces_reference_figures_quick(assert_reference):
    for key, figures in _reference_runs(["osqp"]):
        want = REFERENCE[key]
        assert_reference(figures, want, key)


# every other solver with risk off: tests/test_reference.py, with the options it pins


# ----------------------------------------------------------------------------- options and the command line
@pytest.mark.parametrize("bad", [0.0, 0.5, -0.1, 1.0, float("nan"), "abc", True])
def test_bad_risk_is_an_option_error(scenario, bad):
    for solver in ("osqp", "ipopt"):
        with pytest.raises(OptionError, match="risk"):
            make_controller(solver, scenario, risk=bad)


def test_bad_feedback_is_an_option_error(scenario):
    with pytest.raises(OptionError, match="feedback"):
        make_controller("osqp", scenario, risk=0.01, feedback="lqg")
    with pytest.raises(OptionError, match="margin_floor"):
        make_controller("fatrop", scenario, risk=0.01, margin_floor=-1)
    with pytest.raises(OptionError, match="margin_rule: must be one of max, sum"):
        make_controller("osqp", scenario, margin_rule="avg")
    with pytest.raises(OptionError, match="margin_rule"):
        ChanceOptions(risk=0.01, margin_rule="mean")


@pytest.mark.parametrize(
    "argv",
    [
        ["--risk", "0.5"],
        ["--risk", "nan"],
        ["--risk", "x"],
        ["--risk", "0"],
        ["--risk", "0.01", "--opt", "feedback=lqg"],
    ],
)
def test_cli_bad_risk_one_line_exit_2_nothing_written(tmp_path, capsys, argv):
    out = tmp_path / "run"
    assert main(["run", "--steps", "3", "--out", str(out), *argv]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert ("--risk" in err) or ("feedback" in err)
    assert not out.exists()


def test_cli_risk_records_margins(tmp_path):
    out = tmp_path / "run"
    # the 'sum' rule, so that stage 1's margin shows the spread (under 'max', the default, 0.15 wins at 1x)
    argv = ["run", "--steps", "6", "--risk", "0.01", "--opt", "margin_rule=sum", "--out", str(out), "--no-plot"]
    assert main(argv) == 0
    s = json.loads((out / "summary.json").read_text())
    kappa = norm.ppf(0.99)
    assert s["margins"]["stage_1"]["max"] == pytest.approx(0.15 + kappa * 0.04, rel=1e-9)
    assert s["margins"]["stage_T"]["mean"] > s["margins"]["stage_1"]["mean"]
    rows = (out / "trajectory.csv").read_text().splitlines()
    header = rows[0].split(",")
    assert "margin_1" in header and "margin_T" in header
    assert float(rows[1].split(",")[header.index("margin_1")]) == pytest.approx(0.15 + kappa * 0.04, rel=1e-5)
