"""Chance constraints for the CECs: stage-wise margins from the predicted error covariance.

The CECs plan for the noise-free error dynamics.  Along the step's nominal plan
(``A_t, B_t``: the linearised error dynamics of :func:`mpc.dynamics.unicycle_jacobians`)
the replanning closed loop is modelled by an ancillary feedback ``u = u^ + K_t de``, and the
predicted error ``de`` (the state is measured: ``Sigma_0 = 0``) has covariance

    Sigma_{t+1} = (A_t + B_t K_t) Sigma_t (A_t + B_t K_t)' + W,     W = diag(noise std^2)

* ``feedback = "lqr"``: ``K_t`` is the time-varying LQR gain of the tracking cost's quadratic
  model over the horizon (backward Riccati).  The weights are the Gauss-Newton Hessian of
  :class:`mpc.cost.TrackingCost` at zero error, as the QP forms it:
  stage ``2 gamma^t diag(Q, heading_reg)`` and ``2 gamma^t R``, terminal ``2 gamma^T diag(Q, q)``
  (the stage heading term ``q (1 - cos)^2`` is quartic, so its Hessian vanishes at zero error;
  ``heading_reg`` stands in, as the QP's proximal term does).
* ``feedback = "none"``: ``K_t = 0`` (open loop; the covariance grows without bound).

Stopped stages: at ``v^_t = 0`` the position does not depend on the heading to first order and
the lateral error is uncontrollable, so the covariance model takes ``A_t`` at
``max(v^_t, v_floor)``, as the QP's own model does.

A constraint ``n' p >= b`` that holds at the nominal with margin ``m`` is violated with probability
``Phi(-m / sqrt(n' Sigma^pos n))`` for a Gaussian error, so tightening it by
``kappa sqrt(n' Sigma_t^pos n)`` with ``kappa = Phi^{-1}(1 - risk)`` bounds each stage's
violation probability by ``risk`` (to first order).  Per stage ``t = 1..T``:

* disc ``i``: radius ``r_i + floor + kappa sqrt(n' Sigma_t^pos n)``, ``n`` the unit normal from
  the disc's centre to the nominal point (:func:`mpc.geometry.tangent_halfspaces`' normal);
* the workspace faces: ``floor + kappa sqrt(Sigma_t,xx)`` (x faces), ``floor + kappa sqrt(Sigma_t,yy)``.

``floor`` is ``margin_floor`` (``None``: the scenario's ``safety_margin``).  With zero noise the
margins are exactly ``floor``.

The Jacobians of the unicycle have a fixed structure, ``A = I + (a, b, 0) e_3'`` and
``B = [(c, s, 0), (0, 0, d)]``; the recursions use it, in plain floats (``T`` steps of 3x3
algebra, where numpy's per-call overhead would dominate).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.stats import norm

from ..dynamics import unicycle_jacobians
from ..errors import OptionError
from ..geometry import tangent_halfspaces
from ..options import option
from ..scenario import Scenario

FEEDBACKS = ("lqr", "none")
#: the chance-constraint options every CEC declares (fields of its Options, made by the functions below)
CHANCE_OPTIONS = ("risk", "feedback", "margin_floor")


def risk_option() -> Any:
    """The ``risk`` field of a CEC's options."""
    return option(
        None,
        "chance constraints: per-stage violation probability in (0, 0.5); None: off (the fixed safety_margin)",
        minimum=0.0,
        maximum=0.5,
        exclusive=True,
    )


def feedback_option() -> Any:
    """The ``feedback`` field of a CEC's options."""
    return option(
        "lqr",
        "chance constraints: ancillary feedback of the covariance model, 'lqr' or 'none' (None reads as 'none')",
        choices=FEEDBACKS,
    )


def margin_floor_option() -> Any:
    """The ``margin_floor`` field of a CEC's options."""
    return option(
        None, "chance constraints: margin at zero spread [m]; None: the scenario's safety_margin", minimum=0.0
    )


