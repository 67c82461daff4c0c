"""The scenario suite: every family obeys the rules, is deterministic, exports to TOML; runs agree however spread."""

import importlib.util
import json
import math

import numpy as np
import pytest

from mpc.cli import main
from mpc.geometry import wrap_angle
from mpc.io import to_toml
from mpc.scenario import Scenario, WaypointReference, load_scenario
from mpc.suite import FAMILIES, violations
from mpc.suite.families import resample, straight_points
from mpc.suite.report import STALL_ERROR, aggregates, records, stall_fraction
from mpc.suite.runner import SuiteRun, applicable, run_suite, seeds_of

INSTANCES = 200


def _independent_rule_check(sc: Scenario) -> None:
    """The suite's validity rules (the start and the reference clear of the discs and the box by the margin, no
    passage narrower than 2 m + 0.3), written out point by point (not through mpc.suite.checks)."""
    m = sc.safety_margin
    xmin, xmax, ymin, ymax = sc.limits.workspace
    c, r = sc.obstacle_centers, sc.obstacle_radii
    for p in (np.array(sc.start[:2]), sc.reference_at(0)[:2]):
        assert min(p[0] - xmin, xmax - p[0], p[1] - ymin, ymax - p[1]) >= m - 1e-9
        for ci, ri in zip(c, r, strict=True):
            assert math.dist(p, ci) - ri >= m - 1e-9
    ref = sc.reference_at(np.arange(sc.steps + 1))[:, :2]
    assert (ref[:, 0] >= xmin + m - 1e-9).all() and (ref[:, 0] <= xmax - m + 1e-9).all()
    assert (ref[:, 1] >= ymin + m - 1e-9).all() and (ref[:, 1] <= ymax - m + 1e-9).all()
    w = 2 * m + 0.3
    for i in range(len(r)):
        assert min(c[i, 0] - xmin, xmax - c[i, 0], c[i, 1] - ymin, ymax - c[i, 1]) - r[i] >= w - 1e-9
        for j in range(i):
            assert math.dist(c[i], c[j]) - r[i] - r[j] >= w - 1e-9


@pytest.mark.parametrize("name", [n for n, f in FAMILIES.items() if not f.layout_fixed])
def test_every_generated_family_obeys_the_rules_over_200_instances(name):
    fam = FAMILIES[name]
    for i in range(INSTANCES):
        sc = fam(i)
        assert sc.name == f"{name}-{i}"
        assert violations(sc) == []
        _independent_rule_check(sc)
        assert 60 <= sc.steps <= 240 or (not fam.in_all and sc.steps == 2000)


def test_the_warehouse_is_the_scale_case_and_all_leaves_it_out():
    from mpc.suite import select
    from mpc.suite.families import WAREHOUSE_AISLES

    sc = FAMILIES["warehouse"](0)
    assert sc.limits.workspace == (0.0, 100.0, 0.0, 100.0) and len(sc.obstacles) == 50 and sc.steps == 2000
    ref = sc.reference_at(np.arange(sc.steps + 1))
    step = np.linalg.norm(np.diff(ref[:, :2], axis=0), axis=1)
    assert step.max() < 0.25 and np.allclose(step, step[0], rtol=1e-3)  # 0.46 m/s, evenly
    for x in WAREHOUSE_AISLES:  # the tour runs up or down every aisle
        assert np.ptp(ref[np.abs(ref[:, 0] - x) < 0.01, 1]) > 70
    on_path = [o for o in sc.obstacles if np.hypot(*(ref[:, :2] - o.center).T).min() < o.radius]
    assert len(on_path) == 11  # the pallets
    assert "warehouse" not in {f.name for f in select("all")} and select("warehouse")[0].name == "warehouse"
    assert FAMILIES["warehouse"](1).obstacles != sc.obstacles


def test_the_fixed_layout_families_are_the_problem_and_break_only_its_own_wall_gaps():
    default = Scenario.default()
    assert FAMILIES["default"](3) == default.replace(name="default-3")
    # the problem's discs (r 0.5 at (-2, -2) and (1, 2)) leave 0.5 m to the box: the one rule it breaks
    assert [v.split(" leaves")[1] for v in violations(default)] == [
        " a 0.500 m passage to the box, narrower than 0.60 m"
    ] * 2
    for i, factor in enumerate((2, 3, 2, 3)):
        sc = FAMILIES["noise"](i)
        np.testing.assert_allclose(sc.noise.std, factor * np.asarray(default.noise.std))
        assert sc.replace(noise=default.noise, name="default") == default


