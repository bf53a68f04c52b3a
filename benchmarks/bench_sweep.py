"""Sweep throughput: designs per minute for ECMS (tuned) + DP on UDDS + HWFET.

Runs the same small Latin-hypercube set of feasible designs around the paper's at the
sweep's default resolutions (tuned ECMS with its defaults; DP at 301 x 101,
``sweep.config.SWEEP_DEFAULTS``), once with 1 job and once with 2 (loky), each into a fresh
store, and prints the designs per minute, the speed-up and the time a 1000-design sweep
would take. ``--compiled`` runs DP with ``backend = "jax"`` and ECMS with ``tuning =
"batched"`` (the extra ``fast``; issue 15's target is 15 min for 1000 designs), and prints
the median unit time beside the mean (the first units of each worker pay the XLA
compilation). Usage::

    python benchmarks/bench_sweep.py [--designs N] [--jobs-max J] [--compiled] [--dp-soc-grid N]
"""

from __future__ import annotations

import argparse
import tempfile
import time

from psfhv_opt.sweep import build_units, read_results, run_sweep, study_from_dict

TARGET_DESIGNS = 1000
TARGET_HOURS = 1.0


def study(n_designs: int, compiled: bool = False, dp_soc_grid: int | None = None):
    settings = {"dp": {}, "ecms": {}}
    if compiled:
        # the compiled DP implements the linear cost-to-go only (docs/dp.md, "Backend")
        settings = {"dp": {"backend": "jax", "cost_to_go": "linear"}, "ecms": {"tuning": "batched"}}
    if dp_soc_grid:
        settings["dp"]["soc_grid"] = dp_soc_grid
    return study_from_dict(
        {
            "study": {
                "name": "bench",
                "cycles": ["UDDS", "HWFET"],
                "strategies": ["ecms", "dp"],
                "include_base": False,
            },
            "strategy": {name: options for name, options in settings.items() if options},
            "designs": [
                {
                    "name": "lhs",
                    "kind": "lhs",
                    "n": n_designs,
                    "seed": 11,
                    "bounds": {"k1": [0.34, 0.40], "k3": [0.33, 0.36], "k_fd": [2.0, 2.45]},
                }
            ],
        }
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--designs", type=int, default=4, help="designs per run (default 4)")
    parser.add_argument("--jobs-max", type=int, default=2, help="largest job count (default 2)")
    parser.add_argument(
        "--compiled",
        action="store_true",
        help="DP backend jax, ECMS batched tuning (the extra fast)",
    )
    parser.add_argument(
        "--dp-soc-grid", type=int, default=None, help="DP SOC nodes (default: the sweep default)"
    )
    args = parser.parse_args()
    target_hours = 0.25 if args.compiled else TARGET_HOURS
    bench = study(args.designs, args.compiled, args.dp_soc_grid)
    units = build_units(bench)
    feasible = len({u.design_id for u in units if u.screen_status == "ok"})
    print(
        f"{feasible} feasible designs x 2 cycles x (ECMS + DP) = "
        f"{sum(u.screen_status == 'ok' for u in units)} units"
    )
    rates = {}
    for jobs in sorted({1, args.jobs_max}):
        with tempfile.TemporaryDirectory() as out:
            start = time.perf_counter()
            summary = run_sweep(bench, out, jobs=jobs, progress=False)
            wall = time.perf_counter() - start
            table = read_results(out)
        rates[jobs] = feasible / (wall / 60.0)
        per_strategy = table.groupby(["strategy", "cycle"])["wall_s"].agg(["mean", "median"])
        print(
            f"jobs={jobs}: {wall:7.1f} s wall, {rates[jobs]:6.2f} designs/min  ({summary.line()})"
        )
        for (strategy, cycle), row in per_strategy.iterrows():
            print(
                f"    {strategy:>5} on {cycle:<6}: mean {row['mean']:6.2f} s, median "
                f"{row['median']:6.2f} s per unit"
            )
    best = max(rates)
    if len(rates) > 1:
        print(f"speed-up {best} jobs vs 1: {rates[best] / rates[1]:.2f}x")
    hours = TARGET_DESIGNS / rates[best] / 60.0
    print(
        f"{TARGET_DESIGNS} designs at {best} jobs: {hours:.2f} h "
        f"(target {target_hours:g} h: {'met' if hours <= target_hours else 'not met'}; "
        f"needs {TARGET_DESIGNS / (target_hours * 60):.1f} designs/min)"
    )


if __name__ == "__main__":
    main()
