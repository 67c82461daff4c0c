r"""The shield's agent term: the probability that a control meets a moving agent, under the agents' forecast.

The event
---------
At step ``k`` the robot at ``x = (p, theta)`` applies ``u = (v, w)`` and holds it for the look-ahead's ``L`` steps
(``shield_agent_steps``), then stops.  Stopping is the safest continuation against the contacts the robot makes: the
unicycle stops within a step (``v`` from any value to 0), and a walker that runs into a robot at rest makes the
contact, not the robot (passive safety, Fraichard; the metric ``agent_contacts_moving``).  So a control with
``v <= MOVING_SPEED`` (0.05 m/s) meets no one by its own motion (``P = 0``), and the others are judged on the held
steps, at their midpoints and ends (the half steps ``tau_j = j dt / 2``, ``j = 1..2L``), where the robot's mean
position is ``q_j(u)`` (the unicycle's straight segments from ``p``, heading ``theta + l dt w`` on step ``l``).

The probability
---------------
Agent ``i``'s forecast (:class:`mpc.agents.predict.AgentForecast`) gives its centre ``c_ij`` and covariance at
``tau_j``; the robot's own position noise adds ``sigma^2 (floor(j/2) + [j odd]/4) I`` (``l`` whole steps of the
scenario's noise, and a quarter of one at a segment's midpoint).  With ``s_ij`` the combined isotropic spread (the
forecast's widest direction, :meth:`~mpc.agents.predict.AgentForecast.spread`, and the noise's larger axis), the
offset ``q_j - c_ij`` is a 2-D normal of covariance ``s_ij^2 I`` at most, so the robot is inside the agent's disc
(radius ``r_i``) with probability

    P_ij(u) = ncx2_cdf((r_i / s_ij)^2; 2, (||q_j(u) - c_ij|| / s_ij)^2),

the law of :mod:`dp.collision` (its tables, :func:`dp.collision.disc_table`, one per radius and spread, kept).
Over the checkpoints and agents

    P_agents(u) = 1 - prod_{i, j} (1 - P_ij(u))                      (0 where v <= MOVING_SPEED)

The agents are independent (their forecasts are); one agent's checkpoints are positively associated (an agent near
the robot at one half step is likely near at the next), for which the product is an upper bound of the union and
the largest ``P_ij`` a lower one; contact between the checkpoints is not counted.  Tested against Monte Carlo of the
forecast's own model (tests/test_shield_agents.py).  The shield combines it with the static risk ``Q_F`` as
``1 - (1 - Q_F)(1 - P_agents)`` (:mod:`mpc.controllers.shield`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy.special import chndtr

from mpc.agents.predict import AgentForecast
from mpc.agents.track import MOVING_SPEED
from mpc.scenario import Scenario

from .collision import K_SIGMA, TABLE_STEPS, disc_table

#: the tables kept (one per radius and spread); past it they are forgotten and made again
TABLE_CACHE = 512


class DiscLaw:
    """``P(||N(d e_1, s^2 I)|| < r)`` for arrays of ``d`` by groups of one ``(r, s)``: :func:`dp.collision.disc_table`
    interpolated linearly (to about 1e-6: the spreads are wider than the robot noise the tables were sized for),
    each table made once and kept."""

    def __init__(self) -> None:
        self._tables: dict[tuple[float, float], tuple[float, float, np.ndarray]] = {}

    def table(self, r: float, s: float) -> tuple[float, float, np.ndarray]:
        """``(d0, h, g)`` of radius ``r`` and spread ``s``: ``g[n]`` at ``d = d0 + n h``."""
        key = (round(float(r), 12), round(float(s), 12))
        made = self._tables.get(key)
        if made is None:
            if len(self._tables) >= TABLE_CACHE:
                self._tables.clear()
            d0, g = disc_table(key[0], key[1])
            made = self._tables[key] = (d0, key[1] / TABLE_STEPS, g)
        return made

    def __call__(self, d: np.ndarray, r: np.ndarray, s: np.ndarray) -> np.ndarray:
        """The probability at distances ``d`` ``(..., G)`` for the groups' radii ``r`` and spreads ``s`` ``(G,)``."""
        d = np.asarray(d, dtype=float)
        out = np.zeros(d.shape)
        groups: dict[tuple[float, float], list[int]] = {}
        for g, key in enumerate(zip(np.asarray(r).tolist(), np.asarray(s).tolist(), strict=True)):
            groups.setdefault(key, []).append(g)
        for (rg, sg), cols in groups.items():  # the groups of one (radius, spread): a few per step
            col = d[..., cols]
            if sg <= 0.0:  # no spread at all: the indicator
                out[..., cols] = col < rg
                continue
            d0, h, table = self.table(rg, sg)
            f = np.clip((col - d0) / h, 0.0, len(table) - 1.0)
            i = np.minimum(f.astype(np.int64), len(table) - 2)
            t = f - i
            out[..., cols] = np.where(col > rg + K_SIGMA * sg, 0.0, (1.0 - t) * table[i] + t * table[i + 1])
        return out