@dataclass(frozen=True)
class ChanceSettings:
    """The chance-constraint options of one controller (checked by its :class:`~mpc.options.Options`)."""

    risk: float | None = None  #: per-stage violation probability in (0, 0.5); None: off
    feedback: str | None = "lqr"  #: ancillary feedback of the covariance model, one of FEEDBACKS (None: "none")
    margin_floor: float | None = None  #: margin at zero spread [m]; None: the scenario's safety_margin
    heading_reg: float = 1e-3  #: LQR stage heading weight / 2 (the cost's Hessian there is 0 at zero error)
    v_floor: float = 0.05  #: the covariance model's A_t is taken at max(v, v_floor)

    def __post_init__(self):
        if self.feedback is None:  # the command line's --opt feedback=none reads as None
            object.__setattr__(self, "feedback", "none")
        if self.feedback not in FEEDBACKS:
            raise OptionError(f"feedback: must be one of {', '.join(FEEDBACKS)}, got {self.feedback!r}")
        if self.risk is not None and not 0.0 < self.risk < 0.5:  # NaN fails too
            raise OptionError(f"risk: must be in (0, 0.5) (a per-stage violation probability), got {self.risk!r}")

    @classmethod
    def of(cls, options: Any, **extra: Any) -> ChanceSettings:
        """The settings of a controller's options (any object with the CHANCE_OPTIONS attributes)."""
        return cls(**{k: getattr(options, k) for k in CHANCE_OPTIONS}, **extra)

    @property
    def on(self) -> bool:
        return self.risk is not None

    def floor(self, scenario: Scenario) -> float:
        return scenario.safety_margin if self.margin_floor is None else self.margin_floor

    def planning_scenario(self, scenario: Scenario) -> Scenario:
        """The scenario the controller plans with: its margin replaced by the floor when on."""
        if not self.on or self.floor(scenario) == scenario.safety_margin:
            return scenario
        return scenario.replace(safety_margin=self.floor(scenario))


@dataclass
class StageMargins:
    """Margins beyond the floor, fixed for one control step, stages ``t = 1..T``."""

    discs: np.ndarray  #: (T, n_obs): kappa sqrt(n' Sigma_t^pos n) per disc
    box: np.ndarray  #: (T, 2): kappa sqrt(Sigma_t,xx), kappa sqrt(Sigma_t,yy)
    floor: float  #: the margin at zero spread

    def first_last(self) -> tuple[float, float]:
        """The largest total margin (any disc or face) at stage 1 and at stage T."""
        first = max(self.discs[0].max(initial=0.0), self.box[0].max())
        last = max(self.discs[-1].max(initial=0.0), self.box[-1].max())
        return self.floor + float(first), self.floor + float(last)


