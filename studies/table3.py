"""Study: the paper's Table 3 (charge-sustaining ECMS on HWFET and UDDS) and Figs. 22-24.

Runs tuned ECMS on UDDS from 60.5 % SOC and HWFET from 63 %, with the default
"throughput" transmission loss model and with the paper's "lumped" one, and writes our
numbers beside the paper's to results/table3/table3.csv and table3.md (plus figures).

    python studies/table3.py            # full cycles
    python studies/table3.py --quick    # first 300 s of each cycle (for the tests)
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np
import pandas as pd

from psfhv_opt.cycles import load_cycle
from psfhv_opt.params import default_params
from psfhv_opt.strategies import ecms

#: Table 3 of the paper, and the shares it reports with Figs. 22-24.
PAPER = {
    "HWFET": {"soc_initial": 0.63, "soc_final": 0.631, "km_per_l": 19.8},
    "UDDS": {"soc_initial": 0.605, "soc_final": 0.605, "km_per_l": 15.1},
}
PAPER_SHARES = {
    "fuel_to_engine_work": "~0.30",
    "engine_work_to_vehicle": "0.60-0.70",
    "engine_work_to_flywheel": "0.10-0.15",
    "braking_to_flywheel": "~0.38",
}
LOSS_MODELS = ("throughput", "lumped")
QUICK_SECONDS = 300.0


def engine_work_to_vehicle(result) -> float:
    """Share of the engine's work that leaves the transmission output while it runs [-]."""
    frame = result.timeseries
    on = frame["engine_on"].to_numpy(bool)
    dt = frame["dt_s"].to_numpy()
    out_j = float(np.sum(frame["pwr_c3_w"].clip(lower=0.0).to_numpy() * dt * on))
    engine_j = float(np.sum(frame["pwr_engine_w"].clip(lower=0.0).to_numpy() * dt))
    return out_j / engine_j if engine_j > 0 else float("nan")


def run_case(cycle_name: str, loss_model: str, quick: bool) -> tuple[dict, object]:
    """One Table 3 row: tuned ECMS on one cycle with one loss model."""
    base = default_params()
    params = dataclasses.replace(
        base, transmission=dataclasses.replace(base.transmission, loss_model=loss_model)
    )
    cycle = load_cycle(cycle_name)
    if quick:
        cycle = cycle.head(QUICK_SECONDS)
    paper = PAPER[cycle_name]
    result = ecms.solve(params, cycle, paper["soc_initial"], progress=not quick)
    s = result.summary
    energy = s["energy_mj"]
    row = {
        "cycle": cycle.name,
        "loss_model": loss_model,
        "status": s["status"],
        "soc_initial_pct": 100 * s["soc_initial"],
        "soc_final_pct": 100 * s["soc_final"],
        "paper_soc_final_pct": 100 * paper["soc_final"],
        "fuel_g": s["fuel_g"],
        "fuel_economy_km_per_l": s["fuel_economy_km_per_l"],
        "paper_km_per_l": paper["km_per_l"],
        "deviation_pct": 100 * (s["fuel_economy_km_per_l"] / paper["km_per_l"] - 1.0),
        "fuel_l_per_100km": s["fuel_l_per_100km"],
        "equivalence_factor": s["diagnostics"]["equivalence_factor"],
        "tuning_iterations": s["diagnostics"]["tuning_iterations"],
        "regen_trim_depth_steps": s["diagnostics"].get("regen_trim_depth_steps", 0.0),
        "engine_on_fraction": s["engine_on_fraction"],
        "share_fuel_to_engine_work": s.get("share_fuel_to_engine_work", np.nan),
        "share_engine_work_to_vehicle": engine_work_to_vehicle(result),
        "share_engine_work_to_flywheel": s.get("share_engine_work_to_flywheel", np.nan),
        "share_braking_to_flywheel": s.get("share_braking_to_flywheel", np.nan),
        "transmission_loss_share_of_fuel": (
            energy["pgs_loss"] + energy["cvt_loss"] + energy["final_drive_loss"]
        )
        / energy["fuel"],
        "closure_residual_share": energy["closure_residual"] / energy["fuel"],
        "wall_s": s["wall_s"],
        "message": s["message"],
    }
    return row, result


def markdown(frame: pd.DataFrame) -> str:
    """The table as markdown, with the paper's shares for reference."""
    columns = [
        "cycle",
        "loss_model",
        "status",
        "soc_initial_pct",
        "soc_final_pct",
        "paper_soc_final_pct",
        "fuel_economy_km_per_l",
        "paper_km_per_l",
        "deviation_pct",
        "equivalence_factor",
        "share_fuel_to_engine_work",
        "share_engine_work_to_vehicle",
        "share_engine_work_to_flywheel",
        "share_braking_to_flywheel",
    ]
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for _, row in frame[columns].iterrows():
        cells = [f"{v:.3g}" if isinstance(v, float) else str(v) for v in row]
        lines.append("| " + " | ".join(cells) + " |")
    shares = ", ".join(f"{k} {v}" for k, v in PAPER_SHARES.items())
    return (
        "# Table 3: charge-sustaining ECMS (ours beside the paper)\n\n"
        + "\n".join(lines)
        + f"\n\nPaper (Figs. 22-24): {shares}.\n"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick", action="store_true", help=f"first {QUICK_SECONDS:g} s of each cycle"
    )
    parser.add_argument("--out", default="results/table3", help="output directory")
    parser.add_argument("--plots", action="store_true", help="also write the Figs. 18-24 PNGs")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    rows = []
    for loss_model in LOSS_MODELS:
        for cycle_name in ("HWFET", "UDDS"):
            row, result = run_case(cycle_name, loss_model, args.quick)
            rows.append(row)
            if args.plots:
                from psfhv_opt.plotting import plot_result

                params = default_params()
                params = dataclasses.replace(
                    params,
                    transmission=dataclasses.replace(params.transmission, loss_model=loss_model),
                )
                plot_result(result, params, out / f"figs_{loss_model}")
    frame = pd.DataFrame(rows)
    frame.to_csv(out / "table3.csv", index=False, float_format="%.5g")
    (out / "table3.md").write_text(markdown(frame))
    print(
        frame[
            [
                "cycle",
                "loss_model",
                "status",
                "soc_final_pct",
                "fuel_economy_km_per_l",
                "paper_km_per_l",
                "deviation_pct",
            ]
        ].to_string(index=False)
    )
    print(f"wrote {out} in {time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
