"""Bounded control steps: the start-up solve before the loop, per-step QP/iteration budgets, deadlines.

Budgets are checked by counting (QPs per step from ``Decision.extras["qp_solves"]``, OSQP iterations, the
limits handed to OSQP), never by wall time; the timing checks are ``@pytest.mark.benchmark``.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from mpc.controllers.base import Failure, FallbackKind
from mpc.controllers.budget import DEADLINE_OVERHEAD_MS, Cut
from mpc.controllers.qp.backends import OSQPBackend
from mpc.registry import make_controller
from mpc.scenario import load_scenario
from mpc.simulate import simulate

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def trap():
    """A disc centred on a circular reference: RTI steps whose u_0 jumps (converged re-solves) happen here."""
    return load_scenario("circle_trap").replace(steps=60)


def _decisions(controller):
    """Record every decision the controller returns (``simulate`` keeps only some of their fields)."""
    seen = []
    call = controller.__call__

    class Recording(type(controller)):
        def __call__(self, k, x, max_step_ms=None):
            d = call(k, x, max_step_ms)
            seen.append(d)
            return d

    controller.__class__ = Recording
    return seen


def test_warm_up_is_step_0_of_a_fresh_controller(default_scenario):
    sc = default_scenario.replace(steps=3)
    fresh = make_controller("osqp", sc)
    first = fresh(0, np.array(sc.start))  # no warm_up: the cold start runs in the call
    c = make_controller("osqp", sc)
    r = simulate(sc, c)  # warm_up computes step 0 before the loop
    np.testing.assert_array_equal(r.controls[0], first.u)
    assert r.iterations[0] == first.iterations and r.status[0] == first.status
    # the warmed-up decision is used once, for that very state: a call at k = 0 elsewhere solves again
    solves = []
    solve = c.solve
    c.solve = lambda k, x: solves.append(k) or solve(k, x)  # type: ignore[method-assign]
    c.reset()
    c.warm_up(np.array(sc.start))
    assert solves == [0]
    c(0, np.array(sc.start) + 1e-3)
    assert solves == [0, 0]
    c.warm_up(np.array(sc.start))
    c(0, np.array(sc.start))
    assert solves == [0, 0, 0]  # the warm-up's solve; the call at its state solves nothing


def test_step_qps_bounds_every_step_and_the_rest_carries_over(trap):
    free = make_controller("osqp", trap)
    seen_free = _decisions(free)
    simulate(trap, free, seed=10)
    # seen[0]: warm_up's start-up solve, seen[1]: step 0 handing it out
    assert max(d.extras.get("qp_solves", 0) for d in seen_free[2:]) > 3  # converged re-solves, unbounded

    bounded = make_controller("osqp", trap, step_qps=3)
    seen = _decisions(bounded)
    r = simulate(trap, bounded, seed=10)
    assert max(d.extras.get("qp_solves", 0) for d in seen[2:]) <= 3
    assert Cut.BUDGET in r.cut_by  # and trajectory.csv says where
    assert r.summary()["collisions"] == 0


def test_step_iters_caps_osqp_iterations_per_step(trap):
    c = make_controller("osqp", trap, step_iters=300)
    r = simulate(trap, c, seed=10)
    assert r.iterations[1:].max() <= 300
    assert make_controller("osqp", trap).Options.build("osqp", {}).step_iters == 0  # off by default


def test_the_deadline_reaches_osqp_as_its_time_limit(default_scenario, monkeypatch):
    sc = default_scenario.replace(steps=6)
    limits = []
    solve = OSQPBackend.solve

    def spy(self, point, z0, y0, max_iter=None, time_limit_ms=None):
        limits.append(time_limit_ms)
        return solve(self, point, z0, y0, max_iter, time_limit_ms)

    monkeypatch.setattr(OSQPBackend, "solve", spy)
    c = make_controller("osqp", sc)
    assert c.honours_deadline and not make_controller("qpsolvers:clarabel", sc).honours_deadline
    simulate(sc, c, max_step_ms=50.0)
    in_loop = [t for t in limits if t is not None]
    assert in_loop and all(0 < t < 50.0 for t in in_loop)
    assert None in limits  # the start-up solve (warm_up) has no deadline


def test_a_deadline_cut_applies_the_previous_plan_and_keeps_it_as_the_nominal(default_scenario, monkeypatch):
    """An RTI QP stopped by its limit: the previous plan's next control, marked; the next step goes on from it."""
    sc = default_scenario.replace(steps=8)
    c = make_controller("osqp", sc, step_iters=1)  # every in-loop QP is cut after one iteration
    r = simulate(sc, c)
    assert r.ok[0] and not r.ok[1:].any()
    assert r.failure[1:] == [Failure.BUDGET] * 7 and r.cut_by[1:] == [Cut.BUDGET] * 7
    assert r.fallback[1:] == [f"previous plan, step +{i}" for i in range(1, 8)]
    assert c.control_plan is not None  # carried over, never a cold start while the plan lasts


