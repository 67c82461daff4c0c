"""Running controller variants over seeds: serially, on local processes or on a Dask cluster.

A *variant* is one controller configuration: a registered solver, its options and a
scenario.  :func:`execute` runs every variant on every seed; the runs of a variant on
seed ``s`` meet the noise ``default_rng(s)`` draws (:func:`mpc.simulate.draw_noise`),
so every variant meets the same disturbances.  The work is cut into jobs of
``(variant, chunk of seeds)``, about two per worker; each job builds its controller
once and reuses it across its seeds (``simulate`` resets it), so the numbers do not
depend on how the runs are spread (only the step times do).

This module also resolves solver specifications and routes options to the solvers
that declare them.  A specification is a comma-separated list of items, each a
registered name, a glob pattern (``qpsolvers:*``) or ``all``, optionally followed by
options in brackets: ``NAME[KEY=VALUE,KEY=VALUE]`` (``ipopt[terminal=gpi]``,
``osqp[candidates=true,risk=0.005]``).  Commas split only outside brackets, braces,
parentheses and quotes, so a value may hold a list or JSON text.  The values are
converted and checked by the solver's own ``Options.build``; the item's text (the
name it expands to, for a pattern) is the variant's label in every table and figure.
"""

from __future__ import annotations

import fnmatch
import importlib.util
import multiprocessing
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import dataclass
from functools import partial
from typing import Any

import numpy as np

from .. import registry
from ..controllers.base import Controller
from ..errors import ExperimentError, OptionError, ScenarioError, UnknownSolverError
from ..progress import progress_bar
from ..scenario import Scenario
from ..simulate import RunResult, simulate

#: seeds run when none are given
DEFAULT_SEEDS = 20
DASK_HINT = "pip install 'dask[distributed]' (or, in the mpc-track checkout, pip install '.[dask]')"


@dataclass(frozen=True)
class Variant:
    """One controller configuration: a registered solver with options on a scenario."""

    label: str
    """Name of the variant in tables and figures (unique within a comparison)."""
    solver: str
    """A registered solver name (``mpc-track solvers``)."""
    scenario: Scenario
    """The scenario it runs on."""
    options: tuple[tuple[str, Any], ...] = ()
    """Controller options, as sorted ``(name, value)`` pairs."""
    params: tuple[tuple[str, Any], ...] = ()
    """The grid values that define it (sweeps), in the grid's order."""


@dataclass(frozen=True)
class RunSettings:
    """How each closed-loop run is simulated."""

    noise: bool = True
    """Apply the scenario's motion noise."""
    max_step_ms: float | None = None
    """A step whose solve takes longer falls back to the previous plan (None: no limit)."""


# ----------------------------------------------------------------------------- building and running
def build(variant: Variant) -> Controller:
    """The variant's controller; a failure to build names the variant and its options."""
    try:
        return registry.make_controller(variant.solver, variant.scenario, **dict(variant.options))
    except (OptionError, ScenarioError, UnknownSolverError):
        raise
    except Exception as exc:
        first = str(exc).strip().splitlines()[-1] if str(exc).strip() else ""
        raise OptionError(
            f"{variant.label}: building '{variant.solver}' with options {dict(variant.options)} "
            f"failed: {type(exc).__name__}: {first}"
        ) from exc


def run_variant(
    variant: Variant,
    seeds: Sequence[int],
    settings: RunSettings = RunSettings(),
    on_run: Callable[[RunResult], None] | None = None,
    controller: Controller | None = None,
) -> list[RunResult]:
    """Build the controller once (unless given) and run it for each seed."""
    controller = controller or build(variant)
    runs = []
    for seed in seeds:
        run = simulate(
            variant.scenario, controller, seed=int(seed), noise=settings.noise, max_step_ms=settings.max_step_ms
        )
        runs.append(run)
        if on_run is not None:
            on_run(run)
    return runs


