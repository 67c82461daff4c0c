"""Compare controllers honestly: every solver on the same seeds, so on the same noise.

A *variant* is one controller configuration (a registered solver, its options
and a scenario); :func:`execute` runs variants over seeds, serially, on local
processes or on a Dask cluster, building each controller once per variant
(and worker) and reusing it across seeds (``simulate`` resets it).
:class:`ComparisonResult` aggregates the runs per variant and writes

- ``compare.json``: ``runs`` (every run's ``summary.json`` object, plus its
  ``label``) and ``solvers`` (the aggregate per variant);
- ``compare.md`` and ``compare.csv``: the aggregate table;
- figures: ``trajectories.png``, ``position_error.png``, ``step_times.png``, ``tradeoff.png``.

Aggregates: mean and sample standard deviation (``ddof = 1``) over seeds of
``final_error``, ``rms_position_error``, ``closed_loop_cost``, ``collisions``
and ``solver_failures``; the step time's median and 95th percentile over all
steps of all seeds (pooled).  Without noise, every seed is the same run, so one
is run, and ``closed_loop_cost / oracle cost`` is reported (:mod:`mpc.oracle`).

This module also holds the ``compare``, ``oracle`` and ``sweep`` commands of
``mpc-track`` (loaded by :mod:`mpc.cli`).
"""
from __future__ import annotations

import argparse
import csv
import fnmatch
import importlib
import io as _io
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from functools import cached_property, partial
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from . import registry
from .controllers.base import Controller, OptionError
from .cli import (UsageError, add_scenario_options, add_solver_options, controller_options, max_step_ms,
                  out_dir, print_table, scenario_from_args)
from .io import atomic_write, atomic_write_text, to_json
from .metrics import position_errors, step_time_stats
from .scenario import Scenario, ScenarioError
from .simulate import RunResult, simulate

#: per-run metrics aggregated over seeds (mean, std)
METRICS = ("final_error", "rms_position_error", "closed_loop_cost", "collisions", "solver_failures")
DEFAULT_SEEDS = 20


# ----------------------------------------------------------------------------- what to run
@dataclass(frozen=True)
class Variant:
    """One controller configuration: a registered solver with options on a scenario."""

    label: str
    solver: str
    scenario: Scenario
    options: tuple[tuple[str, Any], ...] = ()
    params: tuple[tuple[str, Any], ...] = ()   # the grid values that define it (sweeps)


@dataclass(frozen=True)
class RunSettings:
    noise: bool = True
    max_step_ms: float | None = None


def build(variant: Variant) -> Controller:
    """The variant's controller; a failure to build names the variant and its options."""
    try:
        return registry.make_controller(variant.solver, variant.scenario, **dict(variant.options))
    except (OptionError, ScenarioError, registry.UnknownSolverError):
        raise
    except Exception as exc:
        first = str(exc).strip().splitlines()[-1] if str(exc).strip() else ""
        raise OptionError(f"{variant.label}: building '{variant.solver}' with options {dict(variant.options)} "
                          f"failed: {type(exc).__name__}: {first}") from exc


def run_variant(variant: Variant, seeds: Sequence[int], settings: RunSettings = RunSettings(),
                on_run: Callable[[RunResult], None] | None = None,
                controller: Controller | None = None) -> list[RunResult]:
    """Build the controller once (unless given) and run it for each seed."""
    controller = controller or build(variant)
    runs = []
    for seed in seeds:
        run = simulate(variant.scenario, controller, seed=int(seed), noise=settings.noise,
                       max_step_ms=settings.max_step_ms)
        runs.append(run)
        if on_run is not None:
            on_run(run)
    return runs


