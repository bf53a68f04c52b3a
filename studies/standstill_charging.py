"""Study: what standstill charging (``vehicle.standstill_charging``, A16) changes (issue 17).

DP, tuned ECMS and launch-reserve ECMS on UDDS and HWFET from SOC 0.6 with the option off
(the default, as in the paper) and on, at the default grids; fuel at equal final SOC
(``compare.compare_rows``). Writes ``standstill_charging.csv`` into
``results/standstill_charging/`` (or ``--out``). ``--quick``: the first 200 s, coarse DP.

    python studies/standstill_charging.py [--quick] [--out DIR]
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import pandas as pd

from psfhv_opt.compare import compare_rows
from psfhv_opt.cycles import load_cycle
from psfhv_opt.params import default_params

STRATEGIES = ("dp", "ecms", "launch-reserve-ecms")


def run(quick: bool = False) -> pd.DataFrame:
    """One row per (cycle, strategy, option): fuel [g], fuel at equal final SOC [g], the
    change from the option off [%], status."""
    base = default_params()
    dp_options = {"soc_grid": 51, "ratio_grid": 11} if quick else {}
    rows = []
    for name in ("UDDS", "HWFET"):
        cycle = load_cycle(name)
        if quick:
            cycle = cycle.head(200.0)
        for charging in (False, True):
            params = dataclasses.replace(
                base, vehicle=dataclasses.replace(base.vehicle, standstill_charging=charging)
            )
            for row in compare_rows(
                params, cycle, 0.6, dp_options=dp_options, strategies=STRATEGIES
            ):
                rows.append(
                    {
                        "cycle": cycle.name,
                        "standstill_charging": charging,
                        "strategy": row["strategy"],
                        "status": row["status"],
                        "fuel_g": row["fuel_g"],
                        "soc_final": row["soc_final"],
                        "fuel_equal_soc_g": row["fuel_equal_soc_g"],
                    }
                )
    table = pd.DataFrame(rows)
    off = table[~table["standstill_charging"]].set_index(["cycle", "strategy"])
    table["change_pct"] = [
        100.0 * (r.fuel_equal_soc_g / off.loc[(r.cycle, r.strategy), "fuel_equal_soc_g"] - 1.0)
        if r.fuel_equal_soc_g and off.loc[(r.cycle, r.strategy), "fuel_equal_soc_g"]
        else float("nan")
        for r in table.itertuples()
    ]
    return table


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="200 s of each cycle, coarse DP")
    parser.add_argument("--out", type=Path, default=Path("results/standstill_charging"))
    args = parser.parse_args(argv)
    table = run(quick=args.quick)
    args.out.mkdir(parents=True, exist_ok=True)
    table.to_csv(args.out / "standstill_charging.csv", index=False)
    print(table.to_string(index=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
