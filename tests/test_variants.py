"""Solver variants ``NAME[KEY=VALUE,...]``: parsing, labels, options reaching the controller, suite cost ratios."""

import numpy as np
import pytest

from mpc.cli import main
from mpc.cli.experiments import parse_grid
from mpc.dynamics import unicycle_step
from mpc.errors import OptionError, UnknownSolverError
from mpc.experiments import compare, resolve_solvers, runner, solver_spec, solver_specs, split_top, sweep
from mpc.geometry import wrap_angle
from mpc.suite.report import aggregates, records
from mpc.suite.runner import applicable, run_suite

SIX = "ipopt,ipopt[terminal=gpi],osqp,osqp[candidates=true],osqp[terminal=gpi],gpi"


def test_split_respects_brackets_braces_and_quotes():
    assert split_top(SIX) == [
        "ipopt",
        "ipopt[terminal=gpi]",
        "osqp",
        "osqp[candidates=true]",
        "osqp[terminal=gpi]",
        "gpi",
    ]
    assert split_top('gpi[grid={"nx": 21, "ny": 21}],osqp') == ['gpi[grid={"nx": 21, "ny": 21}]', "osqp"]
    assert split_top("a['x,y'],b") == ["a['x,y']", "b"]
    for bad, word in (
        ("osqp[risk=0.1", "unclosed '\\['"),
        ("osqp]", "unbalanced"),
        ("osqp[a=(1]", "unbalanced"),
        ("osqp[x='a]", "unclosed"),
    ):
        with pytest.raises(OptionError, match=word):
            split_top(bad)


def test_specs_name_solvers_with_options_converted_by_their_own_options():
    specs = solver_specs(SIX)
    assert [s.label for s in specs] == split_top(SIX) == resolve_solvers(SIX)
    assert [s.solver for s in specs] == ["ipopt", "ipopt", "osqp", "osqp", "osqp", "gpi"]
    assert specs[3].options == (("candidates", True),)  # text 'true' -> bool, by ConvexOptions.build
    nested = solver_spec("osqp[candidates=true, risk=0.005 ,sqp_iters=2]")
    assert nested.options == (("candidates", True), ("risk", 0.005), ("sqp_iters", 2))
    assert isinstance(dict(nested.options)["sqp_iters"], int)
    assert solver_spec("osqp[risk=none]").options == (("risk", None),)
    assert solver_spec("fatrop[terminal=gpi]").solver == "fatrop"
    assert solver_specs("osqp,osqp") == solver_specs("osqp")  # duplicates dropped
    assert solver_specs(["osqp[sqp_iters=2],ipopt", "gpi"])[1].label == "ipopt"  # a list of spec strings


@pytest.mark.parametrize(
    "spec, words",
    [
        ("osqp[homotop=true]", ["osqp[homotop=true]", "unknown option(s) homotop", "known: "]),
        ("osqp[risk=0.7]", ["osqp[risk=0.7]: risk", "< 0.5"]),
        ("ipopt[terminal=foo]", ["ipopt[terminal=foo]: terminal", "quadratic, gpi"]),
        ("osqp[sqp_iters=two]", ["sqp_iters", "integer"]),
        ("osqp[candidates]", ["'candidates' is not KEY=VALUE"]),
        ("osqp[]", ["empty brackets"]),
        ("osqp[sqp_iters=2,sqp_iters=3]", ["sqp_iters given twice"]),
        ("osqp[candidates=true", ["unclosed"]),
    ],
)
def test_bad_specs_raise_option_errors_naming_the_item_and_option(spec, words):
    with pytest.raises(OptionError) as err:
        solver_specs(f"ipopt,{spec}")
    assert all(w in str(err.value) for w in words), str(err.value)


def test_unknown_solver_in_a_variant():
    with pytest.raises(UnknownSolverError, match="did you mean 'osqp'"):
        solver_specs("opsq[candidates=true]")
    with pytest.raises(UnknownSolverError, match="no available solver matches 'nothing:\\*'"):
        solver_specs("nothing:*[sqp_iters=2]")


def _noise_of(run):
    w = run.states[1:] - unicycle_step(run.states[:-1], run.controls, run.scenario.dt)
    w[:, 2] = wrap_angle(w[:, 2])
    return w


