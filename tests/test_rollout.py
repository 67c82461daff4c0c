"""dp.rollout: the GPI look-ahead policy's T-step plan, held to GPIController.solve stage by stage.

Most checks use the ``small`` grid preset (solved here, about 2 s for the three scenarios); one checks
the default preset through the cache of solves (one 5 s solve when the cache is cold).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mpc import Scenario, make_controller, simulate
from mpc.suite.families import generate

from dp import rollout as rollout_module
from dp.grid import interpolate
from dp.policy import save_policy
from dp.rollout import HAVE_NUMBA, PolicyRollout, reference_rollout

BACKENDS = ["numpy", pytest.param("numba", marks=pytest.mark.skipif(not HAVE_NUMBA, reason="numba not installed"))]
SCENARIOS = {
    "default": Scenario.default,  # periodic, 100 stages
    "on-path-0": lambda: generate("on-path", 0),  # periodic, another reference and obstacle
    "waypoints-0": lambda: generate("waypoints", 0),  # finite horizon of 60 steps
}


@pytest.fixture(scope="module", params=list(SCENARIOS))
def small(request):
    """A look-ahead controller on the small preset, solved here (not cached)."""
    return make_controller("gpi", SCENARIOS[request.param](), preset="small", cache=False)


def random_starts(controller, n: int, seed: int = 0, spread: float = 1.5):
    """``n`` pairs ``(k, x)``: a step (some past a finite horizon) and a state near the reference then, at
    errors up to ``spread`` metres (off the small grid's +-1.2 m too) and any heading."""
    sc = controller.scenario
    rng = np.random.default_rng(seed)
    top = sc.steps + 15 if not controller.horizon.periodic else 3 * controller.horizon.stages
    starts = []
    for _ in range(n):
        k = int(rng.integers(0, top))
        r = sc.reference_at(k)
        x = np.array([r[0] + rng.uniform(-spread, spread), r[1] + rng.uniform(-spread, spread), rng.uniform(-4, 4)])
        starts.append((k, x))
    return starts


def assert_same_plan(got, want):
    np.testing.assert_array_equal(got.U, want.U)
    np.testing.assert_allclose(got.X, want.X, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got.q, want.q, rtol=1e-12, atol=0)


# ----------------------------------------------------------------------------- exactness
@pytest.mark.parametrize("backend", BACKENDS)
def test_the_rollout_is_the_controllers_plan(small, backend):
    ro = PolicyRollout(small, backend=backend)
    for k, x in random_starts(small, 40):
        assert_same_plan(ro.plan(k, x, 10), reference_rollout(small, k, x, 10))


def test_the_value_is_the_policys_value_read_between_the_nodes(small):
    """PolicyRollout.value: V at step k's stage (k mod P; min(k, N) on a finite horizon, past it too), read as
    dp.grid.interpolate reads it (heading wrapped, positions clamped onto the axes, here up to 2 m off)."""
    ro = PolicyRollout(small)
    rng = np.random.default_rng(3)
    E = np.column_stack([rng.uniform(-2, 2, 60), rng.uniform(-2, 2, 60), rng.uniform(-7, 7, 60)])
    steps = small.scenario.steps
    for k in (0, 7, steps - 1, steps, steps + 9):
        S = small.horizon.stages
        t = k % S if small.horizon.periodic else min(k, S)
        want = interpolate(np.asarray(small.policy.value[t], dtype=float), small.axes, E[:, [2, 0, 1]])
        np.testing.assert_allclose(ro.value(k, E), want, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(ro.value(k, E[0]), want[:1], rtol=1e-12, atol=1e-9)  # one error


def test_the_kernel_logic_as_plain_python(small):
    """The compiled kernel's own code, run by Python where numba is not installed (slowly: few stages)."""
    ro = PolicyRollout(small, backend="numpy")
    for k, x in random_starts(small, 3, seed=1):
        assert_same_plan(rollout_module.RolloutPlan(*ro._kernel(k, x, 3)), reference_rollout(small, k, x, 3))


@pytest.mark.parametrize("backend", BACKENDS)
def test_past_a_finite_horizon_the_last_stage_is_reused(backend):
    ctrl = make_controller("gpi", SCENARIOS["waypoints-0"](), preset="small", cache=False)
    assert not ctrl.horizon.periodic
    ro = PolicyRollout(ctrl, backend=backend)
    N = ctrl.horizon.stages
    far = 5 * ctrl.scenario.steps + 300  # past the rows the rollout keeps: a window of its own
    for k in (N - 3, N, N + 40, far, far + 1, 2):
        x = ctrl.scenario.reference_at(k) + np.array([0.3, -0.2, 0.5])
        assert_same_plan(ro.plan(k, x, 10), reference_rollout(ctrl, k, x, 10))


@pytest.mark.slow
@pytest.mark.parametrize("backend", BACKENDS)
def test_the_default_preset_along_a_closed_loop_run(backend):
    """The product's policy (the default preset, from the cache of solves): plans from the states of a
    closed-loop run and from far starts."""
    sc = Scenario.default()
    ctrl = make_controller("gpi", sc)
    run = simulate(sc.replace(steps=60), ctrl, seed=10)
    ro = PolicyRollout(ctrl, backend=backend)
    for k in range(0, 60, 6):
        assert_same_plan(ro.plan(k, run.states[k], 10), reference_rollout(ctrl, k, run.states[k], 10))
    for k, x in random_starts(ctrl, 8, spread=3.0):
        assert_same_plan(ro.plan(k, x, 10), reference_rollout(ctrl, k, x, 10))


# ----------------------------------------------------------------------------- edge cases and variants
@pytest.mark.parametrize("backend", BACKENDS)
def test_zero_and_one_stage(small, backend):
    ro = PolicyRollout(small, backend=backend)
    x = np.array([0.3, -0.1, 7.0])  # an unwrapped heading stays as given in X[0]
    X, U = ro.rollout(5, x, 0)
    assert X.shape == (1, 3) and U.shape == (0, 2) and np.array_equal(X[0], x)
    assert ro.plan(5, x, 0).q.shape == (0,)
    plan = ro.plan(5, x, 1)
    d = small.solve(5, x)
    assert plan.X.shape == (2, 3) and plan.U.shape == (1, 2)
    np.testing.assert_array_equal(plan.U[0], d.u)
    assert plan.q[0] == d.extras["q"]
    assert -math.pi <= plan.X[1, 2] < math.pi
    X, U = ro.rollout(5, x, 1)
    np.testing.assert_array_equal(X, plan.X)


def test_bad_arguments_are_refused(small):
    ro = PolicyRollout(small, backend="numpy")
    with pytest.raises(ValueError, match="horizon"):
        ro.rollout(0, np.zeros(3), -1)
    with pytest.raises(ValueError, match="step"):
        ro.rollout(-1, np.zeros(3), 3)
    with pytest.raises(ValueError, match="shape"):
        ro.rollout(0, np.zeros(2), 3)
    with pytest.raises(ValueError, match="backend"):
        PolicyRollout(small, backend="fortran")
    with pytest.raises(ValueError, match="after"):
        PolicyRollout(small, after="never")


@pytest.mark.parametrize("backend", BACKENDS)
def test_the_cheaper_variants_after_stage_zero(small, backend, tmp_path):
    """``coarse``: the look-ahead over the policy's control grid after stage 0 (a controller whose fine
    set is that grid); ``lookup``: the stored control of the nearest node (a ``mode="lookup"`` controller).
    Stage 0 is the exact look-ahead in both."""
    sc, g = small.scenario, small.grid
    path = str(save_policy(small.policy, tmp_path / "small.npz"))
    coarse_ctrl = make_controller("gpi", sc, policy=path, lookahead_v=g.n_v, lookahead_w=g.n_w)
    lookup_ctrl = make_controller("gpi", sc, policy=path, mode="lookup")
    coarse = PolicyRollout(small, backend=backend, after="coarse")
    lookup = PolicyRollout(small, backend=backend, after="lookup")
    for k, x in random_starts(small, 8, seed=2):
        exact0 = small.solve(k, x)
        for ro, ctrl in ((coarse, coarse_ctrl), (lookup, lookup_ctrl)):
            plan = ro.plan(k, x, 6)
            np.testing.assert_array_equal(plan.U[0], exact0.u)
            assert plan.q[0] == exact0.extras["q"]
            for t in range(1, 6):
                np.testing.assert_array_equal(plan.U[t], ctrl.solve(k + t, plan.X[t]).u)
        assert np.isnan(lookup.plan(k, x, 3).q[1:]).all()


def test_backends_agree_bit_for_bit(small):
    if not HAVE_NUMBA:
        pytest.skip("numba not installed")
    for after in ("fine", "coarse", "lookup"):
        a = PolicyRollout(small, backend="numpy", after=after)
        b = PolicyRollout(small, backend="numba", after=after)
        for k, x in random_starts(small, 10, seed=3):
            pa, pb = a.plan(k, x, 12), b.plan(k, x, 12)
            np.testing.assert_array_equal(pa.X, pb.X)
            np.testing.assert_array_equal(pa.U, pb.U)
            np.testing.assert_array_equal(pa.q, pb.q)


def test_without_a_writable_cache_numba_compiles_in_process(monkeypatch):
    """numba refuses ``cache=True`` where neither ``__pycache__`` nor its user cache is writable; the
    kernel is then compiled without one instead of failing at import."""
    if not HAVE_NUMBA:
        pytest.skip("numba not installed")
    calls = []

    def njit(**options):
        calls.append(options)
        if options.get("cache"):
            raise RuntimeError("cannot cache function 'f': no locator available for file 'x.py'")
        return lambda fn: fn

    monkeypatch.setattr(rollout_module.numba, "njit", njit)

    def f(x):
        return x + 1

    assert rollout_module._jit(f) is f
    assert [c.get("cache") for c in calls] == [True, False]
