"""The README's results table: every strategy on UDDS and HWFET for the paper's design.

    python studies/readme_results.py                  # full cycles -> results/readme_results/
    python studies/readme_results.py --update-readme  # ... and rewrite the README's table
    python studies/readme_results.py --quick          # 200 s of each cycle from 30 % SOC

The README block between ``<!-- results:start -->`` and ``<!-- results:end -->`` is this
study's ``table.md``, so the table is produced here, never typed by hand.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import pandas as pd

import psfhv_opt
from psfhv_opt.soc_correction import EqualSocCorrection
from psfhv_opt.strategies import STRATEGIES, run_strategy

ROOT = Path(__file__).resolve().parents[1]
START, END = "<!-- results:start -->", "<!-- results:end -->"
SOC_INITIAL = 0.6


def run(quick: bool) -> tuple[pd.DataFrame, dict]:
    """One row per (cycle, strategy), and the Results by (cycle, strategy)."""
    params = psfhv_opt.default_params()
    # 200 s heads can only be charge-sustained from a lower SOC (charging needs wheel torque)
    soc_initial = 0.3 if quick else SOC_INITIAL
    rows, results = [], {}
    for name in ("UDDS", "HWFET"):
        cycle = psfhv_opt.load_cycle(name)
        if quick:
            cycle = cycle.head(200)
        correction = EqualSocCorrection(
            params, cycle, soc_initial, dp_options={"soc_grid": 301} if quick else None
        )
        for strategy in STRATEGIES:
            results[name, strategy] = run_strategy(strategy, params, cycle, soc_initial)
        if not quick:  # DP's own run is the correction's D(SOC_0 -> SOC_0) (same grids)
            correction.reuse(results[name, "dp"])
        for strategy in STRATEGIES:
            s = results[name, strategy].summary
            fixed = (
                correction.correct(s["fuel_g"], s["soc_final"])
                if strategy != "dp"
                else {"fuel_equal_soc_g": s["fuel_g"], "soc_correction_method": "reference"}
            )
            rows.append(
                {
                    "cycle": name,
                    "strategy": strategy,
                    "fuel_g": s["fuel_g"],
                    "fuel_economy_km_per_l": s["fuel_economy_km_per_l"],
                    "fuel_l_per_100km": s["fuel_l_per_100km"],
                    "soc_initial": s["soc_initial"],
                    "soc_final": s["soc_final"],
                    "fuel_equal_soc_g": fixed["fuel_equal_soc_g"],
                    "soc_correction_method": fixed["soc_correction_method"],
                    "status": s["status"],
                    "wall_s": s["wall_s"],
                }
            )
    table = pd.DataFrame(rows)
    dp_fuel = table[table.strategy == "dp"].set_index("cycle")["fuel_g"]
    table["gap_to_dp_pct"] = [
        100.0 * (f / dp_fuel[c] - 1.0) for c, f in zip(table["cycle"], table["fuel_equal_soc_g"])
    ]
    return table, results


def markdown(table: pd.DataFrame, load: float | None = None) -> str:
    lines = [
        "| cycle | strategy | fuel [g] | km/L | L/100 km | SOC start → end "
        + "| fuel at equal SOC [g] | gap to DP (equal SOC) | status | wall [s] |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    marks = {"dp-rerun": " ¹", "dp-cost-to-go": " ²"}
    for r in table.itertuples():
        mark = marks.get(r.soc_correction_method, "")
        lines.append(
            f"| {r.cycle} | {r.strategy} | {r.fuel_g:.1f} | {r.fuel_economy_km_per_l:.2f} | "
            f"{r.fuel_l_per_100km:.2f} | {r.soc_initial:.3f} → {r.soc_final:.3f} | "
            f"{r.fuel_equal_soc_g:.1f}{mark} | {r.gap_to_dp_pct:+.1f} % | "
            f"{r.status} | {r.wall_s:.1f} |"
        )
    lines.append("")
    lines.append(
        f"Default design (Table 2 + docs/assumptions.md), initial SOC "
        f"{table['soc_initial'].iloc[0]:g}, "
        "default grids and tolerances; written by `studies/readme_results.py` with "
        f"psfhv-opt {psfhv_opt.__version__}. The paper's ECMS gives 15.1 km/L on UDDS and "
        "19.8 km/L on HWFET; docs/ecms.md explains the difference. The NLP's wall time "
        "includes the DP run that gives it its engine on/off schedule; the ECMS "
        "oracle's includes its DP backward pass. The gap is taken at equal final SOC: "
        "a run that ends more than 0.001 from its initial SOC is corrected by DP's "
        "value of the difference, ¹ fuel + D(SOC_start → SOC_start) − "
        "D(SOC_start → SOC_end) with D the fuel of a DP run to that final SOC "
        "(psfhv_opt/soc_correction.py). Adaptive and launch-reserve ECMS are causal "
        "and end away from their initial SOC; the ECMS oracle is a non-causal "
        "diagnostic (DP's policy on ECMS's candidates and DP's ratios, docs/ecms.md)."
        + (
            ""
            if load is None
            else f" Wall times at a load average of {load:.1f} on {os.cpu_count()} cores."
        )
    )
    return "\n".join(lines)


def update_readme(block: str, readme: Path = ROOT / "README.md") -> None:
    text = readme.read_text()
    if START not in text or END not in text:
        raise ValueError(f"{readme.name} has no {START} ... {END} block")
    head, rest = text.split(START, 1)
    _, tail = rest.split(END, 1)
    readme.write_text(f"{head}{START}\n{block}\n{END}{tail}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="first 200 s of each cycle")
    parser.add_argument("--out", default=str(ROOT / "results" / "readme_results"))
    parser.add_argument(
        "--update-readme",
        action="store_true",
        help="rewrite the README's results block and its figure",
    )
    args = parser.parse_args(argv)
    if args.quick and args.update_readme:
        parser.error("--update-readme needs the full cycles (drop --quick)")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    table, results = run(args.quick)
    table.to_csv(out / "table.csv", index=False)
    block = markdown(table, load=os.getloadavg()[0] if hasattr(os, "getloadavg") else None)
    (out / "table.md").write_text(block + "\n")
    print(block)
    if args.update_readme:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        from psfhv_opt.plotting import plot_timeseries

        axes = plot_timeseries(results["UDDS", "dp"], psfhv_opt.default_params())
        figure = ROOT / "docs" / "figures" / "quickstart_udds_dp.png"
        figure.parent.mkdir(parents=True, exist_ok=True)
        axes[0].figure.savefig(figure, dpi=110, bbox_inches="tight")
        plt.close(axes[0].figure)
        update_readme(block)
        print(f"updated README.md and {figure.relative_to(ROOT)}", file=sys.stderr)
    failed = table[table.status != "ok"]
    if len(failed):
        print(
            f"{len(failed)} run(s) not ok:\n{failed[['cycle', 'strategy', 'status']]}",
            file=sys.stderr,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
