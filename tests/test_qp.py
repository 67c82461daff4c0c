"""The convex CEC (mpc.controllers.qp): linearisation, half-spaces, matrices vs cvxpy, SQP vs IPOPT,
closed loop, failures and warm starts, other QP backends, OSQP's direct path, the cvxpy model."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mpc.controllers.base import Failure
from mpc.controllers.qp import ConvexMPC, LinearisedQP
from mpc.controllers.qp.backends import OSQPBackend, QPSolution
from mpc.controllers.qp.cvxpy_model import ParametricQP, solve_linearised_qp
from mpc.controllers.warmstart import feedforward_guess, window_error
from mpc.dynamics import error_step, unicycle_jacobians
from mpc.geometry import tangent_halfspaces, wrap_angle
from mpc.registry import make_controller
from mpc.scenario import Scenario
from mpc.simulate import simulate

# accuracy checks, not real-time runs: no step budget (step_iters=0)
TIGHT = {"eps_abs": 1e-9, "eps_rel": 1e-9, "polish": True, "qp_max_iter": 200000, "step_iters": 0}
STATES = (0, 30, 56, 120, 199)  # along the default run; 56 is beside the obstacle at (1, 2)


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return Scenario.default()


@pytest.fixture(scope="module")
def rti_run(scenario):
    # the states of the fixed-margin run (risk off), where these tests were written (at step 56 of the run with
    # the chance constraints proxqp, at its default tolerance, does not solve the plain cold-start QP)
    return simulate(scenario, make_controller("osqp", scenario, risk=None))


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
        d = np.zeros(3)
        d[j] = h
        fd = (error_step(x + d, u, ref_now, ref_next, dt) - error_step(x - d, u, ref_now, ref_next, dt)) / (2 * h)
        np.testing.assert_allclose(A[:, :, j], fd, atol=1e-8)
    for j in range(2):
        d = np.zeros(2)
        d[j] = h
        fd = (error_step(x, u + d, ref_now, ref_next, dt) - error_step(x, u - d, ref_now, ref_next, dt)) / (2 * h)
        np.testing.assert_allclose(B[:, :, j], fd, atol=1e-8)


def test_qp_dynamics_rows_are_the_first_order_model(scenario):
    rng = np.random.default_rng(2)
    e0, window, E, U = random_nominal(scenario, rng)
    qp = qp_at(scenario, e0, window, E, U)
    rows = qp.A.tocsr()[: qp.nE]
    z0 = qp.pack(E, U)

    def linear(z):
        return rows @ z - qp.l[: qp.nE]

    np.testing.assert_allclose(linear(z0), nonlinear_defects(scenario, qp, e0, window, z0), atol=1e-12)
    assert np.all(qp.l[: qp.nE] == qp.u[: qp.nE])  # equality rows
    d = rng.normal(size=qp.n)
    errors = [
        np.abs(linear(z0 + h * d) - nonlinear_defects(scenario, qp, e0, window, z0 + h * d)).max() for h in (1e-2, 5e-3)
    ]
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
    P = qp.matrices()[0].toarray()[: qp.nE + qp.nU, : qp.nE + qp.nU]
    eig = np.linalg.eigvalsh(P)
    assert eig.min() >= 2 * qp.heading_reg * 0.999


def test_obstacle_rows_are_the_linearised_distance(scenario):
    rng = np.random.default_rng(5)
    e0, window, E, U = random_nominal(scenario, rng)
    qp = qp_at(scenario, e0, window, E, U)
    rows = qp.A.tocsr()[qp.r_obs : qp.r_box]
    z0 = qp.pack(E, U)
    p = E[1:, :2] + window[1:, :2]
    dist = np.linalg.norm(p[:, None] - qp.centers[None], axis=-1)
    np.testing.assert_allclose((rows @ z0 - qp.l[qp.r_obs : qp.r_box]).reshape(qp.T, -1), dist - qp.radii, atol=1e-12)
    # gradient with respect to the position: the unit normal (p - c) / ||p - c||
    a = rows[:, qp.slices["E"]].toarray().reshape(qp.T, qp.n_obs, qp.T + 1, 3)
    for t in range(qp.T):
        np.testing.assert_allclose(a[t, :, t + 1, :2], (p[t] - qp.centers) / dist[t][:, None], atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(
    center=st.tuples(st.floats(-3, 3), st.floats(-3, 3)),
    radius=st.floats(0.05, 2.0),
    nominal=st.tuples(st.floats(-5, 5), st.floats(-5, 5)),
    along=st.floats(0, 5),
    across=st.floats(-10, 10),
)
def test_tangent_halfspace_is_conservative(center, radius, nominal, along, across):
    """Any point of the half-space is outside the disc."""
    c, p = np.array([center]), np.array([nominal])
    a, b = tangent_halfspaces(p, c, np.array([radius]))
    n = a[0, 0]
    assert abs(np.linalg.norm(n) - 1) < 1e-12
    point = n * b[0, 0] + along * n + across * np.array([-n[1], n[0]])  # a . point = b + along >= b
    assert n @ point >= b[0, 0] - 1e-9
    assert np.linalg.norm(point - c[0]) >= radius - 1e-9


def test_tangent_halfspace_at_the_centre_uses_the_fallback():
    c = np.array([[1.0, 2.0]])
    a, b = tangent_halfspaces(c.copy(), c, np.array([0.65]), fallback_directions=np.array([[0.0, 2.0]]))
    np.testing.assert_allclose(a[0, 0], [0.0, 1.0])
    assert b[0, 0] == pytest.approx(2.0 + 0.65)


# ----------------------------------------------------------------------------- the QP against cvxpy
def test_hand_built_qp_matches_cvxpy(scenario, rti_run):
    """The same RTI loop, one plain QP per step, on the hand-built matrices (OSQP, tight) and on the cvxpy
    model (solver 'cvxpy'): the same plans step after step, warm starts (shifted plans, duals) included."""
    plain = {"cold_iters": 0, "rti_step_limit": 0}
    hand = ConvexMPC(scenario, **TIGHT, **plain)
    cvx = make_controller("cvxpy", scenario, **plain)
    for k in range(max(STATES[1:4]) + 1):
        a, b = hand(k, rti_run.states[k]), cvx(k, rti_run.states[k])
        assert a.ok and b.ok, (k, a.status, b.status)
        np.testing.assert_allclose(b.plan, a.plan, atol=2e-5, err_msg=f"step {k}")
        np.testing.assert_allclose(b.u, a.u, atol=2e-5, err_msg=f"step {k}")


def test_hand_built_objective_matches_cvxpy_at_a_cold_start(scenario, rti_run):
    """At the feed-forward nominal: same minimiser, and the same value of the hand-built objective there."""
    T = scenario.cost.horizon
    for k in STATES[1:4]:
        window = scenario.reference_window(k, T + 1)
        e0 = window_error(rti_run.states[k], window)
        E, U = feedforward_guess(scenario, e0, window)
        qp = qp_at(scenario, e0, window, E, U)
        P, q = qp.matrices()[:2]
        tight = {"verbose": False, "eps_abs": 1e-9, "eps_rel": 1e-9, "polishing": True, "max_iter": 200000}
        z = OSQPBackend(qp, tight).solve(None, qp.pack(E, U), None).z
        zc = qp.pack(*solve_linearised_qp(scenario, e0, window, E, U)[:3])
        np.testing.assert_allclose(z[: qp.nE + qp.nU], zc[: qp.nE + qp.nU], atol=2e-5)
        assert _objective(P, q, z) == pytest.approx(_objective(P, q, zc), abs=1e-5, rel=2e-6)


def _objective(P, q, z) -> float:
    return float(0.5 * z @ (P @ z) + q @ z)


def test_cvxpy_model_is_dpp(scenario):
    """Compiled once, re-solved with new parameter values: the problem must follow DPP's rules."""
    model = ParametricQP(scenario, scenario.cost.horizon)
    assert model.problem.is_dcp(dpp=True)
    assert model.problem_without_obstacles.is_dcp(dpp=True)
    no_obstacles = scenario.replace(obstacles=[])
    assert ParametricQP(no_obstacles, 5).problem.is_dcp(dpp=True)


