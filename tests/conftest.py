import math
import os

import matplotlib
import pytest

matplotlib.use("Agg")
os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(scope="session")
def default_scenario():
    from mpc.scenario import Scenario

    return Scenario.default()


#: relative agreement of a recorded float figure (tests/data/reference_summaries.json): the same code on another
#: CPU gives other last bits in numpy's and the solvers' arithmetic, which 240 closed-loop steps carry to
#: 1e-15 .. 4e-6 of a figure (measured between the recording machine and an AMD EPYC; proxqp's looser
#: solves drift most); a changed behaviour moves them more
REFERENCE_RTOL = 1e-5


def _close(a, b) -> bool:
    """``a`` and ``b`` agree: floats to ``REFERENCE_RTOL``, dicts and lists item by item, the rest exactly."""
    if isinstance(a, float) and isinstance(b, float):
        return math.isclose(a, b, rel_tol=REFERENCE_RTOL, abs_tol=1e-12)
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_close(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return len(a) == len(b) and all(_close(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def figures_differ(got: dict, want: dict) -> dict:
    """The figures of ``got`` that differ from ``want`` (floats beyond ``REFERENCE_RTOL``, also inside nested
    dicts and lists, the rest at all), as ``{key: (got, want)}``; ``want``'s ``alternates`` are not figures."""
    moved = {}
    for key in sorted(set(got) | (set(want) - {"alternates"})):
        a, b = got.get(key), want.get(key)
        if not _close(a, b):
            moved[key] = (a, b)
    return moved


#: what every recorded alternate path says besides its figures
ALTERNATE_KEYS = ("machine", "reason", "recorded", "figures")


def paths_differ(got: dict, want: dict) -> list[dict]:
    """``got``'s recorded figures (the keys ``want`` holds) against each path ``want`` records: its own
    figures, then each of its ``alternates`` in their place (an alternate is another machine's path: the
    ``machine`` it ran on, the ``reason`` it differs, where it was ``recorded``, and its ``figures``, those that
    differ); one :func:`figures_differ` a path, empty where that path is matched."""
    figures = {k: got.get(k) for k in want if k != "alternates"}
    paths = [{}, *(alt["figures"] for alt in want.get("alternates", ()))]
    return [figures_differ(figures, {**want, **alt}) for alt in paths]


@pytest.fixture(scope="session")
def assert_reference():
    """``assert_reference(got, want, label)``: ``got``'s figures under ``want``'s keys match ``want``, or
    ``want`` with one of its ``alternates`` in place of its own (:func:`paths_differ`)."""

    def check(got: dict, want: dict, label: str) -> None:
        tries = paths_differ(got, want)
        assert any(not moved for moved in tries), f"{label}: (now, recorded) {tries[0]}"

    return check
