"""The GPI value as terminal cost (mpc.controllers.terminal): the interpolant against the DP's own
interpolation, finite differences and continuity; the QP's model is PSD; a value table equal to the
quadratic terminal gives today's plans (IPOPT and converged SQP); finite-horizon values on a
non-periodic reference; bad input is refused."""

from __future__ import annotations

import numpy as np
import pytest

from mpc.controllers.terminal import TerminalValue, psd_part
from mpc.errors import OptionError
from mpc.registry import make_controller
from mpc.scenario import Obstacle, Scenario, WaypointReference

from dp.grid import interpolate, preset
from dp.policy import save_policy, solve_policy

GRID = preset("small")
#: the default grid with a fine heading axis: l_T's heading term 1 - cos is not a cubic, so the
#: interpolant reproduces it to O(h^4) (h = 0.09 rad here), its position terms exactly
FINE = preset("default").replace(n_theta=72, cluster_theta=0.0)


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return Scenario.default()


@pytest.fixture(scope="module")
def solved(scenario):
    policy, _ = solve_policy(scenario, GRID)
    return policy, TerminalValue.from_values(policy.value, policy.grid, scenario)


def quadratic_table(scenario: Scenario, grid) -> np.ndarray:
    """``l_T`` on the grid's nodes, one stage: ``(1, n_theta, n_x, n_y)``."""
    cost = make_controller("baseline", scenario).cost
    TH, X, Y = np.meshgrid(grid.theta_axis.nodes, grid.x_axis.nodes, grid.y_axis.nodes, indexing="ij")
    return cost.terminal(np.stack([X, Y, TH], axis=-1))[None]


def random_errors(rng, n, scale=(1.0, 1.0, 3.0)):
    return rng.uniform(-1, 1, size=(n, 3)) * np.array(scale)


# ----------------------------------------------------------------------------- the interpolant
def test_interpolant_matches_the_dp_interpolation_at_the_nodes(solved):
    policy, tv = solved
    g = policy.grid
    TH, X, Y = np.meshgrid(g.theta_axis.nodes, g.x_axis.nodes, g.y_axis.nodes, indexing="ij")
    nodes = np.stack([X, Y, TH], axis=-1)
    bound = max(policy.info["error_bound"], 1e-9)
    axes = (g.theta_axis, g.x_axis, g.y_axis)
    for t in (0, 37, len(policy.value) - 1):
        dp_values = interpolate(policy.value[t].astype(float), axes, nodes[..., [2, 0, 1]])
        assert np.abs(tv.interpolant.evaluate(t, nodes) - dp_values).max() <= bound


def test_interpolant_stays_near_the_multilinear_one_between_nodes(solved):
    # both interpolate the same nodes; between them they differ by the curvature over a cell, at most
    # the node values' range over that cell
    policy, tv = solved
    g = policy.grid
    rng = np.random.default_rng(0)
    e = random_errors(rng, 500, (1.1, 1.1, np.pi))
    axes = (g.theta_axis, g.x_axis, g.y_axis)
    lin = interpolate(policy.value[10].astype(float), axes, e[:, [2, 0, 1]])
    spread = np.ptp(policy.value[10])
    assert np.abs(tv.interpolant.evaluate(10, e) - lin).max() < 0.25 * spread


def test_gradient_and_hessian_match_finite_differences(solved):
    _, tv = solved
    rng = np.random.default_rng(1)
    points = np.vstack([random_errors(rng, 12), [[1.6, -0.3, 0.2], [-2.0, 2.5, -3.0], [0.1, 0.05, 3.1]]])
    h = 1e-6
    for e in points:
        v, g, H = tv.derivatives(7, e)
        for i in range(3):
            d = np.zeros(3)
            d[i] = h
            fd = (tv.value(7, e + d) - tv.value(7, e - d)) / (2 * h)
            fdH = (tv.derivatives(7, e + d)[1] - tv.derivatives(7, e - d)[1]) / (2 * h)
            assert fd == pytest.approx(g[i], rel=1e-5, abs=1e-5)
            assert fdH == pytest.approx(H[i], rel=1e-4, abs=1e-3)


