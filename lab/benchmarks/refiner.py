"""The guided refiners against GPI, case by case: mean cost per family over GPI's, the largest run's ratio,
colliding runs (steps), the share of steps the check applied the guide's control, and the step time median
(wall, as the runs record it, and CPU: the controller's thread time, less moved by other processes).

Cases: ``--sets tuning|held-out|third`` (docs/design.md, "How to read the figures": instances 10-13 x seeds
1000-1002, 5-7 x 100-101, 14-19 x 2000-2002) of ``--families`` (default the trap families and ``held``), or
``--cases`` of your own: ``FAMILY:INSTANCE`` or a scenario file, with ``--seeds``.  The first variant is the
yardstick (``gpi``).  Run from the repository root:

    python lab/benchmarks/refiner.py --sets third --workers 2
    python lab/benchmarks/refiner.py --cases held_corner --seeds 40-49 \\
        --variants "gpi,osqp-gpi,osqp-gpi[guide_check=false]"

Variants alternate seed by seed in one process, so their step times are side by side.  The script uses only what
0.2.0 had besides the ``held`` family, so ``PYTHONPATH=<a checkout of 0.2.0> python lab/benchmarks/refiner.py ...``
runs the same cases on that code.
"""

from __future__ import annotations

import argparse
import multiprocessing
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np

SETS = {
    "tuning": ((10, 11, 12, 13), (1000, 1001, 1002)),
    "held-out": ((5, 6, 7), (100, 101)),
    "third": (
        (14, 15, 16, 17, 18, 19),
        (2000, 2001, 2002),
    ),
}
FAMILIES = "on-path,field,gate,crossing,waypoints,held"
VARIANTS = "gpi,osqp-gpi,osqp-sqp-gpi,ipopt-gpi"


def _scenario(case: str):
    from mpc.scenario import load_scenario
    from mpc.suite import FAMILIES as GENERATORS

    family, _, instance = case.partition(":")
    if family in GENERATORS and instance.isdigit():
        return family, GENERATORS[family](int(instance))
    sc = load_scenario(case)
    return sc.name, sc


def _runs(job: tuple[str, tuple[int, ...], tuple[str, ...]]) -> list[dict]:
    """Every variant on one case over its seeds, alternated seed by seed (one controller per variant)."""
    from mpc import make_controller, simulate
    from mpc.experiments.runner import solver_spec

    case, seeds, variants = job
    family, sc = _scenario(case)
    controllers: dict[str, Any] = {}
    cpu: dict[str, list[float]] = {label: [] for label in variants}
    for label in variants:
        spec = solver_spec(label)
        controllers[label] = _Timed(make_controller(spec.solver, sc, **dict(spec.options)), cpu[label])
    out = []
    for seed in seeds:
        for label in variants:
            del cpu[label][:]
            run = simulate(sc, controllers[label], seed=seed)
            applied = [str(a) for a in run.step_extras.get("applied", ()) if str(a) in ("refined", "guide")]
            out.append(
                {
                    "family": family,
                    "case": (case, seed),
                    "label": label,
                    "cost": run.metrics["closed_loop_cost"],
                    "collisions": run.metrics["collisions"],
                    "guide_share": applied.count("guide") / len(applied) if applied else float("nan"),
                    "ms": run.step_ms,
                    "cpu": np.array(cpu[label]),
                }
            )
    return out


class _Timed:
    """A controller whose calls' thread time (ms) is appended to ``log`` (everything else passes through)."""

    def __init__(self, controller, log: list) -> None:
        self._controller, self._log = controller, log

    def __getattr__(self, name):
        return getattr(self._controller, name)

    def __call__(self, k, x, max_step_ms=None):
        t0 = time.thread_time()
        decision = self._controller(k, x, max_step_ms)
        self._log.append(1e3 * (time.thread_time() - t0))
        return decision


def _seeds(text: str) -> tuple[int, ...]:
    if "-" in text:
        a, b = (int(v) for v in text.split("-"))
        return tuple(range(a, b + 1))
    return tuple(int(v) for v in text.split(","))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--variants", default=VARIANTS, help=f"comma-separated variants, the first the yardstick ({VARIANTS})"
    )
    ap.add_argument("--sets", choices=sorted(SETS), help="a named set of instances and seeds")
    ap.add_argument("--families", default=FAMILIES, help=f"the families of --sets (default {FAMILIES})")
    ap.add_argument("--cases", help="comma-separated FAMILY:INSTANCE or scenario files (with --seeds)")
    ap.add_argument("--seeds", help="seeds of --cases: A-B or a comma-separated list")
    ap.add_argument("--workers", type=int, default=1, help="local processes (costs do not depend on it)")
    a = ap.parse_args(argv)
    variants = tuple(_split_variants(a.variants))
    if a.sets:
        instances, seeds = SETS[a.sets]
        cases = [f"{f}:{i}" for f in a.families.split(",") for i in instances]
    elif a.cases and a.seeds:
        cases, seeds = a.cases.split(","), _seeds(a.seeds)
    else:
        ap.error("give --sets, or --cases with --seeds")
    jobs = [(c, tuple(seeds), variants) for c in cases]
    if a.workers > 1:
        with ProcessPoolExecutor(a.workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            rows = [r for rs in pool.map(_runs, jobs) for r in rs]
    else:
        rows = [r for job in jobs for r in _runs(job)]
    _report(rows, variants)
    return 0


def _split_variants(text: str) -> list[str]:
    """``a,b[x=1,y=2],c`` -> ``["a", "b[x=1,y=2]", "c"]`` (commas inside brackets kept)."""
    out, depth, cur = [], 0, ""
    for ch in text:
        depth += (ch == "[") - (ch == "]")
        if ch == "," and depth == 0:
            out.append(cur.strip())
            cur = ""
        else:
            cur += ch
    return [*out, cur.strip()] if cur.strip() else out


def _report(rows: list[dict], variants: tuple[str, ...]) -> None:
    base = variants[0]
    yard = {r["case"]: r["cost"] for r in rows if r["label"] == base}
    families = list(dict.fromkeys(r["family"] for r in rows))
    print(
        "| family | variant | runs | mean cost | over "
        + base
        + " | largest run over "
        + base
        + " | colliding runs (steps) | guide's control | step median (ms) | CPU median (ms) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for fam in [*families, "all"]:
        for label in variants:
            sel = [r for r in rows if r["label"] == label and (fam == "all" or r["family"] == fam)]
            if not sel:
                continue
            cost = np.array([r["cost"] for r in sel])
            ref = np.array([yard[r["case"]] for r in sel])
            coll = [r["collisions"] for r in sel]
            shares = [r["guide_share"] for r in sel if not np.isnan(r["guide_share"])]
            share = float(np.mean(shares)) if shares and label != base else float("nan")
            ms = np.median(np.concatenate([r["ms"] for r in sel]))
            cpu = np.median(np.concatenate([r["cpu"] for r in sel]))
            print(
                f"| {fam} | {label} | {len(sel)} | {cost.mean():.2f} | {cost.mean() / ref.mean():.3f} | "
                f"{np.max(cost / ref):.3f} | {sum(c > 0 for c in coll)} ({sum(coll)}) | "
                f"{'' if np.isnan(share) else f'{share:.1%}'} | {ms:.3f} | {cpu:.3f} |"
            )


if __name__ == "__main__":
    sys.exit(main())