def test_compare_two_osqp_variants_labels_and_the_option_reaching_the_controller(default_scenario, monkeypatch):
    built = {}
    real_build = runner.build

    def spy(variant):
        built[variant.label] = real_build(variant)
        return built[variant.label]

    monkeypatch.setattr(runner, "build", spy)
    sc = default_scenario.replace(steps=30)
    result = compare(sc, "osqp,osqp[sqp_iters=3,candidates=true]", seeds=[3, 4], options={"osqp": {"eps_abs": 1e-4}})
    labels = ["osqp", "osqp[sqp_iters=3,candidates=true]"]
    assert list(result.runs) == list(result.solvers) == labels
    plain, variant = (built[lab].options for lab in labels)
    assert (plain.sqp_iters, plain.candidates, plain.eps_abs) == (1, False, 1e-4)
    assert (variant.sqp_iters, variant.candidates) == (3, True)
    assert result.solvers[labels[1]]["options"] == {"candidates": True, "sqp_iters": 3}
    assert all(a["solver"] == "osqp" for a in result.solvers.values())
    assert "| osqp[sqp_iters=3,candidates=true] |" in result.markdown()
    for a, b in zip(*result.runs.values(), strict=True):  # the same seeds, so the same noise, and different plans
        assert a.seed == b.seed
        np.testing.assert_allclose(_noise_of(a), _noise_of(b), atol=1e-12)
    assert not np.allclose(result.runs[labels[0]][0].controls, result.runs[labels[1]][0].controls)
    labels_in_json = {r["label"] for r in result.to_dict()["runs"]}
    assert labels_in_json == set(labels)


def test_sweep_takes_a_variant_and_a_solver_axis_of_variants(default_scenario):
    sc = default_scenario.replace(steps=8)
    assert parse_grid(["solver=osqp,osqp[candidates=true,sqp_iters=2]"]) == {
        "solver": ["osqp", "osqp[candidates=true,sqp_iters=2]"]
    }
    res = sweep(sc, "osqp[sqp_iters=2]", {"horizon": [5]}, seeds=[1])
    (v,) = res.variants
    assert v.solver == "osqp" and dict(v.options) == {"sqp_iters": 2}
    assert res.solvers[v.label]["solver"] == "osqp[sqp_iters=2]"
    res = sweep(sc, "osqp", {"solver": ["osqp", "osqp[sqp_iters=2]"], "sqp_iters": [4]}, seeds=[1])
    assert [dict(v.options)["sqp_iters"] for v in res.variants] == [4, 4]  # the grid's value over the variant's


def test_suite_cost_ratio_compares_variants_on_the_same_instance_and_seed():
    result = run_suite("osqp,osqp[sqp_iters=3]", families="gate", instances=1, seeds=2, steps=25)
    recs = records(result)
    assert result.solvers == ["osqp", "osqp[sqp_iters=3]"]
    assert [(r["seed"], r["solver"]) for r in recs] == [
        (0, "osqp"),
        (1, "osqp"),
        (0, "osqp[sqp_iters=3]"),
        (1, "osqp[sqp_iters=3]"),
    ]
    for seed in (0, 1):
        pair = [r for r in recs if r["seed"] == seed]
        best = min(r["closed_loop_cost"] for r in pair)
        assert [r["cost_ratio"] for r in pair] == pytest.approx([r["closed_loop_cost"] / best for r in pair])
    runs = {(r.solver, r.seed): r.result for r in result.runs}
    np.testing.assert_allclose(_noise_of(runs["osqp", 0]), _noise_of(runs["osqp[sqp_iters=3]", 0]), atol=1e-12)
    assert recs[0]["closed_loop_cost"] != recs[2]["closed_loop_cost"]
    assert set(aggregates(result, recs)["gate"]) == {"osqp", "osqp[sqp_iters=3]"}
    assert applicable("osqp[sqp_iters=3]", result.cases[0].scenario) is None


@pytest.mark.parametrize("command", [["compare", "--seeds", "1"], ["suite", "--families", "gate", "--instances", "1"]])
def test_cli_bad_variant_is_one_line_exit_2_nothing_written(command, tmp_path, capsys):
    out = tmp_path / "out"
    assert main([*command, "--solvers", "osqp,osqp[homotop=true]", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "homotop" in err and "Traceback" not in err
    assert not out.exists()


def test_cli_run_takes_a_variant_whose_options_win_over_opt(tmp_path, capsys, monkeypatch):
    """``run --solver 'osqp[candidates=true]'`` builds osqp with ``candidates=True``, as ``--opt candidates=true``
    does; the bracket wins over ``--opt``; a bad variant, or a pattern naming two solvers, is one line and exit 2 with
    nothing written."""
    from mpc import registry

    built = []
    real = registry.make_controller

    def spy(name, scenario, **options):
        built.append((name, options))
        return real(name, scenario, **options)

    monkeypatch.setattr(registry, "make_controller", spy)
    steps = ["--steps", "3", "--no-noise"]
    for args in (
        ["--solver", "osqp[candidates=true]"],
        ["--solver", "osqp", "--opt", "candidates=true"],
        ["--solver", "osqp[candidates=true]", "--opt", "candidates=false", "--opt", "sqp_iters=2"],
    ):
        assert main(["run", *args, *steps]) == 0
    assert built == [
        ("osqp", {"candidates": True}),
        ("osqp", {"candidates": True}),
        ("osqp", {"candidates": True, "sqp_iters": 2}),
    ]
    assert capsys.readouterr().out.startswith("osqp[candidates=true] on ")
    for bad, word in (("osqp[homotop=true]", "homotop"), ("osqp-sqp*", "names 2 solvers")):
        out = tmp_path / "bad"
        assert main(["run", "--solver", bad, *steps, "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and word in err and "Traceback" not in err
        assert not out.exists()
