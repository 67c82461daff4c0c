r"""The tracking problem as a Gymnasium environment: ``mpc_track/Tracking-v0``.

The environment is the closed loop of :func:`mpc.simulate.simulate` with the controller taken out: the same
:class:`~mpc.simulate.Plant` (dynamics, seeded noise, start, reference), stepped with the agent's action
instead of a controller's decision, so ``reset(seed=s)`` and ``simulate(..., seed=s)`` meet the same noise and
a registered controller acting through :func:`mpc.gym.policy` gives ``simulate``'s trajectory to the last bit.

Spaces
------
*Action*: ``u = (v, w)``, a ``Box`` of the scenario's bounds (``limits.v``, ``limits.w``), float64; an action
outside it is clipped to it (the applied one is ``info["action"]``), a non-finite one refused.

*Observation* (a ``Dict`` of float64 ``Box`` entries, at step ``k`` and state ``x = (p_x, p_y, theta)``; "robot
frame" is ``R(-theta) (q - p)`` for a world point ``q``, headings relative to ``theta`` and wrapped):

| entry | shape | content |
|---|---|---|
| ``state`` | ``(3,)`` | ``x`` in the world frame (``theta`` in ``[-pi, pi)``) |
| ``error`` | ``(3,)`` | the tracking error ``e = (p - r_k, wrap(theta - alpha_k))``, as the cost reads it |
| ``reference`` | ``(T, 3)`` | ``r_{k+1} .. r_{k+T}`` in the robot frame: ``(dx, dy, wrap(alpha - theta))`` |
| ``discs`` | ``(D, 5)`` | the ``D`` nearest discs (nearest first): ``(present, dx, dy, radius, clearance)`` |
| ``walls`` | ``(4,)`` | the distances to the workspace's sides ``(x - xmin, xmax - x, y - ymin, ymax - y)`` |
| ``time`` | ``(1,)`` | ``k / N``, the run's elapsed fraction |
| ``agents`` | ``(A, 6)`` | the ``A`` nearest moving agents (by edge): ``(present, dx, dy, vx, vy, radius)`` |

``T`` is ``reference_points`` (default: the scenario's MPC horizon), ``D`` ``disc_slots``, ``A``
``agent_slots`` (0 leaves ``agents`` out); discs and agents are in the robot frame (an agent's velocity ``(vx, vy)``
too, as measured: :meth:`mpc.agents.world.AgentWorld.snapshot`, what a controller is told); the shapes depend on
these options only, never on the scenario (rows past its discs and agents are zeros), so one agent runs on every
scenario of the suite.

Reward and episode end
----------------------
The step from ``x_k`` with the applied ``u_k`` earns

    reward_k = - l(e_k, u_k) - collision_penalty * [clearance(p_{k+1}) < 0]

with ``l`` the stage cost (:class:`mpc.cost.TrackingCost`): a whole run's rewards sum to minus its
``closed_loop_cost`` (:mod:`mpc.metrics`) and the penalty per colliding step.  ``terminated`` is a collision
(``terminate_on_collision``); ``truncated`` the run's end after ``N`` steps (the scenario's ``steps``).

Info
----
Every step: ``step`` (``k + 1``, the new observation's), ``action`` (the applied ``u_k``), ``stage_cost``,
``collision``, ``constraint_violation`` (the same as 0/1, safe-control-gym's name), ``clearance`` (the signed
distance of ``p_{k+1}`` to the free space's boundary), ``position_error`` (``||p_{k+1} - r_{k+1}||``); at the
episode's end ``metrics``, the run so far as ``summary.json`` reads it (:func:`mpc.metrics.compute_metrics`:
``final_error``, ``rms_position_error``, ``max_position_error``, ``closed_loop_cost``, ``min_clearance``,
``collisions``).  :meth:`TrackingEnv.reset`'s info holds ``step`` 0 and ``noise_seed``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, SupportsFloat

import gymnasium
import numpy as np
from gymnasium import spaces

from ..cost import TrackingCost
from ..errors import OptionError
from ..geometry import wrap_angle
from ..metrics import compute_metrics
from ..options import Options, option
from ..scenario import Scenario, load_scenario, scenario_from_dict
from ..simulate import Plant

#: the columns of a ``discs`` row and of an ``agents`` row
DISC_FIELDS = ("present", "dx", "dy", "radius", "clearance")
AGENT_FIELDS = ("present", "dx", "dy", "vx", "vy", "radius")
#: the largest noise seed ``reset()`` draws when it is given none
_SEED_SPACE = 2**31 - 1


@dataclass(frozen=True)
class EnvOptions(Options):
    """The environment's options (keywords of ``gymnasium.make("mpc_track/Tracking-v0", ...)``)."""

    GROUP: ClassVar[str] = "gymnasium environment"

    steps: int | None = option(None, "the run length N (truncated after it); None: the scenario's steps", minimum=1)
    noise: bool = option(True, "the scenario's motion noise (False: none)")
    reference_points: int | None = option(
        None, "the next T reference points observed; None: the scenario's MPC horizon", minimum=1
    )
    disc_slots: int = option(4, "the nearest discs observed (rows past the scenario's discs are zeros)", minimum=1)
    agent_slots: int = option(
        4, "the nearest moving agents observed (rows past the scenario's agents are zeros; 0 leaves the entry out)",
        minimum=0,
    )  # fmt: skip
    collision_penalty: float = option(100.0, "the reward's penalty for a step that ends in a collision", minimum=0.0)
    terminate_on_collision: bool = option(True, "end the episode (terminated) at the first collision")


