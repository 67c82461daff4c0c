"""The results page's parts that need :mod:`dp` itself: the GPI solve benchmark (``gpi``).

:func:`register` adds them to :mod:`mpc.results`' registry (the command line calls it; the
library below it never imports :mod:`dp`).  The benchmark, in one process: the course preset's
MDP (:class:`dp.model.GridMDP`) solved by our VI, GPI and PI, then exported row by row
(:meth:`GridMDP.to_sparse`, QuantEcon's state-action form) and solved by
``quantecon.markov.DiscreteDP`` (when installed) with the same accuracy of V (ours guarantees
``||V - V*|| <= tol``, QuantEcon's ``epsilon`` an epsilon-optimal policy with
``||v - v*|| <= epsilon / 2``, so it gets ``2 tol``); the default preset, periodic and on a
finite horizon; and the closed loop of ``mpc-track run --solver gpi``.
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

from mpc.results.core import Context, PartOutput, block, table
from mpc.results.core_parts import QUICK_STEPS, scenario_file

COURSE_GAMMA = 0.95
TOL = 1e-2
OUR_METHODS = ("vi", "gpi", "pi")
#: QuantEcon's methods, with their labels
QE_METHODS = (("modified_policy_iteration", "QuantEcon modified PI"), ("value_iteration", "QuantEcon VI"))
#: a small grid for the quick run (the course preset's QuantEcon VI takes minutes there)
QUICK_GRID: dict[str, Any] = {"n_x": 5, "n_y": 5, "n_theta": 5, "xy_max": 3.0, "n_v": 5, "n_w": 5}
#: the finite-horizon row: this waypoint scenario, run for this many steps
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

    from .model import GridMDP, ModelOptions
    from .solvers import solve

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

    from .grid import preset
    from .model import GridMDP, ModelOptions
    from .solvers import solve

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

    from .grid import preset
    from .model import GridMDP, ModelOptions
    from .solvers import solve

    sc = load_scenario(scenario_file(FINITE_SCENARIO)).replace(steps=steps)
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


def _f(n: int) -> str:
    return f"{n:,}"


def solve_table(course: dict[str, Any], default: dict[str, Any], finite: dict[str, Any], label: str) -> str:
    """The solve benchmark's table.

    Parameters
    ----------
    course, default, finite : dict
        :func:`course_benchmark`, :func:`default_benchmark` (with ``peak_mb``) and :func:`finite_benchmark`.
    label : str
        The first row's name (the grid solved).

    Returns
    -------
    str
        The markdown table.
    """
    o = course["ours"]
    rows: list[Sequence[Any]] = [
        [
            label,
            f"{_f(course['states'])} x {course['controls']}",
            f"{course['build_s']:.2f} s",
            f"{o['vi']['time_s']:.2f} s (VI, {o['vi']['sweeps']} sweeps) / {o['gpi']['time_s']:.2f} s (GPI) / "
            f"{o['pi']['time_s']:.2f} s (PI)",
            f"{o['vi']['bound']:.2g} / {o['gpi']['bound']:.2g} / {o['pi']['bound']:.2g}",
            "",
        ]
    ]
    for name, q in course["qe"].items():
        rows.append(
            [
                f"{name}, same MDP",
                "",
                "",
                f"{q['time_s']:.2f} s ({q['iterations']} iterations): **{q['slower']:.0f}x slower**",
                f"max abs V difference {q['max_diff']:.2g}",
                "",
            ]
        )
    if not course["qe"]:
        rows.append(["QuantEcon", "", "", course["qe_note"], "", ""])
    peak = default.get("peak_mb")
    rows.append(
        [
            "default preset, periodic (100 stages)",
            f"{_f(default['states'])} x {default['controls']}",
            f"{default['build_s']:.2f} s",
            f"{default['solve_s']:.2f} s ({default['sweeps']} sweeps + {default['eval_sweeps']} evaluation sweeps)",
            f"{default['bound']:.2g}",
            "not measured (quick run)" if peak is None else f"{peak:.0f} MiB alone",
        ]
    )
    rows.append(
        [
            f"default preset, a {finite['stages']}-step finite horizon (`{FINITE_SCENARIO}`)",
            f"{_f(finite['states'])} x {finite['controls']}",
            f"{finite['build_s']:.2f} s",
            f"{finite['solve_s']:.2f} s (one backward sweep; build + solve {finite['cpu_s']:.2f} s CPU)",
            "exact" if finite["bound"] == 0 else f"{finite['bound']:.2g}",
            "",
        ]
    )
    return table(["", "states x controls", "build", "solve", "|V - V*| bound", "peak memory"], rows)


def run_gpi(ctx: Context) -> PartOutput:
    """The ``gpi`` part: the GPI solve benchmark (QuantEcon beside it when installed) and the closed-loop line.

    Parameters
    ----------
    ctx : Context
        The run's context.

    Returns
    -------
    PartOutput
        Two tables and their readings.
    """
    from .grid import GridSpec, preset

    grid = GridSpec(**QUICK_GRID) if ctx.quick else preset("course")
    label = "a small grid (quick run)" if ctx.quick else "course preset (the report's grid)"
    course = course_benchmark(grid, COURSE_GAMMA, TOL, repeat=ctx.pick(3, 1))
    default = default_benchmark(TOL)
    default["peak_mb"] = None if ctx.quick else peak_memory_alone()
    steps = ctx.pick(FINITE_STEPS, QUICK_STEPS)
    finite = {**finite_benchmark(steps), "stages": steps}
    loop = closed_loop(ctx.pick(None, QUICK_STEPS))
    fastest = min(course["ours"], key=lambda m: course["ours"][m]["time_s"])
    qe = course["qe"]
    r1 = (
        f"Our fastest solve of the {_f(course['states'])}-state MDP is {fastest.upper()} "
        f"({course['ours'][fastest]['time_s']:.2f} s, gamma {COURSE_GAMMA}, tol {TOL:g})"
        + (
            "; on the very same MDP QuantEcon takes "
            + ", ".join(f"{q['slower']:.0f}x as long ({name})" for name, q in qe.items())
            + f", its values within {max(q['max_diff'] for q in qe.values()):.2g} of ours"
            if qe
            else f"; {course['qe_note']}"
        )
        + f". The default preset ({_f(default['states'])} states) builds and solves in "
        f"{default['build_s'] + default['solve_s']:.1f} s; its {finite['stages']}-step finite horizon in "
        f"{finite['build_s'] + finite['solve_s']:.1f} s."
    )
    n, f = loop["noisy"], loop["noise_free"]
    t2 = table(
        ["run", "final_error", "RMS [m]", "cost", "collisions", "min clearance [m]", "step median [ms]", "/ oracle"],
        [
            [
                f"seed {CLOSED_LOOP_SEED}",
                f"{n['final_error']:.2f}",
                f"{n['rms']:.3f}",
                f"{n['cost']:.1f}",
                n["collisions"],
                f"{n['min_clearance']:.3f}",
                f"{n['step_median_ms']:.2f}",
                "",
            ],
            [
                "no noise",
                f"{f['final_error']:.2f}",
                f"{f['rms']:.3f}",
                f"{f['cost']:.1f}",
                "",
                "",
                "",
                f"{f['ratio']:.3f}",
            ],
        ],
    )
    r2 = (
        f"gpi in closed loop on the default scenario: cost {n['cost']:.1f} with {n['collisions']} collisions "
        f"(seed {CLOSED_LOOP_SEED}); without noise {f['ratio']:.3f}x the whole-run optimum ({f['oracle_cost']:.2f})."
    )
    sf = f" --steps {QUICK_STEPS}" if ctx.quick else ""
    return PartOutput(
        blocks=(
            block(solve_table(course, default, finite, label), r1),
            block(t2, r2, "Closed loop (`mpc-track run --solver gpi`):"),
        ),
        commands=(
            f"python benchmarks/benchmark_gpi.py --default{' --quick' if ctx.quick else ''}",
            f"mpc-track run --solver gpi --seed {CLOSED_LOOP_SEED}{sf}",
            f"mpc-track compare --solvers gpi --no-noise{sf}",
        ),
        data={"solve": {"grid": label, **course}, "default": default, "finite": finite, "closed_loop": loop},
    )
