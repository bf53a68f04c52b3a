"""Full UDDS and HWFET: ECMS, DP and the NLP on DP's (and ECMS's) on/off schedule.

On DP's schedule the NLP runs warm-started (default), cold-started, and with the kinks
left exact (``fix_branches=False``, the formulation before sign fixing). Writes
results/nlp_full_cycles/summary.csv (one row per cycle and run, with the solver status and
Ipopt's message), one time-series CSV per run and a figure per cycle of DP against the
NLP on DP's schedule (speed, SOC, CVT ratio). ``--quick`` runs the first 60 s of each
cycle on coarse DP grids (the test suite runs it).

    python studies/nlp_full_cycles.py [--quick] [--soc-init 0.6] [--out DIR]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

from psfhv_opt.cycles import load_cycle
from psfhv_opt.params import default_params
from psfhv_opt.strategies import nlp, run_strategy

COLUMNS = [
    "cycle",
    "strategy",
    "schedule",
    "status",
    "ipopt_status",
    "iterations",
    "nlp_pass_iterations",
    "nlp_kinks_flipped",
    "nlp_kinks_unsettled",
    "fuel_g",
    "nlp_fuel_g",
    "fuel_economy_km_per_l",
    "soc_initial",
    "soc_final",
    "soc_mismatch_max",
    "engine_on_fraction",
    "nlp_solve_s",
    "wall_s",
    "message",
]

#: NLP variants on DP's schedule: label suffix -> solve options.
VARIANTS = {
    "": {},  # warm start, sign-fixed kinks (the default)
    " cold": {"warm_start": False},
    " exact-abs": {"fix_branches": False},  # kinks left to Ipopt, as before sign fixing
}


def plot_nlp_vs_dp(name: str, runs: dict, path: Path) -> Path:
    """Speed, SOC and CVT ratio over the cycle: DP against the NLP on DP's schedule."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    dp, opt = runs["dp"].timeseries, runs["nlp[dp]"].timeseries
    fig, axes = plt.subplots(3, 1, figsize=(10, 7.5), sharex=True)
    axes[0].plot(dp["time_s"], dp["speed_kmh"], color="0.3", lw=1.0, label=f"{name} speed")
    on = dp["engine_on"].to_numpy(bool)
    axes[0].fill_between(
        dp["time_s"],
        0,
        dp["speed_kmh"].max(),
        where=on,
        step="post",
        color="tab:orange",
        alpha=0.2,
        lw=0,
        label="engine on (DP schedule)",
    )
    axes[0].set_ylabel("speed [km/h]")
    for frame, label, style in (
        (dp, "DP", {"color": "tab:blue", "lw": 1.4}),
        (opt, "NLP on DP's schedule", {"color": "tab:red", "lw": 1.0}),
    ):
        axes[1].plot(frame["time_s"], frame["soc"], label=label, **style)
        ratio = frame["n_ratio"].where(frame["engine_on"].astype(bool))
        axes[2].plot(frame["time_s"], ratio, label=f"{label} (engine on)", **style)
    axes[1].set_ylabel("flywheel SOC [-]")
    axes[2].set_ylabel("CVT ratio N [-]")
    axes[2].set_xlabel("time [s]")
    fuel = (runs["dp"].summary["fuel_g"], runs["nlp[dp]"].summary["fuel_g"])
    axes[0].set_title(
        f"{name}: DP {fuel[0]:.1f} g, NLP {fuel[1]:.1f} g "
        f"({100.0 * (fuel[1] / fuel[0] - 1.0):+.2f} %)"
    )
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def run(quick: bool, soc_initial: float, out: Path, progress: bool = True) -> pd.DataFrame:
    params = default_params()
    dp_options = {"soc_grid": 101, "ratio_grid": 41} if quick else {}
    rows = []
    out.mkdir(parents=True, exist_ok=True)
    for name in ("UDDS", "HWFET"):
        cycle = load_cycle(name)
        cycle = cycle.head(60) if quick else cycle
        runs = {}
        runs["ecms"] = run_strategy("ecms", params, cycle, soc_initial, progress=progress)
        runs["dp"] = run_strategy("dp", params, cycle, soc_initial, progress=progress, **dp_options)
        # Charge sustaining exactly (SOC_final = SOC_initial), the schedule's SOC window aside.
        for suffix, options in VARIANTS.items():
            runs[f"nlp[dp]{suffix}"] = nlp.solve(
                params,
                cycle,
                soc_initial,
                schedule=runs["dp"],
                progress=progress,
                max_iter=60 if quick else 300,
                **options,
            )
        runs["nlp[ecms]"] = nlp.solve(
            params,
            cycle,
            soc_initial,
            schedule=runs["ecms"],
            progress=progress,
            max_iter=60 if quick else 300,
        )
        plot_nlp_vs_dp(name, runs, out / f"{name.lower()}_nlp_vs_dp.png")
        for label, result in runs.items():
            s = {**result.summary, **result.diagnostics}
            row = {key: s.get(key) for key in COLUMNS}
            row["cycle"] = name
            row["strategy"] = label
            row["schedule"] = s.get("nlp_schedule", "")
            rows.append(row)
            stem = label.replace("[", "_").replace("]", "").replace(" ", "_")
            result.timeseries.to_csv(out / f"{name.lower()}_{stem}.csv", index=False)
    table = pd.DataFrame(rows, columns=COLUMNS)
    table.to_csv(out / "summary.csv", index=False)
    return table


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="first 60 s, coarse DP grids")
    parser.add_argument("--soc-init", type=float, default=0.6, help="initial SOC (default 0.6)")
    parser.add_argument("--out", type=Path, default=Path("results/nlp_full_cycles"))
    args = parser.parse_args(argv)
    table = run(args.quick, args.soc_init, args.out)
    with pd.option_context("display.width", 200, "display.max_columns", 20):
        print(table.drop(columns=["message"]).to_string(index=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
