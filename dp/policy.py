"""Solved policies: build-and-solve, save/load as ``.npz`` (no pickle), and a cache of solves.

File format (``FORMAT_VERSION`` 3), every entry a plain numpy array (strings as 0-d unicode):

    kind              "mpc-track-gpi-policy"
    format_version    3
    fingerprint       policy_fingerprint() of the scenario (and horizon) it was solved for
    scenario          the scenario as JSON (for information; the fingerprint decides)
    horizon           Horizon as JSON: {"stages": P or N, "periodic": true | false}
    grid              GridSpec as JSON
    model             ModelOptions as JSON (gamma, penalties, noise cutoff)
    solve             the solve's summary as JSON (method, iterations, residuals, ...)
    value             float32 (P, n_theta, n_x, n_y), or (N + 1, ...) on a finite horizon
    policy            uint8 (up to 256 controls) or uint16 (P, n_theta, n_x, n_y), or (N, ...); control index
                      (w fastest)

and, optionally, per look-ahead ``H`` the shield's failure probability (:mod:`dp.safety`; a file without
them is read as before and its ``F`` solved on demand):

    risk_H            float32, the shape of ``value``: F for look-ahead H, the least failure probability in [0, 1]
    risk_H_info       RiskTable's description as JSON (look-ahead H, discount, tolerance, the solve's summary)

Version 3 stores the control in the smallest unsigned integer that holds the control count (version 2: always
uint16), and its policies were solved with the analytic collision term of :mod:`dp.collision` (version 2's with
a raster of the workspace).  Versions 1 (periodic only, no ``horizon``) and 2 are refused with a message to
solve again; the cache's key holds the version, so a cached solve of another version is solved again.
:func:`load_policy` reads a file with ``allow_pickle=False`` and raises :class:`PolicyFileError`
for a missing, truncated or foreign file, another format version, arrays that do not match the
grid and horizon, or, when a scenario is given, another horizon or another scenario's fingerprint.

Cache
-----
``cached_solve`` keeps solves under ``$MPC_TRACK_CACHE`` (default ``$XDG_CACHE_HOME/mpc-track``
or ``~/.cache/mpc-track``) in ``gpi-<fingerprint>-<key>.npz``, the key hashing the grid, the
model options, the tolerance and the format version, so ``run --solver gpi`` without a policy
solves once per scenario and grid and reuses the file afterwards.  Writes are atomic
(temporary file, then rename); an unreadable cache entry is solved again and replaced.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import resource
import sys
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mpc.errors import PolicyFileError
from mpc.io import atomic_write
from mpc.scenario import Scenario

from .collision import mover_period
from .grid import GridSpec
from .model import GridMDP, Horizon, ModelOptions, horizon_of, horizon_reason
from .size import control_dtype, solve_size
from .solvers import SolveResult, solve

FORMAT_VERSION = 3
KIND = "mpc-track-gpi-policy"
_KEYS = ("kind", "format_version", "fingerprint", "scenario", "horizon", "grid", "model", "solve", "value", "policy")


#: scenario keys a grid policy does not depend on (the run's start and name, the MPC's horizon and
#: discount: GPI has its own gamma in ModelOptions, and the pedestrians, which no policy solved in advance
#: can know); the run's length matters only through the horizon, which the fingerprint adds (the
#: scheduled movers are part of the problem: they are in the fingerprint)
POLICY_INDEPENDENT_KEYS = ("name", "steps", "start", "cost.horizon", "cost.gamma", "crowd")


def policy_fingerprint(scenario: Scenario, horizon: Horizon | None = None) -> str:
    """The fingerprint a policy file is checked against: the scenario's problem and the horizon."""
    horizon = horizon or horizon_of(scenario)
    key = scenario.fingerprint(exclude=POLICY_INDEPENDENT_KEYS) + json.dumps(horizon.to_dict(), sort_keys=True)
    return hashlib.sha256(key.encode()).hexdigest()[:16]


@dataclass
class RiskTable:
    """The failure probability ``F`` of :mod:`dp.safety` on a policy's grid, and how it was solved."""

    value: np.ndarray  # float32, the shape of Policy.value
    horizon: int  # H, the shield's look-ahead (mean steps)
    gamma: float  # 1 - 1/H
    tol: float  # the solve's guaranteed sup-norm accuracy
    version: int = 1  # dp.safety.RISK_VERSION it was solved with
    info: dict[str, Any] = field(default_factory=dict)  # sweeps, error bound, build/solve times, memory

    def describe(self) -> dict[str, Any]:
        return {
            "horizon": self.horizon,
            "gamma": self.gamma,
            "tol": self.tol,
            "version": self.version,
            "info": self.info,
        }


