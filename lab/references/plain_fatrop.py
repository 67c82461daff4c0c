"""A plain fatrop OCP of the tracking problem: the reference for the project's ``fatrop`` step time.

:class:`PlainFatropOCP` writes the tracking NLP of :mod:`mpc.controllers.nlp` the textbook way
(3 states per stage, the slacks as stage controls, ``ca.nlpsol(..., "fatrop")`` with its
structure detection); :func:`fatrop_reference` replays it on the states the project's
``fatrop`` (one plan, the fixed margin) visited in closed loop (same parameters, warm-started
from its own previous solution shifted) and times it around the solver call, side by side in
the same process.
"""

from __future__ import annotations

import time
from typing import Any

import casadi as ca
import numpy as np

from mpc.controllers.warmstart import feedforward_guess, window_error
from mpc.cost import TrackingCost
from mpc.dynamics import error_step
from mpc.registry import make_controller
from mpc.scenario import Scenario
from mpc.simulate import simulate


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

        def soft_rows(t, s):  # stage t's obstacle and box rows, softened by its slacks s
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

        The least a control loop does: the solve, its status, the warm start.

        Parameters
        ----------
        k : int
            The step.
        x : numpy.ndarray
            The measured state.

        Returns
        -------
        numpy.ndarray
            The first control of the solution.
        """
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


def fatrop_reference(T: int, steps: int, seed: int) -> dict[str, Any]:
    """The project's fatrop (one plan, the fixed margin) in closed loop, then :class:`PlainFatropOCP` on its states.

    Parameters
    ----------
    T : int
        The horizon.
    steps : int
        The run's length.
    seed : int
        Its noise seed.

    Returns
    -------
    dict
        ``fatrop`` and ``plain`` (median step, ms, step 0 left out), ``ratio``, ``median_du0`` (the
        median of the largest difference of the first controls) and ``steps_apart`` (steps whose first
        controls differ by more than 1e-3).
    """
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
