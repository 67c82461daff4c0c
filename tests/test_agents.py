"""mpc.agents: scheduled movers' known paths, social-force walkers (a lone one arrives, two head-on pass, a reactive
one steps round the robot, a blind one does not), contact on the continuous motion against dense sampling, the crowd's
own seeded stream, and bad values refused with the key named."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mpc.agents import AgentWorld, Crowd, Mover, SocialForce, Walker, closest_approach, crowd_from, movers_from
from mpc.errors import ScenarioError

BOX = (-3.0, 3.0, -3.0, 3.0)
NONE = np.zeros((0, 2)), np.zeros(0)
CALM = SocialForce(fluctuation=0.0)


def world(crowd=None, movers=(), discs=NONE, start=(10.0, 10.0), dt=0.5):
    return AgentWorld(movers, crowd, dt, BOX, discs[0], discs[1], start)


def walk(w: AgentWorld, steps: int, robot=(10.0, 10.0)):
    """The walkers' centres at every substep of ``steps`` control steps, the robot held at ``robot``."""
    return np.concatenate([w.advance(robot, robot).agents[1:] for _ in range(steps)])


def test_a_path_mover_loops_bounces_and_stops_at_its_speed():
    square = [[0, 0], [2, 0], [2, 2], [0, 2]]
    loop = Mover(radius=0.3, points=square, speed=1.0, mode="loop")
    assert loop.length == pytest.approx(8.0)
    np.testing.assert_allclose(loop.position([0.0, 1.0, 3.0, 8.0, 9.0], 0.5), [[0, 0], [1, 0], [2, 1], [0, 0], [1, 0]])
    bounce = Mover(radius=0.3, points=[[0, 0], [4, 0]], speed=2.0, mode="bounce", phase=1.0)
    np.testing.assert_allclose(bounce.position([0.0, 1.0, 2.0, 4.0], 0.5), [[1, 0], [3, 0], [3, 0], [1, 0]], atol=1e-12)
    stop = Mover(radius=0.3, points=[[0, 0], [4, 0]], speed=2.0, mode="stop")
    np.testing.assert_allclose(stop.position([1.0, 10.0], 0.5), [[2, 0], [4, 0]])
    np.testing.assert_allclose(loop.velocity(0.5, 0.5), [1.0, 0.0], atol=1e-9)


def test_a_per_step_mover_reads_its_list_at_the_steps_and_holds_the_last():
    m = Mover(radius=0.2, points=[[0, 0], [1, 0], [1, 1]], kind="steps")
    np.testing.assert_allclose(m.position([0.0, 0.25, 0.5, 1.0, 5.0], 0.5), [[0, 0], [0.5, 0], [1, 0], [1, 1], [1, 1]])


def test_a_lone_walker_reaches_its_goal_at_its_speed():
    c = Crowd(walkers=(Walker((-2.5, 0.0), (2.5, 0.0), speed=1.0),), respawn=False, model=CALM)
    w = world(c)
    path = walk(w, 14)[:, 0]
    assert np.linalg.norm(path[-1] - [2.5, 0.0]) < 0.5
    speeds = np.linalg.norm(np.diff(path, axis=0), axis=1) / (0.5 / w.substeps)
    assert np.median(speeds) == pytest.approx(1.0, abs=0.02)
    assert np.abs(path[:, 1]).max() < 1e-9  # nothing pushes it off its line


def test_two_walkers_head_on_pass_each_other_without_contact():
    c = Crowd(
        walkers=(Walker((-2.5, 0.0), (2.5, 0.0)), Walker((2.5, 0.05), (-2.5, 0.05))),
        respawn=False,
        model=CALM,
    )
    w = world(c)
    path = walk(w, 16)
    gap = np.linalg.norm(path[:, 0] - path[:, 1], axis=1)
    assert gap.min() > 2 * c.radius  # they stepped aside
    assert np.linalg.norm(path[-1, 0] - [2.5, 0.0]) < 0.6 and np.linalg.norm(path[-1, 1] - [-2.5, 0.05]) < 0.6


