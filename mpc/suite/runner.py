"""Run solvers over the suite: every (family, instance, seed, solver), through the compare runner.

A *case* is one (family, instance) scenario.  Instance ``i`` runs the seeds
``first + i * M .. first + i * M + M - 1`` (``M`` seeds per instance), so no two
instances share a noise sequence: the families whose layout does not change
with the instance (``default``, ``noise``) still give ``N x M`` distinct runs.
Every solver meets the same seeds on a case, so costs compare run by run.

The runs go through :func:`mpc.experiments.execute` (serially, on local processes or
on Dask, one controller built per variant and job), one call per instance index
(the variants of all families at that index share its seeds).  The numbers do
not depend on how the runs are spread; only the step times do.

A solver that says it cannot run a case (a controller class's ``applicable`` hook) is
recorded as *not applicable* on each of its seeds, never dropped: see :func:`applicable`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from mpc import registry
from mpc.experiments import RunSettings, SolverSpec, Variant, execute, solver_spec, solver_specs, variant_options
from mpc.experiments.agents import AGENT_FREE, agent_free, wants_agent_free
from mpc.scenario import Scenario
from mpc.simulate import RunResult

from .families import Family, SuiteError, select

DEFAULT_INSTANCES = 5
DEFAULT_SEEDS = 4


@dataclass(frozen=True)
class Case:
    """One generated scenario of the suite."""

    family: str
    instance: int
    scenario: Scenario


@dataclass(frozen=True)
class SuiteRun:
    """One (family, instance, seed, solver label): its run, or why the solver does not apply (``result`` None)."""

    family: str
    instance: int
    seed: int
    solver: str
    result: RunResult | None = None
    reason: str = ""
    agent_free: RunResult | None = None
    """Among moving agents, the same seed's run with the agents taken out (where those were run)."""

    @property
    def applicable(self) -> bool:
        return self.result is not None

    @property
    def outcome(self) -> RunResult:
        """The run's result; only an applicable run has one."""
        if self.result is None:
            raise SuiteError(f"{self.solver} on {self.family}/{self.instance} did not run: {self.reason}")
        return self.result


@dataclass
class SuiteResult:
    """Every run of a suite, in (family, instance, seed, solver) order, and what was asked."""

    solvers: list[str]
    families: list[str]
    instances: int
    seeds: int
    first_seed: int
    cases: list[Case]
    runs: list[SuiteRun] = field(default_factory=list)
    steps: int | None = None


def seeds_of(instance: int, seeds: int, first_seed: int) -> list[int]:
    """The noise seeds of ``instance``: ``seeds`` of them, disjoint from every other instance's."""
    return list(range(first_seed + instance * seeds, first_seed + (instance + 1) * seeds))


def applicable(solver: str, scenario: Scenario) -> str | None:
    """``None`` if ``solver`` (a name or a variant, ``ipopt[terminal=gpi]``) can run ``scenario``, else why not.

    A controller class says so itself with a class method ``applicable(scenario) -> str | None``; one
    without it runs every scenario (every registered controller does today: GPI solves a finite horizon
    where the reference is not periodic).  A controller that cannot be built for a case is an error, not
    a verdict: it is raised when the suite builds it.
    """
    cls = registry.get(solver_spec(solver).solver).controller_class()
    hook = getattr(cls, "applicable", None)
    return hook(scenario) if callable(hook) else None


def cases(families: str | Sequence[Family], instances: int, steps: int | None = None) -> list[Case]:
    """The suite's scenarios, family by family; ``steps`` overrides every run's length."""
    fams = select(families) if isinstance(families, str) else list(families)
    if isinstance(instances, bool) or not isinstance(instances, int) or instances < 1:
        raise SuiteError(f"instances: must be an integer >= 1, got {instances!r}")
    out = []
    for fam in fams:
        for i in range(instances):
            sc = fam(i)
            out.append(Case(fam.name, i, sc.replace(steps=steps) if steps else sc))
    return out