@pytest.mark.benchmark
@pytest.mark.parametrize("deadline_ms", [1.0])
def test_osqp_meets_its_deadline(default_scenario, deadline_ms):
    for seed in range(10, 15):
        r = simulate(default_scenario, make_controller("osqp", default_scenario), seed=seed, max_step_ms=deadline_ms)
        assert r.step_ms.max() <= deadline_ms + DEADLINE_OVERHEAD_MS
        assert r.summary()["collisions"] == 0


# ---------------------------------------------------------------- the NLP (ipopt, fatrop) under a deadline
def test_ipopt_is_stopped_by_its_wall_time_and_the_steps_say_so(default_scenario):
    """A deadline leaving IPOPT 10 us (``max_wall_time``): every in-loop solve is cut after its first
    iteration, marked ``deadline``; the step applies the cut iterate where it meets the dynamics, else the
    previous plan; the run goes on from there (the cut iterate is the next warm start, never a cold start)."""
    from mpc.controllers.budget import NLP_STEP_RESERVE_MS

    sc = default_scenario.replace(steps=8)
    c = make_controller("ipopt", sc)
    seen = _decisions(c)
    r = simulate(sc, c, max_step_ms=NLP_STEP_RESERVE_MS + 0.01)
    assert c.capped_for is not None and c.capped_for[0] == NLP_STEP_RESERVE_MS + 0.01  # built in warm_up
    assert r.ok[0] and r.cut_by[1:] == [Cut.DEADLINE] * 7
    for d in seen[2:]:
        if d.ok:  # a feasible iterate: its controls roll out to its plan from the measured error
            assert "feasible iterate" in d.status
        else:
            assert d.failure is Failure.DEADLINE and d.fallback.kind is FallbackKind.PREVIOUS_PLAN
    assert c.has_warm_start


def test_ipopts_deadline_watch_stops_it_before_an_iteration_that_would_not_fit(default_scenario):
    """Under a deadline IPOPT's iteration callback stops it (``User_Requested_Stop``, marked ``deadline``)
    when the time left is less than its next iteration and the step's wrap-up; with time to spare the capped
    solver gives the uncapped one's plan."""
    import math

    from mpc.dynamics import unicycle_step

    sc = default_scenario
    deadline = 500.0  # IPOPT's own max_wall_time backstop sits at the deadline: far off, so only the watch cuts
    free = make_controller("ipopt", sc, candidates=False)
    c = make_controller("ipopt", sc, candidates=False)
    x = np.array(sc.start, dtype=float)
    for controller in (free, c):
        controller.warm_up(x, None if controller is free else deadline)
    watch = c.deadline_watch
    assert watch is not None
    watch.time_left_ms = lambda: math.inf  # the watch's clock only: every solve still starts
    for k in range(3):
        a, b = free(k, x), c(k, x, max_step_ms=deadline)
        assert a.ok and b.ok and b.status == "Solve_Succeeded"
        np.testing.assert_allclose(b.plan, a.plan, atol=1e-9)
        x = unicycle_step(x, a.u, sc.dt) + np.array([0.05, -0.03, 0.04])  # off the plan: the solves iterate
    watch.time_left_ms = lambda: 0.1  # 0.1 ms left at every iteration: no iteration fits
    d = c(3, x, max_step_ms=deadline)
    assert d.cut_by is Cut.DEADLINE and d.status.startswith("User_Requested_Stop") and d.iterations <= 1


