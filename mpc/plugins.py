"""Plugins: packages that add controllers and services to the toolkit without ``mpc`` knowing them.

``mpc`` is the core (the problem, the MPCs, the simulator, the experiments); it imports no plugin.
A plugin is a module named in the entry-point group :data:`GROUP` of an installed distribution;
importing it registers what it adds:

* controllers, with :func:`mpc.registry.register` (``mpc-track solvers`` lists them);
* **providers**, with :func:`register_provider`: a service an MPC asks for by name, such as the
  terminal value of ``terminal=gpi``, the plan of ``guide=gpi``, the risk model of ``shield=dp`` or the
  moving agents' forecast of ``predictor=cv`` (``mpc`` registers its own predictors, ``cv``, ``frozen`` and
  ``known``, in :mod:`mpc.agents.predict`).
  A provider is a factory ``(scenario, owner, **options) -> object`` of the kind's protocol (see
  :data:`KINDS`); :func:`provider` finds it.

This project's own dynamic-programming package ``dp`` is such a plugin (``dp.plugin``, named in
pyproject.toml), which is how the layers point one way: ``dp`` builds on ``mpc``, and ``mpc`` reaches
GPI only through the registries.  Another package can add its controller the same way::

    [project.entry-points."mpc_track.plugins"]
    mine = "my_package.mpc_track_plugin"      # a module that calls mpc.registry.register(...)

Plugins are imported once, on the first question to a registry; one that fails to import is
reported by :func:`plugin_errors` (and ``mpc-track solvers``), and what it would add is absent.
"""

from __future__ import annotations

import importlib
import importlib.metadata
from collections.abc import Callable
from typing import Any

from .errors import OptionError

#: the entry-point group a plugin is named in
GROUP = "mpc_track.plugins"
#: the kinds of provider, and what a factory of each returns
KINDS = {
    "terminal": "a mpc.controllers.terminal.TerminalValue (the MPCs' terminal cost)",
    "guide": "a mpc.controllers.guide.Guide (a plan for the MPCs to linearise around)",
    "shield": "a mpc.controllers.shield.RiskModel (the failure probability a shield filters controls by)",
    "predictor": "a mpc.agents.predict.Predictor (the moving agents' centres and covariances over a horizon)",
}

_loaded: dict[str, str | None] | None = None  # plugin module -> None, or why it failed to import
_providers: dict[tuple[str, str], Callable[..., Any]] = {}


def load_plugins() -> dict[str, str | None]:
    """Import every plugin named in :data:`GROUP` (once); ``{module: None or the import error}``."""
    global _loaded
    if _loaded is not None:
        return _loaded
    _loaded = {}
    modules = sorted({ep.value for ep in importlib.metadata.entry_points(group=GROUP)})
    for module in modules:
        try:
            importlib.import_module(module)
        except Exception as exc:  # noqa: BLE001 - a broken plugin must not break the toolkit
            _loaded[module] = f"{type(exc).__name__}: {exc}"
        else:
            _loaded[module] = None
    return _loaded


def plugin_errors() -> dict[str, str]:
    """The plugins that failed to import, with why."""
    return {m: e for m, e in load_plugins().items() if e is not None}


def register_provider(kind: str, name: str, factory: Callable[..., Any]) -> None:
    """Make ``factory`` the provider ``name`` of ``kind`` (one of :data:`KINDS`), e.g. ``("guide", "gpi")``."""
    if kind not in KINDS:
        raise ValueError(f"unknown provider kind {kind!r}; kinds: {', '.join(KINDS)}")
    _providers[kind, name] = factory


def provider_names(kind: str) -> list[str]:
    """The names registered for ``kind``."""
    load_plugins()
    return sorted(n for k, n in _providers if k == kind)


def provider(kind: str, name: str, owner: str = "") -> Callable[..., Any]:
    """The factory registered as ``name`` for ``kind``; an unknown name is an :class:`OptionError` naming
    ``owner``'s option and what is installed."""
    load_plugins()
    factory = _providers.get((kind, name))
    if factory is None:
        known = ", ".join(provider_names(kind)) or "none installed"
        hint = f" (plugins that failed to import: {'; '.join(f'{m}: {e}' for m, e in plugin_errors().items())})"
        raise OptionError(
            f"{owner + ': ' if owner else ''}{kind}={name}: no such {kind} provider; known: {known}"
            + (hint if plugin_errors() else "")
        )
    return factory


def check_provider(kind: str, name: str, option: str, none: str = "none") -> None:
    """Refuse an option naming a provider of ``kind`` that no plugin registered (``none``: the option's value
    without one): one :class:`OptionError` naming ``option`` and the known values."""
    if name != none and name not in provider_names(kind):
        known = ", ".join([none, *provider_names(kind)])
        raise OptionError(f"{option}: must be one of {known}, got {name!r}")