def run_suite(
    solvers: str | Sequence[str],
    families: str | Sequence[Family] = "all",
    instances: int = DEFAULT_INSTANCES,
    seeds: int = DEFAULT_SEEDS,
    first_seed: int = 0,
    *,
    workers: int = 1,
    dask: str | None = None,
    progress: bool | None = False,
    steps: int | None = None,
    max_step_ms: float | None = None,
    options: Mapping[str, Mapping[str, Any]] | None = None,
    agent_free_runs: bool | None = None,
) -> SuiteResult:
    """Run every solver on every case of the suite and every seed of the case.

    Instance ``i`` of each family runs the seeds ``first_seed + i * seeds .. first_seed + (i + 1) *
    seeds - 1``, the same for every solver.  Solvers, families and counts are validated before any
    run.

    Parameters
    ----------
    solvers
        Names, patterns or variants (``"osqp,osqp[terminal=gpi]"``), each labelled by its text.
    families
        ``"all"``, a comma-separated list of family names (``mpc-track suite --list``), or
        :class:`~mpc.suite.families.Family` objects.
    instances
        Instances per family, ``0 .. instances - 1``.
    seeds
        Noise seeds per instance.
    first_seed
        The first seed of instance 0.
    workers
        Local worker processes.
    dask
        A Dask scheduler's address, or ``"local"``.
    progress
        Show a progress bar (``None``: on a terminal only).
    steps
        Override every scenario's number of steps.
    max_step_ms
        Each step's deadline in milliseconds.
    options
        Per label, keyword options for its controller (a variant's own bracketed options win), as
        :func:`mpc.experiments.compare` takes them.
    agent_free_runs
        On a case with moving agents, also run every solver on its seeds with the agents taken out (the records'
        ``cost_vs_agent_free``); ``None``: on for every case with agents (it doubles those runs).

    Returns
    -------
    SuiteResult
        Every run in (family, instance, seed, solver) order; a solver that does not apply to a case
        is recorded as such on each of its seeds.  :func:`mpc.suite.report.write` writes the
        leaderboard.

    Raises
    ------
    SuiteError
        An unknown family or a count out of range.
    UnknownSolverError
        A solver that is not registered or cannot be loaded.
    """
    specs = _checked_specs(solvers, options or {})
    names = list(specs)
    _check_counts(seeds=seeds, first_seed=first_seed, workers=workers, steps=steps)
    suite_cases = cases(families, instances, steps)
    verdicts = {(c.family, c.instance, s): applicable(s, c.scenario) for c in suite_cases for s in names}
    settings = RunSettings(noise=True, max_step_ms=max_step_ms)
    by_label: dict[str, list[RunResult]] = {}
    for i in range(instances):
        variants = _variants(suite_cases, i, names, specs, verdicts, agent_free_runs)
        if variants:
            by_label.update(
                execute(
                    variants,
                    seeds_of(i, seeds, first_seed),
                    settings,
                    workers=workers,
                    dask=dask,
                    progress=progress,
                    desc=f"suite {i + 1}/{instances}",
                )
            )
    result = SuiteResult(
        solvers=names,
        families=list(dict.fromkeys(c.family for c in suite_cases)),
        instances=instances,
        seeds=seeds,
        first_seed=first_seed,
        cases=suite_cases,
        steps=steps,
    )
    result.runs = _suite_runs(result, verdicts, by_label)
    return result


def _variants(
    suite_cases: Sequence[Case],
    i: int,
    names: Sequence[str],
    specs: Mapping[str, SolverSpec],
    verdicts: Mapping[tuple[str, int, str], str | None],
    agent_free_runs: bool | None,
) -> list[Variant]:
    """The variants of instance index ``i``: every applicable solver on every family's case, and among agents (as
    ``agent_free_runs`` asks) each one's agent-free twin (its label ending in ``@agent-free``)."""
    variants = [
        Variant(f"{c.family}/{c.instance}/{s}", specs[s].solver, c.scenario, specs[s].options)
        for c in suite_cases
        if c.instance == i
        for s in names
        if verdicts[c.family, i, s] is None
    ]
    return variants + [
        Variant(v.label + AGENT_FREE, v.solver, agent_free(v.scenario), v.options)
        for v in variants
        if wants_agent_free(v.scenario, agent_free_runs)
    ]


def _suite_runs(
    result: SuiteResult, verdicts: Mapping[tuple[str, int, str], str | None], by_label: Mapping[str, list[RunResult]]
) -> list[SuiteRun]:
    """Every (case, seed, solver) of ``result``'s settings in order: its run, or why the solver did not apply."""
    out = []
    for c in result.cases:
        seed_list = seeds_of(c.instance, result.seeds, result.first_seed)
        for s in result.solvers:
            reason = verdicts[c.family, c.instance, s]
            label = f"{c.family}/{c.instance}/{s}"
            runs: Sequence[RunResult | None] = by_label.get(label, [None] * len(seed_list))
            free: Sequence[RunResult | None] = by_label.get(label + AGENT_FREE, [None] * len(seed_list))
            for seed, run, twin in zip(seed_list, runs, free, strict=True):
                out.append(SuiteRun(c.family, c.instance, seed, s, run, reason or "", twin))
    return out


def _check_counts(**counts: int | None) -> None:
    """Refuse a count that is not an integer at least its minimum (``first_seed`` 0, the others 1; ``steps`` may
    be None): one :class:`SuiteError` naming it."""
    for key, value in counts.items():
        low = 0 if key == "first_seed" else 1
        if value is None and key == "steps":
            continue
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise SuiteError(f"{key}: must be an integer >= {low}, got {value!r}")


def _checked_specs(solvers: str | Sequence[str], options: Mapping[str, Mapping[str, Any]]) -> dict[str, SolverSpec]:
    """The solvers' variants by label, each with its ``options`` merged under its own, every controller loaded
    (a solver that cannot be built here fails now, before any run)."""
    specs = {spec.label: spec for spec in solver_specs(solvers)}
    for name in options:
        if name not in specs:
            raise SuiteError(f"options given for '{name}', which is not among the solvers {', '.join(specs)}")
    specs = {
        label: SolverSpec(label, spec.solver, variant_options(spec, options.get(label)))
        for label, spec in specs.items()
    }
    for spec in specs.values():
        registry.get(spec.solver).controller_class()
    return specs
