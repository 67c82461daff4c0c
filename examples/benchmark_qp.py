"""Step time against horizon: the convex CEC (OSQP, qpsolvers backends) against IPOPT.

For each horizon T the default scenario (seed 10) is run in closed loop once to
warm up (build, first factorisations, caches), then once timed; a step is the
controller call alone, as ``mpc.simulate`` records it.  (The timed run repeats a
fresh controller's run: a cold start restarts what OSQP adapted before.)  The
first step is a cold start, iterated to convergence even for RTI, so the p95 and
maximum include it.  Prints median and 95th
percentile step time (ms) per solver and horizon, the speed-up over IPOPT, and
closed-loop cost and collisions; optionally saves a log-log plot.

``--fatrop-reference``: the reference for fatrop's speed, a plain fatrop OCP of the same
problem written the textbook way (:class:`PlainFatropOCP`: 3 states per stage, the
slacks as stage controls, ``ca.nlpsol(..., "fatrop")`` with its structure detection),
replayed on the states the project's ``fatrop`` visited (same parameters, warm-started
from its own previous solution shifted) and timed around the solver call, side by side
in the same process; prints both medians, their ratio and the largest difference of
the first controls.

    python examples/benchmark_qp.py --plot scaling.png
    python examples/benchmark_qp.py --horizons 10 --solvers osqp,ipopt,osqp-sqp
    python examples/benchmark_qp.py --horizons 10 --solvers fatrop --fatrop-reference
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import casadi as ca
import numpy as np

from mpc.controllers.warmstart import feedforward_guess, window_error
from mpc.cost import TrackingCost
from mpc.dynamics import error_step
from mpc.registry import entries, make_controller
from mpc.scenario import Scenario
from mpc.simulate import simulate

QPSOLVERS = ("daqp", "piqp", "clarabel", "proxqp")  # add others with --solvers


def default_solvers() -> list[str]:
    installed = {e.name for e in entries() if e.available}
    return ["osqp", "ipopt", "fatrop"] + [f"qpsolvers:{b}" for b in QPSOLVERS if f"qpsolvers:{b}" in installed]


class PlainFatropOCP:
    """The tracking NLP of :mod:`mpc.controllers.nlp` as a textbook fatrop OCP.

    Stage ``t < T``: state ``e_t`` (3), control ``(u_t, s_t)`` (``s_t``: the slacks of stage ``t``'s
    obstacle and box rows, ``s_0`` softening nothing); the last stage: ``e_T`` and its slacks ``s_T``.
    """

    def __init__(self, sc: Scenario, T: int, tol: float = 1e-6, max_iter: int = 100, slack_penalty: float = 1e3):
        self.sc, self.T = sc, T
        cost = TrackingCost.from_weights(sc.cost)
        self.ns = ns = len(sc.obstacles) + 1
        m = sc.safety_margin
        xmin, xmax, ymin, ymax = sc.limits.workspace
        E = [ca.SX.sym(f"e{t}", 3) for t in range(T + 1)]
        U = [ca.SX.sym(f"u{t}", 2 + ns) for t in range(T)]
        s_T = ca.SX.sym("sT", ns)
        e0, R = ca.SX.sym("e0", 3), ca.SX.sym("R", 3, T + 1)
        g, lbg, ubg = [], [], []

        def soft_rows(t, s):
            px, py = E[t][0] + R[0, t], E[t][1] + R[1, t]
            rows = [
                (px - o.center[0]) ** 2 + (py - o.center[1]) ** 2 - (o.radius + m) ** 2 + s[i]
                for i, o in enumerate(sc.obstacles)
            ]
            b = s[ns - 1]
            rows += [px - (xmin + m) + b, (xmax - m) - px + b, py - (ymin + m) + b, (ymax - m) - py + b]
            g.append(ca.vertcat(*rows))
            lbg.append(np.zeros(len(rows)))
            ubg.append(np.full(len(rows), np.inf))

        J = 0
        for t in range(T):
            J += sc.cost.gamma**t * cost.stage(E[t], U[t][:2]) + slack_penalty * ca.sum1(U[t][2:])
            equalities = [E[t + 1] - error_step(E[t], U[t][:2], R[:, t], R[:, t + 1], sc.dt)]
            if t == 0:
                equalities.append(E[0] - e0)
            for row in equalities:
                g.append(row)
                lbg.append(np.zeros(3))
                ubg.append(np.zeros(3))
            if t > 0:
                soft_rows(t, U[t][2:])
        soft_rows(T, s_T)
        J += sc.cost.gamma**T * cost.terminal(E[T]) + slack_penalty * ca.sum1(s_T)
        x = ca.vertcat(*[z for t in range(T) for z in (E[t], U[t])], E[T], s_T)
        self.lbg, self.ubg = np.concatenate(lbg), np.concatenate(ubg)
        lo_u, hi_u = np.r_[sc.limits.u_min, np.zeros(ns)], np.r_[sc.limits.u_max, np.full(ns, np.inf)]
        self.lbx = np.r_[np.tile(np.r_[np.full(3, -np.inf), lo_u], T), np.full(3, -np.inf), np.zeros(ns)]
        self.ubx = np.r_[np.tile(np.r_[np.full(3, np.inf), hi_u], T), np.full(3, np.inf), np.full(ns, np.inf)]
        equality = [lo == hi for lo, hi in zip(self.lbg, self.ubg, strict=True)]
        nlp = {"x": x, "p": ca.vertcat(e0, ca.vec(R)), "f": J, "g": ca.vertcat(*g)}
        self.solver = ca.nlpsol(
            "plain_ocp",
            "fatrop",
            nlp,
            {
                "print_time": False,
                "expand": True,
                "error_on_fail": False,
                "structure_detection": "auto",
                "equality": equality,
                "fatrop": {"print_level": 0, "max_iter": max_iter, "tol": tol, "mu_init": 1e-3},
            },
        )
        self.width = 5 + ns
        self.warm: tuple | None = None

    def step(self, k: int, x: np.ndarray) -> np.ndarray:
        """``u_0`` at step ``k``, state ``x``, from the previous solution shifted one stage (else the cold start).
        The least a control loop does: the solve, its status, the warm start."""
        T, w = self.T, self.width
        window = self.sc.reference_window(k, T + 1)
        e0 = window_error(x, window)
        args = {"p": np.r_[e0, window.ravel()], "lbx": self.lbx, "ubx": self.ubx, "lbg": self.lbg, "ubg": self.ubg}
        if self.warm is None:  # the controllers' cold start: the reference's velocities rolled out
            E, U = feedforward_guess(self.sc, e0, window)
            args["x0"] = np.r_[np.hstack([E[:T], U, np.zeros((T, self.ns))]).ravel(), E[T], np.zeros(self.ns)]
        else:
            z, lam_x, lam_g = self.warm
            stages = z[: T * w].reshape(T, w)
            shifted = np.vstack([stages[1:], stages[-1:]])
            shifted[-1, :3] = z[T * w : T * w + 3]
            shifted[0, :3] = e0
            args.update(x0=np.r_[shifted.ravel(), z[T * w :]], lam_x0=lam_x, lam_g0=lam_g)
        sol = self.solver(**args)
        z = np.asarray(sol["x"]).ravel()
        if not self.solver.stats()["success"]:  # a loop has to know: an unconverged solve is no warm start
            self.warm = None
            return z[3:5].copy()
        self.warm = (z, np.asarray(sol["lam_x"]).ravel(), np.asarray(sol["lam_g"]).ravel())
        return z[3:5].copy()


def fatrop_reference(T: int, steps: int, seed: int) -> dict:
    """The project's fatrop (single plan) in closed loop, then :class:`PlainFatropOCP` on the states it visited."""
    sc = Scenario.default().replace(cost={"horizon": T})
    controller = make_controller("fatrop", sc, candidates=False, risk=None)  # the plain OCP: fixed margin
    simulate(sc, controller, seed=seed, steps=min(steps, 20))  # warm-up
    run = simulate(sc, controller, seed=seed, steps=steps)
    plain = PlainFatropOCP(sc, T)
    ms, du = np.empty(steps), np.empty(steps)
    for k in range(steps):
        t0 = time.perf_counter()
        u = plain.step(k, run.states[k])
        ms[k] = 1e3 * (time.perf_counter() - t0)
        du[k] = np.abs(u - run.controls[k]).max()
    # step 0 is the start-up solve (warm_up for the controller), left out of both
    project, reference = float(np.median(run.step_ms[1:])), float(np.median(ms[1:]))
    return {
        "fatrop": project,
        "plain": reference,
        "ratio": project / reference,
        "median_du0": float(np.median(du)),
        "steps_apart": int((du > 1e-3).sum()),
    }


