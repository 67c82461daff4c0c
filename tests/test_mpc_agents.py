"""The MPCs among moving agents (mpc.controllers.agents): the slots' choice, the QP's agent rows against cvxpy, the
NLP's against a direct evaluation of its plan, a head-on walker avoided, the options checked, and a scenario without
agents left as it was."""

from __future__ import annotations

import numpy as np
import pytest

from mpc.agents.world import AgentSnapshot
from mpc.controllers.agents import PARK_DISTANCE, AgentOptions, _slots, parked
from mpc.controllers.qp import ConvexMPC
from mpc.controllers.qp.layout import INF
from mpc.errors import OptionError
from mpc.registry import make_controller
from mpc.scenario import Scenario
from mpc.simulate import simulate
from mpc.suite.families import generate

TIGHT = {"eps_abs": 1e-9, "eps_rel": 1e-9, "polish": True, "qp_max_iter": 200000, "step_iters": 0}
PLAIN = {"cold_iters": 0, "rti_step_limit": 0, "agent_yield": False}


@pytest.fixture(scope="module")
def head_on() -> Scenario:
    """A blind walker coming down a straight path (the ``head-on`` family's instance 3)."""
    return generate("head-on", 3)


def walker_ahead(sc: Scenario, ahead: float = 1.2, speed: float = 0.2) -> AgentSnapshot:
    """One walker on the reference ``ahead`` metres from the start, walking towards the robot at ``speed``."""
    x0 = np.asarray(sc.start, dtype=float)
    d = np.array([np.cos(x0[2]), np.sin(x0[2])])
    return AgentSnapshot(
        t=0.0,
        positions=(x0[:2] + ahead * d)[None],
        velocities=(-speed * d)[None],
        radii=np.array([0.3]),
        scheduled=np.array([False]),
        dt=sc.dt,
    )


def decide(controller, sc: Scenario, snapshot: AgentSnapshot | None, k: int = 0):
    controller.reset()
    controller.observe_agents(snapshot)
    return controller(k, np.asarray(sc.start, dtype=float))


def depths(plan: np.ndarray, stages) -> np.ndarray:
    """How far the plan's stage points and step midpoints go into the slots' kept-out discs (evaluated directly)."""
    R = len(stages.centers)
    p = plan[: R + 1, :2]
    out = []
    for (c, r, used), q in zip(stages.groups(), (p[1:], 0.5 * (p[:-1] + p[1:])), strict=True):
        gap = np.linalg.norm(q[:, None, :] - c, axis=-1) - r
        out.append(np.where(used, -gap, -np.inf))
    return np.concatenate(out)


# ----------------------------------------------------------------------------- the slots
def test_the_slots_hold_the_nearest_agents_in_index_order_and_the_rest_are_unused():
    rng = np.random.default_rng(3)
    points = rng.uniform(-2, 2, (6, 2))
    centers, radii = rng.uniform(-3, 3, (9, 6, 2)), rng.uniform(0.2, 0.8, (9, 6))
    c, r, used = _slots(points, centers, radii, 4)
    assert used.all()
    for t in range(6):  # brute force: the 4 smallest gaps to the kept-out discs, in index order
        gap = np.linalg.norm(points[t] - centers[:, t], axis=-1) - radii[:, t]
        idx = np.sort(np.argsort(gap)[:4])
        np.testing.assert_array_equal(c[t], centers[idx, t])
        np.testing.assert_array_equal(r[t], radii[idx, t])
    c, r, used = _slots(points, centers[:2], radii[:2], 4)  # fewer agents than slots
    assert used[:, :2].all() and not used[:, 2:].any()
    np.testing.assert_array_equal(c[:, :2], centers[:2].transpose(1, 0, 2))


