"""The documentation site's sources: every page the navigation names exists, every API directive names
real code, and the pages speak of the project (its versions, design and measurements), not of how it was
developed.  `mkdocs build --strict` (in .ci/run) checks the rendering; this runs without mkdocs installed."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
CONFIG = ROOT / "mkdocs.yml"

#: development history that a user's page must not narrate
HISTORY = re.compile(r"\bsessions?\b|\bthis round\b|\bissue\s*#?\s*\d+|\bwork periods?\b", re.IGNORECASE)


def nav_pages() -> list[str]:
    """The ``.md`` files named under ``nav:`` in mkdocs.yml (a flat reading of the YAML, no parser needed)."""
    pages, in_nav = [], False
    for line in CONFIG.read_text().splitlines():
        if re.match(r"^\S", line):  # a top-level key
            in_nav = line.startswith("nav:")
            continue
        if in_nav:
            pages += re.findall(r"([\w./-]+\.md)\s*$", line)
    return pages


def test_nav_names_pages_that_exist():
    pages = nav_pages()
    assert "index.md" in pages and len(pages) >= 10, pages
    missing = [p for p in pages if not (DOCS / p).is_file()]
    assert not missing, f"mkdocs.yml's nav names pages that do not exist: {missing}"
    assert len(pages) == len(set(pages)), "a page is named twice in the nav"


def excluded_docs() -> list[str]:
    """The patterns of mkdocs.yml's ``exclude_docs`` block (gitignore style, relative to docs/)."""
    block = re.search(r"^exclude_docs: \|\n((?:  .*\n)+)", CONFIG.read_text(), re.MULTILINE)
    return [line.strip() for line in block.group(1).splitlines()] if block else []


def test_every_page_is_in_the_nav():
    pages = set(nav_pages())
    # the results page's run outputs (the tables its runs write beside their figures), excluded from the site
    assert excluded_docs() == ["/results/*/*.md"], "the check below reads this one pattern"
    stray = [
        str(p.relative_to(DOCS))
        for p in DOCS.rglob("*.md")
        if str(p.relative_to(DOCS)) not in pages and not p.relative_to(DOCS).match("results/*/*.md")
    ]
    assert not stray, f"pages outside the nav (add them to mkdocs.yml's nav or exclude_docs): {stray}"


def test_the_results_figures_are_in_the_site():
    pathspec = pytest.importorskip("pathspec")  # what mkdocs reads exclude_docs with (the docs extra)
    spec = pathspec.GitIgnoreSpec.from_lines(excluded_docs())
    figures = [str(p.relative_to(DOCS)) for p in DOCS.rglob("*.png")]
    assert figures and not [f for f in figures if spec.match_file(f)]


def test_snippets_name_files_that_exist():
    for page in DOCS.rglob("*.md"):
        for name in re.findall(r'^--8<--\s+"([^"]+)"', page.read_text(), flags=re.MULTILINE):
            assert (ROOT / name).is_file(), f"{page.relative_to(ROOT)} includes {name}, which does not exist"


def _defines(path: Path, name: str) -> bool:
    tree = ast.parse(path.read_text())
    for node in tree.body:
        if isinstance(node, (ast.ClassDef, ast.FunctionDef)) and node.name == name:
            return True
        targets = (
            node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(node, ast.AnnAssign) else []
        )
        if any(isinstance(t, ast.Name) and t.id == name for t in targets):
            return True
        if isinstance(node, ast.ImportFrom) and any((a.asname or a.name) == name for a in node.names):
            return True
    return False


def _module_file(dotted: str) -> Path | None:
    base = ROOT.joinpath(*dotted.split("."))
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def test_api_directives_name_real_code():
    directives = [
        (page, ident)
        for page in sorted((DOCS / "api").glob("*.md"))
        for ident in re.findall(r"^::: ([\w.]+)", page.read_text(), flags=re.MULTILINE)
    ]
    assert directives, "the API pages have no mkdocstrings directive"
    for page, ident in directives:
        if _module_file(ident):
            continue
        module, _, name = ident.rpartition(".")
        path = _module_file(module)
        assert path is not None and _defines(path, name), f"{page.name}: '::: {ident}' names nothing in the source"


def _user_pages() -> list[Path]:
    return sorted(DOCS.glob("*.md")) + sorted((DOCS / "api").glob("*.md")) + [ROOT / "CHANGELOG.md"]


@pytest.mark.parametrize("page", _user_pages(), ids=lambda p: str(p.relative_to(ROOT)))
def test_docs_speak_of_the_project_not_its_development(page: Path):
    hits = [
        f"{i}: {line.strip()[:100]}" for i, line in enumerate(page.read_text().splitlines(), 1) if HISTORY.search(line)
    ]
    assert not hits, f"{page.relative_to(ROOT)} narrates development history (sessions, rounds, issues): {hits}"


def test_readme_speaks_of_the_project_not_its_development():
    text = (ROOT / "README.md").read_text()
    hits = [f"{i}: {line.strip()[:100]}" for i, line in enumerate(text.splitlines(), 1) if HISTORY.search(line)]
    assert not hits, f"README.md narrates development history (sessions, rounds, issues): {hits[:10]}"


#: the third-party documentation the pages may link to; every other link stays inside the repository
EXTERNAL_DOCS = (
    "osqp.org",
    "coin-or.github.io",
    "web.casadi.org",
    "github.com/meco-group/fatrop",
    "qpsolvers.github.io",
    "www.mkdocs.org",
    "gymnasium.farama.org",
    "squidfunk.github.io/mkdocs-material",
    "mkdocstrings.github.io",
    "keepachangelog.com",
    "semver.org",
)


def test_links_leave_the_repository_only_for_third_party_docs():
    for page in [*_user_pages(), ROOT / "README.md"]:
        for url in re.findall(r"\]\((https?://[^)\s]+)\)|<(https?://[^>\s]+)>", page.read_text()):
            link = next(u for u in url if u)
            host = link.split("://", 1)[1]
            assert host.startswith(EXTERNAL_DOCS), f"{page.relative_to(ROOT)} links outside the repository: {link}"