def resolve_scenario(scenario: Any = None, family: str | None = None, instance: int | None = None) -> Scenario:
    """The scenario an environment runs: ``scenario`` (a :class:`Scenario`, a TOML file, a mapping of its keys,
    or None: the default), or the suite's ``family`` at ``instance`` (default 0).

    Raises
    ------
    OptionError
        Both a scenario and a family given, an instance without a family, or an unknown family.
    ScenarioError
        A scenario file or mapping that does not describe a valid scenario.
    """
    if family is not None:
        if scenario is not None:
            raise OptionError("Tracking-v0: give scenario or family (with instance), not both")
        from ..suite.families import SuiteError, generate

        try:
            return generate(str(family), 0 if instance is None else instance)
        except SuiteError as exc:
            raise OptionError(f"Tracking-v0: {exc}") from None
    if instance is not None:
        raise OptionError("Tracking-v0: instance needs a family (family='on-path', instance=0)")
    if scenario is None or isinstance(scenario, Scenario):
        return scenario or Scenario.default()
    if isinstance(scenario, (str, Path)):
        return load_scenario(scenario)
    if isinstance(scenario, dict):
        return scenario_from_dict(scenario)
    raise OptionError(
        f"Tracking-v0: scenario must be a Scenario, a TOML file or a mapping of its keys, got {type(scenario).__name__}"
    )


def observation_space(T: int, discs: int, agents: int) -> spaces.Dict:
    """The observation's ``Dict`` space (module docstring) for ``T`` reference points, ``discs`` disc slots and
    ``agents`` agent slots."""
    inf, pi = np.inf, math.pi

    def box(low: Any, high: Any, shape: tuple[int, ...]) -> spaces.Box:
        return spaces.Box(
            np.broadcast_to(np.asarray(low, dtype=np.float64), shape).copy(),
            np.broadcast_to(np.asarray(high, dtype=np.float64), shape).copy(),
            shape,
            np.float64,
        )

    entries: dict[str, spaces.Space[Any]] = {
        "state": box([-inf, -inf, -pi], [inf, inf, pi], (3,)),
        "error": box([-inf, -inf, -pi], [inf, inf, pi], (3,)),
        "reference": box([-inf, -inf, -pi], [inf, inf, pi], (T, 3)),
        "discs": box([0.0, -inf, -inf, 0.0, -inf], [1.0, inf, inf, inf, inf], (discs, len(DISC_FIELDS))),
        "walls": box(-inf, inf, (4,)),
        "time": box(0.0, 1.0, (1,)),
    }
    if agents:
        entries["agents"] = box(
            [0.0, -inf, -inf, -inf, -inf, 0.0], [1.0, inf, inf, inf, inf, inf], (agents, len(AGENT_FIELDS))
        )
    return spaces.Dict(entries)


def to_robot_frame(x: np.ndarray, points: np.ndarray) -> np.ndarray:
    """World points ``(n, 2)`` in the frame of the robot at ``x``: ``R(-theta) (q - p)``."""
    c, s = math.cos(x[2]), math.sin(x[2])
    d = np.asarray(points, dtype=float) - x[:2]
    return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])


