"""Guides (mpc.controllers.guide): an MPC linearised around another plan; the GPI guide and its presets.

Checked against independent behaviour: a guide that proposes the unguided controller's own shifted plan
reproduces its run; on a disc near a straight path the guided MPC passes on the side GPI itself takes,
mirrored with the layout; a scenario GPI cannot serve refuses the guided controller (one line, exit 2,
nothing written).  The rollout itself is checked against the GPI controller in tests/test_rollout.py.
"""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from mpc.cli import main
from mpc.controllers.guide import GuidePlan, guide_errors
from mpc.controllers.warmstart import reanchor_plan, shift_plan, window_error
from mpc.dynamics import error_step
from mpc.errors import OptionError
from mpc.registry import get, make_controller
from mpc.scenario import Obstacle, Scenario, WaypointReference
from mpc.simulate import simulate


class OwnShiftedPlan:
    """A guide that proposes what the unguided step would linearise around: the controller's own last solution
    shifted by a step, re-anchored at the measured error and its last state extended by one nonlinear step."""

    def __init__(self) -> None:
        self.controller = None

    def plan(self, k: int, x: np.ndarray, T: int) -> GuidePlan:
        c = self.controller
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
    guided_controller = make_controller(solver, sc, guide=own, **options)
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
    costs = [float(r["guide_cost"]) for r in rows[1:]]  # step 0 is the cold start, before any guide
    assert all(math.isfinite(c) and c > 0 for c in costs) and rows[0]["guide_cost"] == ""
    assert {r["left_guide"] for r in rows[1:]} <= {"0", "1"}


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
