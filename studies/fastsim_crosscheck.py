"""Cross-check: FASTSim 3 (NREL) on UDDS and HWFET with three of its packaged vehicles.

Needs the optional extra ``pip install "psfhv-opt[fastsim]"``; without it the script
prints a message and exits with 0 (nothing to check). Writes
results/fastsim_crosscheck/fastsim_crosscheck.csv beside our own numbers for the
comparison vehicles of the same class (conventional, power-split, parallel).

Fuel energy is turned into litres with our gasoline (42.6 MJ/kg, 0.745 kg/L), so the
two columns differ only by the vehicles and the models. FASTSim does not end its HEV
runs charge-sustaining exactly; its battery energy change is converted into fuel with
the same equivalence factor as our DP runs (s = 3) and reported separately.

    python studies/fastsim_crosscheck.py [--quick]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import pandas as pd

from psfhv_opt.params import default_params
from psfhv_opt.vehicles.control import DEFAULT_SOC_CORRECTION

#: FASTSim vehicle file -> the comparison vehicle of the same class.
FASTSIM_VEHICLES = {
    "2012_Ford_Fusion.yaml": "conventional",
    "2016_TOYOTA_Prius_Two.yaml": "power_split_hev",
    "2021_Hyundai_Sonata_Hybrid_Blue_thrml.yaml": "parallel_hev",
}
CYCLES = {"udds.csv": "UDDS", "hwfet.csv": "HWFET"}


def run_fastsim(vehicle_file: str, cycle_file: str, fsim) -> dict:
    """One FASTSim run: fuel energy [J], distance [m], mass [kg], battery SOC change [-]."""
    veh = fsim.Vehicle.from_resource(vehicle_file)
    cyc = fsim.Cycle.from_resource(cycle_file)
    start = time.perf_counter()
    sd = fsim.SimDrive(veh, cyc)
    (sd.run if hasattr(sd, "run") else sd.walk)()
    wall_s = time.perf_counter() - start
    d = sd.to_dict()
    pt_type = d["veh"]["pt_type"]
    kind = "HEV" if "HEV" in pt_type else "Conv"
    part = pt_type[kind]
    row = {
        "fastsim_vehicle": vehicle_file.removesuffix(".yaml"),
        "powertrain": kind,
        "cycle": CYCLES[cycle_file],
        "fuel_energy_j": float(part["fc"]["state"]["energy_fuel_joules"]),
        "distance_m": float(d["veh"]["state"]["dist_meters"]),
        "mass_kg": float(d["veh"]["mass_kilograms"]),
        "engine_power_max_kw": float(part["fc"]["pwr_out_max_watts"]) / 1e3,
        "battery_delta_j": 0.0,
        "wall_s": wall_s,
    }
    if kind == "HEV":
        res = part["res"]
        soc_history = res.get("history", {}).get("soc") or [res["state"]["soc"]]
        row["soc_initial"] = float(soc_history[0])
        row["soc_final"] = float(res["state"]["soc"])
        row["battery_delta_j"] = (row["soc_final"] - row["soc_initial"]) * float(
            res["energy_capacity_joules"]
        )
    return row


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="results/fastsim_crosscheck", help="output directory")
    parser.add_argument("--quick", action="store_true", help="FASTSim only, no own runs")
    args = parser.parse_args(argv)
    try:
        import fastsim as fsim
    except ImportError:
        print(
            "fastsim is not installed: pip install 'psfhv-opt[fastsim]' to run this "
            "cross-check; skipped."
        )
        return 0
    fuel = default_params().fuel
    mj_per_l = fuel.lower_heating_value_j_per_kg * fuel.density_kg_per_l / 1e6
    rows = []
    for vehicle_file, ours in FASTSIM_VEHICLES.items():
        for cycle_file, cycle_name in CYCLES.items():
            row = run_fastsim(vehicle_file, cycle_file, fsim)
            litres = row["fuel_energy_j"] / 1e6 / mj_per_l
            corrected = (
                (row["fuel_energy_j"] + DEFAULT_SOC_CORRECTION * row["battery_delta_j"])
                / 1e6
                / mj_per_l
            )
            row["fastsim_km_per_l"] = row["distance_m"] / 1e3 / litres
            row["fastsim_km_per_l_soc_corrected"] = row["distance_m"] / 1e3 / corrected
            row["ours"] = ours
            rows.append(row)
    frame = pd.DataFrame(rows)
    if not args.quick:
        from psfhv_opt.cycles import load_cycle
        from psfhv_opt.vehicles import make_vehicle
        from psfhv_opt.vehicles.control import run

        ours_km_per_l = {}
        for ours in FASTSIM_VEHICLES.values():
            car = make_vehicle(ours)
            for cycle_name in CYCLES.values():
                strategy = "optimal-gear" if car.battery is None else "dp"
                summary = run(car, load_cycle(cycle_name), strategy).summary
                ours_km_per_l[(ours, cycle_name)] = summary.get(
                    "fuel_economy_soc_corrected_km_per_l", summary["fuel_economy_km_per_l"]
                )
        frame["ours_km_per_l"] = [
            ours_km_per_l[(o, c)] for o, c in zip(frame["ours"], frame["cycle"])
        ]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    frame.to_csv(out / "fastsim_crosscheck.csv", index=False, float_format="%.5g")
    print(frame.drop(columns=["wall_s"]).to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    print(
        f"FASTSim wall time per run: {frame['wall_s'].mean() * 1e3:.0f} ms; wrote {out}",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
