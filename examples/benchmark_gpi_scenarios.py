"""GPI against IPOPT on any scenario: cost, RMS, collisions, steps to reach the path, off-grid steps.

    python examples/benchmark_gpi_scenarios.py [--scenario FILE] [--seed 0] [--seeds 20]
                                               [--solvers gpi,ipopt] [--opt KEY=VALUE ...]

Solves (or reuses from the cache) the scenario's GPI policy first and reports its build + solve
time (wall and CPU) and the process's peak memory, then runs every solver on the same seeds and
prints one line per solver: mean closed-loop cost, mean RMS position error, collisions (and runs
with one), the largest and mean number of steps until the position error is first below 0.3 m,
steps whose error was off the GPI grid, and the cost and RMS ratios to the last solver listed.
"""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np

from mpc import make_controller, simulate
from mpc.scenario import load_scenario

REACH = 0.3  # metres: "on the path"


def parse_opts(pairs: list[str]) -> dict[str, str]:
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep:
            raise SystemExit(f"--opt needs KEY=VALUE, got {pair!r}")
        out[key] = value
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", help="scenario TOML (default: the default scenario)")
    ap.add_argument("--seed", type=int, default=0, help="first seed (default: %(default)s)")
    ap.add_argument("--seeds", type=int, default=20, help="number of seeds (default: %(default)s)")
    ap.add_argument("--solvers", default="gpi,ipopt", help="comma-separated; ratios are to the last one")
    ap.add_argument("--opt", action="append", default=[], metavar="KEY=VALUE", help="a gpi option (repeatable)")
    args = ap.parse_args(argv)
    sc = load_scenario(args.scenario)
    seeds = range(args.seed, args.seed + args.seeds)
    names = [s.strip() for s in args.solvers.split(",") if s.strip()]
    rows = {}
    for name in names:
        opts = parse_opts(args.opt) if name == "gpi" else {}
        c0, w0 = time.process_time(), time.perf_counter()
        ctrl = make_controller(name, sc, **opts)
        if name == "gpi":
            info = ctrl.policy.info
            print(
                f"gpi policy: {ctrl.horizon.describe()}, {info.get('states', 0):,} states, "
                f"{'from the cache' if ctrl.from_cache else 'solved'}: build + solve "
                f"{info.get('build_s', 0) + info.get('solve_s', 0):.2f} s when solved; this set-up "
                f"{time.perf_counter() - w0:.2f} s wall, {time.process_time() - c0:.2f} s CPU; peak memory "
                f"{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB"
            )
        res = []
        for seed in seeds:
            run = simulate(sc, ctrl, seed=seed)
            m = run.metrics
            err = np.linalg.norm(run.states[:, :2] - run.references[:, :2], axis=1)
            reach = int(np.argmax(err < REACH)) if (err < REACH).any() else -1
            off = int(run.column("off_grid", 0.0).sum())
            res.append((m["closed_loop_cost"], m["rms_position_error"], m["collisions"], reach, off))
        rows[name] = np.array(res, dtype=float)
    base = rows[names[-1]]
    print(f"{sc.name}, seeds {seeds.start}..{seeds.stop - 1}:")
    for name in names:
        r = rows[name]
        reach = r[:, 3]
        never = int((reach < 0).sum())
        print(
            f"  {name:8s} cost {r[:, 0].mean():8.1f}  RMS {r[:, 1].mean():.4f} m  collisions {int(r[:, 2].sum())} "
            f"({int((r[:, 2] > 0).sum())} runs)  reach<{REACH} m: max {int(reach.max())} "
            f"mean {reach.mean():.1f} steps"
            f"{f' ({never} never)' if never else ''}  off-grid steps {int(r[:, 4].sum())}  "
            f"cost x{r[:, 0].mean() / base[:, 0].mean():.4f}  RMS x{r[:, 1].mean() / base[:, 1].mean():.3f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
