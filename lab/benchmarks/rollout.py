"""Time the GPI policy's T-step rollout (dp.rollout) and how far its cheaper variants are from the exact plan.

    python -m lab.benchmarks.rollout                       # default scenario and preset, T = 10 and 20
    python -m lab.benchmarks.rollout --scenario on-path:0 --calls 300 --horizons 10,20

Plans start from the states of a closed-loop GPI run (seed 10), one call per state, cycling over the run.
Every variant is warmed up first (numba compiles, or loads its cache, on its first call); its first-call,
compile and import times are measured in fresh processes (``--no-compile`` skips them).  The distances
are those of each variant's plan from the exact one (numba's, else numpy's; both are the controller's own
plan to the bit): the position at stage ``T`` (mean and max over the plans), at any stage (max), how often
stage 0's control differs and the share of stages whose control does.  Prints markdown tables; runs in
well under a minute.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mpc import Scenario, make_controller, simulate
from mpc.suite.families import generate

from dp.rollout import HAVE_NUMBA, PolicyRollout, reference_rollout

ROOT = Path(__file__).resolve().parents[2]  # the checkout (the fresh processes import its mpc and dp)


def load_scenario(spec: str) -> Scenario:
    if spec == "default":
        return Scenario.default()
    family, _, instance = spec.partition(":")
    return generate(family, int(instance or 0))


def timings(fns: dict, starts, T: int, rounds: int = 1) -> dict[str, np.ndarray]:
    """Wall time (microseconds) of each ``fn(k, x, T)`` at each start, the variants taken in turn at every
    start (so that the load of a shared machine falls on all alike); the best of ``rounds`` calls."""
    out = {label: np.empty(len(starts)) for label in fns}
    clock = time.perf_counter_ns
    for i, (k, x) in enumerate(starts):
        for label, fn in fns.items():
            best = np.inf
            for _ in range(rounds):
                t0 = clock()
                fn(k, x, T)
                best = min(best, clock() - t0)
            out[label][i] = best / 1e3
    return out


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


FIRST_CALL = """
import os, sys, time
if os.environ.get("ROLLOUT_NO_CACHE"):
    import numba
    _njit = numba.njit
    def njit(*a, **k):
        k["cache"] = False
        return _njit(*a, **k)
    numba.njit = njit
