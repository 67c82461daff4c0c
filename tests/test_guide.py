"""Guides (mpc.controllers.guide): an MPC linearised around another plan; the GPI guide and its presets.

Checked against independent behaviour: a guide that proposes the unguided controller's own shifted plan
(and no plan at a cold start) reproduces its run; on a disc near a straight path the guided MPC passes on
the side GPI itself takes, mirrored with the layout; the check's two costs recomputed step by step from
the plans it was given (a rollout by unicycle_step, TrackingCost.plan_cost, GPI's value by
dp.grid.interpolate, the margins point by point), and the control applied is the cheaper plan's; the check's
compiled gate against the margins' test written in numpy, on the margins' edges too; on
held_corner the guided presets stay within 1.10x of GPI's cost where without the check they
turn in place at the held point; a scenario GPI cannot serve refuses the guided controller (one line, exit
2, nothing written).  The rollout itself is checked against the GPI controller in tests/test_rollout.py.
"""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from mpc.cli import main
from mpc.controllers.candidates import COLLISION_COST
from mpc.controllers.guide import (
    CHECK_PENALTY,
    Applied,
    GuideCheck,
    GuidePlan,
    compiled,
    enters_margins,
    guide_errors,
    moving_steps,
)
from mpc.controllers.warmstart import reanchor_plan, shift_plan, window_error
from mpc.cost import TrackingCost
from mpc.dynamics import error_step, unicycle_step
from mpc.errors import OptionError
from mpc.geometry import wrap_angle
from mpc.registry import get, make_controller
from mpc.scenario import Obstacle, Scenario, WaypointReference, load_scenario
from mpc.simulate import simulate

from dp.grid import interpolate

HELD_CORNER = load_scenario("held_corner")


class OwnShiftedPlan:
    """A guide that proposes what the unguided step would linearise around: the controller's own last solution
    shifted by a step, re-anchored at the measured error and its last state extended by one nonlinear step;
    no plan where the controller has no solution to go on from (its cold start)."""

    def __init__(self) -> None:
        self.controller = None

    def plan(self, k: int, x: np.ndarray, T: int) -> GuidePlan | None:
        c = self.controller
        if getattr(c, "_z", None) is None and getattr(c, "_warm", None) is None:
            return None
        sc = c.scenario
        window = sc.reference_window(k, T + 1)
        e0 = window_error(x, window)
        if hasattr(c, "qp"):  # the QP's primal z = (E, U, S)
            E, U, _ = (a.copy() for a in c.qp.unpack(c._z[c.qp.shift_x]))
        else:  # the NLP's
            E, U, _ = (shift_plan(a) for a in c.problem.unpack(c._warm[0]))
        reanchor_plan(E, e0)
        E[-1] = error_step(E[-2], U[-1], window[-2], window[-1], sc.dt)
        return GuidePlan(E + window, U)


@pytest.mark.parametrize("solver", ["osqp", "osqp-sqp", "ipopt"])
def test_a_guide_proposing_the_own_shifted_plan_reproduces_the_unguided_run(default_scenario, solver):
    sc = default_scenario.replace(steps=40)
    options = {"candidates": False} if solver == "ipopt" else {}
    plain = simulate(sc, make_controller(solver, sc, **options), seed=3, record_plans=True)
    own = OwnShiftedPlan()
    guided_controller = make_controller(solver, sc, guide=own, guide_check=False, **options)
    own.controller = guided_controller
    guided = simulate(sc, guided_controller, seed=3, record_plans=True)
    np.testing.assert_allclose(guided.controls, plain.controls, atol=1e-8)
    for a, b in zip(guided.plans[1:], plain.plans[1:], strict=True):
        np.testing.assert_allclose(a, b, atol=1e-8)
    assert guided.column("left_guide", 0.0)[1:].sum() == 0  # the applied plan stays in its guide's class


