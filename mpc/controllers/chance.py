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
violation probability by ``risk`` (to first order).  Per stage ``t = 1..T``, with the spread
``sigma = sqrt(n' Sigma_t^pos n)`` (``n``: the unit normal from disc ``i``'s centre to the nominal
point, :func:`mpc.geometry.tangent_halfspaces`' normal) or ``sqrt(Sigma_t,xx)``, ``sqrt(Sigma_t,yy)``
for the workspace's x and y faces, the margin is

* ``margin_rule = "max"`` (default): ``max(floor, kappa sigma)``: the fixed margin where the
  spread asks for less, the spread's where it asks for more;
* ``margin_rule = "sum"``: ``floor + kappa sigma``;

disc ``i`` keeps its form with radius ``r_i + margin``, a face moves in by ``margin``.
``floor`` is ``margin_floor`` (``None``: the scenario's ``safety_margin``).  With zero noise the
margins are exactly ``floor`` under either rule, i.e. today's fixed margin by default.

The Jacobians of the unicycle have a fixed structure, ``A = I + (a, b, 0) e_3'`` and
``B = [(c, s, 0), (0, 0, d)]``; the recursions use it, written once as scalar algebra (``T`` steps
of 3x3 algebra, where numpy's per-call overhead would dominate).  That one formula runs two ways:
traced once per model into a CasADi SX function of ``(A_t, B_t, n)`` that returns the margins,
evaluated through its buffer interface (no per-call conversions), or, where casadi is not
importable, in plain Python floats and numpy (:meth:`ChanceModel.covariances`, :meth:`ChanceModel.margins`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from scipy.stats import norm

from ..dynamics import unicycle_jacobians
from ..geometry import tangent_halfspaces
from ..options import Options, option
from ..scenario import Scenario

FEEDBACKS = ("lqr", "none")
#: how the floor and the spread's margin combine: ``max(floor, kappa sigma)`` or ``floor + kappa sigma``
MARGIN_RULES = ("max", "sum")
#: the default per-stage violation probability (chosen on tuning seeds: docs/design.md, "Chance constraints")
DEFAULT_RISK = 0.005


@dataclass(frozen=True)
class ChanceOptions(Options):
    """The chance constraints' options, a group of every CEC's options (the module docstring's maths)."""

    GROUP: ClassVar[str] = "chance constraints"

    risk: float | None = option(
        DEFAULT_RISK,
        "per-stage violation probability in (0, 0.5); None: off (the fixed safety_margin)",
        minimum=0.0,
        maximum=0.5,
        exclusive=True,
    )
    feedback: str | None = option(
        "lqr",
        "ancillary feedback of the covariance model, 'lqr' or 'none' (None reads as 'none')",
        choices=FEEDBACKS,
    )
    margin_floor: float | None = option(
        None, "margin at zero spread [m]; None: the scenario's safety_margin", minimum=0.0
    )
    margin_rule: str = option(
        "max",
        "a stage's margin is max(floor, kappa sigma) ('max') or floor + kappa sigma ('sum')",
        choices=MARGIN_RULES,
    )

    @property
    def chance_on(self) -> bool:
        return self.risk is not None

    def validate(self) -> None:
        super().validate()
        self.inert(
            ("feedback", "margin_floor", "margin_rule"),
            self.chance_on,
            "with the chance constraints off (risk=none)",
            "set a risk",
        )

    def floor(self, scenario: Scenario) -> float:
        """The margin at zero spread: ``margin_floor``, else the scenario's ``safety_margin``."""
        return scenario.safety_margin if self.margin_floor is None else self.margin_floor

    def planning_scenario(self, scenario: Scenario) -> Scenario:
        """The scenario the controller plans with: its margin replaced by the floor when on."""
        if not self.chance_on or self.floor(scenario) == scenario.safety_margin:
            return scenario
        return scenario.replace(safety_margin=self.floor(scenario))


@dataclass
class StageMargins:
    """Margins beyond the floor, fixed for one control step, stages ``t = 1..T``."""

    #: (T, n_obs): per disc, kappa sigma ('sum' rule) or max(kappa sigma - floor, 0) ('max'), sigma = sqrt(n' Sigma n)
    discs: np.ndarray
    box: np.ndarray  #: (T, 2): the same for the x and y faces, sigma = sqrt(Sigma_t,xx), sqrt(Sigma_t,yy)
    floor: float  #: the margin at zero spread
    extremes: np.ndarray | None = None  #: (2,) :meth:`first_last`, where computed with the margins

    def first_last(self) -> tuple[float, float]:
        """The largest total margin (any disc or face) at stage 1 and at stage T."""
        if self.extremes is not None:
            return float(self.extremes[0]), float(self.extremes[1])
        first = max(self.discs[0].max(initial=0.0), self.box[0].max())
        last = max(self.discs[-1].max(initial=0.0), self.box[-1].max())
        return self.floor + float(first), self.floor + float(last)


class ChanceModel:
    """Covariance propagation and margins for one scenario and horizon (built once per controller)."""

    def __init__(
        self,
        scenario: Scenario,
        T: int,
        settings: ChanceOptions,
        compiled: bool | None = None,
        *,
        heading_reg: float = 1e-3,
        v_floor: float = 0.05,
    ):
        """``settings``: the controller's chance options (``risk`` set); ``compiled``: evaluate the step's
        margins with the CasADi function (``None``: where casadi imports); ``heading_reg``: the LQR stage heading
        weight over 2 (the cost's Hessian is 0 there at zero error); ``v_floor``: the model's ``A_t`` is taken at
        ``max(v, v_floor)`` (the QP's own values of both)."""
        if settings.risk is None:
            raise ValueError("ChanceModel needs a risk (settings.risk is None)")
        self.settings, self.T, self.dt = settings, T, scenario.dt
        self.heading_reg, self.v_floor = float(heading_reg), float(v_floor)
        self.kappa = float(norm.ppf(1.0 - settings.risk))
        self.floor = settings.floor(scenario)
        # the margin beyond the floor is max(kappa sigma - overlap, 0): overlap = floor gives max(floor, kappa sigma)
        self.overlap = self.floor if settings.margin_rule == "max" else 0.0
        self.centers = scenario.obstacle_centers
        self.radii = scenario.obstacle_radii + self.floor
        self.W = tuple(float(s) ** 2 for s in scenario.noise.std)
        self.lqr = settings.feedback == "lqr"  # None reads as "none"
        c = scenario.cost
        Q, R, g = np.array(c.Q, float), np.array(c.R, float), c.gamma
        h = self.heading_reg
        # weights of stage t (t = 0..T-1) and the terminal one, as plain floats (not numpy scalars: slower
        # in the Python recursion, and they must not take over CasADi's operators when it is traced)
        self._stage = [
            tuple(float(2 * g**t * w) for w in (Q[0, 0], Q[0, 1], Q[1, 1], h, R[0, 0], R[0, 1], R[1, 1]))
            for t in range(T)
        ]
        gT = 2 * g**T  # the terminal heading term q (1 - cos) has Hessian q at zero error
        self._terminal = tuple(
            float(w) for w in (gT * Q[0, 0], gT * Q[0, 1], 0.0, gT * Q[1, 1], 0.0, g**T * c.q)
        )  # p00 p01 p02 p11 p12 p22
        self._kernel: _CompiledMargins | None = None
        if compiled or compiled is None:
            try:
                self._kernel = _CompiledMargins(self)
            except ImportError:
                if compiled:
                    raise

    @property
    def compiled(self) -> bool:
        """Whether the per-step margins come from the CasADi function (else Python floats and numpy)."""
        return self._kernel is not None

    # ------------------------------------------------------------------ recursions
    def jacobians(self, X: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The model's ``A_t`` ``(T, 3, 3)``, ``B_t`` ``(T, 3, 2)`` at the nominal world states ``X`` ``(T, 3)``
        and controls ``U`` ``(T, 2)``: :func:`~mpc.dynamics.unicycle_jacobians` with ``v`` floored."""
        vf = self.v_floor
        if vf and U[:, 0].min() < vf:
            U = U.copy()
            np.maximum(U[:, 0], vf, out=U[:, 0])
        return unicycle_jacobians(X, U, self.dt)

    def jacobian_entries(
        self, X: np.ndarray, U: np.ndarray
    ) -> tuple[list[float], list[float], list[float], list[float], float]:
        """``(a, b, c, s, d)`` of ``A_t = I + (a, b, 0) e_3'``, ``B_t = [(c, s, 0), (0, 0, d)]`` at the
        nominal world states ``X`` ``(T, 3)`` and controls ``U`` ``(T, 2)`` (``v`` floored)."""
        return _entries(*self.jacobians(X, U), self.dt)

    def covariances(self, a: list[float], b: list[float], c: list[float], s: list[float], d: float) -> np.ndarray:
        """Position blocks ``(Sigma_xx, Sigma_xy, Sigma_yy)`` of ``Sigma_1..Sigma_T``, ``(T, 3)``.

        ``K_t``: the time-varying LQR gains (backward Riccati) with ``feedback = "lqr"``, else 0.
        """
        return np.array(self._recursion(a, b, c, s, d)).reshape(len(a), 3)

    def _recursion(self, a: Sequence[Any], b: Sequence[Any], c: Sequence[Any], s: Sequence[Any], d: float) -> list:
        """:meth:`covariances` as a flat list ``Sigma_1,xx, Sigma_1,xy, Sigma_1,yy, Sigma_2,xx, ...`` of Python
        floats, or of CasADi SX scalars when the entries are (the same arithmetic, traced once per model)."""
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
        return out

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
        box = _margin(k, Sigma[:, 0::2], self.overlap, np.sqrt, np.maximum)
        if len(self.centers):
            normals = self._normals(normals, points, directions)
            spread = _spread(normals[..., 0], normals[..., 1], Sigma[:, :1], Sigma[:, 1:2], Sigma[:, 2:])
            discs = _margin(k, spread, self.overlap, np.sqrt, np.maximum)
        else:
            discs = np.zeros((len(Sigma), 0))
        return StageMargins(discs=discs, box=box, floor=self.floor)

    def stage_margins(
        self,
        A: np.ndarray,
        B: np.ndarray,
        normals: np.ndarray | None = None,
        points: np.ndarray | None = None,
        directions: np.ndarray | None = None,
    ) -> StageMargins:
        """One control step's margins from the model's ``A_t`` ``(T, 3, 3)`` and ``B_t`` ``(T, 3, 2)`` (``v``
        floored, as :meth:`jacobians` gives them) and the discs' normals (``normals``, ``points``,
        ``directions`` as in :meth:`margins`): :meth:`covariances` then :meth:`margins`, in one call of the
        compiled function where there is one."""
        if normals is None and len(self.centers):
            normals = self._normals(normals, points, directions)
        if self._kernel is not None:
            return self._kernel(A, B, normals)
        return self.margins(self.covariances(*_entries(A, B, self.dt)), normals=normals)

    def _normals(
        self, normals: np.ndarray | None, points: np.ndarray | None, directions: np.ndarray | None
    ) -> np.ndarray:
        if normals is not None:
            return normals
        if points is None:
            raise ValueError("margins: give the discs' normals or the nominal points")
        return tangent_halfspaces(points, self.centers, self.radii, directions)[0]

    def at_nominal(self, E: np.ndarray, U: np.ndarray, window: np.ndarray) -> StageMargins:
        """Margins of a nominal plan: errors ``E`` ``(T+1, 3)``, controls ``U`` ``(T, 2)``, reference ``(T+1, 3)``
        (heading unwrapped); where a nominal point sits at a disc's centre, its normal is the reference heading."""
        X = E + window
        heading = window[1:, 2]
        directions = np.column_stack([np.cos(heading), np.sin(heading)])
        return self.stage_margins(*self.jacobians(X[:-1], U), None, X[1:, :2], directions)


def _entries(
    A: np.ndarray, B: np.ndarray, d: float
) -> tuple[list[float], list[float], list[float], list[float], float]:
    """``(a, b, c, s, d)`` of the Jacobians ``A`` ``(T, 3, 3)``, ``B`` ``(T, 3, 2)`` (see the module docstring)."""
    return A[:, 0, 2].tolist(), A[:, 1, 2].tolist(), B[:, 0, 0].tolist(), B[:, 1, 0].tolist(), d


def _spread(n0: Any, n1: Any, sxx: Any, sxy: Any, syy: Any) -> Any:
    """``n' Sigma^pos n`` (numpy arrays, broadcast, or CasADi scalars)."""
    return n0 * n0 * sxx + 2.0 * n0 * n1 * sxy + n1 * n1 * syy


def _margin(kappa: float, variance: Any, overlap: float, sqrt: Callable, fmax: Callable) -> Any:
    """The margin beyond the floor, ``kappa sqrt(variance)`` less ``overlap`` (the floor, with the ``max``
    rule) and never negative; a rounding-negative variance read as 0."""
    margin = kappa * sqrt(fmax(variance, 0.0))
    return fmax(margin - overlap, 0.0) if overlap else margin


class _CompiledMargins:
    """A :class:`ChanceModel`'s :meth:`~ChanceModel.stage_margins` as one CasADi SX function, traced once.

    Inputs, row-major float64 buffers: ``A_t`` ``(T, 3, 3)``, ``B_t`` ``(T, 3, 2)`` and the normals
    ``(T, n_obs, 2)``; one output, ``discs (T, n_obs)``, ``box (T, 2)`` and ``first_last`` ``(2,)``
    end to end.  Evaluated through the function's buffer interface (``set_arg``/``set_res`` on numpy
    memory, then ``eval``), which skips the conversions a plain call costs (~30 us here).
    """

    def __init__(self, model: ChanceModel):
        import casadi as ca  # only here: the Python path must not need it

        T, n = model.T, len(model.centers)
        A, B, N = ca.SX.sym("A", 9 * T), ca.SX.sym("B", 6 * T), ca.SX.sym("N", 2 * n * T)
        S = model._recursion(
            [A[9 * t + 2] for t in range(T)],
            [A[9 * t + 5] for t in range(T)],
            [B[6 * t] for t in range(T)],
            [B[6 * t + 2] for t in range(T)],
            model.dt,
        )
        k, o = model.kappa, model.overlap
        discs = [
            _margin(k, _spread(N[2 * (n * t + i)], N[2 * (n * t + i) + 1], *S[3 * t : 3 * t + 3]), o, ca.sqrt, ca.fmax)
            for t in range(T)
            for i in range(n)
        ]
        box = [_margin(k, S[3 * t + j], o, ca.sqrt, ca.fmax) for t in range(T) for j in (0, 2)]

        def total(t: int) -> Any:  # StageMargins.first_last's value at stage t + 1
            largest: Any = 0.0
            for m in [*discs[n * t : n * (t + 1)], *box[2 * t : 2 * t + 2]]:
                largest = ca.fmax(largest, m)
            return model.floor + largest

        self.function = ca.Function("chance_margins", [A, B, N], [ca.vertcat(*discs, *box, total(0), total(T - 1))])
        self._buffer, self._eval = self.function.buffer()
        self._T, self._n, self._floor = T, n, model.floor
        self._no_normals = np.zeros(0)

    def __call__(self, A: np.ndarray, B: np.ndarray, normals: np.ndarray | None) -> StageMargins:
        # the buffers are read as raw row-major float64 memory, and must stay alive until eval: local names
        A = np.ascontiguousarray(A, dtype=float)
        B = np.ascontiguousarray(B, dtype=float)
        N = self._no_normals if normals is None else np.ascontiguousarray(normals, dtype=float)
        T, n = self._T, self._n
        if A.shape != (T, 3, 3) or B.shape != (T, 3, 2) or N.size != 2 * n * T:
            raise ValueError(f"stage_margins: A {A.shape}, B {B.shape}, normals {N.shape} for T = {T}, {n} discs")
        out = np.empty((n + 2) * T + 2)
        buf = self._buffer
        # the binding takes the buffer alone (its stubs ask for a size too) and checks that it is large enough
        buf.set_arg(0, A.data)  # type: ignore[call-arg]
        buf.set_arg(1, B.data)  # type: ignore[call-arg]
        buf.set_arg(2, N.data)  # type: ignore[call-arg]
        buf.set_res(0, out.data)  # type: ignore[call-arg]
        self._eval()
        return StageMargins(
            discs=out[: n * T].reshape(T, n),
            box=out[n * T : (n + 2) * T].reshape(T, 2),
            floor=self._floor,
            extremes=out[-2:],
        )


#: the step extras a chance-constrained controller records: the largest margin at stages 1 and T
MARGIN_EXTRAS = ("margin_1", "margin_T")


def margin_summary(extras: dict[str, list]) -> dict[str, Any]:
    """``{"margins": {"stage_1": {mean, max}, "stage_T": {mean, max}}}`` over the steps that reported both
    margins (``MARGIN_EXTRAS``), or ``{}`` where none did (the chance constraints off)."""
    cols = [extras.get(key, ()) for key in MARGIN_EXTRAS]
    rows = [(float(a), float(b)) for a, b in zip(*cols, strict=True) if a != "" and b != ""]
    if not rows:
        return {}
    m = np.array(rows)
    return {
        "margins": {
            name: {"mean": float(col.mean()), "max": float(col.max())}
            for name, col in (("stage_1", m[:, 0]), ("stage_T", m[:, 1]))
        }
    }
