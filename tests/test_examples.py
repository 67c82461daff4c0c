"""Every example runs headless on a short run (MPC_EXAMPLE_STEPS) and exits 0; every lab benchmark starts."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "examples").glob("[0-9][0-9]_*.py"))  # the numbered one-idea examples
BENCHMARKS = sorted(p.stem for p in (ROOT / "lab" / "benchmarks").glob("*.py") if p.stem not in ("__init__", "common"))
# keep the test's own runtime bounded: solvers that may need minutes of set-up (a GPI policy) are left out
EXTRA_ARGS = {
    "03_compare_solvers.py": ["--solvers", "baseline,ipopt", "--seeds", "2"],
    "07_margins_and_risk.py": ["--seeds", "2", "--margins", "0,0.15", "--noise", "1,2", "--risks", "none,0.01"],
    "09_suite_instance.py": ["--solvers", "osqp,ipopt[candidates=false]", "--family", "gate"],
    "10_two_answers_to_a_trap.py": ["--seeds", "1"],
    "11_gymnasium_shield.py": ["--families", "waypoints", "--seeds", "1"],  # one policy to solve (a finite horizon)
}
#: benchmarks run for real (tiny) besides ``--help``: those no results part covers
BENCHMARK_RUNS = {
    "terminal": ["build"],
    "trap_layouts": ["--seeds", "1", "--layouts", "corner-straight", "--solvers", "osqp", "--no-gpi"],
    "suite_cases": ["osqp", "--families", "gate", "--instances", "10", "--seeds", "1"],
}


def _env() -> dict:
    return {
        **os.environ,
        "MPC_EXAMPLE_STEPS": "12",
        "MPLBACKEND": "Agg",
        "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
    }


def test_examples_exist():
    assert {p.name for p in EXAMPLES} == {
        "01_track_default.py",
        "02_custom_scenario_waypoints.py",
        "03_compare_solvers.py",
        "04_report_tables.py",
        "05_qpsolvers_backend.py",
        "06_gpi_policy.py",
        "07_margins_and_risk.py",
        "09_suite_instance.py",
        "10_two_answers_to_a_trap.py",
        "11_gymnasium_shield.py",
    }
    assert not list((ROOT / "examples").glob("benchmark_*.py")), "the benchmarks live in the lab (lab/benchmarks)"
    assert {"qp", "tail", "gpi", "trap_layouts"} <= set(BENCHMARKS)


@pytest.mark.parametrize("example", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_example_runs_headless(example, tmp_path):
    proc = subprocess.run(
        [sys.executable, str(example), *EXTRA_ARGS.get(example.name, [])],
        cwd=tmp_path,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert proc.stdout.strip()


@pytest.mark.parametrize("name", BENCHMARKS)
def test_benchmark_starts(name, tmp_path):
    """``python -m lab.benchmarks.NAME`` from another folder, the checkout on the path."""
    runs = [["--help"]] + ([BENCHMARK_RUNS[name]] if name in BENCHMARK_RUNS else [])
    for args in runs:
        proc = subprocess.run(
            [sys.executable, "-m", f"lab.benchmarks.{name}", *args],
            cwd=tmp_path,
            env=_env(),
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
        assert proc.stdout.strip()
