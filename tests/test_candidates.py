"""Candidate plans per homotopy class (mpc.controllers.candidates): classes found, hysteresis, stall guard,
and, with no obstacle near, the controllers' plans exactly as without candidates.  With candidates off,
every solver's recorded summaries are checked exactly by tests/test_reference.py."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mpc.controllers.candidates import COLLISION_COST, CandidateOptions, CandidatePlanner, ClassSelector, class_label
from mpc.cost import TrackingCost
from mpc.dynamics import unicycle_rollout, unicycle_step
from mpc.errors import OptionError
from mpc.io import trajectory_csv
from mpc.registry import make_controller
from mpc.scenario import Obstacle, Scenario, WaypointReference, load_scenario
from mpc.simulate import simulate

ROOT = Path(__file__).resolve().parents[1]


def straight_with_disc(radius: float = 0.3) -> Scenario:
    """A straight reference along +x (0.3 m per step) with a disc centred on it at the origin."""
    points = [(-2.4 + 0.3 * i, 0.0) for i in range(17)]
    return Scenario(
        name="straight",
        steps=16,
        start=(-2.4, 0.0, 0.0),
        reference=WaypointReference(points),
        obstacles=(Obstacle((0.0, 0.0), radius),),
    )


# ----------------------------------------------------------------------------- no obstacle near: as off
@pytest.mark.parametrize("solver", ["osqp", "ipopt"])
def test_no_obstacle_near_means_the_same_plans_as_off(solver):
    """The circle with its one disc moved to a corner of the workspace, far from the path."""
    sc = load_scenario("circle").replace(obstacles=(Obstacle((2.6, -2.6), 0.2),), steps=60)
    on = simulate(sc, make_controller(solver, sc, candidates=True), seed=3, record_plans=True)
    off = simulate(sc, make_controller(solver, sc, candidates=False), seed=3, record_plans=True)
    assert set(on.step_extras["candidates"]) == {1} and set(on.step_extras["candidate_class"]) == {""}
    np.testing.assert_array_equal(on.controls, off.controls)
    for a, b in zip(on.plans, off.plans, strict=True):
        np.testing.assert_array_equal(a, b)


# ----------------------------------------------------------------------------- classes found
@pytest.mark.parametrize("solver, tol, rel", [("osqp-sqp", 0.1, 0.02), ("ipopt", 0.1, 0.02)])
def test_a_disc_on_a_straight_reference_has_two_sides_of_equal_cost(solver, tol, rel):
    """Noise-free, the robot on the line heading along it: the problem is mirror-symmetric in y, so the
    two classes' plans are mirror images and cost the same (an independent check of both).  Converged
    solvers only: RTI's one QP per class and step is not (see docs/design.md, "Candidate plans")."""
    sc = straight_with_disc()
    c = make_controller(solver, sc, candidates=True)
    for k in range(5):  # on the reference: each class's plan converges over the steps (RTI)
        d = c(k, np.array([-2.4 + 0.3 * k, 0.0, 0.0]))
    costs = c.candidate_plans.selector.last_costs
    assert sorted(class_label(k) for k in costs) == ["0L", "0R"] and d.extras["candidates"] == 2
    left, right = (c.candidate_plans.memory.get(((0, s),)) for s in (1, -1))
    unpack = c.qp.unpack if solver.startswith("osqp") else c.problem.unpack
    EL, ER = unpack(left[0])[0], unpack(right[0])[0]
    assert EL[1:, 1].max() > 0.2 and ER[1:, 1].min() < -0.2  # left is +y, right is -y
    np.testing.assert_allclose(EL[:, 1], -ER[:, 1], atol=tol)  # mirror images
    a, b = costs[((0, 1),)], costs[((0, -1),)]
    assert abs(a - b) <= rel * max(a, b)