def test_cvxpy_duals_follow_osqps_convention(scenario):
    """The cvxpy model's dynamics duals are OSQP's y on the same QP (sign included: the stopped-stage
    correction multiplies them)."""
    import osqp

    rng = np.random.default_rng(8)
    e0, window, E, U = random_nominal(scenario, rng)
    qp = qp_at(scenario, e0, window, E, U)
    prob = osqp.OSQP()
    prob.setup(
        qp.P, qp.q, qp.A, qp.l, qp.u, verbose=False, eps_abs=1e-10, eps_rel=1e-10, polishing=True, max_iter=200000
    )
    y = prob.solve(raise_error=True).y
    model = ParametricQP(scenario, qp.T)
    model.set_nominal(e0, window, E, U)
    assert model.solve()[0] == "optimal"
    np.testing.assert_allclose(model.dynamics_duals(), y[: qp.nE], atol=1e-4 * max(1.0, np.abs(y[: qp.nE]).max()))


# ----------------------------------------------------------------------------- SQP against IPOPT
@pytest.mark.parametrize("k", STATES)
def test_converged_sqp_matches_ipopt(scenario, rti_run, k):
    x = rti_run.states[k]
    ipopt = make_controller("ipopt", scenario, nlp_tol=1e-9)
    # from IPOPT's own cold start (the feed-forward rollout), not the two-phase one (which may find another
    # local optimum, e.g. at k = 56); k = 56's optimum stops (v = 0): the v_floor model keeps the fixed point
    sqp = make_controller("osqp-sqp", scenario, sqp_iters=60, sqp_tol=1e-9, cold_iters=0)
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
    assert d.extras["qp_solves"] > 1  # a cold start iterates
    assert c(1, rti_run.states[1]).extras["qp_solves"] == 1  # then one QP per step


