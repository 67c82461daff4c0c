"""The guided refiners against GPI, case by case: the study behind the results part ``refiner`` and
``python -m lab.benchmarks.refiner``.

Runs (:func:`run_cases`): every variant on every case and seed, the variants of a case alternated seed by seed
(one controller per variant and case).  Per run: the closed-loop cost, colliding steps, the share of steps on
which the guided MPC's check applied the guide's control (``applied``, :class:`mpc.controllers.guide.GuideCheck`),
the cost of the last :data:`LAST` steps (where a held end shows) and their largest heading error.  Per family and
variant (:func:`summarize`): runs, mean cost, the mean cost over the yardstick's (the first variant, ``gpi``) on the
same cases, the largest single run's ratio and the runs above :data:`ABOVE` of it, colliding runs and steps, the
mean share of the guide's control.

Cases: the named sets of docs/design.md, "How to read the figures" (:data:`SETS`: ``tuning`` instances 10-13 x
seeds 1000-1002, ``held-out`` 5-7 x 100-101, ``third`` 14-19 x 2000-2002) of :data:`FAMILIES` (the trap families
and ``held``); or ``FAMILY:INSTANCE`` and scenario files (a bundled one by name, e.g. ``held_corner``) with seeds.

Step time (:func:`step_times`): each guided preset with and without the check, in one process, both asked every step
from the same measured state (in turn first; each drives every other seed), so a machine shared with other work slows
both alike: wall and CPU time per step (the controller's thread time, less moved by other processes), the median of
the steps' own ratios, and the check's own time per step (a timer around it).
"""

from __future__ import annotations

import multiprocessing
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np

#: the trap families and the held ends
FAMILIES = ("on-path", "field", "gate", "crossing", "waypoints", "held")
#: name -> (instances, seeds of every instance)
SETS: dict[str, tuple[tuple[int, ...], tuple[int, ...]]] = {
    "tuning": ((10, 11, 12, 13), (1000, 1001, 1002)),
    "held-out": ((5, 6, 7), (100, 101)),
    "third": ((14, 15, 16, 17, 18, 19), (2000, 2001, 2002)),
}
GUIDED = ("osqp-gpi", "osqp-sqp-gpi", "ipopt-gpi")
#: the yardstick first
VARIANTS = ("gpi", *GUIDED)
#: a run's last steps whose cost is kept apart (a held end's 33 steps end the bundled held_corner)
LAST = 20
#: a run this far over the yardstick's cost is counted
ABOVE = 1.10
#: the step time's cases: the default scenario and the first instance of each trap family
TIMING_CASES = ("default:0", "on-path:0", "field:0", "gate:0", "crossing:0", "waypoints:0")
TIMING_SEEDS = (0, 1)


def unchecked(label: str) -> str:
    """``osqp-gpi[guide_check=false]``: the variant without the check."""
    return f"{label[:-1]},guide_check=false]" if label.endswith("]") else f"{label}[guide_check=false]"


def scenario(case: str) -> tuple[str, Any]:
    """``(family, scenario)`` of ``FAMILY:INSTANCE`` (a suite instance) or a scenario file (its name, itself)."""
    from mpc.scenario import load_scenario
    from mpc.suite import FAMILIES as GENERATORS

    family, _, instance = case.partition(":")
    if family in GENERATORS and instance.isdigit():
        return family, GENERATORS[family](int(instance))
    sc = load_scenario(case)
    return sc.name, sc


def _record(family: str, case: str, seed: int, label: str, run: Any) -> dict[str, Any]:
    """One run's figures (JSON-able)."""
    from mpc.cost import TrackingCost
    from mpc.geometry import wrap_angle

    sc = run.scenario
    err = run.states - run.references
    err[:, 2] = wrap_angle(err[:, 2])
    stage = TrackingCost.from_weights(sc.cost).stage(err[:-1], run.controls)
    applied = [str(a) for a in run.step_extras.get("applied", ()) if str(a) in ("refined", "guide")]
    return {
        "family": family,
        "case": case,
        "seed": int(seed),
        "label": label,
        "cost": float(run.metrics["closed_loop_cost"]),
        "collisions": int(run.metrics["collisions"]),
        "guide_share": applied.count("guide") / len(applied) if applied else None,
        "last_cost": float(stage[-LAST:].sum()),
        "last_heading": float(np.abs(err[-LAST:, 2]).max()),
    }


def _runs(job: tuple[str, tuple[int, ...], tuple[str, ...], int | None]) -> list[dict[str, Any]]:
    """Every variant on one case over its seeds, alternated seed by seed (one controller per variant)."""
    from mpc import make_controller, simulate
    from mpc.experiments import solver_spec

    case, seeds, variants, steps = job
    family, sc = scenario(case)
    controllers = {}
    for label in variants:
        spec = solver_spec(label)
        controllers[label] = make_controller(spec.solver, sc, **dict(spec.options))
    return [
        _record(family, case, seed, label, simulate(sc, controllers[label], seed=seed, steps=steps))
        for seed in seeds
        for label in variants
    ]


