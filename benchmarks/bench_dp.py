"""DP benchmark (issue 22): the default grid and the sweep's grid on UDDS, HWFET and WLTC,
against the floor of their candidate evaluations.

For every (cycle, grid, backend) it prints, in its own process:

* the first solve (for the compiled scan: tracing and compiling, or loading the program
  kept on disk) and the median of ``--runs`` solves after it (wall, backward, forward,
  CPU), with the 1-minute load average at the start and the end;
* the candidate evaluations of the backward pass (moving steps x nodes x candidates:
  every ratio node, the two engine-off ones and the held one) and the ns per evaluation
  the backward pass achieved;
* the floor: those evaluations at the ns per evaluation of the candidate set alone
  (measured here: the compiled model on a (nodes x ratios) grid of one step, many steps,
  nothing else), divided by the CPUs XLA may use, and how far each time is from it;
* the fuel, and its bias against the 4801-node reference where
  ``results/dp_grid_bias/reference.csv`` has it (``studies/dp_grid_bias.py``).

With ``--fresh``, a fresh process ``dp.solve`` on UDDS at the default grid and backend
(import, program from disk where the backend is compiled, solve), timed from outside.
``--backends numpy,numpy-pruned`` (or ``jax,jax-pruned``, the compiled scan with
``prune_candidates``) also prints how many engine-on candidates the pruned recursion
evaluated (the compiled one: also the steps pruned and those with a chunk of ratios
whose survivors overflowed its budgets) and its fuel against the full set's of the same
backend. ``--device gpu`` runs the compiled path on a GPU build of JAX
(``JAX_PLATFORMS=cuda``) and prints the device it used.

    python benchmarks/bench_dp.py [--cycles UDDS,HWFET,WLTC] [--grids default,sweep]
        [--backends jax,numpy] [--runs 5] [--device cpu|gpu] [--quick] [--fresh]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: Issue 22's targets [s] (2-core machine, idle): default grid, sweep grid.
TARGETS_S = {"default": 2.0, "sweep": 0.5}


def _grid(name: str):
    """(soc_grid, soc_spacing) of a grid name: "default", "sweep" or "spacing:nodes"."""
    from psfhv_opt.strategies import dp

    if name == "default":
        return dp.DEFAULT_SOC_GRID, dp.DEFAULT_SOC_SPACING
    if name == "sweep":
        return dp.SWEEP_SOC_GRID, dp.DEFAULT_SOC_SPACING
    spacing, nodes = name.split(":")
    return int(nodes), spacing


def _reference_fuel(cycle: str) -> float | None:
    path = ROOT / "results" / "dp_grid_bias" / "reference.csv"
    if not path.exists():
        return None
    import pandas as pd

    known = pd.read_csv(path)
    hit = known[(known.cycle == cycle) & (known.nodes == 4801)]
    return float(hit.fuel_g.iloc[0]) if len(hit) else None


def evaluations(problem) -> int:
    """Candidate evaluations of the backward pass [-]: every moving step's nodes x (ratio
    nodes + 2 engine-off + 1 held, the held candidates' fuel being the same from every
    SOC); steps at rest share one evaluation per step length (their one kept ratio)."""
    n = problem.n_steps
    per_node = problem.ratio_nodes.size + 3
    moving = sum(problem.nodes_at(k).size for k in range(n) if not problem.at_rest[k])
    return int(moving * per_node)


def model_ns_per_evaluation(problem, steps: int = 64, repeats: int = 5) -> float:
    """The compiled candidate set alone: ns per candidate on the coarse grid x ratio nodes
    (engine on and engine off, float32 like the scan), over ``steps`` moving steps."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from psfhv_opt.compiled import model
    from psfhv_opt.compiled import dp as cdp

    spec, _ = cdp.layout(problem)
    dtype = np.dtype(problem.dtype).type
    moving = np.flatnonzero(~problem.at_rest)[:steps]
    w3 = np.asarray(problem.demand.omega_c3_rad_s)[moving].astype(dtype)
    t3 = np.asarray(problem.demand.torque_c3_nm)[moving].astype(dtype)
    soc = problem.to_soc(problem.grid_nodes).astype(dtype)[:, None]

    def stages(design, w3, t3):
        traced = model.traced_params(spec.base, design.astype(dtype))
        cset = spec.candidates(dtype)

        def body(acc, x):
            on = cset.engine_on(traced, x[0], x[1], soc, xp=model.XP)
            off = cset.engine_off(traced, x[0], x[1], soc, xp=model.XP)
            # consume every output, so that the compiler drops nothing a stage needs
            return acc + jnp.where(
                on.feasible, on.fuel_rate_g_s + on.soc_rate_per_s, 0.0
            ).sum() + jnp.where(off.feasible, off.soc_rate_per_s, 0.0).sum(), None

        return jax.lax.scan(body, dtype(0.0), (w3, t3))[0]

    compiled = jax.jit(stages)
    design = model.design_vector(problem.params)
    times = []
    with jax.enable_x64(True):
        compiled(design, w3, t3).block_until_ready()
        for _ in range(repeats):
            start = time.perf_counter()
            compiled(design, w3, t3).block_until_ready()
            times.append(time.perf_counter() - start)
    count = moving.size * soc.shape[0] * (problem.ratio_nodes.size + 2)
    return float(np.median(times)) / count * 1e9


