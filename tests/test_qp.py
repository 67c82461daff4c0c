"""The convex CEC (mpc.controllers.qp): linearisation, half-spaces, matrices vs cvxpy, SQP vs IPOPT,
closed loop, failures and warm starts, other QP backends."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mpc.controllers.qp import ConvexMPC, LinearisedQP
from mpc.controllers.qp_cvxpy import solve_linearised_qp
from mpc.dynamics import error_step, unicycle_jacobians
from mpc.geometry import tangent_halfspaces, wrap_angle
from mpc.registry import make_controller
from mpc.scenario import Scenario
from mpc.simulate import simulate

TIGHT = dict(eps_abs=1e-9, eps_rel=1e-9, polish=True, max_iter=200000)
STATES = (0, 30, 56, 120, 199)   # along the default run; 56 is beside the obstacle at (1, 2)


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return Scenario.default()


@pytest.fixture(scope="module")
def rti_run(scenario):
    return simulate(scenario, make_controller("osqp", scenario))


def random_nominal(scenario: Scenario, rng: np.random.Generator, k: int = 7):
    """A nominal plan near the reference (not dynamically consistent, as a shifted plan is not)."""
    T = scenario.cost.horizon
    window = scenario.reference_window(k, T + 1)
    E = rng.normal(scale=[0.3, 0.3, 0.4], size=(T + 1, 3))
    U = rng.uniform([0.1, -0.9], [0.9, 0.9], size=(T, 2))
    return E[0].copy(), window, E, U


def qp_at(scenario: Scenario, e0, window, E, U) -> LinearisedQP:
    qp = LinearisedQP(scenario, len(U))
    qp.linearise(e0, qp.window(window), E.copy(), U.copy())
    return qp


def nonlinear_defects(scenario, qp: LinearisedQP, e0, window, z):
    E, U, _ = qp.unpack(z)
    return np.concatenate([E[0] - e0, (E[1:] - error_step(E[:-1], U, window[:-1], window[1:], scenario.dt)).ravel()])


# ----------------------------------------------------------------------------- linearisation
def test_unicycle_jacobians_match_finite_differences():
    rng = np.random.default_rng(1)
    x, u, dt, h = rng.normal(size=(6, 3)), rng.uniform(-1, 1, size=(6, 2)), 0.5, 1e-6
    A, B = unicycle_jacobians(x, u, dt)
    ref_now, ref_next = np.zeros(3), rng.normal(size=3)
    for j in range(3):
        d = np.zeros(3); d[j] = h
        fd = (error_step(x + d, u, ref_now, ref_next, dt) - error_step(x - d, u, ref_now, ref_next, dt)) / (2 * h)
        np.testing.assert_allclose(A[:, :, j], fd, atol=1e-8)
    for j in range(2):
        d = np.zeros(2); d[j] = h
        fd = (error_step(x, u + d, ref_now, ref_next, dt) - error_step(x, u - d, ref_now, ref_next, dt)) / (2 * h)
        np.testing.assert_allclose(B[:, :, j], fd, atol=1e-8)


def test_qp_dynamics_rows_are_the_first_order_model(scenario):
    rng = np.random.default_rng(2)
    e0, window, E, U = random_nominal(scenario, rng)
    qp = qp_at(scenario, e0, window, E, U)
    rows = qp.A.tocsr()[:qp.nE]
    z0 = qp.pack(E, U)
    linear = lambda z: rows @ z - qp.l[:qp.nE]  # noqa: E731
    np.testing.assert_allclose(linear(z0), nonlinear_defects(scenario, qp, e0, window, z0), atol=1e-12)
    assert np.all(qp.l[:qp.nE] == qp.u[:qp.nE])  # equality rows
    d = rng.normal(size=qp.n)
    errors = [np.abs(linear(z0 + h * d) - nonlinear_defects(scenario, qp, e0, window, z0 + h * d)).max()
              for h in (1e-2, 5e-3)]
    assert errors[1] < errors[0] / 3.5  # second order: halving h quarters the model error
    assert errors[0] < 1e-3


def test_qp_gradient_is_the_true_cost_gradient(scenario):
    """Gauss-Newton keeps the exact gradient: P z^ + q = grad(plan cost + penalty * sum S) at the nominal."""
    rng = np.random.default_rng(3)
    e0, window, E, U = random_nominal(scenario, rng)
    qp = qp_at(scenario, e0, window, E, U)
    P = qp.matrices()[0]
    z0 = qp.pack(E, U, np.abs(rng.normal(scale=1e-3, size=(qp.T, qp.n_slack))))  # small: FD rounding

    def true_cost(z):
        Ez, Uz, Sz = qp.unpack(z)
        return qp.cost.plan_cost(Ez, Uz) + qp.slack_penalty * Sz.sum()

    h = 1e-6
    fd = np.array([(true_cost(z0 + h * ei) - true_cost(z0 - h * ei)) / (2 * h) for ei in np.eye(qp.n)])
    np.testing.assert_allclose(P @ z0 + qp.q, fd, rtol=1e-6, atol=1e-5)


def test_hessian_is_positive_definite_in_states_and_controls(scenario):
    rng = np.random.default_rng(4)
    e0, window, E, U = random_nominal(scenario, rng)
    E[:, 2] = 0.0  # where the heading residual's Jacobian vanishes: only the regularisation remains
    qp = qp_at(scenario, e0, window, E, U)
    P = qp.matrices()[0].toarray()[:qp.nE + qp.nU, :qp.nE + qp.nU]
    eig = np.linalg.eigvalsh(P)
    assert eig.min() >= 2 * qp.heading_reg * 0.999


def test_obstacle_rows_are_the_linearised_distance(scenario):
    rng = np.random.default_rng(5)
    e0, window, E, U = random_nominal(scenario, rng)
    qp = qp_at(scenario, e0, window, E, U)
    rows = qp.A.tocsr()[qp.r_obs:qp.r_box]
    z0 = qp.pack(E, U)
    p = E[1:, :2] + window[1:, :2]
    dist = np.linalg.norm(p[:, None] - qp.centers[None], axis=-1)
    np.testing.assert_allclose((rows @ z0 - qp.l[qp.r_obs:qp.r_box]).reshape(qp.T, -1), dist - qp.radii, atol=1e-12)
    # gradient with respect to the position: the unit normal (p - c) / ||p - c||
    a = rows[:, qp.slices["E"]].toarray().reshape(qp.T, qp.n_obs, qp.T + 1, 3)
    for t in range(qp.T):
        np.testing.assert_allclose(a[t, :, t + 1, :2], (p[t] - qp.centers) / dist[t][:, None], atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(center=st.tuples(st.floats(-3, 3), st.floats(-3, 3)), radius=st.floats(0.05, 2.0),
       nominal=st.tuples(st.floats(-5, 5), st.floats(-5, 5)),
       along=st.floats(0, 5), across=st.floats(-10, 10))
def test_tangent_halfspace_is_conservative(center, radius, nominal, along, across):
    """Any point of the half-space is outside the disc."""
    c, p = np.array([center]), np.array([nominal])
    a, b = tangent_halfspaces(p, c, np.array([radius]))
    n = a[0, 0]
    assert abs(np.linalg.norm(n) - 1) < 1e-12
    point = n * b[0, 0] + along * n + across * np.array([-n[1], n[0]])   # a . point = b + along >= b
    assert n @ point >= b[0, 0] - 1e-9
    assert np.linalg.norm(point - c[0]) >= radius - 1e-9


def test_tangent_halfspace_at_the_centre_uses_the_fallback():
    c = np.array([[1.0, 2.0]])
    a, b = tangent_halfspaces(c.copy(), c, np.array([0.65]), fallback_directions=np.array([[0.0, 2.0]]))
    np.testing.assert_allclose(a[0, 0], [0.0, 1.0])
    assert b[0, 0] == pytest.approx(2.0 + 0.65)


# ----------------------------------------------------------------------------- the QP against cvxpy
@pytest.mark.parametrize("k", STATES[1:4])
def test_hand_built_qp_matches_cvxpy(scenario, rti_run, k):
    c = ConvexMPC(scenario, **TIGHT)
    for j in range(k + 1):
        c(j, rti_run.states[j])
    e0, window, E, U = (np.array(a) for a in c.last_qp)
    Ec, Uc, Sc, _ = solve_linearised_qp(scenario, e0, window, E, U)
    z, zc = c._z, c.qp.pack(Ec, Uc, Sc)
    np.testing.assert_allclose(z[:c.qp.nE + c.qp.nU], zc[:c.qp.nE + c.qp.nU], atol=2e-5)
    # same optimal value of the hand-built objective
    c.qp.linearise(e0, c.qp.window(window), E.copy(), U.copy())
    P, q = c.qp.matrices()[:2]
    value = lambda x: 0.5 * x @ (P @ x) + q @ x  # noqa: E731
    assert value(z) == pytest.approx(value(zc), abs=1e-5, rel=2e-6)


# ----------------------------------------------------------------------------- SQP against IPOPT
@pytest.mark.parametrize("k", STATES)
def test_converged_sqp_matches_ipopt(scenario, rti_run, k):
    x = rti_run.states[k]
    ipopt = make_controller("ipopt", scenario, tol=1e-9)
    sqp = make_controller("osqp-sqp", scenario, sqp_iters=60, sqp_tol=1e-9)
    a, b = ipopt(k, x), sqp(k, x)
    assert a.ok and b.ok, (a.status, b.status)
    np.testing.assert_allclose(b.u, a.u, atol=1e-3)
    np.testing.assert_allclose(b.plan, a.plan, atol=1e-3)


# ----------------------------------------------------------------------------- closed loop
def test_closed_loop_is_collision_free(scenario, rti_run):
    s = rti_run.summary()
    assert s["collisions"] == 0 and s["min_clearance"] > 0
    assert s["solver_failures"] == 0
    assert s["closed_loop_cost"] < 700  # IPOPT's is about 642


def test_decision_plan_is_world_frame(scenario, rti_run):
    c = make_controller("osqp", scenario)
    d = c(0, rti_run.states[0])
    T = scenario.cost.horizon
    assert d.plan.shape == (T + 1, 3)
    assert np.allclose(d.plan[0, :2], rti_run.states[0, :2])
    assert abs(wrap_angle(d.plan[0, 2] - rti_run.states[0, 2])) < 1e-12
    assert d.extras["qp_solves"] == 1


@pytest.mark.robust   # two more full closed-loop runs (IPOPT, SQP): a few seconds
def test_quality_against_ipopt(scenario, rti_run):
    """RTI within 2 % of IPOPT's closed-loop cost, converged SQP within 0.5 %, same noise (seed 10)."""
    ipopt = simulate(scenario, make_controller("ipopt", scenario)).summary()["closed_loop_cost"]
    sqp = simulate(scenario, make_controller("osqp-sqp", scenario)).summary()
    assert rti_run.summary()["closed_loop_cost"] <= 1.02 * ipopt
    assert abs(sqp["closed_loop_cost"] - ipopt) <= 0.005 * ipopt
    assert sqp["collisions"] == 0 and sqp["solver_failures"] == 0


