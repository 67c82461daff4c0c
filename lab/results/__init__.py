"""The results framework: parts that compute their numbers and render them, the page, its stamp, the snippets.

- :mod:`~lab.results.core`: :class:`Part` (``compute(ctx) -> data``, ``render(data, ctx) -> PartOutput``),
  :class:`PartOutput`, :class:`Context`, :class:`Snippet` and the markdown helpers (the registry, in page
  order, is :mod:`lab.parts`'s: :func:`~lab.parts.parts`);
- :mod:`~lab.results.page`: :func:`run_results` (``out/index.md``, ``out/results.json``), :func:`render_only`
  (the page again from ``results.json`` alone) and :func:`replace_snippets` (``<!-- results:NAME -->``
  markers in the README and the docs);
- :mod:`~lab.results.stamp`: the commit, machine, versions and settings a page is stamped with.
"""

from .core import Context, Data, Part, PartOutput, ResultsError, Snippet
from .page import ResultsRun, check_markdown_file, doc_pages, render_only, replace_snippets, run_results

__all__ = [
    "Context",
    "Data",
    "Part",
    "PartOutput",
    "ResultsError",
    "ResultsRun",
    "Snippet",
    "check_markdown_file",
    "doc_pages",
    "render_only",
    "replace_snippets",
    "run_results",
]