@pytest.mark.robust  # two more full closed-loop runs (IPOPT, SQP): a few seconds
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
    c.backend.solver.update_settings(max_iter=1)  # OSQP cannot finish: "maximum iterations reached"
    d = c(10, X[10])
    assert d.failure is Failure.SOLVER and "max iter" in d.status and str(d.fallback) == "previous plan, step +1"
    c.backend.solver.update_settings(max_iter=TIGHT["qp_max_iter"])
    d = c(11, X[11])
    fresh = make_controller("osqp", scenario, **TIGHT)(11, X[11])  # a cold start at the same state
    assert d.ok and d.extras["qp_solves"] > 1  # the unfinished iterate was not a warm start
    np.testing.assert_allclose(d.u, fresh.u, atol=1e-6)
    assert all(c(k, X[k]).ok for k in range(12, 20))


class _Answers:
    """A QP backend double that returns a fixed bad answer (non-finite, or a control out of bounds)."""

    dual_warm_start = False

    def __init__(self, qp: LinearisedQP, bad: str):
        self.qp, self.bad = qp, bad

    def solve(self, point, z0, y0, max_iter=None, time_limit_ms=None) -> QPSolution:
        z = np.full_like(z0, np.nan) if self.bad == "nan" else np.where(np.arange(len(z0)) == self.qp.nE, 5.0, z0)
        return QPSolution("solved", True, z, np.zeros(self.qp.m), 3)

    def restart(self) -> None:
        pass


def test_rejected_iterate_is_never_a_warm_start(scenario, rti_run):
    X = rti_run.states
    c = make_controller("osqp", scenario)
    for k in range(5):
        c(k, X[k])
    good = c.backend, c.accurate_backend  # every step's solver, and the cold starts' accurate one
    for k, bad in ((5, "nan"), (6, "out of bounds")):
        c.backend = c.accurate_backend = _Answers(c.qp, bad)
        d = c(k, X[k])
        assert d.failure is Failure.REJECTED and "rejected" in d.status and np.all(d.u <= c.u_max)
        c.backend, c.accurate_backend = good
        d = c(k + 2, X[k + 2])  # the next step starts cold: no rejected warm start
        assert d.ok and d.extras["qp_solves"] > 1


def test_non_finite_state_falls_back(scenario, rti_run):
    c = make_controller("osqp", scenario)
    c(0, rti_run.states[0])
    d = c(1, np.array([np.nan, 0.0, 0.0]))
    assert d.failure is Failure.STATE and "non-finite" in d.status
    assert c(2, rti_run.states[2]).ok


def test_state_far_outside_the_free_space_is_still_feasible(scenario):
    c = make_controller("osqp", scenario)
    d = c(0, np.array([1.0, 2.0, 0.0]))  # at an obstacle's centre
    assert d.ok and d.extras["slack"] > 0
    d = c(1, np.array([4.0, -4.0, 0.0]))  # outside the workspace
    assert d.ok and d.extras["slack"] > 0