@dataclass
class Policy:
    """A solved policy and what it was solved for."""

    fingerprint: str
    grid: GridSpec
    model: ModelOptions
    value: np.ndarray  # (n_values, n_theta, n_x, n_y)
    policy: np.ndarray  # (n_stages, n_theta, n_x, n_y) control indices
    horizon: Horizon
    info: dict[str, Any] = field(default_factory=dict)  # solve summary, build/solve times, memory
    scenario_json: str = ""
    risks: dict[int, RiskTable] = field(default_factory=dict)  # the shield's F by look-ahead H (dp.safety)

    @property
    def gamma(self) -> float:
        return self.model.gamma

    def check_scenario(self, scenario: Scenario, source: str = "policy") -> None:
        """Refuse a scenario that needs another horizon, or whose problem differs.

        A periodic policy serves a run of any length on its reference (it is the infinite-horizon
        policy); a finite-horizon policy serves runs of exactly its ``N`` steps.
        """
        needed = horizon_of(scenario)
        period = mover_period(scenario)  # the reference's, where every mover repeats with it
        if needed != self.horizon and not (self.horizon.periodic and period == self.horizon.stages):
            raise PolicyFileError(
                f"{source} was solved for {self.horizon.describe()}, but this scenario "
                f"({scenario.steps} steps) needs {needed.describe()}{horizon_reason(scenario)}; solve it for this "
                "scenario "
                f"with 'mpc-track gpi solve --scenario ... --out FILE.npz'"
            )
        fp = policy_fingerprint(scenario, self.horizon)
        if fp != self.fingerprint:
            raise PolicyFileError(
                f"{source} was solved for another scenario (fingerprint {self.fingerprint}, "
                f"this scenario is {fp}); solve it for this scenario with "
                f"'mpc-track gpi solve --scenario ... --out FILE.npz'"
            )


