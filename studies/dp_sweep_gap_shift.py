"""How the ECMS-vs-DP gaps of the paper-neighbourhood study move with the boundary DP.

The committed report of ``studies/sweep_paper_neighbourhood.toml``
(``results/sweep_paper_neighbourhood/report/gap.csv``) was run with the DP's first, linear
cost-to-go at the sweep's 301 × 101 grid. This script re-runs DP alone, at the sweep
defaults (301 × 101, now with the boundary cost-to-go), on a subset of the designs where
both strategies were ``ok`` -- every one-at-a-time design and a seeded sample of the Latin
hypercube -- and sets the report's ECMS fuel (unchanged code) against both DPs. ECMS and
both DPs end within 0.001 of the initial SOC, so the gaps are at equal final SOC.

Writes ``results/dp_sweep_gap_shift/rows.csv`` row by row (an interrupted run resumes
where it stopped) and ``summary.csv``.

    python studies/dp_sweep_gap_shift.py --lhs 40 --jobs 2
"""

from __future__ import annotations

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np
import pandas as pd

from psfhv_opt.cycles import load_cycle
from psfhv_opt.params import default_params
from psfhv_opt.strategies import dp

DESIGN_KEYS = ("k1", "k2", "k3", "k_fd", "k_fw")
#: The sweep's DP options (studies/sweep_paper_neighbourhood.toml, [strategy.dp]).
SWEEP_DP = {"soc_grid": 301, "ratio_grid": 101, "workers": 1}


def select(gap: pd.DataFrame, n_lhs: int, seed: int) -> pd.DataFrame:
    """Rows (design, cycle) where ECMS and DP were ok: every non-LHS design and ``n_lhs``
    LHS designs drawn with ``seed``."""
    ok = gap[(gap.status_dp == "ok") & (gap.status_ecms == "ok")]
    lhs_ids = np.sort(ok.loc[ok.design_set == "lhs", "design_id"].unique())
    rng = np.random.default_rng(seed)
    chosen = set(rng.choice(lhs_ids, size=min(n_lhs, lhs_ids.size), replace=False))
    keep = (ok.design_set != "lhs") | ok.design_id.isin(chosen)
    return ok[keep].sort_values(["design_id", "cycle"]).reset_index(drop=True)


def run_one(row: dict) -> dict:
    """DP at the sweep defaults on one (design, cycle); the report's fields beside it."""
    params = default_params().with_design(**{key: float(row[key]) for key in DESIGN_KEYS})
    summary = dp.solve(params, load_cycle(row["cycle"]), 0.6, **SWEEP_DP).summary
    return {
        "design_id": row["design_id"],
        "cycle": row["cycle"],
        "design_set": row["design_set"],
        **{key: row[key] for key in DESIGN_KEYS},
        "fuel_g_ecms": row["fuel_g_ecms"],
        "fuel_g_dp_linear": row["fuel_g_dp"],
        "fuel_g_dp_boundary": summary["fuel_g"],
        "status_dp_boundary": summary["status"],
        "soc_final_dp_boundary": summary["soc_final"],
        "dp_cost_to_go": summary["diagnostics"]["dp_cost_to_go"],
        "wall_s": summary["wall_s"],
    }


def summarise(rows: pd.DataFrame) -> pd.DataFrame:
    """Per cycle: the mean, std, min and max gap [%] with either DP, and the DP change."""
    ok = rows[rows.status_dp_boundary == "ok"].copy()
    ok["gap_linear_pct"] = 100.0 * (ok.fuel_g_ecms / ok.fuel_g_dp_linear - 1.0)
    ok["gap_boundary_pct"] = 100.0 * (ok.fuel_g_ecms / ok.fuel_g_dp_boundary - 1.0)
    ok["dp_change_pct"] = 100.0 * (ok.fuel_g_dp_boundary / ok.fuel_g_dp_linear - 1.0)
    columns = ["gap_linear_pct", "gap_boundary_pct", "dp_change_pct"]
    out = ok.groupby("cycle")[columns].agg(["count", "mean", "std", "min", "max"])
    out.columns = [f"{a}_{b}" for a, b in out.columns]
    return out.reset_index()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--report", default="results/sweep_paper_neighbourhood/report/gap.csv")
    parser.add_argument("--out", default="results/dp_sweep_gap_shift")
    parser.add_argument("--lhs", type=int, default=40, help="LHS designs to re-run")
    parser.add_argument("--seed", type=int, default=15)
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args(argv)
    if args.lhs < 0 or args.jobs < 1:
        raise SystemExit(f"--lhs = {args.lhs} must be >= 0 and --jobs = {args.jobs} >= 1")
    from tqdm.auto import tqdm

    todo = select(pd.read_csv(args.report), args.lhs, args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows_path = out / "rows.csv"
    done = pd.read_csv(rows_path) if rows_path.exists() else pd.DataFrame()
    if len(done):
        seen = set(zip(done.design_id, done.cycle))
        todo = todo[[(d, c) not in seen for d, c in zip(todo.design_id, todo.cycle)]]
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        futures = [pool.submit(run_one, row) for row in todo.to_dict("records")]
        for future in tqdm(as_completed(futures), total=len(futures), desc="DP"):
            frame = pd.DataFrame([future.result()])
            frame.to_csv(rows_path, mode="a", header=not rows_path.exists(), index=False)
    summary = summarise(pd.read_csv(rows_path))
    summary.to_csv(out / "summary.csv", index=False)
    print(summary.to_string(index=False, float_format="%.2f"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
