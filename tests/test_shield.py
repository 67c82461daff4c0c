"""mpc.controllers.shield: the safety shield on every controller, its filter against brute force, the feedback of
the applied control, bad values refused, and the pictures (small grids, short runs)."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from mpc import Scenario, make_controller, simulate
from mpc.cli import main as cli_main
from mpc.controllers.shield import Shield, ShieldedController, ShieldOptions
from mpc.dynamics import error_step, unicycle_step
from mpc.errors import OptionError
from mpc.io import write_run
from mpc.plots import draw_run, new_figure

from dp.grid import preset
from dp.policy import save_policy, solve_policy
from dp.safety import GridRisk, solve_risk

STEPS = 40


@pytest.fixture(scope="module")
def sc():
    return Scenario.default()


@pytest.fixture(scope="module")
def small(sc, tmp_path_factory):
    """The default scenario's policy on the small grid, its F saved with it (and a copy without F)."""
    pol, _ = solve_policy(sc, preset("small"))
    folder = tmp_path_factory.mktemp("shield")
    bare = save_policy(pol, folder / "bare.npz")
    pol.risks[20], _ = solve_risk(sc, pol, 20)
    return pol, str(save_policy(pol, folder / "small.npz")), str(bare)


@pytest.fixture(scope="module")
def risk(sc, small):
    pol = small[0]
    return GridRisk(sc, pol, pol.risks[20])


def own_options(solver: str, path: str) -> dict:
    return {"policy": path} if solver == "gpi" else {}


@pytest.mark.parametrize("solver", ["baseline", "osqp", "ipopt", "gpi"])
def test_a_budget_of_one_never_intervenes(sc, small, solver):
    _, path, bare = small
    plain = simulate(sc, make_controller(solver, sc, **own_options(solver, path)), seed=3, steps=STEPS)
    source = bare if solver == "baseline" else path  # a file without F: solved on demand
    c = make_controller(solver, sc, shield="dp", shield_eps=1.0, shield_policy=source, **own_options(solver, path))
    assert isinstance(c, ShieldedController) and c.name == solver
    run = simulate(sc, c, seed=3, steps=STEPS)
    np.testing.assert_array_equal(run.states, plain.states)
    np.testing.assert_array_equal(run.controls, plain.controls)
    assert not run.column("shielded", 0.0).any() and run.summary()["shield_interventions"] == 0
    assert np.all((run.column("risk") >= 0) & (run.column("risk") <= 1))


def test_driving_into_a_disc_is_replaced_by_the_closest_admissible_control(sc, risk):
    k = 11  # the reference passes the disc at (1, 2) here: the grid is fine around the robot
    o = sc.obstacles[1]
    r = sc.reference_at(k)
    c = np.asarray(o.center)
    away = (r[:2] - c) / np.linalg.norm(r[:2] - c)
    p = c + (o.radius + 0.2) * away  # 0.2 m from the disc, facing its centre
    x = np.array([p[0], p[1], math.atan2(-away[1], -away[0])])
    u_p = np.array([1.0, 0.0])  # straight in: the mean next position is 0.3 m inside the disc
    R = np.asarray(make_controller("baseline", sc).cost.R)
    shield = Shield(risk, 0.02, 0.02, R)
    choice = shield.decide(k, x, u_p)
    assert choice.shielded and choice.risk_proposed > 0.9
    tau = max(0.02, choice.risk + 0.02)
    q_of = [float(risk.q(k, x, u[None])[0]) for u in risk.controls]  # one control at a time: brute force
    assert choice.risk == pytest.approx(min(q_of))
    assert float(risk.q(k, x, choice.u[None])[0]) <= tau
    admissible = [u for u, q in zip(risk.controls, q_of, strict=True) if q <= tau]
    best = min(float((u - u_p) @ R @ (u - u_p)) for u in admissible)
    assert float((choice.u - u_p) @ R @ (choice.u - u_p)) <= best + 1e-12
    # a proposal that is safe passes untouched (the very object)
    safe = np.array(risk.least(k, x)[1])
    assert shield.decide(k, x, safe).u is safe


class SlowOnly:
    """A risk model that forbids speeds above 0.25 (Q = 1 there, 0 below): every faster proposal is replaced."""

    horizon = 20

    def __init__(self, scenario):
        from dp.grid import control_grid

        self.controls = control_grid(scenario, 21, 21)

    def q(self, k, x, U):
        return np.where(np.asarray(U)[:, 0] <= 0.25, 0.0, 1.0)


def shielded(inner, scenario):
    shield = Shield(SlowOnly(scenario), 0.5, 0.0, inner.cost.R)
    return ShieldedController(inner, shield, ShieldOptions(shield="dp"))