def peak_memory_mb() -> float:
    """Peak resident memory of this process so far (MiB; ``ru_maxrss`` is KiB on Linux)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def solve_policy(
    scenario: Scenario,
    grid: GridSpec,
    model: ModelOptions | None = None,
    *,
    method: str = "gpi",
    tol: float = 1e-2,
    max_iter: int = 200,
    eval_sweeps: int = 5,
    progress: bool | None = False,
    threads: int | None = None,
) -> tuple[Policy, SolveResult]:
    """Build the grid MDP of the scenario's horizon and solve it.

    The horizon is the scenario's (:func:`dp.model.horizon_of`): periodic where the reference
    repeats and the run lasts at least one period, else the run's finite horizon.

    Parameters
    ----------
    scenario
        The problem.
    grid
        The state and control grids (:func:`dp.grid.preset` gives the presets).
    model
        Discount, penalties, collision model and noise cutoff; ``None``: the defaults.
    method
        ``vi``, ``pi`` or ``gpi`` (:func:`dp.solvers.solve`).
    tol
        The guaranteed sup-norm accuracy of the value.
    max_iter
        The most improvement sweeps.
    eval_sweeps
        ``gpi``: fixed-policy sweeps per improvement.
    progress
        Show a progress bar (None: when stderr is a terminal).
    threads
        Threads a stage's backup is split over (None: :func:`dp.kernels.default_threads`).

    Returns
    -------
    tuple[Policy, SolveResult]
        The policy (value as float32, controls as the smallest unsigned integer that holds them, and the
        solve's figures in ``info``) and the solver's full result.

    Raises
    ------
    GridError
        A grid or model that cannot make an MDP for this scenario.
    """
    model = model or ModelOptions()
    t0 = time.perf_counter()
    mdp = GridMDP(scenario, grid, model, threads=threads).prepare()
    build_s = time.perf_counter() - t0
    res = solve(mdp, method, tol=tol, max_iter=max_iter, eval_sweeps=eval_sweeps, progress=progress)
    mdp.threads.close()
    info = {
        **res.summary(),
        "states": mdp.n_states,
        "controls": mdp.n_controls,
        "build_s": build_s,
        "peak_memory_mb": peak_memory_mb(),
        "horizon": mdp.horizon.to_dict(),
    }
    pol = Policy(
        fingerprint=policy_fingerprint(scenario, mdp.horizon),
        grid=grid,
        model=model,
        value=res.value.astype(np.float32, copy=False),
        policy=res.policy.astype(control_dtype(grid.n_controls), copy=False),
        horizon=mdp.horizon,
        info=info,
        scenario_json=json.dumps(scenario.to_dict(), sort_keys=True),
    )
    return pol, res


# ----------------------------------------------------------------------------- files
def save_policy(policy: Policy, path: str | Path) -> Path:
    """Write ``policy`` to ``path`` in the policy file format (module docstring), atomically.

    Parameters
    ----------
    policy
        The solved policy.
    path
        The ``.npz`` file; its folder is made if needed.

    Returns
    -------
    pathlib.Path
        The file written.
    """
    arrays: dict[str, Any] = {
        "kind": np.array(KIND),
        "format_version": np.array(FORMAT_VERSION),
        "fingerprint": np.array(policy.fingerprint),
        "scenario": np.array(policy.scenario_json),
        "horizon": np.array(json.dumps(policy.horizon.to_dict(), sort_keys=True)),
        "grid": np.array(json.dumps(policy.grid.to_dict(), sort_keys=True)),
        "model": np.array(json.dumps(policy.model.to_dict(), sort_keys=True)),
        "solve": np.array(json.dumps(policy.info, sort_keys=True, default=float)),
        "value": np.asarray(policy.value, dtype=np.float32),
        "policy": np.asarray(policy.policy, dtype=control_dtype(policy.grid.n_controls)),
    }
    for H, table in sorted(policy.risks.items()):
        arrays[f"risk_{int(H)}"] = np.asarray(table.value, dtype=np.float32)
        arrays[f"risk_{int(H)}_info"] = np.array(json.dumps(table.describe(), sort_keys=True, default=float))

    return atomic_write(path, lambda tmp: write_npz(tmp, arrays))  # makes the folder, a temporary file, renames it


#: entries a policy file stores without compression: float32 tables, which deflate to about 85 % at a cost of
#: 0.2 s a million states (the warehouse's 40 M: 35 s against 1 s stored)
STORED = ("value", "risk_")


def write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """``numpy.savez`` of ``arrays`` to ``path`` (read back by ``numpy.load``), with each float table stored as it
    is and every other entry deflated at level 1 (the control indices shrink about fourfold); the arrays are
    written in chunks, never copied whole."""
    with zipfile.ZipFile(path, "w", allowZip64=True) as zf:
        for name, arr in arrays.items():
            stored = name.startswith(STORED) and not name.endswith("_info")
            zf.compression = zipfile.ZIP_STORED if stored else zipfile.ZIP_DEFLATED  # the next entry's
            zf.compresslevel = None if stored else 1
            with zf.open(name + ".npy", "w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, np.asarray(arr), allow_pickle=False)


def load_policy(path: str | Path, scenario: Scenario | None = None) -> Policy:
    """Read a policy file (no pickle), checking it as it is read.

    Parameters
    ----------
    path
        The ``.npz`` file.
    scenario
        If given, the scenario the policy must serve: a policy solved for another problem (by the
        fingerprint) or another horizon is refused.

    Returns
    -------
    Policy
        The policy.

    Raises
    ------
    PolicyFileError
        A missing, truncated or foreign file, another format version, arrays that do not match the
        grid and horizon, or (with ``scenario``) a policy for another scenario or horizon.
    """
    path = Path(path)
    if not path.is_file():
        raise PolicyFileError(f"policy file {path} does not exist")
    try:
        with np.load(path, allow_pickle=False) as z:
            if "kind" not in z.files or str(z["kind"]) != KIND:
                raise PolicyFileError(
                    f"{path} is not a GPI policy file" + (f" (kind {str(z['kind'])!r})" if "kind" in z.files else "")
                )
            version = int(z["format_version"]) if "format_version" in z.files else -1
            if version != FORMAT_VERSION:
                raise PolicyFileError(
                    f"{path} has policy format version {version}; this version reads "
                    f"{FORMAT_VERSION} (the analytic collision term, compact controls). Solve it again with "
                    f"'mpc-track gpi solve'"
                )
            missing = [k for k in _KEYS if k not in z.files]
            if missing:
                raise PolicyFileError(f"{path} is not a GPI policy file (missing {', '.join(missing)})")
            d = {k: z[k] for k in _KEYS}
            risks = {k: (z[k], z[f"{k}_info"]) for k in z.files if k.startswith("risk_") and f"{k}_info" in z.files}
    except PolicyFileError:
        raise
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError) as exc:
        raise PolicyFileError(
            f"{path} is truncated or not a GPI policy file ({type(exc).__name__}: {exc}); "
            f"solve it again with 'mpc-track gpi solve'"
        ) from None
    try:
        grid = GridSpec.from_dict(json.loads(str(d["grid"])))
        model = ModelOptions(**json.loads(str(d["model"])))
        horizon = Horizon(**json.loads(str(d["horizon"])))
        info = json.loads(str(d["solve"]))
    except (ValueError, TypeError) as exc:
        raise PolicyFileError(f"{path}: unreadable grid, model or horizon description ({exc})") from None
    value, pol = d["value"], d["policy"]
    if value.shape != (horizon.n_values,) + grid.stage_shape or pol.shape != (horizon.stages,) + grid.stage_shape:
        raise PolicyFileError(
            f"{path}: arrays {value.shape} / {pol.shape} do not match the grid {grid.stage_shape} "
            f"and {horizon.describe()}"
        )
    if pol.size and int(pol.max()) >= grid.n_controls:
        raise PolicyFileError(f"{path}: control indices exceed the grid's {grid.n_controls} controls")
    if not np.all(np.isfinite(value)):
        raise PolicyFileError(f"{path}: the value array holds non-finite numbers")
    policy = Policy(
        fingerprint=str(d["fingerprint"]),
        grid=grid,
        model=model,
        value=value,
        policy=pol,
        horizon=horizon,
        info=info,
        scenario_json=str(d["scenario"]),
        risks={t.horizon: t for t in (_risk_table(path, name, *arrays, value.shape) for name, arrays in risks.items())},
    )
    if scenario is not None:
        policy.check_scenario(scenario, source=str(path))
    return policy


def _risk_table(path: Path, name: str, F: np.ndarray, info: np.ndarray, shape: tuple[int, ...]) -> RiskTable:
    """An optional ``risk_H`` array of a policy file, checked: the shape of ``value``, finite, in ``[0, 1]``."""
    try:
        meta = json.loads(str(info))
        table = RiskTable(
            value=F,
            horizon=int(meta["horizon"]),
            gamma=float(meta["gamma"]),
            tol=float(meta["tol"]),
            version=int(meta.get("version", 0)),
            info=dict(meta.get("info", {})),
        )
    except (ValueError, TypeError, KeyError) as exc:
        raise PolicyFileError(f"{path}: unreadable {name} description ({exc}); solve the policy again") from None
    if F.shape != shape or not np.all(np.isfinite(F)) or F.size and not (F.min() >= 0.0 and F.max() <= 1.0 + 1e-6):
        raise PolicyFileError(f"{path}: its {name} array is not a probability of the value's shape {shape}")
    if name != f"risk_{table.horizon}":
        raise PolicyFileError(f"{path}: {name} describes the look-ahead {table.horizon}")
    return table


# ----------------------------------------------------------------------------- the cache
def cache_dir() -> Path:
    """The cache's folder: ``$MPC_TRACK_CACHE``, else ``$XDG_CACHE_HOME/mpc-track``, else ``~/.cache/mpc-track``."""
    env = os.environ.get("MPC_TRACK_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "mpc-track"


def cache_path(scenario: Scenario, grid: GridSpec, model: ModelOptions, tol: float) -> Path:
    """The cache file of a solve: ``gpi-<policy fingerprint>-<hash of grid, model, tol, format>.npz``."""
    key = json.dumps(
        {"grid": grid.to_dict(), "model": model.to_dict(), "tol": float(tol), "format_version": FORMAT_VERSION},
        sort_keys=True,
    )
    h = hashlib.sha256(key.encode()).hexdigest()[:12]
    return cache_dir() / f"gpi-{policy_fingerprint(scenario)}-{h}.npz"


def cached_solve(
    scenario: Scenario,
    grid: GridSpec,
    model: ModelOptions | None = None,
    *,
    method: str = "gpi",
    tol: float = 1e-2,
    progress: bool | None = False,
    use_cache: bool = True,
) -> tuple[Policy, bool]:
    """A solved policy for this scenario and grid, from the cache if it is there, else solved and stored.

    An unreadable cache entry is solved again and replaced; a cache that cannot be written is not
    an error (the solve is still returned).

    Parameters
    ----------
    scenario
        The problem.
    grid
        The state and control grids.
    model
        Discount, penalties, collision model and noise cutoff; ``None``: the defaults.
    method
        ``vi``, ``pi`` or ``gpi``, where a solve is needed.
    tol
        The value's guaranteed accuracy; part of the cache key.
    progress
        Where a solve is needed, print its size (states, memory) to stderr before it starts and show a progress
        bar while it runs; None: when stderr is a terminal.
    use_cache
        ``False`` solves without reading or writing the cache.

    Returns
    -------
    tuple[Policy, bool]
        The policy, and whether it came from the cache.
    """
    model = model or ModelOptions()
    path = cache_path(scenario, grid, model, tol)
    if use_cache and path.is_file():
        try:
            return load_policy(path, scenario), True
        except PolicyFileError:
            pass  # a broken entry is solved again and replaced
    if progress or (progress is None and sys.stderr.isatty()):
        size = solve_size(grid, horizon_of(scenario))
        where = f"; kept in {path} for the next run" if use_cache else ""
        print(f"gpi: solving the policy of '{scenario.name}': {size.describe()}{where}", file=sys.stderr, flush=True)
    policy, _ = solve_policy(scenario, grid, model, method=method, tol=tol, progress=progress)
    if use_cache:
        with contextlib.suppress(OSError):  # a read-only cache is not an error; the solve is still used
            save_policy(policy, path)
    return policy, False