# ----------------------------------------------------------------------------- failures and warm starts
def test_failed_solve_falls_back_and_the_next_step_recovers(scenario, rti_run):
    X = rti_run.states
    c = make_controller("osqp", scenario, **TIGHT)
    for k in range(10):
        assert c(k, X[k]).ok
    c.backend.set_max_iter(1)       # OSQP cannot finish: "maximum iterations reached"
    d = c(10, X[10])
    assert not d.ok and "max iter" in d.status and d.fallback == "previous plan, step +1"
    assert c._z is None              # the unfinished iterate is not a warm start
    c.backend.set_max_iter(TIGHT["max_iter"])
    d = c(11, X[11])
    fresh = make_controller("osqp", scenario, **TIGHT)(11, X[11])   # a cold start at the same state
    assert d.ok
    np.testing.assert_allclose(d.u, fresh.u, atol=1e-6)
    assert all(c(k, X[k]).ok for k in range(12, 20))


def test_rejected_iterate_is_never_a_warm_start(scenario, rti_run):
    X = rti_run.states
    c = make_controller("osqp", scenario)
    for k in range(5):
        c(k, X[k])
    good = c.backend.solve
    c.backend.solve = lambda x0, y0: (1, np.full_like(x0, np.nan), np.zeros(c.qp.m), 3)
    d = c(5, X[5])
    assert not d.ok and "rejected" in d.status and c._z is None
    c.backend.solve = lambda x0, y0: (1, np.where(np.arange(len(x0)) == c.qp.nE, 5.0, x0), np.zeros(c.qp.m), 3)
    d = c(6, X[6])
    assert not d.ok and "rejected" in d.status and np.all(d.u <= c.u_max)
    c.backend.solve = good
    assert c(7, X[7]).ok and c._z is not None