def test_options_are_checked(scenario):
    from mpc.errors import OptionError

    with pytest.raises(OptionError, match="^osqp: sqp_iters: must be >= 1, got 0$"):
        ConvexMPC(scenario, sqp_iters=0)
    with pytest.raises(OptionError, match="heading_reg: must be > 0"):
        ConvexMPC(scenario, heading_reg=0)
    with pytest.raises(OptionError, match="unknown option"):
        ConvexMPC(scenario, no_such_option=1)
    with pytest.raises(OptionError, match="not installed"):
        ConvexMPC(scenario, backend="no-such-qp-solver")
    assert make_controller("osqp-sqp", scenario, sqp_iters="3").options.sqp_iters == 3  # --opt text


def test_osqp_direct_path_matches_the_public_api(scenario, rti_run):
    """The backend drives osqp 1.x's extension object directly (the pinned major version must keep it);
    its solves are the public API's, bit for bit, along a closed loop's QPs."""
    direct, public = make_controller("osqp", scenario), make_controller("osqp", scenario)
    public.backend = OSQPBackend(public.qp, _settings_of(direct.backend), direct=False)
    public.accurate_backend = OSQPBackend(public.qp, _settings_of(direct.accurate_backend), direct=False)
    assert direct.backend.direct and direct.accurate_backend.direct and not public.backend.direct
    for k in range(40):
        a, b = direct(k, rti_run.states[k]), public(k, rti_run.states[k])
        assert a.status == b.status and a.iterations == b.iterations
        assert np.array_equal(a.plan, b.plan) and np.array_equal(a.u, b.u)


def _settings_of(backend: OSQPBackend) -> dict:
    s = backend.solver.settings
    names = (
        "eps_abs",
        "eps_rel",
        "max_iter",
        "polishing",
        "check_termination",
        "scaling",
        "check_dualgap",
        "adaptive_rho_interval",
        "adaptive_rho_tolerance",
        "warm_starting",
        "verbose",
    )
    return {n: getattr(s, n) for n in names}


# ----------------------------------------------------------------------------- other QP solvers
def _installed(*names):
    import qpsolvers

    return [n for n in names if n in qpsolvers.available_solvers]


@pytest.mark.parametrize("backend", _installed("daqp", "piqp", "clarabel", "proxqp"))
def test_qpsolvers_backends_give_the_same_plan(scenario, rti_run, backend):
    for k in (0, 56):  # plain cold starts: every controller solves the QP around the same feed-forward plan
        ref = ConvexMPC(scenario, **TIGHT, cold_iters=0)(k, rti_run.states[k])
        d = make_controller(f"qpsolvers:{backend}", scenario, cold_iters=0)(k, rti_run.states[k])
        assert d.ok, d.status
        np.testing.assert_allclose(d.plan, ref.plan, atol=1e-4)
        np.testing.assert_allclose(d.u, ref.u, atol=1e-4)


# ----------------------------------------------------------------------------- cold starts, stalls, solver robustness
def with_horizon(scenario: Scenario, T: int) -> Scenario:
    return scenario.replace(cost={"horizon": T})


def plan_cost(scenario: Scenario, c, d) -> float:
    """The true (nonlinear) cost of a decision's plan."""
    window = scenario.reference_window(0, scenario.cost.horizon + 1)
    E = d.plan - window
    E[:, 2] = wrap_angle(E[:, 2])
    return c.cost.plan_cost(E, c._plan_u)


def test_cold_start_does_not_take_the_feedforward_side(scenario):
    """T = 20, first step: the feed-forward rollout runs through the centre of the disc at (1, 2), and
    half-spaces at its points used to send the plan over the disc's top (plan cost ~233, IPOPT's 61.2;
    closed loop ~770 against ~643).  The two-phase cold start finds IPOPT's plan, below the disc."""
    sc = with_horizon(scenario, 20)
    x0 = np.array(sc.start)
    ipopt = make_controller("ipopt", sc, nlp_tol=1e-9)
    a = ipopt(0, x0)
    plain = make_controller("osqp", sc, cold_iters=0)
    p = plain(0, x0)
    assert p.plan[:, 1].max() > 2.5  # the old first plan: over the top
    for name in ("osqp", "osqp-sqp"):
        c = make_controller(name, sc)
        d = c(0, x0)
        assert d.ok and d.extras["qp_solves"] > 1
        assert d.plan[:, 1].max() < 1.9
        assert plan_cost(sc, c, d) == pytest.approx(plan_cost(sc, ipopt, a), rel=1e-3)
        np.testing.assert_allclose(d.u, a.u, atol=5e-3)


