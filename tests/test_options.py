"""Options dataclasses: conversion from text, bounds and choices, one error naming the option."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import pytest

from mpc.errors import MpcTrackError, OptionError
from mpc.options import Options, option


@dataclass(frozen=True)
class Demo(Options):
    iters: int = option(1, "QPs per step", minimum=1)
    tol: float = option(1e-6, "stopping tolerance", minimum=0.0, exclusive=True)
    risk: float | None = option(None, "per-stage risk", minimum=0.0, maximum=0.5, exclusive=True)
    polish: bool = option(False, "polish the solution")
    mode: Literal["a", "b"] = option("a", "which mode")
    backend: str = option("osqp", "backend name", choices=("osqp", "daqp"))


def test_defaults_and_text_values_convert():
    assert Demo.build("x") == Demo()
    o = Demo.build("x", {"iters": "3", "tol": "1e-4", "risk": "0.01", "polish": "yes", "mode": "b", "backend": "daqp"})
    assert (o.iters, o.tol, o.risk, o.polish, o.mode, o.backend) == (3, 1e-4, 0.01, True, "b", "daqp")
    assert Demo.build("x", {"iters": 2.0}).iters == 2
    assert Demo.build("x", {"risk": None}).risk is None


@pytest.mark.parametrize(
    "values, message",
    [
        ({"iters": 0}, "x: iters: must be >= 1, got 0"),
        ({"iters": 1.5}, "x: iters: must be an integer"),
        ({"iters": True}, "x: iters: must be an integer"),
        ({"tol": 0}, "x: tol: must be > 0"),
        ({"tol": "nan"}, "x: tol: must be a number, got nan"),
        ({"risk": 0.5}, "x: risk: must be < 0.5"),
        ({"risk": "high"}, "x: risk: must be a number"),
        ({"polish": "maybe"}, "x: polish: must be true or false"),
        ({"mode": "c"}, "x: mode: must be one of a, b"),
        ({"backend": "gurobi"}, "x: backend: must be one of osqp, daqp"),
        ({"itres": 2}, "x: unknown option(s) itres; known: iters"),
    ],
)
def test_bad_values_name_the_option(values, message):
    with pytest.raises(OptionError) as info:
        Demo.build("x", values)
    assert str(info.value).startswith(message)
    assert isinstance(info.value, MpcTrackError) and isinstance(info.value, ValueError)


def test_help_lists_every_field_with_its_line():
    names = [n for n, _, _ in Demo.help()]
    assert names == ["iters", "tol", "risk", "polish", "mode", "backend"]
    assert all(doc for _, _, doc in Demo.help())


def test_cli_lists_a_solvers_options_with_their_help(capsys):
    from mpc.cli import main

    assert main(["solvers", "--options", "osqp-sqp"]) == 0
    out = capsys.readouterr().out
    assert "sqp_iters" in out and "10" in out.split("sqp_iters", 1)[1].splitlines()[0]  # the entry's own default
    assert "risk" in out and "terminal" in out and "candidates" in out
    assert main(["solvers", "--options", "osqq"]) == 2
    assert "did you mean 'osqp'" in capsys.readouterr().err


# ----------------------------------------------------------------------------- groups, aliases, inert options
@dataclass(frozen=True)
class Solve(Options):
    GROUP = "solve"
    ALIASES = {"iterations": "iters"}

    iters: int = option(1, "QPs per step", minimum=1)
    tol: float = option(1e-6, "stopping tolerance", minimum=0.0)

    def validate(self) -> None:
        super().validate()
        self.inert("tol", self.iters > 1, "with iters=1", "set iters > 1")


@dataclass(frozen=True)
class Margin(Options):
    GROUP = "margin"

    margin: float = option(0.1, "a margin", minimum=0.0, maximum=1.0, exclusive="maximum")


@dataclass(frozen=True)
class Both(Solve, Margin):
    GROUP = "both"

    name: str = option("x", "its own field")


def test_groups_follow_the_class_that_declares_each_field():
    groups = Both.groups()
    assert list(groups) == ["both", "margin", "solve"]  # its own group first
    assert [n for n, _, _ in groups["solve"]] == ["iters", "tol"] and [n for n, _, _ in groups["margin"]] == ["margin"]
    assert Both.group_of("tol") == "solve"


def test_bounds_hold_however_the_options_are_made():
    assert Margin(margin=0.0).margin == 0.0  # minimum inclusive, maximum exclusive
    with pytest.raises(OptionError, match="margin: must be < 1"):
        Margin(margin=1.0)
    with pytest.raises(OptionError, match="margin: must be >= 0"):
        Both.build("x", {"margin": -0.1})


def test_an_old_name_reads_with_a_warning_and_both_names_are_refused():
    with pytest.warns(DeprecationWarning, match="x: option iterations is now iters"):
        assert Both.build("x", {"iterations": 3}).iters == 3
    with pytest.raises(OptionError, match="x: iterations and iters name the same option"):
        Both.build("x", {"iterations": 3, "iters": 2})
    assert Both.all_aliases() == {"iterations": "iters"}


def test_an_option_that_does_nothing_is_refused_in_one_line():
    assert Both.build("x", {"iters": 2, "tol": 1e-3}).tol == 1e-3
    assert Both.build("x", {"tol": 1e-6}).tol == 1e-6  # its default: harmless
    with pytest.raises(OptionError) as info:
        Both.build("x", {"tol": 1e-3})
    assert str(info.value) == "x: tol: has no effect with iters=1; drop it or set iters > 1"


@pytest.mark.parametrize(
    "solver, options, message",
    [
        ("osqp", {"skirt": False}, "osqp: skirt: has no effect without candidate plans"),
        ("osqp", {"switch_margin": 0.2}, "osqp: switch_margin: has no effect without candidate plans"),
        ("ipopt", {"candidates": False, "candidate_iters": 5}, "ipopt: candidate_iters: has no effect without"),
        ("ipopt", {"unblock": True}, "ipopt: unblock: has no effect with candidates on"),
        (
            "osqp",
            {"risk": None, "margin_floor": 0.1},
            "osqp: margin_floor: has no effect with the chance constraints off",
        ),
        ("qpsolvers:clarabel", {"eps_abs": 1e-5}, "qpsolvers:clarabel: eps_abs: has no effect with backend=clarabel"),
        ("osqp", {"rti_step_limit": 0.2, "sqp_iters": 3}, "osqp: rti_step_limit: has no effect with sqp_iters > 1"),
        ("osqp", {"sqp_tol": 1e-4}, "osqp: sqp_tol: has no effect with sqp_iters=1"),
        ("gpi", {"mode": "lookup", "lookahead_v": 9}, "gpi: lookahead_v: has no effect with mode=lookup"),
    ],
)
def test_controllers_refuse_options_that_do_nothing(solver, options, message):
    from mpc.registry import get

    entry = get(solver)
    with pytest.raises(OptionError) as info:
        entry.controller_class().Options.build(solver, {**dict(entry.defaults), **options})
    assert str(info.value).startswith(message)


# ----------------------------------------------------------------------------- one name, one meaning
def _registered_options() -> dict[str, tuple[dict[str, type], dict[str, str]]]:
    """Per available registered solver: its options (name -> the class that declares it) and its old names."""
    from mpc.registry import entries

    out = {}
    for e in entries():
        if e.available:
            cls = e.controller_class().Options
            declared = {
                name: next(b for b in reversed(cls.__mro__) if name in vars(b).get("__annotations__", {}))
                for name, _, _ in cls.help()
            }
            out[e.name] = (declared, cls.all_aliases())
    return out


#: options of the same name declared by two classes, with one meaning: the GPI policy file (the MPCs' GPI
#: services read the file the gpi controller writes and reads)
SAME_MEANING = {"policy"}


def test_no_old_name_is_another_solvers_option_and_each_name_has_one_declarer():
    """An alias (an old name, read until 0.3.0) is never a real option of any registered solver, and a real option
    shared by several solvers is declared once (the same group class), so it means one thing wherever it is set."""
    table = _registered_options()
    real = {name for declared, _ in table.values() for name in declared}
    clashes = {(s, old) for s, (_, aliases) in table.items() for old in aliases if old in real}
    assert clashes == set()
    declarers: dict[str, set[str]] = {}
    for declared, _ in table.values():
        for name, cls in declared.items():
            declarers.setdefault(name, set()).add(cls.__qualname__)
    assert {n: c for n, c in declarers.items() if len(c) > 1 and n not in SAME_MEANING} == {}
    assert {"nlp_max_iter", "nlp_tol", "nlp_slack_penalty", "qp_max_iter", "qp_slack_penalty", "value_tol"} <= real


@pytest.mark.parametrize("solver", ["osqp", "ipopt", "fatrop", "gpi", "osqp-gpi"])
def test_the_options_listing_names_no_other_solvers_option_as_renamed(solver, capsys):
    from mpc.cli import main

    real = {name for declared, _ in _registered_options().values() for name in declared}
    assert main(["solvers", "--options", solver]) == 0
    out = capsys.readouterr().out
    renamed = [line for line in out.splitlines() if "renamed" in line]
    olds = [pair.split(" -> ")[0].strip() for line in renamed for pair in line.split(": ", 1)[1].split(", ")]
    assert "until 0.3.0" in "".join(renamed) or not renamed
    assert not set(olds) & real


def test_an_old_name_on_one_solver_sets_its_own_option_with_a_warning_naming_it(default_scenario):
    from mpc.registry import make_controller

    for solver, old, new, value in (
        ("ipopt", "max_iter", "nlp_max_iter", 7),
        ("ipopt", "tol", "nlp_tol", 1e-7),
        ("osqp", "max_iter", "qp_max_iter", 70),
        ("osqp", "slack_penalty", "qp_slack_penalty", 2e4),
        ("ipopt", "slack_penalty", "nlp_slack_penalty", 2e3),
    ):
        with pytest.warns(DeprecationWarning, match=f"{solver}: option {old} is now {new}"):
            c = make_controller(solver, default_scenario, **{old: value})
        assert getattr(c.options, new) == value


def test_opt_over_several_solvers_sets_one_thing_each_or_is_refused_in_one_line(tmp_path, capsys):
    """``--opt max_iter=50 --solvers osqp,ipopt`` would set OSQP's iterations on one and IPOPT's on the other:
    refused, naming both; by their own names each sets one option of one solver."""
    from mpc.cli import main
    from mpc.experiments import route_options

    out = tmp_path / "cmp"
    argv = ["compare", "--solvers", "osqp,ipopt", "--seeds", "1", "--steps", "2", "--out", str(out)]
    assert main([*argv, "--opt", "max_iter=50"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert "max_iter" in err and "qp_max_iter on osqp" in err and "nlp_max_iter on ipopt" in err
    assert not out.exists()
    with pytest.raises(OptionError, match="value_tol on gpi"):
        route_options(["ipopt", "gpi"], {"tol": 1e-3})
    routed = route_options(["osqp", "ipopt"], {"qp_max_iter": 50, "nlp_max_iter": 60, "risk": 0.01})
    assert routed == {"osqp": {"qp_max_iter": 50, "risk": 0.01}, "ipopt": {"nlp_max_iter": 60, "risk": 0.01}}
    assert route_options(["osqp", "gpi"], {"max_iter": 50}) == {"osqp": {"max_iter": 50}, "gpi": {}}  # one meaning
    assert main([*argv, "--opt", "qp_max_iter=50", "--opt", "nlp_max_iter=60"]) == 0
