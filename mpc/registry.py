"""The one registry of controllers: everything ``--solver`` accepts comes from here.

An entry names its class by import path, so listing solvers imports nothing
heavy, and it is *available* only if the modules it needs import.  A family
(``qpsolvers:NAME``) expands into one entry per installed backend.  The core's own
controllers are registered here; a plugin (:mod:`mpc.plugins`, e.g. ``dp`` for ``gpi``)
registers its own with :func:`register` when it is loaded, before any lookup.
"""

from __future__ import annotations

import difflib
import importlib
import importlib.util
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from .controllers.shield import shield_controller
from .errors import UnknownSolverError
from .plugins import load_plugins
from .scenario import Scenario


@dataclass(frozen=True)
class SolverEntry:
    name: str
    target: str  # "module:Class", imported on first use
    description: str
    requires: tuple[str, ...] = ()  # modules that must import for the entry to be available
    defaults: tuple[tuple[str, Any], ...] = ()  # options this entry fixes (e.g. a backend name)

    def missing(self) -> list[str]:
        return [m for m in self.requires if importlib.util.find_spec(m) is None]

    @property
    def available(self) -> bool:
        return not self.missing()

    def load(self) -> type:
        module, attr = self.target.split(":")
        return getattr(importlib.import_module(module), attr)

    def controller_class(self) -> type:
        """The class behind the entry; a clear error when it cannot be built here."""
        if not self.available:
            raise UnknownSolverError(
                f"solver '{self.name}' needs {', '.join(self.missing())}; "
                f"install it with pip install {' '.join(self.missing())}"
            )
        try:
            return self.load()
        except (ImportError, AttributeError) as exc:
            raise UnknownSolverError(f"solver '{self.name}' is registered but cannot be loaded ({exc})") from None

    def build(self, scenario: Scenario, **options: Any):
        """The entry's controller for ``scenario``; wrapped in its safety shield where its options ask for one
        (``shield != "none"``, :mod:`mpc.controllers.shield`)."""
        controller = self.controller_class()(scenario, **{**dict(self.defaults), **options})
        controller.name = self.name  # runs are labelled by the registered name
        return shield_controller(controller)


_ENTRIES: dict[str, SolverEntry] = {}
_FAMILIES: dict[str, Callable[[], list[SolverEntry]]] = {}


def register(entry: SolverEntry) -> SolverEntry:
    """Add ``entry`` to the registry (replacing one of the same name) and return it."""
    _ENTRIES[entry.name] = entry
    return entry


def register_family(prefix: str, expand: Callable[[], list[SolverEntry]]) -> None:
    """``expand()`` lists the family's entries (named ``prefix:NAME``) when asked."""
    _FAMILIES[prefix] = expand


def entries() -> list[SolverEntry]:
    """All registered solvers (the plugins' included), families expanded."""
    load_plugins()
    out = list(_ENTRIES.values())
    for expand in _FAMILIES.values():
        out.extend(expand())
    return out


def get(name: str) -> SolverEntry:
    """The entry registered as ``name`` (a clear error, with the closest name, where none is)."""
    load_plugins()
    if name in _ENTRIES:
        return _ENTRIES[name]
    prefix = name.split(":", 1)[0]
    if prefix in _FAMILIES:
        for e in _FAMILIES[prefix]():
            if e.name == name:
                return e
    names = [e.name for e in entries()]
    if prefix == "qpsolvers" and ":" in name:
        backend = name.split(":", 1)[1]
        installed = ", ".join(n.split(":", 1)[1] for n in names if n.startswith("qpsolvers:")) or "none"
        raise UnknownSolverError(
            f"qpsolvers backend '{backend}' is not installed (installed: {installed}); "
            f"install it with pip install {backend} "
            "(or, in the mpc-track checkout, pip install '.[backends]')"
        )
    hint = difflib.get_close_matches(name, names, n=1)
    raise UnknownSolverError(
        f"unknown solver '{name}'"
        + (f" (did you mean '{hint[0]}'?)" if hint else "")
        + f"; registered: {', '.join(names)}"
    )


def make_controller(name: str, scenario: Scenario, **options: Any):
    """Build the controller registered as ``name`` for ``scenario``.

    Parameters
    ----------
    name
        A registered solver (``mpc-track solvers`` lists them): ``osqp``, ``osqp-sqp``, ``ipopt``,
        ``fatrop``, ``cvxpy``, ``qpsolvers:NAME``, ``baseline``, ``gpi`` (from the ``dp`` plugin), or
        one a plugin registered.  A variant's text (``osqp[candidates=true]``) is parsed by
        :func:`mpc.experiments.solver_spec`, not here.
    scenario
        The problem the controller is built for.
    **options
        The controller's options as keywords (its ``Options`` class: ``mpc-track solvers --options
        NAME``); text values are converted, as from the command line.

    Returns
    -------
    Controller
        The controller, named ``name`` (its runs are labelled so).

    Raises
    ------
    UnknownSolverError
        No such solver, or one whose dependencies are not installed (the message says what to install).
    OptionError
        An unknown option, a value out of its bounds, or an option set where it has no effect.
    """
    return get(name).build(scenario, **options)


# ----------------------------------------------------------------------------- the entries
register(
    SolverEntry(
        "baseline",
        "mpc.controllers.baseline:ProportionalController",
        "the course's proportional controller (no obstacle handling)",
    )
)
register(
    SolverEntry(
        "ipopt",
        "mpc.controllers.nlp:NonlinearMPC",
        "exact CEC: nonlinear MPC solved by IPOPT through CasADi",
        requires=("casadi",),
    )
)
register(
    SolverEntry(
        "fatrop",
        "mpc.controllers.nlp:NonlinearMPC",
        "exact CEC: the same NLP solved by fatrop (structure-exploiting interior point)",
        requires=("casadi",),
        defaults=(("plugin", "fatrop"),),
    )
)
register(
    SolverEntry(
        "osqp",
        "mpc.controllers.qp:ConvexMPC",
        "convex CEC: linearised QP, one OSQP solve per step (real-time iteration)",
        requires=("osqp", "scipy"),
    )
)
register(
    SolverEntry(
        "osqp-sqp",
        "mpc.controllers.qp:ConvexMPC",
        "convex CEC iterated to convergence (SQP with step damping), OSQP",
        requires=("osqp", "scipy"),
        defaults=(("sqp_iters", 10),),
    )
)
register(
    SolverEntry(
        "cvxpy",
        "mpc.controllers.qp:ConvexMPC",
        "convex CEC (RTI), the same QP written in cvxpy (Parameters, compiled once): "
        "the place to prototype a convex constraint",
        requires=("cvxpy", "scipy"),
        defaults=(("backend", "cvxpy"),),
    )
)


def _qpsolvers_entries() -> list[SolverEntry]:
    """One ``qpsolvers:NAME`` entry per backend that qpsolvers finds installed."""
    if importlib.util.find_spec("qpsolvers") is None:
        return []
    import qpsolvers

    return [
        SolverEntry(
            f"qpsolvers:{b}",
            "mpc.controllers.qp:ConvexMPC",
            f"convex CEC (RTI), the same sparse QP solved by {b} through qpsolvers",
            requires=("qpsolvers",),
            defaults=(("backend", b),),
        )
        for b in sorted(qpsolvers.available_solvers)
    ]


register_family("qpsolvers", _qpsolvers_entries)
