"""One command that regenerates every published result: the parts, the page, the README snippets.

- :mod:`~mpc.results.core`: :class:`Part`, :class:`PartOutput`, :class:`Context`, the registry
  (:func:`register_part`, :func:`parts`) and the markdown helpers;
- :mod:`~mpc.results.core_parts`: the core parts, one per README table (registered when :func:`parts` is
  first asked);
- :mod:`~mpc.results.page`: :func:`run_results` (``out/index.md``, ``out/results.json``) and
  :func:`replace_snippets` (``<!-- results:NAME -->`` markers);
- :mod:`~mpc.results.stamp`: the commit, machine, versions and settings a page is stamped with;
- :mod:`~mpc.results.horizon`, :mod:`~mpc.results.plain_rti`, :mod:`~mpc.results.plain_fatrop`:
  the step-time study and its two hand-written references.

Parts that need :mod:`dp` itself (the GPI solve benchmark) are in :mod:`dp.results`, which the
``dp`` plugin registers (:mod:`mpc.plugins`); nothing here imports :mod:`dp`.
"""

from .core import (
    Context,
    Part,
    PartOutput,
    ResultsError,
    Snippet,
    add_loader,
    parts,
    register_part,
    register_snippet,
    select_parts,
    snippets,
)
from .page import ResultsRun, check_readme, replace_snippets, run_results


def _load_core_parts() -> None:
    from . import core_parts  # noqa: F401 - registers the core parts and snippets


add_loader(_load_core_parts)

__all__ = [
    "Context",
    "Part",
    "PartOutput",
    "ResultsError",
    "ResultsRun",
    "Snippet",
    "check_readme",
    "parts",
    "register_part",
    "register_snippet",
    "replace_snippets",
    "run_results",
    "select_parts",
    "snippets",
]