def test_batch_and_point_evaluation_agree(solved):
    _, tv = solved
    e = random_errors(np.random.default_rng(2), 50, (3.0, 3.0, 7.0))
    v, g, H = tv.interpolant.evaluate(3, e, order=2)
    for i in range(len(e)):
        vi, gi, Hi = tv.derivatives(3, e[i])
        assert vi == pytest.approx(v[i], abs=1e-9)
        np.testing.assert_allclose(gi, g[i], atol=1e-8)
        np.testing.assert_allclose(Hi, H[i], atol=1e-7)
    # at_stage (the QP's merit and the candidates' choice): one error by the point path, a batch by the other
    V = tv.at_stage(3)
    np.testing.assert_allclose(V(e), v, rtol=0, atol=0)
    np.testing.assert_allclose([V(ei) for ei in e], v, atol=1e-9)


def test_interpolant_is_c1_across_cell_faces_and_periodic_in_heading(solved):
    policy, tv = solved
    g = policy.grid
    x_face, th_face = g.x_axis.nodes[9], g.theta_axis.nodes[4]
    for e_lo, e_hi in (
        ([x_face - 1e-9, 0.2, 0.3], [x_face + 1e-9, 0.2, 0.3]),
        ([0.1, 0.2, th_face - 1e-9], [0.1, 0.2, th_face + 1e-9]),
        ([0.1, 0.2, np.pi - 1e-9], [0.1, 0.2, -np.pi + 1e-9]),
        ([g.xy_max - 1e-9, 0.2, 0.3], [g.xy_max + 1e-9, 0.2, 0.3]),
    ):  # the grid's edge
        v0, g0, _ = tv.derivatives(5, np.array(e_lo))
        v1, g1, _ = tv.derivatives(5, np.array(e_hi))
        assert v0 == pytest.approx(v1, abs=1e-5)
        np.testing.assert_allclose(g0, g1, atol=1e-4)
    assert tv.value(5, [0.1, 0.2, 0.3]) == pytest.approx(tv.value(5, [0.1, 0.2, 0.3 + 2 * np.pi]), abs=1e-9)


def test_extension_beyond_the_grid_grows_quadratically(solved, scenario):
    policy, tv = solved
    L, a = policy.grid.xy_max, scenario.cost.Q[0][0]
    d = np.array([0.5, 1.0, 2.0])
    v = np.array([tv.value(0, [L + di, 0.1, 0.0]) for di in d])
    edge, slope = tv.value(0, [L, 0.1, 0.0]), tv.derivatives(0, [L, 0.1, 0.0])[1][0]
    assert slope >= 0
    np.testing.assert_allclose(v, edge + slope * d + a * d**2, rtol=1e-9)


# ----------------------------------------------------------------------------- the QP model
def test_quadratic_model_hessian_is_psd(solved):
    _, tv = solved
    rng = np.random.default_rng(3)
    for e in random_errors(rng, 40, (1.5, 1.5, np.pi)):
        _, _, H = tv.quadratic_model(11, e)
        assert np.linalg.eigvalsh(H).min() >= -1e-9
    H = np.array([[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, -3.0]])
    P = psd_part(H)  # eigenvalues 3, -1, -3: only 3 survives
    np.testing.assert_allclose(np.linalg.eigvalsh(P), [0.0, 0.0, 3.0], atol=1e-12)


def test_qp_terminal_block_uses_the_model(scenario):
    tv = TerminalValue.from_values(quadratic_table(scenario, GRID), GRID, scenario)
    c = make_controller("osqp", scenario, terminal="gpi", policy=tv)
    c(0, np.array(scenario.start))
    qp = c.qp
    P_full, _, _, _, _ = qp.matrices()
    iT = slice(3 * qp.T, 3 * qp.T + 3)
    block = P_full[iT, iT].toarray()
    assert np.linalg.eigvalsh(block).min() > 0
    E = qp.unpack(c._z)[0]
    _, _, H = tv.quadratic_model(tv.stage(0), E[-1])
    # gamma^T H+ plus the heading proximal term; the nominal was the plan before this QP, so compare loosely
    assert np.abs(block - H - np.diag([0, 0, 2 * 1e-3])).max() < 0.5