def set_cases(name: str, families: Sequence[str] = FAMILIES) -> tuple[list[str], tuple[int, ...]]:
    """The cases (``FAMILY:INSTANCE``) and seeds of the named set ``name`` (:data:`SETS`)."""
    instances, seeds = SETS[name]
    return [f"{f}:{i}" for f in families for i in instances], seeds


def run_cases(
    cases: Sequence[str],
    seeds: Sequence[int],
    variants: Sequence[str] = VARIANTS,
    workers: int = 1,
    steps: int | None = None,
) -> list[dict[str, Any]]:
    """Every variant on every case and seed (:func:`_record`'s figures per run); ``workers`` processes, one case
    each at a time (costs do not depend on them)."""
    jobs = [(c, tuple(int(s) for s in seeds), tuple(variants), steps) for c in cases]
    if workers > 1:
        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            return [r for rs in pool.map(_runs, jobs) for r in rs]
    return [r for job in jobs for r in _runs(job)]


def summarize(rows: Sequence[dict[str, Any]], variants: Sequence[str], by_family: bool = True) -> list[dict[str, Any]]:
    """Per family (``by_family``; then ``all``) and variant: runs, mean cost, over the yardstick ``variants[0]``
    (mean over mean, the same cases), the largest run's ratio and the runs above :data:`ABOVE` (their seeds),
    colliding runs and steps, the guide's share of the steps, the mean cost of the last :data:`LAST` steps and
    the mean of their largest heading error."""
    base = variants[0]
    yard = {(r["case"], r["seed"]): r for r in rows if r["label"] == base}
    families = list(dict.fromkeys(r["family"] for r in rows)) if by_family else []
    out = []
    for fam in [*families, "all"] if len(families) != 1 else families:
        for label in variants:
            sel = [r for r in rows if r["label"] == label and fam in ("all", r["family"])]
            if not sel:
                continue
            cost = np.array([r["cost"] for r in sel])
            ref = np.array([yard[(r["case"], r["seed"])]["cost"] for r in sel])
            shares = [r["guide_share"] for r in sel if r["guide_share"] is not None]
            over = cost / ref
            out.append(
                {
                    "family": fam,
                    "variant": label,
                    "runs": len(sel),
                    "mean_cost": float(cost.mean()),
                    "over": float(cost.mean() / ref.mean()),
                    "largest": float(over.max()),
                    "above": [r["seed"] for r, o in zip(sel, over, strict=True) if o > ABOVE],
                    "colliding_runs": sum(r["collisions"] > 0 for r in sel),
                    "collision_steps": sum(r["collisions"] for r in sel),
                    "guide_share": float(np.mean(shares)) if shares and label != base else None,
                    "last_cost": float(np.mean([r["last_cost"] for r in sel])),
                    "last_heading": float(np.mean([r["last_heading"] for r in sel])),
                }
            )
    return out


def share_text(share: float | None) -> str:
    """``57 %`` (no decimals), or nothing."""
    return "" if share is None else f"{100.0 * share:.0f} %"


SUMMARY_HEAD = [
    "family",
    "variant",
    "runs",
    "mean cost",
    "over the first's",
    "largest run over it",
    "colliding runs (steps)",
    "guide's control",
]


def summary_rows(summary: Sequence[dict[str, Any]]) -> list[list[Any]]:
    """:func:`summarize`'s rows as table cells (:data:`SUMMARY_HEAD`)."""
    return [
        [
            s["family"],
            s["variant"],
            s["runs"],
            f"{s['mean_cost']:.2f}",
            f"{s['over']:.3f}",
            f"{s['largest']:.3f}",
            f"{s['colliding_runs']} ({s['collision_steps']})",
            share_text(s["guide_share"]),
        ]
        for s in summary
    ]


# ----------------------------------------------------------------------------- step time
class _Paired:
    """Two controllers stepped on the same measured states: ``primary`` drives the run, ``other`` is asked the same
    step from the same state (its decision dropped), the two in turn first, step by step; each call's thread time
    (ms) and wall time (ms) is appended to its ``logs[label]``.  Machines shared with other work slow both alike."""

    def __init__(self, primary: tuple[str, Any], other: tuple[str, Any], logs: dict[str, dict[str, list]]) -> None:
        self._pair, self._logs = (primary, other), logs
        self._primary = primary[1]

    def __getattr__(self, name: str) -> Any:
        return getattr(self._primary, name)

    def reset(self) -> None:
        for _, c in self._pair:
            c.reset()

    def observe_agents(self, snapshot: Any) -> None:
        for _, c in self._pair:
            c.observe_agents(snapshot)

    def warm_up(self, x0: np.ndarray, max_step_ms: float | None = None) -> None:
        for _, c in self._pair:
            c.warm_up(np.array(x0), max_step_ms)

    def __call__(self, k: int, x: np.ndarray, max_step_ms: float | None = None) -> Any:
        decision = None
        for label, c in self._pair if k % 2 == 0 else self._pair[::-1]:
            t0, w0 = time.thread_time(), time.perf_counter()
            d = c(k, np.array(x), max_step_ms)
            self._logs[label]["cpu"].append(1e3 * (time.thread_time() - t0))
            self._logs[label]["wall"].append(1e3 * (time.perf_counter() - w0))
            if c is self._primary:
                decision = d
        return decision


