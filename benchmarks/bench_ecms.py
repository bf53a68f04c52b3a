"""Benchmark: tuned ECMS on UDDS (target <= 0.5 s) against one FASTSim forward pass.

Times, on the same cycle,

* tuned ECMS (method "fast", the default) and, once, the step-by-step "exact" method at
  the tuned s, with the number of tuning passes and the final SOC error;
* launch-reserve ECMS (one causal pass with a factor law and a candidate filter, fast and
  exact methods) against tuned ECMS, issue 18's benchmark line (target: no longer than
  tuned ECMS, 1.1 s when measured idle);
* one plain forward run of FASTSim's 2012 Ford Fusion (conventional), if ``fastsim`` is
  importable. FASTSim is not a dependency of psfhv-opt: ``pip install fastsim`` to
  include it.

Prints wall times and ratios. Not a test: nothing here asserts a time.

    python benchmarks/bench_ecms.py [--repeat 3] [--cycle UDDS]
"""

from __future__ import annotations

import argparse
import statistics
import time

from psfhv_opt import powertrain as pt
from psfhv_opt.cycles import load_cycle
from psfhv_opt.params import default_params
from psfhv_opt.strategies import ecms, launch_reserve_ecms

TARGET_S = 0.5


def time_ecms(params, cycle, soc_initial: float, repeat: int) -> tuple[list[float], dict]:
    walls, summary = [], {}
    for _ in range(repeat):
        start = time.perf_counter()
        result = ecms.solve(params, cycle, soc_initial)
        walls.append(time.perf_counter() - start)
        summary = result.summary
    return walls, summary


def time_pass(params, cycle, soc_initial: float, s: float, method: str) -> float:
    demand = pt.cycle_demand(params, cycle)
    grid = ecms.ratio_grid(params, ecms.DEFAULT_RATIO_POINTS)
    start = time.perf_counter()
    ecms.run_pass(params, demand, soc_initial, s, grid, method=method)
    return time.perf_counter() - start


def time_launch_reserve(params, cycle, soc_initial: float, repeat: int, method: str) -> list[float]:
    walls = []
    for _ in range(repeat):
        start = time.perf_counter()
        launch_reserve_ecms.solve(params, cycle, soc_initial, method=method)
        walls.append(time.perf_counter() - start)
    return walls


def time_fastsim(repeat: int) -> list[float] | None:
    try:
        import fastsim as fsim
    except ImportError:
        return None
    veh = fsim.Vehicle.from_resource("2012_Ford_Fusion.yaml")
    cyc = fsim.Cycle.from_resource("udds.csv")
    walls = []
    for _ in range(repeat):
        start = time.perf_counter()
        sd = fsim.SimDrive(veh, cyc)
        (sd.run if hasattr(sd, "run") else sd.walk)()
        walls.append(time.perf_counter() - start)
    return walls


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="timed repetitions (default 3)")
    parser.add_argument("--cycle", default="UDDS", help="cycle for ECMS (default UDDS)")
    parser.add_argument("--soc-init", type=float, default=0.605, help="initial SOC (default 0.605)")
    args = parser.parse_args(argv)
    if args.repeat < 1:
        raise SystemExit(f"--repeat = {args.repeat}: must be >= 1")
    params = default_params()
    cycle = load_cycle(args.cycle)
    walls, summary = time_ecms(params, cycle, args.soc_init, args.repeat)
    best = min(walls)
    print(
        f"tuned ECMS on {cycle.name} ({cycle.n_steps} steps): best {best:.3f} s, median "
        f"{statistics.median(walls):.3f} s over {args.repeat} runs (target {TARGET_S} s: "
        f"{'met' if best <= TARGET_S else f'{best / TARGET_S:.1f}x over'})"
    )
    print(
        f"  status {summary['status']}, s = {summary['equivalence_factor']:.5f}, "
        f"{summary['tuning_iterations']} tuning passes, {summary['linearisations']} "
        f"linearisations, SOC error {summary.get('soc_final_error', float('nan')):+.2e}, "
        f"{summary['fuel_economy_km_per_l']:.2f} km/L"
    )
    s = summary["diagnostics"]["equivalence_factor"]
    fast_pass = time_pass(params, cycle, args.soc_init, s, "fast")
    exact_pass = time_pass(params, cycle, args.soc_init, s, "exact")
    print(
        f"  one pass at the tuned s: fast {fast_pass:.3f} s, exact {exact_pass:.3f} s "
        f"(exact/fast {exact_pass / fast_pass:.1f})"
    )
    for method in ("fast", "exact"):
        lr_walls = time_launch_reserve(params, cycle, args.soc_init, args.repeat, method)
        print(
            f"launch-reserve ECMS ({method}) on {cycle.name}: best {min(lr_walls):.3f} s, "
            f"median {statistics.median(lr_walls):.3f} s; launch-reserve / tuned ECMS "
            f"{min(lr_walls) / best:.2f}"
        )
    fastsim_walls = time_fastsim(args.repeat)
    if fastsim_walls is None:
        print("FASTSim not importable: `pip install fastsim` to time its 2012 Ford Fusion on UDDS")
        return 0
    fs_best = min(fastsim_walls)
    print(f"FASTSim 2012 Ford Fusion on UDDS, one forward pass: best {fs_best * 1e3:.1f} ms")
    print(
        f"  ratio tuned ECMS / FASTSim forward pass: {best / fs_best:.0f}; "
        f"one ECMS pass / FASTSim: {fast_pass / fs_best:.0f}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
