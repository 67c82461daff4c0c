"""The stamp at the top of a results page: code, machine, software and settings, so a number can be traced.

Commit: ``git rev-parse --short HEAD`` in the checkout the lab runs from (the lab is not installed: it
lives in the checkout, beside the toolkit's packages), and whether its tree has changes
(``git status --porcelain``); ``unknown`` without git.
"""

from __future__ import annotations

import datetime as _dt
import importlib.metadata
import os
import platform
import subprocess
import sys
from pathlib import Path
from typing import Any

#: the packages whose versions every page records
PACKAGES = ("numpy", "scipy", "casadi", "osqp", "qpsolvers", "cvxpy")

#: the distribution behind each qpsolvers backend name, where the two differ
QPSOLVERS_DISTRIBUTIONS = {
    "proxqp": "proxsuite",
    "highs": "highspy",
    "mosek": "Mosek",
    "gurobi": "gurobipy",
    "qpoases": "qpoases",
    "hpipm": "hpipm_python",
}


def _git(*args: str) -> str | None:
    root = Path(__file__).resolve().parents[2]
    try:
        proc = subprocess.run(["git", *args], cwd=root, capture_output=True, text=True, timeout=20)
    except (OSError, subprocess.SubprocessError):
        return None
    return proc.stdout if proc.returncode == 0 else None


def commit() -> dict[str, Any]:
    """The checkout's commit and whether its tree is dirty.

    Returns
    -------
    dict
        ``{"commit": short hash or "unknown", "dirty": bool or None}``.
    """
    head = _git("rev-parse", "--short", "HEAD")
    if head is None or not head.strip():
        return {"commit": "unknown", "dirty": None}
    status = _git("status", "--porcelain", "--untracked-files=no")
    return {"commit": head.strip(), "dirty": None if status is None else bool(status.strip())}


def now() -> str:
    """The time now, UTC, as the stamp writes it.

    Returns
    -------
    str
        ``YYYY-MM-DD HH:MM:SS UTC``.
    """
    return _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M:%S UTC")


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``, else the platform's word for it).

    Returns
    -------
    str
        The model, or ``unknown``.
    """
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def version(distribution: str) -> str | None:
    """The installed version of ``distribution``, or ``None``.

    Parameters
    ----------
    distribution : str
        A distribution name.

    Returns
    -------
    str or None
        Its version.
    """
    try:
        return importlib.metadata.version(distribution)
    except importlib.metadata.PackageNotFoundError:
        return None


def qpsolvers_backends() -> dict[str, str | None]:
    """Each backend qpsolvers finds installed, with its package's version.

    Returns
    -------
    dict
        ``{backend: version or None}``.
    """
    try:
        import qpsolvers
    except ImportError:
        return {}
    return {b: version(QPSOLVERS_DISTRIBUTIONS.get(b, b)) for b in sorted(qpsolvers.available_solvers)}


def stamp(quick: bool, workers: int) -> dict[str, Any]:
    """Everything a page records about where and how it was made.

    Parameters
    ----------
    quick : bool
        Whether the run is the quick one.
    workers : int
        The worker processes the parts may use.

    Returns
    -------
    dict
        ``commit``, ``dirty``, ``date`` (UTC, ISO 8601), ``cpu``, ``cores``, ``os``, ``python``,
        ``packages``, ``qpsolvers_backends`` and ``settings``.
    """
    return {
        **commit(),
        "date": now(),
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "os": platform.platform(),
        "python": sys.version.split()[0],
        "packages": {p: version(p) for p in PACKAGES},
        "qpsolvers_backends": qpsolvers_backends(),
        "settings": {"mode": "quick" if quick else "full", "workers": workers},
    }
