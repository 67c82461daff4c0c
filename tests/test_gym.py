"""mpc.gym: the Gymnasium environment against simulate (the same noise, reward = minus the cost, every registered
controller's trajectory to the last bit), its spaces against an independent reading of the state, Gymnasium's own
checker, the shield as a wrapper against the shielded controllers, and bad input refused in one line."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")

import mpc.gym  # noqa: E402  (registers mpc_track/Tracking-v0)
from mpc import Scenario, make_controller, registry, simulate  # noqa: E402
from mpc.errors import OptionError, UnknownSolverError  # noqa: E402
from mpc.experiments import solver_spec  # noqa: E402
from mpc.gym import ENV_ID, RandomAgent, ShieldWrapper, TrackingEnv, filter_metrics, policy, run_episode  # noqa: E402
from mpc.simulate import Plant, draw_noise  # noqa: E402
from mpc.suite.families import generate  # noqa: E402

from dp.grid import preset  # noqa: E402
from dp.policy import save_policy, solve_policy  # noqa: E402
from dp.safety import solve_risk  # noqa: E402

#: the bit-for-bit cases: the golden test's (their GPI policies are the same cache entries)
CASES = (("default", None, 10), ("on-path", 0, 0), ("waypoints", 0, 0))
STEPS = 25


def _scenario(family: str, instance: int | None) -> Scenario:
    return Scenario.default() if family == "default" else generate(family, int(instance or 0))


def _env(family: str, instance: int | None, **options) -> gymnasium.Env:
    where = {} if family == "default" else {"family": family, "instance": instance}
    return gymnasium.make(ENV_ID, **where, **options)


@pytest.fixture(scope="module")
def small_policy(tmp_path_factory):
    """The default scenario's policy on the small grid with its F for H = 20 (a cheap risk model)."""
    sc = Scenario.default()
    pol, _ = solve_policy(sc, preset("small"))
    pol.risks[20], _ = solve_risk(sc, pol, 20)
    return str(save_policy(pol, tmp_path_factory.mktemp("gym") / "small.npz"))


def test_gymnasiums_checker_passes_on_the_default_scenario_and_a_suite_instance():
    from gymnasium.utils.env_checker import check_env

    for where in ({}, {"family": "gate", "instance": 1}):
        env = gymnasium.make(ENV_ID, render_mode="rgb_array", steps=30, **where)
        check_env(env.unwrapped)  # raises on a failed check
        env.close()
    env = gymnasium.make("mpc.gym:" + ENV_ID)  # the module-qualified id imports the package by itself
    assert isinstance(env.unwrapped, TrackingEnv)


def test_the_spaces_and_what_the_observation_says():
    env = _env("field", 0, reference_points=7, disc_slots=10, agent_slots=3)
    obs, info = env.reset(seed=4)
    sc = env.unwrapped.scenario
    assert info == {"step": 0, "noise_seed": 4}
    for _ in range(5):
        obs, *_ = env.step(np.array([0.4, 0.3]))
    assert env.observation_space.contains(obs)
    k, x = env.unwrapped.plant.k, env.unwrapped.plant.state
    np.testing.assert_array_equal(obs["state"], x)
    np.testing.assert_allclose(obs["error"], sc.error(x, k))
    # robot frame back to the world: p + R(theta) d, heading theta + dalpha
    c, s = math.cos(x[2]), math.sin(x[2])
    ref = obs["reference"]
    world = x[:2] + ref[:, :2] @ np.array([[c, s], [-s, c]])
    want = sc.reference_at(np.arange(k + 1, k + 8))
    np.testing.assert_allclose(world, want[:, :2], atol=1e-12)
    np.testing.assert_allclose(np.cos(x[2] + ref[:, 2] - want[:, 2]), 1.0)
    discs = obs["discs"]
    n = len(sc.obstacles)
    assert 4 <= n < 10 and discs[:n, 0].tolist() == [1.0] * n and not discs[n:].any()  # zero rows after them
    assert np.all(np.diff(discs[:n, 4]) >= 0)  # nearest first
    centres = x[:2] + discs[:n, 1:3] @ np.array([[c, s], [-s, c]])
    for (cx, cy), r, clear in zip(centres, discs[:n, 3], discs[:n, 4], strict=True):
        i = int(np.argmin(np.linalg.norm(sc.obstacle_centers - (cx, cy), axis=1)))
        assert np.allclose(sc.obstacle_centers[i], (cx, cy)) and sc.obstacle_radii[i] == r
        assert math.isclose(clear, math.hypot(cx - x[0], cy - x[1]) - r, abs_tol=1e-12)
    xmin, xmax, ymin, ymax = sc.limits.workspace
    np.testing.assert_allclose(obs["walls"], [x[0] - xmin, xmax - x[0], x[1] - ymin, ymax - x[1]])
    assert obs["time"][0] == k / sc.steps
    assert obs["agents"].shape == (3, 6) and not obs["agents"].any()
    # the shapes are the options', never the scenario's
    for where in (("default", None), ("waypoints", 1), ("crossing", 2)):
        e = _env(*where, reference_points=7, disc_slots=10, agent_slots=3)
        assert e.observation_space == env.observation_space
        o, _ = e.reset(seed=0)
        assert e.observation_space.contains(o)
    assert "agents" not in _env("default", None, agent_slots=0).observation_space.spaces
    assert env.action_space.low.tolist() == [0.0, -1.0] and env.action_space.high.tolist() == [1.0, 1.0]


