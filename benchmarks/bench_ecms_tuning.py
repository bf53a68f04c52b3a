"""Benchmark: the ECMS equivalence-factor search, in-house Illinois against scipy's
``brentq`` and ``toms748``, on the paper's design and a sample of the paper-neighbourhood
sweep designs (UDDS and HWFET from SOC 0.6).

Each root-finder gets the same start: the bracket (2.9, 3.2) widened the same way, the
same passes (fast method, one pass cache per run) and the same exit: it stops as soon as
|SOC error| <= 1e-3 (scipy's finders through an exception raised from the function: the
"callback for the jumps"), and when it does not, the regeneration trim starts from the
smallest s whose SOC ended high. Prints per design and cycle the passes, the status, the
final-SOC error and the fuel, and the totals. Not a test; docs/ecms.md quotes its output.

    python benchmarks/bench_ecms_tuning.py [--designs 20] [--cycles UDDS HWFET]
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import pandas as pd
from scipy import optimize

from psfhv_opt import powertrain as pt
from psfhv_opt.cycles import load_cycle
from psfhv_opt.kinematics import design_feasibility
from psfhv_opt.params import default_params
from psfhv_opt.strategies import ecms
from psfhv_opt.strategies.ecms.trim import TRIM_MAX_SOC, trim_regen
from psfhv_opt.strategies.ecms.tuning import (
    DEFAULT_BRACKET,
    S_LIMITS,
    S_RESOLUTION,
    PassTuner,
    find_equivalence_factor,
)

SOC_INITIAL = 0.6
SOC_TOL = 1e-3
GAP_TABLE = (
    Path(__file__).resolve().parents[1]
    / "results"
    / "sweep_paper_neighbourhood"
    / "report"
    / "gap.csv"
)


class _Landed(Exception):
    def __init__(self, s: float) -> None:
        self.s = s


def scipy_search(method: str):
    """find_equivalence_factor's widening, then scipy's bracketed solver inside."""
    solver = {"brentq": optimize.brentq, "toms748": optimize.toms748}[method]

    def search(tuner: PassTuner):
        # The widening (and the end checks) of the in-house search, with a zero
        # iteration budget: its bracket is the scipy solver's.
        first = find_equivalence_factor(
            tuner,
            DEFAULT_BRACKET,
            tol=SOC_TOL,
            limits=S_LIMITS,
            max_iter=0,
            resolution=S_RESOLUTION,
            is_proxy=tuner.is_proxy,
        )
        if (
            first.converged
            or first.message == "infeasible"
            or first.message.startswith("no bracket")
        ):
            return first.s, first.converged
        below = max(s for s, e in tuner.history if e < 0)
        above = min(s for s, e in tuner.history if e > 0 and s > below)

        def f(s):
            e = tuner(s)
            if abs(e) <= SOC_TOL:
                raise _Landed(s)
            return e

        try:
            solver(f, below, above, xtol=1e-12, rtol=S_RESOLUTION, maxiter=60, disp=False)
        except _Landed as landed:
            return landed.s, True
        # Not landed: the smallest s whose SOC ended high, for the trim.
        return min(s for s, e in tuner.history if e > 0), False

    return search


def illinois_search(tuner: PassTuner):
    found = find_equivalence_factor(
        tuner,
        DEFAULT_BRACKET,
        tol=SOC_TOL,
        limits=S_LIMITS,
        max_iter=60,
        resolution=S_RESOLUTION,
        is_proxy=tuner.is_proxy,
    )
    return found.s, found.converged


def tuned_run(params, cycle, search) -> dict:
    start = time.perf_counter()
    grid = ecms.ratio_grid(params, ecms.DEFAULT_RATIO_POINTS)
    demand = pt.cycle_demand(params, cycle)
    cache = ecms.PassCache()
    tuner = PassTuner(
        lambda s: ecms.run_pass(params, demand, SOC_INITIAL, s, grid, cache=cache), SOC_INITIAL
    )
    s, converged = search(tuner)
    chosen = tuner.passes[s]
    row = {"passes": len(tuner.history), "s": s, "landed": converged, "trimmed": False}
    regen = trajectory = None
    if chosen.ok and not converged and 0.0 < chosen.soc_final - SOC_INITIAL <= TRIM_MAX_SOC:
        trim = trim_regen(params, demand, chosen, SOC_INITIAL, SOC_TOL)
        if trim is not None:
            regen, trajectory, converged = trim.regen, trim.soc, True
            row["trimmed"] = True
    if chosen.ok:
        result = ecms.pass_result(
            params,
            cycle,
            chosen,
            SOC_INITIAL,
            strategy="ecms",
            regen=regen,
            soc_trajectory=trajectory,
        )
        summary = result.summary
        row.update(
            status="ok" if converged and summary["status"] == "ok" else "failed",
            soc_error=summary["soc_final"] - SOC_INITIAL,
            fuel_g=summary["fuel_g"],
        )
    else:
        row.update(status="infeasible", soc_error=math.nan, fuel_g=math.nan)
    row["wall_s"] = time.perf_counter() - start
    return row


def designs(count: int):
    params = default_params()
    yield "paper", params
    if count <= 0 or not GAP_TABLE.is_file():
        return
    table = pd.read_csv(GAP_TABLE)
    table = table[table["status_dp"] == "ok"].drop_duplicates("design_id")
    table = table.sort_values("design_id").reset_index(drop=True)
    step = max(1, len(table) // count)
    for _, row in table.iloc[::step].head(count).iterrows():
        variant = params.with_design(
            **{k: float(row[k]) for k in ("k1", "k2", "k3", "k_fd", "k_fw")}
        )
        if design_feasibility(variant.design)[0]:
            yield row["design_id"], variant


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--designs", type=int, default=20, help="sweep designs besides the paper's (default 20)"
    )
    parser.add_argument("--cycles", nargs="+", default=["UDDS", "HWFET"])
    args = parser.parse_args(argv)
    finders = {
        "illinois": illinois_search,
        "brentq": scipy_search("brentq"),
        "toms748": scipy_search("toms748"),
    }
    rows = []
    for name, params in designs(args.designs):
        for cycle_name in args.cycles:
            cycle = load_cycle(cycle_name)
            for finder, search in finders.items():
                row = tuned_run(params, cycle, search)
                rows.append({"design": name, "cycle": cycle_name, "finder": finder, **row})
                print(
                    f"{name:>16} {cycle_name:<5} {finder:<8} passes {row['passes']:>2} "
                    f"{row['status']:<10} landed {row['landed']!s:<5} trimmed "
                    f"{row['trimmed']!s:<5} SOC error {row['soc_error']:+.2e} "
                    f"fuel {row['fuel_g']:8.2f} g  {row['wall_s']:.2f} s",
                    flush=True,
                )
    frame = pd.DataFrame(rows)
    print()
    for cycle_name, part in frame.groupby("cycle"):
        base = part[part["finder"] == "illinois"].set_index("design")
        for finder, sub in part.groupby("finder"):
            sub = sub.set_index("design")
            ok = sub["status"] == "ok"
            both = ok & (base["status"] == "ok")
            moved = (sub.loc[both, "fuel_g"] / base.loc[both, "fuel_g"] - 1.0) * 100.0
            print(
                f"{cycle_name:<5} {finder:<8} passes {sub['passes'].sum():>4} "
                f"(mean {sub['passes'].mean():.1f}), ok {int(ok.sum())}/{len(sub)}, landed "
                f"without trim {int(sub['landed'].sum())}, trimmed {int(sub['trimmed'].sum())}, "
                f"fuel vs illinois where both ok: mean {moved.mean():+.3f} %, "
                f"max |.| {moved.abs().max():.3f} %, wall {sub['wall_s'].sum():.1f} s"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