def _child(config: dict) -> dict:
    import numpy as np

    import psfhv_opt
    from psfhv_opt.strategies import dp

    params = psfhv_opt.default_params()
    cycle = psfhv_opt.load_cycle(config["cycle"])
    if config.get("head_s"):
        cycle = cycle.head(config["head_s"])
    soc_grid, spacing = _grid(config["grid"])
    # "numpy-pruned": the numpy recursion with prune_candidates (one worker); "jax-pruned":
    # the compiled scan with prune_candidates
    backend, _, pruned = config["backend"].partition("-")
    options = dict(
        soc_grid=soc_grid, soc_spacing=spacing, backend=backend, prune_candidates=bool(pruned)
    )
    out = {"load_start": os.getloadavg()[0], "soc_grid": soc_grid, "spacing": spacing}
    start = time.perf_counter()
    first = dp.solve(params, cycle, 0.6, **options).summary
    out["first_s"] = time.perf_counter() - start
    walls, cpus, backward, forward = [], [], [], []
    for _ in range(config["runs"]):
        wall, cpu = time.perf_counter(), time.process_time()
        s = dp.solve(params, cycle, 0.6, **options).summary
        walls.append(time.perf_counter() - wall)
        cpus.append(time.process_time() - cpu)
        backward.append(s["diagnostics"]["dp_backward_s"])
        forward.append(s["diagnostics"]["dp_forward_s"])
    problem = dp.build_problem(params, cycle, 0.6, soc_grid=soc_grid, soc_spacing=spacing)
    out.update(
        wall_s=float(np.median(walls)),
        cpu_s=float(np.median(cpus)),
        backward_s=float(np.median(backward)),
        forward_s=float(np.median(forward)),
        fuel_g=s["fuel_g"],
        status=s["status"],
        backend=s["diagnostics"]["dp_backend"],
        note=s["diagnostics"]["dp_backend_note"],
        first_backend=first["diagnostics"]["dp_backend"],
        evaluations=evaluations(problem),
        engine_on_grid=s["diagnostics"]["dp_engine_on_grid"],
        engine_on_evaluated=s["diagnostics"]["dp_engine_on_evaluated"],
        pruned_steps=s["diagnostics"].get("dp_pruned_steps"),
        load_end=os.getloadavg()[0],
    )
    if not config["backend"].startswith("numpy"):
        import jax

        out["device"] = str(jax.devices()[0])
        out["model_ns"] = model_ns_per_evaluation(problem)
    return out


