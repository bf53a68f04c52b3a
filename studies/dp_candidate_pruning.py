"""Fewer candidates, same answer (issue 22, item 5): the numpy DP with and without
``prune_candidates`` on UDDS, HWFET and WLTC at the default and the sweep grid.

    python studies/dp_candidate_pruning.py [--cycles UDDS,HWFET,WLTC] [--grids default,sweep]
        [--backend numpy|jax] [--out results/dp_candidate_pruning]

With pruning the recursion evaluates only the engine-on candidates whose fuel lower bound
(from the lever alone) plus cost-to-go may beat a total the node reaches already; the
others cannot be a node's best, so the values are the full set's. Each row: the fuel of
the replayed policy [g] and the value function at the start [g], the engine-on candidates
on the grids and those evaluated, the backward pass's wall and the solve's CPU time [s],
with the 1-minute load average (one worker, numpy). Rows are appended to ``pruning.csv``
as they finish (an interrupted run keeps what it has and skips them when rerun); at the
end the fuel of each pruned run is compared with its full run (acceptance: within 1e-6
relative). ``--backend jax``: the compiled scan, whose pruning tests chunks of ratio nodes
against a fixed budget per step (``pruning_jax.csv``; its first solve in each process
compiles or loads the program, and the row times the solve after it).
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
GRIDS = {"default": dp.DEFAULT_SOC_GRID, "sweep": dp.SWEEP_SOC_GRID}


def run(cycle_name: str, grid: str, prune: bool, backend: str = "numpy") -> dict:
    """One solve from SOC 0.6 (numpy: one worker) and its counts and times."""
    params, cycle = psfhv_opt.default_params(), psfhv_opt.load_cycle(cycle_name)
    options = dict(soc_grid=GRIDS[grid], backend=backend, prune_candidates=prune)
    if backend == "numpy":
        options["workers"] = 1
    else:  # the program compiled (or loaded) first: the row times the solve
        dp.solve(params, cycle, 0.6, **options)
    load = os.getloadavg()[0]
    wall, cpu = time.perf_counter(), time.process_time()
    result = dp.solve(params, cycle, 0.6, **options)
    cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    diag = result.summary["diagnostics"]
    return {
        "cycle": cycle_name,
        "grid": grid,
        "nodes": GRIDS[grid],
        "prune": prune,
        "fuel_g": result.summary["fuel_g"],
        "value_g": diag["dp_value_function_fuel_g"],
        "status": result.summary["status"],
        "engine_on_grid": diag["dp_engine_on_grid"],
        "engine_on_evaluated": diag["dp_engine_on_evaluated"],
        "backward_s": diag["dp_backward_s"],
        "wall_s": wall,
        "cpu_s": cpu,
        "backend": diag["dp_backend"],
        "pruned_steps": str(diag.get("dp_pruned_steps")),
        "load_start": load,
        "load_end": os.getloadavg()[0],
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", default="UDDS,HWFET,WLTC")
    parser.add_argument("--grids", default="sweep,default")
    parser.add_argument("--backend", choices=("numpy", "jax"), default="numpy")
    parser.add_argument("--out", default=str(ROOT / "results" / "dp_candidate_pruning"))
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / ("pruning.csv" if args.backend == "numpy" else f"pruning_{args.backend}.csv")
    done = pd.read_csv(path) if path.exists() else pd.DataFrame()
    for grid in args.grids.split(","):
        for cycle in args.cycles.split(","):
            for prune in (False, True):
                if (
                    len(done)
                    and ((done.cycle == cycle) & (done.grid == grid) & (done.prune == prune)).any()
                ):
                    continue
                row = run(cycle, grid, prune, args.backend)
                print(row, flush=True)
                pd.DataFrame([row]).to_csv(path, mode="a", header=not path.exists(), index=False)
                done = pd.read_csv(path)
    table = pd.read_csv(path).drop_duplicates(["cycle", "grid", "prune"], keep="last")
    print(
        f"\n{'cycle':6} {'grid':8} {'fuel full [g]':>14} {'pruned':>12} {'rel diff':>10} "
        f"{'evaluated':>10} {'CPU full':>9} {'pruned':>8}  load"
    )
    for (cycle, grid), rows in table.groupby(["cycle", "grid"], sort=False):
        full, pruned = (rows[rows.prune == flag] for flag in (False, True))
        if full.empty or pruned.empty:
            continue
        f, p = full.iloc[0], pruned.iloc[0]
        print(
            f"{cycle:6} {grid:8} {f.fuel_g:14.6f} {p.fuel_g:12.6f} "
            f"{abs(p.fuel_g / f.fuel_g - 1):10.1e} "
            f"{p.engine_on_evaluated / p.engine_on_grid:9.1%} {f.cpu_s:8.1f}s {p.cpu_s:7.1f}s"
            f"  {f.load_start:.1f}/{p.load_start:.1f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