def test_family_specifics():
    for i in range(30):
        on = FAMILIES["on-path"](i)
        assert 1 <= len(on.obstacles) <= 3
        ref = on.reference_at(np.arange(on.reference.period_steps))[:, :2]
        for o in on.obstacles:  # centred on the reference
            assert np.linalg.norm(ref - o.center, axis=1).min() < 1e-9
            assert 0.25 <= o.radius <= 0.5
        assert 4 <= len(FAMILIES["field"](i).obstacles) <= 8
        gate = FAMILIES["gate"](i)
        a, b = gate.obstacles[:2]
        assert 0.6 - 1e-9 <= math.dist(a.center, b.center) - a.radius - b.radius <= 1.0 + 1e-9
        cross = FAMILIES["crossing"](i)
        assert math.dist(cross.obstacles[0].center, cross.reference.center) <= 0.1 * math.sqrt(2) + 1e-9
        fast = FAMILIES["fast"](i)
        assert 70 <= fast.reference.period_steps <= 80
        r = fast.reference_at(np.arange(fast.steps + 1))[:, :2]
        assert np.linalg.norm(np.diff(r, axis=0), axis=1).max() / fast.dt > fast.limits.v[1]
        far = FAMILIES["far-start"](i)
        curve = far.reference_at(np.arange(far.reference.period_steps))[:, :2]
        assert 1.0 <= np.linalg.norm(curve - far.start[:2], axis=1).min() <= 2.0
        wp = FAMILIES["waypoints"](i)
        assert isinstance(wp.reference, WaypointReference) and wp.reference.period_steps == 0
        pts = np.array(wp.reference.points)
        spacing = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        assert 60 <= wp.steps <= 200 and 0.15 - 1e-9 <= np.median(spacing) <= 0.35 + 1e-9
        _check_held(FAMILIES["held"](i), i)


def _check_held(sc: Scenario, i: int) -> None:
    """A held end: the reference stops and holds 25 steps or more; the start 0.2-0.4 m beside the path's first
    point, heading within 0.3 rad of it; the end 0.35-0.6 m from the box (wall), 0.05-0.25 m short of a disc's
    margin ahead of it (disc), or 1 m or more inside the box with every disc 1.5 m of path or more away (mid-box)."""
    assert isinstance(sc.reference, WaypointReference) and sc.reference.period_steps == 0
    pts = np.array(sc.reference.points)
    assert sc.steps - (len(pts) - 1) >= 25
    end, first = sc.reference_at(sc.steps), sc.reference_at(0)
    assert np.array_equal(end, sc.reference_at(len(pts) - 1))
    assert 0.2 - 1e-9 <= math.dist(sc.start[:2], first[:2]) <= 0.4 + 1e-9
    assert abs(wrap_angle(sc.start[2] - first[2])) <= 0.3 + 1e-9
    xmin, xmax, ymin, ymax = sc.limits.workspace
    to_box = min(end[0] - xmin, xmax - end[0], end[1] - ymin, ymax - end[1])
    ahead = np.array([math.cos(end[2]), math.sin(end[2])])
    gaps = [math.dist(o.center, end[:2]) - o.radius - sc.safety_margin for o in sc.obstacles]
    if i % 3 == 0:
        assert 0.35 - 1e-9 <= to_box <= 0.6 + 1e-9
    elif i % 3 == 1:
        o = sc.obstacles[int(np.argmin(gaps))]
        assert 0.05 - 1e-9 <= min(gaps) <= 0.25 + 1e-9
        assert (np.asarray(o.center) - end[:2]) @ ahead > 0  # ahead of the held point
    else:
        assert to_box >= 1.0 and all(g > 0.5 for g in gaps)


def test_resample_and_straight_stretches():
    L = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 2.0]])
    pts = resample(L, 0.25)
    assert len(pts) == 21 and np.allclose(pts[12], [3.0, 0.0])
    straight = straight_points(pts, 0.25)
    # the corner is point 12; straight: no corner within 3 points (0.6 m / 0.25, rounded up),
    # and 4 points (1 m) or more from either end (points 0 and 20)
    assert set(straight) == {4, 5, 6, 7, 8, 16}


def test_families_are_deterministic_in_instance_and_differ_between_instances():
    for fam in FAMILIES.values():
        assert fam(7) == fam(7)
        if not fam.layout_fixed:
            assert fam(7).fingerprint() != fam(8).fingerprint()


def test_toml_export_round_trips_every_family(tmp_path):
    for fam in FAMILIES.values():
        for i in range(3):
            sc = fam(i)
            path = tmp_path / f"{sc.name}.toml"
            path.write_text(to_toml(sc.to_dict()))
            assert load_scenario(path) == sc


