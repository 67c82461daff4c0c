"""Writing a run's outputs: ``summary.json``, ``trajectory.csv`` and the figure, each atomically.

Every file is written to a temporary name in the same folder and then renamed
over its target, so an interrupted run never leaves a truncated file behind.
"""
from __future__ import annotations

import csv
import io
import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from .simulate import RunResult

TRAJECTORY_COLUMNS = ["k", "t", "px", "py", "theta", "rx", "ry", "alpha", "v", "w", "step_ms", "ok",
                      "status", "fallback", "iterations", "clearance"]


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
    return atomic_write(path, lambda p: p.write_text(text))


def to_json(obj: Any) -> str:
    def default(o):
        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
        if isinstance(o, tuple):
            return list(o)
        raise TypeError(f"not JSON serialisable: {type(o).__name__}")
    return json.dumps(obj, indent=2, default=default, allow_nan=True) + "\n"


def trajectory_csv(result: RunResult) -> str:
    sc = result.scenario
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(TRAJECTORY_COLUMNS)
    clearance = sc.clearance(result.states[:, :2])
    for k in range(result.steps + 1):  # output formatting, once per run
        x, r = result.states[k], result.references[k]
        row = [k, f"{k * sc.dt:g}", *(f"{v:.6f}" for v in x), *(f"{v:.6f}" for v in r)]
        if k < result.steps:
            row += [f"{result.controls[k, 0]:.6f}", f"{result.controls[k, 1]:.6f}", f"{result.step_ms[k]:.4f}",
                    int(result.ok[k]), result.status[k], result.fallback[k] or "", int(result.iterations[k])]
        else:
            row += ["", "", "", "", "", "", ""]
        row.append(f"{clearance[k]:.6f}")
        w.writerow(row)
    return buf.getvalue()


def write_run(result: RunResult, out_dir: str | Path, plot: bool = True) -> dict[str, Path]:
    """Write ``summary.json``, ``trajectory.csv`` and (``plot``) ``trajectory.png`` into ``out_dir``."""
    out = Path(out_dir)
    files = {"summary": atomic_write_text(out / "summary.json", to_json(result.summary())),
             "trajectory": atomic_write_text(out / "trajectory.csv", trajectory_csv(result))}
    if plot:
        from .plots import plot_trajectory
        files["figure"] = atomic_write(out / "trajectory.png",
                                       lambda p: plot_trajectory(result, p, format="png"))
    return files
