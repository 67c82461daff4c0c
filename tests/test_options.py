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