def _fatrop_capped_at(sc, iterations: int, max_step_ms: float = 3.0):
    """fatrop warmed up for ``max_step_ms``, its capped solver rebuilt for a rate that allows ``iterations``."""
    from mpc.controllers.budget import FATROP_ITERATION_MARGIN, NLP_STEP_RESERVE_MS

    c = make_controller("fatrop", sc, candidates=False)
    c.warm_up(np.array(sc.start), max_step_ms)
    measured, capped = c.ms_per_iteration, c.capped_for
    assert measured is not None and measured > 0 and capped is not None
    assert capped == (
        max_step_ms,
        min(100, max(1, int((max_step_ms - NLP_STEP_RESERVE_MS) // (FATROP_ITERATION_MARGIN * measured)))),
    )
    # no public way to set the measured rate: a rate that allows ``iterations``, and the capped solver rebuilt
    c._capped = None
    c._ms_per_iteration = (max_step_ms - NLP_STEP_RESERVE_MS) / (FATROP_ITERATION_MARGIN * (iterations + 0.5))
    c._capped_solver(max_step_ms)
    assert c.capped_for == (max_step_ms, iterations)
    return c


def _noise_free_run(sc, c, steps: int, max_step_ms: float):
    """States, and ``(decision, control plan)`` per step, the robot moved by the mean dynamics (no reset:
    the warm-up holds)."""
    from mpc.dynamics import unicycle_step

    states, out = [np.array(sc.start, dtype=float)], []
    for k in range(steps):
        d = c(k, states[-1], max_step_ms=max_step_ms)
        out.append((d, c.control_plan))
        states.append(unicycle_step(states[-1], d.u, sc.dt))
    return states, out


def test_fatrops_iteration_cap_comes_from_its_measured_rate_and_cuts_are_marked(default_scenario):
    c = _fatrop_capped_at(default_scenario, 1)
    _, run = _noise_free_run(default_scenario, c, 6, 3.0)
    # fatrop counts its starting point as an iteration: cut at 1, it reports 2
    assert all(d.cut_by is Cut.DEADLINE and d.iterations <= 2 for d, _ in run[1:])


def test_a_feasible_iterate_cut_by_the_deadline_is_a_plan_of_the_dynamics(default_scenario):
    """Cut after 6 iterations: where the iterate meets the dynamics it is applied (ok, marked), and its
    controls rolled out from the measured error give its plan."""
    from mpc.controllers.warmstart import rollout, window_error

    sc = default_scenario
    c = _fatrop_capped_at(sc, 6)
    states, run = _noise_free_run(sc, c, 20, 3.0)
    feasible = [(k, d, U) for k, (d, U) in enumerate(run) if "feasible iterate" in d.status]
    assert feasible and all(d.ok for _, d, _ in feasible)
    for k, d, U in feasible:
        window = sc.reference_window(k, c.T + 1)
        np.testing.assert_allclose(rollout(sc, window_error(states[k], window), U, window), d.plan - window, atol=1e-5)


def test_no_candidate_plans_past_the_deadline(default_scenario, monkeypatch):
    """The candidate solves start only where a capped solve still fits: never after a cut."""
    from mpc.controllers.budget import NLP_STEP_RESERVE_MS
    from mpc.controllers.nlp import NonlinearMPC

    sc = default_scenario.replace(steps=60)
    calls = []
    monkeypatch.setattr(NonlinearMPC, "_candidates", lambda self, *a: calls.append(a) or (a[-2], a[-1], {}))
    c = make_controller("ipopt", sc)
    simulate(sc, c, max_step_ms=NLP_STEP_RESERVE_MS + 0.01)
    assert not calls
    simulate(sc, c)
    assert calls  # without the deadline they run (a disc is near on this stretch)


def test_ipopt_solves_its_candidate_plans_within_the_deadline(default_scenario):
    """Under a deadline with time to spare IPOPT solves its candidate plans as without one (the same run); with
    no time for one more solve after the incumbent's, none starts."""
    from mpc.controllers.nlp import NonlinearMPC

    sc = default_scenario.replace(steps=60)  # a disc is near on this stretch
    free = simulate(sc, make_controller("ipopt", sc), seed=3)
    capped = simulate(sc, make_controller("ipopt", sc), seed=3, max_step_ms=500.0)
    solved = [int(n) for n in capped.step_extras["candidates"] if n != ""]
    assert max(solved) >= 2  # steps that chose among two classes' plans
    assert capped.step_extras["candidates"] == free.step_extras["candidates"]
    np.testing.assert_allclose(capped.states, free.states, atol=1e-6)
    c = make_controller("ipopt", sc)
    c.warm_up(np.array(sc.start), 500.0)
    starts = []
    original = NonlinearMPC._solve_from

    def solve_from(self, *args, candidate=False, **kwargs):
        starts.append(candidate)
        result = original(self, *args, candidate=candidate, **kwargs)
        if not candidate:  # the incumbent's solve leaves no time: the deadline is 0.5 ms away afterwards
            self._deadline = time.perf_counter() + 5e-4
        return result

    with pytest.MonkeyPatch.context() as m:
        m.setattr(NonlinearMPC, "_solve_from", solve_from)
        for k in range(40):
            c(k, free.states[k], max_step_ms=500.0)
    assert starts and not any(starts)


def test_a_candidate_cut_by_the_deadline_is_chosen_only_if_its_rollout_misses_the_discs(trap):
    """IPOPT's candidate solves stopped after 3 iterations by the watch (as a deadline would): the choice sees
    a cut plan only where its controls rolled out stay out of every disc, and the run says which it took."""
    from mpc.controllers import nlp
    from mpc.controllers.budget import AFTER_SOLVE_MS
    from mpc.controllers.candidates import CandidatePlanner

    cut_ids, seen, steps = set(), [], {"cut": 0}
    watch_eval, solve_from = nlp.DeadlineWatch.eval_buffer, nlp.NonlinearMPC._solve_from
    finish = CandidatePlanner.finish

    def eval_buffer(self, arg, res):
        self.calls = 0 if self.after_ms == AFTER_SOLVE_MS else getattr(self, "calls", 0) + 1
        watch_eval(self, arg, res)
        if self.calls >= 3:  # a candidate's solve (the watch leaves it room for the choice): stop it now
            np.frombuffer(res[0], dtype=np.float64)[0] = 1.0
        return 0

    def solve_from_recorded(self, *args, **kwargs):
        out = solve_from(self, *args, **kwargs)
        if out.cut == "deadline":
            steps["cut"] += 1
            cut_ids.add(id(out.solution))
        return out

    def finish_recorded(self, x, window, solved, U, cost, penalty, terminal=None, **kwargs):
        rows = {key: i for i, key in enumerate(solved)}
        key = finish(self, x, window, solved, U, cost, penalty, terminal, **kwargs)
        cut = [rows[k] for k, sol in solved.items() if id(sol) in cut_ids]  # the cut plans the choice saw
        if cut:
            seen.append(self.rollout_costs(x, window, U[cut], cost, penalty, terminal)[1])
        return key

    with pytest.MonkeyPatch.context() as m:
        m.setattr(nlp.DeadlineWatch, "eval_buffer", eval_buffer)
        m.setattr(nlp.NonlinearMPC, "_solve_from", solve_from_recorded)
        m.setattr(CandidatePlanner, "finish", finish_recorded)
        run = simulate(trap, make_controller("ipopt", trap), seed=1, max_step_ms=500.0)
    assert steps["cut"] > 0 and seen  # candidates were cut, and some reached the choice
    assert all((depth == 0.0).all() for depth in seen)
    assert any("the chosen candidate cut by the deadline" in s for s in run.status)


@pytest.mark.benchmark
@pytest.mark.parametrize("solver", ["ipopt", "fatrop"])
def test_the_nlp_meets_its_deadline(default_scenario, solver):
    for seed in range(10, 15):
        r = simulate(default_scenario, make_controller(solver, default_scenario), seed=seed, max_step_ms=3.0)
        assert r.step_ms.max() <= 3.0 + DEADLINE_OVERHEAD_MS
        assert r.summary()["collisions"] == 0


def test_benchmark_tail_pools_each_familys_steps(capsys):
    """lab.benchmarks.tail (the tails part's code): one row per family and the pooled row, median <= p99
    <= max per cell, the pooled figures those of every run's steps together (counted, not timed)."""
    from mpc.suite.runner import run_suite

    from lab.benchmarks import tail as benchmark_tail
    from lab.parts.tails import tail_stats

    result = run_suite("osqp,ipopt", "default,waypoints", instances=1, seeds=1, steps=6)
    stats = tail_stats(result)
    for s in ("osqp", "ipopt"):
        steps = [r.result.step_ms for r in result.runs if r.solver == s]
        pooled = np.concatenate(steps)
        assert stats["all", s]["steps"] == pooled.size == 12
        assert stats["all", s]["max"] == pooled.max() and stats["all", s]["median"] == np.median(pooled)
        for fam in ("default", "waypoints"):
            t = stats[fam, s]
            assert t["median"] <= t["p99"] <= t["max"] and t["steps"] == 6
    assert benchmark_tail.main(["--families", "default", "--steps", "4"]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| ")]
    assert [r.split("|")[1].strip() for r in rows] == ["family", "default", "all"]
