"""Step time against horizon (the ``horizon`` part's study): the QP's backends and the NLP's, two plain references.

For each horizon ``T`` the default scenario (one seed) runs in closed loop once to warm up
(build, first factorisations, caches), then once timed: a step is the controller call alone,
as :func:`mpc.simulate.simulate` records it (step 0's start-up solve is done by ``warm_up``
before the loop).  The timed run repeats a fresh controller's run (a cold start restarts what
OSQP adapted), so its first steps are those of a new run.

Two references for what the project's bookkeeping costs, each side by side in one process:
:func:`~lab.references.plain_fatrop.fatrop_reference` (a plain fatrop OCP against ``fatrop``) and
:func:`rti_reference` (:class:`~lab.references.plain_rti.PlainRTI` against ``osqp`` with and without
its chance constraints, repetitions alternating).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mpc.registry import entries, make_controller
from mpc.scenario import Scenario
from mpc.simulate import simulate

#: the solvers the table always has
HORIZON_SOLVERS = ("osqp", "ipopt", "fatrop", "osqp-gpi")
#: the qpsolvers backends added when installed
HORIZON_QPSOLVERS = ("daqp", "piqp", "clarabel", "proxqp")
HORIZONS = (5, 10, 20, 40, 80)
QUICK_HORIZONS = (5, 10)
#: the RTI reference's side-by-side runs: label -> (solver, options); "plain": PlainRTI with those options
RTI_REFERENCE_RUNS: dict[str, tuple[str, dict[str, Any]]] = {
    "plain RTI (reference)": ("plain", {}),
    "osqp[risk=none]": ("osqp", {"risk": None}),
    "osqp": ("osqp", {}),
    "plain RTI, OSQP's extension object": ("plain", {"direct": True}),
}
RTI_REPETITIONS = 3


def horizon_solvers() -> list[str]:
    """:data:`HORIZON_SOLVERS` and the installed backends of :data:`HORIZON_QPSOLVERS`.

    Returns
    -------
    list of str
        Registered solver names.
    """
    installed = {e.name for e in entries() if e.available}
    return list(HORIZON_SOLVERS) + [f"qpsolvers:{b}" for b in HORIZON_QPSOLVERS if f"qpsolvers:{b}" in installed]


def measure(solver: str, T: int, steps: int, seed: int) -> dict[str, Any]:
    """One solver at horizon ``T``: a warm-up run, then a timed one.

    Parameters
    ----------
    solver : str
        A registered name or a variant.
    T : int
        The horizon.
    steps : int
        The timed run's length (the warm-up runs ``min(steps, 20)``).
    seed : int
        The noise seed.

    Returns
    -------
    dict
        ``median`` and ``p95`` step (ms), ``cost``, ``collisions``, ``failures``.
    """
    from mpc.experiments import solver_spec

    spec = solver_spec(solver)
    sc = Scenario.default().replace(cost={"horizon": T})
    controller = make_controller(spec.solver, sc, **dict(spec.options))
    simulate(sc, controller, seed=seed, steps=min(steps, 20))
    run = simulate(sc, controller, seed=seed, steps=steps)
    s = run.summary()
    return {
        "median": float(np.median(run.step_ms)),
        "p95": float(np.percentile(run.step_ms, 95)),
        "cost": s["closed_loop_cost"],
        "collisions": s["collisions"],
        "failures": s["solver_failures"],
    }


def sweep_horizons(
    solvers: Sequence[str], horizons: Sequence[int], steps: int, seed: int
) -> dict[str, dict[int, dict[str, Any]]]:
    """:func:`measure` for every horizon and solver (horizon by horizon, solvers side by side).

    Parameters
    ----------
    solvers : sequence of str
        The solvers.
    horizons : sequence of int
        The horizons.
    steps, seed : int
        The runs' length and noise seed.

    Returns
    -------
    dict
        ``{solver: {T: measure(...)}}``.
    """
    out: dict[str, dict[int, dict[str, Any]]] = {s: {} for s in solvers}
    for T in horizons:
        for s in solvers:
            out[s][T] = measure(s, T, steps, seed)
    return out


def scaling_figure(results: Mapping[str, Mapping[int, Mapping[str, Any]]], seed: int, path: Path) -> Path:
    """Log-log median step time against horizon (a band up to p95), one line per solver.

    Parameters
    ----------
    results : mapping
        :func:`sweep_horizons`'s result.
    seed : int
        The runs' seed (for the title).
    path : Path
        The PNG to write (atomically).

    Returns
    -------
    Path
        ``path``.
    """
    from mpc.experiments.report import save_figure
    from mpc.plots import new_figure

    horizons = list(next(iter(results.values())))
    fig = new_figure(figsize=(6, 4.2))
    ax = fig.subplots()
    for s, by_T in results.items():
        med = [by_T[T]["median"] for T in horizons]
        p95 = [by_T[T]["p95"] for T in horizons]
        (line,) = ax.loglog(horizons, med, "o-", label=s)
        ax.fill_between(horizons, med, p95, color=line.get_color(), alpha=0.15)
    ax.set_xticks(horizons, [str(T) for T in horizons])
    ax.minorticks_off()
    ax.set_xlabel("horizon T (steps)")
    ax.set_ylabel("step time (ms): median, band to p95")
    ax.set_title(f"controller step time, default scenario, seed {seed}")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path)


# ----------------------------------------------------------------------------- the plain references
def fatrop_rows(horizons: Sequence[int], steps: int, seed: int) -> dict[int, dict[str, Any]]:
    """:func:`~lab.references.plain_fatrop.fatrop_reference` at each horizon.

    Parameters
    ----------
    horizons : sequence of int
        The horizons.
    steps, seed : int
        The runs' length and noise seed.

    Returns
    -------
    dict
        ``{T: fatrop_reference(T, steps, seed)}``.
    """
    from ..references.plain_fatrop import fatrop_reference

    return {T: fatrop_reference(T, steps, seed) for T in horizons}


def rti_reference(steps: int, seed: int, repetitions: int = RTI_REPETITIONS) -> dict[str, dict[str, Any]]:
    """The plain RTI, ``osqp[risk=none]`` and ``osqp`` in closed loop, repetitions alternating, one process.

    Parameters
    ----------
    steps : int
        Each run's length (default scenario, ``T = 10``).
    seed : int
        The noise seed.
    repetitions : int
        Runs of each controller, taken in turn (``plain, osqp[risk=none], osqp, plain (direct), plain, ...``).

    Returns
    -------
    dict
        Per label: ``median`` (ms, over every timed step of every repetition), ``rep_medians`` (per repetition),
        ``rep_ratios`` (each repetition's median over the reference's in the same repetition, so both met the
        same machine load), ``ratio`` (the median of those), ``cost``, ``collisions``, ``failures``.
    """
    from ..references.plain_rti import PlainRTI

    sc = Scenario.default().replace(steps=steps)
    controllers = {}
    for label, (solver, options) in RTI_REFERENCE_RUNS.items():
        controllers[label] = PlainRTI(sc, **options) if solver == "plain" else make_controller(solver, sc, **options)
    for c in controllers.values():  # warm-up: caches, first factorisations
        simulate(sc, c, seed=seed, steps=min(steps, 20))
    times: dict[str, list[np.ndarray]] = {label: [] for label in controllers}
    last: dict[str, dict[str, Any]] = {}
    for _ in range(repetitions):
        for label, c in controllers.items():
            run = simulate(sc, c, seed=seed)
            times[label].append(run.step_ms)
            last[label] = run.summary()
    ref_label = next(iter(controllers))
    ref_reps = [float(np.median(t)) for t in times[ref_label]]
    out = {}
    for label, ts in times.items():
        reps = [float(np.median(t)) for t in ts]
        ratios = [a / b for a, b in zip(reps, ref_reps, strict=True)]  # within a repetition: the same load
        out[label] = {
            "median": float(np.median(np.concatenate(ts))),
            "rep_medians": reps,
            "rep_ratios": ratios,
            "ratio": float(np.median(ratios)),
            "cost": last[label]["closed_loop_cost"],
            "collisions": last[label]["collisions"],
            "failures": last[label]["solver_failures"],
        }
    return out
