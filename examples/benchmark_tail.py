"""Step-time tails per solver and suite family: median, p99 and maximum of the control step.

Each solver runs the cases of :mod:`mpc.suite` (``mpc.suite.runner.run_suite``: its families,
instances and noise seeds, one instance and one seed per family by default) and every step's
time (``RunResult.step_ms``: the controller call alone, step 0's start-up solve done before the
loop by ``warm_up``) is pooled per solver and family.  Prints a markdown table: median / p99 /
max in ms, and collisions, per family (rows) and solver (columns), then the pooled row ``all``.
A solver that does not apply to a family (GPI on a non-periodic reference) shows ``n/a``.

Timings are wall clock in one process, solvers side by side: compare ratios on a shared machine.

    python examples/benchmark_tail.py
    python examples/benchmark_tail.py --solvers osqp,ipopt,fatrop --families default,on-path --seeds 2
    python examples/benchmark_tail.py --solvers ipopt --max-step-ms 3
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

from mpc.suite.runner import run_suite


def tails(result) -> dict[tuple[str, str], dict]:
    """``{(family or 'all', solver): {median, p99, max, steps, collisions}}`` of a suite result (``None``:
    the solver did not apply)."""
    pooled: dict[tuple[str, str], list] = {}
    collisions: dict[tuple[str, str], int] = {}
    for r in result.runs:
        if r.result is None:
            continue
        for key in ((r.family, r.solver), ("all", r.solver)):
            pooled.setdefault(key, []).append(np.asarray(r.result.step_ms))
            collisions[key] = collisions.get(key, 0) + int(r.result.summary()["collisions"])
    out = {}
    for key, parts in pooled.items():
        ms = np.concatenate(parts)
        out[key] = {
            "median": float(np.median(ms)),
            "p99": float(np.percentile(ms, 99)),
            "max": float(ms.max()),
            "steps": int(ms.size),
            "collisions": collisions[key],
        }
    return out


def table(result, stats: dict) -> str:
    head = "| family | " + " | ".join(f"{s}: median / p99 / max ms (collisions)" for s in result.solvers) + " |"
    lines = [head, "|---" * (len(result.solvers) + 1) + "|"]
    for fam in [*result.families, "all"]:
        cells = []
        for s in result.solvers:
            t = stats.get((fam, s))
            cells.append(
                "n/a" if t is None else f"{t['median']:.2f} / {t['p99']:.2f} / {t['max']:.2f} ({t['collisions']})"
            )
        lines.append(f"| {fam} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--solvers", default="osqp,ipopt", help="names or variants, comma-separated (osqp[step_qps=4])")
    ap.add_argument("--families", default="all", help="suite families, comma-separated, or all")
    ap.add_argument("--instances", type=int, default=1)
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument(
        "--steps",
        type=int,
        default=int(os.environ["MPC_EXAMPLE_STEPS"]) if "MPC_EXAMPLE_STEPS" in os.environ else None,
        help="shorten every run to this many steps",
    )
    ap.add_argument("--max-step-ms", type=float, default=None, help="each step's deadline (as run --max-step-ms)")
    args = ap.parse_args(argv)
    result = run_suite(
        args.solvers,
        args.families,
        instances=args.instances,
        seeds=args.seeds,
        first_seed=args.first_seed,
        steps=args.steps,
        max_step_ms=args.max_step_ms,
    )
    print(table(result, tails(result)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
