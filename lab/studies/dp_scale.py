"""The GPI policy at scale (the study behind the results page's ``warehouse`` part): build and solve time and peak
memory against the workspace's size and the number of stages, the warehouse's policy and shield table, and the
guided controllers' closed loop on it.

Every solve runs in a fresh process (``python -m mpc gpi solve``, its own JSON summary: build, solve and the
process's peak resident memory, ``ru_maxrss``), with an empty cache, so nothing is shared between cases.

    python -m lab.benchmarks.dp_scale squares [--steps 240] [--scales 1,4,10,16.667]
    python -m lab.benchmarks.dp_scale stages [--stages 100,400,2000]
    python -m lab.benchmarks.dp_scale warehouse           # the policy and the shield's F
    python -m lab.benchmarks.dp_scale runs [--seeds 5]    # osqp-gpi (and shielded) on the tour
    python -m lab.benchmarks.dp_scale default --ref DIR [--pairs 3]   # against another checkout

``squares``: the default Lissajous and its two discs scaled by ``s`` (workspace +-3 s m, amplitude 2 s, the
discs at s times their centres with s times their radii), the reference's speed unchanged (frequencies / s),
run for ``--steps`` steps without a wrap (a finite horizon of that many stages).  ``stages``: the warehouse
tour cut to each length.  ``default --ref DIR`` solves the default scenario with this checkout and with the
one at ``DIR`` (``PYTHONPATH=DIR``) alternately and compares times, peaks and the two policies.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from mpc.io import to_toml
from mpc.scenario import LissajousReference, Obstacle, Scenario
from mpc.suite.families import generate

#: the squares of the issue's table: +-3, +-12, +-30 and +-50 m
SCALES = (1.0, 4.0, 10.0, 50.0 / 3.0)
STAGES = (100, 400, 2000)


def scaled_default(s: float, steps: int) -> Scenario:
    """The default scenario scaled by ``s`` with the reference's speed unchanged, as a finite horizon of ``steps``."""
    sc = Scenario.default()
    ref = sc.reference
    assert isinstance(ref, LissajousReference)
    ref = dataclasses.replace(
        ref,
        amplitude=(s * ref.amplitude[0], s * ref.amplitude[1]),
        frequency=(ref.frequency[0] / s, ref.frequency[1] / s),
        center=(s * ref.center[0], s * ref.center[1]),
        period_steps=0,
    )
    discs = tuple(Obstacle((s * o.center[0], s * o.center[1]), s * o.radius) for o in sc.obstacles)
    return sc.replace(
        name=f"default-x{s:g}",
        reference=ref,
        obstacles=discs,
        limits={"workspace": tuple(s * w for w in sc.limits.workspace)},
        start=(s * sc.start[0], s * sc.start[1], sc.start[2]),
        steps=steps,
    )


def warehouse(steps: int | None = None, instance: int = 0) -> Scenario:
    sc = generate("warehouse", instance)
    return sc if steps is None else sc.replace(steps=steps, name=f"warehouse-{instance}-{steps}")


