"""``mpc-track results``: the quick page's structure, bad input refused before anything runs, README snippets,
and the layering (``mpc`` below ``mpc.cli`` never imports ``dp``)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from mpc.cli import main
from mpc.results import Context, Part, PartOutput, parts, replace_snippets, run_results
from mpc.results.core import _PARTS, register_part

README = """# A project

Intro text stays.

<!-- results:compare -->
old compare table
<!-- /results:compare -->

Between the markers.

<!-- results:which-controller -->
<!-- /results:which-controller -->

<!-- results:no-such-snippet -->
kept as it is
<!-- /results:no-such-snippet -->
"""


def _registered() -> list[Part]:
    return parts()  # the core's and the plugins' (dp's gpi)


@pytest.fixture(scope="module")
def quick_page(tmp_path_factory):
    """One quick run of every part, with --readme on a file with markers."""
    root = tmp_path_factory.mktemp("results")
    readme = root / "README.md"
    readme.write_text(README)
    out = root / "page"
    rc = main(["results", "--quick", "--out", str(out), "--readme", str(readme)])
    return rc, out, readme


def _sections(index: str) -> dict[str, str]:
    chunks = re.split(r"^## ", index, flags=re.M)[1:]
    return {c.splitlines()[0]: c for c in chunks}


@pytest.mark.slow
def test_the_quick_page_runs_every_part(quick_page):
    rc, out, _ = quick_page
    assert rc == 0
    data = json.loads((out / "results.json").read_text())
    assert list(data["parts"]) == [p.name for p in _registered()]
    for name, part in data["parts"].items():
        assert part["ok"], (name, part["error"])
        assert part["data"] and part["commands"] and part["blocks"], name


@pytest.mark.slow
def test_the_page_is_stamped(quick_page):
    _, out, _ = quick_page
    index = (out / "index.md").read_text()
    head = index.split("\n## ", 1)[0]
    for field in ("- commit: `", "- date: ", " UTC", "- machine: ", " cores", "- Python ", "- qpsolvers backends: "):
        assert field in head, field
    for package in ("numpy", "scipy", "casadi", "osqp", "qpsolvers", "cvxpy"):
        assert f"{package} " in head, package
    assert "- settings: quick, workers 1" in head
    assert "- wall time per part: " in head and "(total " in head
    stamp = json.loads((out / "results.json").read_text())["stamp"]
    assert {"commit", "dirty", "date", "cpu", "cores", "os", "python", "packages", "qpsolvers_backends"} <= set(stamp)
    assert stamp["settings"] == {"mode": "quick", "workers": 1}


@pytest.mark.slow
def test_one_section_per_part_with_its_reproduce_line_and_a_table(quick_page):
    _, out, _ = quick_page
    sections = _sections((out / "index.md").read_text())
    registered = _registered()
    assert list(sections) == [p.title for p in registered]
    for part in registered:
        body = sections[part.title]
        assert f"Reproduce: `mpc-track results --parts {part.name} --quick`" in body
        assert "Underlying command" in body and "\n    " in body  # the command(s), as a code block
        assert re.search(r"^\|---", body, flags=re.M), f"{part.name}: no table"
        assert "This part failed" not in body


@pytest.mark.slow
def test_figures_exist_and_are_linked_relatively(quick_page):
    _, out, _ = quick_page
    index = (out / "index.md").read_text()
    links = re.findall(r"!\[[^]]*\]\(([^)]+)\)", index)
    assert links
    for link in links:
        assert not Path(link).is_absolute()
        assert (out / link).stat().st_size > 0, link
    for name in ("trajectories", "position_error", "step_times", "tradeoff"):
        assert f"compare/{name}.png" in links
    assert "horizon/scaling.png" in links and "suite/suite.png" in links


@pytest.mark.slow
def test_readme_markers_filled_from_the_run(quick_page):
    _, out, readme = quick_page
    text = readme.read_text()
    snippets = json.loads((out / "results.json").read_text())["snippets"]
    assert {"compare", "traps", "which-controller"} <= set(snippets)
    assert "old compare table" not in text
    assert snippets["compare"].strip() in text
    assert snippets["which-controller"].strip() in text
    assert "Intro text stays." in text and "Between the markers." in text
    assert "kept as it is" in text  # markers with no snippet in this run are left alone


def test_replace_snippets_on_a_temp_file(tmp_path):
    path = tmp_path / "README.md"
    path.write_text(README)
    notes = replace_snippets(path, {"compare": "| a |\n|---|\n| 1 |", "traps": "unused"})
    text = path.read_text()
    assert "<!-- results:compare -->\n| a |\n|---|\n| 1 |\n<!-- /results:compare -->" in text
    assert "old compare table" not in text and "kept as it is" in text
    assert any("results:compare replaced" in n for n in notes)
    assert any("no <!-- results:traps --> markers" in n for n in notes)
    assert any("results:no-such-snippet" in n and "unchanged" in n for n in notes)
    again = replace_snippets(path, {"compare": "| a |\n|---|\n| 1 |"})  # idempotent
    assert path.read_text() == text and any("replaced" in n for n in again)

    plain = tmp_path / "plain.md"
    plain.write_text("no markers here\n")
    before = plain.stat().st_mtime_ns
    notes = replace_snippets(plain, {"compare": "x"})
    assert plain.read_text() == "no markers here\n" and plain.stat().st_mtime_ns == before
    assert notes == [f"{plain}: no <!-- results:compare --> markers; unchanged there"]
    assert replace_snippets(plain, {}) == [f"{plain}: the parts run offer no snippets; unchanged"]


@pytest.mark.parametrize(
    "argv, words",
    [
        (["--parts", "compare,nope"], ["unknown part nope", "known: compare, oracle"]),
        (["--parts", ""], ["no parts given"]),
        (["--workers", "0"], ["--workers"]),
        (["--readme", "missing.md"], ["--readme", "no such file"]),
    ],
)
def test_bad_input_is_one_line_exit_2_and_nothing_written(tmp_path, capsys, monkeypatch, argv, words):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "page"
    assert main(["results", "--quick", "--out", str(out), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    for w in words:
        assert w in err
    assert not out.exists()


def test_out_must_be_a_folder(tmp_path, capsys):
    target = tmp_path / "a-file"
    target.write_text("x")
    assert main(["results", "--quick", "--parts", "margins", "--out", str(target)]) == 2
    assert "--out" in capsys.readouterr().err
    assert main(["results", "--quick", "--parts", "margins"]) == 2
    assert "--out" in capsys.readouterr().err


def test_a_part_that_raises_is_reported_and_the_others_run(tmp_path, monkeypatch):
    def boom(ctx: Context) -> PartOutput:
        raise RuntimeError("no luck\nsecond line")

    def fine(ctx: Context) -> PartOutput:
        return PartOutput(blocks=("| a |\n|---|\n| 1 |\n\nOne.",), commands=("true",), data={"a": 1})

    monkeypatch.setattr("mpc.results.core._PARTS", list(_PARTS))
    register_part(Part("boom", "It fails", boom))
    register_part(Part("fine", "It works", fine))
    assert main(["results", "--parts", "boom,fine", "--out", str(tmp_path)]) == 1
    index = (tmp_path / "index.md").read_text()
    assert "**This part failed**" in index and "`RuntimeError: no luck second line`" in index
    assert "## It works" in index and "| 1 |" in index
    data = json.loads((tmp_path / "results.json").read_text())
    assert data["parts"]["boom"]["ok"] is False and data["parts"]["fine"]["ok"] is True

    run = run_results([p for p in parts() if p.name == "fine"], tmp_path / "again")
    assert run.ok and (tmp_path / "again" / "index.md").is_file()


def test_the_plugins_parts_are_on_the_page_in_place():
    """dp's part (the GPI solve benchmark) comes in through the plugin registry, after ``deadline``; the library
    below the CLI imports no dp module (tests/test_architecture.py checks the layers)."""
    names = [p.name for p in parts()]
    assert names.index("gpi") == names.index("deadline") + 1


def test_the_plain_rti_solves_the_same_qp(default_scenario):
    """The hand-written RTI tracks like osqp with the fixed margin (same QP, no project machinery)."""
    from mpc.registry import make_controller
    from mpc.results.plain_rti import PlainRTI
    from mpc.simulate import simulate

    sc = default_scenario.replace(steps=40)
    plain = simulate(sc, PlainRTI(sc), seed=10)
    project = simulate(sc, make_controller("osqp", sc, risk=None), seed=10)
    assert plain.ok.all() and plain.metrics["collisions"] == 0
    # the cold start differs (a few plain SQP iterations against the project's two converged phases), and so
    # the runs part a little; the same QP keeps them close
    np.testing.assert_allclose(plain.controls, project.controls, atol=0.1)
    assert abs(plain.metrics["closed_loop_cost"] / project.metrics["closed_loop_cost"] - 1) < 0.03


def test_a_part_run_alone_keeps_the_other_sections_of_the_page(tmp_path, monkeypatch):
    """``--parts B`` on a page made before: A's section stays (its own stamp, in page order); ``--fresh`` drops it."""
    calls = {"n": 0}

    def numbered(title: str):
        def run(ctx: Context) -> PartOutput:
            calls["n"] += 1
            return PartOutput(blocks=(f"| {title} |\n|---|\n| {calls['n']} |",), commands=("true",), snippets={})

        return run

    parts()  # the core's and the plugins' registered first, so that only the two below are on the page
    monkeypatch.setattr("mpc.results.core._PARTS", [])
    register_part(Part("a", "Part A", numbered("a")))
    register_part(Part("b", "Part B", numbered("b")))
    assert main(["results", "--out", str(tmp_path)]) == 0  # a: 1, b: 2
    assert main(["results", "--parts", "b", "--out", str(tmp_path)]) == 0  # b: 3, a kept
    index = (tmp_path / "index.md").read_text()
    assert index.index("## Part A") < index.index("## Part B") and "| 1 |" in index and "| 3 |" in index
    assert "| 2 |" not in index
    data = json.loads((tmp_path / "results.json").read_text())
    assert set(data["parts"]) == {"a", "b"} and data["parts"]["a"]["stamp"]["commit"]
    assert main(["results", "--parts", "b", "--fresh", "--out", str(tmp_path)]) == 0
    assert "## Part A" not in (tmp_path / "index.md").read_text()
    assert main(["results", "--quick", "--parts", "b", "--out", str(tmp_path)]) == 0  # another mode: nothing kept
    assert "## Part A" not in (tmp_path / "index.md").read_text()