def test_reused_controller_with_the_value_repeats_a_fresh_run(scenario, solved):
    # ConvexMPC.reset sets its solvers up afresh; with V the set-up's terminal stage is a fresh one's too
    from mpc.simulate import simulate

    _, tv = solved
    sc = scenario.replace(steps=25)
    reused = make_controller("osqp", sc, terminal="gpi", policy=tv)
    simulate(sc.replace(noise={"seed": 3}), reused)
    again = simulate(sc, reused)
    fresh = simulate(sc, make_controller("osqp", sc, terminal="gpi", policy=tv))
    np.testing.assert_array_equal(again.states, fresh.states)


# ----------------------------------------------------------------------------- plans equal today's
def test_quadratic_value_table_gives_todays_ipopt_plans(scenario):
    tv = TerminalValue.from_values(quadratic_table(scenario, FINE), FINE, scenario)
    today = make_controller("ipopt", scenario)
    with_v = make_controller("ipopt", scenario, terminal="gpi", policy=tv)
    rng = np.random.default_rng(4)
    for k in (0, 30, 56):
        x = scenario.reference_at(k) + rng.normal(scale=[0.1, 0.1, 0.1])
        today.reset()
        with_v.reset()
        a, b = today(k, x), with_v(k, x)
        assert a.ok and b.ok
        np.testing.assert_allclose(b.plan, a.plan, atol=5e-4)


