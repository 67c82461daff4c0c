"""Exact CEC: the finite-horizon tracking problem as one CasADi NLP, solved by IPOPT (or fatrop).

Decision variables, stage-wise: errors ``E = (e_0..e_T)``, controls
``U = (u_0..u_{T-1})`` and obstacle slacks ``S >= 0``.  Parameters: the
measured error ``e_0`` and the reference window ``r_0..r_T`` (heading
unwrapped), so the NLP is built once per scenario and horizon and each step
only changes parameter values and the warm start.  With chance constraints
(``stage_margins``, :mod:`mpc.controllers.chance`) the stages' margins beyond
``margin`` are parameters too (``Md (n_obs, T)`` per disc, ``Mb (2, T)`` per
axis of the box), computed once per step at the nominal.

    min   sum_t gamma^t l(e_t, u_t) + gamma^T l_T(e_T) + rho * sum S
    s.t.  e_0 = e(x_k),   e_{t+1} = f(e_t + r_t, u_t) - r_{t+1}
          u_min <= u_t <= u_max
          ||p~_t + r_t - c_i||^2 - (radius_i + margin)^2 + s_{t,i} >= 0       t = 1..T
          workspace shrunk by the margin, softened by one slack per step     t = 1..T

The slacks make an exact (L1) penalty: for ``rho`` above the constraints'
multipliers the solution is the hard-constrained one whenever that exists,
and the NLP stays feasible when noise pushes the robot inside the margin.

With ``terminal="gpi"``, ``l_T(e_T)`` is replaced by the scenario's GPI value
``V(stage(k), e_T)`` (:mod:`mpc.controllers.terminal`: stage ``(k+T) mod P``, or ``min(k+T, N)``
on a finite horizon), a CasADi callback in an MX wrapper of the expanded SX problem; the stage
is one more (last) parameter.  A step whose solve with the value fails (seen from far starts, cold:
IPOPT's iteration limit) is solved again with ``l_T`` (the same variables and constraints; that NLP
built on first use) and marked ``solved with l_T``; its solution warm-starts the next step's solve
with the value.

Deadlines.  A deadline ``D`` gets a second solver built for it (in ``warm_up``, else on first
use).  IPOPT's has an iteration callback (:class:`DeadlineWatch`) that stops it before an
iteration not expected to end, with the step's wrap-up, by ``D`` plus the stated overhead (its
``max_wall_time``, fixed when CasADi builds the solver, stops only after an iteration has crossed
it, so it is the backstop at ``D``); fatrop's has the iterations that fit in
``D - NLP_STEP_RESERVE_MS`` at its measured rate.  A solve that does not fit in what
is left of the step is not started (fatrop: its whole cap; IPOPT: ``WATCHED_MIN_ITERATIONS``
iterations).  IPOPT's candidate plans are solved in what is left after the incumbent's solve,
each stopped by the watch; a cut one's iterate is judged by its rollout like any candidate's
(and dropped if that rollout enters a disc: a plan cut short is often one through it) and kept
as its class's warm start (the rest carries over); fatrop's are not solved under a deadline
(each would need its own cap).  A solve that hits its cap is marked ``cut_by = deadline``;
its iterate is the step's plan if it meets every constraint (the dynamics
from ``e_0``: the path rows are soft) to ``FEASIBLE_TOL``, the best plan so far; otherwise
the step applies the previous plan's next control and the cut iterate is the next step's
warm start (the work carries over).

Candidate plans (:mod:`mpc.controllers.candidates`): each class besides the incumbent is one more
solve, from its own kept plan or a fresh nominal (no multipliers: the long solves).  With
``candidate_iters`` those solves go through a third solver capped at that many iterations; a
candidate stopped there is still a candidate (the choice judges every class by its controls rolled
out through the dynamics, not by the solver's status) and its iterate is the class's warm start
for the next step, so the work carries over.  A chosen cut candidate is marked in the status.

Layout.  The vector is ordered stage-wise, ``[x_0, v_0, x_1, v_1, ..., x_T]``
with stage state ``x_t = e_t``, and the constraints follow the same order: each
stage's dynamics ("gap closing") rows, then its path rows.  Without the OCP
layout the stage control is ``v_t = (u_t, s_t)`` with ``s_t`` the slacks of step
``t + 1``, so the path rows of step ``t`` use ``s_{t-1}``.  With ``ocp_layout=True``
(what fatrop needs to detect the structure and solve it by a Riccati recursion)
every stage's constraints depend on that stage's variables only: the slacks are
controls of the stage they soften, ``v_0 = u_0``, ``v_t = (u_t, s_t)`` for
``0 < t < T``, and the last stage has ``s_T`` after ``x_T`` (a control of its own,
fatrop allows other dimensions at the last stage), i.e. ``[..., x_T, s_T]``.

The package mirrors :mod:`mpc.controllers.qp`: :mod:`.problem` (the NLP, :class:`TrackingNLP`),
:mod:`.solver` (the solvers' settings, statuses and deadline watch), :mod:`.options` (:class:`NLPOptions`)
and :mod:`.controller` (:class:`NonlinearMPC`).
"""

from .controller import NonlinearMPC
from .options import NLPOptions
from .problem import TrackingNLP
from .solver import (
    DEADLINE_STATUSES,
    FEASIBLE_TOL,
    TRUSTED_STATUSES,
    DeadlineWatch,
    NLPSolve,
    solver_outcome,
    solver_status,
)

__all__ = [
    "DEADLINE_STATUSES",
    "FEASIBLE_TOL",
    "TRUSTED_STATUSES",
    "DeadlineWatch",
    "NLPOptions",
    "NLPSolve",
    "NonlinearMPC",
    "TrackingNLP",
    "solver_outcome",
    "solver_status",
]