def _jobs(n_variants: int, seeds: Sequence[int], workers: int) -> list[tuple[int, list[int]]]:
    """(variant index, seed chunk) pairs: about two jobs per worker, one controller build per job."""
    chunks = 1 if workers <= 1 else min(len(seeds), max(1, -(-2 * workers // n_variants)))
    split = [list(map(int, c)) for c in np.array_split(np.asarray(seeds, dtype=int), chunks)]
    return [(i, c) for i in range(n_variants) for c in split if c]


def _progress_bar(total: int, progress: bool | None, desc: str):
    from tqdm import tqdm
    return tqdm(total=total, desc=desc, unit="run", disable=None if progress is None else not progress)


def execute(variants: Sequence[Variant], seeds: Sequence[int], settings: RunSettings = RunSettings(), *,
            workers: int = 1, dask: str | None = None, progress: bool | None = False,
            desc: str = "runs") -> dict[str, list[RunResult]]:
    """Run every variant on every seed; runs by label, in seed order.

    ``workers > 1``: that many local processes (``spawn``; CasADi is not
    fork-safe once used); serially, every controller is built before the first
    run, so a bad option value fails before anything runs.  ``dask``: a scheduler address (its workers need
    ``mpc-track`` installed), or ``"local"`` for a ``distributed.LocalCluster``
    of ``workers`` processes.  The numbers do not
    depend on how the runs are spread (only the step times do).
    """
    if workers < 1:
        raise ValueError(f"workers: must be >= 1, got {workers}")
    jobs = _jobs(len(variants), seeds, workers)
    done: dict[int, list[RunResult]] = {}

    def gather(submit: Callable, completed: Callable) -> None:
        futures = {submit(run_variant, variants[i], chunk, settings): j for j, (i, chunk) in enumerate(jobs)}
        for fut in completed(futures):
            done[futures[fut]] = fut.result()
            bar.update(len(done[futures[fut]]))

    with _progress_bar(len(variants) * len(seeds), progress, desc) as bar:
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
                done[j] = run_variant(variants[i], chunk, settings, on_run=lambda _: bar.update(1),
                                      controller=controllers[i])
    runs: dict[str, list[RunResult]] = {v.label: [] for v in variants}
    for j, (i, _) in enumerate(jobs):
        runs[variants[i].label].extend(done[j])
    return runs


class dask_client:
    """``with dask_client("tcp://host:port" | "local", workers) as client``; closes what it started."""

    def __init__(self, address: str, workers: int = 1):
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise ImportError("Dask is an optional extra: pip install 'dask[distributed]' "
                              "(or, in the mpc-track checkout, pip install '.[dask]')") from None
        self._cluster = None
        if address == "local":
            self._cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                         dashboard_address=None, silence_logs=40)
            self.client = Client(self._cluster)
        else:
            self.client = Client(address, timeout=30)

    def __enter__(self):
        return self.client

    def __exit__(self, *exc):
        self.client.close()
        if self._cluster is not None:
            self._cluster.close()


# ----------------------------------------------------------------------------- aggregates
def _mean_std(values: Sequence[float]) -> dict[str, float]:
    v = np.asarray(values, dtype=float)
    return {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if v.size > 1 else 0.0,
            "min": float(v.min()), "max": float(v.max())}


def aggregate(runs: Sequence[RunResult], oracle_cost: float | None = None) -> dict[str, Any]:
    """Mean/std over seeds of :data:`METRICS`, pooled step-time median and p95, worst clearance."""
    summaries = [r.summary() for r in runs]
    agg: dict[str, Any] = {"solver": runs[0].solver, "runs": len(runs), "seeds": [r.seed for r in runs]}
    agg.update({key: _mean_std([s[key] for s in summaries]) for key in METRICS})
    agg["collisions"]["total"] = int(sum(s["collisions"] for s in summaries))
    agg["solver_failures"]["total"] = int(sum(s["solver_failures"] for s in summaries))
    agg["step_time_ms"] = step_time_stats(np.concatenate([r.step_ms for r in runs]))
    agg["min_clearance"] = float(min(s["min_clearance"] for s in summaries))
    agg["oracle_ratio"] = agg["closed_loop_cost"]["mean"] / oracle_cost if oracle_cost else None
    return agg


@dataclass
class ComparisonResult:
    """Runs per variant (label), their aggregates, and the oracle when there is one."""

    variants: list[Variant]
    seeds: list[int]
    noise: bool
    runs: dict[str, list[RunResult]]
    oracle: Any = None                                   # mpc.oracle.OracleResult, or None
    oracle_costs: dict[str, float] = field(default_factory=dict)  # per label (sweeps change the cost)
    kind: str = "compare"

    @cached_property
    def solvers(self) -> dict[str, dict[str, Any]]:
        """Aggregate per label (``params`` holds a sweep point's grid values)."""
        out = {}
        for v in self.variants:
            agg = aggregate(self.runs[v.label], self.oracle_costs.get(v.label))
            out[v.label] = {"label": v.label, **agg, "params": dict(v.params), "options": dict(v.options)}
        return out

    def to_dict(self) -> dict[str, Any]:
        runs = [{"label": label, **r.summary()} for label, rs in self.runs.items() for r in rs]
        d = {"kind": self.kind, "scenario": self.variants[0].scenario.to_dict(), "seeds": self.seeds,
             "noise": self.noise, "solvers": self.solvers, "runs": runs}
        if self.oracle_costs:
            d["oracle_costs"] = self.oracle_costs
        if self.oracle is not None:
            s = self.oracle.summary()
            d["oracle"] = {k: s[k] for k in ("ipopt_status", "iterations", "closed_loop_cost", "rms_position_error",
                                             "final_error", "slack")}
        return d

    # -- tables ---------------------------------------------------------------
    def rows(self) -> list[dict[str, Any]]:
        """One flat row per variant (for the markdown and CSV tables)."""
        rows = []
        for label, a in self.solvers.items():
            row = {"label": label, "solver": a["solver"], **a["params"], "runs": a["runs"]}
            for key in METRICS:
                row[f"{key}_mean"], row[f"{key}_std"] = a[key]["mean"], a[key]["std"]
            row.update(step_ms_median=a["step_time_ms"]["median"], step_ms_p95=a["step_time_ms"]["p95"],
                       min_clearance=a["min_clearance"], oracle_ratio=a["oracle_ratio"])
            rows.append(row)
        return rows

    def markdown(self) -> str:
        params = list(dict.fromkeys(k for a in self.solvers.values() for k in a["params"]))
        ratio = any(a["oracle_ratio"] is not None for a in self.solvers.values())
        head = (["solver"] + params + ["runs", "final_error", "RMS pos. [m]", "closed-loop cost"]
                + (["cost / oracle"] if ratio else [])
                + ["collisions", "failures", "step median [ms]", "step p95 [ms]"])
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for a in self.solvers.values():
            pm = lambda k, f: f"{a[k]['mean']:{f}} ± {a[k]['std']:{f}}"  # noqa: E731
            cells = ([a["solver"]] + [f"{a['params'].get(k, '')}" for k in params]
                     + [str(a["runs"]), pm("final_error", ".2f"), pm("rms_position_error", ".4f"),
                        pm("closed_loop_cost", ".1f")]
                     + ([f"{a['oracle_ratio']:.4f}" if a["oracle_ratio"] is not None else ""] if ratio else [])
                     + [f"{a['collisions']['total']}", f"{a['solver_failures']['total']}",
                        f"{a['step_time_ms']['median']:.3f}", f"{a['step_time_ms']['p95']:.3f}"])
            lines.append("| " + " | ".join(cells) + " |")
        seeds = f"{len(self.seeds)} seed{'s' if len(self.seeds) > 1 else ''} ({_seed_text(self.seeds)})"
        note = ["", f"{'no noise' if not self.noise else seeds}; mean ± std over seeds; collisions and failures "
                     f"are totals over all runs; step times pooled over all steps."]
        if self.oracle is not None:
            o = self.oracle
            note.append(f"Oracle (whole-run optimum, IPOPT {o.status}): closed-loop cost {o.cost:.2f}, "
                        f"RMS {o.result.metrics['rms_position_error']:.4f} m.")
        return "\n".join(lines + note) + "\n"

    def csv_text(self) -> str:
        rows = self.rows()
        cols = list(dict.fromkeys(k for r in rows for k in r))
        buf = _io.StringIO()
        w = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n")
        w.writeheader()
        w.writerows({k: ("" if r.get(k) is None else r.get(k)) for k in cols} for r in rows)
        return buf.getvalue()

    # -- files ----------------------------------------------------------------
    def write(self, out_dir: str | Path, plot: bool = True) -> dict[str, Path]:
        """``KIND.json``, ``KIND.md``, ``KIND.csv`` and (``plot``) the figures, each written atomically."""
        out = Path(out_dir)
        files = {"json": atomic_write_text(out / f"{self.kind}.json", to_json(self.to_dict())),
                 "md": atomic_write_text(out / f"{self.kind}.md", self.markdown()),
                 "csv": atomic_write_text(out / f"{self.kind}.csv", self.csv_text())}
        if plot:
            files.update(write_figures(self, out))
        return files


def _seed_text(seeds: Sequence[int]) -> str:
    s = list(seeds)
    if len(s) > 2 and s == list(range(s[0], s[0] + len(s))):
        return f"{s[0]}..{s[-1]}"
    return ", ".join(map(str, s))


# ----------------------------------------------------------------------------- figures
def _save(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt
    try:
        return atomic_write(path, lambda p: fig.savefig(p, format="png", dpi=110))
    finally:
        plt.close(fig)


def write_figures(cmp: ComparisonResult, out: Path) -> dict[str, Path]:
    """Trajectories over the obstacles, position error over time, step times (log), cost vs step time."""
    import matplotlib.pyplot as plt
    from .plots import draw_run, draw_scene
    labels = list(cmp.runs)
    colors = {lab: plt.cm.tab10(i % 10) for i, lab in enumerate(labels)}
    first = cmp.runs[labels[0]][0]
    files = {}

    fig, ax = plt.subplots(figsize=(6.4, 6.4))
    draw_scene(ax, first.scenario, first.steps)
    for lab in labels:
        for i, run in enumerate(cmp.runs[lab]):
            draw_run(ax, run, color=colors[lab], label=lab if i == 0 else "_", headings=False)
    for line in ax.lines[1:]:
        line.set_alpha(0.6)
    handles, names = ax.get_legend_handles_labels()
    keep = dict(zip(names, handles))  # one entry per label (fallback/collision markers repeat per run)
    ax.legend(keep.values(), keep.keys(), loc="upper right", fontsize=7)
    ax.set_title(f"{len(cmp.seeds)} seed(s) per solver{'' if cmp.noise else ', no noise'}", fontsize=9)
    fig.tight_layout()
    files["trajectories"] = _save(fig, out / "trajectories.png")

    fig, ax = plt.subplots(figsize=(8, 4))
    for lab in labels:
        err = np.array([position_errors(r.states, r.references) for r in cmp.runs[lab]])
        t = np.arange(err.shape[1]) * first.scenario.dt
        ax.plot(t, err.mean(axis=0), color=colors[lab], lw=1.2, label=lab)
        if len(err) > 1:
            ax.fill_between(t, err.min(axis=0), err.max(axis=0), color=colors[lab], alpha=0.15, lw=0)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("||p - r|| [m]")
    ax.set_title("position error: mean over seeds, band = min..max", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    files["position_error"] = _save(fig, out / "position_error.png")

    fig, ax = plt.subplots(figsize=(max(5.0, 1.1 * len(labels) + 2), 4))
    times = [np.maximum(np.concatenate([r.step_ms for r in cmp.runs[lab]]), 1e-4) for lab in labels]
    ax.boxplot(times, whis=(5, 95), showfliers=True, flierprops={"markersize": 2, "alpha": 0.3})
    ax.set_xticks(range(1, len(labels) + 1), labels, rotation=20 if len(labels) > 4 else 0, fontsize=8)
    ax.set_yscale("log")
    ax.set_ylabel("step time [ms]")
    ax.set_title("step time per solver (box: quartiles, whiskers: 5th..95th percentile)", fontsize=9)
    fig.tight_layout()
    files["step_times"] = _save(fig, out / "step_times.png")

    fig, ax = plt.subplots(figsize=(6, 4.5))
    for lab, a in cmp.solvers.items():
        c = a["closed_loop_cost"]
        ax.errorbar(a["step_time_ms"]["median"], c["mean"], yerr=c["std"], fmt="o", color=colors[lab], capsize=3)
        ax.annotate(lab, (a["step_time_ms"]["median"], c["mean"]), textcoords="offset points", xytext=(5, 5),
                    fontsize=8)
    if cmp.oracle is not None:
        ax.axhline(cmp.oracle.cost, color="0.4", ls="--", lw=1, label="oracle (whole-run optimum)")
        ax.legend(fontsize=7)
    ax.set_xscale("log")
    ax.set_xlabel("median step time [ms]")
    ax.set_ylabel("closed-loop cost (mean ± std)")
    ax.set_title("cost vs computation", fontsize=9)
    fig.tight_layout()
    files["tradeoff"] = _save(fig, out / "tradeoff.png")
    return files


# ----------------------------------------------------------------------------- the library entry point
def buildable(entry: registry.SolverEntry) -> bool:
    """The entry's requirements import and its controller module exists."""
    return entry.available and importlib.util.find_spec(entry.target.split(":")[0]) is not None


def resolve_solvers(spec: str | Sequence[str]) -> list[str]:
    """Solver names from names and glob patterns (``qpsolvers:*``); ``all``: every buildable named entry.

    Unknown names raise :class:`~mpc.registry.UnknownSolverError` listing the registered ones.
    """
    items = [s.strip() for s in (spec.split(",") if isinstance(spec, str) else spec) if s.strip()]
    if not items:
        raise registry.UnknownSolverError("no solvers given; registered: "
                                          + ", ".join(e.name for e in registry.entries()))
    names: list[str] = []
    for item in items:
        if item == "all":
            # family members (prefix:NAME) only by name or pattern, or 'all' would mean every backend
            names += [e.name for e in registry.entries() if ":" not in e.name and buildable(e)]
        elif any(ch in item for ch in "*?["):
            found = [e.name for e in registry.entries() if fnmatch.fnmatchcase(e.name, item) and buildable(e)]
            if not found:
                raise registry.UnknownSolverError(f"no available solver matches '{item}'; registered: "
                                                  + ", ".join(e.name for e in registry.entries()))
            names += found
        else:
            registry.get(item)
            names.append(item)
    return list(dict.fromkeys(names))


def controller_class(name: str) -> type:
    """The class behind a registered solver; a clear error when it cannot be built here."""
    return registry.get(name).controller_class()


def route_options(solvers: Sequence[str], options: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """Give each solver the options its controller declares; an option no solver knows is an error."""
    known = {s: set(controller_class(s).options) for s in solvers}
    for key in options:
        if not any(key in k for k in known.values()):
            raise UsageError(f"option '{key}' is not an option of {', '.join(solvers)}; known: "
                             + "; ".join(f"{s}: {', '.join(sorted(k)) or 'none'}" for s, k in known.items()))
    return {s: {k: v for k, v in options.items() if k in known[s]} for s in solvers}


def compare(scenario: Scenario, solvers: str | Sequence[str], seeds: int | Sequence[int] = DEFAULT_SEEDS, *,
            noise: bool = True, options: Mapping[str, Mapping[str, Any]] | None = None,
            max_step_ms: float | None = None, workers: int = 1, dask: str | None = None,
            progress: bool | None = False, oracle: bool | None = None) -> ComparisonResult:
    """Run ``solvers`` on ``scenario`` for every seed (the same noise for each solver).

    ``seeds``: a count (seeds ``s0 .. s0 + n - 1`` from the scenario's seed) or a list.
    ``options``: per solver name, keyword options for its controller.  Without
    noise one seed is run and (``oracle``, default: when there is no noise)
    each solver's cost is divided by the oracle's.
    """
    names = resolve_solvers(solvers)
    for name in names:
        controller_class(name)
    options = options or {}
    for name in options:
        if name not in names:
            raise UsageError(f"options given for '{name}', which is not among the solvers {', '.join(names)}")
    seed_list = seed_range(scenario, seeds, noise)
    variants = [Variant(n, n, scenario, tuple(sorted(dict(options.get(n, {})).items()))) for n in names]
    runs = execute(variants, seed_list, RunSettings(noise=noise, max_step_ms=max_step_ms),
                   workers=workers, dask=dask, progress=progress, desc="compare")
    result = ComparisonResult(variants=variants, seeds=seed_list, noise=noise, runs=runs)
    if oracle if oracle is not None else not noise:
        from .oracle import solve_oracle
        result.oracle = solve_oracle(scenario)
        result.oracle_costs = dict.fromkeys((v.label for v in variants), result.oracle.cost)
    return result


def seed_range(scenario: Scenario, seeds: int | Sequence[int], noise: bool = True) -> list[int]:
    """A count (from the scenario's seed up) or a list, validated; without noise only the first seed."""
    if isinstance(seeds, (int, np.integer)):
        if seeds < 1:
            raise UsageError(f"--seeds: must be >= 1, got {seeds}")
        out = list(range(scenario.noise.seed, scenario.noise.seed + int(seeds)))
    else:
        out = [int(s) for s in seeds]
        if not out or min(out) < 0:
            raise UsageError(f"seeds: need at least one seed, all >= 0, got {out}")
    return out if noise else out[:1]  # every seed is the same noise-free run


# ----------------------------------------------------------------------------- command line
def add_run_options(p: argparse.ArgumentParser, default_workers: int) -> None:
    """Seeds, parallelism, output: shared by ``compare`` and ``sweep``."""
    g = p.add_argument_group("runs")
    seeds = g.add_mutually_exclusive_group()
    seeds.add_argument("--seeds", type=int, metavar="N",
                       help=f"run N seeds, from --seed (default the scenario's, 10) up; default {DEFAULT_SEEDS}")
    seeds.add_argument("--seed-list", metavar="S1,S2,...", help="run exactly these seeds")
    g.add_argument("--workers", type=int, default=default_workers, metavar="N",
                   help=f"local worker processes (default {default_workers}); with --dask local, the cluster's size")
    g.add_argument("--dask", metavar="ADDRESS", help="run on a Dask cluster: tcp://host:port, or 'local' to start one "
                                                     "(needs pip install '.[dask]')")
    g.add_argument("--out", metavar="DIR", help="write the JSON, markdown and CSV tables and the figures here")
    g.add_argument("--no-plot", action="store_true", help="with --out: skip the figures")
    g.add_argument("--no-progress", action="store_true", help="no progress bar")


def run_options_from_args(args: argparse.Namespace, scenario: Scenario) -> dict[str, Any]:
    """Validated seeds, workers, dask, out, progress from the shared options."""
    if args.seed_list is not None:
        try:
            seeds: Any = [int(s) for s in args.seed_list.split(",") if s.strip()]
        except ValueError:
            raise UsageError(f"--seed-list {args.seed_list!r}: expected integers, e.g. --seed-list 1,2,3") from None
    else:
        seeds = DEFAULT_SEEDS if args.seeds is None else args.seeds
    seeds = seed_range(scenario, seeds)
    if args.workers < 1:
        raise UsageError(f"--workers: must be >= 1, got {args.workers}")
    out = out_dir(args.out)
    max_step_ms(args)  # validated here, read from args by the callers
    if args.dask is not None and importlib.util.find_spec("distributed") is None:
        raise UsageError("--dask needs Dask's distributed scheduler: pip install 'dask[distributed]' "
                         "(or, in the mpc-track checkout, pip install '.[dask]')")
    return {"seeds": seeds, "workers": args.workers, "dask": args.dask, "out": out,
            "progress": False if args.no_progress else None}


def _finish(result: ComparisonResult, out: Path | None, plot: bool) -> None:
    print(result.markdown(), end="")
    if out is not None:
        files = result.write(out, plot=plot)
        print("wrote " + ", ".join(str(p) for p in files.values()))


def cmd_compare(args: argparse.Namespace) -> int:
    sc = scenario_from_args(args)
    run = run_options_from_args(args, sc)
    names = resolve_solvers(args.solvers)
    options = route_options(names, controller_options(args))
    result = compare(sc, names, run["seeds"], noise=not args.no_noise, options=options,
                     max_step_ms=args.max_step_ms, workers=run["workers"], dask=run["dask"],
                     progress=run["progress"])
    _finish(result, run["out"], not args.no_plot)
    return 0


def add_compare_parser(sub) -> None:
    p = sub.add_parser("compare", help="run several solvers on the same seeds (same noise) and tabulate them",
                       description="Every solver runs on the same noise sequences; per solver: mean ± std over seeds "
                                   "of final_error, RMS position error, closed-loop cost, collisions, failures, and "
                                   "pooled step-time median and p95.  --no-noise divides each cost by the oracle's.")
    p.add_argument("--solvers", default="all",
                   help="comma-separated registered solvers or glob patterns (e.g. 'qpsolvers:*'); "
                        "default 'all': every available solver outside the qpsolvers family")
    add_scenario_options(p)
    add_solver_options(p)
    add_run_options(p, default_workers=1)
    p.set_defaults(func=cmd_compare)


def cmd_oracle(args: argparse.Namespace) -> int:
    from .oracle import OracleSettings, solve_oracle
    sc = scenario_from_args(args)
    out = out_dir(args.out)
    o = solve_oracle(sc, OracleSettings(terminal=args.terminal, heading=args.heading))
    m = o.result.metrics
    print(f"oracle on '{sc.name}': {sc.steps} controls in one NLP, no noise, "
          f"{'with' if args.terminal else 'no'} terminal cost, {args.heading} reference heading:")
    print_table([("ipopt status", f"{o.status} ({o.iterations} iterations, {o.solve_time_s:.2f} s)"),
                 ("closed_loop_cost", f"{o.cost:.3f}"),
                 ("rms_position_error", f"{m['rms_position_error']:.4f} m"),
                 ("final_error", f"{m['final_error']:.3f}"),
                 ("min_clearance", f"{m['min_clearance']:.4f} m"),
                 ("collisions", f"{m['collisions']}"),
                 ("slack", f"{o.slack:.3g}")])
    if out is not None:
        from .io import write_run
        files = write_run(o.result, out, plot=not args.no_plot)
        files["oracle"] = atomic_write_text(out / "oracle.json", to_json(o.summary()))
        print("wrote " + ", ".join(str(p) for p in files.values()))
    return 0 if o.ok else 1


def add_oracle_parser(sub) -> None:
    p = sub.add_parser("oracle", help="solve the noise-free whole-run problem at once (the yardstick for any CEC)",
                       description="All `steps` controls in one IPOPT NLP from the start state, no noise, "
                                   "undiscounted: its closed-loop cost bounds any receding-horizon controller's "
                                   "noise-free cost from below (up to IPOPT's local optimality). Exit 1 if IPOPT "
                                   "does not report success.")
    add_scenario_options(p)
    p.add_argument("--terminal", action="store_true", help="add the CEC's terminal cost at the end of the run")
    p.add_argument("--heading", choices=("unwrapped", "raw"), default="unwrapped",
                   help="reference heading the NLP is posed with (raw: finds a worse local optimum)")
    p.add_argument("--out", metavar="DIR",
                   help="write oracle.json, summary.json, trajectory.csv and trajectory.png here")
    p.add_argument("--no-plot", action="store_true", help="with --out: skip trajectory.png")
    p.set_defaults(func=cmd_oracle)


def cmd_sweep(args: argparse.Namespace) -> int:
    from .sweep import parse_grid, sweep
    sc = scenario_from_args(args)
    run = run_options_from_args(args, sc)
    grid = parse_grid(args.grid)
    result = sweep(sc, args.solver, grid, run["seeds"], noise=not args.no_noise,
                   options=controller_options(args), max_step_ms=args.max_step_ms,
                   workers=run["workers"], dask=run["dask"], progress=run["progress"])
    _finish(result, run["out"], not args.no_plot)
    return 0


def add_sweep_parser(sub) -> None:
    workers = min(2, os.cpu_count() or 1)
    p = sub.add_parser("sweep", help="run one solver over a grid of weights, horizons, margins or options, in parallel",
                       description="The cartesian product of every --grid axis; each point runs every seed. "
                                   "Axes: Q, q, R, gamma, horizon (or T), margin, steps, solver, or any option of "
                                   "the solver's controller.  Local processes by default, or a Dask cluster.")
    p.add_argument("--solver", default="ipopt", help="a registered solver (default ipopt)")
    p.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2,...", required=True,
                   help="a grid axis (repeatable), e.g. --grid Q=10,20,30 --grid horizon=5,10,25")
    add_scenario_options(p)
    add_solver_options(p)
    add_run_options(p, default_workers=workers)
    p.set_defaults(func=cmd_sweep)
