"""Run the parts and write the page (``out/index.md``, ``out/results.json``), render it again, fill snippets.

:func:`run_results` computes each selected part in page order (a part that raises is reported in its own
section and the others still run), renders it from its numbers, then writes the page and the JSON
atomically (:mod:`mpc.io`).  A part's numbers are rendered only after a round trip through JSON, so a
section rendered now and one rendered later from ``results.json`` (:func:`render_only`) are the same.
:func:`replace_snippets` rewrites the text between ``<!-- results:NAME -->`` and ``<!-- /results:NAME -->``
markers of a markdown file with the snippets the page offers; :func:`doc_pages` names the files
``--docs`` fills (the README and every page under ``docs/`` but the results page's own).
"""

from __future__ import annotations

import json
import os
import re
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mpc.io import atomic_write_text, to_json

from .. import parts as registry  # the page order (a module: lab.parts imports this package first)
from .core import Context, Data, Part, PartOutput, ResultsError
from .stamp import commit, now
from .stamp import stamp as make_stamp


@dataclass
class PartRecord:
    """One part's outcome: its numbers and their rendering, or the error it raised, and where and when it ran."""

    part: Part
    wall_s: float
    data: Data | None = None
    output: PartOutput | None = None
    error: str | None = None
    stamp: dict[str, Any] = field(default_factory=dict)  #: the stamp of the run that computed it

    @property
    def ok(self) -> bool:
        return self.error is None


@dataclass
class ResultsRun:
    """What :func:`run_results` or :func:`render_only` did."""

    out: Path
    stamp: dict[str, Any]
    records: list[PartRecord] = field(default_factory=list)
    files: dict[str, Path] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """Every part ran and rendered without an error."""
        return all(r.ok for r in self.records)

    def snippets(self) -> dict[str, str]:
        """The snippets of the parts on the page: each part's own, then the composed ones.

        Returns
        -------
        dict
            Snippet name -> markdown (a composed snippet only when all its parts are on the page without an
            error).
        """
        done = {r.part.name: r for r in self.records if r.output is not None and r.data is not None}
        out: dict[str, str] = {}
        for r in done.values():
            assert r.output is not None
            out.update(r.output.snippets)
        for s in registry.snippets():
            if all(name in done for name in s.parts):
                out[s.name] = s.build({name: done[name].data or {} for name in s.parts})
        return out


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _context(out: Path, mode: str, workers: int, name: str) -> Context:
    return Context(quick=mode == "quick", out=Path(out), workers=int(workers)).for_part(name)


def render_record(record: PartRecord, ctx: Context) -> PartRecord:
    """``record`` with its section rendered from its numbers (an error in the renderer is the part's error).

    Parameters
    ----------
    record : PartRecord
        A record with :attr:`~PartRecord.data` (one without, an error, is returned as it is).
    ctx : Context
        The context the part ran in.

    Returns
    -------
    PartRecord
        The same record, :attr:`~PartRecord.output` set (or :attr:`~PartRecord.error`).
    """
    if record.data is None:
        return record
    try:
        record.output = record.part.render(record.data, ctx)
        record.error = None
    except Exception as exc:  # noqa: BLE001 - a renderer's failure is reported in the part's section
        record.output, record.error = None, f"rendering: {_one_line(exc)}"
    return record


def compute_record(part: Part, ctx: Context, stamp: dict[str, Any]) -> PartRecord:
    """Compute ``part`` (its numbers through a JSON round trip), then render it.

    Parameters
    ----------
    part : Part
        The part.
    ctx : Context
        Its context.
    stamp : dict
        The run's stamp.

    Returns
    -------
    PartRecord
        Its numbers and section, or the error it raised.
    """
    t0 = time.perf_counter()
    try:
        data = json.loads(to_json(part.compute(ctx)))
    except Exception as exc:  # noqa: BLE001 - one part's failure is reported in its section
        return PartRecord(part, time.perf_counter() - t0, error=_one_line(exc), stamp=stamp)
    record = PartRecord(part, time.perf_counter() - t0, data=data, stamp=stamp)
    return render_record(record, ctx)


def _stored(out: Path) -> dict[str, Any]:
    path = Path(out) / "results.json"
    if not path.is_file():
        return {}
    try:
        return dict(json.loads(path.read_text(encoding="utf-8")))
    except (OSError, ValueError):
        return {}


