"""One source for every figure: a measured figure in README.md or a docs page comes from the results page, through
a generated snippet (``<!-- results:NAME -->`` ... ``<!-- /results:NAME -->``, filled by ``python -m lab results
--docs``), or it is not there.

A *typed figure* is a number with the unit of a measurement: a time (``0.23 ms``, ``5 s``, ``2 min``), a memory
(``640 MiB``), a ratio (``21x``), a percentage (``1.2 %``) or a count of runs, collisions or steps measured
(``9 of 10 runs``, ``3 collisions``).  Outside the generated blocks only the definitions of :data:`DEFINITIONS`
may carry one (the problem's constants, option defaults, the sets of cases a figure is read on, version
numbers); a figure a study measured goes to the results page (and comes back as a snippet) or the text
points at the lab command that measures it.

Scanned: README.md and every page under docs/ but the results page's own files (docs/results/: generated, every
figure there comes from results.json) and docs/changelog.md, which includes CHANGELOG.md: the changelog is
history, by version, and keeps the figures each release was made with.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: a whole generated block, its markers included
GENERATED = re.compile(r"<!--\s*results:([\w.-]+)\s*-->.*?<!--\s*/results:\1\s*-->", re.DOTALL)
_NUM = r"(?<![\w.])[-+~]?\d[\d,]*(?:\.\d+)?(?:e-?\d+)?"
_RANGE = rf"{_NUM}(?:\s*(?:-|to|/)\s*{_NUM})*"
#: a number with a unit of measurement, or a count of measured things
FIGURE = re.compile(
    rf"{_RANGE}\s?(?:ms|s|us|µs|min|minutes|seconds|hours|MiB|GiB|KiB|MB|GB|kB)(?![\w^-])"
    rf"|{_RANGE}\s?x(?![\w-])(?!\s*\d)"
    rf"|{_RANGE}\s?%"
    rf"|{_NUM}\s+of\s+{_NUM}\b"
    rf"|{_NUM}\s+(?:colliding\s+|stalled\s+|more\s+|fewer\s+)?(?:runs?|collisions?|stalls?|failures?|failed steps)\b"
)
#: what may carry a typed figure outside a generated block: definitions, not measurements
DEFINITIONS = [
    r"dt = 0\.5 s",  # the problem's time step
    r"t = \d+ s\b",  # a frame's time in a figure's caption
    r"\(50 s\)",  # the reference's period (100 steps)
    r"default 20 = 10 s",  # the shield's look-ahead default
    r"\b[123]x(?:(?:,| and|, and) [123]x)* (?:the |its )?noise",  # the noise levels (bundled noise_2x, noise_3x)
    r"120 s",  # the default run's simulated time (240 steps of dt)
    r"\b10 % of (?:its|the) steps",  # the stall rule: position error over 1 m on more than 10 % of the steps
    r"1 s\b(?= \(a failed step| \(BACKEND_SOLVE_CAP_MS|, a failed step)",  # the qpsolvers backends' time cap
    r"\b[0-9]+ instances? x [0-9]+ seeds?",  # the sets of cases a table is run on
    r"\b(?:12|6|18) runs a family",  # the tuning, held-out and third sets' sizes (docs/design.md)
    r"\b250 runs a controller",  # the report runs' size
    r"\b[0-9]+ of (?:its|the) [0-9]+ (?:samples|first)",  # facts of the reference (problem.md)
    r"\b1 of [0-9]+ (?:runs|seeds)\b(?= is a probability)",
]
_ALLOWED = re.compile("|".join(f"(?:{d})" for d in DEFINITIONS))


def pages() -> list[Path]:
    """README.md and the docs pages the test reads (the module docstring says which are left out)."""
    docs = ROOT / "docs"
    found = [ROOT / "README.md"]
    found += sorted(
        p for p in docs.rglob("*.md") if p.relative_to(docs).parts[0] != "results" and p.name != "changelog.md"
    )
    return found


def typed_figures(text: str) -> list[str]:
    """The typed figures of ``text`` outside its generated blocks and the allowed definitions, with a little
    context each."""
    body = GENERATED.sub(lambda m: " " * len(m.group(0)), text)
    allowed = [m.span() for m in _ALLOWED.finditer(body)]
    out = []
    for m in FIGURE.finditer(body):
        if any(a <= m.start() and m.end() <= b for a, b in allowed):
            continue
        line = body.count("\n", 0, m.start()) + 1
        out.append(f"line {line}: {body[max(0, m.start() - 30) : m.end() + 10]!r}")
    return out


@pytest.mark.parametrize(
    "text, found",
    [
        ("a policy in 5 s and ~640 MiB", 2),
        ("VI 0.14 s, QuantEcon 21x / 236x slower", 3),
        ("0.23 / 0.42 / 1.18 ms", 1),
        ("collided in 9 of 10 runs (seeds 0-9), 3 collisions", 2),
        ("costs +1.2 % more", 1),
        ("`dt = 0.5 s`, 240 steps (120 s of simulated time); radius 0.5", 0),
        ("<!-- results:x -->\n| 0.23 ms | 21x |\n<!-- /results:x -->", 0),
        ("a version 0.3.0, a tolerance 1e-3, seeds 10-29, T = 5..80", 0),
    ],
)
def test_the_check_sees_figures_and_leaves_definitions(text, found):
    assert len(typed_figures(text)) == found, typed_figures(text)


@pytest.mark.parametrize("page", pages(), ids=lambda p: str(p.relative_to(ROOT)))
def test_no_typed_figure_outside_a_generated_block(page):
    hits = typed_figures(page.read_text(encoding="utf-8"))
    assert not hits, (
        f"{page.relative_to(ROOT)}: {len(hits)} measured figures typed in prose; take them from the results page "
        "(a <!-- results:NAME --> snippet, python -m lab results --docs) or point at the lab command that measures "
        "them:\n" + "\n".join(hits[:40])
    )


def test_every_snippet_in_the_docs_is_offered_by_the_results_page():
    """Each generated block names a snippet that docs/results/results.json holds, and holds that snippet's text."""
    import json

    offered = json.loads((ROOT / "docs" / "results" / "results.json").read_text())["snippets"]
    for page in pages():
        for m in GENERATED.finditer(page.read_text(encoding="utf-8")):
            name = m.group(1)
            assert name in offered, f"{page.relative_to(ROOT)}: results:{name} is not a snippet of the results page"
            words = " ".join(offered[name].split())  # a block inside a list item is indented
            assert words in " ".join(m.group(0).split()), f"{page.relative_to(ROOT)}: results:{name} is stale"