def test_classes_beside_and_behind():
    """A disc the robot is beside has one class; a disc the window has passed none."""
    sc = straight_with_disc()
    H = CandidatePlanner(sc, CandidateOptions())
    window = sc.reference_window(4, sc.cost.horizon + 1)
    near = H.nearby(window, None)
    assert near is not None and list(near.index) == [0]
    assert H.classes(near, np.array([0.0, 0.6, 0.0])) == [((0, 1),)]
    assert len(H.classes(near, np.array([-0.8, 0.0, 0.0]))) == 2
    assert H.nearby(sc.reference_window(12, sc.cost.horizon + 1), None) is None


def test_candidates_are_chosen_with_the_controllers_terminal_cost():
    """rollout_costs: a terminal cost equal to l_T changes nothing; any other replaces l_T with weight gamma^T
    (terminal=gpi: the candidates are chosen with the cost they were solved for)."""
    sc = straight_with_disc()
    H, T = CandidatePlanner(sc, CandidateOptions()), sc.cost.horizon
    cost = TrackingCost.from_weights(sc.cost)
    window = sc.reference_window(2, T + 1)
    U = np.random.default_rng(0).uniform([0.0, -1.0], [1.0, 1.0], size=(3, T, 2))
    base = H.rollout_costs(window[0], window, U, cost, 1e3)[0]
    np.testing.assert_allclose(H.rollout_costs(window[0], window, U, cost, 1e3, cost.terminal)[0], base, rtol=1e-12)
    lifted = H.rollout_costs(window[0], window, U, cost, 1e3, lambda E: cost.terminal(E) + 5.0)[0]
    np.testing.assert_allclose(lifted - base, 5.0 * cost.gamma**T, rtol=1e-9)
    # a terminal value that penalises one candidate's terminal error alone makes another the cheapest
    X = unicycle_rollout(np.broadcast_to(window[0], (3, 3)), U, sc.dt)
    best = int(np.argmin(base))
    eT = X[best, T, :2] - window[T, :2]
    penalised = H.rollout_costs(  # 1e12: above the collision cost of the random rollouts that hit the disc
        window[0], window, U, cost, 1e3, lambda E: cost.terminal(E) + 1e12 * (np.abs(E[:, :2] - eT).sum(-1) < 1e-9)
    )[0]
    assert int(np.argmin(penalised)) != best


def test_a_rollout_into_an_obstacle_costs_its_depth_times_the_collision_cost():
    """The robot 3 cm inside the margin disc, facing the disc: staying still violates only the margin; driving
    on at full speed goes through the disc and out of the box.  The depths are computed here independently."""
    sc = straight_with_disc()  # disc of radius 0.3 at the origin, box [-3, 3]^2, safety margin 0.15
    H, T = CandidatePlanner(sc, CandidateOptions()), sc.cost.horizon
    cost = TrackingCost.from_weights(sc.cost)
    window = sc.reference_window(6, T + 1)
    x0 = np.array([-0.42, 0.0, 0.0])
    U = np.stack([np.zeros((T, 2)), np.tile([1.0, 0.0], (T, 1))])  # stopped; straight on at 1 m/s
    costs, depth = H.rollout_costs(x0, window, U, cost, 1e3)
    x = x0[0] + sc.dt * np.arange(1, T + 1)  # the second rollout's positions along y = 0
    expected = np.maximum(0.3 - np.abs(x), 0.0).sum() + np.maximum(x - 3.0, 0.0).sum()
    np.testing.assert_allclose(depth, [0.0, expected], rtol=1e-12)
    assert costs[1] - costs[0] > COLLISION_COST * expected * (1 - 1e-9)  # a collision never beats a clean plan


