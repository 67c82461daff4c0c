"""The ``oracle`` part: the noise-free whole-run optimum (three ways) and each controller's noise-free cost over it."""

from __future__ import annotations

from typing import Any

from ..results.core import Context, Data, Part, PartOutput, block, ratio, table
from .common import GUIDED, default_scenario, labels, steps_flag

SOLVERS = ("baseline", "ipopt", "fatrop", "osqp", "osqp-sqp", "gpi", *GUIDED)
#: the oracle every ratio is taken to, then the two ways of posing it that show what each choice is worth
YARDSTICK, NO_MARGIN, RAW = "unwrapped heading (the yardstick)", "--margin 0", "--heading raw"


def compute(ctx: Context) -> dict[str, Any]:
    """The oracle three ways, then every controller without noise.

    Parameters
    ----------
    ctx : Context
        The run's context.

    Returns
    -------
    dict
        ``steps``, ``oracles`` (per way: status, iterations, solve time, cost, RMS) and ``solvers`` (per label:
        cost, its ratio to the yardstick's, RMS).
    """
    from mpc.experiments import compare
    from mpc.oracle import OracleSettings, solve_oracle

    sc = default_scenario(ctx)
    oracles = {
        YARDSTICK: solve_oracle(sc),
        NO_MARGIN: solve_oracle(sc.replace(safety_margin=0.0)),
        RAW: solve_oracle(sc, OracleSettings(heading="raw")),
    }
    rows_o = {
        k: {
            "status": v.status,
            "iterations": v.iterations,
            "solve_s": v.solve_time_s,
            "cost": v.cost,
            "rms": v.result.metrics["rms_position_error"],
        }
        for k, v in oracles.items()
    }
    cost = oracles[YARDSTICK].cost
    cmp = compare(sc, list(SOLVERS), noise=False, oracle=False)
    rows = {}
    for label, a in cmp.solvers.items():
        c = a["closed_loop_cost"]["mean"]
        rows[label] = {"cost": c, "ratio": c / cost, "rms": a["rms_position_error"]["mean"]}
    return {"steps": sc.steps, "oracles": rows_o, "solvers": rows}


def render(data: Data, ctx: Context) -> PartOutput:
    """The oracle's table and the noise-free ratios', with their readings.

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
    rows_o, rows = data["oracles"], data["solvers"]
    o = rows_o[YARDSTICK]
    t1 = table(
        ["oracle", "IPOPT status", "iterations", "solve [s]", "closed-loop cost", "RMS [m]"],
        [
            [k, r["status"], r["iterations"], f"{r['solve_s']:.2f}", f"{r['cost']:.2f}", f"{r['rms']:.4f}"]
            for k, r in rows_o.items()
        ],
    )
    raw = rows_o[RAW]["cost"]
    r1 = (
        f"The noise-free whole-run optimum ({data['steps']} controls in one NLP) costs {o['cost']:.2f} "
        f"(RMS {o['rms']:.4f} m, {o['status']}); without the safety margin "
        f"{rows_o[NO_MARGIN]['cost']:.2f}; posed with the raw reference heading, which jumps by 2 pi, IPOPT stops "
        f"at {raw:.2f} ({ratio(raw, o['cost'], 2)} the yardstick)."
    )
    t2 = table(
        ["solver", "closed-loop cost", "/ oracle", "RMS [m]"],
        [[k, f"{r['cost']:.1f}", f"{r['ratio']:.4f}", f"{r['rms']:.4f}"] for k, r in rows.items()],
    )
    mpcs = {k: r for k, r in rows.items() if k != "baseline"}
    best, worst = min(mpcs, key=lambda k: mpcs[k]["ratio"]), max(mpcs, key=lambda k: mpcs[k]["ratio"])
    r2 = (
        f"Without noise (the controllers still plan for the scenario's noise: the chance constraints are on), the "
        f"receding-horizon controllers reach {mpcs[best]['ratio']:.4f} ({best}) to {mpcs[worst]['ratio']:.4f} "
        f"({worst}) times the whole-run optimum"
        + (f"; the baseline {rows['baseline']['ratio']:.3f}." if "baseline" in rows else ".")
    )
    sf = steps_flag(ctx)
    return PartOutput(
        snippets={"oracle": r1, "oracle-ratios": r2},
        blocks=(block(t1, r1), block(t2, r2, "Noise-free closed loop, cost / oracle cost:")),
        commands=(
            f"mpc-track oracle{sf}",
            f"mpc-track oracle --margin 0{sf}",
            f"mpc-track oracle --heading raw{sf}",
            f"mpc-track compare --solvers {labels(list(rows))} --no-noise{sf}",
        ),
    )


PART = Part(
    "oracle",
    "The yardstick: the whole-run optimum",
    compute,
    render,
    "the oracle and noise-free cost / oracle",
    ("oracle", "oracle-ratios"),
)
