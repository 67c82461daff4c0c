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
    assert "risk" in out and "terminal" in out and "homotopy" in out
    assert main(["solvers", "--options", "osqq"]) == 2
    assert "did you mean 'osqp'" in capsys.readouterr().err
