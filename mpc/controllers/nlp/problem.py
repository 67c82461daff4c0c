"""The exact CEC's NLP: its symbolic pieces and index layout (the package docstring states it)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ...cost import TrackingCost
from ...dynamics import error_step
from ...scenario import Scenario
from ..chance import StageMargins


@dataclass
class TrackingNLP:
    """The NLP's symbolic pieces and index layout, for any horizon ``T``."""

    scenario: Scenario
    T: int
    terminal: bool = True
    slack_penalty: float = 1e3
    ocp_layout: bool = False
    terminal_value: Any = None  # a TerminalValue: V(stage, e_T) replaces l_T (the stage is the last parameter)
    stage_margins: bool = False  # chance constraints: per-stage margins beyond safety_margin as parameters
    derivative_functions: bool = False  # with terminal_value: the solver takes grad_f and hess_lag functions
    #: moving agents (:mod:`mpc.controllers.agents`): slots per stage (0: none), the stages that have them (0: all),
    #: the steps' midpoints too, and their slacks' penalty per squared metre
    agent_slots: int = 0
    agent_stages: int = 0
    agent_midpoints: bool = True
    agent_penalty: float = 100.0
    #: the solver's options this NLP needs (its derivative functions), empty for the plain NLP
    solver_functions: dict = dataclasses.field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self):
        sc, T = self.scenario, self.T
        cost = TrackingCost.from_weights(sc.cost)
        n_obs = len(sc.obstacles)
        K = self.agent_slots
        reach = min(self.agent_stages or T, T) if K else 0  # the stages with agent rows
        mids = self.agent_midpoints and K > 0
        # one per obstacle plus one for the box, per step t = 1..T; with agents one per stage row and midpoint row
        ns = self.n_slack = n_obs + 1 + K * (2 if mids else 1)
        X = [ca.SX.sym(f"x{t}", 3) for t in range(T + 1)]
        if self.ocp_layout:  # v_0 = u_0, v_t = (u_t, s_t), and the last stage's slacks s_T after x_T
            V = [ca.SX.sym("v0", 2)] + [ca.SX.sym(f"v{t}", 2 + ns) for t in range(1, T)]
            S_T = ca.SX.sym(f"s{T}", ns)
        else:  # v_t = (u_t, s_{t+1})
            V = [ca.SX.sym(f"v{t}", 2 + ns) for t in range(T)]
        e0 = ca.SX.sym("e0", 3)
        Rw = ca.SX.sym("R", 3, T + 1)
        # chance constraints: per stage t = 1..T, each disc's and each axis's margin beyond the floor
        Md, Mb = ca.SX.sym("Md", n_obs, T), ca.SX.sym("Mb", 2, T)
        # the agents' slots: (c_x, c_y, R) per slot, stages t = 1..reach (column t - 1), steps t = 0..reach-1's
        # midpoints (column t)
        Ag, Am = ca.SX.sym("Ag", 3 * K, reach), ca.SX.sym("Am", 3 * K, reach)
        m = sc.safety_margin
        xmin, xmax, ymin, ymax = sc.limits.workspace
        g, lbg, ubg, equality = [], [], [], []

        def slack(t):  # the slacks of stage t >= 1's path rows
            if not self.ocp_layout:
                return V[t - 1][2:]
            return S_T if t == T else V[t][2:]

        def rows(expr, lo, hi):
            n = expr.shape[0]
            g.append(expr)
            lbg.append(np.broadcast_to(lo, n))
            ubg.append(np.broadcast_to(hi, n))
            equality.extend([lo == hi] * n)

        def path(t):  # obstacle and box rows of stage t >= 1, softened by that stage's slacks
            px, py = X[t][0] + Rw[0, t], X[t][1] + Rw[1, t]
            sig = slack(t)
            if self.stage_margins:
                obs = [
                    (px - o.center[0]) ** 2 + (py - o.center[1]) ** 2 - (o.radius + m + Md[i, t - 1]) ** 2 + sig[i]
                    for i, o in enumerate(sc.obstacles)
                ]
                lo_x, hi_x = (xmin + m) + Mb[0, t - 1], (xmax - m) - Mb[0, t - 1]
                lo_y, hi_y = (ymin + m) + Mb[1, t - 1], (ymax - m) - Mb[1, t - 1]
            else:  # the graph of a fixed margin, exactly as without chance constraints
                obs = [
                    (px - o.center[0]) ** 2 + (py - o.center[1]) ** 2 - (o.radius + m) ** 2 + sig[i]
                    for i, o in enumerate(sc.obstacles)
                ]
                lo_x, hi_x, lo_y, hi_y = xmin + m, xmax - m, ymin + m, ymax - m
            sb = sig[n_obs]
            box = [px - lo_x + sb, hi_x - px + sb, py - lo_y + sb, hi_y - py + sb]
            agents = _agent_rows(t, (px, py), sig[n_obs + 1 :], (Ag, Am), (X, V, Rw, e0), (K, reach, mids), sc.dt)
            rows(ca.vertcat(*obs, *box, *agents), 0.0, np.inf)

        J = 0
        for t in range(T):  # graph construction, once per build: not a hot path
            e, u = X[t], V[t][:2]
            if K:  # the agents' slacks at their own penalty
                sig = slack(t + 1)
                soft = self.slack_penalty * ca.sum1(sig[: n_obs + 1]) + self.agent_penalty * ca.sum1(sig[n_obs + 1 :])
                J += sc.cost.gamma**t * cost.stage(e, u) + soft
            else:
                J += sc.cost.gamma**t * cost.stage(e, u) + self.slack_penalty * ca.sum1(slack(t + 1))
            rows(X[t + 1] - error_step(e, u, Rw[:, t], Rw[:, t + 1], sc.dt), 0.0, 0.0)
            if t == 0:
                rows(e - e0, 0.0, 0.0)
            else:
                path(t)
        path(T)
        if self.terminal and self.terminal_value is None:
            J += sc.cost.gamma**T * cost.terminal(X[T])
        self.x = ca.vertcat(*[z for t in range(T) for z in (X[t], V[t])], X[T], *([S_T] if self.ocp_layout else []))
        self._iT = self.x.shape[0] - (ns if self.ocp_layout else 0) - 3  # where e_T starts
        agent_params = (ca.vec(Ag), *((ca.vec(Am),) if mids else ())) if K else ()
        self.p = ca.vertcat(e0, ca.vec(Rw), *((ca.vec(Md), ca.vec(Mb)) if self.stage_margins else ()), *agent_params)
        self.f = J
        self.g = ca.vertcat(*g)
        self.expand = True
        if self.terminal_value is not None:
            self._with_terminal_value(sc.cost.gamma**T)
        self.lbg = np.concatenate(lbg).astype(float)
        self.ubg = np.concatenate(ubg).astype(float)
        self.equality = equality
        lim, inf = sc.limits, np.full((T + 1, 3), np.inf)
        self.lbx = self.pack(-inf, np.tile(lim.u_min, (T, 1)), np.zeros((T, ns)))
        self.ubx = self.pack(inf, np.tile(lim.u_max, (T, 1)), np.full((T, ns), np.inf))

    def _with_terminal_value(self, weight: float) -> None:
        """``f += weight V(stage, e_T)``, the stage one more parameter, ``V`` a callback (:mod:`.terminal`).

        With ``derivative_functions`` (IPOPT) the NLP stays SX, the value a call node, and the solver gets
        the objective's gradient and the Lagrangian's Hessian as SX functions: the tracking part's by
        CasADi, ``V``'s gradient and 3x3 Hessian (callbacks) added at ``e_T``'s place.  Otherwise (fatrop,
        whose interface takes no such functions) the tracking NLP stays one expanded SX function each for
        ``f`` and ``g``, called from an MX graph that adds the value, differentiated through the
        callback's own derivative callbacks (docs/design.md: the first path's Hessian is ~15x cheaper)."""
        x: Any = self.x  # SX here; the fatrop path makes them MX
        p: Any = self.p
        iT, n = self._iT, x.shape[0]
        if not self.derivative_functions:
            f_sx, g_sx = ca.Function("f_track", [x, p], [self.f]), ca.Function("g_track", [x, p], [self.g])
            xm, pm = ca.MX.sym("x", x.shape[0]), ca.MX.sym("p", p.shape[0] + 1)
            self._callbacks = (self.terminal_value.casadi_function(),)
            self.x, self.p = xm, pm
            self.f = f_sx(xm, pm[:-1]) + weight * self._callbacks[0](xm[iT : iT + 3], pm[-1])
            self.g = g_sx(xm, pm[:-1])
            self.expand = False  # a callback cannot be expanded into SX
            return
        value, gradient, hessian = self._callbacks = self.terminal_value.casadi_callbacks()
        stage = ca.SX.sym("stage")
        e_T = x[iT : iT + 3]
        f_track = self.f
        self.f = f_track + weight * value(e_T, stage)
        grad = ca.gradient(f_track, x)
        grad[iT : iT + 3] += weight * gradient(e_T, stage)
        lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", self.g.shape[0])
        H = ca.hessian(lam_f * f_track + ca.dot(lam_g, self.g), x)[0]
        block = ca.SX(n, n)
        block[iT : iT + 3, iT : iT + 3] = lam_f * weight * hessian(e_T, stage)
        p_stage = ca.vertcat(p, stage)
        self.p = p_stage
        self.solver_functions = {
            "grad_f": ca.Function("grad_f", [x, p_stage], [self.f, grad]),
            "hess_lag": ca.Function("hess_lag", [x, p_stage, lam_f, lam_g], [ca.triu(H + block)]),
            # the multipliers of x and p at the solution would differentiate through the callback
            "no_nlp_grad": True,
            "calc_lam_p": False,
        }

    def nlp(self) -> dict:
        return {"x": self.x, "p": self.p, "f": self.f, "g": self.g}

    def pack(self, E: np.ndarray, U: np.ndarray, S: np.ndarray | None = None) -> np.ndarray:
        """Flatten ``E (T+1, 3)``, ``U (T, 2)``, ``S (T, n_slack)`` (slacks of steps 1..T) into the vector."""
        T = self.T
        S = np.zeros((T, self.n_slack)) if S is None else np.asarray(S, dtype=float)
        if not self.ocp_layout:
            return np.concatenate([np.hstack([E[:T], U, S]).ravel(), E[T]])
        return np.concatenate([E[0], U[0], np.hstack([E[1:T], U[1:], S[: T - 1]]).ravel(), E[T], S[T - 1]])

    def unpack(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``E (T+1, 3)``, ``U (T, 2)``, ``S (T, n_slack)`` of a decision vector."""
        x = np.asarray(x, dtype=float).ravel()
        T, width = self.T, 5 + self.n_slack
        if not self.ocp_layout:
            stages = x[: T * width].reshape(T, width)
            return np.vstack([stages[:, :3], x[T * width :]]), stages[:, 3:5], stages[:, 5:]
        inner = x[5 : 5 + (T - 1) * width].reshape(T - 1, width)
        last = x[5 + (T - 1) * width :]
        E = np.vstack([x[:3], inner[:, :3], last[:3]])
        return E, np.vstack([x[3:5], inner[:, 3:5]]), np.vstack([inner[:, 5:], last[3:]])

    @staticmethod
    def params(
        e0: np.ndarray,
        window: np.ndarray,
        margins: StageMargins | None = None,
        stage: int | None = None,
        agents: np.ndarray | None = None,
    ) -> np.ndarray:
        """The parameter vector: ``margins`` (chance constraints) exactly when built with ``stage_margins``;
        ``agents`` (:func:`mpc.controllers.agents.parked`) exactly when built with ``agent_slots``; ``stage``, the
        terminal value's stage, exactly when built with ``terminal_value`` (it comes last)."""
        parts = [e0, np.ravel(window)]
        if margins is not None:
            # casadi's vec is column-major: Md (n_obs, T) and Mb (2, T) are margins.discs and .box, (T, .) row-major
            parts += [margins.discs.ravel(), margins.box.ravel()]
        if agents is not None:
            parts.append(agents)
        if stage is not None:
            parts.append(np.array([float(stage)]))
        return np.concatenate(parts)


def _outside(qx, qy, A, col: int, j: int, s):
    """``||q - c_j||^2 - R_j^2 + s``: a point ``q`` outside slot ``j`` of column ``col`` of the parameters ``A``."""
    return (qx - A[3 * j, col]) ** 2 + (qy - A[3 * j + 1, col]) ** 2 - A[3 * j + 2, col] ** 2 + s


def _agent_rows(t: int, p, sig, params, graph, shape, dt: float) -> list:
    """Stage ``t``'s agent rows (none beyond ``reach``), each on stage ``t``'s own variables (fatrop's layout).

    ``p``: the stage's position, ``sig``: its agent slacks (the stage rows' ``K``, then the midpoint rows' ``K``),
    ``params``: ``(Ag, Am)`` the slots' ``(c_x, c_y, R)`` at the stages and the steps' midpoints, ``graph``:
    ``(X, V, Rw, e0)``, ``shape``: ``(K, reach, midpoints)``.  Step ``t``'s midpoint is
    ``p_t + dt/2 v_t (cos th_t, sin th_t)`` (the dynamics' straight segment); step 0's, ``(p_0 + p_1) / 2`` with
    ``p_0`` measured, is on stage 1's variables and shares its stage rows' slacks.
    """
    (Ag, Am), (X, V, Rw, e0), (K, reach, mids) = params, graph, shape
    if t > reach:
        return []
    px, py = p
    out = [_outside(px, py, Ag, t - 1, j, sig[j]) for j in range(K)]
    if mids and t < reach:
        th, v = X[t][2] + Rw[2, t], V[t][0]
        mx, my = px + 0.5 * dt * v * ca.cos(th), py + 0.5 * dt * v * ca.sin(th)
        out += [_outside(mx, my, Am, t, j, sig[K + j]) for j in range(K)]
    if mids and t == 1:
        mx, my = 0.5 * (e0[0] + Rw[0, 0] + px), 0.5 * (e0[1] + Rw[1, 0] + py)
        out += [_outside(mx, my, Am, 0, j, sig[j]) for j in range(K)]
    return out