def _run(config: dict, env: dict) -> dict:
    proc = subprocess.run(
        [sys.executable, __file__, "--child", json.dumps(config)],
        capture_output=True,
        text=True,
        check=True,
        env=env,
    )
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _fresh_process(env: dict) -> float:
    """Wall time [s] of a new process that imports the package and solves UDDS on the
    default grid (the compiled program loaded from disk after the runs above)."""
    code = (
        "import psfhv_opt; from psfhv_opt.strategies import dp; "
        "dp.solve(psfhv_opt.default_params(), psfhv_opt.load_cycle('UDDS'), 0.6)"
    )
    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], check=True, env=env, capture_output=True)
    return time.perf_counter() - start


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", default="UDDS,HWFET,WLTC")
    parser.add_argument(
        "--grids",
        default="default,sweep",
        help="default, sweep or spacing:nodes (e.g. speed:1201), comma-separated",
    )
    parser.add_argument(
        "--backends",
        default="jax,numpy",
        help="jax, numpy, numpy-pruned (prune_candidates, one worker), jax-pruned, comma-separated",
    )
    parser.add_argument("--runs", type=int, default=5, help="timed solves after the first")
    parser.add_argument("--device", choices=("cpu", "gpu"), default="cpu")
    parser.add_argument("--quick", action="store_true", help="UDDS's first 300 s, 1 run")
    parser.add_argument(
        "--fresh",
        action="store_true",
        help="also time 3 fresh processes solving UDDS at the default grid",
    )
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        print(json.dumps(_child(json.loads(args.child))))
        return 0
    env = dict(os.environ, JAX_PLATFORMS="cuda" if args.device == "gpu" else "cpu")
    cpus = os.cpu_count() or 1
    runs = 1 if args.quick else args.runs
    print(
        f"DP benchmark: {os.cpu_count()} CPUs, device {args.device}, load average "
        f"{os.getloadavg()[0]:.2f} at start; medians of {runs} solves after the first"
    )
    cycles = ["UDDS"] if args.quick else args.cycles.split(",")
    fuel: dict = {}
    for cycle in cycles:
        reference = _reference_fuel(cycle)
        for grid in args.grids.split(","):
            for backend in args.backends.split(","):
                config = {
                    "cycle": cycle,
                    "grid": grid,
                    "backend": backend,
                    "runs": 1 if args.quick else args.runs,
                    "head_s": 300 if args.quick else 0,
                }
                r = _run(config, env)
                ns = r["backward_s"] / r["evaluations"] * 1e9
                bias = (
                    f", bias {100 * (r['fuel_g'] / reference - 1):+.3f} % against the "
                    f"4801-node reference"
                    if reference and not args.quick
                    else ""
                )
                print(
                    f"{cycle} {grid} ({r['spacing']}, {r['soc_grid']} nodes), {backend} -> "
                    f"ran {r['backend']}{' on ' + r['device'] if 'device' in r else ''}"
                    f"{' [' + r['note'] + ']' if r['note'] else ''}"
                )
                print(
                    f"  first solve {r['first_s']:.2f} s; median {r['wall_s']:.2f} s wall "
                    f"({r['cpu_s']:.2f} s CPU): backward {r['backward_s']:.2f} s, forward "
                    f"{r['forward_s']:.2f} s; load {r['load_start']:.2f} -> {r['load_end']:.2f}"
                )
                line = (
                    f"  {r['evaluations']:.3g} candidate evaluations, {ns:.1f} ns each in "
                    f"the backward pass ({r['cpu_s'] / r['evaluations'] * 1e9:.1f} ns of "
                    f"CPU per evaluation over the whole solve)"
                )
                if "model_ns" in r:
                    floor = r["evaluations"] * r["model_ns"] * 1e-9
                    line += (
                        f"; the candidate set alone {r['model_ns']:.1f} ns: floor "
                        f"{floor:.2f} s CPU, {floor / cpus:.2f} s on {cpus} CPUs; backward "
                        f"{r['backward_s'] / (floor / cpus):.1f}x, solve "
                        f"{r['wall_s'] / (floor / cpus):.1f}x the floor"
                    )
                print(line)
                if r["engine_on_evaluated"] < r["engine_on_grid"]:
                    share = r["engine_on_evaluated"] / r["engine_on_grid"]
                    steps = r.get("pruned_steps")
                    print(
                        f"  pruned: {r['engine_on_evaluated']:.3g} of {r['engine_on_grid']:.3g} "
                        f"engine-on candidates evaluated ({share:.1%})"
                        + (
                            f"; {steps[0]} steps pruned, {steps[1]} of them with a chunk "
                            "that overflowed its budgets (every node there)"
                            if steps
                            else ""
                        )
                    )
                unpruned = backend.partition("-")[0]
                full = fuel.get((cycle, grid, unpruned))
                if backend.endswith("-pruned") and full is not None:
                    print(
                        f"  fuel against the full set ({unpruned}): "
                        f"{r['fuel_g'] / full - 1:+.1e} relative"
                    )
                fuel[(cycle, grid, backend)] = r["fuel_g"]
                target = TARGETS_S.get(grid)
                verdict = (
                    ""
                    if target is None
                    else (
                        f"; target <= {target} s: {'met' if r['wall_s'] <= target else 'NOT met'}"
                    )
                )
                print(f"  fuel {r['fuel_g']:.2f} g, {r['status']}{bias}{verdict}")
    if args.fresh:
        fresh = [_fresh_process(env) for _ in range(3)]
        print(
            f"fresh process dp.solve UDDS default grid (import, program from disk, solve): "
            f"median {sorted(fresh)[1]:.2f} s of 3 (target <= 4 s)"
        )
    print(f"load average at end {os.getloadavg()[0]:.2f} (other processes share the cores)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
