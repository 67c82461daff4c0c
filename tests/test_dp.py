"""dp: grids, transitions, solvers, the GPI controller, policy files and the gpi CLI (small grids, fast)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from mpc import Scenario, make_controller, simulate
from mpc.cli import gpi as gpi_command
from mpc.cli import main as cli_main
from mpc.dynamics import error_step
from mpc.errors import OptionError
from mpc.geometry import wrap_angle

from dp.grid import Axis, GridError, GridSpec, interpolate, preset
from dp.model import GridMDP, ModelOptions
from dp.policy import PolicyFileError, cache_path, cached_solve, load_policy, save_policy, solve_policy
from dp.solvers import SparseMDP, optimal_sweep, solve

TINY = GridSpec(n_x=7, n_y=7, n_theta=8, xy_max=1.2, cluster_xy=0.3, cluster_theta=0.2, n_v=3, n_w=3)


@pytest.fixture(scope="module")
def scenario():
    return Scenario.default()


@pytest.fixture(scope="module")
def tiny(scenario):
    return GridMDP(scenario, TINY, ModelOptions(gamma=0.95), dtype=np.float64)


@pytest.fixture(scope="module")
def tiny_sparse(tiny):
    return tiny.to_sparse()


# ----------------------------------------------------------------------------- a textbook MDP
def puterman():
    """Puterman (1994), Sec. 3.1 / Ex. 6.4.1: two states, rewards as costs (negated).

    s1: a11 stays w.p. .5 (reward 5), a12 moves to s2 (reward 10); s2: a21 stays (reward -1).
    With lambda = 0.95: v*(s2) = -1 / 0.05 = -20, v*(s1) = max(5 + .95(.5 v1 + .5 v2), 10 + .95 v2)
    -> a11: v1 = (5 - 9.5) / 0.525 = -8.571..., a12: 10 - 19 = -9  =>  v*(s1) = -8.5714 (a11).
    A second action in s2 duplicates a21 so the action sets have equal size.
    """
    costs = -np.array([[5.0, 10.0], [-1.0, -1.0]])
    P = np.zeros((2, 2, 2))
    P[0, 0] = [0.5, 0.5]
    P[0, 1] = [0.0, 1.0]
    P[1, 0] = [0.0, 1.0]
    P[1, 1] = [0.0, 1.0]
    return SparseMDP.from_dense(costs, P, 0.95)


@pytest.mark.parametrize("method", ["vi", "pi", "gpi"])
def test_puterman_two_state(method):
    mdp = puterman()
    res = solve(mdp, method, tol=1e-8, max_iter=10_000)
    v1 = -(5 - 0.95 * 0.5 * 20) / (1 - 0.95 * 0.5)  # cost of s1 = -(reward 5 + .95 (.5 v1 + .5 (-20)))
    assert res.converged
    np.testing.assert_allclose(res.value[0], [v1, 20.0], atol=1e-7)  # costs = -rewards: v*(s1) = -8.5714
    assert res.policy[0].tolist() == [0, 0]
    assert res.error_bound <= 1e-8


def test_methods_agree_and_max_iter_is_honoured():
    mdp = puterman()
    vals = [solve(mdp, m, tol=1e-9, max_iter=10_000).value for m in ("vi", "pi", "gpi")]
    np.testing.assert_allclose(vals[0], vals[1], atol=1e-8)
    np.testing.assert_allclose(vals[0], vals[2], atol=1e-8)
    r = solve(mdp, "vi", tol=1e-12, max_iter=3)
    assert r.iterations == 3 and not r.converged and len(r.residuals) == 3


def test_vi_residual_contracts_by_gamma():
    rng = np.random.default_rng(1)
    n, m = 30, 4
    P = rng.random((n, m, n)) ** 4
    P /= P.sum(-1, keepdims=True)
    mdp = SparseMDP.from_dense(rng.random((n, m)), P, 0.9)
    res = solve(mdp, "vi", tol=1e-10, max_iter=500)
    r = np.array(res.residuals)
    assert np.all(r[1:] <= 0.9 * r[:-1] + 1e-12)
    # and the stated bound holds against the exact answer
    exact = solve(mdp, "pi", tol=1e-13, max_iter=100).value
    assert np.abs(res.value - exact).max() <= res.error_bound + 1e-12


def test_backward_sweeps_contract_by_gamma_to_the_period(tiny):
    res = solve(tiny, "vi", tol=1e-6, max_iter=50)
    r = np.array(res.residuals)
    assert res.converged and res.iterations <= 8
    beta = tiny.gamma**tiny.n_stages
    # after the first sweeps, each sweep's residual is at most gamma times stage 0's change: tiny
    assert r[-1] <= 1e-6 * (1 - beta) / tiny.gamma
    jac = solve(tiny, "vi", tol=1e-3, max_iter=1000, order="jacobi")
    assert jac.iterations > 10 * res.iterations
    assert np.abs(jac.value - res.value).max() <= 1e-3 + 1e-6


# ----------------------------------------------------------------------------- grids and interpolation
def test_axes_nodes_and_clustering():
    a = Axis(11, 1.0, 0.5)
    assert a.nodes[0] == -1 and a.nodes[-1] == 1 and np.all(np.diff(a.nodes) > 0)
    assert np.diff(a.nodes)[5] < np.diff(a.nodes)[0]
    t = Axis(8, periodic=True)
    assert t.nodes[0] == pytest.approx(-math.pi) and len(t.spacing) == 8
    assert t.spacing.sum() == pytest.approx(2 * math.pi)
    with pytest.raises(GridError):
        GridSpec(n_x=1)
    with pytest.raises(GridError):
        preset("nope")


def test_interpolation_exact_on_linear_functions():
    axes = (Axis(9, periodic=True, cluster=0.3), Axis(7, 1.2, 0.4), Axis(6, 0.8))
    th, x, y = np.meshgrid(*(a.nodes for a in axes), indexing="ij")
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-3, 3, 500), rng.uniform(-1.2, 1.2, 500), rng.uniform(-0.8, 0.8, 500)])

    def f(X, Y):  # multilinear in (x, y)
        return 2.0 - 3.0 * X + 0.5 * Y + 0.7 * X * Y

    np.testing.assert_allclose(interpolate(f(x, y) + 0 * th, axes, pts), f(pts[:, 1], pts[:, 2]), atol=1e-12)
    # periodic heading: a function linear within cells is reproduced at the nodes and is continuous
    g = np.sin(th) + x
    at_nodes = interpolate(g, axes, np.stack([th, x, y], -1).reshape(-1, 3))
    np.testing.assert_allclose(at_nodes, g.ravel(), atol=1e-12)
    # clamped outside the box
    assert interpolate(f(x, y) + 0 * th, axes, np.array([[0.0, 5.0, 0.0]]))[0] == pytest.approx(f(1.2, 0.0))


def test_noise_kernel_moments():
    a = Axis(15, 1.2, 0.5)
    B = a.noise_kernel(0.04)
    x = a.nodes
    assert np.all(B >= 0)
    np.testing.assert_allclose(B.sum(1), 1.0, atol=1e-12)
    np.testing.assert_allclose((B @ x)[1:-1], x[1:-1], atol=1e-12)
    np.testing.assert_allclose((B @ x**2 - x**2)[2:-2], 0.04**2, rtol=1e-9)
    assert Axis(8, periodic=True).noise_kernel(0.004, cutoff=1e-2) is None


# ----------------------------------------------------------------------------- the model (transitions)
def test_transition_rows_sum_sign_and_mean(scenario, tiny, tiny_sparse):
    S = tiny_sparse
    assert S.P.shape == (tiny.n_states * tiny.n_controls, tiny.n_states)
    assert S.P.data.min() >= 0
    np.testing.assert_allclose(np.asarray(S.P.sum(1)).ravel(), 1.0, atol=1e-12)
    # the mean of each row against mpc.dynamics.error_step, on rows well inside the grid
    nth, nx, ny = tiny.stage_shape
    ax_th, ax_x, ax_y = tiny.axes
    coords = np.stack(np.meshgrid(ax_th.nodes, ax_x.nodes, ax_y.nodes, indexing="ij"), -1).reshape(-1, 3)
    rng = np.random.default_rng(3)
    checked = 0
    for row in rng.choice(S.P.shape[0], 3000, replace=False):
        s, a = divmod(row, tiny.n_controls)
        t, local = divmod(s, nth * nx * ny)
        th_, x_, y_ = coords[local]
        e = np.array([x_, y_, th_])
        r = scenario.reference_at(np.array([t, t + 1]))
        m = error_step(e, tiny.controls[a], r[0], r[1], scenario.dt)
        inner = ax_x.nodes[1], ax_x.nodes[-2]
        if not (inner[0] < m[0] < inner[1] and inner[0] < m[1] < inner[1]):
            continue
        p = S.P.getrow(row)
        tt, loc = np.divmod(p.indices, nth * nx * ny)
        assert np.all(tt == (t + 1) % tiny.n_stages)
        c = coords[loc]
        mean_xy = p.data @ c[:, 1:]
        np.testing.assert_allclose(mean_xy, m[:2], atol=1e-9)
        dth = wrap_angle(c[:, 0] - m[2])
        assert abs(p.data @ dth) < 1e-9
        checked += 1
    assert checked > 500


def test_structured_backup_equals_sparse_rows(tiny, tiny_sparse):
    rng = np.random.default_rng(0)
    V = rng.random((tiny.n_stages,) + tiny.stage_shape) * 50
    Vj, pol, _ = optimal_sweep(tiny, V, order="jacobi")
    Q = tiny_sparse.q_values(V.reshape(-1))
    np.testing.assert_allclose(Q.min(1), Vj.reshape(-1), rtol=1e-12, atol=1e-9)
    ev = tiny.evaluator(pol)
    for t in (0, 57, 99):
        rows = (np.arange(t * pol[t].size, (t + 1) * pol[t].size)) * tiny.n_controls + pol[t].ravel()
        expect = tiny_sparse.costs[rows] + tiny.gamma * (tiny_sparse.P[rows] @ V.reshape(-1))
        np.testing.assert_allclose(ev.evaluate(t, V[(t + 1) % tiny.n_stages]).ravel(), expect, rtol=1e-12)


def test_grid_solver_matches_a_solve_of_the_exported_mdp(tiny, tiny_sparse):
    ours = solve(tiny, "gpi", tol=1e-6)
    flat = solve(tiny_sparse, "vi", tol=1e-6, max_iter=5000)
    assert ours.converged and flat.converged
    np.testing.assert_allclose(ours.value.reshape(-1), flat.value[0], atol=2e-6)


def test_collision_penalty_where_not_clear(scenario):
    tiny = GridMDP(scenario, TINY, ModelOptions(collision_model="node"))
    c = np.stack([tiny.node_collision(t) for t in range(tiny.n_stages)])
    pos = np.stack(np.meshgrid(TINY.x_axis.nodes, TINY.y_axis.nodes, indexing="ij"), -1)
    clear = scenario.clearance(pos[None] + tiny.refs[: tiny.n_stages, None, None, :2])
    assert np.all((c > 0) == (clear < scenario.safety_margin)) and (c > 0).any()


def test_non_periodic_reference_gets_a_finite_horizon():
    from mpc.scenario import WaypointReference

    sc = Scenario.default().replace(reference=WaypointReference(points=((0, 0), (1, 0), (1, 1))), steps=12)
    mdp = GridMDP(sc, TINY)
    assert not mdp.cyclic and mdp.n_stages == 12 and mdp.n_values == 13
    short = GridMDP(Scenario.default().replace(steps=40), TINY)  # a run shorter than the period
    assert not short.cyclic and short.n_stages == 40


# ----------------------------------------------------------------------------- policies, cache, controller
@pytest.fixture(scope="module")
def small_policy(scenario):
    pol, res = solve_policy(scenario, preset("small"))
    assert res.converged
    return pol


def test_small_grid_tracks_without_collision(scenario, small_policy, tmp_path_factory):
    path = save_policy(small_policy, tmp_path_factory.mktemp("p") / "small.npz")
    ctrl = make_controller("gpi", scenario, policy=str(path))
    run = simulate(scenario, ctrl, seed=10)
    m = run.metrics
    assert m["collisions"] == 0
    assert m["rms_position_error"] < 0.3
    assert run.ok.all()
    lookup = make_controller("gpi", scenario, policy=str(path), mode="lookup")
    assert simulate(scenario, lookup, seed=10, steps=60).metrics["rms_position_error"] < 0.6


def test_policy_round_trip_and_refusals(scenario, small_policy, tmp_path):
    path = save_policy(small_policy, tmp_path / "p.npz")
    back = load_policy(path, scenario)
    np.testing.assert_array_equal(back.value, small_policy.value)
    np.testing.assert_array_equal(back.policy, small_policy.policy)
    assert back.grid == small_policy.grid and back.model == small_policy.model
    other = scenario.replace(cost={"Q": 20.0})
    with pytest.raises(PolicyFileError, match="another scenario"):
        load_policy(path, other)
    with pytest.raises(OptionError, match="another scenario"):
        make_controller("gpi", other, policy=str(path))
    raw = path.read_bytes()
    (tmp_path / "cut.npz").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(PolicyFileError, match="truncated"):
        load_policy(tmp_path / "cut.npz")
    np.savez(tmp_path / "foreign.npz", value=np.zeros(3))
    with pytest.raises(PolicyFileError, match="not a GPI policy"):
        load_policy(tmp_path / "foreign.npz")
    with pytest.raises(PolicyFileError, match="does not exist"):
        load_policy(tmp_path / "missing.npz")


def test_cache_reuses_a_solve(scenario, tmp_path, monkeypatch):
    monkeypatch.setenv("MPC_TRACK_CACHE", str(tmp_path))
    model = ModelOptions()
    pol, hit = cached_solve(scenario, TINY, model)
    assert not hit and cache_path(scenario, TINY, model, 1e-2).is_file()
    again, hit = cached_solve(scenario, TINY, model)
    assert hit
    np.testing.assert_array_equal(again.value, pol.value)
    ctrl = make_controller("gpi", scenario, grid=TINY.to_dict())
    assert ctrl.from_cache
    cache_path(scenario, TINY, model, 1e-2).write_bytes(b"garbage")
    _, hit = cached_solve(scenario, TINY, model)  # a broken entry is solved again
    assert not hit


def test_controller_options_are_checked(scenario):
    with pytest.raises(OptionError):
        make_controller("gpi", scenario, mode="sideways", grid=TINY.to_dict(), cache=False)
    with pytest.raises(OptionError):
        make_controller("gpi", scenario, bogus=1)
    with pytest.raises(OptionError):
        make_controller("gpi", scenario, preset="nope", cache=False)


# ----------------------------------------------------------------------------- the CLI
def test_cli_solve_writes_policy_and_json(tmp_path, scenario):
    out = tmp_path / "pol.npz"
    rc = cli_main(
        [
            "gpi",
            "solve",
            "--preset",
            "compact",
            "--n-x",
            "7",
            "--n-y",
            "7",
            "--n-theta",
            "8",
            "--n-v",
            "3",
            "--n-w",
            "3",
            "--method",
            "vi",
            "--gamma",
            "0.9",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    info = json.loads(out.with_suffix(".json").read_text())
    for key in (
        "states",
        "controls",
        "method",
        "gamma",
        "iterations",
        "residual",
        "converged",
        "build_s",
        "solve_s",
        "peak_memory_mb",
    ):
        assert key in info
    assert info["states"] == 100 * 7 * 7 * 8 and info["controls"] == 9 and info["method"] == "vi"
    assert info["gamma"] == 0.9 and info["converged"]
    assert load_policy(out, scenario).gamma == 0.9


@pytest.mark.parametrize(
    "argv, msg",
    [
        (["--gamma", "1.5"], "gamma"),
        (["--scenario", "/no/such/file.toml"], "cannot read"),
        (["--n-x", "1"], "n_x"),
    ],
)
def test_cli_bad_input_is_one_error_line(tmp_path, capsys, argv, msg):
    rc = cli_main(["gpi", "solve", *argv, "--out", str(tmp_path / "x.npz")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("mpc-track: error: ") and msg in err[0]


def test_gpi_command_plugs_into_another_program():
    import argparse

    p = argparse.ArgumentParser()
    sub = p.add_subparsers(dest="command")
    gpi_command.add_parser(sub)
    args = p.parse_args(["gpi", "solve", "--preset", "course", "--out", "x.npz"])
    assert args.gpi_command == "solve" and args.preset == "course" and args.method == "gpi"


def test_policy_fingerprint_ignores_run_length_and_mpc_settings():
    from dp.policy import policy_fingerprint

    sc = Scenario.default()
    assert policy_fingerprint(
        sc.replace(steps=300, start=(0.0, 1.0, 0.0), cost={"horizon": 3, "gamma": 0.9})
    ) == policy_fingerprint(sc)
    assert policy_fingerprint(sc.replace(steps=30)) != policy_fingerprint(sc)  # a finite horizon
    assert policy_fingerprint(sc.replace(cost={"Q": 20.0})) != policy_fingerprint(sc)
    assert policy_fingerprint(sc.replace(safety_margin=0.3)) != policy_fingerprint(sc)