def test_closed_loop_long_horizon_rti(scenario):
    sc = with_horizon(scenario, 20)
    s = simulate(sc, make_controller("osqp", sc)).summary()
    assert s["collisions"] == 0 and s["solver_failures"] == 0
    assert s["closed_loop_cost"] < 1.02 * 643.3  # IPOPT's (seed 10); 774 before the cold-start fix


def test_reused_controller_repeats_its_run(scenario, rti_run):
    """A cold start restarts OSQP's adapted step size: a controller run before behaves as a fresh one."""
    c = make_controller("osqp", scenario, risk=None)  # as rti_run
    simulate(scenario, c, steps=60)
    again = simulate(scenario, c)
    # to OSQP's tolerance (restarting rho does not restore every internal iterate); it used to differ by
    # O(0.1) and the closed-loop cost by ~10 (645 fresh, 654 reused)
    np.testing.assert_allclose(again.controls, rti_run.controls, atol=1e-4)
    assert again.summary()["closed_loop_cost"] == pytest.approx(rti_run.summary()["closed_loop_cost"], abs=1e-3)


def test_stopped_stages_match_cvxpy(scenario):
    """Stages with v^ < v_floor: heading column of A_t at v_floor, gradient corrected by the duals."""
    import osqp

    rng = np.random.default_rng(6)
    e0, window, E, U = random_nominal(scenario, rng)
    U[::2, 0] = 0.0
    qp = LinearisedQP(scenario, len(U))
    y = rng.normal(scale=3.0, size=qp.m)
    qp.linearise(e0, qp.window(window), E.copy(), U.copy(), y=y)
    th = E[:-1, 2] + window[:-1, 2]
    A = -qp.A.tocsr()[3 : qp.nE, : qp.nE].toarray()  # rows of e_{t+1}: -A_t on e_t
    heading = np.array([A[3 * t : 3 * t + 2, 3 * t + 2] for t in range(qp.T)])
    v = np.maximum(U[:, 0], qp.v_floor)
    np.testing.assert_allclose(
        heading, scenario.dt * v[:, None] * np.column_stack([-np.sin(th), np.cos(th)]), atol=1e-12
    )
    prob = osqp.OSQP()
    prob.setup(
        qp.P, qp.q, qp.A, qp.l, qp.u, verbose=False, eps_abs=1e-10, eps_rel=1e-10, polishing=True, max_iter=200000
    )
    z = prob.solve(raise_error=True).x
    Ec, Uc, Sc, _ = solve_linearised_qp(scenario, e0, window, E, U, y=y)
    np.testing.assert_allclose(z[: qp.nE + qp.nU], qp.pack(Ec, Uc, Sc)[: qp.nE + qp.nU], atol=2e-5)


def test_figure8_rti_does_not_stall_into_the_small_obstacle():
    """figure8.toml: with the exact Jacobian a stopped plan cannot steer (position does not depend on heading
    at v = 0), so RTI and SQP sat behind the small obstacle while the noise pushed them into it."""
    from mpc.scenario import load_scenario

    sc = load_scenario("figure8")
    s = simulate(sc, make_controller("osqp", sc)).summary()
    assert s["collisions"] == 0 and s["solver_failures"] == 0
    assert s["closed_loop_cost"] < 900  # IPOPT's: 780; before: 1127 (and 2365 with 3 collisions)


@pytest.mark.robust  # IPOPT and SQP closed loops at T = 20 and 40: ~20 s
@pytest.mark.parametrize("T", [20, 40])
def test_quality_against_ipopt_long_horizons(scenario, T):
    sc = with_horizon(scenario, T)
    ipopt = simulate(sc, make_controller("ipopt", sc)).summary()["closed_loop_cost"]
    for name, tol in (("osqp", 0.02), ("osqp-sqp", 0.005)):
        s = simulate(sc, make_controller(name, sc)).summary()
        assert s["collisions"] == 0 and s["solver_failures"] == 0, (name, s["solver_failure_kinds"])
        assert abs(s["closed_loop_cost"] - ipopt) <= tol * ipopt, (name, s["closed_loop_cost"], ipopt)