t0 = time.perf_counter()
import dp.rollout as r
t1 = time.perf_counter()
from mpc import Scenario, make_controller
ctrl = make_controller("gpi", Scenario.default(), preset={preset!r})
ro = r.PolicyRollout(ctrl, backend="numba")
x = ctrl.scenario.start
t2 = time.perf_counter()
ro.plan(0, x, 10)
t3 = time.perf_counter()
ro.plan(0, x, 10)
t4 = time.perf_counter()
print(t1 - t0, t3 - t2, t4 - t3)
"""


def first_call(preset: str, env: dict[str, str]) -> tuple[float, float, float]:
    """``(import s, first call s, second call s)`` of the numba rollout in a fresh process."""
    proc = subprocess.run(
        [sys.executable, "-c", FIRST_CALL.format(preset=preset)],
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT), **env},
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    a, b, c = (float(v) for v in proc.stdout.split()[-3:])
    return a, b, c


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--scenario", default="default", help="default, or FAMILY:INSTANCE of mpc.suite.families")
    p.add_argument("--preset", default="default", help="grid preset (dp.grid.PRESETS)")
    p.add_argument("--calls", type=int, default=300, help="timed calls per variant and horizon")
    p.add_argument("--solve-calls", type=int, default=40, help="timed calls of the controller.solve loop")
    p.add_argument("--horizons", default="10,20", help="comma-separated T")
    p.add_argument("--no-compile", action="store_true", help="skip the fresh-process compile timings")
    args = p.parse_args(argv)
    horizons = [int(t) for t in args.horizons.split(",")]

    sc = load_scenario(args.scenario)
    ctrl = make_controller("gpi", sc, preset=args.preset)
    run = simulate(sc, ctrl, seed=10)
    n = len(run.controls)
    starts = [(i % n, run.states[i % n]) for i in range(args.calls)]

    variants = [("a. numpy, fine", "numpy", "fine")]
    if HAVE_NUMBA:
        variants += [
            ("b. numba, fine", "numba", "fine"),
            ("c. numba, fine at 0, then coarse", "numba", "coarse"),
            ("d. numba, fine at 0, then lookup", "numba", "lookup"),
        ]
    variants += [
        ("c. numpy, fine at 0, then coarse", "numpy", "coarse"),
        ("d. numpy, fine at 0, then lookup", "numpy", "lookup"),
    ]
    rollouts = {label: PolicyRollout(ctrl, backend=b, after=a) for label, b, a in variants}
    exact = rollouts["b. numba, fine" if HAVE_NUMBA else "a. numpy, fine"]
    for ro in rollouts.values():
        ro.plan(0, np.asarray(sc.start, dtype=float), 2)  # compile, or load numba's cache

    print(f"scenario {sc.name}, preset {args.preset}, {ctrl.W.shape[0]} value stages of {ctrl.W.shape[1:]},")
    print(f"look-ahead {len(ctrl.fine_controls)} controls, policy grid {len(ctrl.controls)}; CPU: {cpu_name()}")
    print(f"{args.calls} calls per row at the states of a closed-loop run (seed 10); times in microseconds\n")
    head = ["variant", "T", "median", "p99", "per stage (median)", "mean dp_T (m)", "max dp_T (m)", "max dp_t (m)"]
    print("| " + " | ".join([*head, "u_0 differs", "stages whose u differs"]) + " |")
    print("|---" * (len(head) + 2) + "|")
    for T in horizons:
        ref = [exact.plan(k, x, T) for k, x in starts]
        loop = timings({"solve": lambda k, x, T: reference_rollout(ctrl, k, x, T)}, starts[: args.solve_calls], T)
        t = loop["solve"]
        print(f"| controller.solve loop | {T} | {np.median(t):.0f} | {np.percentile(t, 99):.0f} | "
              f"{np.median(t) / T:.1f} | 0 | 0 | 0 | 0 | 0 |")  # fmt: skip
        times = timings({label: ro.plan for label, ro in rollouts.items()}, starts, T)
        for label, ro in rollouts.items():
            t = times[label]
            plans = [ro.plan(k, x, T) for k, x in starts]
            d = np.array([np.hypot(*(pl.X[T, :2] - r.X[T, :2])) for pl, r in zip(plans, ref, strict=True)])
            u0 = np.mean([not np.array_equal(pl.U[0], r.U[0]) for pl, r in zip(plans, ref, strict=True)])
            stages = np.mean([(pl.U != r.U).any(axis=1).mean() for pl, r in zip(plans, ref, strict=True)])
            dmax = max(float(np.hypot(*(pl.X[:, :2] - r.X[:, :2]).T).max()) for pl, r in zip(plans, ref, strict=True))
            print(f"| {label} | {T} | {np.median(t):.0f} | {np.percentile(t, 99):.0f} | {np.median(t) / T:.1f} | "
                  f"{d.mean():.3g} | {d.max():.3g} | {dmax:.3g} | {u0:.1%} | {stages:.1%} |")  # fmt: skip

    if HAVE_NUMBA and not args.no_compile:
        print("\nnumba in a fresh process (default scenario, this preset): seconds")
        print("| cache | import dp.rollout | first call (T=10) | second call |")
        print("|---|---|---|---|")
        with tempfile.TemporaryDirectory() as tmp:
            rows = [
                ("cache=False", {"ROLLOUT_NO_CACHE": "1", "NUMBA_CACHE_DIR": tmp}),
                ("cache=True, cold (compile + write)", {"NUMBA_CACHE_DIR": tmp}),
                ("cache=True, warm (load)", {"NUMBA_CACHE_DIR": tmp}),
            ]
            for label, env in rows:
                a, b, c = first_call(args.preset, env)
                print(f"| {label} | {a:.2f} | {b:.2f} | {c * 1e3:.3f} ms |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
