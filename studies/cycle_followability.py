"""Study: which built-in cycles the paper's design can follow, and at what fuel (issue 16).

For every built-in cycle, from SOC 0.6: DP's followable initial-SOC range (the step-0
cost-to-go, ``soc_initial_feasible_range``), DP's km/L, and tuned and launch-reserve
ECMS's km/L at equal final SOC (``compare.compare_rows``: the fuel corrected by a DP rerun
to the strategy's final SOC) with the gap to DP. Writes ``followability.csv`` and
``followability.md`` into ``results/cycle_followability/`` (or ``--out``).

``--quick`` runs the first 200 s of UDDS and HWFET on a coarse DP grid (the tests use it).

    python studies/cycle_followability.py [--quick] [--out DIR]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

from psfhv_opt.compare import compare_rows
from psfhv_opt.cycles import builtin_cycles, load_cycle
from psfhv_opt.params import default_params

SOC_INITIAL = 0.6
ECMS_STRATEGIES = ("ecms", "launch-reserve-ecms")


def _ranges(summary) -> str:
    spans = summary["diagnostics"].get("soc_initial_feasible_range") or []
    return "none" if not spans else ", ".join(f"{lo:.3f}–{hi:.3f}" for lo, hi in spans)


def _equal_soc_km_per_l(row: dict) -> float:
    """km/L at equal final SOC: the km/L scaled by fuel / fuel at equal final SOC."""
    if row["status"] != "ok" or not row.get("fuel_equal_soc_g"):
        return float("nan")
    return float(row["fuel_economy_km_per_l"]) * row["fuel_g"] / row["fuel_equal_soc_g"]


def run(quick: bool = False) -> pd.DataFrame:
    """One row per cycle: DP's followable initial-SOC range [-], DP's km/L, and each ECMS's
    km/L at equal final SOC with its gap to DP [%] and status."""
    params = default_params()
    names = ("UDDS", "HWFET") if quick else tuple(builtin_cycles())
    dp_options = {"soc_grid": 51, "ratio_grid": 11} if quick else {"soc_grid": 301}
    rows = []
    for name in names:
        cycle = load_cycle(name)
        if quick:
            cycle = cycle.head(200.0)
        results: dict = {}
        table = {
            r["strategy"]: r
            for r in compare_rows(
                params,
                cycle,
                SOC_INITIAL,
                dp_options=dp_options,
                strategies=("dp",) + ECMS_STRATEGIES,
                results=results,
            )
        }
        dp = table["dp"]
        row = {
            "cycle": cycle.name,
            "distance_km": cycle.distance_km,
            "followable_soc_initial": _ranges(results["dp"].summary) if "dp" in results else "none",
            "dp_status": dp["status"],
            "dp_km_per_l": _equal_soc_km_per_l(dp),
        }
        for strategy in ECMS_STRATEGIES:
            r = table[strategy]
            row[f"{strategy}_status"] = r["status"]
            row[f"{strategy}_km_per_l_equal_soc"] = _equal_soc_km_per_l(r)
            row[f"{strategy}_gap_to_dp_pct"] = (
                float("nan") if r["gap_to_dp_pct"] is None else float(r["gap_to_dp_pct"])
            )
        rows.append(row)
    return pd.DataFrame(rows)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="200 s of UDDS and HWFET, coarse DP")
    parser.add_argument("--out", type=Path, default=Path("results/cycle_followability"))
    args = parser.parse_args(argv)
    table = run(quick=args.quick)
    args.out.mkdir(parents=True, exist_ok=True)
    table.to_csv(args.out / "followability.csv", index=False)
    header = "| " + " | ".join(table.columns) + " |\n" + "|---" * len(table.columns) + "|\n"
    lines = [
        "| " + " | ".join(f"{v:.2f}" if isinstance(v, float) else str(v) for v in row) + " |"
        for row in table.itertuples(index=False)
    ]
    (args.out / "followability.md").write_text(header + "\n".join(lines) + "\n", encoding="utf-8")
    print(table.to_string(index=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