class _TimedCheck:
    """A guided MPC's check whose calls' thread time (us) is appended to ``log`` (not wall time: on a shared
    machine a call's wall time takes in the scheduler's time slices given to others)."""

    def __init__(self, check: Any, log: list[float]) -> None:
        self._check, self._log = check, log

    def __call__(self, *args: Any) -> Any:
        t0 = time.thread_time()
        verdict = self._check(*args)
        self._log.append(1e6 * (time.thread_time() - t0))
        return verdict


def _stats(values: Sequence[float]) -> dict[str, float]:
    a = np.asarray(values, dtype=float)
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)), "steps": int(len(a))}


def step_times(
    cases: Sequence[str] = TIMING_CASES,
    seeds: Sequence[int] = TIMING_SEEDS,
    presets: Sequence[str] = GUIDED,
    steps: int | None = None,
) -> list[dict[str, Any]]:
    """Each preset with and without its check on every case and seed, in this process, the two asked every step
    from the same state (:class:`_Paired`; each drives every other seed): per preset the wall and CPU times of a step
    with (``with``) and without (``without``) the check, and the check's own time (``check_us``), each
    ``{median, p99, steps}``, pooled over the cases and seeds, and the median of the steps' own ratios
    (``paired_ratio``: with over without, CPU time)."""
    from mpc import make_controller, simulate
    from mpc.experiments import solver_spec

    out = []
    for preset in presets:
        labels = (preset, unchecked(preset))
        logs: dict[str, dict[str, list]] = {v: {"cpu": [], "wall": []} for v in labels}
        check: list[float] = []
        for case in cases:
            _, sc = scenario(case)
            built = {}
            for label in labels:
                spec = solver_spec(label)
                built[label] = make_controller(spec.solver, sc, **dict(spec.options))
            built[preset].check = _TimedCheck(built[preset].check, check)
            for i, seed in enumerate(seeds):
                first, second = labels if i % 2 == 0 else labels[::-1]
                paired: Any = _Paired((first, built[first]), (second, built[second]), logs)
                simulate(sc, paired, seed=seed, steps=steps)
        w, wo = logs[preset], logs[unchecked(preset)]
        out.append(
            {
                "preset": preset,
                "with": {"wall": _stats(w["wall"]), "cpu": _stats(w["cpu"])},
                "without": {"wall": _stats(wo["wall"]), "cpu": _stats(wo["cpu"])},
                "paired_ratio": float(np.median(np.array(w["cpu"]) / np.array(wo["cpu"]))),
                "check_us": _stats(check),
            }
        )
    return out


TIMING_HEAD = [
    "preset",
    "step median with / without the check [ms]",
    "ratio",
    "CPU median with / without [ms]",
    "ratio (CPU)",
    "steps' own ratio, median",
    "CPU p99 with / without [ms]",
    "the check alone (CPU), median / p99 [ms]",
]


def timing_rows(rows: Sequence[dict[str, Any]]) -> list[list[Any]]:
    """:func:`step_times`' rows as table cells (:data:`TIMING_HEAD`)."""
    from ..results.core import ratio  # here, not at the top: a worker process imports this module first

    out = []
    for r in rows:
        w, wo, c = r["with"], r["without"], r["check_us"]
        out.append(
            [
                r["preset"],
                f"{w['wall']['median']:.3f} / {wo['wall']['median']:.3f}",
                ratio(w["wall"]["median"], wo["wall"]["median"], 3),
                f"{w['cpu']['median']:.3f} / {wo['cpu']['median']:.3f}",
                ratio(w["cpu"]["median"], wo["cpu"]["median"], 3),
                f"{r['paired_ratio']:.3f}x",
                f"{w['cpu']['p99']:.2f} / {wo['cpu']['p99']:.2f}",
                f"{c['median'] / 1e3:.3f} / {c['p99'] / 1e3:.3f}",
            ]
        )
    return out


def timing_reading(rows: Sequence[dict[str, Any]]) -> str:
    """What the step times say, generated from :func:`step_times`' rows."""
    from ..results.core import ratio

    own = ", ".join(f"{r['preset']} {r['paired_ratio']:.3f}x" for r in rows)
    medians = ", ".join(
        f"{r['preset']} {ratio(r['with']['wall']['median'], r['without']['wall']['median'], 3)}" for r in rows
    )
    alone = []
    for r in rows:
        us, base = r["check_us"]["median"], r["without"]["cpu"]["median"]
        alone.append(f"{r['preset']} {us:.0f} us ({us / 10.0 / base:.0f} % of its unchecked step's CPU median)")
    return (
        "With the check over without, the two asked every step from the same state: the median of the steps' own "
        f"ratios (CPU time) {own}; the ratio of the step medians (wall time) {medians}. The check alone takes a median "
        f"{', '.join(alone)} of CPU time (within the step, caches as the solver left them)."
    )


def timing_table(rows: Sequence[dict[str, Any]]) -> str:
    """The step time's table."""
    from ..results.core import table

    return table(TIMING_HEAD, timing_rows(rows))
