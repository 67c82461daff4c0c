"""Step time against horizon: the convex CEC (OSQP, qpsolvers backends) against IPOPT.

For each horizon T the default scenario (seed 10) is run in closed loop once to
warm up (build, first factorisations, caches), then once timed; a step is the
controller call alone, as ``mpc.simulate`` records it.  (The timed run repeats a
fresh controller's run: a cold start restarts what OSQP adapted before.)  The
first step is a cold start, iterated to convergence even for RTI, so the p95 and
maximum include it.  Prints median and 95th
percentile step time (ms) per solver and horizon, the speed-up over IPOPT, and
closed-loop cost and collisions; optionally saves a log-log plot.

    python examples/benchmark_qp.py --plot scaling.png
    python examples/benchmark_qp.py --horizons 10 --solvers osqp,ipopt,osqp-sqp
"""
from __future__ import annotations

import argparse
import os
import sys

import numpy as np

from mpc.registry import entries, make_controller
from mpc.scenario import Scenario
from mpc.simulate import simulate

QPSOLVERS = ("daqp", "piqp", "clarabel", "proxqp")   # add others with --solvers


def default_solvers() -> list[str]:
    installed = {e.name for e in entries() if e.available}
    return ["osqp", "ipopt", "fatrop"] + [f"qpsolvers:{b}" for b in QPSOLVERS if f"qpsolvers:{b}" in installed]


def measure(solver: str, T: int, steps: int, seed: int) -> dict:
    sc = Scenario.default().replace(cost={"horizon": T})
    controller = make_controller(solver, sc)
    simulate(sc, controller, seed=seed, steps=min(steps, 20))           # warm-up
    run = simulate(sc, controller, seed=seed, steps=steps)
    s = run.summary()
    return {"median": float(np.median(run.step_ms)), "p95": float(np.percentile(run.step_ms, 95)),
            "cost": s["closed_loop_cost"], "collisions": s["collisions"], "failures": s["solver_failures"]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizons", type=int, nargs="+", default=[5, 10, 20, 40, 80])
    ap.add_argument("--solvers", default=None, help="comma-separated registry names (default: osqp, ipopt, "
                                                    "installed qpsolvers backends among " + ", ".join(QPSOLVERS) + ")")
    ap.add_argument("--steps", type=int, default=int(os.environ.get("MPC_EXAMPLE_STEPS", 240)))
    ap.add_argument("--seed", type=int, default=10)
    ap.add_argument("--plot", default=None, help="save a log-log plot of median step time against T here")
    args = ap.parse_args(argv)
    solvers = args.solvers.split(",") if args.solvers else default_solvers()

    results: dict[tuple[str, int], dict] = {}
    for T in args.horizons:
        for solver in solvers:
            results[solver, T] = r = measure(solver, T, args.steps, args.seed)
            print(f"  T={T:3d} {solver:20s} median {r['median']:8.3f} ms  p95 {r['p95']:8.3f} ms  "
                  f"cost {r['cost']:8.2f}  collisions {r['collisions']}  failures {r['failures']}",
                  file=sys.stderr, flush=True)

    head = "| T | " + " | ".join(f"{s} median / p95 (ms)" for s in solvers)
    has_ratio = "osqp" in solvers and "ipopt" in solvers
    print(head + (" | ipopt / osqp (median) |" if has_ratio else " |"))
    print("|---" * (len(solvers) + 1 + has_ratio) + "|")
    for T in args.horizons:
        cells = [f"{results[s, T]['median']:.3f} / {results[s, T]['p95']:.3f}" for s in solvers]
        ratio = [f"{results['ipopt', T]['median'] / results['osqp', T]['median']:.1f}x"] if has_ratio else []
        print(f"| {T} | " + " | ".join(cells + ratio) + " |")
    print()
    print("| T | " + " | ".join(f"{s} cost (collisions)" for s in solvers) + " |")
    print("|---" * (len(solvers) + 1) + "|")
    for T in args.horizons:
        print(f"| {T} | " + " | ".join(f"{results[s, T]['cost']:.2f} ({results[s, T]['collisions']})"
                                       for s in solvers) + " |")

    if args.plot:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 4.2))
        for s in solvers:
            med = [results[s, T]["median"] for T in args.horizons]
            p95 = [results[s, T]["p95"] for T in args.horizons]
            line, = ax.loglog(args.horizons, med, "o-", label=s)
            ax.fill_between(args.horizons, med, p95, color=line.get_color(), alpha=0.15)
        ax.set_xticks(args.horizons, [str(T) for T in args.horizons])
        ax.minorticks_off()
        ax.set_xlabel("horizon T (steps)")
        ax.set_ylabel("step time (ms): median, band to p95")
        ax.set_title(f"controller step time, default scenario, seed {args.seed}")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(args.plot, dpi=120)
        print(f"plot: {args.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