def test_the_choice_drops_cut_plans_whose_rollout_collides_and_keeps_other_colliding_ones():
    """``finish(drop=...)``: a class in ``drop`` (a plan cut by the deadline) whose rollout enters the disc is no
    candidate (nor kept for the next step); one outside ``drop`` stays a candidate, however dear; None when
    nothing is left."""
    sc = straight_with_disc()
    H, T = CandidatePlanner(sc, CandidateOptions()), sc.cost.horizon
    cost = TrackingCost.from_weights(sc.cost)
    window = sc.reference_window(6, T + 1)
    x0 = np.array([-0.42, 0.0, 0.0])
    U = np.stack([np.zeros((T, 2)), np.tile([1.0, 0.0], (T, 1))])  # stopped (clear); through the disc
    A, B = ((0, 1),), ((0, -1),)
    solved = {A: "stopped", B: "through"}
    assert H.finish(x0, window, solved, U, cost, 1e3, drop=frozenset({B})) == A
    assert solved == {A: "stopped"} and H.memory.get(B) is None and H.memory.get(A) == "stopped"
    H.reset()
    solved = {B: "through", A: "stopped"}
    assert H.finish(x0, window, solved, U[::-1], cost, 1e3, drop=frozenset({A})) == A  # A is clear: kept
    solved = {B: "through"}
    assert H.finish(x0, window, solved, U[1:], cost, 1e3) == B  # colliding, but not cut: still a candidate
    assert H.finish(x0, window, solved, U[1:], cost, 1e3, drop=frozenset({B})) is None
    assert solved == {} and len(H.memory) == 0


def test_fresh_nominals_pass_on_their_side():
    sc = straight_with_disc()
    H = CandidatePlanner(sc, CandidateOptions())
    window = sc.reference_window(2, sc.cost.horizon + 1)
    near = H.nearby(window, None)
    for side in (1, -1):
        E, U = H.nominal(((0, side),), near, np.zeros(3), window)
        xy = E[:, :2] + window[:, :2]
        X = unicycle_rollout(window[0], U, sc.dt)  # the nominal obeys the dynamics
        np.testing.assert_allclose(X[:, :2], xy, atol=1e-12)
        assert H.sides(xy, near) == ((0, side),)
        abreast = np.abs(xy[:, 0]) < 0.3
        assert abreast.any() and (side * xy[abreast, 1] > 0.3).all()  # beside the disc, on its side


@pytest.mark.parametrize("x0", [(-0.42, 0.0, 0.0), (-0.5, 0.02, 0.1), (-0.4, 0.05, -0.2)])
def test_skirting_nominals_turn_before_a_disc_they_face(x0):
    """A robot facing the disc at close range: with ``skirt`` each class's nominal turns along the disc's
    edge on its side and never enters it; without, the pursuit runs through it (what the QP's half-spaces,
    built at the nominal's points, then failed to stop)."""
    sc = straight_with_disc()
    window = sc.reference_window(7, sc.cost.horizon + 1)
    e0 = np.array(x0) - window[0]
    for skirt in (True, False):
        H = CandidatePlanner(sc, CandidateOptions(skirt=skirt))
        near = H.nearby(window, None)
        depths = []
        for side in (1, -1):
            E, U = H.nominal(((0, side),), near, e0, window)
            X = unicycle_rollout(np.array(x0), U, sc.dt)
            np.testing.assert_allclose(X[:, :2], E[:, :2] + window[:, :2], atol=1e-12)
            depths.append(0.3 - np.linalg.norm(X[:, :2], axis=1).min())
            if skirt:
                assert H.sides(X[:, :2], near) == ((0, side),)
                assert np.sign(U[0, 1]) == side  # turns to its side first
        assert (max(depths) < 1e-9) if skirt else (max(depths) > 0.04)


