"""The scenario suite: procedural families no controller was tuned on, run as a leaderboard.

:mod:`.families` generates the scenarios, :mod:`.checks` holds their validity
rules, :mod:`.runner` runs solvers over (family, instance, seed), :mod:`.report`
aggregates and writes ``suite.json`` / ``suite.md`` / ``suite.csv`` / ``suite.png``,
and :mod:`mpc.cli.suite` is ``mpc-track suite`` (and ``scenario --family``).
"""

from .checks import violations
from .families import FAMILIES, Family, SuiteError, UnknownFamilyError, family, generate, select

__all__ = ["FAMILIES", "Family", "SuiteError", "UnknownFamilyError", "family", "generate", "select", "violations"]
