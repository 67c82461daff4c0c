"""The convex CEC: the tracking problem linearised around a nominal plan, as one sparse QP per step.

:mod:`.layout` holds the QP (its sparsity pattern, per-step fill and merit function, with
the maths), :mod:`.backends` the solvers (OSQP, qpsolvers, cvxpy) and :mod:`.controller`
the receding-horizon strategy (RTI, SQP, cold starts) in :class:`ConvexMPC`.
"""

from .controller import ConvexMPC
from .layout import LinearisedQP, ReferenceWindow
from .options import ConvexOptions

__all__ = ["ConvexMPC", "ConvexOptions", "LinearisedQP", "ReferenceWindow"]