def stored_records(out: Path, wanted: Sequence[Part], mode: str | None = None) -> dict[str, PartRecord]:
    """The records of ``wanted`` as ``out/results.json`` holds them, each rendered again from its numbers.

    Parameters
    ----------
    out : Path
        The page's folder.
    wanted : sequence of Part
        The parts to read.
    mode : str, optional
        Only from a page of this mode (``quick`` or ``full``); None: whatever the page's.

    Returns
    -------
    dict
        Part name -> record (parts the file does not hold are absent).
    """
    old = _stored(out)
    settings = old.get("stamp", {}).get("settings", {})
    if not old or (mode is not None and settings.get("mode") != mode):
        return {}
    records = {}
    for part in wanted:
        entry = old.get("parts", {}).get(part.name)
        if entry is None:
            continue
        stamp = entry.get("stamp") or old.get("stamp", {})
        ok = entry.get("ok", True) and "data" in entry
        record = PartRecord(
            part,
            float(entry.get("wall_s", 0.0)),
            data=entry.get("data") if ok else None,
            error=None if ok else entry.get("error") or "no numbers stored",
            stamp=stamp,
        )
        ran = stamp.get("settings", settings)  # the part rendered as it ran: its own mode and workers
        ctx = _context(out, ran.get("mode", "full"), ran.get("workers", settings.get("workers", 1)), part.name)
        records[part.name] = render_record(record, ctx)
    return records


def _write(run: ResultsRun) -> ResultsRun:
    run.files["index"] = atomic_write_text(run.out / "index.md", render_page(run))
    run.files["json"] = atomic_write_text(run.out / "results.json", to_json(results_dict(run)))
    return run


def run_results(
    selected: Sequence[Part],
    out: Path,
    *,
    quick: bool = False,
    workers: int = 1,
    on_part: Callable[[PartRecord], None] | None = None,
    keep: Sequence[Part] = (),
) -> ResultsRun:
    """Compute and render ``selected`` in order and write ``out/index.md`` and ``out/results.json``.

    Parameters
    ----------
    selected : sequence of Part
        The parts to run, in page order.
    out : Path
        The page's folder (created if needed).
    quick : bool
        Run each part's small version.
    workers : int
        Worker processes the parts may use.
    on_part : callable, optional
        Called with each part's record as it finishes (progress).
    keep : sequence of Part
        Parts not run now whose numbers an existing ``out/results.json`` of the same mode (quick or full)
        holds: they stay on the page, rendered again from those numbers, with their own stamps (``--parts`` on
        a page made before).  The page lists the parts in page order (:func:`lab.parts.parts`).

    Returns
    -------
    ResultsRun
        The records and the files written.
    """
    run = ResultsRun(out=Path(out), stamp=make_stamp(quick, workers))
    mode = "quick" if quick else "full"
    ran: dict[str, PartRecord] = {}
    for part in selected:
        ran[part.name] = compute_record(part, _context(run.out, mode, workers, part.name), run.stamp)
        if on_part is not None:
            on_part(ran[part.name])
    kept = stored_records(run.out, keep, mode) if keep else {}
    page = {p.name: i for i, p in enumerate(registry.parts())}
    order = sorted(dict.fromkeys([p.name for p in keep] + [p.name for p in selected]), key=lambda n: page.get(n, 1e9))
    run.records = [ran.get(name) or kept[name] for name in order if name in ran or name in kept]
    return _write(run)


def render_only(out: Path, selected: Sequence[Part] | None = None) -> ResultsRun:
    """Render the page in ``out`` again from its ``results.json`` alone: no study runs.

    Every part the file holds (of ``selected``, default all registered) is rendered from its stored numbers
    with the current code, keeping its own stamp; the page keeps its stamp and records the commit it was
    rendered at.  Parts the file holds that no longer exist are dropped (a note says so).

    Parameters
    ----------
    out : Path
        The page's folder, with ``results.json``.
    selected : sequence of Part, optional
        The parts to keep on the page (default: every registered one the file holds).

    Returns
    -------
    ResultsRun
        The records and the files written.

    Raises
    ------
    ResultsError
        When ``out/results.json`` is missing or unreadable.
    """
    old = _stored(out)
    if not old.get("stamp"):
        raise ResultsError(f"--render-only: {Path(out) / 'results.json'} is missing or not a results page's JSON")
    registered = list(selected) if selected is not None else registry.parts()
    run = ResultsRun(out=Path(out), stamp=dict(old["stamp"]))
    run.stamp["rendered"] = {**commit(), "date": now()}
    records = stored_records(run.out, registered)
    run.records = [records[p.name] for p in registered if p.name in records]
    known = {p.name for p in registry.parts()}
    run.notes = [
        f"{name}: no such part any more; left off the page" for name in old.get("parts", {}) if name not in known
    ]
    return _write(run)