def test_clear_speed_is_the_furthest_step_that_stays_out_of_the_obstacles():
    """Against sampling the step's segment: no point of it goes deeper into a disc than its start, and a
    step 1 % longer would."""
    sc = straight_with_disc()
    H = CandidatePlanner(sc, CandidateOptions(skirt=True))
    rng = np.random.default_rng(0)
    limited = 0
    for _ in range(200):
        p, a = rng.uniform(-0.8, 0.8, 2), rng.uniform(-np.pi, np.pi)
        h = np.array([np.cos(a), np.sin(a)])
        v, j = H._clear_speed(p, h)
        floor = min(np.linalg.norm(p), 0.3)
        if np.isfinite(v):
            limited += 1
            assert j == 0
            step = sc.dt * v * np.linspace(0.0, 1.0, 201)[:, None] * h
            assert np.linalg.norm(p + step, axis=1).min() >= floor - 1e-9
            if v > 0:
                assert np.linalg.norm(p + 1.01 * sc.dt * v * h) < floor
        else:  # unlimited: the whole ray keeps its distance
            ray = np.linspace(0.0, 5.0, 501)[:, None] * h
            assert np.linalg.norm(p + ray, axis=1).min() >= floor - 1e-6
    assert 20 < limited < 180


# ----------------------------------------------------------------------------- selection
def test_hysteresis_holds_a_class_under_small_cost_noise():
    sel = ClassSelector(CandidateOptions(switch_margin=0.1))
    A, B = ((0, 1),), ((0, -1),)
    rng = np.random.default_rng(0)
    chosen = [sel.choose({A: 10.0, B: 10.0 * (1 + rng.uniform(-0.08, 0.08))}) for _ in range(200)]
    assert len(set(chosen)) == 1  # never switches within the margin
    assert sel.choose({A: 10.0, B: 8.5}) == B  # a 15 % cheaper class wins
    assert sel.choose({A: 9.5, B: 10.0}) == B  # and is held in its turn
    without = ClassSelector(CandidateOptions(switch_margin=0.0))
    rng = np.random.default_rng(0)
    flips = [without.choose({A: 10.0, B: 10.0 * (1 + rng.uniform(-0.08, 0.08))}) for _ in range(200)]
    assert len(set(flips)) == 2  # without it, the choice chatters


def test_hysteresis_keeps_the_side_when_another_obstacle_joins():
    sel = ClassSelector(CandidateOptions(switch_margin=0.1))
    sel.choose({((0, 1),): 10.0, ((0, -1),): 10.5})
    costs = {((0, 1), (1, 1)): 10.0, ((0, 1), (1, -1)): 9.5, ((0, -1), (1, 1)): 9.2, ((0, -1), (1, -1)): 9.9}
    assert sel.choose(costs) == ((0, 1), (1, -1))  # consistent with the previous choice


def test_stall_guard_fires_on_a_constructed_stall():
    """The robot held still in front of a disc while the reference runs on: after stall_steps steps
    the other side of the disc is forced, even though its cost is higher."""
    sc = straight_with_disc()
    opts = CandidateOptions(stall_steps=5)
    H = CandidatePlanner(sc, opts)
    A, B = ((0, 1),), ((0, -1),)
    held = np.array([-0.5, 0.0, 0.0])
    fired, chosen = [], []
    for k in range(11):
        window = sc.reference_window(k, sc.cost.horizon + 1)
        near = H.nearby(window, None)
        fired.append(H.selector.observe(k, held, 0.3, near))
        chosen.append(H.selector.choose({A: 10.0, B: 12.0}))
    assert fired == [False] * 5 + [True] + [False] * 5 and H.selector.stalls == 1
    assert chosen == [A] * 5 + [B] * 6  # forced for stall_steps steps (5..10)

    moving = CandidatePlanner(sc, opts)  # the same, but moving with the reference
    for k in range(12):
        window = sc.reference_window(k, sc.cost.horizon + 1)
        assert not moving.selector.observe(k, window[0], 0.3, moving.nearby(window, None))


def test_a_forced_side_is_not_taken_by_a_colliding_candidate():
    """The stall guard forces the other side, but that side's only plan goes into the disc: the choice stays
    with the plan that does not; when every plan collides, the cheapest (the least deep) is taken."""
    sc = straight_with_disc()
    H = CandidatePlanner(sc, CandidateOptions(stall_steps=5))
    A, B = ((0, 1),), ((0, -1),)
    H.selector.previous, H.selector.forced = A, (0, -1, 99)
    assert H.selector.choose({A: 10.0, B: 12.0}) == B
    assert H.selector.choose({A: 10.0, B: 12.0}, colliding=frozenset({B})) == A
    assert H.selector.choose({A: 1e7, B: 1.2e7}, colliding=frozenset({A, B})) == A