def test_the_noise_is_simulates_and_the_rewards_sum_to_minus_the_cost_and_the_penalties():
    sc = generate("on-path", 0)
    env = _env("on-path", 0, terminate_on_collision=False, collision_penalty=7.5)
    ep = run_episode(env, policy("baseline", env), seed=0)
    run = simulate(sc, make_controller("baseline", sc), seed=0)
    np.testing.assert_array_equal(ep.states, run.states)
    assert ep.truncated and not ep.terminated and ep.steps == sc.steps
    m = run.metrics
    assert m["collisions"] > 0  # the baseline drives through the discs: the penalty counts
    assert math.isclose(-ep.total_reward, m["closed_loop_cost"] + 7.5 * m["collisions"], rel_tol=1e-12)
    assert ep.metrics == m
    # reset(seed) draws simulate's noise; reset() after it draws a seed of its own, reproducibly
    base = env.unwrapped
    env.reset(seed=5)
    np.testing.assert_array_equal(base.plant.disturbances, draw_noise(sc, 5))
    seeds = [env.reset()[1]["noise_seed"] for _ in range(3)]
    env.reset(seed=5)
    assert [env.reset()[1]["noise_seed"] for _ in range(3)] == seeds and len(set(seeds)) == 3
    quiet = _env("default", None, noise=False, steps=3)
    quiet.reset(seed=1)
    assert not quiet.unwrapped.plant.disturbances.any()


