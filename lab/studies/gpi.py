"""The GPI solve benchmark's studies (the ``gpi`` part, ``python -m lab.benchmarks.gpi``), each in one process.

The course preset's MDP (:class:`dp.model.GridMDP`) solved by our VI, GPI and PI, then exported row by row
(:meth:`GridMDP.to_sparse`, QuantEcon's state-action form) and solved by ``quantecon.markov.DiscreteDP``
(when installed) with the same accuracy of V (ours guarantees ``||V - V*|| <= tol``, QuantEcon's ``epsilon``
an epsilon-optimal policy with ``||v - v*|| <= epsilon / 2``, so it gets ``2 tol``); the default preset,
periodic and on a finite horizon (each build and solve timed, the peak memory of a fresh process); and the
closed loop of ``mpc-track run --solver gpi``.
"""

from __future__ import annotations

import importlib
import json
import subprocess
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

COURSE_GAMMA = 0.95
TOL = 1e-2
OUR_METHODS = ("vi", "gpi", "pi")
#: QuantEcon's methods, with their labels
QE_METHODS = (("modified_policy_iteration", "QuantEcon modified PI"), ("value_iteration", "QuantEcon VI"))
#: a small grid for the quick run (the course preset's QuantEcon VI takes minutes there)
QUICK_GRID: dict[str, Any] = {"n_x": 5, "n_y": 5, "n_theta": 5, "xy_max": 3.0, "n_v": 5, "n_w": 5}
#: the finite-horizon row: this bundled waypoint scenario, run for this many steps
FINITE_SCENARIO, FINITE_STEPS = "gpi/s_curve.toml", 240
CLOSED_LOOP_SEED = 10


def course_benchmark(
    grid: Any,
    gamma: float,
    tol: float,
    repeat: int,
    qe: bool = True,
    qe_methods: Sequence[tuple[str, str]] = QE_METHODS,
) -> dict[str, Any]:
    """Our solvers, then QuantEcon's, on the default scenario's MDP over ``grid``.

    Parameters
    ----------
    grid : dp.grid.GridSpec
        The grid (the course preset).
    gamma : float
        The discount.
    tol : float
        The accuracy of V asked of every solver.
    repeat : int
        Best of ``repeat`` for our solves.
    qe : bool
        Also QuantEcon, when it is installed.
    qe_methods : sequence of (str, str)
        QuantEcon's ``DiscreteDP.solve`` methods to run, with their labels.

    Returns
    -------
    dict
        ``states``, ``controls``, ``build_s``, ``ours`` (per method: ``time_s``, ``sweeps``, ``eval_sweeps``,
        ``bound``), ``qe`` (per method: ``time_s``, ``iterations``, ``max_diff``, ``slower``; empty when not run),
        ``qe_note``, ``export_s``.
    """
    from mpc.scenario import Scenario

    from dp.model import GridMDP, ModelOptions
    from dp.solvers import solve

    sc = Scenario.default()
    t0 = time.perf_counter()
    mdp = GridMDP(sc, grid, ModelOptions(gamma=gamma))
    mdp.prepare()
    build = time.perf_counter() - t0
    ours: dict[str, Any] = {}
    best: dict[str, Any] = {}
    for method in OUR_METHODS:
        runs = [solve(mdp, method, tol=tol) for _ in range(max(1, repeat))]
        r = min(runs, key=lambda x: x.time_s)
        best[method] = r
        ours[method] = {
            "time_s": r.time_s,
            "sweeps": r.iterations,
            "eval_sweeps": r.eval_sweeps,
            "bound": r.error_bound,
        }
    out: dict[str, Any] = {
        "states": mdp.n_states,
        "controls": mdp.n_controls,
        "build_s": build,
        "ours": ours,
        "qe": {},
        "qe_note": "",
    }
    if not qe:
        out["qe_note"] = "QuantEcon not asked for"
        return out
    try:
        DiscreteDP = importlib.import_module("quantecon.markov").DiscreteDP
    except ImportError:
        out["qe_note"] = "quantecon is not installed (pip install quantecon, or the bench extra)"
        return out
    t0 = time.perf_counter()
    R, Q, beta, s_idx, a_idx = mdp.to_sparse().to_quantecon()
    ddp = DiscreteDP(R, Q, beta, s_idx, a_idx)
    out["export_s"] = time.perf_counter() - t0
    ref = best["pi"].value.reshape(-1).astype(float)
    fastest = min(r.time_s for r in best.values())
    for name, label in qe_methods:
        t0 = time.perf_counter()
        res = ddp.solve(method=name, epsilon=2 * tol, max_iter=100_000)
        el = time.perf_counter() - t0
        out["qe"][label] = {
            "time_s": el,
            "iterations": int(res.num_iter),
            "max_diff": float(np.abs(-res.v - ref).max()),
            "slower": el / fastest,
        }
    return out


