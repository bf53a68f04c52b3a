"""Issue 15's targets for the compiled (JAX) path, each as a ratio to the numpy path
measured in the same run.

Every DP run is its own process (its peak RSS is its own); each solves UDDS several times
and reports the best wall time (the median beside it). The JAX runs report their first
call (tracing + XLA compilation, once per process, grid and cycle length) apart from the
warm solves, which are what a sweep or a study pays per design.

    python benchmarks/bench_compiled.py [--quick] [--solves 3] [--converged-grid 601]
                                        [--device cpu|gpu]

Targets (issue 15): DP on UDDS within 0.3 % of the finest-grid fuel <= 1.0 s; DP at
301 x 101 <= 0.25 s; peak RSS < 2 GiB at 4801 x 201; cost linear in the cycle length.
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

from psfhv_opt.cycles import load_cycle
from psfhv_opt.params import default_params
from psfhv_opt.strategies import dp


def _ecms_child(config: dict) -> dict:
    from psfhv_opt.strategies import ecms

    params, cycle = default_params(), load_cycle("UDDS")
    out = {}
    if config["tuning"] == "batched":
        start = time.perf_counter()
        ecms.solve(params, cycle, 0.6, tuning="batched")
        out["first_s"] = time.perf_counter() - start
    walls, cpus, summaries = [], [], []
    for _ in range(config.get("solves", 3)):
        wall, cpu = time.perf_counter(), time.process_time()
        summaries.append(ecms.solve(params, cycle, 0.6, tuning=config["tuning"]).summary)
        walls.append(time.perf_counter() - wall)
        cpus.append(time.process_time() - cpu)
    best = int(np.argmin(walls))
    summary = summaries[best]
    out.update(
        solves=len(walls),
        wall_s=walls[best],
        wall_median_s=float(np.median(walls)),
        cpu_s=cpus[best],
        fuel_g=summary["fuel_g"],
        status=summary["status"],
        s=summary["diagnostics"]["equivalence_factor"],
        passes=summary["diagnostics"]["tuning_iterations"],
    )
    return out


def _child(config: dict) -> dict:
    if config.get("kind") == "ecms":
        return _ecms_child(config)
    params = default_params()
    cycle = load_cycle(config.get("cycle", "UDDS"))
    if config.get("repeat", 1) > 1:
        cycle = cycle.repeated(config["repeat"])
    # the compiled DP implements the linear cost-to-go only (docs/dp.md, "Backend")
    options = {
        "soc_grid": config["soc_grid"],
        "ratio_grid": config["ratio_grid"],
        "backend": config["backend"],
        "cost_to_go": config.get(
            "cost_to_go", "linear" if config["backend"] == "jax" else "boundary"
        ),
    }
    if config["backend"] == "numpy":
        options["workers"] = config.get("workers")
    out = {"steps": cycle.n_steps}
    if config["backend"] == "jax":
        import jax

        device = config.get("device", "cpu")
        out["device"] = str(jax.devices(device)[0])
        start = time.perf_counter()
        with jax.default_device(jax.devices(device)[0]):
            dp.solve(params, cycle, 0.6, **options)
        out["first_s"] = time.perf_counter() - start
    walls, cpus, results = [], [], []
    for _ in range(config.get("solves", 3)):
        wall, cpu = time.perf_counter(), time.process_time()
        results.append(dp.solve(params, cycle, 0.6, **options))
        walls.append(time.perf_counter() - wall)
        cpus.append(time.process_time() - cpu)
    best = int(np.argmin(walls))
    summary = results[best].summary
    out.update(
        solves=len(walls),
        wall_s=walls[best],
        wall_median_s=float(np.median(walls)),
        cpu_s=cpus[best],
        backward_s=summary["diagnostics"]["dp_backward_s"],
        forward_s=summary["diagnostics"]["dp_forward_s"],
        fuel_g=summary["fuel_g"],
        status=summary["status"],
        peak_rss_mib=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    )
    return out


def _run(config: dict) -> dict:
    proc = subprocess.run(
        [sys.executable, __file__, "--child", json.dumps(config)], capture_output=True, text=True
    )
    if proc.returncode:
        raise RuntimeError(f"benchmark child {config} failed:\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _line(label: str, r: dict) -> str:
    first = f", first call {r['first_s']:.2f} s" if "first_s" in r else ""
    return (
        f"  {label}: {r['wall_s']:.3f} s wall best of {r['solves']} (median "
        f"{r['wall_median_s']:.3f} s, {r['cpu_s']:.3f} s CPU; backward {r['backward_s']:.3f}"
        f" s, forward {r['forward_s']:.3f} s{first}); peak RSS {r['peak_rss_mib']:.0f} MiB;"
        f" fuel {r['fuel_g']:.2f} g, {r['status']}"
    )


def _gpu_available() -> bool:
    try:
        import jax

        return bool(jax.devices("gpu"))
    except (ImportError, RuntimeError):
        return False


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer and smaller runs")
    parser.add_argument("--solves", type=int, default=3)
    parser.add_argument(
        "--converged-grid",
        type=int,
        default=601,
        help="SOC nodes whose UDDS fuel lies within 0.3 %% of the finest grid's "
        "with the boundary cost-to-go (601: 0.17 %%, docs/dp.md)",
    )
    parser.add_argument("--device", choices=("cpu", "gpu"), default="cpu")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        print(json.dumps(_child(json.loads(args.child))))
        return 0
    if args.device == "gpu" and not _gpu_available():
        print(
            "--device gpu: no GPU is visible to JAX on this machine (jax.devices('gpu') "
            "fails); nothing measured. Install a CUDA build of jax where a GPU exists."
        )
        return 1
    print(
        f"compiled-path benchmark, {os.cpu_count()} CPUs, device {args.device}, load average "
        f"{os.getloadavg()[0]:.2f} at start (other engineers' jobs share the cores)"
    )
    solves = {"solves": args.solves}
    jax_run = {"backend": "jax", "device": args.device, **solves}
    coarse = {"soc_grid": 301, "ratio_grid": 101}

    numpy1 = _run({"backend": "numpy", "workers": 1, **coarse, **solves})
    numpy2 = _run({"backend": "numpy", **coarse, **solves})
    numpy_lin = _run({"backend": "numpy", "workers": 1, "cost_to_go": "linear", **coarse, **solves})
    fast = _run({**jax_run, **coarse})
    hybrid = _run({**jax_run, **coarse, "cost_to_go": "boundary"})
    print("DP on UDDS at 301 x 101 (target <= 0.25 s):")
    print(_line("numpy, boundary, 1 worker ", numpy1))
    print(_line("numpy, boundary, default workers", numpy2))
    print(_line("numpy, linear, 1 worker ", numpy_lin))
    print(_line("jax (linear cost-to-go)", fast))
    print(_line("jax stages + numpy boundary recursion", hybrid))
    print(
        "  jax stages + numpy boundary: fuel - numpy boundary",
        f"{hybrid['fuel_g'] - numpy1['fuel_g']:+.2e} g,",
        f"wall ratio {hybrid['wall_s'] / numpy1['wall_s']:.3f},",
        f"CPU ratio {hybrid['cpu_s'] / numpy1['cpu_s']:.3f} (numpy boundary, 1 worker)",
    )
    print(
        f"  jax (linear) fuel above the numpy boundary DP's: "
        f"{100.0 * (fast['fuel_g'] / numpy1['fuel_g'] - 1.0):+.2f} %"
    )
    reference = min(numpy1["wall_s"], numpy2["wall_s"])
    print(
        f"  ratio jax / faster numpy: {fast['wall_s'] / reference:.3f} "
        f"({reference / fast['wall_s']:.1f}x faster); target "
        f"{'met' if fast['wall_s'] <= 0.25 else 'NOT met'} ({fast['wall_s']:.3f} s)"
    )
    print(
        f"  fuel jax - numpy linear: {fast['fuel_g'] - numpy_lin['fuel_g']:+.2e} g; CPU ratio "
        f"jax / numpy linear 1 worker {fast['cpu_s'] / numpy_lin['cpu_s']:.3f}, / numpy "
        f"boundary 1 worker {fast['cpu_s'] / numpy1['cpu_s']:.3f}"
    )

    print("Tuned ECMS on UDDS from 0.6 (target <= 0.2 s):")
    tuned = {}
    for tuning in ("sequential", "batched"):
        r = tuned[tuning] = _run({"kind": "ecms", "tuning": tuning, **solves})
        first = f", first call {r['first_s']:.2f} s" if "first_s" in r else ""
        print(
            f"  {tuning:10s}: {r['wall_s']:.3f} s wall best of {r['solves']} (median "
            f"{r['wall_median_s']:.3f} s, {r['cpu_s']:.3f} s CPU{first}); s = {r['s']:.5f}, "
            f"{r['passes']} passes, fuel {r['fuel_g']:.2f} g, {r['status']}"
        )
    ratio = tuned["batched"]["wall_s"] / tuned["sequential"]["wall_s"]
    print(
        f"  ratio batched / sequential: {ratio:.3f} (CPU "
        f"{tuned['batched']['cpu_s'] / tuned['sequential']['cpu_s']:.3f}); target "
        f"{'met' if tuned['batched']['wall_s'] <= 0.2 else 'NOT met'} "
        f"({tuned['batched']['wall_s']:.3f} s)"
    )

    if not args.quick:
        converged = {"soc_grid": args.converged_grid, "ratio_grid": 101}
        numpy_c = _run({"backend": "numpy", **converged, "solves": 1})
        fast_c = _run({**jax_run, **converged})
        print(
            f"DP on UDDS at {args.converged_grid} x 101, the grid within 0.3 % of the finest "
            f"fuel (target <= 1.0 s):"
        )
        print(_line("numpy, boundary, default workers", numpy_c))
        print(_line("jax (linear cost-to-go)", fast_c))
        print(
            f"  numpy boundary: target {'met' if numpy_c['wall_s'] <= 1.0 else 'NOT met'} "
            f"({numpy_c['wall_s']:.3f} s); jax (linear) {fast_c['wall_s']:.3f} s, but its "
            f"fuel lies {100.0 * (fast_c['fuel_g'] / numpy_c['fuel_g'] - 1.0):+.2f} % above "
            f"the boundary DP's at this grid"
        )

        big = _run({**jax_run, "soc_grid": 4801, "ratio_grid": 201, "solves": 1})
        print("Peak RSS at 4801 x 201 (target < 2 GiB):")
        print(_line("jax", big))

    print("Cost against cycle length (jax, 301 x 101, UDDS repeated):")
    base = fast
    for times in (2,) if args.quick else (2, 4):
        r = _run({**jax_run, **coarse, "repeat": times})
        print(
            f"  x{times}: {r['steps']} steps, {r['wall_s']:.3f} s (ratio "
            f"{r['wall_s'] / base['wall_s']:.2f}; backward ratio "
            f"{r['backward_s'] / base['backward_s']:.2f}), first call {r['first_s']:.2f} s, "
            f"peak RSS {r['peak_rss_mib']:.0f} MiB"
        )
    print(f"load average at end {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
