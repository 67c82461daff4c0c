"""The lab's results page (``python -m lab results``): the quick page's structure, bad input refused before
anything runs, snippets in the README and the docs, a page rendered again from its numbers alone, and the
product's ``mpc-track results`` saying where the page is made."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from mpc.cli import main as mpc_main

from lab.cli import main
from lab.parts import ORDER, parts, register_part
from lab.results import Context, Part, PartOutput, render_only, replace_snippets, run_results
from lab.results.page import ResultsRun, render_page, stored_records

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "results"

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
    assert list(data["parts"]) == [p.name for p in parts()]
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
    registered = parts()
    assert list(sections) == [p.title for p in registered]  # one run: no part older than the page
    for part in registered:
        body = sections[part.title]
        assert f"Reproduce: `python -m lab results --parts {part.name} --quick --out OUT`" in body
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


@pytest.mark.slow
def test_the_quick_page_renders_again_from_its_numbers_alone(quick_page, tmp_path, monkeypatch):
    """--render-only on the quick page: no study runs (each compute would raise), the same sections and snippets."""
    _, out, _ = quick_page
    before = json.loads((out / "results.json").read_text())
    copy = tmp_path / "page"
    copy.mkdir()
    (copy / "results.json").write_text((out / "results.json").read_text())

    def no_study(ctx: Context):
        raise AssertionError("a study ran")

    monkeypatch.setattr("lab.parts._PARTS", [Part(p.name, p.title, no_study, p.render) for p in parts()])
    run = render_only(copy)
    assert run.ok
    after = json.loads((copy / "results.json").read_text())
    for name, entry in before["parts"].items():
        assert after["parts"][name]["blocks"] == entry["blocks"], name
        assert after["parts"][name]["data"] == entry["data"], name
    assert after["snippets"] == before["snippets"]
    assert "- rendered again from results.json at commit `" in (copy / "index.md").read_text()


def test_the_published_page_is_what_its_numbers_render():
    """docs/results/: every section and snippet of results.json, and index.md itself, are what the current code
    renders from the numbers results.json keeps (python -m lab results --render-only writes them)."""
    stored = json.loads((PAGE / "results.json").read_text())
    records = stored_records(PAGE, parts())
    assert set(records) == set(stored["parts"])
    for name, record in records.items():
        assert record.ok, (name, record.error)
        assert record.output is not None
        assert list(record.output.blocks) == stored["parts"][name]["blocks"], name
        assert dict(record.output.snippets) == stored["parts"][name]["snippets"], name
    run = ResultsRun(out=PAGE, stamp=stored["stamp"], records=[records[p.name] for p in parts() if p.name in records])
    assert run.snippets() == stored["snippets"]
    assert render_page(run) == (PAGE / "index.md").read_text()


def test_a_part_older_than_the_page_says_so_in_its_heading(tmp_path):
    def numbers(ctx: Context) -> dict:
        return {"n": 1}

    def show(data, ctx: Context) -> PartOutput:
        return PartOutput(blocks=(f"| n |\n|---|\n| {data['n']} |",), commands=("true",))

    part = Part("p", "Part P", numbers, show)
    stamp = {"commit": "bbbbbbb", "date": "2030-01-02 00:00:00 UTC"}
    older = {"commit": "aaaaaaa", "date": "2030-01-01 00:00:00 UTC"}
    from lab.results.page import PartRecord, heading

    assert heading(PartRecord(part, 0.0, stamp=stamp), stamp) == "Part P"
    assert heading(PartRecord(part, 0.0, stamp=older), stamp) == (
        "Part P (older than this page: computed at `aaaaaaa`, 2030-01-01)"
    )


def test_replace_snippets_on_a_temp_file(tmp_path):
    path = tmp_path / "README.md"
    path.write_text(README)
    notes = replace_snippets(path, {"compare": "| a |\n|---|\n| 1 |", "traps": "unused"})
    text = path.read_text()
    assert "<!-- results:compare -->\n| a |\n|---|\n| 1 |\n<!-- /results:compare -->" in text
    assert "old compare table" not in text and "kept as it is" in text
    assert any("results:compare replaced" in n for n in notes)
    assert not any("traps" in n for n in notes)  # offered, but no markers in this file: nothing to say
    assert any("results:no-such-snippet" in n and "unchanged" in n for n in notes)
    again = replace_snippets(path, {"compare": "| a |\n|---|\n| 1 |"})  # idempotent
    assert path.read_text() == text and any("replaced" in n for n in again)

    listed = tmp_path / "list.md"
    listed.write_text("- an item:\n  <!-- results:compare -->\n  old\n  <!-- /results:compare -->\n  more of it\n")
    replace_snippets(listed, {"compare": "| a |\n|---|\n| 1 |"})
    assert listed.read_text() == (
        "- an item:\n  <!-- results:compare -->\n  | a |\n  |---|\n  | 1 |\n  <!-- /results:compare -->\n  more of it\n"
    )

    plain = tmp_path / "plain.md"
    plain.write_text("no markers here\n")
    before = plain.stat().st_mtime_ns
    assert replace_snippets(plain, {"compare": "x"}) == [f"{plain}: no <!-- results:NAME --> markers; unchanged"]
    assert plain.read_text() == "no markers here\n" and plain.stat().st_mtime_ns == before


def test_docs_fills_the_readme_and_the_docs_pages():
    from lab.results import doc_pages

    pages = doc_pages(ROOT)
    assert pages[0] == ROOT / "README.md"
    assert ROOT / "docs" / "design.md" in pages and ROOT / "docs" / "guide.md" in pages
    assert not [p for p in pages if "results" in p.relative_to(ROOT).parts[:2]]


@pytest.mark.parametrize(
    "argv, words",
    [
        (["--parts", "compare,nope"], ["unknown part nope", "known: compare, oracle"]),
        (["--parts", ""], ["no parts given"]),
        (["--workers", "0"], ["--workers"]),
        (["--readme", "missing.md"], ["--readme", "no such file"]),
        (["--render-only"], ["--render-only", "drop --quick"]),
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


def test_render_only_needs_a_page(tmp_path, capsys):
    assert main(["results", "--render-only", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "results.json" in err


def test_out_must_be_a_folder(tmp_path, capsys):
    target = tmp_path / "a-file"
    target.write_text("x")
    assert main(["results", "--quick", "--parts", "margins", "--out", str(target)]) == 2
    assert "--out" in capsys.readouterr().err
    assert main(["results", "--quick", "--parts", "margins"]) == 2
    assert "--out" in capsys.readouterr().err


def test_the_product_says_where_the_results_are_made(capsys):
    """The installed toolkit has no results page: `mpc-track results` (with any of the lab's flags) says in one
    line where it is made, and exits 2."""
    for argv in (["results"], ["results", "--quick", "--out", "x", "--parts", "compare"], ["results", "--list"]):
        assert mpc_main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "python -m lab results" in err and "checkout" in err


def _part(name: str, title: str, compute, render=None) -> Part:
    def show(data, ctx: Context) -> PartOutput:
        return PartOutput(blocks=(f"| {title} |\n|---|\n| {data['n']} |",), commands=("true",))

    return Part(name, title, compute, render or show)


def test_a_part_that_raises_is_reported_and_the_others_run(tmp_path, monkeypatch):
    def boom(ctx: Context) -> dict:
        raise RuntimeError("no luck\nsecond line")

    def fine(ctx: Context) -> dict:
        return {"n": 1}

    def bad_render(data, ctx: Context) -> PartOutput:
        raise KeyError("missing")

    monkeypatch.setattr("lab.parts._PARTS", [])
    register_part(_part("boom", "It fails", boom))
    register_part(_part("fine", "It works", fine))
    register_part(_part("ugly", "It renders badly", fine, bad_render))
    assert main(["results", "--parts", "boom,fine,ugly", "--out", str(tmp_path)]) == 1
    index = (tmp_path / "index.md").read_text()
    assert "**This part failed**" in index and "`RuntimeError: no luck second line`" in index
    assert "`rendering: KeyError: 'missing'`" in index
    assert "## It works" in index and "| 1 |" in index
    data = json.loads((tmp_path / "results.json").read_text())
    assert data["parts"]["boom"]["ok"] is False and data["parts"]["fine"]["ok"] is True
    assert data["parts"]["ugly"]["data"] == {"n": 1}  # the numbers are kept: a fixed renderer can show them

    run = run_results([p for p in parts() if p.name == "fine"], tmp_path / "again")
    assert run.ok and (tmp_path / "again" / "index.md").is_file()


def test_the_page_order_is_listed_once():
    """lab.parts.ORDER lists the part modules in page order; each defines one part."""
    import importlib

    names = [importlib.import_module(f"lab.parts.{m}").PART.name for m in ORDER]
    assert names == [p.name for p in parts()]
    assert names[:3] == ["compare", "oracle", "horizon"] and names.index("gpi") == names.index("deadline") + 1


def test_the_plain_rti_solves_the_same_qp(default_scenario):
    """The hand-written RTI tracks like osqp with the fixed margin (same QP, no project machinery)."""
    from mpc.registry import make_controller
    from mpc.simulate import simulate

    from lab.references.plain_rti import PlainRTI

    sc = default_scenario.replace(steps=40)
    plain = simulate(sc, PlainRTI(sc), seed=10)
    project = simulate(sc, make_controller("osqp", sc, risk=None), seed=10)
    assert plain.ok.all() and plain.metrics["collisions"] == 0
    # the cold start differs (a few plain SQP iterations against the project's two converged phases), and so
    # the runs part a little; the same QP keeps them close
    np.testing.assert_allclose(plain.controls, project.controls, atol=0.1)
    assert abs(plain.metrics["closed_loop_cost"] / project.metrics["closed_loop_cost"] - 1) < 0.03


def test_a_part_run_alone_keeps_the_other_sections_of_the_page(tmp_path, monkeypatch):
    """``--parts B`` on a page made before: A's section stays (rendered again from its numbers, its own stamp, in
    page order, its heading saying it is older); ``--fresh`` drops it; another mode keeps nothing."""
    calls = {"n": 0}

    def count(ctx: Context) -> dict:
        calls["n"] += 1
        return {"n": calls["n"]}

    dates = iter(f"2030-01-01 00:00:0{i} UTC" for i in range(9))  # each run a second later than the one before
    monkeypatch.setattr("lab.results.stamp.now", lambda: next(dates))
    monkeypatch.setattr("lab.parts._PARTS", [])
    register_part(_part("a", "Part A", count))
    register_part(_part("b", "Part B", count))
    assert main(["results", "--out", str(tmp_path)]) == 0  # a: 1, b: 2
    assert main(["results", "--parts", "b", "--out", str(tmp_path)]) == 0  # b: 3, a kept
    index = (tmp_path / "index.md").read_text()
    assert index.index("## Part A (older than this page") < index.index("## Part B\n")
    assert "| 1 |" in index and "| 3 |" in index and "| 2 |" not in index
    data = json.loads((tmp_path / "results.json").read_text())
    assert set(data["parts"]) == {"a", "b"} and data["parts"]["a"]["stamp"]["commit"]
    assert data["parts"]["a"]["data"] == {"n": 1}
    assert main(["results", "--parts", "b", "--fresh", "--out", str(tmp_path)]) == 0
    assert "## Part A" not in (tmp_path / "index.md").read_text()
    assert main(["results", "--quick", "--parts", "b", "--out", str(tmp_path)]) == 0  # another mode: nothing kept
    assert "## Part A" not in (tmp_path / "index.md").read_text()