def test_cli_scenario_write_round_trips(tmp_path, capsys):
    out = tmp_path / "case.toml"
    assert main(["scenario", "--family", "on-path", "--instance", "3", "--write", str(out)]) == 0
    assert load_scenario(out) == FAMILIES["on-path"](3)
    assert main(["scenario", "--family", "waypoints", "--instance", "2", "--horizon", "7", "--write", str(out)]) == 0
    assert load_scenario(out) == FAMILIES["waypoints"](2).replace(cost={"horizon": 7})
    capsys.readouterr()
    assert main(["scenario", "--family", "gate"]) == 0
    assert json.loads(capsys.readouterr().out)["name"] == "gate-0"


@pytest.mark.parametrize(
    "argv, flag",
    [
        (["suite", "--families", "on-pat"], "--families"),
        (["suite", "--families", "nosie,gate"], "--families"),
        (["suite", "--instances", "0"], "--instances"),
        (["suite", "--instances", "-2"], "--instances"),
        (["suite", "--seeds", "0"], "--seeds"),
        (["suite", "--workers", "0"], "--workers"),
        (["suite", "--solvers", "osqq"], "osqq"),
        (["scenario", "--family", "feild"], "--family"),
        (["scenario", "--family", "field", "--instance", "-1"], "--instance"),
    ],
)
def test_cli_bad_input_is_one_line_exit_2_nothing_written(argv, flag, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(argv + (["--out", str(out)] if argv[0] == "suite" else ["--write", str(out)])) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and flag in err and "Traceback" not in err
    if "--famil" in flag and "nosie" not in argv[2]:
        assert "did you mean" in err
    assert not out.exists()


def test_cli_unwritable_out(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["suite", "--families", "gate", "--instances", "1", "--out", str(blocker / "out")]) == 2
    err = capsys.readouterr().err
    assert "--out" in err and len(err.strip().splitlines()) == 1
    assert main(["suite", "--out", str(blocker)]) == 2


def test_every_solver_applies_to_every_family_now_gpi_solves_finite_horizons():
    wp, loop = FAMILIES["waypoints"](0), FAMILIES["on-path"](0)
    for solver in ("gpi", "osqp"):
        assert applicable(solver, wp) is None and applicable(solver, loop) is None


def test_seeds_are_disjoint_between_instances():
    assert seeds_of(0, 3, 5) == [5, 6, 7] and seeds_of(2, 3, 5) == [11, 12, 13]


def _numbers(result):
    keys = (
        "final_error",
        "rms_position_error",
        "closed_loop_cost",
        "collisions",
        "min_clearance",
        "solver_failures",
        "stalled",
        "cost_ratio",
    )
    return [
        (r["family"], r["instance"], r["seed"], r["solver"], r["status"], *(r.get(k) for k in keys))
        for r in records(result)
    ]


TINY = dict(families="gate", instances=1, seeds=2, steps=25)


@pytest.fixture(scope="module")
def tiny_serial():
    return run_suite("ipopt,baseline", **TINY)


def test_tiny_suite_records_and_aggregates(tiny_serial):
    recs = records(tiny_serial)
    assert [(r["seed"], r["solver"]) for r in recs] == [(0, "ipopt"), (1, "ipopt"), (0, "baseline"), (1, "baseline")]
    for seed in (0, 1):  # the best solver on each (instance, seed) has ratio 1
        assert min(r["cost_ratio"] for r in recs if r["seed"] == seed) == 1.0
    aggs = aggregates(tiny_serial, recs)
    ipopt = aggs["gate"]["ipopt"]
    assert ipopt == aggs["all"]["ipopt"] and ipopt["runs"] == 2 and ipopt["not_applicable"] == 0
    assert ipopt["collisions"] == sum(r["collisions"] for r in recs if r["solver"] == "ipopt")
    steps = np.concatenate([r.result.step_ms for r in tiny_serial.runs if r.solver == "ipopt"])
    assert ipopt["step_ms"]["p99"] == pytest.approx(np.percentile(steps, 99))


def test_stall_is_error_above_1m_on_more_than_10_percent(tiny_serial):
    run = tiny_serial.runs[0]
    res = run.result
    n = res.steps
    moved = res.states.copy()
    far = np.arange(1, n + 1) <= int(0.1 * n) + 1  # just over 10 % of the steps, 1.5 m off
    moved[1:][far, 0] = res.references[1:][far, 0] + 1.5
    moved[1:][~far, :2] = res.references[1:][~far, :2] + 0.2
    from dataclasses import replace

    stalled = SuiteRun(run.family, run.instance, run.seed, run.solver, replace(res, states=moved))
    assert stall_fraction(stalled) == pytest.approx(far.mean()) and far.mean() > 0.1
    moved[1:][far, 0] = res.references[1:][far, 0] + 0.99 * STALL_ERROR
    assert stall_fraction(SuiteRun("g", 0, 0, "x", replace(res, states=moved))) == 0.0


def test_suite_on_two_processes_equals_serial(tiny_serial):
    parallel = run_suite("ipopt,baseline", **TINY, workers=2)  # one process per seed: fresh controllers
    assert _numbers(parallel) == _numbers(tiny_serial)


def test_osqp_suite_on_two_processes_equals_serial():
    assert _numbers(run_suite("osqp", **TINY, workers=2)) == _numbers(run_suite("osqp", **TINY))


@pytest.mark.skipif(importlib.util.find_spec("distributed") is None, reason="dask.distributed is not installed")
def test_suite_on_dask_equals_serial(tiny_serial):
    on_dask = run_suite("ipopt,baseline", **TINY, workers=2, dask="local")
    assert _numbers(on_dask) == _numbers(tiny_serial)


def test_cli_suite_writes_files_and_marks_gpi_na(tmp_path, capsys, monkeypatch):
    """A controller that says it cannot run a scenario is recorded n/a, never dropped (GPI itself now runs
    every family, so the test gives it an ``applicable`` hook that refuses)."""
    from dp.controller import GPIController

    monkeypatch.setattr(GPIController, "applicable", staticmethod(lambda sc: "refused by the test"), raising=False)
    out = tmp_path / "suite"
    assert (
        main(
            [
                "suite",
                "--solvers",
                "osqp,gpi",
                "--families",
                "waypoints",
                "--instances",
                "1",
                "--seeds",
                "1",
                "--steps",
                "12",
                "--out",
                str(out),
                "--no-progress",
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "| gpi | 0 | 1 | n/a" in text
    for name in ("suite.json", "suite.md", "suite.csv", "suite.png"):
        assert (out / name).is_file()
    d = json.loads((out / "suite.json").read_text())
    assert [r["status"] for r in d["records"]] == ["ok", "n/a"]
    assert d["aggregates"]["waypoints"]["gpi"] == {"runs": 0, "not_applicable": 1}


def test_the_moving_families_encode_their_settings_and_carry_the_agent_figures(tmp_path):
    from mpc.suite.families import CROWD_COUNTS, crowd_setting, patrol_kind

    for i in range(12):
        sc = FAMILIES["crowd"](i)
        n, reactive = crowd_setting(i)
        assert sc.crowd is not None and (sc.crowd.count, sc.crowd.reactive) == (n, reactive)
        assert n == CROWD_COUNTS[i % 3] and reactive == ((i // 3) % 2 == 0)
        assert sc.replace(crowd=None, steps=240, name="default") == Scenario.default()
    for i in range(30):
        patrol = FAMILIES["patrol"](i)
        assert 1 <= len(patrol.agents) <= 3 and patrol.crowd is None
        assert all(0.3 - 1e-9 <= a.speed <= 0.7 + 1e-9 for a in patrol.agents if a.kind == "path")
        assert any(a.kind == "steps" for a in patrol.agents) == (patrol_kind(i) == "steps")
        head = FAMILIES["head-on"](i)
        assert head.crowd is not None and len(head.crowd.walkers) == 1 and head.crowd.reactive == (i % 2 == 0)
        ref = np.array(head.reference.points)
        w = head.crowd.walkers[0]
        d = (ref[-1] - ref[0]) / np.linalg.norm(ref[-1] - ref[0])
        assert np.dot(np.subtract(w.goal, w.start), d) < 0  # it walks down the path, towards the robot
    text = main_list()
    assert "crowd" in text and "(4, 8, 12)[i mod 3]" in text and "reactive" in text and "head-on" in text
    result = run_suite("baseline", "crowd,patrol,head-on", 1, 1, steps=8)
    recs = records(result)
    assert all("agent_contacts_moving" in r and r["cost_vs_agent_free"] > 0 for r in recs)
    aggs = aggregates(result, recs)
    assert set(aggs["crowd"]["baseline"]["agents"]) >= {"runs_with_agent_collision", "cost_vs_agent_free"}
    from mpc.suite.report import markdown

    assert "agent collision (runs)" in markdown(result, aggs)
    plain = run_suite("baseline", "crowd", 1, 1, steps=8, agent_free_runs=False)
    assert "cost_vs_agent_free" not in records(plain)[0]


def main_list() -> str:
    from mpc.cli.suite import list_families

    return list_families()