@pytest.mark.robust  # the nominal-noise scenario files, and five more seeds on the default: ~30 s
def test_rti_and_sqp_are_collision_free_everywhere(scenario):
    # (not the noise_*x files: at 2-3x the noise IPOPT collides too)
    from mpc.scenario import load_scenario

    names = ("circle", "corner", "far_start", "figure8", "long_horizon", "open_field")
    cases = [(load_scenario(n), None) for n in names]
    cases += [(scenario, seed) for seed in range(5)]
    for sc, seed in cases:
        for name in ("osqp", "osqp-sqp"):
            s = simulate(sc, make_controller(name, sc), seed=seed).summary()
            assert s["collisions"] == 0, (sc.name, seed, name)
            assert s["solver_failures"] == 0, (sc.name, seed, name, s["solver_failure_kinds"])


@pytest.mark.robust  # ~3 s
def test_proxqp_solves_every_step_at_long_horizon(scenario):
    """ProxQP reported PROXQP_PRIMAL_INFEASIBLE on these (feasible) QPs at their natural scale (slack penalty
    1e4 in q); the qpsolvers path normalises the objective."""
    if not _installed("proxqp"):
        pytest.skip("proxqp is not installed")
    sc = with_horizon(scenario, 20)
    # the fixed-margin QPs the fix was made on; with the chance constraints (the default) proxqp, at its
    # default tolerance, reports 'not solved' once (step 56, seed 10), a fallback the run survives
    s = simulate(sc, make_controller("qpsolvers:proxqp", sc, risk=None)).summary()
    assert s["solver_failures"] == 0 and s["collisions"] == 0
    s = simulate(sc, make_controller("qpsolvers:proxqp", sc)).summary()
    assert s["solver_failures"] <= 1 and s["collisions"] == 0


# ----------------------------------------------------------------------------- from the command line
def test_cvxpy_solver_and_a_bad_option_from_the_command_line(capsys):
    from mpc.cli import main

    assert main(["run", "--solver", "cvxpy", "--steps", "5", "--no-plot"]) == 0
    capsys.readouterr()
    assert main(["run", "--solver", "osqp", "--opt", "sqp_iters=0", "--steps", "3", "--no-plot"]) == 2
    err = capsys.readouterr().err
    assert "osqp: sqp_iters: must be >= 1, got 0" in err and "Traceback" not in err


def test_qpsolvers_backends_that_take_a_time_limit_are_capped(scenario):
    qpsolvers = pytest.importorskip("qpsolvers")
    from mpc.controllers.budget import BACKEND_SOLVE_CAP_MS
    from mpc.controllers.qp.backends import QpsolversBackend

    qp = LinearisedQP(scenario, 10)
    for solver in sorted(set(qpsolvers.available_solvers) & {"highs", "clarabel", "scs", "proxqp", "daqp"}):
        backend = QpsolversBackend(qp, solver)
        option = QpsolversBackend.TIME_LIMIT_OPTION.get(solver)
        assert backend.settings == ({} if option is None else {option: 1e-3 * BACKEND_SOLVE_CAP_MS}), solver
        if option is not None:  # the user's own limit stands
            assert QpsolversBackend(qp, solver, {option: 5.0}).settings == {option: 5.0}


def test_highs_loop_qp_returns_within_the_cap():
    """A convex QP of the layout (waypoints/0's warm-up) on which HiGHS 1.16's QP solver loops without end:
    with the backend's options it returns (failed, or solved by a HiGHS that does not loop), and its answer,
    where found, is the other solvers' minimum.  Run in a child process, so that a hang fails the test."""
    pytest.importorskip("highspy")
    import subprocess
    import sys

    code = f"""
import numpy as np, qpsolvers
from mpc.controllers.qp import LinearisedQP
from mpc.controllers.qp.backends import QpsolversBackend
from mpc.scenario import Scenario
d = np.load({str(Path(__file__).parent / "data" / "highs_loop_qp.npz")!r})
problem = qpsolvers.Problem(d["P"], d["q"], d["G"], d["h"], d["A"], d["b"], d["lb"], d["ub"])
options = QpsolversBackend(LinearisedQP(Scenario.default(), 10), "highs").settings
found = qpsolvers.solve_problem(problem, solver="highs", verbose=False, **options)
ref = qpsolvers.solve_problem(problem, solver="clarabel", verbose=False)
f = lambda x: 0.5 * x @ d["P"] @ x + d["q"] @ x
print(bool(found.found), f(ref.x), f(found.x) if found.found else float("nan"))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    found, ref, got = out.stdout.split()
    assert float(ref) == pytest.approx(4.20605, abs=1e-3)
    if found == "True":
        assert float(got) == pytest.approx(float(ref), abs=1e-4)
