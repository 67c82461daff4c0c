"""dp at scale: the compiled kernels against the dense products they replace, streamed finite horizons, the size
estimate and the refusal of a solve too large for the machine, and the compact policy file."""

from __future__ import annotations

import dataclasses
import json
import tracemalloc
import zipfile

import numpy as np
import pytest

from mpc import Scenario, make_controller
from mpc.cli import main as cli_main
from mpc.errors import GridError, OptionError, PolicyFileError

from dp import model as model_module
from dp.grid import GridSpec, preset
from dp.model import GridMDP, Horizon, ModelOptions
from dp.policy import cached_solve, load_policy, save_policy, solve_policy
from dp.safety import RiskMDP, horizon_gamma, risk_mdp
from dp.size import check_size, solve_size
from dp.solvers import backward_induction, solve

TINY = GridSpec(n_x=7, n_y=7, n_theta=8, xy_max=1.2, cluster_xy=0.3, cluster_theta=0.2, n_v=3, n_w=3)
SMALL = preset("small")


def random_values(mdp: GridMDP, seed: int = 0) -> np.ndarray:
    return (np.random.default_rng(seed).random(mdp.stage_shape) * 300).astype(mdp.dtype)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_the_kernel_backup_is_the_dense_backup(dtype):
    """The stencil kernel against the dense interpolation matrices (BLAS), stage by stage: float64 to rounding
    (and the same minimisers), float32 to a few ulps of the values (minimisers equal but at near-ties)."""
    sc = Scenario.default()
    kernel = GridMDP(sc, SMALL, ModelOptions(), dtype=dtype)
    dense = GridMDP(sc, SMALL, ModelOptions(), dtype=dtype, backend="dense")
    same = []
    for t in (0, 17, 54, 99):
        V = random_values(kernel, t)
        (vk, pk), (vd, pd) = kernel.backup(t, V), dense.backup(t, V)
        scale = float(np.abs(vd).max())
        np.testing.assert_allclose(vk, vd, rtol=0, atol=(1e-11 if dtype == np.float64 else 4e-6) * scale)
        same.append(np.mean(pk == pd))
    assert min(same) == 1.0 if dtype == np.float64 else min(same) > 0.999


def test_the_kernel_solve_is_the_dense_solve_and_threads_change_no_bit():
    """GPI on the small grid (100 stages) by either backend: values within the two solves' bounds, the greedy
    control equal on more than 99.9 % of nodes; the kernel on 3 threads gives the same bits as on one."""
    sc = Scenario.default()
    one = solve(GridMDP(sc, SMALL, ModelOptions(), threads=1).prepare(), "gpi", tol=1e-2)
    dense = solve(GridMDP(sc, SMALL, ModelOptions(), backend="dense").prepare(), "gpi", tol=1e-2)
    assert one.converged and dense.converged
    assert np.abs(one.value - dense.value).max() <= one.error_bound + dense.error_bound + 1e-3
    assert np.mean(one.policy == dense.policy) > 0.999
    three = solve(GridMDP(sc, SMALL, ModelOptions(), threads=3).prepare(), "gpi", tol=1e-2)
    np.testing.assert_array_equal(three.value, one.value)
    np.testing.assert_array_equal(three.policy, one.policy)


def test_the_risk_kernel_is_the_dense_risk_backup():
    sc = Scenario.default()
    g = horizon_gamma(20)
    kernel = RiskMDP(risk_mdp(sc, SMALL, dtype=np.float64), g)
    dense = RiskMDP(GridMDP(sc, SMALL, kernel.mdp.options, dtype=np.float64, backend="dense"), g)
    rng = np.random.default_rng(3)
    for t in (0, 40, 77):
        F = rng.random(kernel.stage_shape) * 0.3
        (fk, pk), (fd, pd) = kernel.backup(t, F), dense.backup(t, F)
        np.testing.assert_allclose(fk, fd, rtol=0, atol=1e-7)  # the dense form rounds 1 - p to p's float32
        assert np.mean(pk == pd) > 0.999


def test_a_periodic_cycle_too_large_to_keep_is_computed_at_each_visit(monkeypatch):
    sc = Scenario.default()
    kept = solve(GridMDP(sc, TINY, ModelOptions(gamma=0.9)).prepare(), "gpi", tol=1e-3)
    monkeypatch.setattr(model_module, "STAGE_CACHE_BYTES", 0)
    mdp = GridMDP(sc, TINY, ModelOptions(gamma=0.9)).prepare()
    assert mdp._stages is None
    again = solve(mdp, "gpi", tol=1e-3)
    np.testing.assert_array_equal(again.value, kept.value)
    np.testing.assert_array_equal(again.policy, kept.policy)