def cli_solve(scenario: Scenario, folder: Path, pythonpath: str | None = None, timeout: float = 900) -> dict[str, Any]:
    """``python -m mpc gpi solve`` on ``scenario`` in a fresh process with an empty cache; its JSON summary, the
    wall time of the whole command and the policy file's path."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{scenario.name}.toml"
    path.write_text(to_toml(scenario.to_dict()))
    out = folder / f"{scenario.name}.npz"
    env = {**os.environ, "MPC_TRACK_CACHE": str(folder / "cache")}
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "mpc", "gpi", "solve", "--scenario", str(path), "--out", str(out), "--no-progress"],
        capture_output=True, text=True, env=env, timeout=timeout, cwd=folder,  # not a checkout's root: PYTHONPATH wins
    )  # fmt: skip
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"gpi solve on {scenario.name} failed: {proc.stderr.strip()[-400:]}")
    info = json.loads(out.with_suffix(".json").read_text())
    keep = ("states", "build_s", "solve_s", "peak_memory_mb", "iterations", "eval_sweeps", "error_bound", "estimate")
    return {**{k: info.get(k) for k in keep}, "wall_s": wall, "file": str(out)}


def squares(scales=SCALES, steps: int = 240, folder: Path | None = None) -> list[dict[str, Any]]:
    """:func:`cli_solve` of :func:`scaled_default` for each scale."""
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(folder or tmp)
        rows = []
        for s in scales:
            sc = scaled_default(s, steps)
            half = s * 3.0
            rows.append(
                {"scale": s, "half_width_m": half, "discs": len(sc.obstacles), **cli_solve(sc, base / f"sq{s:g}")}
            )
        return rows


def stages(counts=STAGES, folder: Path | None = None) -> list[dict[str, Any]]:
    """:func:`cli_solve` of the warehouse tour cut to each number of steps, and the bytes each state adds."""
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(folder or tmp)
        rows = [{"stages": n, **cli_solve(warehouse(n), base / f"st{n}")} for n in counts]
    for r in rows:
        r["mib_per_mstate"] = r["peak_memory_mb"] / (r["states"] / 1e6)
    if len(rows) > 1:
        a, b = rows[0], rows[-1]
        slope = (b["peak_memory_mb"] - a["peak_memory_mb"]) * 2**20 / (b["states"] - a["states"])
        for r in rows:
            r["bytes_per_state"] = slope
    return rows


def warehouse_tables(steps: int | None = None, horizon: int = 20) -> dict[str, Any]:
    """The warehouse's policy (:func:`cli_solve`) and the shield's ``F`` for look-ahead ``horizon`` solved on it in
    a second fresh process (:func:`dp.safety.solve_risk`)."""
    with tempfile.TemporaryDirectory() as tmp:
        sc = warehouse(steps)
        pol = cli_solve(sc, Path(tmp))
        code = (
            "import json, sys, time\n"
            "from dp.policy import load_policy\nfrom dp.safety import solve_risk\n"
            "from mpc.scenario import load_scenario\n"
            "sc = load_scenario(sys.argv[1]); pol = load_policy(sys.argv[2], sc)\n"
            f"t = time.perf_counter(); table, res = solve_risk(sc, pol, {horizon}, progress=False)\n"
            "print(json.dumps({**table.info, 'wall_s': time.perf_counter() - t}))\n"
        )
        proc = subprocess.run(
            [sys.executable, "-c", code, str(Path(tmp) / f"{sc.name}.toml"), pol["file"]],
            capture_output=True, text=True, timeout=900,
        )  # fmt: skip
        if proc.returncode != 0:
            raise RuntimeError(f"the shield's F on {sc.name} failed: {proc.stderr.strip()[-400:]}")
        risk = json.loads(proc.stdout.strip().splitlines()[-1])
    pol.pop("file")
    return {"scenario": sc.name, "steps": sc.steps, "discs": len(sc.obstacles), "policy": pol, "risk": risk}


def closed_loop(solvers=("osqp-gpi", "osqp-gpi[shield=dp]"), seeds=range(5), steps: int | None = None):
    """Each solver on the warehouse tour and on the default scenario, seed by seed alternately (one controller
    per solver and scenario, built first): collisions, step time median and p95, RMS error."""
    from mpc import make_controller, simulate
    from mpc.experiments.runner import solver_spec, variant_options

    cases = {"warehouse": warehouse(steps), "default": Scenario.default()}
    out: dict[str, Any] = {}
    for solver in solvers:
        spec = solver_spec(solver)
        ctrls = {
            name: make_controller(spec.solver, sc, **dict(variant_options(spec, {}))) for name, sc in cases.items()
        }
        runs: dict[str, list] = {name: [] for name in cases}
        for seed in seeds:
            for name, sc in cases.items():  # alternately: the machine's load falls on both alike
                s = simulate(sc, ctrls[name], seed=seed).summary()
                t = s["step_time_ms"]
                runs[name].append({
                    "seed": seed, "collisions": s["collisions"], "median_ms": t["median"], "p95_ms": t["p95"],
                    "rms": s["rms_position_error"], "min_clearance": s["min_clearance"], "steps": s["steps"],
                })  # fmt: skip
        out[solver] = runs
    return out


def default_against(ref: str, pairs: int = 3) -> dict[str, Any]:
    """The default scenario solved by this checkout and by the one at ``ref``, alternately ``pairs`` times:
    medians of build + solve and of the peak, and the policies compared (greedy control, value)."""
    sc = Scenario.default()
    rows: dict[str, list] = {"this": [], "ref": []}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(pairs):
            for who, path in (("this", None), ("ref", ref)):
                rows[who].append(cli_solve(sc, Path(tmp) / f"{who}{i}", pythonpath=path))
        with np.load(rows["this"][0]["file"]) as a, np.load(rows["ref"][0]["file"]) as b:
            same = float(np.mean(a["policy"] == b["policy"]))
            dv = np.abs(a["value"].astype(float) - b["value"].astype(float))
    med = {who: {k: float(np.median([r[k] for r in rs])) for k in ("build_s", "solve_s", "peak_memory_mb", "wall_s")}
           for who, rs in rows.items()}  # fmt: skip
    for m in med.values():
        m["build_solve_s"] = m["build_s"] + m["solve_s"]
    return {
        "medians": med,
        "ratio_build_solve": med["this"]["build_solve_s"] / med["ref"]["build_solve_s"],
        "ratio_wall": med["this"]["wall_s"] / med["ref"]["wall_s"],
        "policy_equal": same,
        "value_diff_max": float(dv.max()),
        "value_diff_median": float(np.median(dv)),
        "runs": {who: [{k: v for k, v in r.items() if k != "file"} for r in rs] for who, rs in rows.items()},
    }
