"""How ECMS's fuel depends on its CVT-ratio grid (the engine-on candidates).

For each grid size (uniform points on [n_min, n_max], plus the 16 points near N_en that
every grid gets), on UDDS and HWFET from 60 % SOC:

* ECMS at a fixed equivalence factor s (the tuned value of the default grid), so that
  only the candidates change; its fuel is SOC-corrected with that same s,
  fuel + s (SOC_0 - SOC_end) E_max / LHV [g], since the final SOC differs by grid;
* tuned ECMS (charge-sustaining within 0.001), as a user would run it.

Writes results/ecms_ratio_grid/ratio_grid.csv, ratio_grid.md and ratio_grid.png.

    python studies/ecms_ratio_grid.py            # 21..161 points, both cycles (~1 min)
    python studies/ecms_ratio_grid.py --quick    # UDDS first 300 s, 21 and 41 points
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

from psfhv_opt.cycles import load_cycle  # noqa: E402
from psfhv_opt.params import default_params  # noqa: E402
from psfhv_opt.strategies import ecms  # noqa: E402


def soc_corrected_fuel_g(params, summary: dict, s: float) -> float:
    """Fuel [g] plus the fuel worth, at factor s, of the flywheel energy left unrestored."""
    missing_j = (summary["soc_initial"] - summary["soc_final"]) * params.flywheel.energy_max_j
    return summary["fuel_g"] + s * missing_j / params.fuel.lower_heating_value_j_per_kg * 1e3


def run(params, cycles, points: list[int], soc_initial: float) -> pd.DataFrame:
    rows = []
    for cycle in cycles:
        reference = ecms.solve(params, cycle, soc_initial)
        s_fixed = reference.diagnostics["equivalence_factor"]
        for n in points:
            fixed = ecms.solve(
                params, cycle, soc_initial, equivalence_factor=s_fixed, ratio_points=n
            ).summary
            tuned = ecms.solve(params, cycle, soc_initial, ratio_points=n).summary
            rows.append(
                {
                    "cycle": cycle.name,
                    "ratio_points": n,
                    "candidates_engine_on": ecms.ratio_grid(params, n).size,
                    "s_fixed": s_fixed,
                    "fixed_s_fuel_g": fixed["fuel_g"],
                    "fixed_s_soc_final": fixed["soc_final"],
                    "fixed_s_fuel_soc_corrected_g": soc_corrected_fuel_g(params, fixed, s_fixed),
                    "tuned_status": tuned["status"],
                    "tuned_fuel_g": tuned["fuel_g"],
                    "tuned_soc_final": tuned["soc_final"],
                    "tuned_s": tuned["diagnostics"]["equivalence_factor"],
                    "tuned_passes": tuned["diagnostics"]["tuning_iterations"],
                    "tuned_wall_s": tuned["wall_s"],
                }
            )
    frame = pd.DataFrame(rows)
    for column in ("fixed_s_fuel_soc_corrected_g", "tuned_fuel_g"):
        finest = frame.groupby("cycle")[column].transform("last")
        frame[column.replace("_g", "_vs_finest_pct")] = 100.0 * (frame[column] / finest - 1.0)
    return frame


def plot(frame: pd.DataFrame, path: Path) -> None:
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for cycle, part in frame.groupby("cycle"):
        ax.plot(
            part["ratio_points"],
            part["fixed_s_fuel_soc_corrected_vs_finest_pct"],
            "o-",
            label=f"{cycle}, fixed s, SOC-corrected",
        )
        ax.plot(
            part["ratio_points"], part["tuned_fuel_vs_finest_pct"], "s--", label=f"{cycle}, tuned s"
        )
    ax.axhline(0.0, color="0.6", lw=0.8)
    ax.set_xscale("log", base=2)
    ax.set_xlabel("uniform CVT-ratio grid points on [N_min, N_max] [-]")
    ax.set_ylabel("fuel against the finest grid [%]")
    ax.set_title("ECMS fuel against its ratio grid (default design, SOC 0.6)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="results/ecms_ratio_grid", help="output directory")
    parser.add_argument("--quick", action="store_true", help="UDDS first 300 s, 21 and 41 points")
    parser.add_argument("--soc-init", type=float, default=0.6, help="initial SOC [-]")
    args = parser.parse_args(argv)
    params = default_params()
    if args.quick:
        cycles, points = [load_cycle("UDDS").head(300)], [21, 41]
    else:
        cycles, points = [load_cycle("UDDS"), load_cycle("HWFET")], [21, 41, 81, 161]
    frame = run(params, cycles, points, args.soc_init)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    frame.to_csv(out / "ratio_grid.csv", index=False)
    shown = frame[
        [
            "cycle",
            "ratio_points",
            "candidates_engine_on",
            "fixed_s_fuel_soc_corrected_g",
            "fixed_s_fuel_soc_corrected_vs_finest_pct",
            "tuned_fuel_g",
            "tuned_soc_final",
            "tuned_fuel_vs_finest_pct",
            "tuned_passes",
        ]
    ]
    lines = ["| " + " | ".join(shown.columns) + " |", "|" + "---|" * len(shown.columns)]
    lines += [
        "| " + " | ".join(f"{v:.3f}" if isinstance(v, float) else str(v) for v in row) + " |"
        for row in shown.itertuples(index=False)
    ]
    (out / "ratio_grid.md").write_text(
        "# ECMS fuel against its CVT-ratio grid\n\n"
        + "\n".join(lines)
        + f"\n\nDefault design, initial SOC {args.soc_init}; fixed s = the tuned factor of the "
        + f"default grid ({ecms.DEFAULT_RATIO_POINTS} points). "
        + "Written by studies/ecms_ratio_grid.py.\n"
    )
    plot(frame, out / "ratio_grid.png")
    print(shown.to_string(index=False))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
