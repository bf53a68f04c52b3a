"""Study: engine drive with the flywheel held (issue 17), measured.

Writes into ``results/held_mode/`` (or ``--out``):

* ``candidates.csv``: feasible engine-on candidates at 2 m/s^2 and 5-50 km/h from SOC 0,
  0.01 and 0.05: a free flywheel on 401 uniform ratios, and held at the 23 engine speeds
  of ECMS (and on the 401 ratios);
* ``acceleration.csv``: the acceleration run's own 0-100 km/h traces from SOC 0 and 0.5,
  slowed by 10 % and sampled at 1 s, followed by ECMS (fixed factor), DP (free final SOC,
  and at ECMS's final SOC for DP <= ECMS) and the NLP on ECMS's schedule;
* ``cycles.csv``: the hard-launch cycle and US06 from SOC 0.6, tuned ECMS and DP, with
  and without standstill charging: status, where and why a run stops, km/L, held steps.

``--quick`` runs the traces only, on coarse DP grids (the tests use it).

    python studies/held_mode.py [--quick] [--out DIR]
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np
import pandas as pd

from psfhv_opt import performance
from psfhv_opt import powertrain as pt
from psfhv_opt.cycles import DriveCycle, load_cycle
from psfhv_opt.params import default_params
from psfhv_opt.strategies import run_strategy
from psfhv_opt.strategies.ecms.candidates import held_speeds

ECMS_FACTOR = 2.5
SLOWDOWN = 1.1


def acceleration_trace(params, soc_initial: float, stretch: float = SLOWDOWN) -> DriveCycle:
    """The acceleration run's 0-100 km/h trace from ``soc_initial``, its time stretched by
    ``stretch`` and sampled at 1 s up to the last whole second."""
    frame = performance.acceleration_run(params, soc_initial, speed_final_kmh=100.0).timeseries
    time_s = frame["time_s"].to_numpy() * stretch
    grid = np.arange(0.0, np.floor(time_s[-1]) + 1.0)
    speed = np.interp(grid, time_s, frame["speed_mps"].to_numpy())
    return DriveCycle(f"acceleration from SOC {soc_initial:g}", grid, speed, np.zeros(grid.size))


def hard_launch_cycle(
    accels_mps2=(3.0, 2.75, 2.5),
    top_kmh: float = 120.0,
    cruise_s: int = 10,
    brake_mps2: float = 2.5,
    stop_s: int = 10,
) -> DriveCycle:
    """Launches from rest at 2.5-3 m/s^2 to 120 km/h (issue 17), each followed by a cruise,
    a stop at 2.5 m/s^2 and a rest; 1 s samples."""
    speed = [0.0]
    top = top_kmh / 3.6
    for accel in accels_mps2:
        while speed[-1] < top:
            speed.append(min(speed[-1] + accel, top))
        speed += [top] * cruise_s
        while speed[-1] > 0.0:
            speed.append(max(speed[-1] - brake_mps2, 0.0))
        speed += [0.0] * stop_s
    time_s = np.arange(len(speed), dtype=float)
    return DriveCycle("hard launches", time_s, np.array(speed), np.zeros(time_s.size))


def candidates_table(params) -> pd.DataFrame:
    """Feasible engine-on candidates at 2 m/s^2: free flywheel (401 ratios; at SOC 0 a
    start from rest) and held (23 engine speeds, and the 401 ratios)."""
    ratios = np.linspace(params.design.n_min, params.design.n_max, 401)
    rows = []
    for speed_kmh in (5.0, 15.0, 30.0, 50.0):
        d = pt.wheel_demand(params, speed_kmh / 3.6, 2.0)
        args = (d.omega_c3_rad_s, d.torque_c3_nm, d.pwr_wheel_w)
        n_held = pt.held_ratio(params, d.omega_c3_rad_s, held_speeds(params))
        for soc in (0.0, 0.01, 0.05):
            omega_c2 = (
                pt.omega_c2_from_rest_rad_s(params, d.omega_c3_rad_s, d.torque_c3_nm, ratios, 1.0)
                if soc == 0.0
                else pt.omega_c2_rad_s_from_soc(params, soc)
            )
            rows.append(
                {
                    "speed_kmh": speed_kmh,
                    "accel_mps2": 2.0,
                    "soc": soc,
                    "free_of_401_ratios": int(
                        pt.evaluate_engine_on(params, *args, omega_c2, ratios)["feasible"].sum()
                    ),
                    "held_of_23_speeds": int(
                        pt.evaluate_held(params, *args, n_held, soc, 1.0)["feasible"].sum()
                    ),
                    "held_of_401_ratios": int(
                        pt.evaluate_held(params, *args, ratios, soc, 1.0)["feasible"].sum()
                    ),
                }
            )
    return pd.DataFrame(rows)


def _row(label: str, cycle: DriveCycle, strategy: str, result, wall_s: float) -> dict:
    s, frame = result.summary, result.timeseries
    energy = s["energy_mj"]
    supplied = energy["fuel"] + max(-energy["flywheel_delta"], 0.0)
    return {
        "case": label,
        "cycle": cycle.name,
        "strategy": strategy,
        "status": s["status"],
        "message": s["message"],
        "fuel_g": s["fuel_g"],
        "fuel_economy_km_per_l": s["fuel_economy_km_per_l"],
        "soc_initial": s["soc_initial"],
        "soc_final": s["soc_final"],
        "steps": len(frame),
        "steps_of_cycle": int(np.size(cycle.time_s) - 1),
        "held_steps": int((frame["mode"] == pt.Mode.ENGINE_DRIVE_HELD).sum()),
        "standstill_charge_steps": int((frame["mode"] == pt.Mode.STANDSTILL_CHARGE).sum()),
        "flywheel_brake_kj": energy["flywheel_brake"] * 1e3,
        "closure_rel": abs(energy["closure_residual"]) / supplied if supplied > 0 else 0.0,
        "wall_s": wall_s,
    }


def _timed(strategy, params, cycle, soc, **options):
    start = time.perf_counter()
    result = run_strategy(strategy, params, cycle, soc, **options)
    return result, time.perf_counter() - start


def acceleration_table(params, quick: bool) -> pd.DataFrame:
    dp_grids = {"soc_grid": 301, "ratio_grid": 41} if quick else {}
    rows = []
    for soc in (0.0, 0.5):
        cycle = acceleration_trace(params, soc)
        ecms, wall = _timed("ecms", params, cycle, soc, equivalence_factor=ECMS_FACTOR)
        rows.append(_row(f"trace from SOC {soc:g}", cycle, f"ecms s={ECMS_FACTOR}", ecms, wall))
        # A one-way trace: the final SOC is free for DP (window [0, 1]) ...
        dp, wall = _timed("dp", params, cycle, soc, soc_final=0.5, soc_final_tol=0.5, **dp_grids)
        rows.append(_row(f"trace from SOC {soc:g}", cycle, "dp free final SOC", dp, wall))
        # ... and ECMS's final SOC for the comparison DP <= ECMS
        target = ecms.summary["soc_final"]
        dp_at, wall = _timed(
            "dp", params, cycle, soc, soc_final=target, soc_final_tol=1e-3, **dp_grids
        )
        rows.append(_row(f"trace from SOC {soc:g}", cycle, "dp at ECMS's final SOC", dp_at, wall))
        nlp, wall = _timed("nlp", params, cycle, soc, schedule=ecms, soc_final=target)
        rows.append(_row(f"trace from SOC {soc:g}", cycle, "nlp on ECMS's schedule", nlp, wall))
    return pd.DataFrame(rows)


def cycles_table(params) -> pd.DataFrame:
    charging = dataclasses.replace(
        params, vehicle=dataclasses.replace(params.vehicle, standstill_charging=True)
    )
    rows = []
    for cycle in (hard_launch_cycle(), load_cycle("US06")):
        for label, p in (("default", params), ("standstill charging", charging)):
            for strategy in ("ecms", "dp"):
                result, wall = _timed(strategy, p, cycle, 0.6)
                rows.append(_row(label, cycle, strategy, result, wall))
    return pd.DataFrame(rows)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the traces only, coarse DP grids")
    parser.add_argument("--out", default="results/held_mode", help="output directory")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    params = default_params()
    tables = {
        "candidates": candidates_table(params),
        "acceleration": acceleration_table(params, args.quick),
    }
    if not args.quick:
        tables["cycles"] = cycles_table(params)
    for name, table in tables.items():
        path = out / f"{name}.csv"
        table.to_csv(path, index=False, float_format="%.6g")
        print(f"wrote {path}")
        print(table.drop(columns=[c for c in ("message",) if c in table]).to_string(index=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
