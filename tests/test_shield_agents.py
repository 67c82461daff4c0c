"""The shield's agent term: the disc law against scipy, the probability of meeting an agent against Monte Carlo of the
forecast's own model, the filter stopping for a walker and leaving the rest alone, and its options."""

from __future__ import annotations

import numpy as np
import pytest

from mpc import Scenario, make_controller, simulate
from mpc.agents import AgentSnapshot, ConstantVelocity, Crowd, Mover, Walker
from mpc.controllers.shield import Shield, ShieldOptions, agent_predictor
from mpc.errors import OptionError

from dp.agent_risk import AgentTerm, DiscLaw, exact_law
from dp.grid import preset
from dp.policy import solve_policy
from dp.safety import GridRisk, solve_risk

SC = Scenario.default()


def snapshot(positions, velocities, radius=0.3):
    n = len(positions)
    return AgentSnapshot(
        0.0, np.array(positions, float), np.array(velocities, float), np.full(n, radius), np.zeros(n, bool)
    )


def test_the_tabled_disc_law_is_the_non_central_chi_square():
    law = DiscLaw()
    rng = np.random.default_rng(0)
    r, s = np.array([0.3, 0.3, 0.45]), np.array([0.05, 0.2, 0.11])
    d = rng.uniform(0, 1.5, (500, 3))
    got = law(d, r, s)
    want = np.column_stack([exact_law(d[:, g], r[g], s[g]) for g in range(3)])
    assert np.abs(got - want).max() <= 1e-6
    assert law(np.array([[0.1, 0.5]]), np.array([0.3, 0.3]), np.array([0.0, 0.0])).tolist() == [[1.0, 0.0]]


CV = ConstantVelocity()


def monte_carlo(x, U, snap, steps, n, rng, model=CV):
    """The frequency of a contact at a checkpoint, sampling the forecast's own model: each agent at ``p + v tau +
    e0 + dv tau + da tau^2 / 2`` (``e0, dv, da`` normal of std ``std0, drift, turn``), the robot's noise a random walk
    of the scenario's, a quarter of a step's at a midpoint (``w_l / 2``)."""
    term = AgentTerm(SC, steps)
    path = term.path(x, U)  # (m, 2L, 2)
    J = 2 * steps
    tau = 0.5 * SC.dt * np.arange(1, J + 1)
    sig = SC.noise.std[0]
    hits = np.zeros(len(U))
    for i in range(len(U)):
        w = rng.normal(0, sig, (n, steps, 2))
        walk = np.concatenate([np.zeros((n, 1, 2)), np.cumsum(w, axis=1)], axis=1)  # noise after l steps
        robot = np.empty((n, J, 2))
        robot[:, 1::2] = path[i, 1::2] + walk[:, 1:]
        robot[:, 0::2] = path[i, 0::2] + walk[:, :-1] + 0.5 * w
        hit = np.zeros(n, dtype=bool)
        for a in range(snap.n):
            e0, dv, da = (rng.normal(0, s, (n, 1, 2)) for s in (model.std0, model.drift, model.turn))
            c = snap.positions[a] + tau[:, None] * (snap.velocities[a] + dv) + e0 + 0.5 * tau[:, None] ** 2 * da
            hit |= (np.linalg.norm(robot - c, axis=-1) < snap.radii[a]).any(axis=1)
        hits[i] = hit.mean()
    return hits


