"""dp on every scenario: finite horizons (backward induction), outer grid nodes, policy files and their refusals."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mpc import Scenario, make_controller, simulate
from mpc.cli import main as cli_main
from mpc.errors import GridError, OptionError, PolicyFileError
from mpc.io import trajectory_csv
from mpc.scenario import WaypointReference, load_scenario

from dp.grid import Axis, GridSpec
from dp.model import GridMDP, Horizon, ModelOptions, horizon_of
from dp.policy import FORMAT_VERSION, load_policy, save_policy, solve_policy
from dp.solvers import backward_induction, solve

TINY = GridSpec(n_x=7, n_y=7, n_theta=8, xy_max=1.2, cluster_xy=0.3, cluster_theta=0.2, n_v=3, n_w=3)
SMALL = GridSpec(n_x=11, n_y=11, n_theta=10, xy_max=1.2, cluster_xy=0.5, cluster_theta=0.4, n_v=5, n_w=5)


def waypoint_scenario(steps: int = 8) -> Scenario:
    """A short L-shaped waypoint path (not periodic) past an obstacle."""
    pts = [(-1.0 + 0.3 * i, -1.0) for i in range(6)] + [(0.5, -1.0 + 0.3 * i) for i in range(1, 6)]
    return Scenario.default().replace(
        name="wp", reference=WaypointReference(points=tuple(pts)), steps=steps, start=(-1.1, -0.9, 0.0)
    )


def test_horizon_of_scenarios():
    assert horizon_of(Scenario.default()) == Horizon(100, periodic=True)
    assert horizon_of(Scenario.default().replace(steps=60)) == Horizon(60, periodic=False)
    assert horizon_of(waypoint_scenario(8)) == Horizon(8, periodic=False)
    assert horizon_of(load_scenario("corner")) == Horizon(60, periodic=False)


# ----------------------------------------------------------------------------- backward induction
def test_backward_sweep_equals_value_iteration_on_a_small_non_periodic_case():
    """One backward sweep against VI on the exported tabular MDP (terminal stage absorbing at
    cost (1 - gamma) V_N), solved to 1e-9."""
    mdp = GridMDP(waypoint_scenario(6), TINY, ModelOptions(gamma=0.9), dtype=np.float64)
    ours = solve(mdp, "gpi")
    assert ours.method == "backward" and ours.converged and ours.error_bound == 0.0
    assert ours.value.shape == (7,) + TINY.stage_shape and ours.policy.shape == (6,) + TINY.stage_shape
    flat = solve(mdp.to_sparse(), "vi", tol=1e-9, max_iter=10_000)
    assert flat.converged
    np.testing.assert_allclose(ours.value.reshape(-1), flat.value[0], rtol=1e-9, atol=1e-7)


def test_backward_sweep_with_gamma_one_equals_the_explicit_recursion():
    """gamma = 1 (allowed on a finite horizon): V_t = min_a c + P V_{t+1} with the sparse rows."""
    sc = waypoint_scenario(5)
    mdp = GridMDP(sc, TINY, ModelOptions(gamma=1.0), dtype=np.float64)
    ours = backward_induction(mdp)
    rows = GridMDP(sc, TINY, ModelOptions(gamma=0.5), dtype=np.float64).to_sparse()  # same rows and costs
    ns, m = int(np.prod(TINY.stage_shape)), mdp.n_controls
    V = np.zeros(rows.n_states)
    V[5 * ns :] = mdp.terminal_value().reshape(-1)
    for t in range(4, -1, -1):
        r = slice(t * ns * m, (t + 1) * ns * m)
        Q = (rows.costs[r] + rows.P[r] @ V).reshape(ns, m)
        V[t * ns : (t + 1) * ns] = Q.min(1)
    np.testing.assert_allclose(ours.value.reshape(-1), V, rtol=1e-10, atol=1e-8)


def test_long_finite_horizon_on_a_periodic_reference_equals_the_periodic_solution():
    sc = Scenario.default()
    model = ModelOptions(gamma=0.9)
    periodic = solve(GridMDP(sc, TINY, model, dtype=np.float64), "vi", tol=1e-8, max_iter=100)
    assert periodic.converged
    finite = backward_induction(GridMDP(sc, TINY, model, dtype=np.float64, horizon=Horizon(400, periodic=False)))
    # |V_t - V*_t| <= gamma^(N - t) max |V_N - V*|: below 1e-9 for t <= 200
    V_star = periodic.value[np.arange(201) % 100]
    np.testing.assert_allclose(finite.value[:201], V_star, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(finite.policy[:100], periodic.policy)


def test_periodic_problem_refuses_gamma_one():
    with pytest.raises(GridError, match="gamma must be < 1"):
        GridMDP(Scenario.default(), TINY, ModelOptions(gamma=1.0))
    with pytest.raises(GridError, match=r"gamma must be in \(0, 1\]"):
        ModelOptions(gamma=1.5)


# ----------------------------------------------------------------------------- outer nodes
def test_outer_nodes_extend_the_axis_geometrically():
    a = Axis(25 + 8, 1.2, 0.6, n_far=4, far_width=6.0)
    x = a.nodes
    inner = Axis(25, 1.2, 0.6).nodes
    np.testing.assert_array_equal(x[4:-4], inner)
    assert x[0] == -6.0 and x[-1] == 6.0 and np.all(np.diff(x) > 0)
    outer = np.diff(x[-6:])  # the last inner cell, then 4 outer ones
    ratio = outer[1:] / outer[:-1]
    np.testing.assert_allclose(ratio, ratio[0], rtol=1e-9)  # one growth factor from the inner spacing
    g = GridSpec(n_far=3, far_xy=5.0)
    assert g.stage_shape == (17, 31, 31) and g.x_axis.hi == 5.0


@pytest.mark.parametrize(
    "fields, name",
    [
        ({"n_far": 2}, "far_xy"),
        ({"far_xy": 4.0}, "n_far"),
        ({"n_far": 2, "far_xy": 1.0}, "far_xy"),
        ({"n_x": 500}, "n_x"),
        ({"n_far": -1, "far_xy": 3.0}, "n_far"),
        ({"xy_max": 0.0}, "xy_max"),
        ({"cluster_xy": 1.5}, "cluster_xy"),
    ],
)
def test_grid_options_out_of_range_are_named(fields, name):
    with pytest.raises(GridError, match=name):
        GridSpec(**fields)


def test_controller_grid_option_out_of_range_is_one_named_error():
    with pytest.raises(OptionError, match="gpi: .*n_far"):
        make_controller("gpi", Scenario.default(), grid={"n_far": 0}, cache=False)  # the preset's far_xy needs it
    with pytest.raises(OptionError, match="gpi: gamma"):
        make_controller("gpi", Scenario.default(), gamma=1.0, grid=TINY.to_dict(), cache=False)


# ----------------------------------------------------------------------------- controller and policy files
@pytest.fixture(scope="module")
def corner():
    return load_scenario("corner")


@pytest.fixture(scope="module")
def corner_policy(corner):
    pol, res = solve_policy(corner, SMALL)
    assert res.method == "backward"
    return pol


def test_waypoint_path_tracks_without_collision(corner, corner_policy, tmp_path):
    path = save_policy(corner_policy, tmp_path / "corner.npz")
    ctrl = make_controller("gpi", corner, policy=str(path))
    run = simulate(corner, ctrl, seed=3)
    m = run.metrics
    assert m["collisions"] == 0 and m["rms_position_error"] < 0.4 and run.ok.all()
    d = ctrl(corner.steps + 5, run.states[-1])  # past the horizon: the last stage's law
    assert d.ok and d.extras["past_horizon"]


def test_policy_file_refusals_name_the_problem(corner, corner_policy, tmp_path):
    path = save_policy(corner_policy, tmp_path / "corner.npz")
    assert load_policy(path, corner).horizon == Horizon(60, periodic=False)
    with pytest.raises(PolicyFileError, match="finite horizon of 60 steps.*needs a finite horizon of 40 steps"):
        load_policy(path, corner.replace(steps=40))
    with pytest.raises(PolicyFileError, match="needs the periodic problem"):
        load_policy(path, Scenario.default())
    with pytest.raises(PolicyFileError, match="another scenario"):
        load_policy(path, corner.replace(safety_margin=0.3))
    # a file of the previous format (version 1: no horizon entry)
    with np.load(path) as z:
        old = {k: z[k] for k in z.files if k != "horizon"}
    old["format_version"] = np.array(1)
    np.savez(tmp_path / "v1.npz", **old)
    with pytest.raises(PolicyFileError, match=f"format version 1; this version reads {FORMAT_VERSION}"):
        load_policy(tmp_path / "v1.npz")


def test_cli_solve_on_a_waypoint_path_and_refusals(tmp_path, capsys):
    out = tmp_path / "corner.npz"
    rc = cli_main(["gpi", "solve", "--scenario", "corner", "--preset", "small", "--out", str(out)])
    assert rc == 0
    info = json.loads(out.with_suffix(".json").read_text())
    assert info["method"] == "backward" and info["converged"] and info["states"] == 61 * 12 * 15 * 15
    rc = cli_main(["gpi", "info", str(out), "--scenario", "far_start"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "periodic problem" in err[0]


def test_off_grid_errors_are_reported_not_hidden(corner, corner_policy):
    ctrl = make_controller("gpi", corner, policy=None, grid=SMALL.to_dict(), cache=False)
    x = np.array(corner.start) + np.array([0.0, 1.6, 0.0])  # 1.6 m off the path, the grid ends at 1.2 m
    d = ctrl(0, x)
    assert d.ok and d.extras["off_grid"] and d.extras["off_grid_m"] == pytest.approx(0.4, abs=1e-9)
    assert not ctrl(0, np.array(corner.start)).extras["off_grid"]
    run = simulate(corner, ctrl, seed=0)
    assert run.column("off_grid").shape == (corner.steps,) and not run.column("off_grid").any()
    off = simulate(corner.replace(start=tuple(x)), ctrl, seed=0)  # same policy: the start is not part of it
    off_grid = off.column("off_grid")
    assert off_grid[0] and off_grid.sum() < 10 and off.metrics["collisions"] == 0
    rows = [r.split(",") for r in trajectory_csv(off).splitlines()]
    col = rows[0].index("off_grid")
    assert rows[1][col] == "1" and rows[-1][col] == ""


# ----------------------------------------------------------------------------- the collision term
def test_next_collision_is_charged_at_the_mean_next_position():
    """The model's transition penalty at a node equals the term at error_step's mean plus r_{t+1} (float32)."""
    from mpc.dynamics import error_step

    sc = Scenario.default()
    mdp = GridMDP(sc, TINY, ModelOptions(collision_model="next"), dtype=np.float64)
    ax_th, ax_x, ax_y = mdp.axes
    rng = np.random.default_rng(2)
    for _ in range(50):
        t, i, v, x, y = (int(rng.integers(n)) for n in (mdp.n_stages, ax_th.n, TINY.n_v, ax_x.n, ax_y.n))
        e = np.array([ax_x.nodes[x], ax_y.nodes[y], ax_th.nodes[i]])
        u = mdp.controls[v * TINY.n_w]
        r = sc.reference_at(np.array([t, t + 1]))
        m = error_step(e, u, r[0], r[1], sc.dt)
        expect = mdp.collision(np.array(m[0] + r[1, 0]), np.array(m[1] + r[1, 1]))
        assert mdp.next_collision(t)[i, v, x, y] == pytest.approx(float(expect), rel=1e-6, abs=1e-9)