# ----------------------------------------------------------------------------- the page
def _older(record: PartRecord, page: Mapping[str, Any]) -> bool:
    """Whether ``record`` was computed by an earlier run than the page's own (another commit or date)."""
    s = record.stamp
    return bool(s) and (s.get("commit"), s.get("date")) != (page.get("commit"), page.get("date"))


def _stamp_lines(s: Mapping[str, Any], records: Sequence[PartRecord]) -> list[str]:
    dirty = {True: " (with uncommitted changes)", False: " (clean tree)", None: ""}[s["dirty"]]
    packages = ", ".join(f"{k} {v or 'not installed'}" for k, v in s["packages"].items())
    backends = ", ".join(f"{k} {v or '?'}" for k, v in s["qpsolvers_backends"].items()) or "none"
    walls = ", ".join(f"{r.part.name} {r.wall_s:.1f} s" for r in records)
    total = sum(r.wall_s for r in records)
    st = s["settings"]
    earlier = [r for r in records if _older(r, s)]
    kept = (
        [
            "- parts computed by earlier runs (their own commit and date, also in their headings): "
            + "; ".join(f"{r.part.name}: `{r.stamp.get('commit')}`, {r.stamp.get('date')}" for r in earlier)
        ]
        if earlier
        else []
    )
    rendered = s.get("rendered")
    again = []
    if rendered:
        changes = {True: " (with uncommitted changes)", False: "", None: ""}[rendered.get("dirty")]
        again = [f"- rendered again from results.json at commit `{rendered['commit']}`{changes}, {rendered['date']}"]
    return [
        *kept,
        f"- commit: `{s['commit']}`{dirty}",
        f"- date: {s['date']}",
        *again,
        f"- machine: {s['cpu']}, {s['cores']} cores; {s['os']}",
        f"- Python {s['python']}; {packages}",
        f"- qpsolvers backends: {backends}",
        f"- settings: {st['mode']}, workers {st['workers']}",
        f"- wall time per part: {walls} (total {total:.1f} s)",
    ]


def heading(record: PartRecord, page: Mapping[str, Any]) -> str:
    """A section's heading: the part's title, and where a part is older than the page, the run it comes from.

    Parameters
    ----------
    record : PartRecord
        The part's record.
    page : mapping
        The page's stamp.

    Returns
    -------
    str
        The heading's text (without ``## ``).
    """
    title = record.part.title
    if not _older(record, page):
        return title
    s = record.stamp
    return f"{title} (older than this page: computed at `{s.get('commit')}`, {str(s.get('date', ''))[:10]})"


def render_page(run: ResultsRun) -> str:
    """The page's markdown: the stamp, then one section per part.

    Parameters
    ----------
    run : ResultsRun
        The run's records.

    Returns
    -------
    str
        ``index.md``'s text.
    """
    lines = ["# mpc-track results", "", *_stamp_lines(run.stamp, run.records), ""]
    if run.stamp["settings"]["mode"] == "quick":
        lines += [
            "*Quick run: a small version of every table (few seeds, short runs), to check that everything "
            "runs; its numbers are not the published ones.*",
            "",
        ]
    quick = " --quick" if run.stamp["settings"]["mode"] == "quick" else ""
    for r in run.records:
        lines += [
            f'<a id="{r.part.name}"></a>',  # a stable anchor: the heading changes when the part is older
            "",
            f"## {heading(r, run.stamp)}",
            "",
            f"Reproduce: `python -m lab results --parts {r.part.name}{quick} --out OUT` (from a checkout)",
        ]
        if r.output is not None:
            lines += ["", "Underlying command" + ("s" if len(r.output.commands) > 1 else "") + ":", ""]
            lines += [f"    {c}" for c in r.output.commands]
        lines.append("")
        if r.error is not None:
            lines += [f"**This part failed** after {r.wall_s:.1f} s: `{r.error}`", ""]
            continue
        assert r.output is not None
        for b in r.output.blocks:
            lines += [b.rstrip(), ""]
        for fig in r.output.figures:
            rel = Path(os.path.relpath(fig, run.out)).as_posix()
            lines += [f"![{Path(fig).stem.replace('_', ' ')}]({rel})", ""]
    return "\n".join(lines).rstrip() + "\n"


