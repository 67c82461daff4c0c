"""The size of a GPI solve before it starts: states, memory, and whether it fits this machine.

A solve keeps, per state (``n_values`` stages of ``n_theta n_x n_y`` nodes), the value in float32 (4 bytes) and,
per decision state, the greedy control as the smallest unsigned integer that holds the control count (1 byte up
to 256 controls); a finite horizon streams its stages and keeps nothing else that grows with them.  The periodic
problem keeps two more value arrays (the sweep's copy and its start) and, where they fit, every stage's
:class:`dp.model.StageData` (``F`` on the slabs dominates: ``4 n_v`` bytes a state).  The controllers read the
value through the blurred tables ``W = B V`` in float32 (4 bytes a state, besides the value and the controls
they load: 9 in all; the shield's ``F`` and ``B F`` 8 more).  :class:`SolveSize` adds these up;
:func:`check_size` refuses a scenario whose solve or run would not fit in the memory this machine has
available, before anything is built, with the estimate and what to change.

``$MPC_TRACK_MEMORY`` (bytes, or with a ``K``, ``M``, ``G`` suffix) sets the memory available instead of the
machine's ``MemAvailable``.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from mpc.errors import GridError

if TYPE_CHECKING:
    from mpc.scenario import Scenario

    from .grid import GridSpec


class Horizon(Protocol):
    """What the estimate reads of a :class:`dp.model.Horizon` (which imports this module)."""

    @property
    def stages(self) -> int: ...

    @property
    def periodic(self) -> bool: ...

    @property
    def n_values(self) -> int: ...


#: what a process holds before a solve (numpy, scipy, numba, the compiled kernels), MiB: measured 150-190
BASE_MIB = 200.0
#: the periodic problem keeps every stage's StageData (dp.model) when they take at most this much memory, bytes
STAGE_CACHE_BYTES = 512 * 2**20


def control_dtype(n_controls: int) -> np.dtype:
    """The smallest unsigned integer type that holds control indices ``0 .. n_controls - 1``."""
    return np.dtype(np.uint8 if n_controls <= 256 else np.uint16)


@dataclass(frozen=True)
class SolveSize:
    """The sizes of a solve and of the tables the controllers build from it (bytes)."""

    stages: int
    n_values: int
    nodes: int  # a stage's grid nodes
    controls: int
    periodic: bool
    solve_bytes: int  # the solve's peak beyond the process's base
    tables_bytes: int  # what a guided run holds: the policy, its W tables
    shield_bytes: int  # what the shield adds: F and its B F tables

    @property
    def states(self) -> int:
        return self.n_values * self.nodes

    @property
    def bytes_per_state(self) -> float:
        return self.solve_bytes / self.states

    def describe(self) -> str:
        """One line: states, stages and controls, and the memory of the solve and of a guided run."""
        last = "" if self.periodic else ", the last terminal"
        return (
            f"{self.states:,} states ({self.n_values:,} stages x {self.nodes:,} nodes{last}) x {self.controls} "
            f"controls; the solve needs about {_gib(self.solve_bytes + BASE_MIB * 2**20)}, a guided run's tables "
            f"{_gib(self.tables_bytes)} (+{_gib(self.shield_bytes)} with shield=dp)"
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "states": self.states,
            "stages": self.stages,
            "nodes": self.nodes,
            "controls": self.controls,
            "periodic": self.periodic,
            "solve_mib": (self.solve_bytes + BASE_MIB * 2**20) / 2**20,
            "tables_mib": self.tables_bytes / 2**20,
            "shield_mib": self.shield_bytes / 2**20,
        }


def _gib(b: float) -> str:
    return f"{b / 2**30:.2f} GiB" if b >= 2**30 else f"{b / 2**20:.0f} MiB"


def solve_size(grid: GridSpec, horizon: Horizon) -> SolveSize:
    """The :class:`SolveSize` of a grid and horizon (the module docstring's accounting).

    Parameters
    ----------
    grid : GridSpec
        The state and control grids.
    horizon : Horizon
        The stages (:func:`dp.model.horizon_of` of the scenario).

    Returns
    -------
    SolveSize
        States, stages and controls, and the bytes of the solve, of a guided run's tables and of the shield's.
    """
    nth, nx, ny = grid.stage_shape
    nodes = nth * nx * ny
    nv, nc = grid.n_v, grid.n_controls
    n_values, S = horizon.n_values, horizon.stages
    pol = control_dtype(nc).itemsize
    # StageData: F on the slabs (float32), then per axis cells (int32), weights and exit costs (float64)
    stage = 4 * nv * nodes + 20 * nth * nv * (nx + ny) + 8 * nth * grid.n_w
    work = 2 * stage + 16 * nodes  # one stage's data being made, the blurred value and the kernels' scratch
    outputs = n_values * nodes * 4 + S * nodes * pol
    if horizon.periodic:
        cache = stage * S if stage * S <= STAGE_CACHE_BYTES else 0
        solve = outputs + n_values * nodes * (4 + 4) + S * nodes * pol + cache + work
    else:
        solve = outputs + work
    tables = n_values * nodes * (4 + 4) + S * nodes * pol
    return SolveSize(S, n_values, nodes, nc, horizon.periodic, int(solve), int(tables), int(n_values * nodes * 8))


def available_memory() -> int | None:
    """Bytes this process may still use: ``$MPC_TRACK_MEMORY`` if set, else the machine's ``MemAvailable``
    (None where it cannot be read)."""
    env = os.environ.get("MPC_TRACK_MEMORY", "").strip()
    if env:
        m = re.fullmatch(r"(\d+(?:\.\d+)?)\s*([KMGT]?)(?:i?B)?", env, flags=re.IGNORECASE)
        if not m:
            raise GridError(f"MPC_TRACK_MEMORY: not a size, got {env!r}; give bytes or a number with K, M, G or T")
        scale = {"": 1, "K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40}[m.group(2).upper()]
        return int(float(m.group(1)) * scale)
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def check_size(scenario: Scenario, grid: GridSpec, horizon: Horizon, shield: bool = False) -> SolveSize:
    """The solve's :class:`SolveSize`, refused where it does not fit.

    The need is the larger of the solve's peak and a guided run's tables (with ``shield``, and the shield's),
    each with the process's base (:data:`BASE_MIB`); it is compared with :func:`available_memory`.

    Parameters
    ----------
    scenario : Scenario
        The problem (its name is in the message).
    grid : GridSpec
        The grids.
    horizon : Horizon
        The stages.
    shield : bool
        Count the shield's tables too.

    Returns
    -------
    SolveSize
        The estimate, where it fits.

    Raises
    ------
    GridError
        One line: the estimate, the memory available, and what to change (a shorter run, a coarser grid).
    """
    size = solve_size(grid, horizon)
    need = size.solve_bytes + BASE_MIB * 2**20
    need = max(need, size.tables_bytes + (size.shield_bytes if shield else 0) + BASE_MIB * 2**20)
    have = available_memory()
    if have is not None and need > have:
        shorter = ""
        if not horizon.periodic:
            fit = max(1, math.floor(horizon.stages * (have - BASE_MIB * 2**20) / max(need - BASE_MIB * 2**20, 1)))
            shorter = f"shorten the run (steps, about {fit:,} would fit), "
        raise GridError(
            f"the GPI policy of '{scenario.name}' is too large for this machine: {size.describe()}, but "
            f"{_gib(have)} is available; {shorter}use a coarser grid (preset=compact or smaller n_x, n_y, "
            f"n_theta, n_far), or a machine with more memory"
        )
    return size