def exact_law(d: np.ndarray, r: float, s: float) -> np.ndarray:
    """The same probability without a table (scipy's non-central chi-square), for tests."""
    return chndtr((r / s) ** 2, 2.0, (np.asarray(d, dtype=float) / s) ** 2)


class AgentTerm:
    """``P_agents(u)`` of the module docstring for one scenario (its robot noise and time step).

    Parameters
    ----------
    scenario : Scenario
        The time step and the robot's position noise.
    steps : int
        The look-ahead ``L``: steps a control is held before the robot stops.
    """

    def __init__(self, scenario: Scenario, steps: int = 1):
        if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
            raise ValueError(f"the agent term's look-ahead must be a whole number of steps >= 1, got {steps!r}")
        self.dt = float(scenario.dt)
        self.steps = int(steps)
        sigma = float(max(scenario.noise.std[:2]))
        j = np.arange(1, 2 * self.steps + 1)
        #: the robot's own position variance at the checkpoints ``j = 1..2L``
        self.robot_var = sigma**2 * (j // 2 + 0.25 * (j % 2))
        self.v_max = float(scenario.limits.v[1])
        self.law = DiscLaw()

    def path(self, x: np.ndarray, U: np.ndarray) -> np.ndarray:
        """``(m, 2L, 2)``: the robot's mean position at the checkpoints under each control held (module docstring)."""
        U = np.asarray(U, dtype=float)
        L, dt = self.steps, self.dt
        heads = x[2] + dt * np.arange(L)[None, :] * U[:, 1:2]  # (m, L) heading on each step
        step = dt * U[:, :1, None] * np.stack([np.cos(heads), np.sin(heads)], axis=-1)  # (m, L, 2)
        ends = x[:2] + np.cumsum(step, axis=1)
        out = np.empty((len(U), 2 * L, 2))
        out[:, 1::2] = ends
        out[:, 0::2] = ends - 0.5 * step
        return out

    def near(self, x: np.ndarray, forecast: AgentForecast) -> np.ndarray:
        """Indices of the agents the held controls can reach at all (a cheap bound: the robot's and the agent's
        farthest travel, the disc and 8 spreads)."""
        c = forecast.centers[:, 1 : 2 * self.steps + 1]
        s = np.sqrt(forecast.spread()[:, 1 : 2 * self.steps + 1] ** 2 + self.robot_var)
        reach = self.v_max * self.dt * self.steps + forecast.radii[:, None] + K_SIGMA * s
        d = np.linalg.norm(c - np.asarray(x[:2], dtype=float), axis=-1)
        return np.flatnonzero((d < reach).any(axis=1))

    def q(self, x: np.ndarray, U: np.ndarray, forecast: AgentForecast | None) -> np.ndarray:
        """``P_agents`` of each row of ``U`` ``(m, 2)`` at state ``x`` under ``forecast`` (None or no agent: zeros).

        Parameters
        ----------
        x : ndarray
            ``(3,)`` the state.
        U : ndarray
            ``(m, 2)`` controls.
        forecast : AgentForecast or None
            Over at least :attr:`steps` steps.

        Returns
        -------
        ndarray
            ``(m,)`` probabilities in ``[0, 1]``.
        """
        U = np.asarray(U, dtype=float)
        out = np.zeros(len(U))
        if forecast is None or not forecast.n:
            return out
        J = 2 * self.steps
        if forecast.centers.shape[1] < J + 1:
            raise ValueError(f"the forecast covers {forecast.centers.shape[1] - 1} half steps, the term needs {J}")
        idx = self.near(np.asarray(x, dtype=float), forecast)
        moving = U[:, 0] > MOVING_SPEED
        if not len(idx) or not moving.any():
            return out
        path = self.path(np.asarray(x, dtype=float), U[moving])  # (m', J, 2)
        c = forecast.centers[idx, 1 : J + 1]  # (n, J, 2)
        d = np.linalg.norm(path[:, None] - c[None], axis=-1)  # (m', n, J)
        s = np.sqrt(forecast.spread()[idx, 1 : J + 1] ** 2 + self.robot_var)  # (n, J)
        r = np.repeat(forecast.radii[idx], J)
        p = self.law(d.reshape(len(path), -1), r, s.reshape(-1))
        out[moving] = 1.0 - np.prod(1.0 - np.clip(p, 0.0, 1.0), axis=1)
        return out

    def describe(self) -> dict[str, Any]:
        """The look-ahead and the robot's spread at its last checkpoint."""
        return {"steps": self.steps, "robot_std_m": math.sqrt(float(self.robot_var[-1]))}