def test_a_plan_stopped_before_a_disc_is_replaced_by_one_round_it():
    """A suite case (on-path, instance 11, seed 1000) where ipopt's plan from the shifted one stopped at a disc
    the reference runs through and spun in place at its margin until a candidate plunged through the disc (3
    collision steps): the blocked plan is now dropped for the classes' fresh nominals."""
    from mpc.suite import FAMILIES

    sc = FAMILIES["on-path"](11)
    run = simulate(sc, make_controller("ipopt", sc), seed=1000)
    assert run.metrics["collisions"] == 0
    assert run.summary()["rms_position_error"] < 0.6


@pytest.mark.parametrize("plugin", ["ipopt", "fatrop"])
def test_candidate_iters_caps_a_candidates_solve_and_keeps_its_iterate(plugin):
    """candidate_iters: a candidate's solve stops at the cap, and its iterate is still a candidate (its rollout
    judges it) and the class's warm start; without the cap the same solve runs on to convergence."""
    sc = straight_with_disc()
    capped = make_controller("ipopt", sc, plugin=plugin, candidate_iters=2)
    free = make_controller("ipopt", sc, plugin=plugin)
    k, x = 2, np.array([-1.8, 0.0, 0.0])
    window = sc.reference_window(k, sc.cost.horizon + 1)
    near = capped.candidate_plans.nearby(window, None)
    E, U = capped.candidate_plans.nominal(((0, -1),), near, x - window[0], window)  # a fresh nominal: no multipliers
    for c, cap in ((capped, 2), (free, None)):
        p = c._params(k, x - window[0], window, c.chance.at_nominal(E, U, window))
        r = c._solve_from(c.problem.pack(E, U), None, None, p, candidate=True)
        status, iters, sol = r.status, r.iterations, r.solution
        assert sol is not None and np.isfinite(sol[0]).all()
        if cap:
            assert cap <= iters <= cap + 1 and status == f"candidate cut at {cap} iterations"  # fatrop: cap + 1
            assert r.capped and r.cut is None
        else:
            assert iters > 2 and status == "Solve_Succeeded" and r.cut is None and not r.capped
    with pytest.raises(OptionError):
        make_controller("ipopt", sc, candidate_iters=-1)


def test_unblock_solves_candidates_only_where_the_plan_is_blocked():
    """osqp with candidates off and unblock on (a suite case, crossing instance 6, seed 101, where plain osqp
    stops at a disc and collides 4 times): the candidate plans run at the few blocked steps only, the
    controls are plain osqp's up to the first of them, and the run gets past the disc."""
    from mpc.suite import FAMILIES

    sc = FAMILIES["crossing"](6)
    off = simulate(sc, make_controller("osqp", sc), seed=101)
    on = simulate(sc, make_controller("osqp", sc, unblock=True), seed=101)
    n_off, n_on = np.array(off.step_extras["candidates"]), np.array(on.step_extras["candidates"])
    assert (n_off == 1).all() and 1 <= (n_on > 1).sum() <= 10
    first = int(np.argmax(n_on > 1))
    np.testing.assert_array_equal(on.controls[:first], off.controls[:first])
    assert off.metrics["collisions"] > 0 and on.metrics["collisions"] == 0
    assert on.summary()["closed_loop_cost"] < 0.5 * off.summary()["closed_loop_cost"]
    with pytest.raises(OptionError, match="unblock"):
        make_controller("osqp", sc, unblock=True, backend="cvxpy")


