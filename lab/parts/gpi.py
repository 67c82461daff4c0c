"""The ``gpi`` part: the GPI solve benchmark (our VI, GPI and PI against QuantEcon's on the same MDP, the default
preset periodic and on a finite horizon, its peak memory) and the closed loop of ``mpc-track run --solver gpi``;
the studies are :mod:`lab.studies.gpi`."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from ..results.core import Context, Data, Part, PartOutput, block, table
from ..studies.gpi import (
    CLOSED_LOOP_SEED,
    COURSE_GAMMA,
    FINITE_SCENARIO,
    FINITE_STEPS,
    QUICK_GRID,
    TOL,
    closed_loop,
    course_benchmark,
    default_benchmark,
    finite_benchmark,
    peak_memory_alone,
)
from .common import QUICK_STEPS


def compute(ctx: Context) -> dict[str, Any]:
    """The course preset's solves (a small grid in a quick run), the default preset's, the finite horizon's,
    the closed loop.

    Parameters
    ----------
    ctx : Context
        The run's context.

    Returns
    -------
    dict
        ``solve`` (the grid's label and :func:`~lab.studies.gpi.course_benchmark`), ``default`` (with
        ``peak_mb``, None in a quick run), ``finite`` (with ``stages``), ``closed_loop``, ``gamma``, ``tol``.
    """
    from dp.grid import GridSpec, preset

    grid = GridSpec(**QUICK_GRID) if ctx.quick else preset("course")
    label = "a small grid (quick run)" if ctx.quick else "course preset (the report's grid)"
    course = course_benchmark(grid, COURSE_GAMMA, TOL, repeat=ctx.pick(3, 1))
    default = default_benchmark(TOL)
    default["peak_mb"] = None if ctx.quick else peak_memory_alone()
    steps = ctx.pick(FINITE_STEPS, QUICK_STEPS)
    finite = {**finite_benchmark(steps), "stages": steps}
    loop = closed_loop(ctx.pick(None, QUICK_STEPS))
    return {
        "solve": {"grid": label, **course},
        "default": default,
        "finite": finite,
        "closed_loop": loop,
        "gamma": COURSE_GAMMA,
        "tol": TOL,
    }


def _f(n: int) -> str:
    return f"{n:,}"


def solve_table(course: dict[str, Any], default: dict[str, Any], finite: dict[str, Any], label: str) -> str:
    """The solve benchmark's table.

    Parameters
    ----------
    course, default, finite : dict
        :func:`course_benchmark`, :func:`default_benchmark` (with ``peak_mb``) and :func:`finite_benchmark`.
    label : str
        The first row's name (the grid solved).

    Returns
    -------
    str
        The markdown table.
    """
    o = course["ours"]
    rows: list[Sequence[Any]] = [
        [
            label,
            f"{_f(course['states'])} x {course['controls']}",
            f"{course['build_s']:.2f} s",
            f"{o['vi']['time_s']:.2f} s (VI, {o['vi']['sweeps']} sweeps) / {o['gpi']['time_s']:.2f} s (GPI) / "
            f"{o['pi']['time_s']:.2f} s (PI)",
            f"{o['vi']['bound']:.2g} / {o['gpi']['bound']:.2g} / {o['pi']['bound']:.2g}",
            "",
        ]
    ]
    for name, q in course["qe"].items():
        rows.append(
            [
                f"{name}, same MDP",
                "",
                "",
                f"{q['time_s']:.2f} s ({q['iterations']} iterations): **{q['slower']:.0f}x slower**",
                f"max abs V difference {q['max_diff']:.2g}",
                "",
            ]
        )
    if not course["qe"]:
        rows.append(["QuantEcon", "", "", course["qe_note"], "", ""])
    peak = default.get("peak_mb")
    rows.append(
        [
            "default preset, periodic (100 stages)",
            f"{_f(default['states'])} x {default['controls']}",
            f"{default['build_s']:.2f} s",
            f"{default['solve_s']:.2f} s ({default['sweeps']} sweeps + {default['eval_sweeps']} evaluation sweeps)",
            f"{default['bound']:.2g}",
            "not measured (quick run)" if peak is None else f"{peak:.0f} MiB alone",
        ]
    )
    rows.append(
        [
            f"default preset, a {finite['stages']}-step finite horizon (`{FINITE_SCENARIO}`)",
            f"{_f(finite['states'])} x {finite['controls']}",
            f"{finite['build_s']:.2f} s",
            f"{finite['solve_s']:.2f} s (one backward sweep; build + solve {finite['cpu_s']:.2f} s CPU)",
            "exact" if finite["bound"] == 0 else f"{finite['bound']:.2g}",
            "",
        ]
    )
    return table(["", "states x controls", "build", "solve", "|V - V*| bound", "peak memory"], rows)


def render(data: Data, ctx: Context) -> PartOutput:
    """The solve table and the closed loop's, with their readings.

    Parameters
    ----------
    data : mapping
        :func:`compute`'s numbers.
    ctx : Context
        The run's context.

    Returns
    -------
    PartOutput
        The section.
    """
    course, default, finite, loop = data["solve"], data["default"], data["finite"], data["closed_loop"]
    fastest = min(course["ours"], key=lambda m: course["ours"][m]["time_s"])
    qe = course["qe"]
    r1 = (
        f"Our fastest solve of the {_f(course['states'])}-state MDP is {fastest.upper()} "
        f"({course['ours'][fastest]['time_s']:.2f} s, gamma {data['gamma']}, tol {data['tol']:g})"
        + (
            "; on the very same MDP QuantEcon takes "
            + ", ".join(f"{q['slower']:.0f}x as long ({name})" for name, q in qe.items())
            + f", its values within {max(q['max_diff'] for q in qe.values()):.2g} of ours"
            if qe
            else f"; {course['qe_note']}"
        )
        + f". The default preset ({_f(default['states'])} states) builds and solves in "
        f"{default['build_s'] + default['solve_s']:.1f} s; its {finite['stages']}-step finite horizon in "
        f"{finite['build_s'] + finite['solve_s']:.1f} s."
    )
    n, f = loop["noisy"], loop["noise_free"]
    t2 = table(
        ["run", "final_error", "RMS [m]", "cost", "collisions", "min clearance [m]", "step median [ms]", "/ oracle"],
        [
            [
                f"seed {CLOSED_LOOP_SEED}",
                f"{n['final_error']:.2f}",
                f"{n['rms']:.3f}",
                f"{n['cost']:.1f}",
                n["collisions"],
                f"{n['min_clearance']:.3f}",
                f"{n['step_median_ms']:.2f}",
                "",
            ],
            [
                "no noise",
                f"{f['final_error']:.2f}",
                f"{f['rms']:.3f}",
                f"{f['cost']:.1f}",
                "",
                "",
                "",
                f"{f['ratio']:.3f}",
            ],
        ],
    )
    r2 = (
        f"gpi in closed loop on the default scenario: cost {n['cost']:.1f} with {n['collisions']} collisions "
        f"(seed {CLOSED_LOOP_SEED}); without noise {f['ratio']:.3f}x the whole-run optimum ({f['oracle_cost']:.2f})."
    )
    sf = f" --steps {QUICK_STEPS}" if ctx.quick else ""
    peak = default.get("peak_mb")
    cost = f"{_f(default['states'])} states: {default['build_s'] + default['solve_s']:.1f} s to build and solve" + (
        "" if peak is None else f", {peak:.0f} MiB at its peak (a process of its own)"
    )
    return PartOutput(
        snippets={"gpi-solve": r1, "gpi-cost": cost, "gpi-closed-loop": r2},
        blocks=(
            block(solve_table(course, default, finite, course["grid"]), r1),
            block(t2, r2, "Closed loop (`mpc-track run --solver gpi`):"),
        ),
        commands=(
            f"python -m lab.benchmarks.gpi --default{' --quick' if ctx.quick else ''}",
            f"mpc-track run --solver gpi --seed {CLOSED_LOOP_SEED}{sf}",
            f"mpc-track compare --solvers gpi --no-noise{sf}",
        ),
    )


PART = Part(
    "gpi",
    "GPI: the solve benchmark and the closed loop",
    compute,
    render,
    "GPI solves against QuantEcon",
    ("gpi-solve", "gpi-cost", "gpi-closed-loop"),
)