def default_benchmark(tol: float) -> dict[str, Any]:
    """Build and solve the default preset on the default scenario (periodic, 100 stages), GPI.

    Parameters
    ----------
    tol : float
        The accuracy asked.

    Returns
    -------
    dict
        ``states``, ``controls``, ``build_s``, ``solve_s``, ``sweeps``, ``eval_sweeps``, ``bound``.
    """
    from mpc.scenario import Scenario

    from dp.grid import preset
    from dp.model import GridMDP, ModelOptions
    from dp.solvers import solve

    t0 = time.perf_counter()
    d = GridMDP(Scenario.default(), preset("default"), ModelOptions())
    d.prepare()
    b = time.perf_counter() - t0
    r = solve(d, "gpi", tol=tol)
    return {
        "states": d.n_states,
        "controls": d.n_controls,
        "build_s": b,
        "solve_s": r.time_s,
        "sweeps": r.iterations,
        "eval_sweeps": r.eval_sweeps,
        "bound": r.error_bound,
    }


def peak_memory_alone() -> float | None:
    """The peak memory (MiB) of a fresh process that builds and solves the default preset, or None.

    Returns
    -------
    float or None
        Its maximum resident set size.
    """
    code = (
        "import json, resource\n"
        "from mpc.scenario import Scenario\n"
        "from dp.grid import preset\n"
        "from dp.policy import solve_policy\n"
        "solve_policy(Scenario.default(), preset('default'))\n"
        "print(json.dumps(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024))\n"
    )
    try:
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
        return float(json.loads(proc.stdout.strip().splitlines()[-1])) if proc.returncode == 0 else None
    except (OSError, subprocess.SubprocessError, ValueError, IndexError):
        return None


def finite_benchmark(steps: int) -> dict[str, Any]:
    """Build and solve the default preset on :data:`FINITE_SCENARIO` run for ``steps`` (one backward sweep).

    Parameters
    ----------
    steps : int
        The run's length (its horizon).

    Returns
    -------
    dict
        ``states``, ``controls``, ``build_s``, ``solve_s``, ``cpu_s`` (build + solve), ``bound``.
    """
    from mpc.scenario import load_scenario

    from dp.grid import preset
    from dp.model import GridMDP, ModelOptions
    from dp.solvers import solve

    sc = load_scenario(FINITE_SCENARIO).replace(steps=steps)
    c0, t0 = time.process_time(), time.perf_counter()
    d = GridMDP(sc, preset("default"), ModelOptions())
    d.prepare()
    b = time.perf_counter() - t0
    r = solve(d, "gpi", tol=TOL)  # a finite horizon: one backward sweep
    return {
        "states": d.n_states,
        "controls": d.n_controls,
        "build_s": b,
        "solve_s": r.time_s,
        "cpu_s": time.process_time() - c0,
        "bound": r.error_bound,
    }


def closed_loop(steps: int | None) -> dict[str, Any]:
    """``mpc-track run --solver gpi`` (seed :data:`CLOSED_LOOP_SEED`) and the noise-free run against the oracle.

    Parameters
    ----------
    steps : int or None
        The runs' length (None: the scenario's).

    Returns
    -------
    dict
        ``noisy`` (final_error, RMS, cost, collisions, min clearance, step median) and ``noise_free``
        (final_error, RMS, cost, oracle cost and ratio).
    """
    from mpc import Scenario, make_controller, simulate
    from mpc.experiments import compare

    sc = Scenario.default() if steps is None else Scenario.default().replace(steps=steps)
    run = simulate(sc, make_controller("gpi", sc), seed=CLOSED_LOOP_SEED)
    s = run.summary()
    free = compare(sc, ["gpi"], noise=False)
    a = free.solvers["gpi"]
    assert free.oracle is not None
    return {
        "noisy": {
            "final_error": s["final_error"],
            "rms": s["rms_position_error"],
            "cost": s["closed_loop_cost"],
            "collisions": s["collisions"],
            "min_clearance": s["min_clearance"],
            "step_median_ms": s["step_time_ms"]["median"],
        },
        "noise_free": {
            "final_error": a["final_error"]["mean"],
            "rms": a["rms_position_error"]["mean"],
            "cost": a["closed_loop_cost"]["mean"],
            "oracle_cost": free.oracle.cost,
            "ratio": a["oracle_ratio"],
        },
    }
