"""The DP grid's bias: fuel on a grid against the 4801-node reference, per cycle.

    python studies/dp_grid_bias.py                       # UDDS, HWFET, WLTC; the grids below
    python studies/dp_grid_bias.py --cycles UDDS --grids speed:601,speed:1201
    python studies/dp_grid_bias.py --reference-nodes 4801 --out results/dp_grid_bias

The reference is the DP on 4801 nodes equally spaced in SOC (numpy, the boundary
cost-to-go, 101 ratios: the grid the issue measures against); it is computed once per
cycle and kept in ``reference.csv``. Every grid runs from SOC 0.6 back to it with the
default backend (the compiled scan where jax is installed). Rows are appended to
``bias.csv`` as they finish (an interrupted run keeps what it has), with the load average.
At the end the package's table ``psfhv_opt/data/dp_grid_bias.csv`` (what ``sweep-report``
prints beside every gap; :mod:`psfhv_opt.strategies.dp.grid_bias`) is rewritten from
``bias.csv``: the last row of each (cycle, spacing, nodes, ratio grid, backend).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import pandas as pd

import psfhv_opt
from psfhv_opt.strategies import dp

ROOT = Path(__file__).resolve().parents[1]
GRIDS = (
    "uniform:301",
    "uniform:2401",
    "speed:301",
    "speed:901",
    "speed:1001",
    "speed:1201",
    "speed:1401",
    "speed:1601",
    "speed:2001",
    "speed:2401",
)
TABLE = ROOT / "psfhv_opt" / "data" / "dp_grid_bias.csv"
TABLE_COLUMNS = [
    "cycle",
    "spacing",
    "nodes",
    "ratio_grid",
    "fuel_g",
    "reference_fuel_g",
    "reference_nodes",
    "bias_pct",
    "backend",
]
SOC_INITIAL = 0.6


def _append(path: Path, row: dict) -> None:
    frame = pd.DataFrame([row])
    if path.exists() and list(pd.read_csv(path, nrows=0).columns) != list(frame.columns):
        # a file of another version's columns: rewrite it with the union
        pd.concat([pd.read_csv(path), frame], ignore_index=True).to_csv(path, index=False)
        return
    frame.to_csv(path, mode="a", header=not path.exists(), index=False)


def reference(cycle_name: str, nodes: int, out: Path) -> float:
    """The reference fuel [g] of a cycle (computed once, kept in reference.csv)."""
    path = out / "reference.csv"
    if path.exists():
        known = pd.read_csv(path)
        hit = known[(known.cycle == cycle_name) & (known.nodes == nodes)]
        if len(hit):
            return float(hit.fuel_g.iloc[0])
    params = psfhv_opt.default_params()
    start = time.perf_counter()
    summary = dp.solve(
        params,
        psfhv_opt.load_cycle(cycle_name),
        SOC_INITIAL,
        soc_grid=nodes,
        soc_spacing="uniform",
        backend="numpy",
    ).summary
    _append(
        path,
        {
            "cycle": cycle_name,
            "nodes": nodes,
            "fuel_g": summary["fuel_g"],
            "soc_final": summary["soc_final"],
            "status": summary["status"],
            "wall_s": time.perf_counter() - start,
            "load_1min": os.getloadavg()[0],
        },
    )
    return float(summary["fuel_g"])


def write_table(bias_csv: Path, table: Path = TABLE) -> Path:
    """The package's bias table from ``bias_csv``: the last row of each (cycle, spacing,
    nodes, ratio grid, backend), sorted."""
    rows = pd.read_csv(bias_csv)
    rows["ratio_grid"] = rows.get("ratio_grid", dp.DEFAULT_RATIO_GRID)
    rows["ratio_grid"] = rows["ratio_grid"].fillna(dp.DEFAULT_RATIO_GRID).astype(int)
    rows["reference_nodes"] = rows.get("reference_nodes", 4801)
    rows["reference_nodes"] = rows["reference_nodes"].fillna(4801).astype(int)
    keys = ["cycle", "spacing", "nodes", "ratio_grid", "backend"]
    rows = rows[rows.status == "ok"].drop_duplicates(keys, keep="last").sort_values(keys)
    rows[TABLE_COLUMNS].to_csv(table, index=False, float_format="%.6g")
    return table


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", default="UDDS,HWFET,WLTC")
    parser.add_argument(
        "--grids",
        default=",".join(GRIDS),
        help="spacing:nodes, comma-separated (spacing: uniform or speed)",
    )
    parser.add_argument("--reference-nodes", type=int, default=4801)
    parser.add_argument("--backend", default="auto")
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "dp_grid_bias")
    parser.add_argument(
        "--no-table", action="store_true", help="leave psfhv_opt/data/dp_grid_bias.csv as it is"
    )
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    params = psfhv_opt.default_params()
    for name in args.cycles.split(","):
        ref = reference(name, args.reference_nodes, args.out)
        cycle = psfhv_opt.load_cycle(name)
        for grid in args.grids.split(","):
            spacing, nodes = grid.split(":")
            start = time.perf_counter()
            summary = dp.solve(
                params,
                cycle,
                SOC_INITIAL,
                soc_grid=int(nodes),
                soc_spacing=spacing,
                backend=args.backend,
            ).summary
            row = {
                "cycle": name,
                "spacing": spacing,
                "nodes": int(nodes),
                "ratio_grid": dp.DEFAULT_RATIO_GRID,
                "reference_nodes": args.reference_nodes,
                "fuel_g": summary["fuel_g"],
                "reference_fuel_g": ref,
                "bias_pct": 100.0 * (summary["fuel_g"] / ref - 1.0),
                "soc_final": summary["soc_final"],
                "status": summary["status"],
                "backend": summary["diagnostics"]["dp_backend"],
                "wall_s": time.perf_counter() - start,
                "load_1min": os.getloadavg()[0],
            }
            _append(args.out / "bias.csv", row)
            print(
                f"{name} {spacing:8s} {int(nodes):5d} {row['fuel_g']:9.3f} g "
                f"{row['bias_pct']:+.3f} % ({row['backend']}, {row['wall_s']:.1f} s)",
                flush=True,
            )
    if not args.no_table:
        print(f"wrote {write_table(args.out / 'bias.csv')}")


if __name__ == "__main__":
    main()
