"""The NLP on every cycle DP solves (issue 23): DP, then the NLP on DP's schedule.

Cycles: UDDS, HWFET, WLTC, NEDC, the first 573 s of US06 and the four shipped real-world
logs (:func:`psfhv_opt.cycles.real_world_logs`), from SOC 0.6, at the paper's design or
at the design of ``--design FILE``. The NLP ends at DP's own final SOC (equal final SOC,
no correction). Each approach (``--approach``, repeatable) is a set of ``nlp.solve``
options; ``default`` is the shipped one. Writes ``summary.csv`` (one row per cycle and
approach: Ipopt's status, iterations per solve, wall time, fuel against DP) with the
load average beside each timing. DP runs are cached as pickles in ``--dp-cache`` (they
take minutes per cycle at the full grid); a cached run is used only for the same design
and cycle (and DP options: ``--dp-soc-grid``, ``--dp-soc-spacing``).

    python studies/nlp_every_cycle.py [--design FILE] [--approach default ...]
        [--cycle NAME ...] [--dp-cache DIR] [--dp-soc-grid N] [--dp-soc-spacing S]
        [--out DIR] [--csv NAME]
    python studies/nlp_every_cycle.py --markdown CSV   # a table of it as docs/nlp.md's

Ipopt's tolerances are the NLP's (``nlp.solve``): tol 1e-6 on the overall scaled NLP error,
an acceptable exit at 1e-5 for ten iterates (``ipopt_status`` then says
``Solved_To_Acceptable_Level``), constr_viol_tol and dual_inf_tol at Ipopt's defaults.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import pickle
import time
from pathlib import Path

import pandas as pd

from psfhv_opt.cycles import load_cycle, real_world_logs
from psfhv_opt.params import default_params
from psfhv_opt.strategies import nlp, run_strategy

SOC_INITIAL = 0.6
#: (cycle name, seconds kept from its start or None for all of it)
CYCLES = (("UDDS", None), ("HWFET", None), ("WLTC", None), ("NEDC", None), ("US06", 573.0)) + tuple(
    (name, None) for name in real_world_logs()
)
#: Approaches measured: label -> nlp.solve options.
APPROACHES = {
    "default": {},
    # the schedule's trajectory as the start, but Ipopt's own bound push (1 %) and mu_init
    "ipopt-push": {"ipopt_options": {"bound_push": 0.01, "bound_frac": 0.01, "mu_init": 0.1}},
    # the margins of the first transcription (1 rad/s, 1e-3, 0.5 N m)
    "wide-margins": {"margin_omega_e_rad_s": 1.0, "margin_ratio": 1e-3, "margin_torque_nm": 0.5},
    # no warm start: a smoothed first solve from a flat guess
    "cold": {"warm_start": False},
    # Ipopt's own multiplier step (tied to the primal step): the default before issue 23's
    # last step, which stopped at the acceptable level on US06 (0-573 s) and RW_CMAP_SUBURBAN
    "primal-multiplier-step": {"ipopt_options": {"alpha_for_y": "primal"}},
}
COLUMNS = [
    "cycle",
    "approach",
    "status",
    "ipopt_status",
    "iterations",
    "nlp_pass_iterations",
    "nlp_branch_passes",
    "fuel_g",
    "dp_fuel_g",
    "vs_dp_pct",
    "soc_final",
    "dp_soc_final",
    "nlp_solve_s",
    "wall_s",
    "load_1min",
    "dp_status",
    "dp_wall_s",
    "dp_options",
    "message",
]


def cycle_of(name: str, head_s: float | None):
    cycle = load_cycle(name)
    return cycle if head_s is None else cycle.head(head_s)


def label_of(name: str, head_s: float | None) -> str:
    return name if head_s is None else f"{name}[:{head_s:g}s]"


def dp_run(params, cycle, label: str, cache: Path | None, dp_options: dict | None = None):
    """DP on ``cycle`` (cached by design, cycle and DP options), and its wall time [s]."""
    dp_options = dict(dp_options or {})
    key = hashlib.sha1(
        repr((params, label) + ((sorted(dp_options.items()),) if dp_options else ())).encode()
    ).hexdigest()[:12]
    path = None if cache is None else cache / f"dp_{label.replace(':', '_')}_{key}.pkl"
    if path is not None and path.exists():
        with path.open("rb") as f:
            return pickle.load(f)
    start = time.perf_counter()
    result = run_strategy("dp", params, cycle, SOC_INITIAL, **dp_options)
    out = (result, time.perf_counter() - start)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("wb") as f:
            pickle.dump(out, f)
    return out


def run(
    params,
    approaches,
    cycles,
    out: Path,
    cache: Path | None,
    dp_options: dict | None = None,
    csv_name: str = "summary.csv",
) -> pd.DataFrame:
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for name, head_s in cycles:
        cycle = cycle_of(name, head_s)
        label = label_of(name, head_s)
        dp, dp_wall_s = dp_run(params, cycle, label, cache, dp_options)
        for approach in approaches:
            start = time.perf_counter()
            result = nlp.solve(
                params,
                cycle,
                SOC_INITIAL,
                schedule=dp,
                soc_final=dp.summary["soc_final"],
                **APPROACHES[approach],
            )
            wall_s = time.perf_counter() - start
            s = {**result.summary, **result.diagnostics}
            row = {key: s.get(key) for key in COLUMNS}
            row.update(
                cycle=label,
                approach=approach,
                wall_s=wall_s,
                load_1min=os.getloadavg()[0],
                dp_fuel_g=dp.summary["fuel_g"],
                dp_soc_final=dp.summary["soc_final"],
                dp_status=dp.summary["status"],
                dp_wall_s=dp_wall_s,
                dp_options=repr(dict(dp_options or {})),
                vs_dp_pct=100.0 * (s["fuel_g"] / dp.summary["fuel_g"] - 1.0),
                message=str(s.get("message", ""))[:200],
            )
            rows.append(row)
            print(
                f"{label:18s} {approach:12s} {row['status']:14s} {row['ipopt_status']:28s} "
                f"it {row['nlp_pass_iterations']:>9s} {row['fuel_g']:9.2f} g "
                f"({row['vs_dp_pct']:+.3f} % vs DP) {wall_s:6.1f} s load "
                f"{row['load_1min']:.1f}",
                flush=True,
            )
            pd.DataFrame(rows, columns=COLUMNS).to_csv(out / csv_name, index=False)
    return pd.DataFrame(rows, columns=COLUMNS)


def markdown(table: pd.DataFrame) -> str:
    """The rows of ``table`` (this study's CSV) as docs/nlp.md's table."""
    lines = [
        "| cycle | approach | DP [g] (status) | NLP [g] | NLP vs DP | Ipopt | iterations "
        "(per solve) | Ipopt solves [s] | NLP wall [s] | load |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in table.itertuples():
        lines.append(
            f"| {r.cycle} | {r.approach} | {r.dp_fuel_g:.2f} ({r.dp_status}) | {r.fuel_g:.2f} | "
            f"{r.vs_dp_pct:+.3f} % | {r.ipopt_status} | {r.iterations} ({r.nlp_pass_iterations}) "
            f"| {r.nlp_solve_s:.1f} | {r.wall_s:.1f} | {r.load_1min:.1f} |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--design", type=Path, help="design TOML (default: the paper's)")
    parser.add_argument(
        "--approach",
        action="append",
        choices=list(APPROACHES),
        help="approach to run (repeatable; default: default)",
    )
    parser.add_argument(
        "--cycle",
        action="append",
        help="cycle name (repeatable; US06 is cut at 573 s; default: all of CYCLES)",
    )
    parser.add_argument("--dp-cache", type=Path, default=None, help="folder of cached DP runs")
    parser.add_argument("--dp-soc-grid", type=int, help="DP's SOC nodes (default: DP's)")
    parser.add_argument("--dp-soc-spacing", help="DP's SOC node spacing (default: DP's)")
    parser.add_argument("--out", type=Path, default=Path("results/nlp_every_cycle"))
    parser.add_argument("--csv", default="summary.csv", help="file name of the table in OUT")
    parser.add_argument(
        "--markdown", type=Path, metavar="CSV", help="print CSV (this study's) as markdown"
    )
    args = parser.parse_args(argv)
    if args.markdown is not None:
        print(markdown(pd.read_csv(args.markdown, dtype={"nlp_pass_iterations": str})))
        return 0
    if args.design is not None:
        from psfhv_opt.design_file import load_design

        params = load_design(args.design)
    else:
        params = default_params()
    cycles = CYCLES if not args.cycle else tuple(c for c in CYCLES if c[0] in args.cycle)
    dp_options = {
        key: value
        for key, value in (("soc_grid", args.dp_soc_grid), ("soc_spacing", args.dp_soc_spacing))
        if value is not None
    }
    run(
        params,
        args.approach or ["default"],
        cycles,
        args.out,
        args.dp_cache,
        dp_options,
        args.csv,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