def test_non_finite_state_falls_back(scenario, rti_run):
    c = make_controller("osqp", scenario)
    c(0, rti_run.states[0])
    d = c(1, np.array([np.nan, 0.0, 0.0]))
    assert not d.ok and "non-finite" in d.status
    assert c(2, rti_run.states[2]).ok


def test_state_far_outside_the_free_space_is_still_feasible(scenario):
    c = make_controller("osqp", scenario)
    d = c(0, np.array([1.0, 2.0, 0.0]))    # at an obstacle's centre
    assert d.ok and d.extras["slack"] > 0
    d = c(1, np.array([4.0, -4.0, 0.0]))   # outside the workspace
    assert d.ok and d.extras["slack"] > 0


def test_options_are_checked(scenario):
    from mpc.controllers.base import OptionError
    with pytest.raises(OptionError):
        ConvexMPC(scenario, sqp_iters=0)
    with pytest.raises(OptionError):
        ConvexMPC(scenario, no_such_option=1)
    with pytest.raises(ValueError, match="not installed"):
        ConvexMPC(scenario, backend="no-such-qp-solver")


# ----------------------------------------------------------------------------- other QP solvers
def _installed(*names):
    import qpsolvers
    return [n for n in names if n in qpsolvers.available_solvers]


@pytest.mark.parametrize("backend", _installed("daqp", "piqp", "clarabel", "proxqp"))
def test_qpsolvers_backends_give_the_same_plan(scenario, rti_run, backend):
    for k in (0, 56):   # cold starts: every controller linearises around the same feed-forward plan
        ref = ConvexMPC(scenario, **TIGHT)(k, rti_run.states[k])
        d = make_controller(f"qpsolvers:{backend}", scenario)(k, rti_run.states[k])
        assert d.ok, d.status
        np.testing.assert_allclose(d.plan, ref.plan, atol=1e-4)
        np.testing.assert_allclose(d.u, ref.u, atol=1e-4)
