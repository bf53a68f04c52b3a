"""The design law's constants from DP on a fixed training set of synthetic cycles.

Launch-reserve ECMS's design law (:func:`psfhv_opt.strategies.launch_reserve_ecms.law_for`)
holds the flywheel at speed near beta SOC_en(v) (:func:`~psfhv_opt.strategies.
launch_reserve_ecms.soc_neutral`) and starts from the factor s0. Both constants come from
DP's optimal runs on the training set below, never from a cycle the law is evaluated on
(UDDS, HWFET) or reported on (WLTC, NEDC, the real-world logs, the benchmark's random
cycles):

* beta: the median over DP's steps at or above 60 km/h of SOC / SOC_en(v);
* s0: the median there of DP's costate in units of s (the slope of its cost-to-go,
  :func:`psfhv_opt.strategies.ecms_oracle.costate_slope_g`);
* R0, the reserve at rest (an energy, R0 E_max): by a fast routine without DP, the R0 of
  :data:`RESERVES` with the least training cost, the law's fuel plus its final SOC
  deficit valued at s0, sum_c [F_c + s0 (SOC_0 - SOC_end,c) E_max / LHV], with beta and s0
  as found.

The training set: seeded stop-and-go cycles (:func:`psfhv_opt.random_cycles.stop_and_go`),
six urban (seeds 1000-1005, the default ranges) and two highway ones (seeds 2000-2001,
peaks 70-110 km/h, long cruises), from SOC 0.6, at the paper's design and at the
co-design optimum (to show the ratios do not depend on the design).

    python studies/launch_reserve_training.py [--soc-grid 601] [--out DIR] [--quick]

Writes ``constants.json`` (beta, s0, per design and cycle) and prints them.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

import psfhv_opt
from psfhv_opt.random_cycles import stop_and_go
from psfhv_opt.strategies import dp
from psfhv_opt.strategies import launch_reserve_ecms as lr
from psfhv_opt.strategies.ecms_oracle import DEFAULT_SLOPE_SPAN, costate_slope_g

ROOT = Path(__file__).resolve().parents[1]
SOC_INITIAL = 0.6
HIGHWAY = {
    "peak_kmh": (70.0, 110.0),
    "cruise_s": (60.0, 240.0),
    "stand_s": (5.0, 20.0),
    "accel_mps2": (0.3, 0.8),
    "decel_mps2": (0.3, 1.0),
}
SPEED_FROM_KMH = 60.0
URBAN_SEEDS = (1000, 1001, 1002, 1003, 1004, 1005)
HIGHWAY_SEEDS = (2000, 2001)
#: The reserves at rest [-] the fast routine tries (as SOC of the paper's flywheel).
RESERVES = (0.0, 0.05, 0.1, 0.15, 0.2, 0.3)


def training_set(quick: bool = False):
    """The fixed training cycles (name, DriveCycle)."""
    cycles = [stop_and_go(seed) for seed in URBAN_SEEDS]
    cycles += [stop_and_go(seed, legs=3, ranges=HIGHWAY) for seed in HIGHWAY_SEEDS]
    if quick:
        cycles = [cycles[0].head(200), cycles[len(URBAN_SEEDS)].head(300)]
    return cycles


def codesign_optimum(params):
    """The co-design optimum of docs/codesign.md (k1, k2, k3, k_FD, k_fw, I_fw)."""
    out = params.with_design(k1=0.31, k2=0.6464, k3=0.3232, k_fd=2.55, k_fw=6.9)
    return dataclasses.replace(
        out, flywheel=dataclasses.replace(out.flywheel, inertia_kg_m2=0.0559)
    )


def ratios(params, cycle, soc_grid: int) -> dict:
    """SOC / SOC_en(v) and DP's costate [s units] at DP's steps at or above 60 km/h."""
    problem = dp.build_problem(params, cycle, SOC_INITIAL, soc_grid=soc_grid)
    values = dp.backward(problem, workers=1)
    result = dp.solve(params, cycle, SOC_INITIAL, soc_grid=soc_grid, workers=1)
    ts = result.timeseries
    v = ts["speed_mps"].to_numpy(float)
    soc = ts["soc"].to_numpy(float)
    fast = np.flatnonzero(v * 3.6 >= SPEED_FROM_KMH)
    to_s = -params.fuel.lower_heating_value_j_per_kg / (1000.0 * params.flywheel.energy_max_j)
    neutral = np.array([lr.soc_neutral(params, x) for x in v[fast]])
    costate = np.array(
        [to_s * costate_slope_g(values[k + 1], soc[k], DEFAULT_SLOPE_SPAN) for k in fast]
    )
    return {
        "steps": int(fast.size),
        "dp_fuel_g": float(result.summary["fuel_g"]),
        "dp_status": result.summary["status"],
        "soc_over_neutral": [float(x) for x in soc[fast] / neutral],
        "costate_s": [float(x) for x in costate[np.isfinite(costate)]],
    }


def reserve_costs(params, cycles, beta: float, s0: float) -> dict:
    """The fast routine's training cost [g] of each reserve of :data:`RESERVES`."""
    g_per_soc = params.flywheel.energy_max_j * 1e3 / params.fuel.lower_heating_value_j_per_kg
    out = {}
    for reserve in RESERVES:
        law = dataclasses.replace(
            lr.law_for(params), neutral_factor=beta, s0=s0, reserve_soc=reserve
        )
        total = 0.0
        for cycle in cycles:
            s = lr.solve(params, cycle, SOC_INITIAL, law=law).summary
            total += s["fuel_g"] + s0 * (SOC_INITIAL - s["soc_final"]) * g_per_soc
        out[reserve] = total
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--soc-grid", type=int, default=601)
    parser.add_argument("--out", default=str(ROOT / "results" / "launch_reserve_training"))
    parser.add_argument("--quick", action="store_true", help="two short heads, 201 nodes")
    args = parser.parse_args(argv)
    grid = 201 if args.quick else args.soc_grid
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    base = psfhv_opt.default_params()
    designs = {"paper": base, "codesign-optimum": codesign_optimum(base)}
    rows, pooled = {}, {}
    for name, params in designs.items():
        for cycle in training_set(args.quick):
            start = time.perf_counter()
            r = ratios(params, cycle, grid)
            rows[f"{name}|{cycle.name}"] = {
                "steps": r["steps"],
                "dp_fuel_g": r["dp_fuel_g"],
                "dp_status": r["dp_status"],
                "beta_median": float(np.median(r["soc_over_neutral"])) if r["steps"] else None,
                "s0_median": float(np.median(r["costate_s"])) if r["costate_s"] else None,
                "wall_s": time.perf_counter() - start,
            }
            pooled.setdefault(name, {"beta": [], "s0": []})
            pooled[name]["beta"] += r["soc_over_neutral"]
            pooled[name]["s0"] += r["costate_s"]
            print(name, cycle.name, rows[f"{name}|{cycle.name}"], flush=True)
    constants = {
        name: {
            "beta": float(np.median(p["beta"])),
            "s0": float(np.median(p["s0"])),
            "steps": len(p["beta"]),
        }
        for name, p in pooled.items()
    }
    paper = constants["paper"]
    costs = reserve_costs(
        base, training_set(args.quick), round(paper["beta"], 2), round(paper["s0"] / 0.05) * 0.05
    )
    paper["reserve_costs_g"] = {str(k): v for k, v in costs.items()}
    paper["reserve_soc"] = min(costs, key=costs.get)
    payload = {
        "soc_grid": grid,
        "soc_initial": SOC_INITIAL,
        "speed_from_kmh": SPEED_FROM_KMH,
        "constants": constants,
        "rows": rows,
        "load_average_1min": os.getloadavg()[0],
    }
    (out / "constants.json").write_text(json.dumps(payload, indent=1))
    for name, c in constants.items():
        print(f"{name}: beta = {c['beta']:.3f}, s0 = {c['s0']:.3f} ({c['steps']} steps)")
    print(
        "reserve at rest: training cost [g] "
        + ", ".join(f"R0 {k}: {v:.1f}" for k, v in costs.items())
        + f"; least at R0 = {paper['reserve_soc']}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
