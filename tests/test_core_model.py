"""Reference, dynamics, cost and metrics against the problem statement's formulas (docs/problem.md) and
independent computations."""

import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mpc.cost import TrackingCost
from mpc.dynamics import error_step, unicycle_jacobians, unicycle_step
from mpc.geometry import tangent_halfspaces, wrap_angle
from mpc.metrics import compute_metrics, final_error
from mpc.scenario import Scenario


def problem_md_reference(k):
    """The formulas of docs/problem.md, typed in independently of mpc.scenario."""
    dt, a = 0.5, 2 * math.pi / 50
    b, A, B, delta = 3 * a, 2.0, 2.0, math.pi / 2
    k = np.asarray(k) % 100
    return (
        A * np.sin(a * k * dt + delta),
        B * np.sin(b * k * dt),
        np.arctan2(B * b * np.cos(b * k * dt), A * a * np.cos(a * k * dt + delta)),
    )


def test_default_scenario_is_problem_md(default_scenario):
    sc = default_scenario
    assert (sc.dt, sc.steps) == (0.5, 240)
    assert sc.start == (1.5, 0.0, math.pi / 2)
    assert sc.limits.v == (0.0, 1.0) and sc.limits.w == (-1.0, 1.0)
    assert sc.limits.workspace == (-3.0, 3.0, -3.0, 3.0)
    assert [(o.center, o.radius) for o in sc.obstacles] == [((-2.0, -2.0), 0.5), ((1.0, 2.0), 0.5)]
    assert sc.noise.std == (0.04, 0.04, 0.004) and sc.noise.seed == 10
    c = sc.cost
    assert (c.Q, c.q, c.R, c.gamma, c.horizon) == (((10.0, 0.0), (0.0, 10.0)), 10.0, ((5.0, 0.0), (0.0, 5.0)), 1.0, 10)


def test_lissajous_matches_formula_and_facts(default_scenario):
    k = np.arange(241)
    r = default_scenario.reference_at(k)
    rx, ry, alpha = problem_md_reference(k)
    np.testing.assert_allclose(r[:, 0], rx, atol=1e-12)
    np.testing.assert_allclose(r[:, 1], ry, atol=1e-12)
    np.testing.assert_allclose(wrap_angle(r[:, 2] - alpha), 0, atol=1e-12)
    np.testing.assert_allclose(default_scenario.reference_at(k + 100), r, atol=1e-12)  # period 100
    speed = np.linalg.norm(np.diff(r[:, :2], axis=0), axis=1)
    assert speed.max() == pytest.approx(0.39, abs=0.005)
    turn = np.abs(wrap_angle(np.diff(r[:, 2]))) / default_scenario.dt
    assert turn.max() == pytest.approx(1.97, abs=0.01)
    assert (default_scenario.clearance(r[:, :2]) < 0).sum() == 12


def test_reference_window_is_continuous(default_scenario):
    for k in range(0, 100, 7):
        w = default_scenario.reference_window(k, 30)
        assert np.abs(np.diff(w[:, 2])).max() < 1.0
        raw = default_scenario.reference_at(np.arange(k, k + 30))
        np.testing.assert_allclose(wrap_angle(w[:, 2] - raw[:, 2]), 0, atol=1e-12)


def test_waypoint_reference_headings_and_hold():
    sc = Scenario.default().replace(
        reference=__import__("mpc.scenario", fromlist=["x"]).WaypointReference(points=((0, 0), (1, 0), (1, 1))),
        obstacles=(),
        start=(0.0, 0.0, 0.0),
    )
    r = sc.reference_at(np.arange(5))
    np.testing.assert_allclose(r[:, :2], [[0, 0], [1, 0], [1, 1], [1, 1], [1, 1]])
    np.testing.assert_allclose(r[:, 2], [0, np.pi / 2, np.pi / 2, np.pi / 2, np.pi / 2])


def test_error_dynamics_agree_with_state_simulation(default_scenario):
    sc = default_scenario
    rng = np.random.default_rng(0)
    x = np.array(sc.start)
    for k in range(200):
        u = rng.uniform(sc.limits.u_min, sc.limits.u_max)
        r_now, r_next = sc.reference_at(k), sc.reference_at(k + 1)
        e = sc.error(x, k)
        x = unicycle_step(x, u, sc.dt)
        # the error dynamics exactly as docs/problem.md writes them
        th = e[2] + r_now[2]
        e_md = e + sc.dt * np.array([np.cos(th) * u[0], np.sin(th) * u[0], u[1]]) + (r_now - r_next)
        e_next = error_step(e, u, r_now, r_next, sc.dt)
        np.testing.assert_allclose(e_next[:2], sc.error(x, k + 1)[:2], atol=1e-12)
        np.testing.assert_allclose(wrap_angle(e_next[2] - sc.error(x, k + 1)[2]), 0, atol=1e-12)
        np.testing.assert_allclose(wrap_angle(e_md - e_next), 0, atol=1e-12)


