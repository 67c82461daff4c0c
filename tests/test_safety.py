"""dp.safety: the failure probability on the GPI grid, against an exhaustive evaluation and against Monte Carlo."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from mpc import Scenario
from mpc.scenario import LissajousReference, Noise, Obstacle

from dp.grid import GridSpec, preset
from dp.policy import load_policy, save_policy, solve_policy
from dp.safety import (
    GridRisk,
    RiskMDP,
    finite_risk,
    horizon_gamma,
    risk_mdp,
    solve_risk,
    stored_risk,
)
from dp.solvers import solve

from lab.studies.montecarlo import chain_runs, wilson
from lab.studies.shield import calibration, calibration_states


def still_scenario(dt: float = 0.05) -> Scenario:
    """A reference that stands still (a Lissajous curve whose period is one step: one stage), a disc beside it."""
    f = 2 * math.pi / dt
    return Scenario.default().replace(
        dt=dt,
        steps=20,
        start=(0.0, 0.0, 0.0),
        reference=LissajousReference(amplitude=(0.5, 0.5), frequency=(f, f), phase=(0.0, 0.0), period_steps=1),
        obstacles=(Obstacle(center=(0.3, 0.1), radius=0.15),),
        noise=Noise(std=(0.1, 0.1, 0.3)),
    )


#: 2 x 2 x 2 nodes, 2 x 2 controls: 4^8 stationary policies, few enough to evaluate every one
TINY = GridSpec(n_x=2, n_y=2, n_theta=2, xy_max=0.3, n_v=2, n_w=2)


def dense_model(model: RiskMDP, t: int):
    """``P[s, a, s']`` and ``p_fail[s, a]`` of stage ``t``, states ``(th, x, y)`` and controls ``(v, w)`` flattened."""
    Rth, Rx, Ry = model.transition_rows(t)
    P = np.einsum("awb,avxc,avyd->axyvwbcd", Rth, Rx, Ry)
    nth, nx, ny = model.stage_shape
    nv, nw = model.mdp.grid.n_v, model.mdp.grid.n_w
    n, m = nth * nx * ny, nv * nw
    pf = np.broadcast_to(model.p_fail(t).transpose(0, 2, 3, 1)[..., None], (nth, nx, ny, nv, nw))
    return P.reshape(n, m, n), pf.reshape(n, m).astype(np.float64)


def test_the_fixed_point_is_the_least_over_every_stationary_policy():
    sc = still_scenario()
    model = RiskMDP(risk_mdp(sc, TINY, dtype=np.float64), horizon_gamma(5))
    P, pf = dense_model(model, 0)
    n, m = pf.shape
    assert model.n_stages == 1 and ((pf > 0.001) & (pf < 0.5)).sum() >= 6  # one stage; risks to weigh
    # every one of the m^n stationary policies, evaluated exactly: F = p + (1 - p) gamma P F
    pols = np.array(list(itertools.product(range(m), repeat=n)))  # (m^n, n)
    rows = np.arange(n)
    Pp, pp = P[rows, pols], pf[rows, pols]  # (m^n, n, n), (m^n, n)
    A = np.eye(n) - model.gamma * (1.0 - pp)[..., None] * Pp
    F_all = np.linalg.solve(A, pp[..., None])[..., 0]
    exhaustive = F_all.min(axis=0)
    res = solve(model, "vi", tol=1e-10, max_iter=2000)
    np.testing.assert_allclose(res.value[0].reshape(-1), exhaustive, atol=1e-9)
    assert exhaustive.min() < 0.01 and exhaustive.max() > 0.3
    # the recursion's safest grid policy is one of the minimisers, state by state
    chosen = F_all[np.all(pols == res.policy[0].reshape(-1), axis=1)][0]
    np.testing.assert_allclose(chosen, exhaustive, atol=1e-9)


def test_one_step_is_the_least_contact_probability_and_finite_layers_grow():
    sc = still_scenario()
    model = RiskMDP(risk_mdp(sc, TINY, dtype=np.float64), 1.0)
    p = model.p_fail(0).min(axis=1)  # over the speeds; p does not depend on the turn rate
    np.testing.assert_allclose(finite_risk(model, 1)[0], p)
    F2, F3 = finite_risk(model, 2)[0], finite_risk(model, 3)[0]
    assert np.all(p - 1e-12 <= F2) and np.all(F3 >= F2 - 1e-12) and np.all(F3 <= 1.0)


def test_the_recursion_agrees_with_its_own_chain_by_monte_carlo():
    """10,000 runs of the grid chain under the safest grid policy (nodes drawn from the transition rows, geometric
    lengths of mean H): the hit frequency is within the Monte Carlo interval of F, from a few states."""
    sc = still_scenario()
    grid = GridSpec(n_x=5, n_y=5, n_theta=4, xy_max=0.4, n_v=3, n_w=3)
    model = RiskMDP(risk_mdp(sc, grid, dtype=np.float64), horizon_gamma(8))
    res = solve(model, "vi", tol=1e-9, max_iter=2000)
    F = res.value[0]
    rng = np.random.default_rng(1)
    nodes = [(0, 2, 2), (1, 3, 2), (2, 1, 3), (3, 2, 0)]
    for node in nodes:
        hits, n = chain_runs(model, res.policy, 0, node, 10_000, rng)
        lo, hi = wilson(hits, n)
        assert lo <= F[node] <= hi, (node, hits / n, float(F[node]))
    assert len({round(float(F[n]), 2) for n in nodes}) >= 3  # states of different risk


@pytest.fixture(scope="module")
def small():
    sc = Scenario.default()
    pol, _ = solve_policy(sc, preset("small"))
    table, res = solve_risk(sc, pol, 10)
    pol.risks[10] = table
    return sc, pol, GridRisk(sc, pol, table)


def test_the_table_is_a_probability_saved_with_the_policy(small, tmp_path):
    sc, pol, risk = small
    F = pol.risks[10].value
    assert F.shape == pol.value.shape and F.dtype == np.float32 and F.min() >= 0.0 and F.max() <= 1.0
    assert pol.risks[10].info["converged"] and pol.risks[10].info["error_bound"] <= 1e-4
    back = load_policy(save_policy(pol, tmp_path / "p.npz"), sc)
    np.testing.assert_array_equal(back.risks[10].value, F)
    assert stored_risk(back, 10) is not None and stored_risk(back, 20) is None
    pol.risks, keep = {}, pol.risks
    try:  # a file without F is still read
        assert load_policy(save_policy(pol, tmp_path / "q.npz"), sc).risks == {}
    finally:
        pol.risks = keep


def test_the_compiled_q_is_the_numpy_one(small):
    sc, _, risk = small
    rng = np.random.default_rng(3)
    for _ in range(30):
        k = int(rng.integers(0, 240))
        x = np.array([*rng.uniform(-3.2, 3.2, 2), rng.uniform(-math.pi, math.pi)])
        U = np.vstack([risk.controls, rng.uniform([0, -1], [1, 1], (5, 2))])
        np.testing.assert_allclose(risk.q(k, x, U), risk.q_reference(k, x, U), rtol=1e-12, atol=1e-12)
    # off the grid's position axes: a failure
    far = np.array([*(sc.reference_at(0)[:2] + 2.0), 0.0])
    assert np.all(risk.q(0, far, risk.controls) == 1.0)


@pytest.mark.slow
def test_continuous_runs_of_the_safest_policy_fail_no_more_often_than_F_says(small):
    """The continuous closed loop (the scenario's own noise, the safest policy of Q_F) from states near a disc on
    the path, chosen by F alone: F is an upper bound of the observed frequency (within its Monte Carlo interval),
    and not a loose one where it is large (the small grid's interpolation is coarse; the default grid's
    calibration is the results page's figure)."""
    sc, _, risk = small
    k = 54  # the reference runs into the disc at (-2, -2) here
    states = calibration_states(risk, k, lo=1e-2, hi=0.5, count=4)
    assert len(states) == 4
    rows = calibration(risk, k, states, 1000, seed=5)
    for row in rows:
        assert row["lo"] <= row["F"], row
    top = max(rows, key=lambda r: r["F"])
    assert top["F"] > 0.2 and top["hi"] >= top["F"] / 3
