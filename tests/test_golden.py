"""The shipped defaults, recorded: every registered solver's default run, figure for figure.

``tests/data/golden_defaults.json`` holds the ``summary.json`` of each registered solver built with no
options at all (what a user gets from ``mpc-track run --solver NAME``) on four cases: the default
scenario at seeds 10 and 11, and the suite instances ``on-path/0`` (a periodic loop with discs on the
path) and ``waypoints/0`` (a non-periodic path: GPI's finite horizon) at seed 0.  One controller per
solver and scenario runs its seeds in order, as the recording did.  Floats agree to ``REFERENCE_RTOL``
(tests/conftest.py); timings are not figures.  Only the recorded keys are compared, so a summary may
gain keys without a new recording.

``tests/test_reference.py`` pins the older single-plan, fixed-margin settings; this file pins what ships.
A ``qpsolvers:NAME`` backend's answers depend on its own release (a first-order solver such as SCS stops at
a loose tolerance), so the version each was recorded with is kept (``_versions``) and a backend installed at
another version is skipped with both versions named; the project's own solvers are always compared.
A change that moves a default run must re-record it (``python tests/test_golden.py --record [SOLVER,...]``)
and say which figures moved and why.  A solver whose dependencies do not import here is skipped.

Another CPU gives other last bits, and a few runs take another path there.  Such a path is kept as one of
the entry's ``alternates``, each with the ``machine`` it ran on, the ``reason`` it differs, where it was
``recorded`` and the ``figures`` that differ (``python tests/test_golden.py --alternate SOLVER,... --machine
TEXT --reason TEXT`` adds this machine's figures where no recorded path matches; check first that the same
code at its recording commit gives them).  There are :data:`ALTERNATES` = 11, all from an AMD EPYC: the dense
and first-order backends (``qpsolvers:daqp`` once, ``proxqp`` three times, ``scs`` four times), ``osqp-sqp`` on
the two suite cases (3e-5 of a figure), and ``qpsolvers:highs`` on waypoints/0, where HiGHS 1.16's QP solver
loops at the warm-up and is stopped by the backend's time cap (a fallback).
"""

from __future__ import annotations

import importlib.metadata
import json
import sys
from pathlib import Path

import pytest

from mpc import registry
from mpc.errors import UnknownSolverError
from mpc.io import to_json
from mpc.scenario import Scenario
from mpc.simulate import simulate
from mpc.suite.families import generate

GOLDEN = Path(__file__).resolve().parent / "data" / "golden_defaults.json"
#: how many alternate paths the recording keeps (the module docstring names them); one more must be argued
ALTERNATES = 11
#: (family or "default", instance, seed), run in this order by one controller per scenario
CASES = (("default", None, 10), ("default", None, 11), ("on-path", 0, 0), ("waypoints", 0, 0))
TIMINGS = ("step_time_ms", "total_time_s")
#: the distribution behind each qpsolvers backend (its answers change with its release)
BACKEND_PACKAGES = {
    "clarabel": "clarabel",
    "daqp": "daqp",
    "highs": "highspy",
    "osqp": "osqp",
    "piqp": "piqp",
    "proxqp": "proxsuite",
    "scs": "scs",
    "cvxopt": "cvxopt",
    "ecos": "ecos",
    "quadprog": "quadprog",
}


def backend_version(solver: str) -> str | None:
    """The installed version of a ``qpsolvers:NAME`` solver's backend (None for the project's own solvers)."""
    if not solver.startswith("qpsolvers:"):
        return None
    package = BACKEND_PACKAGES.get(solver.split(":", 1)[1], solver.split(":", 1)[1])
    try:
        return importlib.metadata.version(package)
    except importlib.metadata.PackageNotFoundError:
        return None


def _scenario(family: str, instance: int | None) -> Scenario:
    return Scenario.default() if family == "default" else generate(family, int(instance or 0))


def default_summaries(solver: str) -> dict[str, dict]:
    """``{"SOLVER/SCENARIO/SEED": summary}`` of ``solver``'s default runs on :data:`CASES` (timings dropped)."""
    out: dict[str, dict] = {}
    controllers: dict[str, object] = {}
    for family, instance, seed in CASES:
        sc = _scenario(family, instance)
        if sc.name not in controllers:
            controllers[sc.name] = registry.make_controller(solver, sc)
        summary = simulate(sc, controllers[sc.name], seed=seed).summary()  # type: ignore[arg-type]
        for key in TIMINGS:
            summary.pop(key)
        out[f"{solver}/{sc.name}/{seed}"] = json.loads(to_json(summary))  # as summary.json holds it
    return out


def _recorded() -> dict[str, dict]:
    return {k: v for k, v in json.loads(GOLDEN.read_text()).items() if k != "_versions"}


def _versions() -> dict[str, str]:
    return json.loads(GOLDEN.read_text()).get("_versions", {})


