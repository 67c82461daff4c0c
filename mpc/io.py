"""A run's outputs: ``summary.json``, ``trajectory.csv`` and the figure, each written atomically; and the
reader of a ``trajectory.csv`` (:func:`read_trajectory`).

Every file is written to a temporary name in the same folder and then renamed
over its target, so an interrupted run never leaves a truncated file behind.
"""

from __future__ import annotations

import csv
import io
import json
import os
import tempfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from .simulate import RunResult

#: the columns every trajectory.csv has; the controller's recorded step extras follow them
TRAJECTORY_COLUMNS = [
    "k",
    "t",
    "px",
    "py",
    "theta",
    "rx",
    "ry",
    "alpha",
    "v",
    "w",
    "step_ms",
    "ok",
    "status",
    "fallback",
    "iterations",
    "clearance",
    "failure",
    "cut_by",
]
#: the columns a run among moving agents adds at the end (:func:`trajectory_csv`)
AGENT_COLUMNS = ["agent_gap", "agent_contact"]
#: columns renamed since an earlier release: old name -> new; :func:`read_trajectory` reads a file written by that
#: release under the new names (``homotopy_class`` until 0.2.0)
RENAMED_COLUMNS = {"homotopy_class": "candidate_class"}


def atomic_write(path: str | Path, write: Callable[[Path], object]) -> Path:
    """Call ``write(tmp_path)`` and rename the result to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes it 0600; the result should be an ordinary file
    try:
        write(Path(tmp))
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically."""
    return atomic_write(path, lambda p: p.write_text(text))


def to_json(obj: Any) -> str:
    """Indented JSON text of ``obj``, numpy scalars and arrays and tuples as plain numbers and lists."""

    def default(o):
        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
        if isinstance(o, tuple):
            return list(o)
        raise TypeError(f"not JSON serialisable: {type(o).__name__}")

    return json.dumps(obj, indent=2, default=default, allow_nan=True) + "\n"


def to_toml(data: Mapping[str, Any]) -> str:
    """TOML text of a nested mapping of numbers, strings, booleans and lists (``Scenario.to_dict()``'s shape).

    Scalars and lists first, then one ``[section]`` per nested mapping (one level, as scenarios have);
    lists of mappings are written as arrays of inline tables, floats as ``repr`` (read back exactly).
    """

    def value(v, inline: bool = False) -> str:  # inline: inside an inline table, which TOML keeps on one line
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, np.integer)):
            return str(int(v))
        if isinstance(v, (float, np.floating)):
            f = float(v)
            return ("nan" if f != f else ("inf" if f > 0 else "-inf")) if not np.isfinite(f) else repr(f)
        if isinstance(v, str):
            return json.dumps(v)  # a JSON string is a TOML basic string
        if isinstance(v, Mapping):
            return "{ " + ", ".join(f"{k} = {value(x, True)}" for k, x in v.items()) + " }"
        if isinstance(v, (list, tuple, np.ndarray)):
            items = [value(x, inline) for x in v]
            if not inline and (any(isinstance(x, Mapping) for x in v) or sum(map(len, items)) > 80):
                return "[\n" + "".join(f"  {x},\n" for x in items) + "]"
            return "[" + ", ".join(items) + "]"
        raise TypeError(f"cannot write {type(v).__name__} {v!r} as TOML")

    top = [f"{k} = {value(v)}" for k, v in data.items() if not isinstance(v, Mapping)]
    sections = [
        f"\n[{k}]\n" + "".join(f"{kk} = {value(vv)}\n" for kk, vv in v.items())
        for k, v in data.items()
        if isinstance(v, Mapping)
    ]
    return "\n".join(top) + "\n" + "".join(sections)


def trajectory_csv(result: RunResult) -> str:
    """The ``trajectory.csv`` text: :data:`TRAJECTORY_COLUMNS`, then the controller's recorded extras, then, where
    the scenario has moving agents, :data:`AGENT_COLUMNS`.

    One row per step ``k = 0..N``; the last row holds the final state and its clearance, its
    control and step columns empty.  ``agent_gap`` is step ``k``'s least distance from the robot (on its segment
    to ``x[k+1]``) to the nearest agent's edge over the continuous motion (negative: inside it), ``agent_contact``
    1 where it is negative (:mod:`mpc.agents.track`).
    """
    sc = result.scenario
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    extras = list(result.step_extras)
    agents = result.agents
    gaps = agents.nearest() if agents is not None else None
    w.writerow(TRAJECTORY_COLUMNS + extras + (AGENT_COLUMNS if gaps is not None else []))
    clearance = sc.clearance(result.states[:, :2])
    for k in range(result.steps + 1):  # output formatting, once per run
        x, r = result.states[k], result.references[k]
        row = [k, f"{k * sc.dt:g}", *(f"{v:.6f}" for v in x), *(f"{v:.6f}" for v in r)]
        if k < result.steps:
            row += [
                f"{result.controls[k, 0]:.6f}",
                f"{result.controls[k, 1]:.6f}",
                f"{result.step_ms[k]:.4f}",
                int(result.ok[k]),
                result.status[k],
                result.fallback[k] or "",
                int(result.iterations[k]),
            ]
        else:
            row += ["", "", "", "", "", "", ""]
        row.append(f"{clearance[k]:.6f}")
        if k < result.steps:
            row += [_text(result.failure[k]), _text(result.cut_by[k])]
            row += [_cell(result.step_extras[key][k]) for key in extras]
        else:
            row += [""] * (2 + len(extras))
        if gaps is not None:
            row += [f"{gaps[k]:.6f}", int(gaps[k] < 0)] if k < result.steps else ["", ""]
        w.writerow(row)
    return buf.getvalue()


def write_run(result: RunResult, out_dir: str | Path, plot: bool = True) -> dict[str, Path]:
    """Write a run's files into ``out_dir``, each atomically.

    Parameters
    ----------
    result
        The run.
    out_dir
        The folder (made if needed).
    plot
        Also draw ``trajectory.png``.

    Returns
    -------
    dict
        ``{"summary": path, "trajectory": path, "figure": path}`` (``figure`` with ``plot``).
    """
    out = Path(out_dir)
    files = {
        "summary": atomic_write_text(out / "summary.json", to_json(result.summary())),
        "trajectory": atomic_write_text(out / "trajectory.csv", trajectory_csv(result)),
    }
    if plot:
        from .plots import plot_trajectory

        files["figure"] = atomic_write(out / "trajectory.png", lambda p: plot_trajectory(result, p, format="png"))
    return files


def _text(value: Any) -> str:
    return "" if value is None else str(value)


def _cell(value: Any) -> Any:
    """A step extra as a CSV cell: flags as 0/1, floats to 6 decimals, anything else as it is."""
    if isinstance(value, (bool, np.bool_)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return f"{value:.6f}"
    return value


def read_trajectory(path: str | Path) -> dict[str, list[str]]:
    """A ``trajectory.csv`` as columns of text cells, by name (:data:`RENAMED_COLUMNS` under their new names).

    Parameters
    ----------
    path : str or Path
        The file :func:`write_run` wrote.

    Returns
    -------
    dict of str to list of str
        Column name -> its cells, one per row (``k = 0..N``; the last row's control and step cells empty).
    """
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    header = [RENAMED_COLUMNS.get(name, name) for name in rows[0]]
    return {name: [row[i] for row in rows[1:]] for i, name in enumerate(header)}
