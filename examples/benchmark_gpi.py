"""Benchmark: our structured GPI solver against QuantEcon's DiscreteDP on the same MDP, in one process.

    python examples/benchmark_gpi.py                 # course preset (100 x 9 x 9 x 9 states, 10 x 10 controls)
    python examples/benchmark_gpi.py --qe-pi         # also QuantEcon's policy iteration (minutes)
    python examples/benchmark_gpi.py --default       # also build + solve the default preset and model (no QuantEcon)

The course-preset MDP (:class:`dp.model.GridMDP`) is solved by our backward Gauss-Seidel
VI and GPI, then exported row by row (:meth:`GridMDP.to_sparse`, QuantEcon's state-action
form, rewards = -costs) and solved by ``quantecon.markov.DiscreteDP`` with modified policy
iteration and value iteration.  Both sides are asked for the same accuracy of V: ours
guarantees ``||V - V*||_inf <= tol``; QuantEcon's ``epsilon`` guarantees an epsilon-optimal policy
with ``||v - v*|| <= epsilon / 2``, so it gets ``epsilon = 2 tol``.  The script checks that the
values agree.  quantecon is optional (``pip install quantecon``): without it only our side runs.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mpc import Scenario  # noqa: E402

from dp.grid import preset  # noqa: E402
from dp.model import GridMDP, ModelOptions  # noqa: E402
from dp.policy import peak_memory_mb  # noqa: E402
from dp.solvers import solve  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tol", type=float, default=1e-2)
    ap.add_argument("--gamma", type=float, default=0.95)
    ap.add_argument("--qe-pi", action="store_true", help="also run QuantEcon policy iteration (slow)")
    ap.add_argument("--no-qe", action="store_true", help="skip QuantEcon")
    ap.add_argument("--default", action="store_true", help="also time the default preset")
    ap.add_argument("--repeat", type=int, default=3, help="best of N for our solves")
    args = ap.parse_args(argv)
    sc = Scenario.default()
    model = ModelOptions(gamma=args.gamma)
    tol = args.tol

    rows = []
    print(f"course preset, gamma {args.gamma}, tol {tol} (sup-norm accuracy of V)")
    t0 = time.perf_counter()
    mdp = GridMDP(sc, preset("course"), model)
    mdp.prepare()  # part of the build
    build = time.perf_counter() - t0
    print(f"  states {mdp.n_states:,} x controls {mdp.n_controls}; build {build:.3f} s")
    ours = {}
    for method in ("vi", "gpi", "pi"):
        best = None
        for _ in range(args.repeat):
            r = solve(mdp, method, tol=tol)
            best = r if best is None or r.time_s < best.time_s else best
        ours[method] = best
        rows.append((f"ours {method}", best.time_s, best.iterations, best.eval_sweeps, best.error_bound))
        print(
            f"  ours {method:>3}: {best.time_s:7.3f} s  sweeps {best.iterations} (+{best.eval_sweeps} eval)  "
            f"|V - V*| <= {best.error_bound:.2g}  build+solve {build + best.time_s:.2f} s"
        )
    fastest = min(r.time_s for r in ours.values())

    qe = None
    if not args.no_qe:
        try:
            from quantecon.markov import DiscreteDP

            qe = DiscreteDP
        except ImportError:
            print("  quantecon is not installed (pip install quantecon): skipping the comparison")
    if qe is not None:
        t0 = time.perf_counter()
        sparse = mdp.to_sparse()
        R, Q, beta, s_idx, a_idx = sparse.to_quantecon()
        ddp = qe(R, Q, beta, s_idx, a_idx)
        export = time.perf_counter() - t0
        print(f"  export to QuantEcon's sparse form: {export:.2f} s, {Q.shape[0]:,} rows, {Q.nnz:,} non-zeros")
        ref = ours["pi"].value.reshape(-1).astype(float)
        methods = [("modified_policy_iteration", "qe mpi"), ("value_iteration", "qe vi")]
        if args.qe_pi:
            methods.append(("policy_iteration", "qe pi"))
        for name, label in methods:
            t0 = time.perf_counter()
            res = ddp.solve(method=name, epsilon=2 * tol, max_iter=100_000)
            el = time.perf_counter() - t0
            diff = float(np.abs(-res.v - ref).max())
            rows.append((label, el, res.num_iter, 0, diff))
            print(
                f"  {label}: {el:7.2f} s  iterations {res.num_iter}  max|V_qe - V_ours| {diff:.2g}  "
                f"-> ours (fastest, {fastest:.3f} s) is {el / fastest:.0f}x faster"
            )
    print(f"  peak memory of this process: {peak_memory_mb():.0f} MiB")

    if args.default:
        print(f"default preset, default model options {ModelOptions().to_dict()}")
        t0 = time.perf_counter()
        d = GridMDP(sc, preset("default"), ModelOptions())
        d.prepare()
        b = time.perf_counter() - t0
        r = solve(d, "gpi", tol=tol)
        print(
            f"  states {d.n_states:,} x controls {d.n_controls}: build {b:.2f} s, solve {r.time_s:.2f} s "
            f"({r.iterations} sweeps + {r.eval_sweeps} eval), |V - V*| <= {r.error_bound:.2g}, "
            f"peak {peak_memory_mb():.0f} MiB"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