def test_the_guide_plans_errors_start_at_the_measured_error_and_keep_the_heading_continuous():
    window = np.array([[0.0, 0.0, 3.1], [0.3, 0.0, 3.2], [0.6, 0.0, 3.3]])  # the window's heading unwrapped
    X = np.array([[0.1, 0.2, -3.0], [0.4, 0.1, -2.9], [0.7, 0.0, -2.95]])  # states wrapped, across -pi
    e0 = window_error(X[0], window)
    E = guide_errors(GuidePlan(X, np.zeros((2, 2))), window, e0)
    assert np.array_equal(E[0], e0)
    np.testing.assert_allclose(E[:, :2], X[:, :2] - window[:, :2])
    np.testing.assert_allclose(np.diff(E[:, 2]), np.diff(np.unwrap(X[:, 2])) - np.diff(window[:, 2]), atol=1e-12)
    assert np.abs(E[:, 2]).max() < 0.5


def _corridor(mirror: bool) -> Scenario:
    """A straight waypoint path along y = 0 with a disc just off it (mirrored: the other side of the axis)."""
    side = -1.0 if mirror else 1.0
    points = [(-2.5 + 0.3 * k, 0.0) for k in range(20)]
    return Scenario(
        name="corridor-mirror" if mirror else "corridor",
        steps=40,
        start=(-2.5, 0.0, 0.0),
        reference=WaypointReference(points=points),
        obstacles=(Obstacle((0.0, side * 0.08), 0.45),),
    )


def _side(run) -> int:
    """The side (+1 left, -1 right of the path's direction) on which the run passes the disc at x = 0."""
    X = run.states
    i = int(np.argmin(np.abs(X[:, 0])))
    return 1 if X[i, 1] > 0 else -1


@pytest.mark.slow
def test_the_guided_mpc_passes_a_disc_on_the_side_gpi_takes_mirrored_with_the_layout():
    sides = {}
    for mirror in (False, True):
        sc = _corridor(mirror)
        gpi = simulate(sc, make_controller("gpi", sc), noise=False)
        guided = simulate(sc, make_controller("osqp-gpi", sc), noise=False)
        assert gpi.metrics["collisions"] == guided.metrics["collisions"] == 0
        assert _side(guided) == _side(gpi)
        sides[mirror] = _side(gpi)
    assert sides[False] == -sides[True]  # GPI goes round the side away from the disc's offset, both ways


def test_the_presets_are_registered_with_their_options():
    for name in ("osqp-gpi", "osqp-sqp-gpi", "ipopt-gpi"):
        entry = get(name)
        assert dict(entry.defaults)["guide"] == "gpi" and entry.available
    assert dict(get("osqp-sqp-gpi").defaults)["sqp_iters"] == 3
    assert dict(get("ipopt-gpi").defaults)["candidates"] is False
    with pytest.raises(OptionError, match="osqp: guide: must be one of none, gpi, got 'gpo'"):
        make_controller("osqp", Scenario.default(), guide="gpo")


def test_a_guided_run_records_what_the_guide_did(default_scenario, tmp_path):
    out = tmp_path / "run"
    assert main(["run", "--solver", "osqp", "--guide", "gpi", "--steps", "12", "--out", str(out), "--no-plot"]) == 0
    with (out / "trajectory.csv").open() as f:
        rows = list(csv.DictReader(f))[:12]
    # every step has the guide's plan, the cold start at step 0 too (it starts from it)
    for key in ("guide_cost", "check_refined", "check_guide"):
        values = [float(r[key]) for r in rows]
        assert all(math.isfinite(c) and c > 0 for c in values), key
    assert {r["left_guide"] for r in rows} <= {"0", "1"}
    assert {r["applied"] for r in rows} <= {"refined", "guide"}
    for r in rows:  # the one applied is the one that costs less (the guide's on a tie)
        assert (r["applied"] == "guide") == (float(r["check_guide"]) <= float(r["check_refined"]))