def results_dict(run: ResultsRun) -> dict[str, Any]:
    """Everything on the page, as ``results.json``'s object.

    Parameters
    ----------
    run : ResultsRun
        The run's records.

    Returns
    -------
    dict
        ``stamp`` and ``parts`` (per part: title, wall time, ok, error, its numbers, and their rendering:
        commands, figures, blocks, snippets; and its stamp), and ``snippets`` (every snippet offered, composed
        ones included).
    """
    out: dict[str, Any] = {}
    for r in run.records:
        o = r.output
        out[r.part.name] = {
            "title": r.part.title,
            "wall_s": r.wall_s,
            "ok": r.ok,
            "error": r.error,
            "data": dict(r.data) if r.data is not None else {},
            "commands": list(o.commands) if o else [],
            "figures": [Path(os.path.relpath(f, run.out)).as_posix() for f in o.figures] if o else [],
            "blocks": list(o.blocks) if o else [],
            "snippets": dict(o.snippets) if o else {},
            "stamp": r.stamp or run.stamp,
        }
    return {"stamp": run.stamp, "parts": out, "snippets": run.snippets()}


# ----------------------------------------------------------------------------- snippets in markdown files
def _markers(name: str) -> re.Pattern[str]:
    n = re.escape(name)
    return re.compile(rf"(<!--\s*results:{n}\s*-->)(.*?)(<!--\s*/results:{n}\s*-->)", re.DOTALL)


#: an opening snippet marker
ANY_MARKER = re.compile(r"<!--\s*results:([\w.-]+)\s*-->")
#: a whole generated block, markers included
GENERATED = re.compile(r"<!--\s*results:([\w.-]+)\s*-->.*?<!--\s*/results:\1\s*-->", re.DOTALL)


def doc_pages(root: str | Path) -> list[Path]:
    """The markdown files ``--docs`` fills: ``README.md`` and every page under ``docs/`` but the results page's.

    Parameters
    ----------
    root : str or Path
        The checkout.

    Returns
    -------
    list of Path
        The files that exist, README first.
    """
    r = Path(root)
    pages = [r / "README.md"] if (r / "README.md").is_file() else []
    docs = r / "docs"
    pages += sorted(p for p in docs.rglob("*.md") if "results" not in p.relative_to(docs).parts[:1])
    return pages


def check_markdown_file(path: str | Path, flag: str = "--readme") -> Path:
    """A markdown file whose markers to fill: an existing text file this process can read and replace, checked
    before any run.

    Parameters
    ----------
    path : str or Path
        The file.
    flag : str
        The flag that named it (for the message).

    Returns
    -------
    Path
        The path.

    Raises
    ------
    ResultsError
        When it is missing, not a file, or its folder is not writable (the replacement is atomic).
    """
    p = Path(path)
    if not p.is_file():
        raise ResultsError(f"{flag} {p}: no such file; give the markdown file whose markers to fill")
    if not os.access(p, os.R_OK) or not os.access(p.parent, os.W_OK | os.X_OK):
        raise ResultsError(f"{flag} {p}: cannot read it or write in its folder")
    return p


def replace_snippets(path: str | Path, offered: Mapping[str, str]) -> list[str]:
    """Replace the text between each snippet's markers in ``path`` (atomically, only if it changes); where the
    opening marker is indented (inside a list item), the snippet's lines and the closing marker are too.

    Parameters
    ----------
    path : str or Path
        The markdown file.
    offered : mapping
        Snippet name -> markdown.

    Returns
    -------
    list of str
        One line per snippet replaced and per marker left alone (markers with no snippet on the page); a
        file without markers says so in one line.
    """
    p = Path(path)
    text = p.read_text(encoding="utf-8")
    new, notes = text, []
    present = list(dict.fromkeys(ANY_MARKER.findall(text)))
    for name, snippet in offered.items():
        pattern = _markers(name)
        if not pattern.search(new):
            continue
        body = snippet.strip()

        def fill(m: re.Match[str], body: str = body) -> str:  # the markers kept, the text between replaced
            line = m.string[m.string.rfind("\n", 0, m.start()) + 1 : m.start()]
            pad = line if not line.strip() else ""  # a marker indented (in a list item): the body is too
            text = "\n".join(pad + row if row else row for row in body.splitlines())
            return f"{m.group(1)}\n{text}\n{pad}{m.group(3)}"

        new, count = pattern.subn(fill, new)
        notes.append(f"{p}: results:{name} replaced ({count} place{'s' if count > 1 else ''})")
    for name in present:
        if name not in offered:
            notes.append(f"{p}: markers results:{name} have no snippet on this page (its part is absent); unchanged")
    if not present:
        notes.append(f"{p}: no <!-- results:NAME --> markers; unchanged")
    if new != text:
        atomic_write_text(p, new)
    return notes


__all__ = [
    "ANY_MARKER",
    "GENERATED",
    "PartRecord",
    "ResultsError",
    "ResultsRun",
    "check_markdown_file",
    "doc_pages",
    "render_only",
    "render_page",
    "replace_snippets",
    "results_dict",
    "run_results",
]
