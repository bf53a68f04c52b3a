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
from psfhv_opt.compare import compare_rows

ROOT = Path(__file__).resolve().parents[1]
START, END = "<!-- results:start -->", "<!-- results:end -->"
SOC_INITIAL = 0.6


def run(quick: bool) -> tuple[pd.DataFrame, dict]:
    """One row per (cycle, strategy), and the Results by (cycle, strategy): the rows of
    :func:`psfhv_opt.compare.compare_rows` (``psfhv-opt compare``), so that the README's
    table is what the main command prints."""
    params = psfhv_opt.default_params()
    # 200 s heads can only be charge-sustained from a lower SOC (charging needs wheel torque)
    soc_initial = 0.3 if quick else SOC_INITIAL
    rows, results = [], {}
    for name in ("UDDS", "HWFET"):
        cycle = psfhv_opt.load_cycle(name)
        if quick:
            cycle = cycle.head(200)
        runs: dict = {}
        for row in compare_rows(params, cycle, soc_initial, results=runs):
            result = runs.get(row["strategy"])
            if result is not None:
                results[name, row["strategy"]] = result
            rows.append(
                {
                    "cycle": name,
                    "strategy": row["strategy"],
                    "fuel_g": row["fuel_g"],
                    "fuel_economy_km_per_l": row["fuel_economy_km_per_l"],
                    "fuel_l_per_100km": (
                        None if result is None else result.summary["fuel_l_per_100km"]
                    ),
                    "soc_initial": soc_initial,
                    "soc_final": row["soc_final"],
                    "fuel_equal_soc_g": row["fuel_equal_soc_g"],
                    "soc_correction_method": row["soc_correction_method"],
                    "status": row["status"],
                    "wall_s": row["wall_s"],
                    "gap_to_dp_pct": row["gap_to_dp_pct"],
                }
            )
    return pd.DataFrame(rows), results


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
        "excludes the DP run above, whose engine on/off schedule it refines; the ECMS "
        "oracle's excludes DP's backward pass, whose cost-to-go it reads. The gap is "
        "taken at equal final SOC: "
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
