"""Run the parts and write the page: ``out/index.md`` and ``out/results.json``, and README snippets.

:func:`run_results` runs each selected part in page order (a part that raises is reported in
its own section and the others still run), then writes the page and the JSON atomically
(:mod:`mpc.io`).  :func:`replace_snippets` rewrites the text between ``<!-- results:NAME -->``
and ``<!-- /results:NAME -->`` markers of a file with the snippets the run offers.
"""

from __future__ import annotations

import os
import re
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..io import atomic_write_text, to_json
from .core import Context, Part, PartOutput, ResultsError, parts, snippets
from .stamp import stamp as make_stamp


@dataclass
class PartRecord:
    """One part's outcome in a run: its output, or the error it raised, and where and when it ran."""

    part: Part
    wall_s: float
    output: PartOutput | None = None
    error: str | None = None
    stamp: dict[str, Any] = field(default_factory=dict)  #: the stamp of the run that made it (kept parts: theirs)

    @property
    def ok(self) -> bool:
        return self.error is None


@dataclass
class ResultsRun:
    """What :func:`run_results` did."""

    out: Path
    stamp: dict[str, Any]
    records: list[PartRecord] = field(default_factory=list)
    files: dict[str, Path] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """Every part ran without an error."""
        return all(r.ok for r in self.records)

    def snippets(self) -> dict[str, str]:
        """The README snippets of the parts that ran: each part's own, then the composed ones.

        Returns
        -------
        dict
            Snippet name -> markdown (a composed snippet only when all its parts ran without an error).
        """
        done = {r.part.name: r.output for r in self.records if r.output is not None}
        out: dict[str, str] = {}
        for output in done.values():
            out.update(output.snippets)
        for s in snippets():
            if all(name in done for name in s.parts):
                out[s.name] = s.build({name: done[name] for name in s.parts if done[name] is not None})
        return out


def _kept_records(out: Path, keep: Sequence[Part], mode: str) -> dict[str, PartRecord]:
    """The records of ``keep`` as an earlier run of the same mode wrote them to ``out/results.json``."""
    import json

    path = out / "results.json"
    if not path.is_file():
        return {}
    try:
        old = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    if old.get("stamp", {}).get("settings", {}).get("mode") != mode:
        return {}
    records = {}
    for part in keep:
        entry = old.get("parts", {}).get(part.name)
        if entry is None or "blocks" not in entry:
            continue
        output = None
        if entry.get("ok", True):
            output = PartOutput(
                blocks=tuple(entry.get("blocks", ())),
                commands=tuple(entry.get("commands", ())),
                data=entry.get("data", {}),
                figures=tuple(out / f for f in entry.get("figures", ())),
                snippets=entry.get("snippets", {}),
            )
        stamp = entry.get("stamp") or old.get("stamp", {})
        records[part.name] = PartRecord(part, float(entry.get("wall_s", 0.0)), output, entry.get("error"), stamp)
    return records


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def run_results(
    selected: Sequence[Part],
    out: Path,
    *,
    quick: bool = False,
    workers: int = 1,
    on_part: Callable[[PartRecord], None] | None = None,
    keep: Sequence[Part] = (),
) -> ResultsRun:
    """Run ``selected`` in order and write ``out/index.md`` and ``out/results.json``.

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
        Parts not run now whose sections an existing ``out/results.json`` of the same mode (quick or
        full) holds: they stay on the page as they were, with their own stamps (``--parts`` on a page
        made before).  The page lists the parts in page order (the registry's, :func:`parts`).

    Returns
    -------
    ResultsRun
        The records and the files written.
    """
    run = ResultsRun(out=Path(out), stamp=make_stamp(quick, workers))
    base = Context(quick=quick, out=Path(out), workers=workers)
    ran: dict[str, PartRecord] = {}
    for part in selected:
        t0 = time.perf_counter()
        try:
            output = part.run(base.for_part(part.name))
            record = PartRecord(part, time.perf_counter() - t0, output=output, stamp=run.stamp)
        except Exception as exc:  # noqa: BLE001 - one part's failure is reported in its section
            record = PartRecord(part, time.perf_counter() - t0, error=_one_line(exc), stamp=run.stamp)
        ran[part.name] = record
        if on_part is not None:
            on_part(record)
    kept = _kept_records(run.out, keep, "quick" if quick else "full") if keep else {}
    page = {p.name: i for i, p in enumerate(parts())}
    order = sorted(dict.fromkeys([p.name for p in keep] + [p.name for p in selected]), key=lambda n: page.get(n, 1e9))
    run.records = [ran.get(name) or kept[name] for name in order if name in ran or name in kept]
    run.files["index"] = atomic_write_text(run.out / "index.md", render_page(run))
    run.files["json"] = atomic_write_text(run.out / "results.json", to_json(results_dict(run)))
    return run


