"""Candidate plans, one per homotopy class of the nearby obstacles, and the choice among them.

A local CEC passes an obstacle on whichever side its warm start favours.  Here, at each step:

**Obstacles that matter.**  Disc ``i`` (centre ``c_i``, radius plus safety margin ``R_i``) matters when
its boundary comes within ``d`` (``candidate_distance``) of the reference window or of the nominal plan
(points ``t >= 1``), ``min_t ||p_t - c_i|| - R_i <= d``, and the window has not already passed it; the
``K`` (``candidate_discs``) nearest are kept.
With none, the controller takes its usual single step, unchanged.

**Classes.**  Beside disc ``i`` the reference runs along ``t_i`` (the unit heading of the window point
nearest ``c_i``; ``n_i`` its left normal).  A plan passes the disc on the left (``+1``) or on the right
(``-1``): the sign of ``n_i . (p - c_i)`` at the plan point most nearly abreast of ``c_i`` (smallest
``|t_i . (p - c_i)|``).  A class is a tuple of ``(obstacle, side)`` pairs, so ``k`` obstacles give
``2^k`` classes; a disc the robot is already beside (``|along| < R_i'``, ``|lateral| >= R_i``) has one.

**Candidates.**  The incumbent is the controller's usual step from its shifted plan, in the class
that plan is in.  Every other class is solved once (QP: ``sqp_iters`` QPs, RTI one, no converged
re-solve; NLP: one solve) from its own last solution shifted (:class:`ClassMemory`), or from a fresh
nominal where it has none.  A plan is *blocked* when it ends just before a nearby disc that the window
has passed, covering less than ``stall_ratio`` of the window's path length; a blocked incumbent is
dropped and every class starts from its fresh nominal.

**Fresh nominal** (:meth:`CandidatePlanner.nominal`): the reference window with its points abreast of
disc ``i`` (``a = max(|along| - lead, 0) < R_i' = R_i + push``, ``lead`` half a step at full speed) on
the wrong side, or nearer the axis than ``sqrt(R_i'^2 - a^2)``, moved out to that offset on the
class's side; then followed from the measured state through the dynamics by a pursuit law (speed: the
way to the next point projected on the heading; turn: towards the point after), so it starts at the
robot, moves, and passes the disc on the class's side.  With ``skirt`` (the QP's default), where the
straight way to the next point runs into an obstacle (radius without margin) the nominal heads along
the obstacle's tangent on the class's side instead, and no step goes further along the heading than is
clear of the obstacles: a robot facing a disc at close range turns before it drives, so the nominal,
and the QP's half-spaces built at its points, never run through the disc.  (A tangent half-space at a
point inside the disc faces sideways: it does not penalise driving on into the disc, and a plan from
such a nominal did.)

**Tangent side (QP).**  The half-space of disc ``i`` at stage ``t`` is tangent at the projection of the
nominal point, unless that point's direction from the centre is more than ``SIDE_ANGLE`` away from the
class's side ``s n_i`` (before, behind or beside the disc on the other side): then the tangent point
is the one at that angle on the class's side (:func:`sided_halfspaces`).  So the class's half-spaces
lie on its side (choosing the class is choosing a convex piece of the free space), and a plan stopped
before the disc can slide along its half-space's boundary, round the disc.

**Unblock** (``unblock``, with ``candidates`` off): the obstacles are looked at every step, but the
candidates are solved only at a step whose shifted plan is blocked; elsewhere the controller takes its
usual single step, bit for bit, and the classes' memory is cleared (:meth:`CandidatePlanner.skip`).

**Selection** (:class:`ClassSelector`).  A candidate costs its controls rolled out through the dynamics
from the measured state: the tracking cost plus the slack penalty times the violations of the margin
discs and box (a QP's tolerance-sized slacks and its linearisation's defects do not decide), plus
:data:`COLLISION_COST` times how deep the rollout goes into the discs themselves or out of the box.  The
last term is why a plan stopped a few centimetres inside a margin beats one that plunges through the
disc: summed over the horizon, the margin's penalty alone can favour the plunge (a local NLP solution
with large slacks).  The cheapest wins, except that the incumbent (the cheapest candidate consistent
with the previous choice on the obstacles both know) is kept unless the best is cheaper by the relative
``switch_margin``.  **Stall guard**: if over ``stall_steps`` steps the robot moved less than
``stall_ratio`` times the reference's path length while a disc lies just ahead (before it, its margin
within ``d``), the other side of the nearest disc is forced for ``stall_steps`` steps, by a candidate
whose rollout does not collide (none: the choice is by cost).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Hashable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ..cost import TrackingCost
from ..dynamics import unicycle_rollout, unicycle_step
from ..geometry import box_distance, disc_distances, tangent_halfspaces, wrap_angle
from ..options import Options, option
from ..scenario import Scenario

#: a homotopy class: ((obstacle index, side), ...) sorted by index; side +1 = left, -1 = right
ClassKey = tuple

#: a candidate's cost per metre its rollout goes into an obstacle or out of the box (not just into the
#: safety margin): far above any tracking cost, so a plan that collides never beats one that does not
COLLISION_COST = 1e7


#: "no progress" for the stall guard and a blocked plan: moved less than this fraction of the reference's path length
STALL_RATIO = 0.25
#: a fresh nominal's points are pushed this far (m) beyond the margin disc
PUSH = 0.05


@dataclass(frozen=True)
class CandidateOptions(Options):
    """The candidate plans' options (one per homotopy class of the nearby discs; the module docstring).

    A group of a controller's options: the controller's class inherits it (and may redeclare
    ``candidates`` or ``skirt`` with its own default); :class:`CandidatePlanner` reads these fields.
    """

    GROUP: ClassVar[str] = "candidate plans"
    ALIASES: ClassVar[dict[str, str]] = {
        "homotopy": "candidates",
        "homotopy_k": "candidate_discs",
        "homotopy_d": "candidate_distance",
    }

    candidates: bool = option(True, "one per side of each nearby disc, the cheapest rolled out kept")
    candidate_discs: int = option(2, "at most this many nearest discs define the classes (2^K candidates)", minimum=1)
    candidate_distance: float = option(
        0.3,
        "a disc matters when its margin disc is within this distance (m) of the reference window or the plan",
        minimum=0.0,
    )
    switch_margin: float = option(
        0.1,
        "keep the previous class unless another is cheaper by this relative margin (< 1)",
        minimum=0.0,
        maximum=1.0,
        exclusive="maximum",
    )
    stall_steps: int = option(
        8,
        "no progress over this many steps with a disc ahead forces its other side (0: off)",
        minimum=0,
    )
    unblock: bool = option(
        False,
        "with candidates off: a step whose shifted plan is stopped by a disc (blocked) still solves the "
        "candidate plans, from fresh nominals",
    )
    skirt: bool = option(
        False,
        "a fresh nominal whose way runs into a disc turns along its edge on the class's side",
    )

    @property
    def candidates_active(self) -> bool:
        """Whether a step looks for nearby discs at all (every step, or for ``unblock``)."""
        return bool(self.candidates or self.unblock)

    def validate(self) -> None:
        super().validate()
        self.inert(
            ("candidate_discs", "candidate_distance", "switch_margin", "stall_steps", "skirt"),
            self.candidates_active,
            "without candidate plans",
            "set candidates=true (or unblock=true)",
        )
        self.inert("unblock", not self.candidates, "with candidates on (they are solved every step)", "drop it")


@dataclass(frozen=True)
class Nearby:
    """The obstacles that matter at one step, nearest first, with the reference's frame beside each."""

    index: np.ndarray  # (k,) obstacle indices
    centers: np.ndarray  # (k, 2)
    radii: np.ndarray  # (k,) radius plus safety margin
    tangent: np.ndarray  # (k, 2) reference direction of travel beside each
    normal: np.ndarray  # (k, 2) its left normal

    def frame(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Along-track and lateral coordinates of points ``(N, 2)`` relative to each disc, ``(N, k)`` each."""
        rel = xy[:, None, :] - self.centers
        return (rel * self.tangent).sum(-1), (rel * self.normal).sum(-1)


def class_label(key: ClassKey) -> str:
    """``((0, 1), (3, -1))`` -> ``"0L3R"``; the empty class (no obstacle near) is ``""``."""
    return "".join(f"{i}{'L' if s > 0 else 'R'}" for i, s in key)


def consistent(a: ClassKey, b: ClassKey) -> bool:
    """Whether two classes agree on every obstacle both name."""
    sb = dict(b)
    return all(sb.get(i, s) == s for i, s in a)


#: a class's half-space normals lie within this angle of its side's lateral normal (radians)
SIDE_ANGLE = np.radians(75.0)


def sided_halfspaces(
    points: np.ndarray, centers: np.ndarray, radii: np.ndarray, directions: np.ndarray, near: Nearby, sides: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`mpc.geometry.tangent_halfspaces` at ``points`` ``(T, 2)``, with the tangent points of the
    nearby discs on the class's ``sides`` (``(k,)``, +1 left, -1 right).

    The outward normal of disc ``i`` at a point is the direction from its centre; measured from the
    class's lateral normal ``s n_i``, its angle is clamped to ``[-SIDE_ANGLE, SIDE_ANGLE]``: points on the
    class's side keep their exact linearisation, points before, behind or on the other side of the disc
    get a tangent on the class's side, whose boundary the plan can slide along around the disc.
    """
    a, b = tangent_halfspaces(points, centers, radii, directions)
    along, lat = near.frame(points)
    # angle of (p - c) from s n, positive towards -t (before the disc): atan2(-along, s lat)
    psi = np.arctan2(-along, sides * lat)
    clamped = np.clip(psi, -SIDE_ANGLE, SIDE_ANGLE)
    change = np.abs(psi) > SIDE_ANGLE
    if change.any():
        cs, sn = np.cos(clamped), np.sin(clamped)
        for j, i in enumerate(near.index):  # k <= K nearby discs
            rows = change[:, j]
            if rows.any():
                normal = cs[rows, j, None] * (sides[j] * near.normal[j]) - sn[rows, j, None] * near.tangent[j]
                a[rows, i] = normal
                b[rows, i] = normal @ near.centers[j] + near.radii[j]
    return a, b


class ClassMemory:
    """Each class's last solution, kept from one step to the next (the caller shifts it when used)."""

    def __init__(self) -> None:
        self._plans: dict[ClassKey, Any] = {}

    def get(self, key: ClassKey) -> Any:
        return self._plans.get(key)

    def replace(self, plans: Mapping[ClassKey, Any]) -> None:
        """This step's solutions; classes not solved this step are forgotten."""
        self._plans = dict(plans)

    def clear(self) -> None:
        self._plans = {}

    def __len__(self) -> int:
        return len(self._plans)


class ClassSelector:
    """The choice among candidates: lowest cost with hysteresis, and the stall guard."""

    def __init__(self, options: CandidateOptions) -> None:
        self.options = options
        self.reset()

    def reset(self) -> None:
        self.previous: ClassKey | None = None
        self.forced: tuple[int, int, int] | None = None  # (obstacle, side, last step it holds)
        self._track: deque = deque(maxlen=self.options.stall_steps + 1)  # (position, reference path length)
        self._path = 0.0
        self.stalls = 0
        self.last_costs: dict[ClassKey, float] = {}  # the candidates' costs at the last choice

    def blocked(self, position: np.ndarray, near: Nearby) -> bool:
        """Whether a nearby disc lies just ahead of ``position``: before it, its margin within ``d``."""
        along, lat = near.frame(np.asarray(position[:2], dtype=float)[None])
        return bool(
            ((along[0] < 0.0) & (np.hypot(along[0], lat[0]) - near.radii <= self.options.candidate_distance)).any()
        )

    def observe(self, k: int, position: np.ndarray, ref_step: float, near: Nearby | None) -> bool:
        """Record step ``k``; returns True (and forces the other side of the nearest obstacle) on a stall."""
        n = self.options.stall_steps
        if self.forced is not None and k > self.forced[2]:
            self.forced = None
        if not n:
            return False
        self._track.append((np.array(position[:2], dtype=float), self._path))
        self._path += float(ref_step)
        if near is None or len(self._track) <= n or not self.blocked(position, near):
            return False
        (p_old, s_old), (p_now, s_now) = self._track[0], self._track[-1]
        travelled_ref = s_now - s_old
        if travelled_ref <= 1e-9 or np.linalg.norm(p_now - p_old) >= STALL_RATIO * travelled_ref:
            return False
        nearest = int(near.index[0])
        side = dict(self.previous or ()).get(nearest)
        if side is None:  # no class chosen for it yet: the side the robot is on now
            _, lat = near.frame(p_now[None])
            side = 1 if lat[0, 0] >= 0 else -1
        self.forced = (nearest, -side, k + n)
        self._track.clear()
        self.stalls += 1
        return True

    def choose(self, costs: Mapping[ClassKey, float], colliding: frozenset = frozenset()) -> ClassKey:
        """The class to apply among candidates ``{class: cost}`` (finite costs only); a forced side is
        not taken by a candidate in ``colliding`` (whose rollout enters an obstacle)."""
        self.last_costs = pool = dict(costs)
        if self.forced is not None:
            obstacle, side = self.forced[:2]
            obeying = {c: v for c, v in pool.items() if dict(c).get(obstacle) == side and c not in colliding}
            pool = obeying or pool
        best = min(pool, key=pool.__getitem__)
        if self.previous is not None:
            incumbents = [c for c in pool if consistent(c, self.previous)]
            if incumbents:
                incumbent = min(incumbents, key=pool.__getitem__)
                if not pool[best] < (1.0 - self.options.switch_margin) * pool[incumbent]:
                    best = incumbent
        self.previous = best
        return best


class CandidatePlanner:
    """Per-step geometry of the classes for one scenario, with the memory and the selector."""

    def __init__(self, scenario: Scenario, options: CandidateOptions) -> None:
        self.options = options
        self.centers = scenario.obstacle_centers
        self.obstacle_radii = scenario.obstacle_radii
        self.radii = scenario.obstacle_radii + scenario.safety_margin
        self.u_min, self.u_max, self.dt = scenario.limits.u_min, scenario.limits.u_max, scenario.dt
        m = scenario.safety_margin
        xmin, xmax, ymin, ymax = scenario.limits.workspace
        self.box = scenario.limits.workspace
        self.workspace = (xmin + m, xmax - m, ymin + m, ymax - m)  # the box the rollouts keep to
        self.memory = ClassMemory()
        self.selector = ClassSelector(options)

    def reset(self) -> None:
        self.memory.clear()
        self.selector.reset()

    def observe(self, k: int, x: np.ndarray, window: np.ndarray, E: np.ndarray) -> Nearby | None:
        """Step ``k`` at state ``x``, nominal errors ``E`` against ``window``: the obstacles that define
        this step's classes (None: one plan, as with candidates off); feeds the stall guard."""
        near = self.nearby(window, E[:, :2] + window[:, :2])
        self.selector.observe(k, x, float(np.hypot(*(window[1, :2] - window[0, :2]))), near)
        if near is None:
            self.skip()
        return near

    def for_step(self, near: Nearby | None, blocked: bool) -> Nearby | None:
        """The obstacles this step solves candidates for: ``near`` with ``candidates`` on; with ``unblock``
        alone, ``near`` at a ``blocked`` step, else None (and :meth:`skip`)."""
        if near is None or self.options.candidates or blocked:
            return near
        self.skip()
        return None

    def skip(self) -> None:
        """This step solves no candidates: the classes' plans and the previous choice are forgotten (a
        class's memory is shifted by one step when used, so it must be the last step's)."""
        self.memory.clear()
        self.selector.previous = None

    def begin(
        self, near: Nearby, x: np.ndarray, window: np.ndarray, E: np.ndarray | None, incumbent: Any
    ) -> tuple[dict, list]:
        """A candidate step: ``({class: solution}`` holding the ``incumbent`` (plan errors ``E``; None if
        it failed) in the class its plan passes, ``[the other classes to solve]``)."""
        solved: dict = {}
        if E is not None:
            solved[self.sides(E[:, :2] + window[:, :2], near)] = incumbent
            if self.selector.previous is None:
                self.selector.previous = next(iter(solved))
        return solved, [key for key in self.classes(near, x) if key not in solved]

    def finish(
        self,
        x: np.ndarray,
        window: np.ndarray,
        solved: dict,
        U: np.ndarray,
        cost,
        penalty: float,
        terminal: Callable[[np.ndarray], np.ndarray] | None = None,
        drop: frozenset = frozenset(),
        extra: Callable[[np.ndarray], np.ndarray] | None = None,
    ) -> ClassKey | None:
        """Choose among the ``solved`` classes (controls ``U`` ``(n, T, 2)`` in their order) and keep
        every class's solution for the next step; returns the chosen class (``terminal``, ``extra``: as in
        :meth:`rollout_costs`).  The classes in ``drop`` (plans cut short by a deadline) whose rollout enters
        a disc are removed from ``solved`` first; None (and no memory kept) if that leaves none."""
        values, depth = self.rollout_costs(x, window, U, cost, penalty, terminal, extra)
        costs, colliding = {}, set()
        for key, value, dep in zip(list(solved), values.tolist(), depth, strict=True):
            if dep > 0.0 and key in drop:
                del solved[key]
                continue
            costs[key] = value
            if dep > 0.0:
                colliding.add(key)
        if not solved:
            self.memory.clear()
            return None
        key = self.selector.choose(costs, frozenset(colliding))
        self.memory.replace(solved)
        return key

    # ------------------------------------------------------------------ geometry
    def nearby(self, window: np.ndarray, plan_xy: np.ndarray | None) -> Nearby | None:
        """The obstacles that matter for the reference window ``(T+1, 3)`` and plan positions, or None."""
        if not self.options.candidates_active or not len(self.centers):
            return None
        ref_xy = window[1:, :2]
        pts = ref_xy if plan_xy is None else np.vstack([ref_xy, plan_xy[1:]])
        rel = pts[:, None, :] - self.centers  # (N, n_obs, 2)
        dist = np.sqrt((rel * rel).sum(-1))
        gap = (dist - self.radii).min(axis=0)
        candidates = np.flatnonzero(gap <= self.options.candidate_distance)
        if not candidates.size:
            return None
        nearest_ref = dist[: len(ref_xy), candidates].argmin(axis=0)
        heading = window[1:, 2][nearest_ref]
        tangent = np.column_stack([np.cos(heading), np.sin(heading)])
        along = (rel[:, candidates] * tangent).sum(-1)
        ahead = (along <= self.radii[candidates]).any(axis=0)  # not yet passed by window and plan
        keep = np.flatnonzero(ahead)
        if not keep.size:
            return None
        keep = keep[np.argsort(gap[candidates[keep]], kind="stable")][: self.options.candidate_discs]
        idx = candidates[keep]
        order = np.argsort(idx)  # canonical order of a class's pairs
        idx, tangent = idx[order], tangent[keep][order]
        return Nearby(
            index=idx,
            centers=self.centers[idx],
            radii=self.radii[idx],
            tangent=tangent,
            normal=np.column_stack([-tangent[:, 1], tangent[:, 0]]),
        )

    def sides(self, xy: np.ndarray, near: Nearby) -> ClassKey:
        """The class of a plan with positions ``(T+1, 2)``."""
        along, lat = near.frame(xy)
        j = np.abs(along).argmin(axis=0)
        s = np.where(lat[j, np.arange(len(near.index))] >= 0.0, 1, -1)
        return tuple((int(i), int(v)) for i, v in zip(near.index, s, strict=True))

    def classes(self, near: Nearby, position: np.ndarray) -> list[ClassKey]:
        """Every class of the nearby discs, one side only for a disc the robot is already beside."""
        along, lat = near.frame(np.asarray(position[:2], dtype=float)[None])
        beside = (np.abs(along[0]) < near.radii + PUSH) & (np.abs(lat[0]) >= near.radii)
        options = [((int(np.sign(lat[0, j])) or 1,) if beside[j] else (1, -1)) for j in range(len(near.index))]
        grids = np.meshgrid(*[np.array(o) for o in options], indexing="ij")
        sides = np.stack([g.ravel() for g in grids], axis=1)
        return [tuple((int(i), int(v)) for i, v in zip(near.index, row, strict=True)) for row in sides]

    def nominal(self, key: ClassKey, near: Nearby, e0: np.ndarray, window: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A class's fresh candidate nominal ``(E (T+1, 3), U (T, 2))``: the reference window pushed out
        of each nearby disc on the class's side, followed from the measured error ``e0`` by a pursuit
        law (steer at the next pushed point, speed to reach it, both clipped) through the dynamics."""
        xy = window[:, :2].copy()
        sides = dict(key)
        reach = near.radii + PUSH
        lead = 0.5 * self.u_max[0] * self.dt  # the circle's arc starts this much early: the pursuit lags a step
        for j, i in enumerate(near.index):  # k <= K nearby discs
            s = sides[int(i)]
            along, lat = near.frame(xy)
            along, lat = along[:, j], lat[:, j]
            early = np.maximum(np.abs(along) - lead, 0.0)
            room = np.sqrt(np.maximum(reach[j] ** 2 - early**2, 0.0))
            move = (early < reach[j]) & (s * lat < room)
            if move.any():
                xy[move] = (
                    near.centers[j] + along[move, None] * near.tangent[j] + (s * room[move])[:, None] * near.normal[j]
                )
        T, dt = len(window) - 1, self.dt
        X = np.empty((T + 1, 3))
        X[0] = e0 + window[0]
        U = np.empty((T, 2))
        xy = np.vstack([xy, 2.0 * xy[-1:] - xy[-2:-1]])  # one point beyond the window
        for t in range(T):  # T steps of one state, fresh nominals only
            # speed: the heading's projection of the way to the next point; turn: so that the heading
            # points from where this step ends to the point after (the position moves along the old heading)
            p, c, s_ = X[t, :2], np.cos(X[t, 2]), np.sin(X[t, 2])
            gap = xy[t + 1] - p
            dist = float(np.hypot(*gap))
            clear, j = self._clear_speed(p, gap / max(dist, 1e-12)) if self.options.skirt else (np.inf, -1)
            detour = clear * dt < dist
            if detour:
                # the straight way to the next point runs into obstacle j: follow its tangent on the class's
                # side (the side the way leans to, for a disc the class does not name)
                r = p - self.centers[j]
                side = sides.get(j) or (1 if r[1] * gap[0] - r[0] * gap[1] >= 0.0 else -1)
                heading = np.arctan2(-side * r[0], side * r[1])
                v = max(float(dist * np.cos(heading - X[t, 2])), 0.0) / dt
            else:
                v = max(float(gap[0] * c + gap[1] * s_), 0.0) / dt
            v = float(np.clip(v, self.u_min[0], self.u_max[0]))
            if self.options.skirt:
                v = min(v, self._clear_speed(p, np.array([c, s_]))[0])
            if not detour:
                ahead = xy[t + 2] - (p + dt * v * np.array([c, s_]))
                heading = np.arctan2(ahead[1], ahead[0])
            w = np.clip(wrap_angle(heading - X[t, 2]) / dt, self.u_min[1], self.u_max[1])
            U[t] = (v, w)
            X[t + 1] = unicycle_step(X[t], U[t], dt)
        E = X - window
        E[:, 2] = np.unwrap(wrap_angle(E[:, 2]))
        E[:, 2] += e0[2] - E[0, 2]
        return E, U

    def _clear_speed(self, p: np.ndarray, h: np.ndarray) -> tuple[float, int]:
        """The largest speed along the unit heading ``h`` whose step from ``p`` goes no deeper into any
        obstacle (radius ``r_i``, no margin) than ``p`` is, into none from outside, and the obstacle that
        limits it (``inf, -1``: none does).  With ``q = p - c_i`` and ``rho_i = min(||q||, r_i)``, the step
        keeps ``||q + dt v h|| >= rho_i`` for ``dt v`` up to the smaller root of
        ``(dt v)^2 + 2 (h . q) dt v + ||q||^2 - rho_i^2 = 0`` where ``h . q < 0`` (it heads at the disc) and
        the roots are real and apart (its line cuts the circle)."""
        if not len(self.centers):
            return float("inf"), -1
        r = p - self.centers
        dist2 = (r * r).sum(-1)
        rho2 = np.minimum(dist2, self.obstacle_radii**2)
        hr = r @ h
        disc = hr * hr - (dist2 - rho2)
        # a chord shorter than 2 um (a heading tangent at the boundary, to rounding) does not count
        reach = np.where((hr < 0.0) & (disc > 1e-12), -hr - np.sqrt(np.maximum(disc, 0.0)), np.inf)
        j = int(reach.argmin())
        return max(float(reach[j]), 0.0) / self.dt, j

    def stalled(self, E: np.ndarray, window: np.ndarray, near: Nearby) -> bool:
        """A plan blocked by a disc: it ends just before a nearby disc (its margin within ``d``) that the
        reference window has passed, having moved less than ``stall_ratio`` times the window's path."""
        xy = E[:, :2] + window[:, :2]
        along, lat = near.frame(np.vstack([xy[-1:], window[-1:, :2]]))
        blocked = (
            (along[0] < 0.0)
            & (np.hypot(along[0], lat[0]) - near.radii <= self.options.candidate_distance)
            & (along[1] > 0.0)
        )
        if not blocked.any():
            return False
        ref_len = np.linalg.norm(np.diff(window[:, :2], axis=0), axis=1).sum()
        return bool(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum() < STALL_RATIO * ref_len)

    def rollout_costs(
        self,
        x0: np.ndarray,
        window: np.ndarray,
        U: np.ndarray,
        cost: TrackingCost,
        penalty: float,
        terminal: Callable[[np.ndarray], np.ndarray] | None = None,
        extra: Callable[[np.ndarray], np.ndarray] | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(costs, depths)`` of each candidate's controls ``U`` ``(n, T, 2)`` rolled out from ``x0`` through
        the dynamics.  The depth is how far the rollout goes into the obstacles and out of the box, summed over
        its stages (m); the cost is the tracking cost plus ``penalty`` times the margin discs' and box's
        violations plus :data:`COLLISION_COST` times the depth.  ``terminal``: the controller's terminal cost
        of the rolled-out terminal errors ``(n, 3)`` in place of ``l_T``, with ``l_T``'s weight ``gamma^T``
        (the GPI value, ``terminal=gpi``), so that the choice is made with the cost each candidate was
        solved for.  ``extra``: a cost of the rolled-out states ``(n, T+1, 3)`` added to each (the moving agents',
        :meth:`mpc.controllers.agents.AgentStages.plan_cost`)."""
        X = unicycle_rollout(np.broadcast_to(x0, (len(U), 3)), U, self.dt)
        E = X - window
        E[..., 2] = wrap_angle(E[..., 2])
        value = cost.plan_cost(E, U, terminal)
        p = X[:, 1:, :2]
        viol = np.maximum(-box_distance(p, self.workspace), 0.0).sum(-1)
        depth = np.maximum(-box_distance(p, self.box), 0.0).sum(-1)
        if len(self.centers):
            viol += np.maximum(-disc_distances(p, self.centers, self.radii), 0.0).sum((-1, -2))
            depth += np.maximum(-disc_distances(p, self.centers, self.obstacle_radii), 0.0).sum((-1, -2))
        total = value + penalty * viol + COLLISION_COST * depth
        return (total if extra is None else total + extra(X)), depth

    def halfspaces(self, key: ClassKey, near: Nearby, directions: np.ndarray):
        """The ``halfspaces`` callable :meth:`LinearisedQP.linearise` takes, for this class."""
        sides = np.array([s for _, s in key], dtype=float)

        def build(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            return sided_halfspaces(points, self.centers, self.radii, directions, near, sides)

        return build


#: the step extras a controller with candidate plans records: the chosen class and how many candidates solved
CANDIDATE_EXTRAS = ("candidate_class", "candidates")


def step_extras(key: ClassKey | None, n_candidates: int) -> dict[str, Hashable]:
    """What a decision records of the choice (``Decision.extras``; trajectory.csv columns)."""
    return {"candidate_class": class_label(key or ()), "candidates": int(n_candidates)}
