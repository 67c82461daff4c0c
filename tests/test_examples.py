"""Every example runs headless on a short run (MPC_EXAMPLE_STEPS) and exits 0."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "examples").glob("[0-9][0-9]_*.py"))  # the numbered examples (not the benchmarks)
# keep the test's own runtime bounded: solvers that may need minutes of set-up (a GPI policy) are left out
EXTRA_ARGS = {
    "03_compare_solvers.py": ["--solvers", "baseline,ipopt", "--seeds", "2"],
    "07_margin_study.py": ["--seeds", "2", "--margins", "0,0.15", "--noise", "1,2"],
    "08_risk_study.py": ["--seeds", "2", "--risks", "none,0.01", "--floors", "0.05", "--noise", "1,2"],
    "10_two_answers_to_a_trap.py": ["--seeds", "1"],
    "11_suite_cases.py": ["osqp,ipopt[candidates=false]", "--families", "on-path,gate", "--instances", "10"],
}


def test_examples_exist():
    assert {p.name for p in EXAMPLES} >= {
        "01_track_default.py",
        "02_custom_scenario_waypoints.py",
        "03_compare_solvers.py",
        "04_report_tables.py",
        "05_qpsolvers_backend.py",
        "06_gpi_policy.py",
        "07_margin_study.py",
        "10_two_answers_to_a_trap.py",
        "11_suite_cases.py",
    }


@pytest.mark.parametrize("example", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_example_runs_headless(example, tmp_path):
    env = {
        **os.environ,
        "MPC_EXAMPLE_STEPS": "12",
        "MPLBACKEND": "Agg",
        "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
    }
    proc = subprocess.run(
        [sys.executable, str(example), *EXTRA_ARGS.get(example.name, [])],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert proc.stdout.strip()