def _solvers() -> list[str]:
    return sorted({key.split("/", 1)[0] for key in _recorded()})


def test_every_registered_solver_has_a_recording():
    names = {e.name for e in registry.entries()}
    missing = sorted(names - set(_solvers()))
    assert not missing, f"record their shipped defaults: python tests/test_golden.py --record {','.join(missing)}"


def test_every_alternate_says_where_it_ran_and_why():
    """Each alternate path names its machine and the reason it differs, beside its figures; there are
    :data:`ALTERNATES` (a new one changes this count and the module docstring, with its reason)."""
    from conftest import ALTERNATE_KEYS

    alternates = [(key, alt) for key, entry in _recorded().items() for alt in entry.get("alternates", ())]
    assert len(alternates) == ALTERNATES
    for key, alt in alternates:
        assert tuple(sorted(alt)) == tuple(sorted(ALTERNATE_KEYS)), key
        assert alt["machine"] and len(alt["reason"]) > 20 and alt["figures"], key
        assert set(alt["figures"]) <= set(_recorded()[key]) - {"alternates"}, key


def test_nested_figures_agree_to_the_tolerance_and_a_move_is_seen(assert_reference):
    want = {"margins": {"stage_T": {"mean": 0.22093382974966264, "max": [0.15, 0.26]}}, "collisions": 0}
    last_bits = {"margins": {"stage_T": {"mean": 0.22093382974592865, "max": [0.15, 0.26 * (1 + 1e-12)]}}}
    assert_reference({**last_bits, "collisions": 0}, want, "last bits")
    for moved in (
        {"margins": {"stage_T": {"mean": 0.2212, "max": [0.15, 0.26]}}, "collisions": 0},
        {"margins": {"stage_T": {"mean": 0.22093382974966264, "max": [0.15, 0.27]}}, "collisions": 0},
        {"margins": {"stage_T": {"mean": 0.22093382974966264}}, "collisions": 0},
        {**last_bits, "collisions": 1},
    ):
        with pytest.raises(AssertionError):
            assert_reference(moved, want, "moved")


@pytest.mark.slow
@pytest.mark.parametrize("solver", _solvers())
def test_default_run_is_the_recorded_one(solver, assert_reference):
    try:
        registry.get(solver).controller_class()
    except UnknownSolverError as exc:
        pytest.skip(str(exc))
    want, have = _versions().get(solver), backend_version(solver)
    if want is not None and have != want:
        pytest.skip(f"{solver} was recorded with its backend at {want}; {have} is installed")
    recorded = _recorded()
    for key, got in default_summaries(solver).items():
        want = recorded[key]
        assert_reference(got, want, key)


def _record_alternates(chosen: list[str], data: dict[str, dict], machine: str, reason: str) -> None:
    """Add, to each of ``chosen``'s recorded runs that this machine does not reproduce, this machine's
    figures where they differ, as one more of the entry's ``alternates`` (with ``machine`` and ``reason``)."""
    import subprocess

    from conftest import paths_differ

    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    for name in chosen:
        for key, got in default_summaries(name).items():
            want = data[key]
            tries = paths_differ(got, want)
            if all(tries):
                figures = {k: got[k] for k in tries[0]}
                alt = {"machine": machine, "reason": reason, "recorded": head, "figures": figures}
                want.setdefault("alternates", []).append(alt)
                print(f"{key}: an alternate path ({', '.join(sorted(tries[0]))}); update ALTERNATES")


if __name__ == "__main__":  # python tests/test_golden.py --record | --alternate [SOLVER,...] --machine M --reason R
    import argparse

    ap = argparse.ArgumentParser(description="record the shipped defaults' runs, or another machine's path")
    ap.add_argument("mode", choices=("record", "alternate"), help="--record or --alternate")
    ap.add_argument("solvers", nargs="?", help="comma-separated (default: every available solver)")
    ap.add_argument("--machine", help="with --alternate: the machine (CPU, cores) the path was seen on")
    ap.add_argument("--reason", help="with --alternate: why the path differs there")
    args = ap.parse_args([a[2:] if a in ("--record", "--alternate") else a for a in sys.argv[1:]])
    chosen = args.solvers.split(",") if args.solvers else [e.name for e in registry.entries() if e.available]
    data = _recorded() if GOLDEN.exists() else {}
    versions = _versions() if GOLDEN.exists() else {}
    if args.mode == "alternate":
        if not (args.machine and args.reason):
            sys.exit("--alternate needs --machine and --reason: say where the path ran and why it differs")
        _record_alternates(chosen, data, args.machine, args.reason)
        chosen = []
    for name in chosen:
        data = {k: v for k, v in data.items() if k.split("/", 1)[0] != name}
        data.update(default_summaries(name))
        version = backend_version(name)
        if version is not None:
            versions[name] = version
        print(f"recorded {name}")
    GOLDEN.write_text(json.dumps({**data, "_versions": versions}, indent=1, sort_keys=True) + "\n")
