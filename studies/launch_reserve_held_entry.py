"""Where launch-reserve ECMS loses against DP at equal final SOC: the held-mode entries.

For each design and cycle: the design law's run and DP's run to the law's own final SOC
(the ``dp-rerun`` correction's D(SOC_0 -> SOC_end), from the benchmark's DP cache, so a
cached run is not solved again), and per run the flywheel energy the brake dissipates to
enter the held mode (a launch that the flywheel cannot finish on its own leaves the rest
to the brake), the number of entries, and the fuel by mode.

    python studies/launch_reserve_held_entry.py [--designs sample] [--cycles UDDS HWFET] \\
        [--cache results/causal_benchmark/sample_dp2001speed/cache]

Writes ``OUT/held_entry.csv`` (one row per design, cycle and run: law, dp) and prints it.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))

from causal_benchmark import SOC_INITIAL, designs  # noqa: E402
from psfhv_opt.benchmark.reference import DPReference  # noqa: E402
from psfhv_opt.benchmark.suite import cycle_set  # noqa: E402
from psfhv_opt.strategies import launch_reserve_ecms as lr  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def entries(ts: pd.DataFrame) -> dict:
    """The held-mode entries of a run's time series: count, braked energy [kJ], fuel by
    mode [g]."""
    braking = ts.pwr_fw_brake_w > 0.0
    fuel = (ts.fuel_rate_g_s * ts.dt_s).groupby(ts.mode_name).sum()
    return {
        "held_entries": int(braking.sum()),
        "flywheel_braked_kj": float((ts.pwr_fw_brake_w * ts.dt_s).sum() / 1e3),
        "held_steps": int(ts.flywheel_held.sum()),
        "fuel_g": float((ts.fuel_rate_g_s * ts.dt_s).sum()),
        **{f"fuel_{mode}_g": float(g) for mode, g in fuel.items()},
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--designs", default="paper", choices=("paper", "optimum", "sample"))
    parser.add_argument("--cycles", nargs="+", default=["UDDS"])
    parser.add_argument("--cache", help="the benchmark's DP cache (default: none, DP runs)")
    parser.add_argument("--out", default=str(ROOT / "results" / "launch_reserve_held_entry"))
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for name, params in designs(args.designs):
        for _, cycle in cycle_set(args.cycles):
            law = lr.solve(params, cycle, SOC_INITIAL)
            soc_end = float(law.summary["soc_final"])
            reference = DPReference(params, cycle, SOC_INITIAL, cache_dir=args.cache)
            dp_run = reference.dp_run(soc_end)
            for run, result in (("law", law), ("dp", dp_run)):
                rows.append(
                    {
                        "design": name,
                        "cycle": cycle.name,
                        "run": run,
                        "soc_final": float(result.summary["soc_final"]),
                        **entries(result.timeseries),
                        "load_average_1min": os.getloadavg()[0],
                    }
                )
            print(pd.DataFrame(rows[-2:]).to_string(index=False), flush=True)
    table = pd.DataFrame(rows)
    table.to_csv(out / "held_entry.csv", index=False)
    print(table.to_string(index=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
