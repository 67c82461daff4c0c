"""The checks behind every frozen dataclass of a scenario: each returns the value converted, or raises
:class:`~mpc.errors.ScenarioError` naming the key and the fix."""

from __future__ import annotations

import difflib
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .errors import ScenarioError


def finite(key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ScenarioError(key, f"must be a number, got {type(value).__name__} {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ScenarioError(key, f"must be finite, got {v}")
    return v


def positive(key: str, value: float) -> float:
    v = finite(key, value)
    if v <= 0:
        raise ScenarioError(key, f"must be > 0, got {v:g}")
    return v


def integer(key: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ScenarioError(key, f"must be an integer, got {type(value).__name__} {value!r}")
    if value < minimum:
        raise ScenarioError(key, f"must be >= {minimum}, got {value}")
    return int(value)


def vector(key: str, value: Any, n: int) -> tuple[float, ...]:
    if isinstance(value, (str, bytes)) or not isinstance(value, (Sequence, np.ndarray)):
        raise ScenarioError(key, f"must be a list of {n} numbers, got {value!r}")
    if len(value) != n:
        raise ScenarioError(key, f"must have {n} entries, got {len(value)}")
    return tuple(finite(f"{key}[{i}]", v) for i, v in enumerate(value))


def interval(key: str, value: Any) -> tuple[float, float]:
    lo, hi = vector(key, value, 2)
    if not lo < hi:
        raise ScenarioError(key, f"must be [low, high] with low < high, got [{lo:g}, {hi:g}]")
    return lo, hi


def spd(key: str, value: Any) -> tuple[tuple[float, float], tuple[float, float]]:
    """A scalar (that multiple of the identity) or a 2x2 symmetric positive definite matrix."""
    if isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool):
        s = finite(key, value)
        m = ((s, 0.0), (0.0, s))
    else:
        if isinstance(value, (str, bytes)) or not isinstance(value, (Sequence, np.ndarray)) or len(value) != 2:
            raise ScenarioError(key, f"must be a number or a 2x2 matrix [[a, b], [b, c]], got {value!r}")
        (a00, a01), (a10, a11) = (vector(f"{key}[{i}]", row, 2) for i, row in enumerate(value))
        m = ((a00, a01), (a10, a11))
    a = np.array(m)
    if abs(a[0, 1] - a[1, 0]) > 1e-12 * max(1.0, abs(a).max()):
        raise ScenarioError(key, f"must be symmetric, got {a.tolist()}")
    eig = np.linalg.eigvalsh(a)
    if eig.min() <= 0:
        raise ScenarioError(
            key,
            f"must be positive definite, got eigenvalues {eig.round(6).tolist()}; "
            "use a positive number or a matrix with positive eigenvalues",
        )
    return m


def check_keys(where: str, given: Mapping, allowed: Sequence[str]) -> None:
    """Every key of ``given`` is one of ``allowed`` (else the closest one is named); ``where``: the keys' prefix."""
    for key in given:
        if key not in allowed:
            hint = difflib.get_close_matches(str(key), allowed, n=1)
            fix = f"; did you mean '{hint[0]}'?" if hint else f"; allowed keys: {', '.join(allowed)}"
            raise ScenarioError(f"{where}{key}", f"unknown key{fix}")


def table(key: str, value: Any) -> Mapping:
    """``value`` is a table (a mapping) of keys."""
    if not isinstance(value, Mapping):
        raise ScenarioError(key, f"must be a table of keys, got {type(value).__name__} {value!r}")
    return value