def test_ipopts_derivative_functions_match_the_callbacks_derivatives(scenario, solved):
    """IPOPT's NLP with V: its own gradient and Lagrangian Hessian functions (the tracking part by CasADi, V's
    3x3 block from the callbacks) against the MX path's automatic derivatives through the callbacks, and the
    gradient against central differences of the objective, at a random point."""
    import casadi as ca

    from mpc.controllers.nlp import TrackingNLP

    _, tv = solved
    sx = TrackingNLP(scenario, scenario.cost.horizon, terminal_value=tv, derivative_functions=True)
    mx = TrackingNLP(scenario, scenario.cost.horizon, terminal_value=tv)
    rng = np.random.default_rng(7)
    n, m = sx.x.shape[0], sx.g.shape[0]
    x = rng.normal(scale=0.2, size=n)
    p = np.concatenate([np.zeros(3), np.ravel(scenario.reference_window(5, sx.T + 1)), [9.0]])
    lam_f, lam_g = 0.7, rng.normal(size=m)
    f_sx, g_sx = sx.solver_functions["grad_f"](x, p)
    H_sx = sx.solver_functions["hess_lag"](x, p, lam_f, lam_g)
    f_mx = ca.Function("f", [mx.x, mx.p], [mx.f])
    grad_mx = ca.Function("g", [mx.x, mx.p], [ca.gradient(mx.f, mx.x)])
    lag = lam_f * mx.f + ca.dot(ca.DM(lam_g), mx.g)
    H_mx = ca.Function("h", [mx.x, mx.p], [ca.triu(ca.hessian(lag, mx.x)[0])])(x, p)
    assert float(f_sx) == pytest.approx(float(f_mx(x, p)), rel=1e-12)
    np.testing.assert_allclose(np.asarray(g_sx).ravel(), np.asarray(grad_mx(x, p)).ravel(), rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(np.asarray(ca.densify(H_sx)), np.asarray(ca.densify(H_mx)), rtol=1e-9, atol=1e-9)
    h, fd = 1e-6, np.empty(n)
    for i in range(n):
        d = np.zeros(n)
        d[i] = h
        fd[i] = (float(f_mx(x + d, p)) - float(f_mx(x - d, p))) / (2 * h)
    np.testing.assert_allclose(np.asarray(g_sx).ravel(), fd, rtol=1e-5, atol=1e-4)


def test_ipopt_and_fatrop_with_the_value_keep_their_plans(scenario, solved):
    """The two ways V enters the NLP (IPOPT's derivative functions, fatrop's MX graph) solve the same
    problem: IPOPT on either gives the same plan."""
    import dataclasses

    _, tv = solved
    c = make_controller("ipopt", scenario, candidates=False, terminal="gpi", policy=tv)
    assert c.problem.solver_functions
    mx = dataclasses.replace(c.problem, derivative_functions=False)
    x = scenario.reference_at(12) + np.array([0.2, -0.1, 0.15])
    a = c(12, x)
    c.reset()
    c.problem, c.solver = mx, c._solver_variant("cec_mx", mx)
    b = c(12, x)
    assert a.ok and b.ok
    np.testing.assert_allclose(a.plan, b.plan, atol=1e-8)


def test_buffered_callbacks_equal_the_interpolant(solved):
    """The callbacks' raw-buffer evaluation (inside an SX function) returns the interpolant's point values."""
    import casadi as ca

    _, tv = solved
    value, gradient, hessian = tv.casadi_callbacks()
    e, st = ca.SX.sym("e", 3), ca.SX.sym("s")
    f = ca.Function("f", [e, st], [value(e, st), gradient(e, st), hessian(e, st)])
    for point in random_errors(np.random.default_rng(2), 5, scale=(0.5, 0.5, 3.0)):
        v, g, H = (np.asarray(out) for out in f(point, 4.0))
        v0, g0, H0 = tv.derivatives(4, point)
        assert v.item() == v0
        np.testing.assert_array_equal(g.ravel(), g0)
        np.testing.assert_array_equal(H, H0)


class FailingSolver:
    """A solver that solves but reports IPOPT's iteration limit (what the value's solve met from far starts)."""

    def __init__(self, solver):
        self.solver = solver

    def __call__(self, **args):
        return self.solver(**args)

    def stats(self):
        return {"return_status": "Maximum_Iterations_Exceeded", "iter_count": 100, "success": False}


def test_a_failed_solve_with_the_value_is_solved_again_with_l_t(scenario, solved):
    """terminal=gpi: when the value's solve fails, the step is solved with l_T (today's NLP, from the same
    guess), applied, and marked; the next step's solve with the value starts from it."""
    today = make_controller("ipopt", scenario, candidates=False)
    with_v = make_controller("ipopt", scenario, candidates=False, terminal="gpi", policy=solved[1])
    working = with_v.solver
    with_v.solver = FailingSolver(working)
    x = scenario.reference_at(0) + np.array([0.3, -0.2, 0.2])
    a, b = today(0, x), with_v(0, x)
    assert a.ok and b.ok and b.status.endswith("; solved with l_T")
    np.testing.assert_allclose(b.plan, a.plan, atol=1e-9)
    with_v.solver = working
    c = with_v(1, x + np.array([0.25, 0.0, 0.0]))
    assert c.ok and c.status == "Solve_Succeeded"


def test_quadratic_value_table_gives_todays_converged_sqp_plans(scenario):
    tv = TerminalValue.from_values(quadratic_table(scenario, FINE), FINE, scenario)
    opts = dict(sqp_iters=30, sqp_tol=1e-9, eps_abs=1e-9, eps_rel=1e-9, polish=True)
    today = make_controller("osqp-sqp", scenario, **opts)
    with_v = make_controller("osqp-sqp", scenario, terminal="gpi", policy=tv, **opts)
    x = scenario.reference_at(30) + np.array([0.1, -0.1, 0.1])
    a, b = today(30, x), with_v(30, x)
    assert a.ok and b.ok
    np.testing.assert_allclose(b.plan, a.plan, atol=5e-4)


# ----------------------------------------------------------------------------- bad input
def test_terminal_option_is_checked(scenario):
    with pytest.raises(OptionError, match="terminal: must be one of"):
        make_controller("osqp", scenario, terminal="cubic")


def test_cvxpy_backend_refuses_the_value(scenario, solved):
    with pytest.raises(OptionError, match="cvxpy"):
        make_controller("osqp", scenario, terminal="gpi", policy=solved[1], backend="cvxpy")


def test_policy_of_another_scenario_is_refused(scenario, solved, tmp_path):
    from dp.policy import save_policy

    policy, _ = solved
    path = save_policy(policy, tmp_path / "p.npz")
    noisier = scenario.replace(noise={"std": [0.08, 0.08, 0.008]})
    with pytest.raises(OptionError, match="another scenario"):
        make_controller("osqp", noisier, terminal="gpi", policy=str(path))


def test_cli_refuses_a_foreign_policy_in_one_line(solved, tmp_path, capsys):
    from mpc.cli import main

    from dp.policy import save_policy

    path = save_policy(solved[0], tmp_path / "p.npz")
    rc = main(
        [
            "run",
            "--solver",
            "osqp",
            "--terminal",
            "gpi",
            "--opt",
            f"policy={path}",
            "--Q",
            "20",
            "--steps",
            "2",
        ]
    )
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "another scenario" in err


# ----------------------------------------------------------------------------- finite horizons
def waypoint_path(steps: int = 14) -> Scenario:
    """A short L-shaped waypoint path (not periodic) with a disc beside its straight."""
    pts = [(-1.2 + 0.3 * i, -1.0) for i in range(8)] + [(0.9, -1.0 + 0.3 * i) for i in range(1, 7)]
    return Scenario.default().replace(
        name="wp-terminal",
        reference=WaypointReference(points=tuple(pts)),
        steps=steps,
        start=(-1.3, -0.9, 0.0),
        obstacles=(Obstacle((-0.3, -0.75), 0.15),),
    )


@pytest.fixture(scope="module")
def finite(tmp_path_factory):
    sc = waypoint_path()
    policy, _ = solve_policy(sc, GRID)
    path = save_policy(policy, tmp_path_factory.mktemp("finite") / "wp.npz")
    return sc, policy, path, TerminalValue.from_policy(policy, sc)


def test_finite_horizon_interpolant_matches_the_stage_values_at_the_nodes(finite):
    sc, policy, _, tv = finite
    assert not policy.horizon.periodic and policy.value.shape[0] == sc.steps + 1 and not tv.periodic
    g = policy.grid
    TH, X, Y = np.meshgrid(g.theta_axis.nodes, g.x_axis.nodes, g.y_axis.nodes, indexing="ij")
    nodes = np.stack([X, Y, TH], axis=-1)
    bound = max(policy.info["error_bound"], 1e-9)  # 0: one backward sweep is exact
    axes = (g.theta_axis, g.x_axis, g.y_axis)
    for s in (0, 5, sc.steps - 1, sc.steps):  # the last one is V_N, the terminal cost
        ours = tv.interpolant.evaluate(s, nodes)
        tol = bound + 1e-6 * np.abs(policy.value[s]).max()
        assert np.abs(ours - policy.value[s]).max() <= tol
        dp_values = interpolate(policy.value[s].astype(float), axes, nodes[..., [2, 0, 1]])
        assert np.abs(ours - dp_values).max() <= tol
    # V_N is l_T, plus the collision penalty where the node is not clear: nowhere else
    extra = tv.interpolant.evaluate(sc.steps, nodes) - quadratic_table(sc, g)[0]
    penalty = policy.model.collision_penalty
    assert np.all(np.isclose(extra, 0.0, atol=1e-3) | np.isclose(extra, penalty, rtol=1e-5))
    assert np.isclose(extra, 0.0, atol=1e-3).mean() > 0.5


def test_finite_horizon_stage_is_k_plus_T_saturated_at_the_run_end(finite):
    sc, _, _, tv = finite
    T, N = sc.cost.horizon, sc.steps
    assert [tv.stage(k) for k in range(N)] == [min(k + T, N) for k in range(N)]
    assert tv.stage(N - T) == N and tv.stage(N + 5) == N and tv.stage(0) == T


@pytest.mark.parametrize("solver", ["ipopt", "osqp"])
def test_cecs_with_finite_horizon_values_run_a_waypoint_path(finite, solver):
    from mpc.simulate import simulate

    sc, _, path, _ = finite
    c = make_controller(solver, sc, terminal="gpi", policy=str(path))
    assert not c.terminal_value.periodic and c.terminal_value.stage(sc.steps - 1) == sc.steps
    summary = simulate(sc, c).summary()
    assert summary["solver_failures"] == 0, summary["solver_failure_kinds"]
    assert summary["collisions"] == 0


def test_finite_horizon_policy_of_another_run_length_is_refused(finite):
    sc, _, path, _ = finite
    with pytest.raises(OptionError, match="finite horizon of 14 steps"):
        make_controller("osqp", sc.replace(steps=20), terminal="gpi", policy=str(path))