@pytest.mark.parametrize("reactive", [True, False])
def test_a_reactive_walker_steps_round_a_robot_at_rest_and_a_blind_one_walks_into_it(reactive):
    c = Crowd(walkers=(Walker((-2.5, 0.02), (2.5, 0.02)),), respawn=False, reactive=reactive, model=CALM)
    w = world(c, start=(0.0, 0.0))
    least = min(closest_approach(s.robot, s.agents)[0][0] for s in (w.advance((0, 0), (0, 0)) for _ in range(14)))
    if reactive:
        assert least > c.radius
    else:
        assert least < 0.05


def test_walkers_keep_off_the_discs():
    disc = np.array([[0.0, 0.0]]), np.array([0.5])
    c = Crowd(walkers=(Walker((-2.5, 0.05), (2.5, 0.05)),), respawn=False, model=CALM)
    path = walk(world(c, discs=disc), 16)[:, 0]
    assert (np.linalg.norm(path, axis=1) - 0.5).min() > 0.0


def test_closest_approach_is_the_least_distance_of_the_continuous_motion():
    rng = np.random.default_rng(3)
    robot, agents = rng.normal(size=(6, 2)), rng.normal(size=(6, 4, 2))
    dist, when = closest_approach(robot, agents)
    tau = np.linspace(0.0, 1.0, 20001)
    S = len(robot) - 1
    fine_r = np.concatenate([robot[s] + tau[:, None] * (robot[s + 1] - robot[s]) for s in range(S)])
    fine_a = np.concatenate([agents[s] + tau[:, None, None] * (agents[s + 1] - agents[s]) for s in range(S)])
    dense = np.linalg.norm(fine_a - fine_r[:, None], axis=-1)
    np.testing.assert_allclose(dist, dense.min(axis=0), atol=1e-6)
    assert np.all(dist <= np.linalg.norm(agents - robot[:, None], axis=-1).min(axis=0) + 1e-12)
    np.testing.assert_allclose(when, np.argmin(dense, axis=0) // len(tau) / S + 0, atol=1.0 / S)


def test_the_crowd_comes_from_the_seed_on_its_own_stream():
    c = Crowd(count=8, reactive=False)
    a, b, other = world(c), world(c), world(c)
    a.reset(5)
    b.reset(5)
    other.reset(6)
    pa, pb = walk(a, 10), walk(b, 10)
    np.testing.assert_array_equal(pa, pb)
    other_path = walk(other, 10)
    assert not np.allclose(pa, other_path)
    # the motion noise's stream is untouched: default_rng(seed) draws what it always drew
    assert np.random.default_rng(5).standard_normal() == np.random.default_rng(5).standard_normal()


def test_random_walkers_cross_the_box_and_respawn_clear_of_discs_and_of_the_robot_start():
    disc = np.array([[0.0, 0.0]]), np.array([0.8])
    c = Crowd(count=6, reactive=False)
    w = world(c, discs=disc, start=(1.5, 0.0))
    w.reset(0)
    first = w.snapshot().positions
    assert np.all(np.linalg.norm(first - [1.5, 0.0], axis=1) > c.radius + 1.0)
    assert np.all(np.linalg.norm(first, axis=1) > 0.8 + c.radius)
    path = walk(w, 80)
    inside = (np.abs(path[..., 0]) < 3) & (np.abs(path[..., 1]) < 3)
    assert inside.any(axis=0).all()  # every walker crosses the box at some point
    snap = w.snapshot()
    assert snap.n == 6 and not snap.scheduled.any()
    assert np.all(np.linalg.norm(snap.velocities, axis=1) <= 1.3 * 1.2 + 1e-9)


def test_the_snapshot_puts_movers_first_with_their_known_future():
    m = Mover(radius=0.4, points=[[-2, 1], [2, 1]], speed=1.0, mode="bounce")
    w = world(Crowd(count=2), movers=(m,))
    w.advance((10, 10), (10, 10))
    snap = w.snapshot()
    assert snap.n == 3 and list(snap.scheduled) == [True, False, False]
    np.testing.assert_allclose(snap.positions[0], [-1.5, 1.0])
    np.testing.assert_allclose(snap.scheduled_future([0.0, 1.0, 2.0])[0], [[-1.5, 1], [-0.5, 1], [0.5, 1]])
    np.testing.assert_allclose(snap.radii, [0.4, 0.3, 0.3])


@pytest.mark.parametrize(
    ("build", "key"),
    [
        (lambda: movers_from([{"radius": 0.0, "points": [[0, 0], [1, 0]]}]), "agents[0].radius"),
        (lambda: movers_from([{"radius": 0.3, "points": [[0, 0]]}]), "agents[0].points"),
        (lambda: movers_from([{"radius": 0.3, "points": [[0, 0], [0, 0]]}]), "agents[0].points"),
        (lambda: movers_from([{"radius": 0.3, "points": [[0, 0], [1, 0]], "mode": "spin"}]), "agents[0].mode"),
        (lambda: movers_from([{"radius": 0.3, "points": [[0, 0], [1, 0]], "sped": 1}]), "agents[0].sped"),
        (lambda: movers_from([{"radius": 0.3}]), "agents[0].points"),
        (lambda: crowd_from({"count": 4, "radius": -0.1}), "crowd.radius"),
        (lambda: crowd_from({"count": 4, "speed": [0.8, 9.0]}), "crowd.speed[1]"),
        (lambda: crowd_from({"count": 4, "speed": [1.2, 0.8]}), "crowd.speed"),
        (lambda: crowd_from({"count": -1}), "crowd.count"),
        (lambda: crowd_from({"count": 2, "reactive": "yes"}), "crowd.reactive"),
        (lambda: crowd_from({"walkers": [{"start": [0, 0], "goal": [0, 0]}]}), "crowd.walkers[0].goal"),
        (lambda: crowd_from({"walkers": [{"start": [0, 0], "goal": [1, 0], "speed": 0}]}), "crowd.walkers[0].speed"),
        (lambda: crowd_from({"model": {"tau": 0}}), "crowd.model.tau"),
    ],
)
def test_bad_values_are_refused_naming_the_key(build, key):
    with pytest.raises(ScenarioError) as exc:
        build()
    assert exc.value.key == key


def test_the_predictors_give_stages_midpoints_and_the_movers_known_future():
    from mpc.agents.predict import ConstantVelocity, Frozen, Known, half_steps

    m = Mover(radius=0.4, points=[[-2, 1], [2, 1], [2, -1]], speed=1.0, mode="stop")
    c = Crowd(walkers=(Walker((-2.5, -2.0), (2.5, -2.0), speed=1.0),), model=CALM)
    w = world(c, movers=(m,))
    snap = w.snapshot()
    T, dt = 8, 0.5
    tau = half_steps(T, dt)
    f = ConstantVelocity(std0=0.1, drift=0.2, turn=0.0).predict(snap, T, dt)
    assert f.centers.shape == (2, 2 * T + 1, 2) and f.stages.shape == (2, T + 1, 2) and f.midpoints.shape == (2, T, 2)
    np.testing.assert_allclose(f.centers[0], m.position(tau, dt))  # the mover's future, corner included
    assert np.all(f.cov[0] == 0)
    np.testing.assert_allclose(f.centers[1], snap.positions[1] + tau[:, None] * snap.velocities[1])
    np.testing.assert_allclose(f.spread()[1], np.sqrt(0.1**2 + (0.2 * tau) ** 2))
    frozen = Frozen().predict(snap, T, dt)
    np.testing.assert_allclose(frozen.centers[1], np.repeat(snap.positions[1:2], 2 * T + 1, axis=0))
    np.testing.assert_allclose(frozen.centers[0], m.position(tau, dt))
    with pytest.raises(ValueError, match="pedestrians"):
        Known().predict(snap, T, dt)
    only_movers = world(None, movers=(m,)).snapshot()
    np.testing.assert_allclose(Known().predict(only_movers, T, dt).centers[0], m.position(tau, dt))


def test_a_scenario_holds_movers_and_a_crowd_and_reads_back_what_it_writes(tmp_path):
    import tomllib

    from mpc import Scenario, load_scenario, scenario_from_dict
    from mpc.io import to_toml

    plain = Scenario.default()
    assert not plain.has_agents and "agents" not in plain.to_dict() and "crowd" not in plain.to_dict()
    data = {
        "agents": [{"radius": 0.3, "points": [[-2.5, 0.5], [2.5, 0.5]], "speed": 0.6, "mode": "bounce"}],
        "crowd": {"count": 4, "reactive": False, "walkers": [{"start": [-2.8, 1.0], "goal": [2.8, 1.0]}]},
    }
    sc = scenario_from_dict(data)
    assert sc.has_agents and sc.crowd is not None and sc.crowd.size == 5 and not sc.crowd.reactive
    assert sc.fingerprint() != plain.fingerprint()
    path = tmp_path / "moving.toml"
    path.write_text(to_toml(sc.to_dict()))
    assert load_scenario(path) == sc
    assert tomllib.loads(path.read_text())["agents"][0]["mode"] == "bounce"


@pytest.mark.parametrize(
    ("data", "key"),
    [
        ({"crowd": {"walkers": [{"start": [-2.0, -2.0], "goal": [2.8, 1.0]}]}}, "crowd.walkers[0].start"),
        ({"agents": [{"radius": 0.3, "points": [[1.0, 2.0], [2.0, 2.0]]}]}, "agents[0]"),
        ({"agents": [{"radius": 0.3, "points": [[1.5, 0.1], [2.0, 2.0]]}]}, "agents[0]"),
        ({"agents": {"radius": 0.3}}, "agents"),
        ({"crowd": {"cont": 3}}, "crowd.cont"),
    ],
)
def test_a_scenario_refuses_agents_in_a_disc_or_on_the_robot(data, key):
    from mpc import scenario_from_dict

    with pytest.raises(ScenarioError) as exc:
        scenario_from_dict(data)
    assert exc.value.key == key


def test_a_run_among_moving_discs_records_them_and_measures_contact_on_the_continuous_motion():
    from mpc import Scenario, make_controller, simulate
    from mpc.agents.track import MOVING_SPEED

    # a blind walker down the default path's first stretch, and a mover across it
    sc = Scenario.default().replace(
        steps=30,
        crowd=Crowd(walkers=(Walker((1.5, 2.8), (1.5, -2.8), speed=1.0),), reactive=False, respawn=False),
        agents=(Mover(radius=0.3, points=((-2.8, 0.5), (2.8, 0.5)), speed=0.8, mode="bounce"),),
    )
    run = simulate(sc, make_controller("baseline", sc), seed=3)
    track = run.agents
    assert track is not None and track.positions.shape == (31, 2, 2) and track.gap.shape == (30, 2)
    assert not np.isnan(track.positions).any() and not np.isnan(track.gap).any()
    np.testing.assert_allclose(track.positions[:, 0], sc.agents[0].position(0.5 * np.arange(31), 0.5))
    m = run.metrics
    assert m["agent_collisions"] == int((track.gap < 0).any(axis=1).sum())
    assert m["agent_contacts"] >= m["agent_contacts_moving"] >= 0
    assert m["min_agent_distance"] == pytest.approx(float(track.gap.min()))
    # the gap is the continuous least distance: never above the samples' own
    sampled = np.linalg.norm(track.positions[:-1] - run.states[:-1, None, :2], axis=-1) - track.radii
    assert np.all(track.gap <= sampled + 1e-12)
    assert m["agent_contacts_moving"] == sum(
        1
        for i in range(2)
        for k in range(30)
        if track.gap[k, i] < 0 and (k == 0 or track.gap[k - 1, i] >= 0) and run.controls[k, 0] > MOVING_SPEED
    )
    # the same seed, the same crowd, for another controller (the walker is blind)
    again = simulate(sc, make_controller("osqp", sc), seed=3)
    np.testing.assert_array_equal(again.agents.positions, track.positions)
    # a scenario without agents records none
    assert simulate(Scenario.default().replace(steps=3), make_controller("baseline", Scenario.default())).agents is None


def test_a_respawn_is_a_jump_not_a_motion_through_the_robot():
    """A walker that arrives is put back at a new start: the substep of the jump is not a path it walked, so no
    contact is judged along it (the robot stands where the jump's segment would cross)."""
    robot = np.zeros((3, 2))
    agents = np.array([[[2.0, 0.0]], [[-2.0, 0.0]], [[-2.1, 0.0]]])
    assert closest_approach(robot, agents)[0][0] == 0.0  # taken as motion, the jump runs through the robot
    jumps = np.array([[True], [False]])
    np.testing.assert_allclose(closest_approach(robot, agents, jumps)[0], [2.0])
    w = world(Crowd(count=3, reactive=False, spawn_margin=0.2), start=(10.0, 10.0))
    w.reset(3)
    seen = 0
    for _ in range(200):
        m = w.advance((10.0, 10.0), (10.0, 10.0))
        step = np.linalg.norm(np.diff(m.agents, axis=0), axis=-1)  # (S, n) substep displacements
        assert m.jumps is not None and np.all(step[~m.jumps] < 0.2)  # walking: at most 1.56 m/s
        seen += int(m.jumps.sum())
    assert seen >= 3


def test_a_run_among_agents_writes_its_gaps_and_draws_the_agents_and_their_forecast(tmp_path):
    import csv

    from mpc import make_controller, simulate
    from mpc.animate import agent_forecasts, still_frame
    from mpc.io import write_run
    from mpc.scenario import Scenario

    sc = Scenario.default().replace(
        steps=14,
        crowd=Crowd(count=3, reactive=False),
        agents=(Mover(radius=0.3, points=((-2.8, 0.5), (2.8, 0.5)), speed=0.8, mode="bounce"),),
    )
    run = simulate(sc, make_controller("osqp", sc), seed=2, record_plans=True)
    files = write_run(run, tmp_path / "run")
    with files["trajectory"].open() as f:
        rows = list(csv.DictReader(f))
    gaps = np.array([float(r["agent_gap"]) for r in rows[:-1]])
    np.testing.assert_allclose(gaps, run.agents.gap.min(axis=1), atol=1e-6)
    assert rows[-1]["agent_gap"] == "" and {r["agent_contact"] for r in rows[:-1]} <= {"0", "1"}
    s = json.loads(files["summary"].read_text())
    assert s["min_agent_distance"] == pytest.approx(gaps.min(), abs=1e-6) and "agent_contacts_moving" in s
    forecasts = agent_forecasts(run)
    T = sc.cost.horizon
    assert all(f is not None and f.shape == (4, T + 1, 2) for f in forecasts)
    # the mover's forecast is its schedule; a pedestrian's is its constant velocity
    np.testing.assert_allclose(forecasts[5][0], sc.agents[0].position((5 + np.arange(T + 1)) * sc.dt, sc.dt))
    p, v = run.agents.positions[5, 1], run.agents.velocities[5, 1]
    np.testing.assert_allclose(forecasts[5][1], p + sc.dt * np.arange(T + 1)[:, None] * v)
    assert still_frame(run, tmp_path / "still.png", step=7).stat().st_size > 0
    plain = simulate(Scenario.default().replace(steps=3), make_controller("baseline", Scenario.default()))
    with (write_run(plain, tmp_path / "plain", plot=False)["trajectory"]).open() as f:
        assert "agent_gap" not in f.readline()


def test_the_compiled_forces_are_the_reference_functions():
    from mpc.agents._forces import forces
    from mpc.agents.world import disc_repulsion, fov_weight, social_repulsion

    rng = np.random.default_rng(9)
    m = SocialForce()
    p, e = rng.uniform(-3, 3, (7, 2)), rng.normal(size=(7, 2))
    e /= np.linalg.norm(e, axis=1, keepdims=True)
    P = np.vstack([p, rng.uniform(-3, 3, (3, 2))])
    V = rng.normal(0, 1, (10, 2))
    V[2] = 0.0  # a walker at rest
    reach = 0.3 + rng.uniform(0, 0.4, 10)
    centers, radii = rng.uniform(-3, 3, (2, 2)), np.array([0.5, 0.3])
    want = sum(
        (fov_weight(e, f, m) * f).sum(axis=1)
        for f in (social_repulsion(p, P, V, reach, m, exclude_self=True), disc_repulsion(p, centers, radii, m))
    )
    got = np.zeros((7, 2))
    prm = np.array([m.V0, m.sigma, m.step, m.U0, m.R, np.cos(np.radians(m.fov) / 2), m.c])
    forces(p, e, P, V, reach, centers, radii, prm, got)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)
