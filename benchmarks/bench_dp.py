"""DP benchmark: UDDS at 301 SOC x 101 ratio points, against a straightforward numpy DP.

Prints wall and CPU time of the backward recursion, the forward pass and the whole solve,
the time per model evaluation (one candidate at one SOC node of one step), the ratio to
a straightforward numpy implementation (full evaluate_engine_on/off per step in float64,
np.interp for the cost-to-go, one thread), the peak RSS of each run (every run in its own
process), and the scaling over UDDS x1, x2, x4, for the default (boundary) cost-to-go and
the first version's linear one. The UDDS solves run three times in their process and
report the best (and the median). Targets: <= 0.25 s (issue 15) and < 2 GiB for UDDS.

    python benchmarks/bench_dp.py [--quick] [--soc-grid 301] [--ratio-grid 101]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

import numpy as np

from psfhv_opt import powertrain as pt
from psfhv_opt.cycles import load_cycle
from psfhv_opt.params import default_params
from psfhv_opt.strategies import dp

#: Issue 15's target for DP on UDDS at 301 x 101 [s].
TARGET_S = 0.25


def naive_backward(params, cycle, soc_initial, soc_grid, ratio_grid):
    """The straightforward DP: same candidates, grids and terminal cost, no tricks.

    Returns the cost-to-go at step 0 on the SOC nodes [g] (BIG = infeasible).
    """
    problem = dp.build_problem(params, cycle, soc_initial, soc_grid=soc_grid,
                               ratio_grid=ratio_grid, endgame_steps=0, fine_at_rest=False,
                               dtype="float64")
    d, nodes, ratio = problem.demand, problem.soc_nodes, problem.ratio_nodes
    w2 = pt.omega_c2_rad_s_from_soc(params, nodes)[:, None]
    value = problem.terminal_cost_g(nodes)
    for k in range(problem.n_steps - 1, -1, -1):
        args = (d.omega_c3_rad_s[k], d.torque_c3_nm[k], d.pwr_wheel_w[k], w2)
        on = pt.evaluate_engine_on(params, *args, ratio)
        off = pt.evaluate_engine_off(params, *args, np.array([1.0, 0.0]))
        shape_off = (nodes.size, 2)
        rate = np.concatenate([on["soc_rate_per_s"],
                               np.broadcast_to(off["soc_rate_per_s"], shape_off)], axis=1)
        fuel = np.concatenate([on["fuel_rate_g_s"],
                               np.broadcast_to(off["fuel_rate_g_s"], shape_off)], axis=1)
        ok = np.concatenate([on["feasible"], np.broadcast_to(off["feasible"], shape_off)], axis=1)
        soc_next = nodes[:, None] + rate * d.dt_s[k]
        ok &= (soc_next >= nodes[0]) & (soc_next <= nodes[-1])
        if k == problem.n_steps - 1:
            to_go = problem.terminal_cost_g(soc_next)
        else:
            to_go = np.interp(soc_next, nodes, value)
        cost = np.where(ok, fuel * d.dt_s[k] + to_go, dp.BIG)
        value = np.minimum(cost.min(axis=1), dp.BIG)
    return value


def _child(config: dict) -> dict:
    """One measurement in a fresh process (so ru_maxrss is this run's peak)."""
    params = default_params()
    cycle = load_cycle("UDDS")
    if config.get("head_s"):
        cycle = cycle.head(config["head_s"])
    if config.get("repeat", 1) > 1:
        cycle = cycle.repeated(config["repeat"])
    out = {"steps": cycle.n_steps}
    wall, cpu = time.perf_counter(), time.process_time()
    if config["kind"] == "naive":
        value = naive_backward(params, cycle, 0.6, config["soc_grid"], config["ratio_grid"])
        out["value_soc0_g"] = float(np.interp(0.6, np.linspace(0, 1, value.size), value))
        problem = dp.build_problem(params, cycle, 0.6, soc_grid=config["soc_grid"],
                                   ratio_grid=config["ratio_grid"], endgame_steps=0,
                                   fine_at_rest=False, dtype="float64", cost_to_go="linear")
        out["wall_s"] = time.perf_counter() - wall
        out["cpu_s"] = time.process_time() - cpu
        # the fast recursion (float64, coarse grid throughout, the linear cost-to-go that
        # the straightforward one repeats) must give the same values
        fast = dp.backward(problem)[0].values
        # compare where the cost is physical (BIG-contaminated interpolants differ in rounding)
        finite = value < 1e6
        out["max_abs_diff_g"] = float(np.max(np.abs(fast[finite] - value[finite])))
        out["same_feasible_set"] = bool(np.array_equal(finite, fast < 1e6))
    else:
        # Several solves in one process: the best is the figure (these machines are noisy),
        # the median is printed beside it; peak RSS covers them all.
        walls, cpus, results = [], [], []
        for _ in range(config.get("solves", 1)):
            wall, cpu = time.perf_counter(), time.process_time()
            results.append(dp.solve(params, cycle, 0.6, soc_grid=config["soc_grid"],
                                    ratio_grid=config["ratio_grid"],
                                    workers=config.get("workers"),
                                    cost_to_go=config.get("cost_to_go", "boundary")))
            walls.append(time.perf_counter() - wall)
            cpus.append(time.process_time() - cpu)
        best = int(np.argmin(walls))
        out["wall_s"], out["cpu_s"] = walls[best], cpus[best]
        out["wall_median_s"], out["solves"] = float(np.median(walls)), len(walls)
        s = {**results[best].summary, **results[best].diagnostics}
        out.update({key: s[key] for key in ("status", "fuel_g", "soc_final", "dp_backward_s",
                                            "dp_forward_s", "dp_model_evaluations",
                                            "dp_value_function_fuel_g", "dp_workers")})
    out["peak_rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return out


def _run(config: dict) -> dict:
    proc = subprocess.run([sys.executable, __file__, "--child", json.dumps(config)],
                          capture_output=True, text=True, check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--soc-grid", type=int, default=301)
    parser.add_argument("--ratio-grid", type=int, default=101)
    parser.add_argument("--quick", action="store_true", help="UDDS first 300 s, x1 and x2 only")
    parser.add_argument("--device", choices=("cpu", "gpu"), default="cpu",
                        help="gpu: the compiled (JAX) DP on a GPU, by bench_compiled.py")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.device == "gpu":
        # only the compiled path runs on a GPU; its benchmark says so when none is visible
        script = os.path.join(os.path.dirname(os.path.abspath(__file__)), "bench_compiled.py")
        return subprocess.run([sys.executable, script, "--device", "gpu"]).returncode
    if args.child:
        print(json.dumps(_child(json.loads(args.child))))
        return 0
    grids = {"soc_grid": args.soc_grid, "ratio_grid": args.ratio_grid}
    head = 300 if args.quick else 0
    print(f"DP benchmark: UDDS{f' first {head} s' if head else ''}, {args.soc_grid} SOC x "
          f"{args.ratio_grid} ratio points; {os.cpu_count()} CPUs, load average "
          f"{os.getloadavg()[0]:.2f} at start")
    naive = _run({"kind": "naive", "head_s": head, **grids})
    runs = {(method, workers): _run({"kind": "dp", "head_s": head, "workers": workers,
                                     "solves": 3, "cost_to_go": method, **grids})
            for method in ("boundary", "linear") for workers in (1, 2)}
    default = _run({"kind": "dp", "head_s": head, "solves": 3, **grids})
    fast, fast1 = runs["boundary", 2], runs["boundary", 1]
    evals = fast["dp_model_evaluations"]
    naive_evals = naive["steps"] * args.soc_grid * (args.ratio_grid + 2)
    print(f"  straightforward numpy backward: {naive['wall_s']:.2f} s wall, {naive['cpu_s']:.2f} s "
          f"CPU, {naive['wall_s'] / naive_evals * 1e9:.0f} ns per evaluation, "
          f"peak RSS {naive['peak_rss_mib']:.0f} MiB")
    print(f"    fast recursion on the same problem (float64, coarse grid throughout, linear "
          f"cost-to-go): max |dV| = {naive['max_abs_diff_g']:.2e} g, same feasible set: "
          f"{naive['same_feasible_set']}")
    for (method, workers), r in runs.items():
        print(f"  dp.solve, {method:8s} {workers} worker{'s' if workers > 1 else ' '}: "
              f"{r['wall_s']:.2f} s wall, best of {r['solves']} (median "
              f"{r['wall_median_s']:.2f} s; {r['cpu_s']:.2f} s CPU in this process): backward "
              f"{r['dp_backward_s']:.2f} s, forward {r['dp_forward_s']:.2f} s; "
              f"{r['dp_backward_s'] / evals * 1e9:.0f} ns per evaluation; peak RSS "
              f"{r['peak_rss_mib']:.0f} MiB; fuel {r['fuel_g']:.2f} g, status {r['status']}")
    print(f"  default workers here: {default['dp_workers']} ({default['wall_s']:.2f} s wall); "
          f"2 workers / 1 worker, boundary: {fast['wall_s'] / fast1['wall_s']:.2f} (wall), "
          f"linear: {runs['linear', 2]['wall_s'] / runs['linear', 1]['wall_s']:.2f}")
    print(f"  speed-up of the backward recursion over the straightforward one: "
          f"{naive['wall_s'] / fast['dp_backward_s']:.1f}x (2 workers), "
          f"{naive['wall_s'] / fast1['dp_backward_s']:.1f}x (1 worker)")
    best = min((fast, fast1), key=lambda r: r["wall_s"])
    print(f"  target <= {TARGET_S} s for the whole solve (issue 15): "
          f"{'met' if best['wall_s'] <= TARGET_S else 'NOT met'} ({best['wall_s']:.2f} s, "
          f"{best['wall_s'] / TARGET_S:.1f}x the target; {best['cpu_s']:.2f} s CPU); RSS < 2 GiB: "
          f"{'met' if fast['peak_rss_mib'] < 2048 else 'NOT met'}")
    print("  scaling with cycle length (UDDS repeated):")
    base = None
    for times in ((1, 2) if args.quick else (1, 2, 4)):
        r = fast if times == 1 else _run({"kind": "dp", "head_s": head, "repeat": times, **grids})
        base = base or r
        print(f"    x{times}: {r['steps']} steps, {r['wall_s']:.2f} s wall "
              f"(ratio {r['wall_s'] / base['wall_s']:.2f}), backward {r['dp_backward_s']:.2f} s "
              f"(ratio {r['dp_backward_s'] / base['dp_backward_s']:.2f}), peak RSS "
              f"{r['peak_rss_mib']:.0f} MiB, fuel {r['fuel_g']:.1f} g")
    if not args.quick:
        r = _run({"kind": "dp", "soc_grid": dp.DEFAULT_SOC_GRID,
                  "ratio_grid": dp.DEFAULT_RATIO_GRID})
        print(f"  default grids ({dp.DEFAULT_SOC_GRID} x {dp.DEFAULT_RATIO_GRID}): "
              f"{r['wall_s']:.2f} s wall ({r['cpu_s']:.2f} s CPU), backward "
              f"{r['dp_backward_s']:.2f} s, peak RSS {r['peak_rss_mib']:.0f} MiB, "
              f"fuel {r['fuel_g']:.2f} g")
    print(f"  load average at end {os.getloadavg()[0]:.2f} (other processes share the 2 cores)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