def test_a_finite_horizon_streams_into_compact_arrays():
    """Backward induction allocates the value (float32) and the controls (uint8) and one stage's work: the traced
    peak beyond those arrays does not grow with the number of stages."""
    sc = Scenario.default().replace(reference=dataclasses.replace(Scenario.default().reference, period_steps=0))
    beyond = {}
    for N in (30, 120):
        mdp = GridMDP(sc, SMALL, ModelOptions(), horizon=Horizon(N, periodic=False))
        backward_induction(GridMDP(sc, SMALL, ModelOptions(), horizon=Horizon(2, periodic=False)))  # compiled
        tracemalloc.start()
        res = backward_induction(mdp)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        assert res.value.dtype == np.float32 and res.policy.dtype == np.uint8
        beyond[N] = peak - res.value.nbytes - res.policy.nbytes
    assert beyond[120] < beyond[30] + 2**20 and beyond[120] < 16 * 2**20


def test_the_size_is_stated_and_a_solve_too_large_is_refused_before_it_starts(monkeypatch, tmp_path, capsys):
    sc = Scenario.default().replace(
        steps=2000, reference=dataclasses.replace(Scenario.default().reference, period_steps=0)
    )
    size = solve_size(preset("default"), Horizon(2000, periodic=False))
    assert size.states == 2001 * 21 * 31 * 31 and 5.0 <= size.bytes_per_state <= 5.2  # value + controls, streamed
    assert "40,382,181 states" in size.describe()
    monkeypatch.setenv("MPC_TRACK_MEMORY", "300M")
    with pytest.raises(GridError, match=r"too large for this machine: 40,382,181 states.*300 MiB is available.*"
                       r"shorten the run \(steps, about \d+ would fit\).*coarser grid"):  # fmt: skip
        check_size(sc, preset("default"), Horizon(2000, periodic=False))
    path = tmp_path / "long.toml"
    path.write_text("steps = 2000\n[reference]\nperiod_steps = 0\n")
    for argv in (
        ["gpi", "solve", "--scenario", str(path), "--out", str(tmp_path / "p.npz")],
        ["run", "--solver", "gpi", "--scenario", str(path), "--out", str(tmp_path / "run")],
        ["run", "--solver", "osqp", "--guide", "gpi", "--scenario", str(path), "--out", str(tmp_path / "run")],
        ["run", "--solver", "osqp", "--shield", "dp", "--scenario", str(path), "--out", str(tmp_path / "run")],
    ):
        assert cli_main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "too large for this machine" in err[0] and "40,382,181 states" in err[0], err
        assert not (tmp_path / "p.npz").exists() and not (tmp_path / "run").exists()
    monkeypatch.setenv("MPC_TRACK_MEMORY", "lots")
    with pytest.raises(OptionError, match="MPC_TRACK_MEMORY: not a size"):
        make_controller("gpi", sc)


def test_gpi_solve_dry_run_prints_the_estimate_and_solves_nothing(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("MPC_TRACK_MEMORY", "8G")
    assert cli_main(["gpi", "solve", "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "the periodic problem (period 100 steps), 2,018,100 states" in out and "8.0 GiB available" in out
    assert cli_main(["gpi", "solve", "--dry-run", "--out", str(tmp_path / "p.npz")]) == 0
    assert not (tmp_path / "p.npz").exists()
    assert cli_main(["gpi", "solve"]) == 2 and "--out FILE.npz is required" in capsys.readouterr().err


def test_a_cold_solve_states_its_size_first(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("MPC_TRACK_CACHE", str(tmp_path))
    cached_solve(Scenario.default(), TINY, ModelOptions(), progress=True)
    err = capsys.readouterr().err
    assert "gpi: solving the policy of 'default': 39,200 states (100 stages x 392 nodes) x 9 controls" in err
    cached_solve(Scenario.default(), TINY, ModelOptions(), progress=True)  # from the cache: nothing to say
    assert "solving" not in capsys.readouterr().err


def test_the_policy_file_is_compact_and_an_older_format_is_refused(tmp_path):
    pol, _ = solve_policy(Scenario.default(), TINY)
    path = save_policy(pol, tmp_path / "p.npz")
    with zipfile.ZipFile(path) as z:
        kinds = {i.filename: i.compress_type for i in z.infolist()}
    assert kinds["value.npy"] == zipfile.ZIP_STORED and kinds["policy.npy"] == zipfile.ZIP_DEFLATED
    back = load_policy(path, Scenario.default())
    assert back.policy.dtype == np.uint8 and np.array_equal(back.policy, pol.policy)
    with np.load(path) as z:
        old = {k: z[k] for k in z.files}
    old["format_version"], old["policy"] = np.array(2), old["policy"].astype(np.uint16)
    np.savez(tmp_path / "v2.npz", **old)
    with pytest.raises(PolicyFileError, match="format version 2; this version reads 3"):
        load_policy(tmp_path / "v2.npz")
    info = json.loads(str(old["solve"]))
    assert info["states"] == 100 * 8 * 7 * 7