def test_jacobians_match_finite_differences():
    rng = np.random.default_rng(1)
    x, u, dt, h = rng.normal(size=(20, 3)), rng.uniform(0, 1, size=(20, 2)), 0.5, 1e-6
    A, B = unicycle_jacobians(x, u, dt)
    for i in range(3):
        d = h * np.eye(3)[i]
        fd = (unicycle_step(x + d, u, dt) - unicycle_step(x - d, u, dt)) / (2 * h)
        np.testing.assert_allclose(fd, A[..., :, i], atol=1e-7)
    for i in range(2):
        d = h * np.eye(2)[i]
        fd = (unicycle_step(x, u + d, dt) - unicycle_step(x, u - d, dt)) / (2 * h)
        np.testing.assert_allclose(fd, B[..., :, i], atol=1e-7)


def test_cost_is_one_definition_for_numpy_casadi_and_least_squares():
    cost = TrackingCost(Q=((10.0, 2.0), (2.0, 7.0)), q=3.0, R=((5.0, -1.0), (-1.0, 4.0)))
    rng = np.random.default_rng(2)
    e, u = rng.normal(size=(50, 3)) * 2, rng.normal(size=(50, 2))
    Qm, Rm = np.array(cost.Q), np.array(cost.R)
    direct = (
        np.einsum("ni,ij,nj->n", e[:, :2], Qm, e[:, :2])
        + 3 * (1 - np.cos(e[:, 2])) ** 2
        + np.einsum("ni,ij,nj->n", u, Rm, u)
    )
    np.testing.assert_allclose(cost.stage(e, u), direct)
    np.testing.assert_allclose((cost.stage_residual(e, u) ** 2).sum(-1), direct)
    term = np.einsum("ni,ij,nj->n", e[:, :2], Qm, e[:, :2]) + 3 * (1 - np.cos(e[:, 2]))
    np.testing.assert_allclose(cost.terminal(e), term)
    np.testing.assert_allclose((cost.terminal_residual(e) ** 2).sum(-1), term)
    es, us = ca.SX.sym("e", 3), ca.SX.sym("u", 2)
    f = ca.Function("l", [es, us], [cost.stage(es, us)])
    np.testing.assert_allclose([float(f(e[i], u[i])) for i in range(5)], direct[:5])
    # residual Jacobians by finite differences
    h = 1e-6
    J = cost.stage_residual_jacobian(e)
    z = np.hstack([e, u])
    for i in range(5):
        d = h * np.eye(5)[i]
        fd = (
            cost.stage_residual((z + d)[:, :3], (z + d)[:, 3:]) - cost.stage_residual((z - d)[:, :3], (z - d)[:, 3:])
        ) / (2 * h)
        np.testing.assert_allclose(fd, J[..., :, i], atol=1e-6)
    JT = cost.terminal_residual_jacobian(e)
    for i in range(3):
        d = h * np.eye(3)[i]
        fd = (cost.terminal_residual(e + d) - cost.terminal_residual(e - d)) / (2 * h)
        np.testing.assert_allclose(fd, JT[..., :, i], atol=1e-6)


@given(st.floats(-1e6, 1e6, allow_nan=False))
def test_wrap_angle_is_idempotent_and_in_range(a):
    w = wrap_angle(a)
    assert -np.pi <= w < np.pi
    assert wrap_angle(w) == pytest.approx(w, abs=1e-9)
    assert np.cos(w) == pytest.approx(np.cos(a), abs=1e-6)


@settings(max_examples=200)
@given(st.floats(-3, 3), st.floats(-3, 3), st.floats(-3, 3), st.floats(-3, 3), st.floats(0.1, 1.0))
def test_tangent_halfspace_is_conservative(nx, ny, px, py, radius):
    c = np.array([[0.3, -0.2]])
    a, b = tangent_halfspaces(np.array([[nx, ny]]), c, np.array([radius]))
    if a[0, 0] @ np.array([px, py]) >= b[0, 0]:
        assert np.linalg.norm(np.array([px, py]) - c[0]) >= radius - 1e-9


def test_perfect_tracker_scores_88_8(default_scenario):
    sc = default_scenario
    refs = sc.reference_at(np.arange(sc.steps + 1))
    m = compute_metrics(sc, refs.copy(), refs, np.zeros((sc.steps, 2)))
    assert m["final_error"] == pytest.approx(88.8, abs=0.05)
    assert m["rms_position_error"] == 0.0
    # lagging one step behind scores zero on the course's figure
    lag = np.vstack([refs[:1], refs[:-1]])
    assert final_error(lag, refs) == pytest.approx(0.0, abs=1e-12)


def test_metrics_on_hand_made_trajectory(default_scenario):
    sc = default_scenario.replace(steps=4)
    refs = sc.reference_at(np.arange(5))
    states = refs.copy()
    states[1:, 0] += np.array([0.1, 0.2, 0.3, 0.4])
    states[3, :2] = [-2.0, -2.0]  # inside an obstacle
    m = compute_metrics(sc, states, refs, np.zeros((4, 2)))
    pos = np.linalg.norm(states[1:, :2] - refs[1:, :2], axis=1)
    assert m["rms_position_error"] == pytest.approx(np.sqrt(np.mean(pos**2)))
    assert m["collisions"] == 1
    assert m["min_clearance"] == pytest.approx(-0.5)
    expected = (
        10 * (0.1**2 + 0.2**2)
        + 10 * np.sum((states[3, :2] - refs[3, :2]) ** 2)
        + 10 * (1 - np.cos(wrap_angle(states[3, 2] - refs[3, 2]))) ** 2
    )
    assert m["closed_loop_cost"] == pytest.approx(expected)