def test_a_collision_terminates_the_episode_and_a_step_after_the_end_is_refused():
    env = _env("on-path", 0)
    ep = run_episode(env, policy("baseline", env), seed=0)
    assert ep.terminated and not ep.truncated and ep.metrics["collisions"] == 1
    assert env.unwrapped.scenario.clearance(ep.states[-1, :2]) < 0
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(np.zeros(2))
    env = _env("default", None, steps=4)
    env.reset(seed=0)
    for k in range(4):
        _, reward, terminated, truncated, info = env.step(np.array([2.0, -3.0]))  # clipped to the bounds
        assert info["action"].tolist() == [1.0, -1.0] and truncated == (k == 3) and not terminated
    assert set(info["metrics"]) >= {"closed_loop_cost", "collisions", "final_error", "min_clearance"}
    with pytest.raises(ValueError, match="two finite numbers"):
        _env("default", None).unwrapped.step(np.array([np.nan, 0.0]))
    with pytest.raises(RuntimeError, match="has had its 2 steps"):
        p = Plant(Scenario.default(), steps=2)
        for _ in range(3):
            p.step(np.zeros(2))


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"disc_slot": 3}, "unknown option(s) disc_slot"),
        ({"disc_slots": 0}, "disc_slots: must be >= 1"),
        ({"family": "gates"}, "unknown family 'gates' (did you mean 'gate'?)"),
        ({"family": "gate", "scenario": "x.toml"}, "give scenario or family"),
        ({"instance": 2}, "instance needs a family"),
        ({"render_mode": "video"}, "render_mode: must be one of"),
        ({"render_mode": "human"}, "needs a display"),
        ({"scenario": 3}, "scenario must be a Scenario"),
    ],
)
def test_bad_settings_are_one_line_naming_the_field(options, message, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(OptionError) as info:
        TrackingEnv(**options)
    assert message in str(info.value) and "\n" not in str(info.value)


def _controllers() -> list[str]:
    return [e.name for e in registry.entries()]


@pytest.mark.parametrize("name", _controllers())
def test_every_registered_controller_gives_simulates_trajectory_to_the_last_bit(name):
    entry = registry.get(name)
    if not entry.available:
        pytest.skip(f"{name}: needs {', '.join(entry.missing())}")
    for family, instance, seed in CASES:
        sc = _scenario(family, instance)
        env = _env(family, instance, steps=STEPS, terminate_on_collision=False)
        try:
            agent = policy(name, env)
        except UnknownSolverError as exc:  # pragma: no cover - a backend that cannot be loaded here
            pytest.skip(str(exc))
        ep = run_episode(env, agent, seed)
        run = simulate(sc, make_controller(name, sc), seed=seed, steps=STEPS)
        assert np.array_equal(ep.states, run.states), f"{name} on {sc.name}"
        assert np.array_equal(ep.controls, run.controls), f"{name} on {sc.name}"
        assert ep.cost == run.metrics["closed_loop_cost"]


def test_a_second_episode_restarts_the_controller():
    env = _env("default", None, steps=STEPS)
    agent = policy("osqp", env)
    first = run_episode(env, agent, seed=2)
    run_episode(env, agent, seed=3)
    again = run_episode(env, agent, seed=2)
    np.testing.assert_array_equal(first.states, again.states)
    with pytest.raises(OptionError, match="was built for scenario 'gate-0'"):
        mpc.gym.ControllerPolicy(make_controller("baseline", generate("gate", 0)), env)
    with pytest.raises(OptionError, match="expected a mpc_track/Tracking-v0 environment"):
        policy("baseline", gymnasium.make("CartPole-v1"))


@pytest.mark.parametrize("name", ["baseline", "osqp"])
def test_the_wrapper_is_the_controllers_shield(name, small_policy):
    """A controller driven through ShieldWrapper is the shielded controller of simulate, bit for bit: the same rule,
    and the applied control fed back to the MPC's plan."""
    sc = Scenario.default()
    env = _env("default", None, steps=60, terminate_on_collision=False)
    wrapped = ShieldWrapper(env, eps=0.001, slack=0.001, horizon=20, policy=small_policy)
    ep = run_episode(wrapped, policy(name, wrapped), seed=3)
    c = make_controller(name, sc, shield="dp", shield_policy=small_policy)
    run = simulate(sc, c, seed=3, steps=60)
    np.testing.assert_array_equal(ep.states, run.states)
    assert ep.shield["corrections"] == run.summary()["shield_interventions"] > 0


def test_the_wrappers_info_and_episode_figures(small_policy):
    env = _env("default", None, steps=40, terminate_on_collision=False)
    wrapped = ShieldWrapper(env, policy=small_policy)
    R = np.asarray(env.unwrapped.cost.R)
    agent = RandomAgent(env, seed=8)
    obs, info = wrapped.reset(seed=8)
    corrections, total, largest, done = 0, 0.0, 0.0, False
    while not done:
        action = agent(obs, info)
        obs, reward, terminated, truncated, info = wrapped.step(action)
        done = terminated or truncated
        d = info["action"] - info["proposed_action"]
        np.testing.assert_array_equal(info["proposed_action"], np.clip(action, [0, -1], [1, 1]))
        assert info["intervened"] == bool(d.any())
        assert math.isclose(info["correction"], math.sqrt(d @ R @ d), abs_tol=1e-15)
        assert info["risk"] <= info["risk_applied"] <= max(1e-5, info["risk"] + 1e-5) + 1e-12
        assert info["intervened"] == (info["risk_proposed"] > max(1e-5, info["risk"] + 1e-5))
        assert info["shield_ms"] > 0
        corrections += info["intervened"]
        total += info["correction"]
        largest = max(largest, info["correction"])
    f = info["shield"]
    assert corrections > 0 and f["corrections"] == corrections and f["steps"] == 40
    assert math.isclose(f["correction_total"], total) and f["correction_max"] == largest
    # a budget of one lets everything through: the unwrapped episode, bit for bit
    plain = run_episode(env, RandomAgent(env, 8), 8)
    open_ = run_episode(ShieldWrapper(env, eps=1.0, policy=small_policy), RandomAgent(env, 8), 8)
    np.testing.assert_array_equal(plain.states, open_.states)
    assert open_.shield["corrections"] == 0
    with pytest.raises(OptionError, match="shield_eps: must be > 0"):
        ShieldWrapper(env, eps=0.0, policy=small_policy)
    with pytest.raises(OptionError, match="shield: must be one of none"):
        ShieldWrapper(env, provider="cbf", policy=small_policy)


def test_filter_metrics_pair_the_episodes(small_policy):
    env = _env("default", None, steps=40, terminate_on_collision=False)
    wrapped = ShieldWrapper(env, policy=small_policy)
    plain = [run_episode(env, RandomAgent(env, s), s) for s in (1, 2)]
    shielded = [run_episode(wrapped, RandomAgent(env, s), s) for s in (1, 2)]
    m = filter_metrics(plain, shielded)
    assert m["episodes"] == 2
    assert m["runs_with_violation_without"] == sum(e.metrics["collisions"] > 0 for e in plain)
    assert m["violations_with"] == sum(e.metrics["collisions"] for e in shielded)
    assert m["corrections_per_episode"] == np.mean([e.shield["corrections"] for e in shielded])
    assert m["correction_max"] == max(e.shield["correction_max"] for e in shielded)
    change = [b.cost / a.cost - 1 for a, b in zip(plain, shielded, strict=True)]
    assert math.isclose(m["cost_change_mean"], np.mean(change)) and math.isclose(
        m["cost_change_median"], np.median(change)
    )
    with pytest.raises(ValueError, match="pair the same seeds"):
        filter_metrics(plain, shielded[::-1])


def test_the_random_agent_is_seeded_and_within_the_bounds():
    env = _env("default", None)
    a, b = RandomAgent(env, 3), RandomAgent(env, 3)
    acts = np.array([a() for _ in range(200)])
    np.testing.assert_array_equal(acts, [b() for _ in range(200)])
    assert np.all(acts >= env.action_space.low) and np.all(acts <= env.action_space.high)


def test_rgb_array_frames_show_the_robot_moving():
    env = _env("gate", 0, render_mode="rgb_array", steps=10)
    env.reset(seed=0)
    first = env.render()
    assert first.dtype == np.uint8 and first.ndim == 3 and first.shape[2] == 3
    for _ in range(6):
        env.step(np.array([1.0, 0.0]))
    later = env.render()
    assert later.shape == first.shape and (later != first).any()
    env.close()
    plain = TrackingEnv()
    plain.reset(seed=0)
    assert plain.render() is None  # no render mode: nothing (and a warning)


def test_spec_sheet_variants_and_options_reach_the_controller():
    env = _env("default", None, steps=5)
    agent = policy("osqp[sqp_iters=2]", env)
    assert agent.controller.options.sqp_iters == 2 and agent.name == solver_spec("osqp").solver
    run_episode(env, agent, seed=0)
    assert agent.decision is not None and agent.decision.ok


def test_human_mode_shows_the_frames_in_a_window(monkeypatch):
    """Where a display exists (faked here: pyplot draws on Agg), every reset and step shows the frame."""
    import matplotlib.pyplot as plt

    import mpc.gym.render as render

    monkeypatch.setattr(render, "has_display", lambda: True)
    env = TrackingEnv(render_mode="human", steps=3)
    assert env.metadata["render_modes"] == ["human", "rgb_array"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # Agg cannot show a window: pyplot says so
        env.reset(seed=0)
        env.step(np.array([0.5, 0.0]))
    window = env._renderer._window[0]
    assert plt.fignum_exists(window.number)
    env.close()
    assert not plt.fignum_exists(window.number)


def test_the_agents_slots_hold_the_nearest_agents_in_the_robot_frame_and_runs_stay_simulates():
    from gymnasium.utils.env_checker import check_env

    env = _env("crowd", 2, agent_slots=3, steps=20)  # 12 reactive pedestrians
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env.unwrapped)
    obs, _ = env.reset(seed=7)
    for _ in range(6):
        obs, *_ = env.step(np.array([0.5, 0.2]))
    assert env.observation_space.contains(obs)
    base = env.unwrapped
    x, snap = base.plant.state, base.plant.snapshot()
    rows = obs["agents"]
    assert rows[:, 0].tolist() == [1.0] * 3
    c, s = math.cos(x[2]), math.sin(x[2])
    R = np.array([[c, s], [-s, c]])
    centres = x[:2] + rows[:, 1:3] @ R
    gaps = np.linalg.norm(snap.positions - x[:2], axis=1) - snap.radii
    order = np.argsort(gaps)[:3]
    np.testing.assert_allclose(centres, snap.positions[order], atol=1e-12)
    np.testing.assert_allclose(rows[:, 3:5] @ R, snap.velocities[order], atol=1e-12)
    assert np.all(rows[:, 5] == 0.3) and np.all(np.diff(gaps[order]) >= 0)
    # a controller through the environment among the crowd is simulate's run, to the bit
    sc = base.scenario
    e = _env("crowd", 2, steps=20, terminate_on_collision=False)
    ep = run_episode(e, policy("osqp", e), seed=3)
    run = simulate(sc, make_controller("osqp", sc), seed=3, steps=20)
    np.testing.assert_array_equal(ep.states, run.states)
    frame = TrackingEnv(family="crowd", instance=2, steps=5, render_mode="rgb_array")
    frame.reset(seed=0)
    assert frame.render().shape[2] == 3