class TrackingEnv(gymnasium.Env):
    """The tracking problem of a scenario as a Gymnasium ``Env`` (the module docstring's spaces, reward and info).

    Parameters
    ----------
    scenario : Scenario, str, Path or mapping, optional
        The problem: a scenario, a TOML scenario file, a mapping of its keys; None: the default scenario.
    family : str, optional
        A suite family instead (``mpc-track suite --list``): its ``instance`` (default 0).
    instance : int, optional
        The family's instance.
    render_mode : {None, "rgb_array", "human"}
        ``"rgb_array"``: :meth:`render` returns the frame (the scene of :mod:`mpc.plots`, the trail, the robot,
        the reference's next points); ``"human"``: each reset and step shows it in a window (needs an interactive
        matplotlib backend).
    **options
        :class:`EnvOptions` fields.

    Raises
    ------
    OptionError
        An unknown option, a value out of its bounds, a bad scenario or family choice, or ``"human"`` without a
        display.
    """

    metadata: dict[str, Any] = {"render_modes": ["human", "rgb_array"], "render_fps": 2}

    def __init__(
        self,
        scenario: Any = None,
        family: str | None = None,
        instance: int | None = None,
        render_mode: str | None = None,
        **options: Any,
    ):
        self.settings = EnvOptions.build("Tracking-v0", options)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise OptionError(f"Tracking-v0: render_mode: must be one of None, rgb_array, human, got {render_mode!r}")
        from .render import check_display, has_display

        if render_mode == "human":
            check_display()
        self.scenario = resolve_scenario(scenario, family, instance)
        sc, o = self.scenario, self.settings
        # "human" where a display exists (Gymnasium's checker makes the env in every mode listed here)
        modes = ["human", "rgb_array"] if has_display() else ["rgb_array"]
        self.metadata = {**type(self).metadata, "render_modes": modes, "render_fps": max(1, round(1.0 / sc.dt))}
        self.render_mode = render_mode
        self.cost = TrackingCost.from_weights(sc.cost)
        self.horizon_points = int(o.reference_points or sc.cost.horizon)
        low, high = np.asarray(sc.limits.u_min, dtype=np.float64), np.asarray(sc.limits.u_max, dtype=np.float64)
        self._bounds = ((float(low[0]), float(high[0])), (float(low[1]), float(high[1])))
        self.action_space = spaces.Box(low, high, (2,), np.float64)
        self.observation_space = observation_space(self.horizon_points, o.disc_slots, o.agent_slots)
        self.plant = Plant(sc, noise=o.noise, steps=o.steps)
        #: how many episodes have started (a bound policy restarts its controller when it changes)
        self.episode = 0
        self._terminated = False
        self._renderer: Any = None

    # ------------------------------------------------------------------ the Env API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict, dict]:
        """Start an episode.

        Parameters
        ----------
        seed : int, optional
            The noise seed: the episode meets the noise of ``simulate(..., seed=seed)``; it also seeds the
            environment's generator (``np_random``), from which a ``reset()`` without a seed draws its noise seed.
        options : dict, optional
            Not used (Gymnasium's signature).

        Returns
        -------
        tuple
            The first observation and the info (``step`` 0, ``noise_seed``).
        """
        super().reset(seed=seed)
        noise_seed = int(seed) if seed is not None else int(self.np_random.integers(_SEED_SPACE))
        o = self.settings
        self.plant.reset(noise_seed, o.noise, o.steps)
        self.episode += 1
        self._terminated = False
        if self.render_mode == "human":
            self.render()
        return self.observe(), {"step": 0, "noise_seed": noise_seed}

    def step(self, action: Any) -> tuple[dict, SupportsFloat, bool, bool, dict]:
        """Apply ``action`` (clipped to the bounds) for one step of ``dt``.

        Returns
        -------
        tuple
            ``(observation, reward, terminated, truncated, info)`` as the module docstring defines them.

        Raises
        ------
        RuntimeError
            The episode has ended (terminated or truncated): call :meth:`reset`.
        """
        self.check_running()
        plant = self.plant
        u = self.clip_action(action)
        k = plant.k
        e = self.scenario.error(plant.state, k)
        stage = float(self.cost.stage(e, u))
        x = plant.step(u)
        clearance = float(self.scenario.clearance(x[:2]))
        hit = clearance < 0.0
        o = self.settings
        reward = -stage - (o.collision_penalty if hit else 0.0)
        terminated = bool(hit and o.terminate_on_collision)
        truncated = plant.done and not terminated
        self._terminated = terminated
        info: dict[str, Any] = {
            "step": plant.k,
            "action": u,
            "stage_cost": stage,
            "collision": hit,
            "constraint_violation": int(hit),
            "clearance": clearance,
            "position_error": float(np.linalg.norm(x[:2] - plant.references[plant.k, :2])),
        }
        if terminated or truncated:
            info["metrics"] = self.metrics()
        if self.render_mode == "human":
            self.render()
        return self.observe(), reward, terminated, truncated, info

    def render(self) -> np.ndarray | None:
        """The current frame as an ``(h, w, 3)`` uint8 array (``rgb_array``), or shown in a window (``human``);
        None without a render mode."""
        if self.render_mode is None:
            gymnasium.logger.warn("Tracking-v0: render() without a render_mode; make the env with render_mode=...")
            return None
        if self._renderer is None:
            from .render import Renderer

            self._renderer = Renderer(self.scenario, self.plant, human=self.render_mode == "human")
        frame = self._renderer.frame(self.horizon_points)
        return frame if self.render_mode == "rgb_array" else None

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ------------------------------------------------------------------ pieces
    def check_running(self) -> None:
        """Refuse a step after the episode's end (terminated or truncated): one :class:`RuntimeError`."""
        if self._terminated or self.plant.done:
            raise RuntimeError("Tracking-v0: the episode has ended; call reset() before step()")

    def clip_action(self, action: Any) -> np.ndarray:
        """``action`` as the control the environment applies: float64 ``(2,)``, clipped to the bounds.

        Raises
        ------
        ValueError
            An action of another shape, or not finite.
        """
        u = np.array(action, dtype=np.float64)
        if u.shape != (2,):
            raise ValueError(f"Tracking-v0: the action must be two finite numbers (v, w), got {action!r}")
        for i in (0, 1):  # scalar reads: this runs every step, also under the shield's wrapper
            a, lo, hi = float(u[i]), self._bounds[i][0], self._bounds[i][1]
            if not math.isfinite(a):
                raise ValueError(f"Tracking-v0: the action must be two finite numbers (v, w), got {action!r}")
            if a < lo or a > hi:  # an action within the bounds is applied as it is, to the bit
                u[i] = lo if a < lo else hi
        return u

    def observe(self) -> dict[str, np.ndarray]:
        """The observation at the current step (module docstring)."""
        plant, sc = self.plant, self.scenario
        k = plant.k
        x = plant.state.copy()
        refs = sc.reference_at(np.arange(k + 1, k + 1 + self.horizon_points))
        ref = np.empty((self.horizon_points, 3))
        ref[:, :2] = to_robot_frame(x, refs[:, :2])
        ref[:, 2] = wrap_angle(refs[:, 2] - x[2])
        xmin, xmax, ymin, ymax = sc.limits.workspace
        obs = {
            "state": x,
            "error": sc.error(x, k),
            "reference": ref,
            "discs": self._discs(x),
            "walls": np.array([x[0] - xmin, xmax - x[0], x[1] - ymin, ymax - x[1]]),
            "time": np.array([min(k / plant.steps, 1.0)]),
        }
        if self.settings.agent_slots:
            obs["agents"] = self._agents(x)
        return obs

    def _agents(self, x: np.ndarray) -> np.ndarray:
        """The ``agents`` entry: the nearest agents by the gap to their edge, robot frame, zero rows after them."""
        out = np.zeros((self.settings.agent_slots, len(AGENT_FIELDS)))
        snap = self.plant.snapshot()
        if snap is None or not snap.n:
            return out
        gap = np.linalg.norm(snap.positions - x[:2], axis=1) - snap.radii
        order = np.argsort(gap, kind="stable")[: len(out)]
        n = len(order)
        c, s = math.cos(x[2]), math.sin(x[2])
        v = snap.velocities[order]
        out[:n, 0] = 1.0
        out[:n, 1:3] = to_robot_frame(x, snap.positions[order])
        out[:n, 3] = c * v[:, 0] + s * v[:, 1]
        out[:n, 4] = -s * v[:, 0] + c * v[:, 1]
        out[:n, 5] = snap.radii[order]
        return out

    def _discs(self, x: np.ndarray) -> np.ndarray:
        """The ``discs`` entry: the nearest discs by clearance, robot frame, zero rows after them."""
        sc = self.scenario
        out = np.zeros((self.settings.disc_slots, len(DISC_FIELDS)))
        if not sc.obstacles:
            return out
        centers, radii = sc.obstacle_centers, sc.obstacle_radii
        clear = np.linalg.norm(centers - x[:2], axis=1) - radii
        order = np.argsort(clear, kind="stable")[: len(out)]
        n = len(order)
        out[:n, 0] = 1.0
        out[:n, 1:3] = to_robot_frame(x, centers[order])
        out[:n, 3] = radii[order]
        out[:n, 4] = clear[order]
        return out

    def metrics(self) -> dict[str, Any]:
        """The episode so far as ``summary.json`` reads a run (:func:`mpc.metrics.compute_metrics`)."""
        p = self.plant
        k = p.k
        if k == 0:
            return {}
        return compute_metrics(self.scenario, p.states[: k + 1], p.references[: k + 1], p.controls[:k])
