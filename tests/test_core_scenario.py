"""Scenario files: overrides, and every kind of bad input refused with exit 2 and the key named."""

import dataclasses
import math
import subprocess
import sys

import pytest

from mpc.cli import main
from mpc.scenario import Scenario, ScenarioError, load_scenario, scenario_from_dict

FULL_TOML = """
name = "default"
dt = 0.5
steps = 240
start = [1.5, 0.0, 1.5707963267948966]
[reference]
kind = "lissajous"
amplitude = [2.0, 2.0]
frequency = [0.12566370614359174, 0.3769911184307752]
phase = [1.5707963267948966, 0.0]
center = [0.0, 0.0]
period_steps = 100
[limits]
v = [0.0, 1.0]
w = [-1.0, 1.0]
workspace = [-3.0, 3.0, -3.0, 3.0]
[noise]
std = [0.04, 0.04, 0.004]
seed = 10
[cost]
Q = 10.0
q = 10.0
R = 5.0
gamma = 1.0
horizon = 10
[[obstacles]]
center = [-2.0, -2.0]
radius = 0.5
[[obstacles]]
center = [1.0, 2.0]
radius = 0.5
"""


def test_full_file_equals_default(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text(FULL_TOML)
    assert load_scenario(f) == Scenario.default()


def test_missing_keys_keep_default_and_lists_replace():
    sc = scenario_from_dict({"cost": {"Q": [[20.0, 1.0], [1.0, 10.0]]}, "obstacles": [], "name": "x"})
    assert sc.cost.Q == ((20.0, 1.0), (1.0, 10.0)) and sc.cost.R == ((5.0, 0.0), (0.0, 5.0))
    assert sc.obstacles == () and sc.dt == 0.5 and sc.name == "x"
    wp = scenario_from_dict({"reference": {"kind": "waypoints", "points": [[0, 0], [1, 1]]}, "start": [0, 0, 0]})
    assert wp.reference.kind == "waypoints" and wp.reference.period_steps == 0


def test_scenario_round_trips_through_dict():
    sc = Scenario.default().replace(safety_margin=0.2, cost={"horizon": 7})
    assert scenario_from_dict(sc.to_dict()) == sc
    assert sc.fingerprint() != Scenario.default().fingerprint()
    assert Scenario.default().replace(noise={"seed": 3}).fingerprint() == Scenario.default().fingerprint()


BAD = [
    ('dt = "fast"', "dt"),
    ("dt = nan", "dt"),
    ("dt = inf", "dt"),
    ("dt = 0", "dt"),
    ("dt = -0.5", "dt"),
    ("steps = 0", "steps"),
    ("steps = 2.5", "steps"),
    ("stepz = 10", "stepz"),
    ("start = [1.5, 0.0]", "start"),
    ("start = [-2.0, -2.0, 0.0]", "start"),
    ("start = [5.0, 0.0, 0.0]", "start"),
    ("safety_margin = -0.1", "safety_margin"),
    ("obstacles = 3", "obstacles"),
    ("[[obstacles]]\ncenter = [0, 0]\nradius = -1", "obstacles[0].radius"),
    ("[[obstacles]]\ncenter = [0, 0]\nradius = 0", "obstacles[0].radius"),
    ("[[obstacles]]\ncenter = [0, 0]", "obstacles[0].radius"),
    ("[[obstacles]]\ncentre = [0, 0]\nradius = 1", "obstacles[0].centre"),
    ("[reference]\nkind = 'spiral'", "reference.kind"),
    ("[reference]\nkind = 'waypoints'\npoints = [[0, 0]]", "reference.points"),
    ("[reference]\namplitud = [1, 1]", "reference.amplitud"),
    ("[reference]\nperiod_steps = -1", "reference.period_steps"),
    ("[reference]\nperiod_steps = 80", "reference.period_steps"),  # the default curve is not closed after 80 steps
    ("dt = 0.25", "reference.period_steps"),  # ... nor after 100 steps of 0.25 s (half a lap)
    ("[limits]\nv = [1.0, 0.0]", "limits.v"),
    ("[limits]\nw = [0.5, 0.5]", "limits.w"),
    ("[limits]\nw = [0.5]", "limits.w"),
    ("[limits]\nworkspace = [3, -3, -3, 3]", "limits.workspace"),
    ("[noise]\nstd = [-0.04, 0.04, 0.004]", "noise.std[0]"),
    ("[noise]\nseed = -1", "noise.seed"),
    ("[noise]\nstd = [0.04, 0.04]", "noise.std"),
    ("[cost]\nQ = -10", "cost.Q"),
    ("[cost]\nQ = [[1, 2], [3, 4]]", "cost.Q"),
    ("[cost]\nR = [[1, 2], [2, 1]]", "cost.R"),
    ("[cost]\nR = 'big'", "cost.R"),
    ("[cost]\nq = 0", "cost.q"),
    ("[cost]\nhorizon = 0", "cost.horizon"),
    ("[cost]\ngamma = 1.5", "cost.gamma"),
    ("[cost]\nhorizn = 5", "cost.horizn"),
    ("cost = 5", "cost"),
]


def test_periodic_reference_must_close():
    # two laps, or no wrap at all, are fine; a wrap after part of a lap would jump
    sc = Scenario.default()
    for steps in (200, 0):
        ref = dataclasses.replace(sc.reference, period_steps=steps)
        assert sc.replace(reference=ref).reference.period_steps == steps
    with pytest.raises(ScenarioError, match=r"one lap per axis takes 100, 33.3333 steps"):
        sc.replace(reference=dataclasses.replace(sc.reference, period_steps=150))


@pytest.mark.parametrize("text,key", BAD)
def test_bad_scenario_refused_with_key(tmp_path, capsys, text, key):
    f = tmp_path / "bad.toml"
    f.write_text(text + "\n")
    with pytest.raises(ScenarioError) as info:
        load_scenario(f)
    assert info.value.key == key
    out = tmp_path / "out"
    assert main(["run", "--solver", "baseline", "--scenario", str(f), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert key in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not out.exists()  # refused before anything ran or was written


def test_unknown_key_suggests(tmp_path):
    with pytest.raises(ScenarioError, match="did you mean 'horizon'"):
        scenario_from_dict({"cost": {"horizn": 5}})


def test_toml_syntax_error_names_line(tmp_path, capsys):
    f = tmp_path / "bad.toml"
    f.write_text("dt = 0.5\nsteps = = 3\n")
    assert main(["run", "--scenario", str(f)]) == 2
    assert "line 2" in capsys.readouterr().err


def test_cli_subprocess_exit_code_and_no_traceback(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("[cost]\nR = [[1, 2], [2, 1]]\n")
    p = subprocess.run([sys.executable, "-m", "mpc", "run", "--scenario", str(f)], capture_output=True, text=True)
    assert p.returncode == 2 and "cost.R" in p.stderr and "Traceback" not in p.stderr
    p = subprocess.run([sys.executable, "-m", "mpc", "run", "--solver", "nope"], capture_output=True, text=True)
    assert p.returncode == 2 and "ipopt" in p.stderr and "Traceback" not in p.stderr


def test_cli_output_to_a_closed_pipe_stops_quietly():
    """``mpc-track solvers | head -1``: the reader leaves after one line; no traceback, the shell's 141."""
    p = subprocess.Popen(
        [sys.executable, "-m", "mpc", "solvers"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, bufsize=0
    )
    assert p.stdout is not None and p.stderr is not None
    p.stdout.read(1)
    p.stdout.close()  # before the listing is written out: its next write meets a closed pipe
    err = p.stderr.read().decode()
    assert p.wait(timeout=60) in (0, 141) and "Traceback" not in err, err


@pytest.mark.parametrize(
    "argv,word",
    [
        (["run", "--steps", "0"], "steps"),
        (["run", "--horizon", "-3"], "horizon"),
        (["run", "--Q", "0"], "cost.Q"),
        (["run", "--seed", "-1"], "seed"),
        (["run", "--margin", "-1"], "safety_margin"),
        (["run", "--scenario", "/nonexistent.toml"], "nonexistent"),
        (["run", "--opt", "novalue"], "--opt"),
        (["run", "--opt", "bogus=1"], "bogus"),
        (["run", "--sqp-iters", "0"], "--sqp-iters"),
        (["run", "--max-step-ms", "-1"], "--max-step-ms"),
    ],
)
def test_bad_cli_values(capsys, argv, word):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert word in err and "Traceback" not in err


def test_start_angle_not_wrapped_is_allowed():
    assert Scenario.default().replace(start=(1.5, 0.0, 3 * math.pi)).start[2] == 3 * math.pi