def test_the_check_is_an_option_of_a_guided_mpc_only():
    with pytest.raises(OptionError, match="guide_check: has no effect without a guide"):
        make_controller("osqp", Scenario.default(), guide_check=False)
    assert make_controller("osqp-gpi", HELD_CORNER, guide_check=False).check is None


class CheckSpy:
    """Wraps a controller's check: what it was given and what it decided, step by step."""

    def __init__(self, check) -> None:
        self.check, self.calls = check, []

    def __call__(self, k, x, window, U, plan, terminal=None):
        verdict = self.check(k, x, window, U, plan, terminal)
        self.calls.append((k, np.array(x), np.array(window), np.array(U), plan, verdict))
        return verdict


def _independent_cost(sc: Scenario, x, window, U, h: int, value) -> float:
    """A plan's cost by the check's yardstick, written out: the controls stepped through unicycle_step from
    ``x`` for ``h`` steps, TrackingCost.plan_cost with ``value`` (or l_T) at step ``h``, and the margins
    point by point (each disc and each face of the box), at CHECK_PENALTY and COLLISION_COST per metre."""
    cost = TrackingCost.from_weights(sc.cost)
    X = [np.asarray(x, dtype=float)]
    for t in range(h):
        X.append(unicycle_step(X[-1], U[t], sc.dt))
    X = np.array(X)
    E = X - window[: h + 1]
    E[:, 2] = wrap_angle(E[:, 2])
    total = cost.plan_cost(E, U[:h], value)
    m = sc.safety_margin
    xmin, xmax, ymin, ymax = sc.limits.workspace
    for px, py, _ in X[1:]:
        into = [max(xmin + m - px, px - xmax + m, ymin + m - py, py - ymax + m)]
        into += [o.radius + m - math.dist((px, py), o.center) for o in sc.obstacles]
        total += sum(CHECK_PENALTY * max(d, 0.0) + COLLISION_COST * max(d - m, 0.0) for d in into)
    return total


@pytest.mark.parametrize("solver", ["osqp-gpi", "ipopt-gpi"])
def test_the_check_compares_the_plans_by_their_cost_and_applies_the_cheaper(solver):
    sc = HELD_CORNER
    controller = make_controller(solver, sc)
    spy = controller.check = CheckSpy(controller.check)
    run = simulate(sc, controller, seed=48)
    gpi = make_controller("gpi", sc)
    S = gpi.horizon.stages
    applied = set()
    for k, x, window, U, plan, verdict in spy.calls:
        h = max(moving_steps(window), 1)
        value = None
        if h < len(U):  # the reference stops in the window: GPI's value from the stop, read independently
            V = np.asarray(gpi.policy.value[min(k + h, S)], dtype=float)
            value = lambda e, V=V: float(interpolate(V, gpi.axes, np.asarray(e)[[2, 0, 1]][None])[0])  # noqa: E731
        refined = _independent_cost(sc, x, window, U, h, value)
        guide = _independent_cost(sc, x, window, np.asarray(plan.U), h, value)
        assert verdict.horizon == h
        np.testing.assert_allclose([verdict.refined, verdict.guide], [refined, guide], rtol=1e-9, atol=1e-9)
        assert verdict.applied is (Applied.GUIDE if guide <= refined else Applied.REFINED)
        want = plan.U[0] if verdict.applied is Applied.GUIDE else U[0]
        np.testing.assert_allclose(run.controls[k], want, atol=1e-12)
        applied.add(verdict.applied)
    assert applied == {Applied.GUIDE, Applied.REFINED}  # both happen on this run
    assert [str(a) for a in run.step_extras["applied"]] == [str(c[-1].applied) for c in spy.calls]