@pytest.mark.parametrize("solver", ["osqp", "ipopt"])
def test_after_an_intervention_the_mpc_goes_on_from_the_applied_control(sc, solver):
    inner = make_controller(solver, sc)
    c = shielded(inner, sc)
    c.reset()
    x0 = np.asarray(sc.start, dtype=float)
    c.warm_up(x0)
    d = c(0, x0)
    assert d.extras["shielded"] and d.u[0] <= 0.25
    window = sc.reference_window(0, inner.T + 1)
    if solver == "osqp":
        E, U, _ = inner.qp.unpack(inner._z)
    else:
        E, U, _ = inner.problem.unpack(inner._warm[0])
    np.testing.assert_array_equal(U[0], d.u)  # the stored plan starts with the applied control
    np.testing.assert_array_equal(inner._plan_u[0], d.u)  # and so does the fallback's plan
    e0 = x0 - window[0]
    e0[2] = math.remainder(e0[2], 2 * math.pi)
    np.testing.assert_allclose(E[1], error_step(e0, d.u, window[0], window[1], sc.dt), atol=1e-12)
    x1 = unicycle_step(x0, d.u, sc.dt)
    np.testing.assert_allclose(d.plan[1], x1, atol=1e-12)  # the decision shows the plan that was applied
    if solver == "osqp":  # the next nominal (the stored plan shifted) starts where the applied control led
        win1 = inner._window(1)
        e1 = x1 - win1.ref[0]
        z, _, warm, _ = inner._guess(1, x1, e1, win1)
        Ez, Uz, _ = inner.qp.unpack(z)
        assert warm
        np.testing.assert_allclose(Ez[:-1], E[1:], atol=1e-9)  # from e1, which the applied control led to
        np.testing.assert_array_equal(Uz[:-1], U[1:])
    d1 = c(1, x1)
    assert d1.ok


def test_interventions_are_recorded_counted_and_drawn(sc, tmp_path):
    c = shielded(make_controller("osqp", sc), sc)
    run = simulate(sc, c, seed=4, steps=12)
    flags = run.column("shielded", 0.0)
    assert flags.sum() > 0 and np.all(run.controls[:, 0] <= 0.25 + 1e-12)
    assert run.summary()["shield_interventions"] == int(flags.sum())
    write_run(run, tmp_path, plot=True)
    with open(tmp_path / "trajectory.csv") as fh:
        header = next(csv.reader(fh))
    assert {"risk", "risk_proposed", "shielded"} <= set(header)
    ax = new_figure().subplots()
    draw_run(ax, run)
    assert any("shielded" in t for t in ax.get_legend_handles_labels()[1])


# ----------------------------------------------------------------------------- bad values
def huge_period_scenario(tmp_path):
    """A reference of period 20000 steps: its grid policy (403 M states) needs about 5.5 GiB to solve and 6.4 GiB
    of tables with the shield, more than the 4 GiB the test says the machine has (``MPC_TRACK_MEMORY``)."""
    path = tmp_path / "huge.toml"
    f = 2 * math.pi / (20000 * 0.5)
    path.write_text(f"steps = 20000\n[reference]\nperiod_steps = 20000\nfrequency = [{f!r}, {3 * f!r}]\n")
    return str(path)


@pytest.mark.parametrize(
    "argv, msg",
    [
        (["--solver", "osqp", "--shield", "dp", "--opt", "shield_eps=0"], "shield_eps: must be > 0"),
        (["--solver", "osqp", "--shield", "dp", "--opt", "shield_eps=1.5"], "shield_eps: must be <= 1"),
        (["--solver", "baseline", "--shield", "dp", "--opt", "shield_horizon=0"], "shield_horizon: must be >= 1"),
        (["--solver", "ipopt", "--shield", "dp", "--opt", "shield_eps=nan"], "shield_eps"),
        (["--solver", "osqp", "--shield", "sideways"], "shield: must be one of none, dp"),
        (["--solver", "osqp", "--opt", "shield_eps=0.1"], "shield_eps: has no effect without a shield"),
        (["--solver", "osqp", "--shield", "dp", "--opt", "shield_policy=/no/such.npz"], "does not exist"),
        (["--solver", "baseline", "--shield", "dp", "--scenario", "HUGE"], "too large"),
    ],
)
def test_bad_shield_values_are_one_line_and_write_nothing(tmp_path, capsys, monkeypatch, argv, msg):
    steps = [] if "HUGE" in argv else ["--steps", "5"]  # a shorter run would make the huge period a short horizon
    monkeypatch.setenv("MPC_TRACK_MEMORY", "4G")
    argv = [huge_period_scenario(tmp_path) if a == "HUGE" else a for a in argv]
    out = tmp_path / "out"
    rc = cli_main(["run", *argv, *steps, "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("mpc-track: error: ") and msg in err[0], err
    assert not out.exists()


def test_the_suite_takes_the_shield_and_refuses_its_bad_values(tmp_path, capsys):
    out = tmp_path / "suite"
    argv = ["suite", "--solvers", "baseline", "--families", "on-path", "--instances", "1", "--seeds", "1"]
    rc = cli_main([*argv, "--shield", "dp", "--opt", "shield_eps=2", "--out", str(out), "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "shield_eps" in err[0] and not out.exists()
    with pytest.raises(OptionError, match="shield_horizon"):
        make_controller("gpi", Scenario.default(), shield="dp", shield_horizon=0)


def test_the_risk_map_is_drawn(tmp_path, small, capsys):
    _, path, _ = small
    out = tmp_path / "risk.png"
    rc = cli_main(["gpi", "risk", "--step", "11", "--out", str(out), "--policy", path, "--resolution", "0.25"])
    assert rc == 0 and out.stat().st_size > 0 and "gpi risk: F*" in capsys.readouterr().out
    rc = cli_main(["gpi", "risk", "--step", "11", "--out", str(tmp_path / "no" / "r.png"), "--policy", path])
    assert rc == 2
