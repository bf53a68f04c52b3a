"""A documented quick subset of the paper-neighbourhood sweep for the ECMS strategies.

Every ``--every``-th design (default 12) of `studies/sweep_paper_neighbourhood.toml` that
passes the lever screen, on UDDS and HWFET from SOC 0.6: tuned ECMS, launch-reserve ECMS
and DP on the sweep's grids (301 SOC x 101 ratio nodes, so every DP fuel carries the
sweep's grid bias, docs/dp.md). Launch-reserve ECMS ends away from 0.6; its gap is at
equal final SOC (``dp-rerun`` on the same grids, :mod:`psfhv_opt.soc_correction`).

    python studies/ecms_neighbourhood_subset.py [--every 12] [--out DIR]
    python studies/ecms_neighbourhood_subset.py --list [--every 12]   # the chosen designs
    python studies/ecms_neighbourhood_subset.py --summarise ROWS.csv  # a rows file's summary

Writes ``rows.csv`` (one row per design, cycle and strategy; appended as each design
finishes, so an interrupted run keeps what it did) and prints the fail fractions and the
gap per strategy. ``--summarise`` prints that summary for a rows file (an interrupted run's
too); ``--list`` prints the chosen designs as CSV (their index among the screened designs
and their overrides) without running them.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import pandas as pd
from tqdm import tqdm

import psfhv_opt
from psfhv_opt.soc_correction import EqualSocCorrection
from psfhv_opt.strategies import run_strategy
from psfhv_opt.sweep import load_study
from psfhv_opt.sweep.runner import screen

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "studies" / "sweep_paper_neighbourhood.toml"
CYCLES = ("UDDS", "HWFET")
DP_GRID = {"soc_grid": 301, "ratio_grid": 101, "workers": 1}
SOC_INITIAL = 0.6


def designs(every: int) -> list[tuple[int, dict, object]]:
    """(index among the screened designs, overrides, params) of every ``every``-th one."""
    study = load_study(CONFIG)
    passed = []
    for _, overrides in study.designs():
        params, status, _ = screen(study.base, overrides)
        if status == "ok":
            passed.append((overrides, params))
    return [(i, o, p) for i, (o, p) in enumerate(passed) if i % every == 0]


FIELDS = ("k1", "k2", "k3", "k_fd", "k_fw")


def run_design(index: int, params) -> list[dict]:
    """The rows of one design: DP, tuned and launch-reserve ECMS on each cycle."""
    design = {f: getattr(params.design, f) for f in FIELDS}
    rows = []
    for name in CYCLES:
        cycle = psfhv_opt.load_cycle(name)
        correction = EqualSocCorrection(params, cycle, SOC_INITIAL, dp_options=DP_GRID)
        for strategy in ("dp", "ecms", "launch-reserve-ecms"):
            options = DP_GRID if strategy == "dp" else {}
            s = run_strategy(strategy, params, cycle, SOC_INITIAL, **options).summary
            row = {
                "design": index,
                **design,
                "cycle": name,
                "strategy": strategy,
                "status": s["status"],
                "fuel_g": s["fuel_g"],
                "soc_final": s["soc_final"],
                "held_steps": s["diagnostics"].get("held_steps", 0),
            }
            if strategy == "launch-reserve-ecms" and s["status"] == "ok":
                row.update(correction.correct(s["fuel_g"], s["soc_final"]))
            else:
                row.update(
                    fuel_equal_soc_g=s["fuel_g"] if s["status"] == "ok" else float("nan"),
                    soc_correction_method="reference"
                    if strategy == "dp"
                    else "tuned to its initial SOC",
                )
            rows.append(row)
    return rows


def summarise(table: pd.DataFrame) -> str:
    """Fail fractions where DP is ok, and the gap [%] at equal final SOC per strategy."""
    ref = table[table.strategy == "dp"].set_index(["design", "cycle"])
    lines = []
    for cycle in CYCLES:
        dp_ok = ref.xs(cycle, level="cycle")
        dp_ok = dp_ok[dp_ok.status == "ok"]
        for strategy in ("ecms", "launch-reserve-ecms"):
            rows = table[
                (table.cycle == cycle)
                & (table.strategy == strategy)
                & table.design.isin(dp_ok.index)
            ].set_index("design")
            failed = int((rows.status != "ok").sum())
            ok = rows[rows.status == "ok"]
            gap = 100.0 * (ok.fuel_equal_soc_g / dp_ok.loc[ok.index, "fuel_g"] - 1.0)
            lines.append(
                f"{cycle} {strategy}: not ok on {failed}/{len(rows)} DP-feasible designs;"
                f" gap at equal final SOC median {gap.median():+.1f} %, "
                f"range {gap.min():+.1f} … {gap.max():+.1f} %"
            )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--every", type=int, default=12)
    parser.add_argument("--out", default=str(ROOT / "results" / "ecms_neighbourhood_subset"))
    parser.add_argument("--progress", action=argparse.BooleanOptionalAction, default=True)
    parser.add_argument("--list", action="store_true", help="print the chosen designs and stop")
    parser.add_argument("--summarise", metavar="ROWS_CSV", help="print a rows file's summary")
    args = parser.parse_args(argv)
    if args.every < 1:
        raise SystemExit(f"--every = {args.every}: allowed range is >= 1")
    if args.summarise:
        print(summarise(pd.read_csv(args.summarise)))
        return 0
    if args.list:
        listed = pd.DataFrame(
            [{"index": i, **overrides} for i, overrides, _ in designs(args.every)]
        )
        print(listed.to_csv(index=False), end="")
        return 0
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "rows.csv"
    path.unlink(missing_ok=True)
    chosen = designs(args.every)
    for index, _, params in tqdm(chosen, disable=not args.progress, desc="designs"):
        pd.DataFrame(run_design(index, params)).to_csv(
            path, mode="a", header=not path.exists(), index=False
        )
    print(summarise(pd.read_csv(path)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