def measure(solver: str, T: int, steps: int, seed: int) -> dict:
    sc = Scenario.default().replace(cost={"horizon": T})
    controller = make_controller(solver, sc)
    simulate(sc, controller, seed=seed, steps=min(steps, 20))  # warm-up
    run = simulate(sc, controller, seed=seed, steps=steps)
    s = run.summary()
    return {
        "median": float(np.median(run.step_ms)),
        "p95": float(np.percentile(run.step_ms, 95)),
        "cost": s["closed_loop_cost"],
        "collisions": s["collisions"],
        "failures": s["solver_failures"],
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizons", type=int, nargs="+", default=[5, 10, 20, 40, 80])
    ap.add_argument(
        "--solvers",
        default=None,
        help="comma-separated registry names (default: osqp, ipopt, "
        "installed qpsolvers backends among " + ", ".join(QPSOLVERS) + ")",
    )
    ap.add_argument("--steps", type=int, default=int(os.environ.get("MPC_EXAMPLE_STEPS", 240)))
    ap.add_argument("--seed", type=int, default=10)
    ap.add_argument(
        "--fatrop-reference",
        action="store_true",
        help="also time the plain fatrop OCP of the same problem against the project's fatrop",
    )
    ap.add_argument("--plot", default=None, help="save a log-log plot of median step time against T here")
    args = ap.parse_args(argv)
    solvers = args.solvers.split(",") if args.solvers else default_solvers()

    results: dict[tuple[str, int], dict] = {}
    for T in args.horizons:
        for solver in solvers:
            results[solver, T] = r = measure(solver, T, args.steps, args.seed)
            print(
                f"  T={T:3d} {solver:20s} median {r['median']:8.3f} ms  p95 {r['p95']:8.3f} ms  "
                f"cost {r['cost']:8.2f}  collisions {r['collisions']}  failures {r['failures']}",
                file=sys.stderr,
                flush=True,
            )

    if args.fatrop_reference:
        print(
            "| T | fatrop median (ms) | plain fatrop OCP median (ms) | ratio | median abs u_0 difference "
            "| steps with u_0 apart > 1e-3 |"
        )
        print("|---|---|---|---|---|---|")
        for T in args.horizons:
            r = fatrop_reference(T, args.steps, args.seed)
            print(
                f"| {T} | {r['fatrop']:.3f} | {r['plain']:.3f} | {r['ratio']:.2f}x | {r['median_du0']:.1e} "
                f"| {r['steps_apart']} |"
            )
        print()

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
        print(
            f"| {T} | "
            + " | ".join(f"{results[s, T]['cost']:.2f} ({results[s, T]['collisions']})" for s in solvers)
            + " |"
        )

    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 4.2))
        for s in solvers:
            med = [results[s, T]["median"] for T in args.horizons]
            p95 = [results[s, T]["p95"] for T in args.horizons]
            (line,) = ax.loglog(args.horizons, med, "o-", label=s)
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