def test_the_nlp_parks_unused_slots_far_away_with_radius_zero():
    rng = np.random.default_rng(4)
    points = rng.uniform(-2, 2, (5, 2))
    c, r, used = _slots(points, rng.uniform(-3, 3, (1, 5, 2)), np.full((1, 5), 0.5), 3)
    robot = np.array([0.3, -0.2, 1.0])

    class Stages:  # the two groups parked() reads
        def groups(self):
            return [(c, r, used)]

    p = parked(Stages(), 5, 3, robot, midpoints=False).reshape(5, 3, 3)  # (stage, slot, (cx, cy, R))
    np.testing.assert_array_equal(p[:, 0, :2], c[:, 0])
    np.testing.assert_array_equal(p[:, 0, 2], r[:, 0])
    np.testing.assert_allclose(p[:, 1:, :2], np.broadcast_to(robot[:2] + [PARK_DISTANCE, 0.0], (5, 2, 2)))
    assert (p[:, 1:, 2] == 0).all()
    assert (parked(None, 5, 3, robot, midpoints=True).reshape(-1, 3)[:, 2] == 0).all()


def test_the_qp_leaves_unused_slots_inactive_and_has_the_agent_free_pattern_without_agents(head_on):
    c = ConvexMPC(head_on, **PLAIN)
    decide(c, head_on, walker_ahead(head_on))
    qp = c.qp
    l_agents = qp.l[qp.r_agents :].reshape(-1, qp.agent_stages, qp.n_agents)
    assert (l_agents[:, :, 0] > -INF).all() and (l_agents[:, :, 1:] <= -INF).all()
    nnz = qp.A.nnz
    decide(c, head_on, None)  # nothing measured: every agent row inactive, the same pattern
    assert (qp.l[qp.r_agents :] <= -INF).all() and qp.A.nnz == nnz
    free = ConvexMPC(head_on.replace(crowd=None), **PLAIN).qp  # no agents: the QP is the one without them
    off = ConvexMPC(head_on, agent_slots=0, cold_iters=0, rti_step_limit=0).qp
    assert (free.n, free.m) == (off.n, off.m) == (qp.n - qp.nA, qp.r_agents - qp.nA)


# ----------------------------------------------------------------------------- the QP's rows against cvxpy
@pytest.mark.parametrize("ahead", [0.9, 1.4])
def test_the_qps_agent_rows_match_cvxpy(head_on, ahead):
    """The hand-built QP (OSQP, tight) and the cvxpy model (its rows written apart) with a walker ahead: the same
    plan, which keeps out of the walker's kept-out discs where the agent-free plan runs through them."""
    snap = walker_ahead(head_on, ahead)
    hand = ConvexMPC(head_on, **TIGHT, **PLAIN)
    cvx = make_controller("cvxpy", head_on, **PLAIN)
    a, b = decide(hand, head_on, snap), decide(cvx, head_on, snap)
    assert a.ok and b.ok, (a.status, b.status)
    np.testing.assert_allclose(b.plan, a.plan, atol=2e-5)
    np.testing.assert_allclose(b.u, a.u, atol=2e-5)
    blind = decide(ConvexMPC(head_on, **TIGHT, **PLAIN), head_on, None)
    stages = hand.qp.agents
    assert depths(blind.plan, stages).max() > 0.05  # the agent-free plan walks into the discs: the rows bind


@pytest.mark.parametrize("backend", ["clarabel", "highs"])
def test_the_qpsolvers_backends_keep_the_same_agent_rows(head_on, backend):
    snap = walker_ahead(head_on)
    ref = decide(ConvexMPC(head_on, **TIGHT, **PLAIN), head_on, snap)
    d = decide(make_controller(f"qpsolvers:{backend}", head_on, **PLAIN), head_on, snap)
    assert d.ok, d.status
    np.testing.assert_allclose(d.plan, ref.plan, atol=1e-4)


