"""compare / oracle / sweep / animation: files, aggregates, shared noise, the yardstick, parallel = serial."""

import json
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
import pytest

from mpc.cli import UsageError, main
from mpc.cli.experiments import parse_grid
from mpc.controllers.base import Controller
from mpc.controllers.shield import ShieldOptions
from mpc.dynamics import unicycle_step
from mpc.errors import ExperimentError, OptionError
from mpc.experiments import aggregate, buildable, compare, option_names, resolve_solvers, route_options, runner, sweep
from mpc.geometry import wrap_angle
from mpc.options import Options, option
from mpc.oracle import OracleSettings, solve_oracle
from mpc.registry import entries

METRIC_KEYS = ("final_error", "rms_position_error", "closed_loop_cost", "collisions", "solver_failures")


@pytest.fixture(scope="module")
def short(default_scenario):
    return default_scenario.replace(steps=30)


@pytest.fixture(scope="module")
def comparison(short):
    return compare(short, ["baseline", "ipopt"], seeds=[3, 4])


def _noise_of(run):
    """The disturbance each step met: x[k+1] - f(x[k], u[k]) (heading wrapped)."""
    w = run.states[1:] - unicycle_step(run.states[:-1], run.controls, run.scenario.dt)
    w[:, 2] = wrap_angle(w[:, 2])
    return w


def test_every_solver_meets_the_same_noise(comparison):
    for i, seed in enumerate([3, 4]):
        base, ipopt = comparison.runs["baseline"][i], comparison.runs["ipopt"][i]
        assert base.seed == ipopt.seed == seed
        np.testing.assert_allclose(_noise_of(base), _noise_of(ipopt), atol=1e-12)
    assert np.abs(_noise_of(comparison.runs["ipopt"][0]) - _noise_of(comparison.runs["ipopt"][1])).max() > 1e-3


def test_aggregates_are_mean_and_std_over_seeds(comparison):
    for label, runs in comparison.runs.items():
        a = comparison.solvers[label]
        values = np.array([r.summary()["final_error"] for r in runs])
        assert a["final_error"]["mean"] == pytest.approx(values.mean())
        assert a["final_error"]["std"] == pytest.approx(values.std(ddof=1))
        pooled = np.concatenate([r.step_ms for r in runs])
        assert a["step_time_ms"]["median"] == pytest.approx(np.median(pooled))
        assert a["step_time_ms"]["p95"] == pytest.approx(np.percentile(pooled, 95))
    assert aggregate(comparison.runs["ipopt"])["runs"] == 2


def test_compare_writes_tables_and_figures(comparison, tmp_path):
    files = comparison.write(tmp_path)
    for name in (
        "compare.json",
        "compare.md",
        "compare.csv",
        "trajectories.png",
        "position_error.png",
        "step_times.png",
        "tradeoff.png",
    ):
        assert (tmp_path / name).stat().st_size > 0, name
    assert set(files) >= {"json", "md", "csv"}
    data = json.loads((tmp_path / "compare.json").read_text())
    assert set(data) >= {"runs", "solvers"}
    assert len(data["runs"]) == 4 and {r["solver"] for r in data["runs"]} == {"baseline", "ipopt"}
    assert all(set(METRIC_KEYS) <= set(r) for r in data["runs"])
    assert set(data["solvers"]) == {"baseline", "ipopt"}
    assert set(METRIC_KEYS) <= set(data["solvers"]["ipopt"])
    md = (tmp_path / "compare.md").read_text()
    assert md.count("\n| ") == 2 and "ipopt" in md
    assert len((tmp_path / "compare.csv").read_text().splitlines()) == 3
    assert not list(tmp_path.glob(".*.tmp"))