# ----------------------------------------------------------------------------- plumbing
def test_closed_form_rollout_is_the_unicycle_step():
    rng = np.random.default_rng(1)
    x0, U = rng.normal(size=(4, 3)), rng.normal(size=(4, 10, 2))
    X, x = unicycle_rollout(x0, U, 0.5), x0
    for t in range(10):
        x = unicycle_step(x, U[:, t], 0.5)
        np.testing.assert_allclose(X[:, t + 1], x, atol=1e-12)


@pytest.mark.parametrize(
    "bad",
    [
        {"candidate_discs": 0},
        {"switch_margin": 1.0},
        {"candidate_distance": -0.1},
        {"stall_steps": -1},
        {"candidates": "maybe"},
        {"candidate_distance": float("nan")},
    ],
)
def test_bad_options_are_refused(bad):
    with pytest.raises(OptionError):
        CandidateOptions.build("candidates", bad)
    with pytest.raises(OptionError, match=r"^osqp: "):
        make_controller("osqp", straight_with_disc(), **{"candidates": True, **bad})


def test_controllers_declare_the_options_with_their_own_defaults():
    sc = straight_with_disc()
    assert make_controller("osqp", sc).candidate_plans.options.candidates is False
    assert make_controller("osqp", sc, candidates="true").candidate_plans.options.candidates is True
    assert make_controller("osqp", sc).candidate_plans.options.skirt is True
    assert make_controller("ipopt", sc, skirt=True).candidate_plans.options.skirt is True
    defaults = CandidateOptions()
    ipopt = make_controller("ipopt", sc).candidate_plans.options
    assert all(getattr(ipopt, name) == getattr(defaults, name) for name, _, _ in CandidateOptions.help())
    with pytest.raises(OptionError, match="cvxpy"):
        make_controller("osqp", sc, backend="cvxpy", candidates=True)


def test_trajectory_csv_records_the_choice():
    sc = straight_with_disc()
    run = simulate(sc, make_controller("osqp", sc, candidates=True), seed=0)
    rows = [r.split(",") for r in trajectory_csv(run).splitlines()]
    header = rows[0]
    cls, n = header.index("candidate_class"), header.index("candidates")
    assert {r[cls] for r in rows[1:-1]} & {"0L", "0R"}
    assert max(int(r[n]) for r in rows[1:-1]) == 2


def test_a_trajectory_of_an_earlier_release_is_read_under_the_new_column_name(tmp_path):
    """``homotopy_class`` (0.2.0's name) reads as ``candidate_class``, the file's cells unchanged."""
    from mpc.io import read_trajectory

    sc = straight_with_disc().replace(steps=6)
    text = trajectory_csv(simulate(sc, make_controller("osqp", sc, candidates=True), seed=0))
    old = tmp_path / "old.csv"
    old.write_text(text.replace("candidate_class", "homotopy_class", 1))
    new = tmp_path / "new.csv"
    new.write_text(text)
    assert read_trajectory(old) == read_trajectory(new)
    assert "candidate_class" in read_trajectory(old) and "homotopy_class" not in read_trajectory(old)
    assert len(read_trajectory(new)["k"]) == 7


def test_trajectory_figure_marks_class_switches_and_tightened_discs(tmp_path):
    """The run figure shows where the chosen candidate class changed and, with chance constraints, the discs
    tightened by the run's largest stage-T margin."""
    from mpc import load_scenario, make_controller, simulate
    from mpc.plots import class_switches, plot_trajectory

    sc = load_scenario("circle_trap").replace(steps=40)
    run = simulate(sc, make_controller("osqp", sc, candidates=True, risk=0.01), seed=10)
    classes = [c for c in run.step_extras["candidate_class"] if c != ""]
    expected = sum(1 for a, b in zip(classes, classes[1:], strict=False) if a != b)
    assert len(class_switches(run)) == expected
    assert np.isfinite(run.column("margin_T")).any()
    plot_trajectory(run, tmp_path / "run.png")
    assert (tmp_path / "run.png").stat().st_size > 10_000