# ----------------------------------------------------------------------------- the page
def _stamp_lines(s: Mapping[str, Any], records: Sequence[PartRecord]) -> list[str]:
    dirty = {True: " (with uncommitted changes)", False: " (clean tree)", None: ""}[s["dirty"]]
    packages = ", ".join(f"{k} {v or 'not installed'}" for k, v in s["packages"].items())
    backends = ", ".join(f"{k} {v or '?'}" for k, v in s["qpsolvers_backends"].items()) or "none"
    walls = ", ".join(f"{r.part.name} {r.wall_s:.1f} s" for r in records)
    total = sum(r.wall_s for r in records)
    st = s["settings"]
    earlier = [r for r in records if r.stamp and r.stamp.get("date") != s["date"]]
    kept = (
        [
            "- parts kept from earlier runs (their own commit and date): "
            + "; ".join(f"{r.part.name}: `{r.stamp.get('commit')}`, {r.stamp.get('date')}" for r in earlier)
        ]
        if earlier
        else []
    )
    return [
        *kept,
        f"- commit: `{s['commit']}`{dirty}",
        f"- date: {s['date']}",
        f"- machine: {s['cpu']}, {s['cores']} cores; {s['os']}",
        f"- Python {s['python']}; {packages}",
        f"- qpsolvers backends: {backends}",
        f"- settings: {st['mode']}, workers {st['workers']}",
        f"- wall time per part: {walls} (total {total:.1f} s)",
    ]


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
        lines += [f"## {r.part.title}", "", f"Reproduce: `mpc-track results --parts {r.part.name}{quick}`"]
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
    """Everything the run produced, as ``results.json``'s object.

    Parameters
    ----------
    run : ResultsRun
        The run's records.

    Returns
    -------
    dict
        ``stamp`` and ``parts`` (per part: title, wall time, ok, error, commands, figures, data, blocks,
        snippets), and ``snippets`` (every snippet offered, composed ones included).
    """
    parts: dict[str, Any] = {}
    for r in run.records:
        o = r.output
        parts[r.part.name] = {
            "title": r.part.title,
            "wall_s": r.wall_s,
            "ok": r.ok,
            "error": r.error,
            "commands": list(o.commands) if o else [],
            "figures": [Path(os.path.relpath(f, run.out)).as_posix() for f in o.figures] if o else [],
            "data": dict(o.data) if o else {},
            "blocks": list(o.blocks) if o else [],
            "snippets": dict(o.snippets) if o else {},
            "stamp": r.stamp or run.stamp,
        }
    return {"stamp": run.stamp, "parts": parts, "snippets": run.snippets()}


# ----------------------------------------------------------------------------- README snippets
def _markers(name: str) -> re.Pattern[str]:
    n = re.escape(name)
    return re.compile(rf"(<!--\s*results:{n}\s*-->)(.*?)(<!--\s*/results:{n}\s*-->)", re.DOTALL)


_ANY_MARKER = re.compile(r"<!--\s*results:([\w.-]+)\s*-->")


def check_readme(path: str | Path) -> Path:
    """``--readme FILE``: an existing text file this process can read and replace, checked before any run.

    Parameters
    ----------
    path : str or Path
        The file.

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
        raise ResultsError(f"--readme {p}: no such file; give the markdown file whose markers to fill")
    if not os.access(p, os.R_OK) or not os.access(p.parent, os.W_OK | os.X_OK):
        raise ResultsError(f"--readme {p}: cannot read it or write in its folder")
    return p


def replace_snippets(path: str | Path, offered: Mapping[str, str]) -> list[str]:
    """Replace the text between each snippet's markers in ``path`` (atomically, only if it changes).

    Parameters
    ----------
    path : str or Path
        The markdown file.
    offered : mapping
        Snippet name -> markdown.

    Returns
    -------
    list of str
        One line per snippet and per marker left alone: replaced, no markers (unchanged), or markers
        with no snippet in this run (unchanged).
    """
    p = Path(path)
    text = p.read_text(encoding="utf-8")
    new, notes = text, []
    for name, snippet in offered.items():
        pattern = _markers(name)
        if not pattern.search(new):
            notes.append(f"{p}: no <!-- results:{name} --> markers; unchanged there")
            continue
        body = snippet.strip()

        def fill(m: re.Match[str], body: str = body) -> str:  # the markers kept, the text between replaced
            return f"{m.group(1)}\n{body}\n{m.group(3)}"

        new, count = pattern.subn(fill, new)
        notes.append(f"{p}: results:{name} replaced ({count} place{'s' if count > 1 else ''})")
    for name in dict.fromkeys(_ANY_MARKER.findall(text)):
        if name not in offered:
            notes.append(f"{p}: markers results:{name} have no snippet in this run (its part did not run); unchanged")
    if not offered:
        notes.append(f"{p}: the parts run offer no snippets; unchanged")
    if new != text:
        atomic_write_text(p, new)
    return notes


__all__ = [
    "PartRecord",
    "ResultsError",
    "ResultsRun",
    "check_readme",
    "render_page",
    "replace_snippets",
    "results_dict",
    "run_results",
]