# ----------------------------------------------------------------------------- the NLP's rows, evaluated directly
@pytest.mark.parametrize("solver", ["ipopt", "fatrop"])
def test_the_nlps_plan_keeps_out_of_every_slot_at_the_stages_and_midpoints(head_on, solver):
    """The NLP's plan, evaluated directly against the step's slots (the stage points and the segments'
    midpoints): outside every kept-out disc, where the same NLP without agents goes in."""
    snap = walker_ahead(head_on, speed=0.0)  # a walker standing on the path: keeping out is feasible
    c = make_controller(solver, head_on, agent_yield=False)
    d = decide(c, head_on, snap)
    assert d.ok, d.status
    stages = c._agents
    assert depths(d.plan, stages).max() < 1e-4
    blind = decide(make_controller(solver, head_on, agent_slots=0), head_on, snap)
    assert blind.ok, blind.status
    assert depths(blind.plan, stages).max() > 0.05


# ----------------------------------------------------------------------------- closed loop
@pytest.mark.parametrize("solver", ["osqp", "ipopt", "osqp-gpi", "cvxpy", "osqp-sqp"])
def test_a_head_on_walker_is_avoided_with_no_contact(head_on, solver):
    blind = simulate(head_on, make_controller("osqp", head_on, agent_slots=0), seed=0).metrics
    assert blind["agent_contacts"] >= 1  # an MPC that ignores the walker meets it
    m = simulate(head_on, make_controller(solver, head_on), seed=0).metrics
    assert m["agent_contacts"] == 0 and m["collisions"] == 0, m
    assert m["min_agent_distance"] > 0


@pytest.mark.parametrize("solver", ["osqp-gpi", "ipopt-gpi"])
def test_a_guided_mpc_refines_the_guide_against_the_walker(head_on, solver):
    """GPI's plan does not know the walker: the guided MPC without agent rows meets it, with them it does not."""
    blind = simulate(head_on, make_controller(solver, head_on, agent_slots=0), seed=0).metrics
    assert blind["agent_contacts"] >= 1
    m = simulate(head_on, make_controller(solver, head_on), seed=0).metrics
    assert m["agent_contacts"] == 0 and m["collisions"] == 0, m


# ----------------------------------------------------------------------------- options and input
@pytest.mark.parametrize(
    ("field", "value"),
    [("agent_slots", -1), ("agent_quantile", -0.5), ("agent_penalty_ratio", 0.0), ("predictor", "nope")],
)
def test_bad_agent_options_are_refused_naming_the_field(head_on, field, value):
    with pytest.raises(OptionError, match=f"^osqp: {field}: "):
        ConvexMPC(head_on, **{field: value})
    with pytest.raises(OptionError, match=f"{field}: "):
        make_controller("ipopt", head_on, **{field: value})
    assert AgentOptions().agent_slots == 4


def test_a_bad_agent_option_on_the_command_line_is_one_line_and_exit_2(capsys):
    from mpc.cli import main

    assert main(["run", "--solver", "osqp", "--opt", "agent_quantile=-1", "--steps", "3", "--no-plot"]) == 2
    err = capsys.readouterr().err
    assert "agent_quantile" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_a_scenario_without_agents_is_untouched_by_the_agent_options():
    sc = Scenario.default().replace(steps=40)
    a = simulate(sc, make_controller("osqp", sc), seed=0)
    b = simulate(sc, make_controller("osqp", sc, agent_quantile=3.0, agent_margin=1.0), seed=0)
    np.testing.assert_array_equal(a.states, b.states)


def test_run_prints_the_agent_contacts_among_agents_and_nothing_new_without(tmp_path, capsys):
    from mpc.cli import main

    scenario = tmp_path / "lobby.toml"
    scenario.write_text("steps = 20\n[crowd]\ncount = 4\nreactive = false\n", encoding="utf-8")
    assert main(["run", "--scenario", str(scenario), "--solver", "osqp", "--no-plot"]) == 0
    out = capsys.readouterr().out
    assert "agent_contacts" in out and "while moving" in out and "min_agent_distance" in out
    assert main(["run", "--solver", "osqp", "--steps", "3", "--no-plot"]) == 0
    assert "agent" not in capsys.readouterr().out