def _jobs(n_variants: int, seeds: Sequence[int], workers: int) -> list[tuple[int, list[int]]]:
    """(variant index, seed chunk) pairs: about two jobs per worker, one controller build per job."""
    chunks = 1 if workers <= 1 else min(len(seeds), max(1, -(-2 * workers // n_variants)))
    split = [list(map(int, c)) for c in np.array_split(np.asarray(seeds, dtype=int), chunks)]
    return [(i, c) for i in range(n_variants) for c in split if c]


def execute(
    variants: Sequence[Variant],
    seeds: Sequence[int],
    settings: RunSettings = RunSettings(),
    *,
    workers: int = 1,
    dask: str | None = None,
    progress: bool | None = False,
    desc: str = "runs",
) -> dict[str, list[RunResult]]:
    """Run every variant on every seed; runs by label, in seed order.

    ``workers > 1``: that many local processes (``spawn``; CasADi is not fork-safe
    once used).  Serially, every controller is built before the first run, so a bad
    option value fails before anything runs.  ``dask``: a scheduler address (its
    workers need ``mpc-track`` installed), or ``"local"`` for a
    ``distributed.LocalCluster`` of ``workers`` processes.  ``progress``: a bar
    (``None``: on a terminal only).
    """
    if workers < 1:
        raise ExperimentError(f"workers: must be >= 1, got {workers}")
    jobs = _jobs(len(variants), seeds, workers)
    done: dict[int, list[RunResult]] = {}
    with progress_bar(len(variants) * len(seeds), desc, unit="run", enabled=progress) as bar:

        def gather(submit: Callable[..., Any], completed: Callable[..., Any]) -> None:
            futures = {submit(run_variant, variants[i], chunk, settings): j for j, (i, chunk) in enumerate(jobs)}
            for fut in completed(futures):
                done[futures[fut]] = fut.result()
                bar.update(len(done[futures[fut]]))

        if dask is not None:
            with dask_client(dask, workers) as client:
                from distributed import as_completed as dask_completed

                gather(partial(client.submit, pure=False), dask_completed)
        elif workers > 1 and len(jobs) > 1:
            ctx = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=ctx) as pool:
                gather(pool.submit, as_completed)
        else:
            controllers = [build(v) for v in variants]  # every option value is checked before any run
            for j, (i, chunk) in enumerate(jobs):
                done[j] = run_variant(
                    variants[i], chunk, settings, on_run=lambda _: bar.update(1), controller=controllers[i]
                )
    runs: dict[str, list[RunResult]] = {v.label: [] for v in variants}
    for j, (i, _) in enumerate(jobs):
        runs[variants[i].label].extend(done[j])
    return runs


@contextmanager
def dask_client(address: str, workers: int = 1) -> Iterator[Any]:
    """``with dask_client("tcp://host:port" | "local", workers) as client``; closes what it started."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise ImportError(f"Dask is an optional extra: {DASK_HINT}") from None
    cluster = None
    if address == "local":
        cluster = LocalCluster(
            n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=40
        )
        client = Client(cluster)
    else:
        client = Client(address, timeout=30)
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def seed_range(scenario: Scenario, seeds: int | Sequence[int], noise: bool = True) -> list[int]:
    """A count (from the scenario's seed up) or a list, validated; without noise only the first seed."""
    if isinstance(seeds, (int, np.integer)):
        if seeds < 1:
            raise ExperimentError(f"--seeds: must be >= 1, got {seeds}")
        out = list(range(scenario.noise.seed, scenario.noise.seed + int(seeds)))
    else:
        out = [int(s) for s in seeds]
        if not out or min(out) < 0:
            raise ExperimentError(f"seeds: need at least one seed, all >= 0, got {out}")
    return out if noise else out[:1]  # every seed is the same noise-free run


# ----------------------------------------------------------------------------- solvers and their options
def buildable(entry: registry.SolverEntry) -> bool:
    """The entry's requirements import and its controller module exists."""
    return entry.available and importlib.util.find_spec(entry.target.split(":")[0]) is not None


def _registered() -> str:
    return ", ".join(e.name for e in registry.entries())


@dataclass(frozen=True)
class SolverSpec:
    """One item of a solver specification: a registered solver with the options the item fixes."""

    label: str
    """The item's text (``ipopt[terminal=gpi]``): its name in tables, figures and JSON."""
    solver: str
    """The registered solver name."""
    options: tuple[tuple[str, Any], ...] = ()
    """The bracketed options, converted by the solver's ``Options.build``, as sorted pairs."""


_OPEN, _CLOSE = "([{", ")]}"


def split_top(text: str, sep: str = ",") -> list[str]:
    """``text`` split at ``sep`` outside brackets, braces, parentheses and quotes (items stripped)."""
    items: list[str] = []
    depth: list[str] = []
    cur: list[str] = []
    quote = ""
    for ch in text:
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch in _OPEN:
            depth.append(_CLOSE[_OPEN.index(ch)])
        elif ch in _CLOSE:
            if not depth or depth.pop() != ch:
                raise OptionError(f"solvers {text!r}: unbalanced {ch!r}")
        elif ch == sep and not depth:
            items.append("".join(cur).strip())
            cur = []
            continue
        cur.append(ch)
    if depth or quote:
        opener = quote or _OPEN[_CLOSE.index(depth[-1])]
        raise OptionError(f"solvers {text!r}: unclosed {opener!r}")
    items.append("".join(cur).strip())
    return items


def _split_item(item: str) -> tuple[str, str | None]:
    """``NAME[OPTIONS]`` -> ``(NAME, OPTIONS)``; a trailing ``[...]`` without ``=`` after a glob is its class."""
    if not item.endswith("]"):
        return item, None
    depth = 0
    for i in range(len(item) - 1, -1, -1):
        depth += {"]": 1, "[": -1}.get(item[i], 0)
        if depth == 0:
            name, inner = item[:i].strip(), item[i + 1 : -1]
            if "=" in inner or not any(ch in name for ch in "*?["):
                return name, inner
            return item, None
    return item, None  # unbalanced: split_top has refused it already


def _option_values(label: str, solver: str, text: str) -> tuple[tuple[str, Any], ...]:
    """The bracketed ``KEY=VALUE`` pairs, converted and checked by ``solver``'s own options."""
    pairs: dict[str, str | None] = {}
    for part in split_top(text):
        key, sep, value = part.partition("=")
        key = key.strip().replace("-", "_")
        if not sep or not key:
            raise OptionError(f"{label}: {part!r} is not KEY=VALUE; write e.g. {solver}[terminal=gpi]")
        if key in pairs:
            raise OptionError(f"{label}: option {key} given twice")
        value = value.strip()
        pairs[key] = None if value.lower() in ("none", "null") else value
    entry = registry.get(solver)
    cls: type[Controller] = entry.controller_class()
    built = cls.Options.build(label, {**dict(entry.defaults), **pairs})
    aliases = cls.Options.all_aliases()  # an old name given: its value under the new one
    return tuple(sorted((aliases.get(k, k), getattr(built, aliases.get(k, k))) for k in pairs))


def solver_specs(spec: str | Sequence[str]) -> list[SolverSpec]:
    """The solver variants of a specification (see the module docstring), in order, duplicates dropped.

    Unknown names raise :class:`~mpc.errors.UnknownSolverError` listing the registered ones;
    bad brackets, an unknown option or a bad value raise :class:`~mpc.errors.OptionError`
    naming the item and the option.
    """
    raw = split_top(spec) if isinstance(spec, str) else [i for s in spec for i in split_top(str(s))]
    items = [s for s in raw if s]
    if not items:
        raise UnknownSolverError(f"no solvers given; registered: {_registered()}")
    out: dict[str, SolverSpec] = {}
    for item in items:
        name, options = _split_item(item)
        suffix = "" if options is None else item[len(name) :].strip()
        if options is not None and not options.strip():
            raise OptionError(f"{item}: empty brackets; give options as {name}[KEY=VALUE,...] or drop the brackets")
        for solver in _names(name):
            label = solver + suffix
            values = () if options is None else _option_values(label, solver, options)
            out.setdefault(label, SolverSpec(label, solver, values))
    return list(out.values())


def _names(item: str) -> list[str]:
    """The registered names of one name, glob pattern or ``all``."""
    if item == "all":
        # family members (prefix:NAME) only by name or pattern, or 'all' would mean every backend
        return [e.name for e in registry.entries() if ":" not in e.name and buildable(e)]
    if any(ch in item for ch in "*?["):
        found = [e.name for e in registry.entries() if fnmatch.fnmatchcase(e.name, item) and buildable(e)]
        if not found:
            raise UnknownSolverError(f"no available solver matches '{item}'; registered: {_registered()}")
        return found
    registry.get(item)
    return [item]


def solver_spec(label: str) -> SolverSpec:
    """The one variant ``label`` names (a registered name, or ``NAME[KEY=VALUE,...]``)."""
    specs = solver_specs([label])
    if len(specs) != 1:
        raise UnknownSolverError(f"'{label}' names {len(specs)} solvers; give one")
    return specs[0]


def resolve_solvers(spec: str | Sequence[str]) -> list[str]:
    """The labels of :func:`solver_specs` (a plain registered name is its own label)."""
    return [s.label for s in solver_specs(spec)]


def option_names(solver: str) -> tuple[str, ...]:
    """The options the solver's controller declares, and the old names it still reads (loading it: a clear
    error if it cannot be built here).

    ``solver``: a registered name or a variant label (``ipopt[terminal=gpi]``)."""
    return tuple(option_meanings(solver))


def option_meanings(solver: str) -> dict[str, str]:
    """Every name the solver's controller reads, mapped to the option it sets: each option to itself, each old
    name (``Options.ALIASES``) to its new one.

    ``solver``: a registered name or a variant label."""
    cls: type[Controller] = registry.get(solver_spec(solver).solver).controller_class()
    return {**{name: name for name, _, _ in cls.Options.help()}, **cls.Options.all_aliases()}


def route_options(solvers: Sequence[str], options: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """Give each solver (name or variant label) the options its controller reads; an option no solver knows is
    an error, and so is a name that would set different options on different solvers (an old name such as
    ``max_iter``: OSQP's ``qp_max_iter`` on the QP, IPOPT's ``nlp_max_iter`` on the NLP), which must be given by
    each option's own name.  A variant's bracketed options are not included: :func:`variant_options` merges
    them."""
    meanings = {s: option_meanings(s) for s in solvers}
    for key in options:
        if not any(key in m for m in meanings.values()):
            raise OptionError(
                f"option '{key}' is not an option of {', '.join(solvers)}; known: "
                + "; ".join(f"{s}: {', '.join(sorted(m)) or 'none'}" for s, m in meanings.items())
            )
        targets: dict[str, list[str]] = {}
        for s, m in meanings.items():
            if key in m:
                targets.setdefault(m[key], []).append(s)
        if len(targets) > 1:
            means = ", ".join(f"{target} on {', '.join(names)}" for target, names in targets.items())
            raise OptionError(
                f"option '{key}' means a different option on each solver ({means}); give each by its own name, "
                f"e.g. --opt {next(iter(targets))}=..."
            )
    return {s: {k: v for k, v in options.items() if k in meanings[s]} for s in solvers}


def variant_options(spec: SolverSpec, options: Mapping[str, Any] | None = None) -> tuple[tuple[str, Any], ...]:
    """``options`` (given for every solver, e.g. ``--opt``) under the variant's own bracketed ones, sorted."""
    return tuple(sorted({**dict(options or {}), **dict(spec.options)}.items()))
