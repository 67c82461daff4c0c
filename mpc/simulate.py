"""The closed loop: seeded noise, one controller, every step recorded.

The noise sequence of a run is drawn once, up front, from
``numpy.random.default_rng(seed)`` as standard normals scaled by the
scenario's standard deviations; so every controller run with the same seed
meets exactly the same disturbances (and doubling the noise doubles the very
same sequence).

:class:`Plant` is the world a run advances: the robot's state under the scenario's dynamics and that
noise, step by step.  :func:`simulate` closes the loop on it with a controller; the Gymnasium environment
(:mod:`mpc.gym`) steps the very same object with an agent's actions, so a change to the world is made once.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .agents.track import AgentTrack
from .agents.world import AgentSnapshot
from .controllers.base import Controller, Cut, Decision, Failure
from .dynamics import unicycle_step
from .geometry import wrap_angle
from .metrics import compute_metrics, step_time_stats
from .progress import progress_bar
from .scenario import Scenario


def draw_noise(scenario: Scenario, seed: int | None = None, steps: int | None = None) -> np.ndarray:
    """The run's motion noise: ``default_rng(seed).standard_normal((steps, 3)) * std``.

    Parameters
    ----------
    scenario
        Gives the standard deviations, and the seed and run length where they are not given.
    seed
        The noise seed; ``None``: the scenario's.
    steps
        The run length; ``None``: the scenario's.

    Returns
    -------
    numpy.ndarray
        ``(steps, 3)``: the noise added to each step's ``(x, y, theta)``.
    """
    steps = scenario.steps if steps is None else steps
    seed = scenario.noise.seed if seed is None else seed
    return np.random.default_rng(seed).standard_normal((steps, 3)) * np.asarray(scenario.noise.std)


class Plant:
    """The simulated world of one run: the robot's state ``x[k]`` under the scenario's dynamics and seeded noise.

    From ``x[0] = scenario.start`` (heading wrapped), :meth:`step` applies ``x[k+1] = f(x[k], u[k]) + noise[k]``
    (:func:`mpc.dynamics.unicycle_step`, ``theta`` wrapped to ``[-pi, pi)``) with the noise of
    :func:`draw_noise`, and records every state and control.  Where the scenario has moving discs, their world
    (:meth:`mpc.scenario.Scenario.agent_world`, the crowd from the run's seed on its own stream) moves with each
    step, the robot on its straight segment, and :attr:`agent_track` records them.  :func:`simulate` and the
    Gymnasium environment (:mod:`mpc.gym`) both advance a run through it.

    Parameters
    ----------
    scenario
        The problem.
    seed
        The noise seed; ``None``: the scenario's (``noise.seed``).
    noise
        ``False`` runs without motion noise.
    steps
        The run length ``N``; ``None``: the scenario's.
    """

    def __init__(self, scenario: Scenario, seed: int | None = None, noise: bool = True, steps: int | None = None):
        self.scenario = scenario
        #: the moving discs (:class:`~mpc.agents.world.AgentWorld`), None where nothing moves
        self.world = scenario.agent_world()
        self.reset(seed, noise, steps)

    def reset(self, seed: int | None = None, noise: bool = True, steps: int | None = None) -> np.ndarray:
        """Start a new run (arguments as the constructor's) and return ``x[0]``.

        Returns
        -------
        numpy.ndarray
            ``(3,)`` the start state (a view of :attr:`states`' first row).
        """
        sc = self.scenario
        self.steps = sc.steps if steps is None else int(steps)
        self.seed = sc.noise.seed if seed is None else int(seed)
        self.noise = bool(noise)
        #: ``(N, 3)`` the noise added to each step's state
        self.disturbances = draw_noise(sc, self.seed, self.steps) if noise else np.zeros((self.steps, 3))
        #: ``(N + 1, 3)`` the references ``r[0..N]``
        self.references = sc.reference_at(np.arange(self.steps + 1))
        #: ``(N + 1, 3)`` the states; rows after :attr:`k` are not set yet
        self.states = np.empty((self.steps + 1, 3))
        self.states[0] = sc.start
        self.states[0, 2] = wrap_angle(self.states[0, 2])
        #: ``(N, 2)`` the applied controls; rows from :attr:`k` on are not set yet
        self.controls = np.empty((self.steps, 2))
        #: the current step: :attr:`state` is ``x[k]``
        self.k = 0
        #: what the run records of its moving discs, None where nothing moves
        self.agent_track: AgentTrack | None = None
        if self.world is not None:
            self.world.reset(self.seed)
            self.agent_track = AgentTrack.empty(self.steps, self.world.radii, self.world.scheduled)
        return self.states[0]

    def snapshot(self) -> AgentSnapshot | None:
        """The moving discs as measured at ``t_k`` (what a controller is told), or None where nothing moves."""
        return None if self.world is None else self.world.snapshot()

    @property
    def state(self) -> np.ndarray:
        """``x[k]``, the current state (a view of :attr:`states`' row ``k``)."""
        return self.states[self.k]

    @property
    def done(self) -> bool:
        """Whether the run has had its ``N`` steps."""
        return self.k >= self.steps

    def step(self, u: np.ndarray) -> np.ndarray:
        """Apply ``u`` at step ``k``: record it as ``u[k]``, set ``x[k+1]`` and advance ``k``.

        Parameters
        ----------
        u
            ``(2,)`` the control ``(v, w)``, applied as given (a controller's or an agent's; bounds are theirs).

        Returns
        -------
        numpy.ndarray
            ``(3,)`` the new state ``x[k+1]`` (a view of :attr:`states`).

        Raises
        ------
        RuntimeError
            The run has had its ``N`` steps (:meth:`reset` starts another).
        """
        k = self.k
        if k >= self.steps:
            raise RuntimeError(f"the run has had its {self.steps} steps; reset() starts another")
        self.controls[k] = u
        x_next = unicycle_step(self.states[k], self.controls[k], self.scenario.dt) + self.disturbances[k]
        x_next[2] = wrap_angle(x_next[2])
        self.states[k + 1] = x_next
        if self.world is not None and self.agent_track is not None:  # the world moves with the robot's segment
            self.agent_track.record(k, self.world.advance(self.states[k, :2], x_next[:2]))
        self.k = k + 1
        return self.states[k + 1]


@dataclass
class RunResult:
    """Everything one closed-loop run recorded, step by step (``N`` steps, states ``0..N``).

    :func:`simulate` makes it; :meth:`summary` is the ``summary.json`` object and
    :func:`mpc.io.write_run` writes it with ``trajectory.csv``.
    """

    scenario: Scenario
    solver: str
    seed: int
    noise: bool
    states: np.ndarray  # (N+1, 3)
    references: np.ndarray  # (N+1, 3)
    controls: np.ndarray  # (N, 2)
    step_ms: np.ndarray  # (N,) wall time of each control computation
    ok: np.ndarray  # (N,) the solver's answer was trusted
    status: list[str]  # (N,) the solver's status text (for the record)
    fallback: list[str | None]  # (N,) what was applied instead, where not ok (Fallback's text)
    iterations: np.ndarray  # (N,) solver iterations (-1 where not reported)
    plans: list[np.ndarray | None] = field(default_factory=list)  # predicted states, when recorded
    guide_plans: list[np.ndarray | None] = field(default_factory=list)  # a guide's proposed states, when recorded
    #: (N,) per key the controller records (``Controller.recorded_extras``), the value each step's
    #: ``Decision.extras`` reported ("" where none)
    step_extras: dict[str, list] = field(default_factory=dict)
    total_time_s: float = 0.0
    failure: list[Failure | None] = field(default_factory=list)  #: (N,) why a step's answer was not used
    cut_by: list[Cut | None] = field(default_factory=list)  #: (N,) what cut a step's solve short
    #: what the controller adds to the summary from its step extras (``Controller.summarize_extras``)
    extras_summary: dict[str, Any] = field(default_factory=dict)
    #: the moving discs' record (positions, each step's gap to each), None where nothing moves
    agents: AgentTrack | None = None

    @property
    def steps(self) -> int:
        """The number of control steps ``N``."""
        return len(self.controls)

    def column(self, key: str, missing: float = np.nan) -> np.ndarray:
        """(N,) the step extra ``key`` as numbers (flags as 0/1; ``missing`` where a step reported none)."""
        values = self.step_extras.get(key)
        if values is None:
            return np.full(self.steps, missing)
        return np.array([missing if v == "" or v is None else float(v) for v in values], dtype=float)

    @property
    def metrics(self) -> dict[str, Any]:
        """The tracking metrics of the run (:func:`mpc.metrics.compute_metrics`), and the moving discs'
        (:meth:`mpc.agents.track.AgentTrack.metrics`) where there are any."""
        m = compute_metrics(self.scenario, self.states, self.references, self.controls)
        if self.agents is not None:
            m.update(self.agents.metrics(self.controls))
        return m

    def summary(self) -> dict[str, Any]:
        """The run's record, the ``summary.json`` object.

        Returns
        -------
        dict
            What ran (``solver``, ``scenario``, ``scenario_fingerprint``, ``seed``, ``steps``, ``noise``,
            ``noise_std``, ``horizon``, ``cost_weights``, ``safety_margin``); the metrics
            (``final_error``, ``rms_position_error``, ``max_position_error``, ``closed_loop_cost``,
            ``min_clearance``, ``collisions``: :mod:`mpc.metrics`); ``step_time_ms`` (``median``,
            ``p95``, ``max``, ``mean``); the step outcomes (``solver_failures``, the steps whose answer
            was not applied; ``solver_failure_kinds``, their count per :class:`Failure` kind;
            ``steps_cut``, per :class:`Cut` kind; ``fallbacks_applied``, the fallbacks' texts);
            ``total_time_s``; and what the controller adds (``margins`` with the chance
            constraints on).
        """
        failures = [k for k in range(self.steps) if not self.ok[k]]
        kinds: dict[str, int] = {}
        for k in failures:
            kind = str(self.failure[k]) if self.failure else "unknown"
            kinds[kind] = kinds.get(kind, 0) + 1
        cuts: dict[str, int] = {}
        for cut in self.cut_by:
            if cut is not None:
                cuts[str(cut)] = cuts.get(str(cut), 0) + 1
        return {
            "solver": self.solver,
            "scenario": self.scenario.name,
            "scenario_fingerprint": self.scenario.fingerprint(),
            "seed": self.seed,
            "steps": self.steps,
            "noise": self.noise,
            "noise_std": list(self.scenario.noise.std) if self.noise else [0.0, 0.0, 0.0],
            "horizon": self.scenario.cost.horizon,
            "cost_weights": {"Q": self.scenario.cost.Q, "q": self.scenario.cost.q, "R": self.scenario.cost.R},
            "safety_margin": self.scenario.safety_margin,
            **self.metrics,
            "step_time_ms": step_time_stats(self.step_ms),
            "solver_failures": len(failures),
            "solver_failure_kinds": kinds,
            "steps_cut": cuts,
            "fallbacks_applied": sorted({f for f in self.fallback if f}),
            "total_time_s": self.total_time_s,
            **self.extras_summary,
        }


def simulate(
    scenario: Scenario,
    controller: Controller,
    *,
    seed: int | None = None,
    noise: bool = True,
    steps: int | None = None,
    max_step_ms: float | None = None,
    record_plans: bool = False,
    progress: bool = False,
) -> RunResult:
    """Run ``controller`` in closed loop on ``scenario`` and record everything.

    From ``x[0] = scenario.start``, each step asks the controller for ``u[k]`` and applies it to the
    :class:`Plant` (``x[k+1] = f(x[k], u[k]) + noise[k]``, the noise drawn up front by :func:`draw_noise`, so
    every controller run with the same seed meets the same disturbances).  The controller is reset first, and
    step 0's start-up solve runs in :meth:`Controller.warm_up`, before the loop: its time is not a step's.

    Parameters
    ----------
    scenario
        The problem.
    controller
        A controller built for it (:func:`mpc.registry.make_controller`).
    seed
        The noise seed; ``None``: the scenario's (``noise.seed``).
    noise
        ``False`` runs without motion noise.
    steps
        The run length; ``None``: the scenario's.
    max_step_ms
        Each step's deadline in milliseconds: a controller that ``honours_deadline`` (osqp, ipopt,
        fatrop) stops its solver at it; any other's answer is discarded after an overrun and the step
        falls back.  ``None``: no deadline.
    record_plans
        Keep each step's predicted plan (and a guide's) in :attr:`RunResult.plans`, for figures and
        animations.
    progress
        Show a progress bar.

    Returns
    -------
    RunResult
        Every state, reference, control, step time and step outcome of the run.
    """
    plant = Plant(scenario, seed, noise, steps)
    steps, X = plant.steps, plant.states
    rec = _Record(steps, controller.recorded_extras, record_plans)
    controller.reset()
    controller.observe_agents(plant.snapshot())
    controller.warm_up(X[0], max_step_ms)  # step 0's start-up solve, outside the step timing
    bar = progress_bar(steps, controller.name, unit="step", enabled=progress, leave=False)
    t_run = time.perf_counter()
    for k in range(steps):
        controller.observe_agents(plant.snapshot())  # the world as measured now, outside the step's timing
        t0 = time.perf_counter()
        d = controller(k, X[k], max_step_ms=max_step_ms)
        rec.add(k, d, 1e3 * (time.perf_counter() - t0))
        plant.step(rec.U[k])
        bar.update(1)
    bar.close()
    return RunResult(
        scenario=scenario,
        solver=controller.name,
        seed=plant.seed,
        noise=noise,
        states=X,
        references=plant.references,
        controls=rec.U,
        step_ms=rec.step_ms,
        ok=rec.ok,
        status=rec.status,
        fallback=rec.fallback,
        iterations=rec.iters,
        plans=rec.plans,
        guide_plans=rec.guides,
        total_time_s=time.perf_counter() - t_run,
        step_extras=rec.extras,
        failure=rec.failure,
        cut_by=rec.cut_by,
        extras_summary=controller.summarize_extras(rec.extras),
        agents=plant.agent_track,
    )


class _Record:
    """What :func:`simulate` keeps of each step's :class:`~mpc.controllers.base.Decision`, column by column."""

    def __init__(self, steps: int, extras: tuple[str, ...], record_plans: bool):
        self.U = np.empty((steps, 2))
        self.step_ms = np.empty(steps)
        self.ok = np.ones(steps, dtype=bool)
        self.iters = np.full(steps, -1, dtype=int)
        self.status: list[str] = []
        self.fallback: list[str | None] = []
        self.failure: list[Failure | None] = []
        self.cut_by: list[Cut | None] = []
        self.plans: list[np.ndarray | None] = []
        self.guides: list[np.ndarray | None] = []
        self.extras: dict[str, list] = {key: [] for key in extras}
        self.record_plans = record_plans

    def add(self, k: int, d: Decision, ms: float) -> None:
        """Step ``k``'s decision ``d``, which took ``ms`` milliseconds."""
        self.step_ms[k] = ms
        self.U[k] = d.u
        self.ok[k] = d.ok
        self.status.append(d.status)
        self.fallback.append(None if d.fallback is None else str(d.fallback))
        self.failure.append(d.failure)
        self.cut_by.append(d.cut_by)
        self.iters[k] = -1 if d.iterations is None else d.iterations
        for key, column in self.extras.items():
            column.append(d.extras.get(key, ""))
        if self.record_plans:
            self.plans.append(None if d.plan is None else np.array(d.plan))
            self.guides.append(None if d.guide is None else np.array(d.guide))