def test_the_checks_gate_is_the_margin_test_in_numpy_compiled_or_not():
    """The compiled gate and its plain-Python loop against the margins written in numpy (``|p - c| - half > 0``
    on an axis of the box, ``sum((p - c)**2) < r**2`` for a disc), on random plans and on points put exactly on
    the box's margin, a float either side, and on a disc's margin circle."""
    check = GuideCheck(HELD_CORNER, TrackingCost.from_weights(HELD_CORNER.cost), make_controller("gpi", HELD_CORNER))
    args = (check.box_center, check.box_half, check.centers, check.radii2)
    rng = np.random.default_rng(0)
    xmin, xmax, ymin, ymax = HELD_CORNER.limits.workspace
    on_edge = check.box_center[0] + check.box_half[0]
    edge = [np.nextafter(on_edge, -np.inf), on_edge, np.nextafter(on_edge, np.inf)]
    c, r = check.centers[0], math.sqrt(check.radii2[0])
    seen = set()
    for trial in range(400):
        X = np.zeros((2, 11, 3))
        X[..., 0] = rng.uniform(xmin, xmax, (2, 11))
        X[..., 1] = rng.uniform(ymin, ymax, (2, 11))
        if trial % 4 == 1:
            X[1, 3, 0] = edge[trial % 3]
        elif trial % 4 == 2:  # on the disc's margin circle, to rounding
            a = rng.uniform(0.0, 2.0 * math.pi)
            X[0, 5, :2] = c + r * np.array([math.cos(a), math.sin(a)])
        h = int(rng.integers(1, 11))
        p = X[:, 1 : h + 1, :2]
        rel = p[:, :, None, :] - check.centers
        want = bool(
            ((np.abs(p - check.box_center) - check.box_half) > 0).any()
            or ((rel * rel).sum(axis=3) < check.radii2).any()
        )
        assert compiled(enters_margins)(X, h, *args) is want
        assert enters_margins(X, h, *args) is want
        seen.add(want)
    assert seen == {True, False}


@pytest.mark.slow
def test_at_a_held_corner_the_guided_presets_keep_to_gpis_cost():
    """held_corner, seeds where the unchecked refiners turned in place at the held point."""
    sc = HELD_CORNER
    gpi = make_controller("gpi", sc)
    for seed in (42, 44, 48):
        base = simulate(sc, gpi, seed=seed).metrics["closed_loop_cost"]
        for solver in ("osqp-gpi", "osqp-sqp-gpi", "ipopt-gpi"):
            run = simulate(sc, make_controller(solver, sc), seed=seed)
            assert run.metrics["collisions"] == 0
            assert run.metrics["closed_loop_cost"] <= 1.10 * base, (solver, seed)
    unchecked = simulate(sc, make_controller("osqp-gpi", sc, guide_check=False), seed=48)
    assert unchecked.metrics["closed_loop_cost"] > 1.5 * simulate(sc, gpi, seed=48).metrics["closed_loop_cost"]


def _write(path, text: str):
    path.write_text(text)
    return str(path)


def test_a_guide_gpi_cannot_serve_is_refused_in_one_line_with_nothing_written(tmp_path, capsys, monkeypatch):
    # a periodic reference whose period makes the GPI policy (121 M states, about 1.8 GiB to solve) too large for a
    # machine with 1 GiB available
    monkeypatch.setenv("MPC_TRACK_MEMORY", "1G")
    period = 6000
    huge = _write(
        tmp_path / "huge.toml",
        f"steps = {period}\n[reference]\nperiod_steps = {period}\n"
        f"frequency = [{2 * math.pi / (period * 0.5)!r}, {6 * math.pi / (period * 0.5)!r}]\n",
    )
    out = tmp_path / "never"
    for argv in (
        ["run", "--solver", "osqp-gpi", "--scenario", huge, "--out", str(out)],
        ["run", "--solver", "ipopt", "--guide", "gpi", "--scenario", huge, "--out", str(out)],
        ["compare", "--solvers", "osqp,osqp-sqp-gpi", "--scenario", huge, "--seeds", "1", "--out", str(out)],
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "guide=gpi" in err[0] and "too large" in err[0], err
        assert not out.exists()
