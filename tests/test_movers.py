"""Scheduled movers in the DP: the collision term stage by stage against the non-central chi-square law at the movers'
known centres, the horizon they allow, the policy's fingerprint, the look-ahead's rollout held to the controller, and
GPI keeping clear of them."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import ncx2

from mpc import Scenario, make_controller, simulate
from mpc.agents import Crowd, Mover
from mpc.dynamics import error_step
from mpc.errors import OptionError
from mpc.suite.families import generate

from dp.collision import CollisionTerm, mover_period
from dp.grid import preset
from dp.model import GridMDP, ModelOptions, horizon_of
from dp.policy import policy_fingerprint
from dp.rollout import HAVE_NUMBA, PolicyRollout, reference_rollout

BACKENDS = ["numpy", pytest.param("numba", marks=pytest.mark.skipif(not HAVE_NUMBA, reason="numba not installed"))]


def crossing(speed: float = 0.5, mode: str = "bounce", kind: str = "path") -> Scenario:
    """The default problem with one mover bouncing across its path near the start."""
    if kind == "steps":
        mover = Mover(0.3, tuple((-1.0 + 0.25 * j, 0.8) for j in range(12)), kind="steps")
    else:
        mover = Mover(0.3, ((-1.5, 0.8), (2.5, 0.8)), speed=speed, mode=mode)
    return Scenario.default().replace(agents=(mover,))


def brute_movers(sc: Scenario, k: int, end: np.ndarray, mid: np.ndarray, cm: float, cc: float) -> np.ndarray:
    """``F_movers`` written out: every mover's centre from its schedule (held after four runs and 256 steps, where
    the term's table ends), the disc law of the robot's noise."""
    s = sc.noise.std[0]
    near = np.zeros(len(end), dtype=bool)
    contact = np.zeros(len(end))
    last = (4 * sc.steps + 256 + 0.5) * sc.dt
    for m in sc.agents:
        for pts, t in ((end, min((k + 1) * sc.dt, last)), (mid, min((k + 0.5) * sc.dt, last))):
            d = np.linalg.norm(pts - m.position(t, sc.dt), axis=1)
            near |= d - m.radius < sc.safety_margin
            contact += np.where(d < m.radius + 8 * s, ncx2.cdf((m.radius / s) ** 2, 2, (d / s) ** 2), 0.0)
    return cm * near + cc * np.minimum(contact, 1.0)


def test_movers_repeat_with_the_reference_or_the_horizon_is_finite():
    default = Scenario.default()
    assert mover_period(default) == 100 and horizon_of(default).periodic
    # a bounce over 4 m at 0.16 m/s takes 50 s, the reference's period (100 steps of 0.5 s)
    assert mover_period(crossing(speed=0.16)) == 100 and horizon_of(crossing(speed=0.16)).periodic
    for sc in (crossing(speed=0.5 * 1.01), crossing(kind="steps"), crossing(mode="stop")):
        assert mover_period(sc) == 0 and horizon_of(sc).stages == sc.steps and not horizon_of(sc).periodic
    assert horizon_of(generate("patrol", 0)).periodic and not horizon_of(generate("patrol", 1)).periodic


def test_the_policy_fingerprint_covers_the_movers_and_not_the_pedestrians():
    sc = crossing(speed=0.16)
    assert policy_fingerprint(sc) != policy_fingerprint(Scenario.default())
    assert policy_fingerprint(sc) != policy_fingerprint(crossing(speed=0.16 * 2))  # bounce period 25 s: periodic
    crowd = Scenario.default().replace(crowd=Crowd(count=8, reactive=False))
    assert policy_fingerprint(crowd) == policy_fingerprint(Scenario.default())


@pytest.mark.parametrize("kind", ["path", "steps"])
def test_the_mover_term_is_the_disc_law_at_the_scheduled_centres(kind):
    sc = crossing(kind=kind)
    term = CollisionTerm(sc, 100.0, 3000.0)
    rng = np.random.default_rng(3)
    for k in (0, 3, 7, 40, 5000):  # 5000: past the table, the movers held where it ends
        c1 = sc.agents[0].position(min(k + 1, 4 * sc.steps + 256) * sc.dt, sc.dt)
        end = c1 + rng.normal(0, 0.35, (300, 2))
        mid = end + rng.normal(0, 0.2, (300, 2))
        got = term.movers_at(k, end[:, 0], end[:, 1], mid[:, 0], mid[:, 1])
        want = brute_movers(sc, k, end, mid, 100.0, 3000.0)
        np.testing.assert_allclose(got, want, atol=3000 * 1e-6)
        assert (got > 100).any() and (got == 0).any()
    assert not CollisionTerm(Scenario.default(), 100.0, 3000.0).movers_at(0, [0.0], [0.0], [0.0], [0.0]).any()


def test_a_stage_with_movers_is_its_points():
    """GridMDP's stage: the static slab plus the movers at the stage's end (t + 1) and midpoint (t + 1/2)."""
    sc = crossing(speed=0.16)
    mdp = GridMDP(sc, preset("small"), ModelOptions())
    plain = GridMDP(sc.replace(agents=()), mdp.grid, ModelOptions())
    term = mdp.collision
    assert term is not None and term.n_movers == 1
    touched = 0
    for t in range(0, 100, 9):
        got, base = mdp._stage_data(t).coll, plain._stage_data(t).coll
        assert got is not None and base is not None
        touched += bool((got > base).any())
        ax_th, ax_x, ax_y = mdp.axes
        E = np.zeros((ax_th.nodes.size, 1, 1, 3))
        E[..., 2] = ax_th.nodes[:, None, None]
        nv, nw = mdp.grid.n_v, mdp.grid.n_w
        m = error_step(E, mdp.controls.reshape(1, nv, nw, 2), mdp.refs[t], mdp.refs[t + 1], sc.dt)
        dxy = m[:, :, 0, :2]
        end = dxy[:, :, None, None, :] + mdp.refs[t + 1, :2]
        nodes = np.stack(np.meshgrid(ax_x.nodes, ax_y.nodes, indexing="ij"), axis=-1)
        end = nodes[None, None] + end
        mid = nodes[None, None] + 0.5 * (dxy + mdp.refs[t, :2] + mdp.refs[t + 1, :2])[:, :, None, None, :]
        want = term.movers_at(t, end[..., 0], end[..., 1], mid[..., 0], mid[..., 1])
        np.testing.assert_allclose(got, base + want, rtol=1e-6, atol=1e-3)
    assert touched >= 3


def test_the_node_model_refuses_movers():
    with pytest.raises(OptionError, match="collision_model=node does not see the scenario's scheduled movers"):
        make_controller("gpi", crossing(), preset="small", cache=False, collision_model="node")


@pytest.fixture(scope="module")
def patrol_gpi():
    """GPI on the small preset for a patrol instance whose movers do not repeat (a finite horizon)."""
    return make_controller("gpi", generate("patrol", 1).replace(steps=60), preset="small", cache=False)


@pytest.mark.parametrize("backend", BACKENDS)
def test_the_rollout_among_movers_is_the_controllers_plan(patrol_gpi, backend):
    ro = PolicyRollout(patrol_gpi, backend=backend)
    sc = patrol_gpi.scenario
    rng = np.random.default_rng(2)
    for _ in range(12):
        k = int(rng.integers(0, sc.steps + 10))
        r = sc.reference_at(k)
        x = np.array([r[0] + rng.uniform(-0.6, 0.6), r[1] + rng.uniform(-0.6, 0.6), rng.uniform(-3, 3)])
        got, want = ro.plan(k, x, 8), reference_rollout(patrol_gpi, k, x, 8)
        np.testing.assert_array_equal(got.U, want.U)
        np.testing.assert_allclose(got.q, want.q, rtol=1e-12, atol=0)


def test_a_policy_file_of_another_horizon_says_the_movers_are_why(patrol_gpi, tmp_path):
    from dp.policy import save_policy

    sc = crossing(speed=0.16)
    periodic = make_controller("gpi", sc, preset="small", cache=False)
    path = tmp_path / "p.npz"
    save_policy(periodic.policy, path)
    with pytest.raises(OptionError, match="do not repeat with the reference's period of 100 steps"):
        make_controller("gpi", crossing(speed=0.3), policy=str(path))


def test_gpi_keeps_clear_of_the_movers(patrol_gpi):
    sc = patrol_gpi.scenario
    for seed in (0, 1):
        m = simulate(sc, patrol_gpi, seed=seed).metrics
        assert m["agent_collisions_movers"] == 0 and m["collisions"] == 0, m
