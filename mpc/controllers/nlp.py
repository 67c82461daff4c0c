"""Exact CEC: the finite-horizon tracking problem as one CasADi NLP, solved by IPOPT.

Decision variables, stage-wise: errors ``E = (e_0..e_T)``, controls
``U = (u_0..u_{T-1})`` and obstacle slacks ``S >= 0``.  Parameters: the
measured error ``e_0`` and the reference window ``r_0..r_T`` (heading
unwrapped), so the NLP is built once per scenario and horizon and each step
only changes parameter values and the warm start.

    min   sum_t gamma^t l(e_t, u_t) + gamma^T l_T(e_T) + rho * sum S
    s.t.  e_0 = e(x_k),   e_{t+1} = f(e_t + r_t, u_t) - r_{t+1}
          u_min <= u_t <= u_max
          ||p~_t + r_t - c_i||^2 - (radius_i + margin)^2 + s_{t,i} >= 0       t = 1..T
          workspace shrunk by the margin, softened by one slack per step     t = 1..T

The slacks make an exact (L1) penalty: for ``rho`` above the constraints'
multipliers the solution is the hard-constrained one whenever that exists,
and the NLP stays feasible when noise pushes the robot inside the margin.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..cost import TrackingCost
from ..dynamics import error_step
from ..geometry import wrap_angle
from ..scenario import Scenario
from .base import Controller, Decision

TRUSTED_STATUSES = {"Solve_Succeeded", "Solved_To_Acceptable_Level"}


@dataclass
class TrackingNLP:
    """The NLP's symbolic pieces and index layout, for any horizon ``T``."""

    scenario: Scenario
    T: int
    terminal: bool = True
    slack_penalty: float = 1e3

    def __post_init__(self):
        sc, T = self.scenario, self.T
        cost = TrackingCost.from_weights(sc.cost)
        n_obs = len(sc.obstacles)
        self.n_slack = n_obs + 1  # one per obstacle plus one for the box, per step t = 1..T
        E = ca.SX.sym("E", 3, T + 1)
        U = ca.SX.sym("U", 2, T)
        S = ca.SX.sym("S", self.n_slack, T)
        e0 = ca.SX.sym("e0", 3)
        Rw = ca.SX.sym("R", 3, T + 1)
        m = sc.safety_margin
        J = 0
        g = [E[:, 0] - e0]
        lbg, ubg = [np.zeros(3)], [np.zeros(3)]
        xmin, xmax, ymin, ymax = sc.limits.workspace
        for t in range(T):  # graph construction, once per build: not a hot path
            J += sc.cost.gamma ** t * cost.stage(E[:, t], U[:, t])
            g.append(E[:, t + 1] - error_step(E[:, t], U[:, t], Rw[:, t], Rw[:, t + 1], sc.dt))
            lbg.append(np.zeros(3)); ubg.append(np.zeros(3))
            px = E[0, t + 1] + Rw[0, t + 1]
            py = E[1, t + 1] + Rw[1, t + 1]
            for i, o in enumerate(sc.obstacles):
                g.append((px - o.center[0]) ** 2 + (py - o.center[1]) ** 2 - (o.radius + m) ** 2 + S[i, t])
                lbg.append([0.0]); ubg.append([np.inf])
            sb = S[n_obs, t]
            g.append(ca.vertcat(px - (xmin + m) + sb, (xmax - m) - px + sb, py - (ymin + m) + sb, (ymax - m) - py + sb))
            lbg.append(np.zeros(4)); ubg.append(np.full(4, np.inf))
        if self.terminal:
            J += sc.cost.gamma ** T * cost.terminal(E[:, T])
        J += self.slack_penalty * ca.sum1(ca.sum2(S))
        self.x = ca.vertcat(ca.vec(E), ca.vec(U), ca.vec(S))
        self.p = ca.vertcat(e0, ca.vec(Rw))
        self.f = J
        self.g = ca.vertcat(*g)
        self.lbg = np.concatenate([np.ravel(a) for a in lbg])
        self.ubg = np.concatenate([np.ravel(a) for a in ubg])
        nE, nU = 3 * (T + 1), 2 * T
        self.slices = {"E": slice(0, nE), "U": slice(nE, nE + nU), "S": slice(nE + nU, nE + nU + self.n_slack * T)}
        lim = sc.limits
        self.lbx = np.concatenate([np.full(nE, -np.inf), np.tile(lim.u_min, T), np.zeros(self.n_slack * T)])
        self.ubx = np.concatenate([np.full(nE, np.inf), np.tile(lim.u_max, T), np.full(self.n_slack * T, np.inf)])

    def nlp(self) -> dict:
        return {"x": self.x, "p": self.p, "f": self.f, "g": self.g}

    def pack(self, E: np.ndarray, U: np.ndarray, S: np.ndarray | None = None) -> np.ndarray:
        """Flatten ``E (T+1, 3)``, ``U (T, 2)``, ``S (T, n_slack)`` into the decision vector."""
        S = np.zeros((self.T, self.n_slack)) if S is None else S
        return np.concatenate([np.ravel(E), np.ravel(U), np.ravel(S)])

    def unpack(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x = np.asarray(x).ravel()
        return (x[self.slices["E"]].reshape(self.T + 1, 3), x[self.slices["U"]].reshape(self.T, 2),
                x[self.slices["S"]].reshape(self.T, self.n_slack))

    @staticmethod
    def params(e0: np.ndarray, window: np.ndarray) -> np.ndarray:
        return np.concatenate([e0, np.ravel(window)])


def feedforward_guess(scenario: Scenario, e0: np.ndarray, window: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A cold start: the reference's own velocities (clipped), rolled out from ``e0``."""
    d = np.diff(window, axis=0)
    u = np.column_stack([np.linalg.norm(d[:, :2], axis=1), d[:, 2]]) / scenario.dt
    u = np.clip(u, scenario.limits.u_min, scenario.limits.u_max)
    return rollout(scenario, e0, u, window), u


def rollout(scenario: Scenario, e0: np.ndarray, U: np.ndarray, window: np.ndarray) -> np.ndarray:
    E = np.empty((len(U) + 1, 3))
    E[0] = e0
    for t in range(len(U)):  # cold starts only, T steps of a 3-vector
        E[t + 1] = error_step(E[t], U[t], window[t], window[t + 1], scenario.dt)
    return E


class NonlinearMPC(Controller):
    """Receding-horizon CEC with the exact NLP (IPOPT), warm-started from the shifted plan."""

    name = "ipopt"
    options = {"max_iter": 100, "tol": 1e-6, "slack_penalty": 1e3}

    def __init__(self, scenario: Scenario, **options):
        super().__init__(scenario, **options)
        self.T = scenario.cost.horizon
        self.problem = TrackingNLP(scenario, self.T, slack_penalty=float(self.settings["slack_penalty"]))
        opts = {"print_time": False, "expand": True, "error_on_fail": False,
                "ipopt": {"print_level": 0, "sb": "yes", "max_iter": int(self.settings["max_iter"]),
                          "tol": float(self.settings["tol"]), "acceptable_tol": 1e-4,
                          "warm_start_init_point": "yes", "warm_start_bound_push": 1e-6,
                          "warm_start_mult_bound_push": 1e-6, "mu_init": 1e-3,
                          # measured on the default scenario: these cut the median step by ~10 %
                          # (adaptive barrier: fewer iterations from a warm start; the problem is
                          # well scaled, so IPOPT's and MUMPS's scaling passes cost time and buy nothing)
                          "mu_strategy": "adaptive", "nlp_scaling_method": "none",
                          "mumps_permuting_scaling": 0, "mumps_scaling": 0}}
        self.solver = ca.nlpsol("cec", "ipopt", self.problem.nlp(), opts)
        self.reset()

    def reset(self) -> None:
        super().reset()
        self._warm: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # x, lam_x, lam_g

    def _initial_guess(self, e0: np.ndarray, window: np.ndarray):
        P = self.problem
        if self._warm is None:
            E, U = feedforward_guess(self.scenario, e0, window)
            return P.pack(E, U), None, None
        x, lam_x, lam_g = self._warm
        E, U, S = P.unpack(x)
        E = np.vstack([E[1:], E[-1:]])
        U = np.vstack([U[1:], U[-1:]])
        S = np.vstack([S[1:], S[-1:]])
        # the new window's heading is unwrapped from a new origin: keep the plan's e_theta continuous
        E[:, 2] -= 2 * np.pi * np.round((E[0, 2] - e0[2]) / (2 * np.pi))
        E[0] = e0
        E[-1] = error_step(E[-2], U[-1], window[-2], window[-1], self.scenario.dt)
        return P.pack(E, U, S), lam_x, lam_g

    def solve(self, k: int, x: np.ndarray) -> Decision:
        P = self.problem
        window = self.scenario.reference_window(k, self.T + 1)
        e0 = x - window[0]
        e0[2] = wrap_angle(e0[2])
        x0, lam_x, lam_g = self._initial_guess(e0, window)
        args = dict(x0=x0, p=P.params(e0, window), lbx=P.lbx, ubx=P.ubx, lbg=P.lbg, ubg=P.ubg)
        if lam_x is not None:
            args.update(lam_x0=lam_x, lam_g0=lam_g)
        sol = self.solver(**args)
        stats = self.solver.stats()
        status = str(stats.get("return_status", "unknown"))
        iters = int(stats.get("iter_count", -1))
        xs = np.asarray(sol["x"]).ravel()
        E, U, S = P.unpack(xs)
        if status not in TRUSTED_STATUSES or not np.all(np.isfinite(xs)):
            self._warm = None  # a failed iterate is never a warm start
            return self.fallback_decision(status, iterations=iters)
        self._warm = (xs, np.asarray(sol["lam_x"]).ravel(), np.asarray(sol["lam_g"]).ravel())
        self.remember_plan(U)
        return Decision(u=U[0].copy(), status=status, iterations=iters, plan=E + window,
                        extras={"slack": float(S.sum()), "objective": float(sol["f"])})
