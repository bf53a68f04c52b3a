"""Grid convergence of the DP: fuel against the SOC-grid and the ratio-grid resolution.

Each sequence halves the spacing (SOC: 1 + 150 * 2^m points on [0, 1]; ratio: 1 + 25 * 2^m
points on [n_min, n_max]) with the other grid at its default, on UDDS and HWFET, and
reports the change in replayed fuel from one resolution to the next. A resolution counts
as converged when halving its spacing changes the fuel by less than 0.3 %.

Writes results/dp_grid_convergence/{soc_grid,ratio_grid}.csv and convergence.png.

    python studies/dp_grid_convergence.py            # full study (about 15 min on 2 cores)
    python studies/dp_grid_convergence.py --quick    # UDDS first 300 s, coarse grids
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

from psfhv_opt.cycles import load_cycle  # noqa: E402
from psfhv_opt.params import default_params  # noqa: E402
from psfhv_opt.strategies import dp  # noqa: E402
from psfhv_opt.strategies.dp import DEFAULT_RATIO_GRID, DEFAULT_SOC_GRID  # noqa: E402

CONVERGED_PCT = 0.3


def run_sequence(params, cycles, axis: str, points: list[int], fixed: int, soc_initial: float,
                 progress: bool = False) -> pd.DataFrame:
    """DP over ``points`` of one grid (``axis`` = 'soc_grid' or 'ratio_grid')."""
    other = "ratio_grid" if axis == "soc_grid" else "soc_grid"
    rows = []
    for cycle in cycles:
        previous = None
        for n in points:
            result = dp.solve(params, cycle, soc_initial, **{axis: n, other: fixed})
            s = result.summary
            change = (100.0 * (s["fuel_g"] - previous) / previous) if previous else float("nan")
            rows.append({"cycle": cycle.name, axis: n, other: fixed, "status": s["status"],
                         "fuel_g": s["fuel_g"], "fuel_economy_km_per_l": s["fuel_economy_km_per_l"],
                         "value_function_fuel_g": s["dp_value_function_fuel_g"],
                         "soc_final": s["soc_final"], "change_from_coarser_pct": change,
                         "wall_s": s["wall_s"]})
            previous = s["fuel_g"]
            if progress:
                print(f"  {cycle.name} {axis}={n}: {s['fuel_g']:.2f} g ({change:+.3f} %), "
                      f"{s['status']}, {s['wall_s']:.1f} s", file=sys.stderr)
    frame = pd.DataFrame(rows)
    # converged: the step to the next finer grid changes fuel by < CONVERGED_PCT
    finer = frame.groupby("cycle")["change_from_coarser_pct"].shift(-1)
    frame["converged"] = finer.abs() < CONVERGED_PCT
    return frame


def plot(frames: dict[str, pd.DataFrame], path: Path) -> Path:
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    for ax, (axis, frame) in zip(axes, frames.items()):
        for cycle, group in frame.groupby("cycle"):
            ref = group["fuel_g"].iloc[-1]
            ax.plot(group[axis], 100.0 * (group["fuel_g"] - ref) / ref, "o-",
                    label=f"{cycle} (finest: {ref:.1f} g)")
        ax.axhspan(-CONVERGED_PCT, CONVERGED_PCT, color="0.9", label=f"±{CONVERGED_PCT} %")
        ax.set_xscale("log", base=2)
        points = sorted(frame[axis].unique())
        ax.set_xticks(points, [str(v) for v in points])
        ax.minorticks_off()
        ax.set_xlabel(f"{'SOC' if axis == 'soc_grid' else 'CVT ratio'} grid points [-]")
        ax.set_ylabel("fuel relative to the finest grid [%]")
        other = "ratio" if axis == "soc_grid" else "SOC"
        ax.set_title(f"{other} grid fixed at {int(frame.iloc[0, 2])} points")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.suptitle("DP grid convergence (replayed fuel)")
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        help="UDDS first 300 s with coarse grids (a few seconds)")
    parser.add_argument("--out", default="results/dp_grid_convergence", help="output directory")
    parser.add_argument("--soc-init", type=float, default=0.6)
    args = parser.parse_args(argv)
    params = default_params()
    if args.quick:
        cycles = [load_cycle("UDDS").head(300)]
        soc_points, ratio_points, soc_fixed, ratio_fixed = [26, 51, 101], [6, 11, 21], 51, 11
    else:
        cycles = [load_cycle("UDDS"), load_cycle("HWFET")]
        soc_points, ratio_points = [151, 301, 601, 1201, 2401, 4801], [26, 51, 101, 201]
        soc_fixed, ratio_fixed = DEFAULT_SOC_GRID, DEFAULT_RATIO_GRID
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    frames = {
        "soc_grid": run_sequence(params, cycles, "soc_grid", soc_points, ratio_fixed,
                                 args.soc_init, progress=True),
        "ratio_grid": run_sequence(params, cycles, "ratio_grid", ratio_points, soc_fixed,
                                   args.soc_init, progress=True),
    }
    for axis, frame in frames.items():
        path = out / f"{axis}.csv"
        frame.to_csv(path, index=False)
        print(f"wrote {path}")
        print(frame.drop(columns=["value_function_fuel_g"]).to_string(index=False,
                                                                      float_format="%.4g"))
    print(f"wrote {plot(frames, out / 'convergence.png')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