def test_cli_compare_validates_before_running(tmp_path, capsys):
    out = tmp_path / "c"
    assert main(["compare", "--solvers", "baseline,nope", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "unknown solver 'nope'" in err and "ipopt" in err  # lists the registered ones
    assert main(["compare", "--solvers", "baseline", "--opt", "bogus=1", "--out", str(out)]) == 2
    assert main(["compare", "--solvers", "baseline", "--seeds", "0", "--out", str(out)]) == 2
    assert not out.exists()


def test_cli_compare_no_noise_reports_oracle_ratio(tmp_path, capsys):
    out = tmp_path / "c"
    assert (
        main(
            [
                "compare",
                "--solvers",
                "baseline,ipopt",
                "--steps",
                "25",
                "--no-noise",
                "--seeds",
                "3",
                "--out",
                str(out),
                "--no-plot",
                "--no-progress",
            ]
        )
        == 0
    )
    assert "cost / oracle" in capsys.readouterr().out
    data = json.loads((out / "compare.json").read_text())
    assert len(data["runs"]) == 2  # without noise every seed is the same run: one each
    assert data["oracle"]["ipopt_status"] == "Solve_Succeeded"
    assert all(a["oracle_ratio"] >= 1 - 1e-6 for a in data["solvers"].values())


def test_resolve_solvers_all_and_patterns():
    names = resolve_solvers("all")
    assert {"baseline", "ipopt"} <= set(names) and not any(":" in n for n in names)
    assert all(buildable(e) for e in entries() if e.name in names)
    qp = [e.name for e in entries() if e.name.startswith("qpsolvers:") and buildable(e)]
    if qp:
        assert resolve_solvers("qpsolvers:*") == qp


def test_options_routed_to_the_solvers_that_declare_them(monkeypatch):
    @dataclass(frozen=True)
    class DummyOptions(Options):
        horizon_scale: float = option(1.0, "a dataclass-declared option", minimum=0)

    class Dummy(Controller):  # options as a frozen dataclass; baseline still declares a dict
        Options = DummyOptions

        def solve(self, k, x):
            raise NotImplementedError

    real_get = runner.registry.get
    monkeypatch.setattr(
        runner.registry,
        "get",
        lambda n: SimpleNamespace(controller_class=lambda: Dummy) if n == "dummy" else real_get(n),
    )
    assert option_names("dummy") == ("horizon_scale",)
    shield = tuple(name for name, _, _ in ShieldOptions.help())  # every controller's safety shield, first
    assert option_names("baseline") == (*shield, "k_v", "k_w")
    routed = route_options(["dummy", "baseline"], {"horizon_scale": 2.0, "k_v": 0.3})
    assert routed == {"dummy": {"horizon_scale": 2.0}, "baseline": {"k_v": 0.3}}
    with pytest.raises(OptionError, match="'bogus' is not an option of dummy, baseline"):
        route_options(["dummy", "baseline"], {"bogus": 1})


def test_oracle_bounds_every_cec_on_a_short_run(default_scenario):
    sc = default_scenario.replace(steps=40)
    oracle = solve_oracle(sc)
    assert oracle.ok and oracle.slack < 1e-6
    assert oracle.result.metrics["collisions"] == 0
    cecs = [e.name for e in entries() if ":" not in e.name and e.name != "gpi" and buildable(e)]
    noise_free = compare(sc, cecs, noise=False, oracle=False)
    for label, a in noise_free.solvers.items():
        assert oracle.cost <= a["closed_loop_cost"]["mean"] + 1e-6, label


def test_oracle_full_run_and_raw_heading_local_optimum(default_scenario):
    good = solve_oracle(default_scenario)
    raw = solve_oracle(default_scenario, OracleSettings(heading="raw"))
    assert good.ok
    assert good.cost < 620 and good.result.metrics["rms_position_error"] < 0.2  # measured 601.6, 0.169
    assert raw.cost > 2 * good.cost  # measured 1509


def test_parse_grid_and_bad_axes(short):
    assert parse_grid(["Q=10,20", "horizon=5,10", "solver=ipopt,baseline"]) == {
        "Q": [10, 20],
        "horizon": [5, 10],
        "solver": ["ipopt", "baseline"],
    }
    for bad in (["Q"], ["Q="], ["Q=1", "Q=2"]):
        with pytest.raises(UsageError):
            parse_grid(bad)
    with pytest.raises(ExperimentError, match="not a cost key"):
        sweep(short, "ipopt", {"nonsense": [1, 2]}, seeds=1)


def _numbers(result):
    return {label: [{k: r.summary()[k] for k in METRIC_KEYS} for r in runs] for label, runs in result.runs.items()}


@pytest.fixture(scope="module")
def serial_sweep(default_scenario):
    sc = default_scenario.replace(steps=20)
    return sc, sweep(sc, "ipopt", {"Q": [10, 20], "horizon": [5, 10]}, seeds=2, workers=1)


def test_sweep_grid_writes_heatmap(serial_sweep, tmp_path):
    _, result = serial_sweep
    assert [v.label for v in result.variants] == [
        "Q=10 horizon=5",
        "Q=10 horizon=10",
        "Q=20 horizon=5",
        "Q=20 horizon=10",
    ]
    assert result.variants[3].scenario.cost.horizon == 10 and result.variants[3].scenario.cost.Q[0][0] == 20
    assert result.table().shape == (2, 2)
    result.write(tmp_path)
    assert (tmp_path / "heatmap.png").stat().st_size > 0
    data = json.loads((tmp_path / "sweep.json").read_text())
    assert data["grid"] == {"Q": [10, 20], "horizon": [5, 10]} and len(data["runs"]) == 8


def test_sweep_on_two_processes_equals_serial(serial_sweep):
    sc, serial = serial_sweep
    parallel = sweep(sc, "ipopt", {"Q": [10, 20], "horizon": [5, 10]}, seeds=2, workers=2)
    assert _numbers(parallel) == _numbers(serial)


def test_sweep_on_dask_local_equals_serial(serial_sweep):
    pytest.importorskip("distributed")
    sc, serial = serial_sweep
    on_dask = sweep(sc, "ipopt", {"Q": [10, 20], "horizon": [5, 10]}, seeds=2, workers=2, dask="local")
    assert _numbers(on_dask) == _numbers(serial)


def test_cli_sweep_and_oracle(tmp_path, capsys):
    out = tmp_path / "s"
    assert (
        main(
            [
                "sweep",
                "--solver",
                "baseline",
                "--grid",
                "k_v=0.3,0.55",
                "--grid",
                "margin=0,0.2",
                "--steps",
                "15",
                "--seeds",
                "2",
                "--workers",
                "1",
                "--out",
                str(out),
                "--no-progress",
            ]
        )
        == 0
    )
    data = json.loads((out / "sweep.json").read_text())
    assert len(data["solvers"]) == 4 and (out / "heatmap.png").exists()
    assert {r["safety_margin"] for r in data["runs"]} == {0.0, 0.2}
    assert main(["sweep", "--solver", "baseline", "--grid", "tol=1", "--out", str(tmp_path / "x")]) == 2
    assert not (tmp_path / "x").exists()
    assert main(["oracle", "--steps", "30", "--out", str(tmp_path / "o"), "--no-plot"]) == 0
    assert "Solve_Succeeded" in capsys.readouterr().out
    assert json.loads((tmp_path / "o" / "oracle.json").read_text())["ipopt_status"] == "Solve_Succeeded"


def test_animation_writes_a_gif(short, tmp_path):
    from PIL import Image

    from mpc import make_controller, simulate
    from mpc.animate import animate_run, still_frame

    run = simulate(short, make_controller("ipopt", short), record_plans=True)
    path = animate_run(run, tmp_path / "run.gif", every=3, fps=5)
    with Image.open(path) as im:
        assert im.n_frames == 11  # steps 0, 3, ..., 30
    with Image.open(still_frame(run, tmp_path / "frame.png", step=12)) as im:
        assert im.format == "PNG"
    assert not list(tmp_path.glob(".*"))


def test_among_agents_compare_runs_agent_free_twins_and_aggregates_the_agent_figures():
    from mpc.agents import Crowd
    from mpc.experiments import compare as run_compare
    from mpc.scenario import Scenario

    sc = Scenario.default().replace(steps=10, crowd=Crowd(count=4, reactive=False))
    res = run_compare(sc, "baseline", [0, 1])
    a = res.solvers["baseline"]["agents"]
    assert a["cost_vs_agent_free"] > 0 and a["runs_with_agent_collision"] <= 2
    free = res.agent_free_runs["baseline"]
    assert [r.seed for r in free] == [0, 1] and all(r.agents is None for r in free)
    np.testing.assert_array_equal(free[0].states[0], res.runs["baseline"][0].states[0])
    assert "agent_free_cost" in res.to_dict()["runs"][0] and "cost / agent-free" in res.markdown()
    off = run_compare(sc, "baseline", [0], agent_free_runs=False)
    assert "cost_vs_agent_free" not in off.solvers["baseline"]["agents"] and not off.agent_free_runs
    assert "agents" not in run_compare(Scenario.default().replace(steps=3), "baseline", [0]).solvers["baseline"]