class ChanceModel:
    """Covariance propagation and margins for one scenario and horizon (built once per controller)."""

    def __init__(self, scenario: Scenario, T: int, settings: ChanceSettings):
        if settings.risk is None:
            raise ValueError("ChanceModel needs a risk (settings.risk is None)")
        self.settings, self.T, self.dt = settings, T, scenario.dt
        self.kappa = float(norm.ppf(1.0 - settings.risk))
        self.floor = settings.floor(scenario)
        self.centers = scenario.obstacle_centers
        self.radii = scenario.obstacle_radii + self.floor
        self.W = tuple(float(s) ** 2 for s in scenario.noise.std)
        self.lqr = settings.feedback == "lqr"
        c = scenario.cost
        Q, R, g = np.array(c.Q, float), np.array(c.R, float), c.gamma
        h = settings.heading_reg
        # weights of stage t (t = 0..T-1) and the terminal one, as plain floats
        self._stage = [
            (
                2 * g**t * Q[0, 0],
                2 * g**t * Q[0, 1],
                2 * g**t * Q[1, 1],
                2 * g**t * h,
                2 * g**t * R[0, 0],
                2 * g**t * R[0, 1],
                2 * g**t * R[1, 1],
            )
            for t in range(T)
        ]
        gT = 2 * g**T  # the terminal heading term q (1 - cos) has Hessian q at zero error
        self._terminal = (gT * Q[0, 0], gT * Q[0, 1], 0.0, gT * Q[1, 1], 0.0, g**T * c.q)  # p00 p01 p02 p11 p12 p22

    # ------------------------------------------------------------------ recursions
    def jacobian_entries(
        self, X: np.ndarray, U: np.ndarray
    ) -> tuple[list[float], list[float], list[float], list[float], float]:
        """``(a, b, c, s, d)`` of ``A_t = I + (a, b, 0) e_3'``, ``B_t = [(c, s, 0), (0, 0, d)]`` at the
        nominal world states ``X`` ``(T, 3)`` and controls ``U`` ``(T, 2)`` (``v`` floored)."""
        Uf = U
        vf = self.settings.v_floor
        if vf and U[:, 0].min() < vf:
            Uf = U.copy()
            np.maximum(Uf[:, 0], vf, out=Uf[:, 0])
        A, B = unicycle_jacobians(X, Uf, self.dt)
        return A[:, 0, 2].tolist(), A[:, 1, 2].tolist(), B[:, 0, 0].tolist(), B[:, 1, 0].tolist(), self.dt

    def covariances(self, a: list[float], b: list[float], c: list[float], s: list[float], d: float) -> np.ndarray:
        """Position blocks ``(Sigma_xx, Sigma_xy, Sigma_yy)`` of ``Sigma_1..Sigma_T``, ``(T, 3)``.

        ``K_t``: the time-varying LQR gains (backward Riccati) with ``feedback = "lqr"``, else 0.
        """
        T = len(a)
        F: list[tuple[float, ...]] = [(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)] * T  # A_t + B_t K_t, row-major
        if self.lqr:
            p00, p01, p02, p11, p12, p22 = self._terminal
            dd = d * d
            for t in range(T - 1, 0, -1):  # K_0 is not needed: Sigma_1 = W whatever u_0 does
                at, bt, ct, st = a[t], b[t], c[t], s[t]
                q00, q01, q11, qh, r00, r01, r11 = self._stage[t]
                c0 = p02 + p00 * at + p01 * bt  # (P A)[:, 2], with A = I + (a, b, 0) e_3'
                c1 = p12 + p01 * at + p11 * bt
                c2 = p22 + p02 * at + p12 * bt
                n00, n01, n02 = ct * p00 + st * p01, ct * p01 + st * p11, ct * c0 + st * c1  # N = B' P A
                n10, n11, n12 = d * p02, d * p12, d * c2
                m00 = r00 + ct * n00 + st * n01  # M = R + B' P B
                m01 = r01 + ct * n10 + st * n11
                m11 = r11 + dd * p22
                det = m00 * m11 - m01 * m01
                i00, i01, i11 = m11 / det, -m01 / det, m00 / det
                k00, k01, k02 = -(i00 * n00 + i01 * n10), -(i00 * n01 + i01 * n11), -(i00 * n02 + i01 * n12)
                k10, k11, k12 = -(i01 * n00 + i11 * n10), -(i01 * n01 + i11 * n11), -(i01 * n02 + i11 * n12)
                F[t] = (
                    1.0 + ct * k00,
                    ct * k01,
                    at + ct * k02,
                    st * k00,
                    1.0 + st * k01,
                    bt + st * k02,
                    d * k10,
                    d * k11,
                    1.0 + d * k12,
                )
                # P <- Q + A' P A + N' K  (A' P A: row 2 of P A gains a (P A)[0] + b (P A)[1])
                p22 = qh + c2 + at * c0 + bt * c1 + n02 * k02 + n12 * k12
                p00, p01, p02, p11, p12 = (
                    q00 + p00 + n00 * k00 + n10 * k10,
                    q01 + p01 + n00 * k01 + n10 * k11,
                    c0 + n00 * k02 + n10 * k12,
                    q11 + p11 + n01 * k01 + n11 * k11,
                    c1 + n01 * k02 + n11 * k12,
                )
        else:
            for t in range(1, T):
                F[t] = (1.0, 0.0, a[t], 0.0, 1.0, b[t], 0.0, 0.0, 1.0)
        w0, w1, w2 = self.W
        s00, s01, s02, s11, s12, s22 = w0, 0.0, 0.0, w1, 0.0, w2  # Sigma_1 = W (Sigma_0 = 0)
        out = [w0, 0.0, w1]
        for t in range(1, T):
            f00, f01, f02, f10, f11, f12, f20, f21, f22 = F[t]
            g00 = f00 * s00 + f01 * s01 + f02 * s02  # G = F Sigma
            g01 = f00 * s01 + f01 * s11 + f02 * s12
            g02 = f00 * s02 + f01 * s12 + f02 * s22
            g10 = f10 * s00 + f11 * s01 + f12 * s02
            g11 = f10 * s01 + f11 * s11 + f12 * s12
            g12 = f10 * s02 + f11 * s12 + f12 * s22
            g20 = f20 * s00 + f21 * s01 + f22 * s02
            g21 = f20 * s01 + f21 * s11 + f22 * s12
            g22 = f20 * s02 + f21 * s12 + f22 * s22
            s00 = g00 * f00 + g01 * f01 + g02 * f02 + w0  # Sigma = G F' + W
            s01 = g00 * f10 + g01 * f11 + g02 * f12
            s02 = g00 * f20 + g01 * f21 + g02 * f22
            s11 = g10 * f10 + g11 * f11 + g12 * f12 + w1
            s12 = g10 * f20 + g11 * f21 + g12 * f22
            s22 = g20 * f20 + g21 * f21 + g22 * f22 + w2
            out += (s00, s01, s11)
        return np.array(out).reshape(T, 3)

    def propagate(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Position covariances ``(T, 3)`` along the nominal world states ``X_0..X_{T-1}`` and controls ``U``."""
        return self.covariances(*self.jacobian_entries(X, U))

    # ------------------------------------------------------------------ margins
    def margins(
        self,
        Sigma: np.ndarray,
        points: np.ndarray | None = None,
        directions: np.ndarray | None = None,
        normals: np.ndarray | None = None,
    ) -> StageMargins:
        """Margins of stages ``1..T`` from their position covariances ``Sigma`` ``(T, 3)``.

        The discs' normals: ``normals`` ``(T, n_obs, 2)``, or those of :func:`~mpc.geometry.tangent_halfspaces`
        at the nominal positions ``points`` ``(T, 2)`` (``directions`` ``(T, 2)``: the normal where a point
        sits at a centre).
        """
        k = self.kappa
        box = k * np.sqrt(np.maximum(Sigma[:, 0::2], 0.0))
        if len(self.centers):
            if normals is None:
                if points is None:
                    raise ValueError("margins: give the discs' normals or the nominal points")
                normals, _ = tangent_halfspaces(points, self.centers, self.radii, directions)
            n0, n1 = normals[..., 0], normals[..., 1]
            spread = n0 * n0 * Sigma[:, :1] + 2.0 * n0 * n1 * Sigma[:, 1:2] + n1 * n1 * Sigma[:, 2:]
            discs = k * np.sqrt(np.maximum(spread, 0.0))
        else:
            discs = np.zeros((len(Sigma), 0))
        return StageMargins(discs=discs, box=box, floor=self.floor)

    def at_nominal(self, E: np.ndarray, U: np.ndarray, window: np.ndarray) -> StageMargins:
        """Margins of a nominal plan: errors ``E`` ``(T+1, 3)``, controls ``U`` ``(T, 2)``, reference ``(T+1, 3)``
        (heading unwrapped); where a nominal point sits at a disc's centre, its normal is the reference heading."""
        X = E + window
        heading = window[1:, 2]
        return self.margins(self.propagate(X[:-1], U), X[1:, :2], np.column_stack([np.cos(heading), np.sin(heading)]))