@pytest.mark.parametrize("steps", [1, 2])
def test_the_probability_of_meeting_an_agent_bounds_monte_carlo(steps):
    """Per checkpoint the law is exact; over checkpoints the product is above the union's frequency (one agent's
    checkpoints are positively associated) and the largest checkpoint below it, within 4.5 standard errors."""
    rng = np.random.default_rng(4)
    x = np.array([0.0, 0.0, 0.0])
    snap = snapshot([[1.0, 0.35], [0.9, -1.1], [3.0, 3.0]], [[-0.8, 0.0], [0.1, 1.0], [0.0, 0.0]])
    U = np.array([[1.0, 0.0], [0.6, 0.5], [0.3, -1.0], [0.8, 1.0], [0.0, 1.0]])
    forecast = ConstantVelocity().predict(snap, steps, SC.dt)
    term = AgentTerm(SC, steps)
    q = term.q(x, U, forecast)
    n = 40_000
    mc = monte_carlo(x, U, snap, steps, n, rng)
    se = np.sqrt(np.maximum(mc * (1 - mc), 1e-4) / n)
    assert q[-1] == 0.0 and mc[-1] > 0  # at v = 0 a walker may walk into the robot: its contact, not the robot's
    assert np.all(mc[:-1] <= q[:-1] + 4.5 * se[:-1]), (q, mc)
    J = 2 * steps
    path = term.path(x, U)
    s = np.sqrt(forecast.spread()[:, 1 : J + 1] ** 2 + term.robot_var)
    d = np.linalg.norm(path[:, None] - forecast.centers[None, :, 1 : J + 1], axis=-1)
    largest = np.max([[exact_law(d[i, a], 0.3, s[a]).max() for a in range(3)] for i in range(len(U))], axis=1)
    assert np.all(largest[:-1] <= mc[:-1] + 4.5 * se[:-1]), (largest, mc)
    assert ((q > 0.05) & (q < 0.95)).sum() >= 2  # cases where the forecast's spread decides


@pytest.fixture(scope="module")
def risk():
    pol, _ = solve_policy(SC, preset("small"))
    pol.risks[20], _ = solve_risk(SC, pol, 20)
    return GridRisk(SC, pol, pol.risks[20])


def test_the_filter_stops_for_a_walker_ahead_and_lets_the_rest_pass(risk):
    shield = Shield(risk, 0.001, 0.001, np.eye(2) * 5.0, agent_eps=0.1)
    x = np.array([1.5, 0.0, np.pi / 2])
    ahead = ConstantVelocity().predict(snapshot([[1.5, 0.8]], [[0.0, -1.0]]), 1, SC.dt)
    far = ConstantVelocity().predict(snapshot([[-2.0, 2.5]], [[1.0, 0.0]]), 1, SC.dt)
    u_p = np.array([0.8, 0.0])
    assert not shield.decide(0, x, u_p).shielded and not shield.decide(0, x, u_p, far).shielded
    c = shield.decide(0, x, u_p, ahead)
    assert c.shielded and c.risk_agents > 0.1 and c.u[0] < u_p[0]
    assert risk.agent_q(0, x, c.u[None], ahead)[0] <= 0.1


def test_a_run_among_walkers_records_the_agent_term_and_the_options_are_checked(risk, tmp_path):
    from dp.policy import save_policy

    path = str(save_policy(risk.policy, tmp_path / "small.npz"))
    crowd = Crowd(walkers=(Walker((1.5, 1.0), (1.5, -2.8), 1.0),), reactive=False, respawn=False)  # head-on
    sc = SC.replace(crowd=crowd, steps=12)
    plain = simulate(sc, make_controller("baseline", sc), seed=1)
    c = make_controller("baseline", sc, shield="dp", shield_policy=path)
    assert c.recorded_extras[-1] == "risk_agents"
    run = simulate(sc, c, seed=1)
    assert plain.metrics["agent_contacts_moving"] >= 1 and run.metrics["agent_contacts_moving"] == 0
    assert run.summary()["shield"]["agent_eps"] == 0.1
    off = make_controller("baseline", sc, shield="dp", shield_policy=path, shield_agents=False)
    assert "risk_agents" not in off.recorded_extras
    movers_only = SC.replace(agents=(Mover(0.3, ((-2.0, 1.0), (2.0, 1.0))),))
    settings = ShieldOptions.build("test", {"shield": "dp"})
    assert agent_predictor(movers_only, settings, risk) is None  # dp's risk holds the movers in its table
    assert agent_predictor(sc, settings, risk) is not None
    with pytest.raises(OptionError, match="shield_agent_eps: has no effect without a shield"):
        make_controller("baseline", sc, shield_agent_eps=0.2)
    with pytest.raises(OptionError, match="shield_predictor"):
        make_controller("baseline", sc, shield="dp", shield_policy=path, shield_predictor="oracle")
    with pytest.raises(OptionError, match="predictor=known knows only scheduled movers"):
        make_controller("baseline", sc, shield="dp", shield_policy=path, shield_predictor="known")
