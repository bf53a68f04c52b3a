"""Grid convergence of the DP: fuel against the SOC-grid and the ratio-grid resolution, for
both cost-to-go representations, and where the coarse-grid bias of the linear one comes from.

Each sequence halves the spacing (SOC: 1 + 150 * 2^m points on [0, 1]; ratio: 1 + 25 * 2^m
points on [n_min, n_max]) with the other grid at its default, on UDDS and HWFET, and
reports the change in replayed fuel from one resolution to the next. A resolution counts
as converged when halving its spacing changes the fuel by less than 0.3 %. The SOC
sequence runs for the boundary cost-to-go (the default) and the linear one (the first
version's); the ratio sequence for the default.

The bias figure follows the lower edge of the feasible set (the least SOC from which the
rest of the cycle can be followed) over UDDS: the optimal path rides along it, and the
linear cost-to-go on a coarse grid puts it too high, by a rounding that accumulates
backwards over the steps.

Writes results/dp_grid_convergence/{soc_grid,ratio_grid,feasible_edge}.csv,
convergence.png and bias.png.

    python studies/dp_grid_convergence.py            # full study (about 30 min on 2 cores)
    python studies/dp_grid_convergence.py --quick    # UDDS first 300 s, coarse grids
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from psfhv_opt.cycles import load_cycle  # noqa: E402
from psfhv_opt.params import default_params  # noqa: E402
from psfhv_opt.strategies import dp  # noqa: E402

CONVERGED_PCT = 0.3
METHODS = ("boundary", "linear")


def run_sequence(
    params,
    cycles,
    axis: str,
    points: list[int],
    fixed: int,
    soc_initial: float,
    methods=METHODS,
    progress: bool = False,
) -> pd.DataFrame:
    """DP over ``points`` of one grid (``axis`` = 'soc_grid' or 'ratio_grid')."""
    other = "ratio_grid" if axis == "soc_grid" else "soc_grid"
    rows = []
    for method in methods:
        for cycle in cycles:
            previous = None
            for n in points:
                result = dp.solve(
                    params, cycle, soc_initial, cost_to_go=method, **{axis: n, other: fixed}
                )
                s = result.summary
                change = (100.0 * (s["fuel_g"] - previous) / previous) if previous else float("nan")
                rows.append(
                    {
                        "cost_to_go": method,
                        "cycle": cycle.name,
                        axis: n,
                        other: fixed,
                        "status": s["status"],
                        "fuel_g": s["fuel_g"],
                        "fuel_economy_km_per_l": s["fuel_economy_km_per_l"],
                        "value_function_fuel_g": s["diagnostics"]["dp_value_function_fuel_g"],
                        "soc_final": s["soc_final"],
                        "change_from_coarser_pct": change,
                        "wall_s": s["wall_s"],
                        "backward_s": s["diagnostics"]["dp_backward_s"],
                    }
                )
                previous = s["fuel_g"]
                if progress:
                    print(
                        f"  {method} {cycle.name} {axis}={n}: {s['fuel_g']:.2f} g "
                        f"({change:+.3f} %), {s['status']}, {s['wall_s']:.1f} s",
                        file=sys.stderr,
                    )
    frame = pd.DataFrame(rows)
    # converged: the step to the next finer grid changes fuel by < CONVERGED_PCT
    finer = frame.groupby(["cost_to_go", "cycle"])["change_from_coarser_pct"].shift(-1)
    frame["converged"] = finer.abs() < CONVERGED_PCT
    return frame


def feasible_edge(
    params, cycle, soc_initial: float, runs: list[tuple[str, int]], ratio_grid: int
) -> pd.DataFrame:
    """Per step: the lower edge of the feasible set [-] and the optimal SOC [-] of each
    (cost_to_go, soc_grid) run."""
    columns = {"time_s": cycle.time_s[:-1]}
    for method, soc_grid in runs:
        problem = dp.build_problem(
            params, cycle, soc_initial, soc_grid=soc_grid, ratio_grid=ratio_grid, cost_to_go=method
        )
        values = dp.backward(problem)
        *_, soc = dp.forward(problem, values, soc_initial)
        edge = [
            (parts[0][0] if parts else np.nan)
            for parts in (v.feasible_intervals() for v in values[:-1])
        ]
        columns[f"edge_{method}_{soc_grid}"] = edge
        columns[f"soc_{method}_{soc_grid}"] = soc[:-1]
    return pd.DataFrame(columns)


def plot(frames: dict[str, pd.DataFrame], path: Path) -> Path:
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    for ax, (axis, frame) in zip(axes, frames.items()):
        for (method, cycle), group in frame.groupby(["cost_to_go", "cycle"]):
            # relative to the finest grid of the default (boundary) method
            best = frame[(frame.cost_to_go == "boundary") & (frame.cycle == cycle)]
            ref = best["fuel_g"].iloc[-1]
            ax.plot(
                group[axis],
                100.0 * (group["fuel_g"] - ref) / ref,
                "o-" if method == "boundary" else "s--",
                label=f"{cycle}, {method}"
                + (f" (finest: {ref:.1f} g)" if method == "boundary" else ""),
            )
        ax.axhspan(-CONVERGED_PCT, CONVERGED_PCT, color="0.9", label=f"±{CONVERGED_PCT} %")
        ax.set_xscale("log", base=2)
        points = sorted(frame[axis].unique())
        ax.set_xticks(points, [str(v) for v in points])
        ax.minorticks_off()
        ax.set_xlabel(f"{'SOC' if axis == 'soc_grid' else 'CVT ratio'} grid points [-]")
        ax.set_ylabel("fuel relative to the finest boundary-method grid [%]")
        other = "ratio" if axis == "soc_grid" else "SOC"
        ax.set_title(f"{other} grid fixed at {int(frame.iloc[0][frame.columns[3]])} points")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("DP grid convergence (replayed fuel)")
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_bias(edges: pd.DataFrame, runs: list[tuple[str, int]], path: Path) -> Path:
    """The feasible set's lower edge and the optimal SOC over time, and the linear coarse
    grid's edge above the reference edge."""
    reference = f"edge_{runs[-1][0]}_{runs[-1][1]}"
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(11, 6.5), sharex=True, constrained_layout=True)
    t = edges["time_s"]
    for (method, soc_grid), color in zip(runs, ("C3", "C0", "k")):
        label = f"{method}, {soc_grid} nodes"
        top.plot(
            t,
            edges[f"edge_{method}_{soc_grid}"],
            "--",
            color=color,
            lw=1,
            label=f"edge of the feasible set: {label}",
        )
        top.plot(
            t,
            edges[f"soc_{method}_{soc_grid}"],
            "-",
            color=color,
            lw=1,
            label=f"optimal SOC: {label}",
        )
        if f"edge_{method}_{soc_grid}" != reference:
            bottom.plot(
                t,
                edges[f"edge_{method}_{soc_grid}"] - edges[reference],
                color=color,
                lw=1,
                label=label,
            )
    top.set_ylabel("flywheel SOC [-]")
    top.legend(fontsize=7, ncol=2)
    top.grid(True, alpha=0.3)
    bottom.axhline(0.0, color="0.5", lw=0.8)
    bottom.set_ylabel(f"edge above the {runs[-1][0]}, {runs[-1][1]}-node one [-]")
    bottom.set_xlabel("time [s]")
    bottom.legend(fontsize=8)
    bottom.grid(True, alpha=0.3)
    fig.suptitle(
        "Where the coarse-grid bias comes from: the optimal path rides the edge of the feasible set"
    )
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick", action="store_true", help="UDDS first 300 s with coarse grids (a few seconds)"
    )
    parser.add_argument("--out", default="results/dp_grid_convergence", help="output directory")
    parser.add_argument("--soc-init", type=float, default=0.6)
    args = parser.parse_args(argv)
    params = default_params()
    if args.quick:
        cycles = [load_cycle("UDDS").head(300)]
        soc_points, ratio_points, soc_fixed, ratio_fixed = [26, 51, 101], [6, 11, 21], 51, 11
        bias_runs = [("linear", 51), ("boundary", 51), ("boundary", 201)]
    else:
        cycles = [load_cycle("UDDS"), load_cycle("HWFET")]
        soc_points, ratio_points = [151, 301, 601, 1201, 2401, 4801], [26, 51, 101, 201]
        soc_fixed, ratio_fixed = dp.DEFAULT_SOC_GRID, dp.DEFAULT_RATIO_GRID
        bias_runs = [("linear", 301), ("boundary", 301), ("boundary", 2401)]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    frames = {
        "soc_grid": run_sequence(
            params, cycles, "soc_grid", soc_points, ratio_fixed, args.soc_init, progress=True
        ),
        "ratio_grid": run_sequence(
            params,
            cycles,
            "ratio_grid",
            ratio_points,
            soc_fixed,
            args.soc_init,
            methods=("boundary",),
            progress=True,
        ),
    }
    for axis, frame in frames.items():
        path = out / f"{axis}.csv"
        frame.to_csv(path, index=False)
        print(f"wrote {path}")
        print(
            frame.drop(columns=["value_function_fuel_g"]).to_string(
                index=False, float_format="%.4g"
            )
        )
    print(f"wrote {plot(frames, out / 'convergence.png')}")
    edges = feasible_edge(params, cycles[0], args.soc_init, bias_runs, ratio_fixed)
    edges.to_csv(out / "feasible_edge.csv", index=False)
    reference = f"edge_{bias_runs[-1][0]}_{bias_runs[-1][1]}"
    for method, soc_grid in bias_runs[:-1]:
        gap = edges[f"edge_{method}_{soc_grid}"] - edges[reference]
        print(
            f"{cycles[0].name} {method} {soc_grid} nodes: feasible edge above the "
            f"reference by {gap.mean():+.4f} on average, {gap.max():+.4f} at most"
        )
    print(f"wrote {plot_bias(edges, bias_runs, out / 'bias.png')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
